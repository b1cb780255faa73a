//! The derivative detector (paper, stage 2): where the image changes in time.
//!
//! With a static camera and only the instructor moving, the first time
//! derivative of the video — the absolute difference of consecutive grey
//! frames — is large exactly where the hand (and its arm) moves. The threshold
//! adapts to the clip's sensor noise (a robust noise estimate from the median
//! difference), so a noisy webcam and a clean render need no retuning; a
//! global brightness flicker is removed by subtracting the median difference
//! first. The cleaned motion mask is kept as a short *motion history* (recent
//! motion decays over a few frames), which the fusion uses to tell the moving
//! hand from static skin-coloured things (faces, wooden furniture).
//!
//! Its own candidate is the moving region most likely to be the hand: the
//! largest connected moving region, located at its centroid.

use opencv::core::{self, Mat, Point, Size};
use opencv::imgproc;
use opencv::prelude::*;

use super::skin::{morphology, Components};
use super::{cv, mask_of_size, DetectError};

/// How much the short motion history decays per frame (255 = just moved):
/// about 8 frames of memory.
const HISTORY_DECAY: u8 = 32;
/// The long history forgets in about 4 s at 30 fps: a hand that pauses keeps
/// its "has moved" evidence, a wall or a sofa never gets any.
const LONG_DECAY: u8 = 2;
/// Weight of the long history against the short one.
const LONG_WEIGHT: f64 = 0.5;

/// One moving region, in working-image pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionBlob {
    pub x: f64,
    pub y: f64,
    pub area: i32,
    /// Half the diagonal of its bounding box.
    pub radius: f64,
}

/// Frame-difference detector with an adaptive threshold and motion history.
pub struct MotionDetector {
    /// Threshold in multiples of the noise estimate.
    pub noise_factor: f64,
    /// Absolute floor of the threshold in grey levels.
    pub min_threshold: u8,
    /// Moving regions smaller than this fraction of the image are ignored.
    pub min_area_frac: f64,
    prev: Mat,
    blurred: Mat,
    diff: Mat,
    mask: Mat,
    cleaned: Mat,
    components: Components,
    kernel: Mat,
    history: Vec<u8>,
    long: Vec<u8>,
    last_threshold: u8,
    has_mask: bool,
}

impl MotionDetector {
    pub fn new() -> Result<Self, DetectError> {
        let kernel = cv(
            imgproc::get_structuring_element(
                imgproc::MORPH_ELLIPSE,
                Size::new(3, 3),
                Point::new(-1, -1),
            ),
            "motion kernel",
        )?;
        Ok(Self {
            noise_factor: 5.0,
            min_threshold: 10,
            min_area_frac: 0.0015,
            prev: Mat::default(),
            blurred: Mat::default(),
            diff: Mat::default(),
            mask: Mat::default(),
            cleaned: Mat::default(),
            components: Components::default(),
            kernel,
            history: Vec::new(),
            long: Vec::new(),
            last_threshold: 0,
            has_mask: false,
        })
    }

    /// Recent-motion map of the working image (255 = moved in this frame).
    pub fn history(&self) -> &[u8] {
        &self.history
    }

    /// The grey-level threshold used on the last frame.
    pub fn last_threshold(&self) -> u8 {
        self.last_threshold
    }

    /// Motion evidence (0..1) in a disc, for scoring candidates: the mean
    /// recent motion, or half the mean motion of the last seconds if larger.
    pub fn motion_near(&self, width: usize, x: f64, y: f64, radius: f64) -> f64 {
        let short = disc_mean(&self.history, width, x, y, radius);
        let long = disc_mean(&self.long, width, x, y, radius);
        short.max(LONG_WEIGHT * long)
    }
}

