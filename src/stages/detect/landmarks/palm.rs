//! Decoding the palm detector's output: SSD anchors, box regression, scores
//! and weighted non-maximum suppression.
//!
//! The network (input 192×192) predicts, for each of 2016 fixed anchors, a
//! score logit and 18 numbers: a box (x and y offset from the anchor centre,
//! width, height) and seven palm keypoints (x, y), all in input pixels. The
//! anchors sit on two grids: 24×24 cells (stride 8) with 2 anchors each, and
//! 12×12 cells (stride 16) with 6 — MediaPipe's SSD anchor settings for this
//! model (4 layers, strides 8/16/16/16, anchor offset 0.5, fixed anchor
//! size). Overlapping boxes (IoU above 0.3) are merged into their
//! score-weighted mean, which steadies the box from frame to frame.

use nalgebra::Point2;

/// Side of the palm detector's square input, pixels.
pub const INPUT: usize = 192;
/// Anchors the network predicts for.
pub const ANCHORS: usize = 2016;
/// Numbers per anchor: box (4) + 7 keypoints × (x, y).
pub const COORDS: usize = 18;
pub const KEYPOINTS: usize = 7;
/// Logits are clipped to ±this before the sigmoid.
const SCORE_CLIP: f32 = 100.0;
/// Boxes overlapping more than this are merged.
const NMS_IOU: f64 = 0.3;

/// An anchor centre in normalised input coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Anchor {
    pub x: f64,
    pub y: f64,
}

/// The 2016 anchors, in the order the network's outputs use.
pub fn anchors() -> Vec<Anchor> {
    // (grid stride, anchors per cell): consecutive layers with the same
    // stride share one grid, two anchors per layer (aspect 1 and its
    // interpolated scale — both of size 1 with a fixed anchor size).
    const GRIDS: [(usize, usize); 2] = [(8, 2), (16, 6)];
    let mut out = Vec::with_capacity(ANCHORS);
    for (stride, per_cell) in GRIDS {
        let cells = INPUT.div_ceil(stride);
        for row in 0..cells {
            for col in 0..cells {
                let a = Anchor {
                    x: (col as f64 + 0.5) / cells as f64,
                    y: (row as f64 + 0.5) / cells as f64,
                };
                out.extend(std::iter::repeat_n(a, per_cell));
            }
        }
    }
    out
}

/// A palm found by the detector, in normalised input coordinates (0..1 of
/// the letterboxed square).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PalmBox {
    pub score: f32,
    /// Box centre and size.
    pub cx: f64,
    pub cy: f64,
    pub w: f64,
    pub h: f64,
    /// Keypoint 0 is the wrist, 2 the middle finger's knuckle.
    pub keypoints: [Point2<f64>; KEYPOINTS],
}

impl PalmBox {
    fn iou(&self, o: &PalmBox) -> f64 {
        let ix = (self.cx + self.w / 2.0).min(o.cx + o.w / 2.0)
            - (self.cx - self.w / 2.0).max(o.cx - o.w / 2.0);
        let iy = (self.cy + self.h / 2.0).min(o.cy + o.h / 2.0)
            - (self.cy - self.h / 2.0).max(o.cy - o.h / 2.0);
        if ix <= 0.0 || iy <= 0.0 {
            return 0.0;
        }
        let inter = ix * iy;
        let union = self.w * self.h + o.w * o.h - inter;
        if union > 0.0 {
            inter / union
        } else {
            0.0
        }
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x.clamp(-SCORE_CLIP, SCORE_CLIP)).exp())
}

/// Decodes the raw outputs (`boxes`: ANCHORS × COORDS, `logits`: ANCHORS)
/// into the boxes scoring at least `min_score`, best first.
pub fn decode(
    anchors: &[Anchor],
    boxes: &[f32],
    logits: &[f32],
    min_score: f32,
    out: &mut Vec<PalmBox>,
) {
    out.clear();
    let scale = INPUT as f64;
    for (i, a) in anchors.iter().enumerate() {
        let (Some(&logit), Some(raw)) = (logits.get(i), boxes.get(i * COORDS..(i + 1) * COORDS))
        else {
            break;
        };
        let score = sigmoid(logit);
        if score.is_nan() || score < min_score {
            continue;
        }
        let mut keypoints = [Point2::origin(); KEYPOINTS];
        for (k, kp) in keypoints.iter_mut().enumerate() {
            *kp = Point2::new(
                raw[4 + 2 * k] as f64 / scale + a.x,
                raw[5 + 2 * k] as f64 / scale + a.y,
            );
        }
        out.push(PalmBox {
            score,
            cx: raw[0] as f64 / scale + a.x,
            cy: raw[1] as f64 / scale + a.y,
            w: raw[2] as f64 / scale,
            h: raw[3] as f64 / scale,
            keypoints,
        });
    }
    out.sort_by(|a, b| b.score.total_cmp(&a.score));
}