/// Mean of a 0..255 map in a disc, scaled to 0..1.
fn disc_mean(map: &[u8], width: usize, x: f64, y: f64, radius: f64) -> f64 {
    {
        if map.is_empty() || width == 0 {
            return 0.0;
        }
        let height = map.len() / width;
        let r = radius.max(1.0);
        let (x0, x1) = (
            (x - r).floor().max(0.0) as usize,
            ((x + r).ceil() as usize).min(width - 1),
        );
        let (y0, y1) = (
            (y - r).floor().max(0.0) as usize,
            ((y + r).ceil() as usize).min(height - 1),
        );
        let (mut sum, mut n) = (0u64, 0u64);
        for py in y0..=y1 {
            for px in x0..=x1 {
                let (dx, dy) = (px as f64 + 0.5 - x, py as f64 + 0.5 - y);
                if dx * dx + dy * dy <= r * r {
                    sum += map[py * width + px] as u64;
                    n += 1;
                }
            }
        }
        if n == 0 {
            0.0
        } else {
            sum as f64 / (255.0 * n as f64)
        }
    }
}

impl MotionDetector {
    /// Takes the next grey working frame and updates the motion mask and
    /// history. Returns false on the first frame (nothing to compare with).
    pub fn update(&mut self, grey: &Mat) -> Result<bool, DetectError> {
        cv(
            imgproc::gaussian_blur_def(grey, &mut self.blurred, Size::new(3, 3), 0.0),
            "motion: blur",
        )?;
        let (w, h) = (self.blurred.cols(), self.blurred.rows());
        let n = (w * h) as usize;
        if self.prev.rows() != h || self.prev.cols() != w {
            self.blurred
                .copy_to(&mut self.prev)
                .map_err(|e| DetectError::OpenCv("motion: copy", e))?;
            self.history.clear();
            self.history.resize(n, 0);
            self.long.clear();
            self.long.resize(n, 0);
            self.has_mask = false;
            return Ok(false);
        }
        cv(
            core::absdiff(&self.blurred, &self.prev, &mut self.diff),
            "motion: difference",
        )?;
        std::mem::swap(&mut self.prev, &mut self.blurred);

        // Noise and flicker estimate: the median difference of a mostly static
        // scene is the sensor noise plus any global brightness change.
        let d = cv(self.diff.data_bytes(), "motion: difference")?;
        let mut hist = [0u32; 256];
        for &v in d {
            hist[v as usize] += 1;
        }
        let median = percentile(&hist, n as u32, 0.5);
        let mad = percentile(&hist, n as u32, 0.75)
            .saturating_sub(median)
            .max(1);
        let thr = (median as f64 + self.noise_factor * 1.4826 * mad as f64)
            .max(self.min_threshold as f64)
            .min(80.0) as u8;
        self.last_threshold = thr;
        mask_of_size(&mut self.mask, w, h, "motion: mask")?;
        {
            let d = cv(self.diff.data_bytes(), "motion: difference")?;
            let m = cv(self.mask.data_bytes_mut(), "motion: mask")?;
            for (o, &v) in m.iter_mut().zip(d) {
                *o = if v > thr { 255 } else { 0 };
            }
        }
        let mut opened = Mat::default();
        morphology(
            &self.mask,
            &mut opened,
            imgproc::MORPH_OPEN,
            &self.kernel,
            1,
            "motion: opening",
        )?;
        morphology(
            &opened,
            &mut self.cleaned,
            imgproc::MORPH_DILATE,
            &self.kernel,
            2,
            "motion: dilation",
        )?;
        {
            let c = cv(self.cleaned.data_bytes(), "motion: mask")?;
            for ((hv, lv), &m) in self.history.iter_mut().zip(self.long.iter_mut()).zip(c) {
                *hv = if m != 0 {
                    255
                } else {
                    hv.saturating_sub(HISTORY_DECAY)
                };
                *lv = if m != 0 {
                    255
                } else {
                    lv.saturating_sub(LONG_DECAY)
                };
            }
        }
        self.has_mask = true;
        Ok(true)
    }