/// The best palm after weighted suppression: the highest-scoring box, with
/// its geometry replaced by the score-weighted mean of every box that
/// overlaps it by more than `NMS_IOU`. `sorted` is best first.
pub fn best(sorted: &[PalmBox]) -> Option<PalmBox> {
    let top = *sorted.first()?;
    let mut sum = 0.0;
    let (mut cx, mut cy, mut w, mut h) = (0.0, 0.0, 0.0, 0.0);
    let mut kps = [nalgebra::Vector2::zeros(); KEYPOINTS];
    for b in sorted
        .iter()
        .filter(|b| b.iou(&top) > NMS_IOU || **b == top)
    {
        let s = b.score as f64;
        sum += s;
        cx += s * b.cx;
        cy += s * b.cy;
        w += s * b.w;
        h += s * b.h;
        for (acc, kp) in kps.iter_mut().zip(&b.keypoints) {
            *acc += s * kp.coords;
        }
    }
    if sum <= 0.0 {
        return Some(top);
    }
    Some(PalmBox {
        score: top.score,
        cx: cx / sum,
        cy: cy / sum,
        w: w / sum,
        h: h / sum,
        keypoints: kps.map(|k| Point2::from(k / sum)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn anchors_cover_both_grids_in_network_order() {
        let a = anchors();
        assert_eq!(a.len(), ANCHORS);
        assert_eq!(
            a[0],
            Anchor {
                x: 0.5 / 24.0,
                y: 0.5 / 24.0
            }
        );
        assert_eq!(a[1], a[0]);
        assert_eq!(a[2].x, 1.5 / 24.0);
        // The coarse grid starts after 24 × 24 × 2 anchors.
        assert_eq!(
            a[1152],
            Anchor {
                x: 0.5 / 12.0,
                y: 0.5 / 12.0
            }
        );
        assert_eq!(
            a[ANCHORS - 1],
            Anchor {
                x: 11.5 / 12.0,
                y: 11.5 / 12.0
            }
        );
    }

    fn raw_for(anchor: usize, dx: f32, size: f32) -> (Vec<f32>, Vec<f32>) {
        let mut boxes = vec![0.0f32; ANCHORS * COORDS];
        let mut logits = vec![-10.0f32; ANCHORS];
        let b = &mut boxes[anchor * COORDS..(anchor + 1) * COORDS];
        b[0] = dx;
        b[2] = size;
        b[3] = size;
        b[4] = 1.0;
        logits[anchor] = 4.0;
        (boxes, logits)
    }

    #[test]
    fn decoding_adds_the_anchor_and_scales_by_the_input() {
        let a = anchors();
        let (boxes, logits) = raw_for(1152, 19.2, 48.0);
        let mut out = Vec::new();
        decode(&a, &boxes, &logits, 0.5, &mut out);
        assert_eq!(out.len(), 1);
        let p = out[0];
        assert!((p.cx - (0.5 / 12.0 + 0.1)).abs() < 1e-6, "{p:?}");
        assert!((p.w - 0.25).abs() < 1e-6);
        assert!((p.keypoints[0].x - (0.5 / 12.0 + 1.0 / 192.0)).abs() < 1e-9);
        assert!((p.score - sigmoid(4.0)).abs() < 1e-7);
        // Below the threshold nothing comes out; a NaN logit is no palm.
        decode(&a, &boxes, &logits, 0.99, &mut out);
        assert!(out.is_empty());
        let mut nan = logits.clone();
        nan[1152] = f32::NAN;
        decode(&a, &boxes, &nan, 0.5, &mut out);
        assert!(out.is_empty());
    }

    #[test]
    fn overlapping_boxes_merge_by_score_and_distant_ones_do_not() {
        let mk = |score: f32, cx: f64| PalmBox {
            score,
            cx,
            cy: 0.5,
            w: 0.2,
            h: 0.2,
            keypoints: [Point2::new(cx, 0.5); KEYPOINTS],
        };
        let boxes = [mk(0.9, 0.50), mk(0.6, 0.52), mk(0.8, 0.9)];
        let b = best(&boxes).unwrap();
        let want = (0.9 * 0.50 + 0.6 * 0.52) / 1.5;
        assert!((b.cx - want).abs() < 1e-9, "{b:?}");
        assert!((b.keypoints[3].x - want).abs() < 1e-9);
        assert_eq!(b.score, 0.9);
        assert!(best(&[]).is_none());
    }
}