    /// The largest moving region of the last frame (none on the first frame or
    /// when nothing moved). Computed on demand: the fusion only needs it when
    /// the static detector found nothing, and labelling costs as much as the
    /// rest of the motion detector.
    pub fn largest_blob(&mut self) -> Result<Option<MotionBlob>, DetectError> {
        if !self.has_mask {
            return Ok(None);
        }
        let n = self.history.len();
        let count = self.components.label(&self.cleaned, "motion: components")?;
        let min_area = (self.min_area_frac * n as f64).max(4.0) as i32;
        let mut best: Option<MotionBlob> = None;
        for l in 1..count {
            let stat = |k| self.components.stat(l, k);
            let area = stat(imgproc::CC_STAT_AREA);
            if area < min_area || best.is_some_and(|b| b.area >= area) {
                continue;
            }
            let (bw, bh) = (stat(imgproc::CC_STAT_WIDTH), stat(imgproc::CC_STAT_HEIGHT));
            let (cx, cy) = self.components.centroid(l);
            best = Some(MotionBlob {
                x: cx + 0.5,
                y: cy + 0.5,
                area,
                radius: 0.5 * ((bw * bw + bh * bh) as f64).sqrt(),
            });
        }
        Ok(best)
    }
}

/// The value below which `q` of the `n` counted samples lie.
fn percentile(hist: &[u32; 256], n: u32, q: f64) -> u8 {
    let target = (q * n as f64).ceil() as u32;
    let mut acc = 0u32;
    for (v, &c) in hist.iter().enumerate() {
        acc += c;
        if acc >= target.max(1) {
            return v as u8;
        }
    }
    255
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{Rect, Scalar};

    fn frame_with_square(x: i32) -> Mat {
        let mut m =
            Mat::new_rows_cols_with_default(120, 160, core::CV_8UC1, Scalar::all(90.0)).unwrap();
        imgproc::rectangle(
            &mut m,
            Rect::new(x, 40, 20, 20),
            Scalar::all(200.0),
            -1,
            imgproc::LINE_8,
            0,
        )
        .unwrap();
        m
    }

    #[test]
    fn finds_the_moving_square_and_nothing_when_static() {
        let mut det = MotionDetector::new().unwrap();
        assert!(!det.update(&frame_with_square(30)).unwrap());
        assert!(det.largest_blob().unwrap().is_none());
        assert!(det.update(&frame_with_square(36)).unwrap());
        let b = det.largest_blob().unwrap().expect("motion");
        // A flat square only changes at its leading and trailing edges.
        assert!(
            b.x > 28.0 && b.x < 58.0 && (b.y - 50.0).abs() < 4.0,
            "{b:?}"
        );
        assert!(det.motion_near(160, b.x, b.y, 8.0) > 0.3);
        assert!(det.motion_near(160, 140.0, 100.0, 8.0) < 0.01);
        // Same frame again: no motion now, history decays.
        det.update(&frame_with_square(36)).unwrap();
        assert!(det.largest_blob().unwrap().is_none());
        assert!(det.motion_near(160, b.x, b.y, 8.0) < 1.0);
    }

    #[test]
    fn global_flicker_is_not_motion() {
        let mut det = MotionDetector::new().unwrap();
        let a =
            Mat::new_rows_cols_with_default(120, 160, core::CV_8UC1, Scalar::all(100.0)).unwrap();
        let b =
            Mat::new_rows_cols_with_default(120, 160, core::CV_8UC1, Scalar::all(106.0)).unwrap();
        det.update(&a).unwrap();
        det.update(&b).unwrap();
        assert!(det.largest_blob().unwrap().is_none());
    }

    #[test]
    fn percentile_of_histogram() {
        let mut h = [0u32; 256];
        h[3] = 50;
        h[10] = 50;
        assert_eq!(percentile(&h, 100, 0.5), 3);
        assert_eq!(percentile(&h, 100, 0.75), 10);
    }
}
