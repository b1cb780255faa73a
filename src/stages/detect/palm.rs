//! Palm centre of a skin blob: the widest place near the free end of the arm.
//!
//! A skin mask of a hand usually holds the forearm too, entering from a frame
//! border. The centroid of such a blob lies on the forearm and the plain
//! maximum of the distance transform may too (a forearm close to the camera
//! is as wide as the palm). So the blob is walked from its *free end* back
//! toward the arm's entry, by geodesic distance `g` from the entry: for each
//! level of `g` the widest point (distance to the blob edge, `r`) gives a
//! width profile. From the free end the profile rises over the fingers to the
//! palm, then falls at the wrist. The palm centre is the widest point before
//! the first clear narrowing (width below `WRIST_RATIO` of the widest so
//! far) — or, without a visible wrist, within `MAX_DEPTH_RADII` palm radii
//! of the free end. Its position is refined to sub-pixel by the width-weighted
//! centroid of the disc of radius `r/2` around it.
//!
//! The entry is the frame side the blob touches most (an arm crosses a border
//! broadly; fingertips that graze another border do not count). Blobs that
//! touch no border (a hand whose sleeve covers the arm, a face) have no entry;
//! the widest point is then the palm candidate.
//!
//! Everything here runs on small binary masks (a few hundred pixels wide), in
//! plain Rust so that it is testable without OpenCV.

/// The wrist is where the width falls below this fraction of the palm's.
const WRIST_RATIO: f32 = 0.72;
/// Without a wrist, the palm centre lies at most this many palm radii from the
/// free end (open-hand fingers are about two palm radii long).
const MAX_DEPTH_RADII: f32 = 4.5;
/// Widths below this fraction of the blob's widest point are fingers, not
/// palm (a finger is about a quarter of the palm's width; a forearm close to
/// the camera may be up to twice as wide as the palm).
const PALM_FRACTION: f32 = 0.45;
/// Fewest allowed pixels for the restriction of [`PalmFinder::find`] to apply.
const MIN_ALLOWED_PIXELS: usize = 12;
/// Pixels at least this fraction of the palm radius from the edge form the
/// palm's ridge, whose weighted centre is the palm centre.
const RIDGE_FRACTION: f32 = 0.8;

/// One palm candidate, in mask pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Palm {
    pub x: f64,
    pub y: f64,
    /// Distance from the centre to the blob edge (palm half-width).
    pub radius: f64,
    /// Whether the blob touches the frame border (an arm enters there).
    pub has_entry: bool,
}

/// The blob to search: the pixels of a `width` × `height` label image
/// (row-major) that are `label`, and optionally where the palm may be.
#[derive(Clone, Copy, Debug)]
pub struct Blob<'a> {
    pub labels: &'a [i32],
    pub width: usize,
    pub height: usize,
    pub label: i32,
    /// Non-zero = may hold the palm (e.g. pixels that moved recently); see
    /// [`PalmFinder::find`].
    pub allowed: Option<&'a [u8]>,
}

/// Reusable buffers for the palm search (no allocation per frame once sized).
#[derive(Default)]
pub struct PalmFinder {
    dist: Vec<f32>,
    geo: Vec<f32>,
    queue: std::collections::VecDeque<u32>,
    level_best: Vec<(f32, usize)>,
    crop_labels: Vec<i32>,
    crop_allowed: Vec<u8>,
}

const INF: f32 = f32::MAX;

impl PalmFinder {
    /// Finds the palm of the blob (pixels with `labels[i] == label`; the
    /// others are background). Returns `None` for an empty blob.
    ///
    /// With `allowed` (non-zero = may hold the palm, e.g. pixels that moved
    /// recently), the palm is searched among those pixels only, while widths
    /// and geodesic distances still use the whole blob: a hand touching a
    /// static skin-coloured object merges with it into one blob, and the
    /// object must not become the palm. If too few blob pixels are allowed
    /// (a hand at rest), the restriction is dropped.
    pub fn find(&mut self, blob: Blob<'_>) -> Option<Palm> {
        self.find_window(blob, [true; 4])
    }

    /// [`find`](Self::find) restricted to the blob's bounding box `(x, y, w, h)`
    /// of a `width`-wide label image: the cost then scales with the blob,
    /// not the frame (three blobs of a 720p working image would otherwise
    /// cost three full-frame passes).
    pub fn find_in_box(
        &mut self,
        blob: Blob<'_>,
        bbox: (usize, usize, usize, usize),
    ) -> Option<Palm> {
        let (x0, y0, bw, bh) = bbox;
        let (width, height) = (blob.width, blob.height);
        if bw == 0 || bh == 0 || x0 + bw > width || y0 + bh > height {
            return None;
        }
        let mut crop = std::mem::take(&mut self.crop_labels);
        let mut crop_allowed = std::mem::take(&mut self.crop_allowed);
        crop.clear();
        crop_allowed.clear();
        for y in y0..y0 + bh {
            crop.extend_from_slice(&blob.labels[y * width + x0..y * width + x0 + bw]);
            if let Some(a) = blob.allowed {
                crop_allowed.extend_from_slice(&a[y * width + x0..y * width + x0 + bw]);
            }
        }
        // Only box sides on the frame border can be where an arm enters.
        let sides = [y0 == 0, y0 + bh == height, x0 == 0, x0 + bw == width];
        let cropped = Blob {
            labels: &crop,
            width: bw,
            height: bh,
            label: blob.label,
            allowed: blob.allowed.map(|_| &crop_allowed[..]),
        };
        let palm = self.find_window(cropped, sides);
        self.crop_labels = crop;
        self.crop_allowed = crop_allowed;
        palm.map(|p| Palm {
            x: p.x + x0 as f64,
            y: p.y + y0 as f64,
            ..p
        })
    }

    /// The search on one window; `border` says which sides (top, bottom,
    /// left, right) are the frame's border.
    fn find_window(&mut self, blob: Blob<'_>, border: [bool; 4]) -> Option<Palm> {
        let Blob {
            labels,
            width,
            height,
            label,
            allowed,
        } = blob;
        let n = width * height;
        debug_assert_eq!(labels.len(), n);
        if n == 0 {
            return None;
        }
        self.distance_transform(labels, width, height, label);
        let has_entry = self.geodesic_from_border(labels, width, height, label, border);
        let allowed = allowed.filter(|a| {
            let (mut inside, mut ok) = (0usize, 0usize);
            for (i, &l) in labels.iter().enumerate() {
                if l == label {
                    inside += 1;
                    ok += (a[i] != 0) as usize;
                }
            }
            a.len() == n && ok >= MIN_ALLOWED_PIXELS && ok * 20 >= inside
        });
        let may = |i: usize| allowed.is_none_or(|a| a[i] != 0);

        let (mut best, mut best_r) = (usize::MAX, 0.0f32);
        if has_entry {
            // Widest point per geodesic level.
            let g_max = self
                .geo
                .iter()
                .enumerate()
                .filter(|&(i, &g)| g < INF && may(i))
                .fold(0.0f32, |m, (_, &g)| m.max(g)) as usize;
            self.level_best.clear();
            self.level_best.resize(g_max + 1, (0.0, usize::MAX));
            for i in 0..n {
                let (r, g) = (self.dist[i], self.geo[i]);
                if g < INF && g as usize <= g_max && may(i) && r > self.level_best[g as usize].0 {
                    self.level_best[g as usize] = (r, i);
                }
            }
            // The bounds only apply once the walk has reached palm-like widths:
            // a finger is far narrower than the palm and would stop it early.
            let widest = self.dist.iter().copied().fold(0.0f32, f32::max);
            for level in (0..=g_max).rev() {
                let (r, i) = self.level_best[level];
                if i == usize::MAX {
                    continue;
                }
                let depth = (g_max - level) as f32;
                let in_palm = best_r >= PALM_FRACTION * widest;
                if in_palm && (depth > MAX_DEPTH_RADII * best_r || r < WRIST_RATIO * best_r) {
                    break;
                }
                if r > best_r {
                    best = i;
                    best_r = r;
                }
            }
        } else {
            for (i, &r) in self.dist.iter().enumerate() {
                if r > best_r && may(i) {
                    best = i;
                    best_r = r;
                }
            }
        }
        if best == usize::MAX {
            return None;
        }
        let (cx, cy) = self.refine(labels, width, height, label, best, best_r);
        Some(Palm {
            x: cx,
            y: cy,
            radius: best_r as f64,
            has_entry,
        })
    }

    /// Two-pass chamfer distance to the nearest non-blob pixel or the frame
    /// border, in pixels. Counting the border as edge keeps a forearm cut by
    /// the frame from looking wider than it is.
    fn distance_transform(&mut self, labels: &[i32], w: usize, h: usize, label: i32) {
        let d = &mut self.dist;
        d.clear();
        d.extend(labels.iter().enumerate().map(|(i, &l)| {
            let (x, y) = (i % w, i / w);
            let on_border = x == 0 || y == 0 || x + 1 == w || y + 1 == h;
            match (l == label, on_border) {
                (false, _) => 0.0,
                (true, true) => 1.0,
                (true, false) => INF,
            }
        }));
        let (a, b) = (1.0f32, std::f32::consts::SQRT_2);
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if d[i] <= 1.0 {
                    continue;
                }
                let mut v = d[i];
                if x > 0 {
                    v = v.min(d[i - 1] + a);
                }
                if y > 0 {
                    v = v.min(d[i - w] + a);
                    if x > 0 {
                        v = v.min(d[i - w - 1] + b);
                    }
                    if x + 1 < w {
                        v = v.min(d[i - w + 1] + b);
                    }
                }
                d[i] = v;
            }
        }
        for y in (0..h).rev() {
            for x in (0..w).rev() {
                let i = y * w + x;
                if d[i] <= 1.0 {
                    continue;
                }
                let mut v = d[i];
                if x + 1 < w {
                    v = v.min(d[i + 1] + a);
                }
                if y + 1 < h {
                    v = v.min(d[i + w] + a);
                    if x + 1 < w {
                        v = v.min(d[i + w + 1] + b);
                    }
                    if x > 0 {
                        v = v.min(d[i + w - 1] + b);
                    }
                }
                d[i] = v;
            }
        }
        // Pixels never reached (a blob covering the whole mask) are as wide as the mask.
        let cap = (w.max(h)) as f32;
        for v in d.iter_mut() {
            if *v == INF {
                *v = cap;
            }
        }
    }

    /// Breadth-first geodesic distance inside the blob from its border pixels.
    /// Returns whether the blob touches the border at all.
    fn geodesic_from_border(
        &mut self,
        labels: &[i32],
        w: usize,
        h: usize,
        label: i32,
        border: [bool; 4],
    ) -> bool {
        let g = &mut self.geo;
        g.clear();
        g.resize(w * h, INF);
        self.queue.clear();
        let seed = |i: usize, g: &mut Vec<f32>, q: &mut std::collections::VecDeque<u32>| {
            if labels[i] == label && g[i] == INF {
                g[i] = 0.0;
                q.push_back(i as u32);
            }
        };
        // Seed from the border side the blob touches most: the arm's entry.
        let count =
            |it: &mut dyn Iterator<Item = usize>| it.filter(|&i| labels[i] == label).count();
        let mut sides = [
            count(&mut (0..w)),
            count(&mut (0..w).map(|x| (h - 1) * w + x)),
            count(&mut (0..h).map(|y| y * w)),
            count(&mut (0..h).map(|y| y * w + w - 1)),
        ];
        for (c, &b) in sides.iter_mut().zip(&border) {
            if !b {
                *c = 0;
            }
        }
        let (side, &most) = sides
            .iter()
            .enumerate()
            .max_by_key(|(_, &c)| c)
            .unwrap_or((0, &0));
        if most > 0 {
            match side {
                0 => (0..w).for_each(|x| seed(x, g, &mut self.queue)),
                1 => (0..w).for_each(|x| seed((h - 1) * w + x, g, &mut self.queue)),
                2 => (0..h).for_each(|y| seed(y * w, g, &mut self.queue)),
                _ => (0..h).for_each(|y| seed(y * w + w - 1, g, &mut self.queue)),
            }
        }
        if self.queue.is_empty() {
            return false;
        }
        // 8-connected BFS; diagonal steps counted as 1 keep it a BFS (the error is
        // a bounded factor, harmless for "which end is free").
        while let Some(i) = self.queue.pop_front() {
            let i = i as usize;
            let (x, y) = (i % w, i / w);
            let next = g[i] + 1.0;
            for dy in -1i32..=1 {
                for dx in -1i32..=1 {
                    if dx == 0 && dy == 0 {
                        continue;
                    }
                    let (nx, ny) = (x as i32 + dx, y as i32 + dy);
                    if nx < 0 || ny < 0 || nx >= w as i32 || ny >= h as i32 {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if labels[j] == label && g[j] == INF {
                        g[j] = next;
                        self.queue.push_back(j as u32);
                    }
                }
            }
        }
        true
    }

    /// Centre of the distance ridge around `best` (pixels within `r` of it and
    /// at least [`RIDGE_FRACTION`] as wide), weighted by how far they rise above
    /// that floor: the middle of the palm, at sub-pixel precision, moving
    /// smoothly instead of in whole-pixel steps.
    fn refine(
        &self,
        labels: &[i32],
        w: usize,
        h: usize,
        label: i32,
        best: usize,
        r: f32,
    ) -> (f64, f64) {
        let (bx, by) = ((best % w) as i64, (best / w) as i64);
        let rr = (0.6 * r).max(1.0);
        let floor = RIDGE_FRACTION * r;
        let ri = rr.ceil() as i64;
        let (mut sx, mut sy, mut sw) = (0.0f64, 0.0f64, 0.0f64);
        for y in (by - ri).max(0)..=(by + ri).min(h as i64 - 1) {
            for x in (bx - ri).max(0)..=(bx + ri).min(w as i64 - 1) {
                let (dx, dy) = ((x - bx) as f32, (y - by) as f32);
                let i = y as usize * w + x as usize;
                if dx * dx + dy * dy <= rr * rr && labels[i] == label {
                    // Only the ridge counts: the palm's distance map is flat along
                    // its long axis, and its single highest pixel leans toward
                    // whichever end (finger roots, thumb) happens to be wider.
                    let wgt = (self.dist[i] - floor).max(0.0) as f64;
                    sx += wgt * x as f64;
                    sy += wgt * y as f64;
                    sw += wgt;
                }
            }
        }
        if sw > 0.0 {
            (sx / sw + 0.5, sy / sw + 0.5)
        } else {
            (bx as f64 + 0.5, by as f64 + 0.5)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A mask with a palm disc, fingers above it and a forearm from the bottom.
    fn hand_mask(w: usize, h: usize, cx: f64, cy: f64, r: f64, arm_half: f64) -> Vec<i32> {
        let mut m = vec![0i32; w * h];
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = (x as f64 + 0.5, y as f64 + 0.5);
                let palm = (fx - cx).powi(2) + (fy - cy).powi(2) <= r * r;
                let arm = (fx - cx).abs() <= arm_half && fy >= cy;
                let fingers = (0..4).any(|k| {
                    let fxk = cx - 0.75 * r + 0.5 * r * k as f64;
                    (fx - fxk).abs() <= 0.18 * r && fy < cy && fy >= cy - 2.6 * r
                });
                if palm || arm || fingers {
                    m[y * w + x] = 1;
                }
            }
        }
        m
    }

    /// Blob `label` of the `w` × `h` label image `m`, with no motion given.
    fn blob(m: &[i32], w: usize, h: usize, label: i32) -> Blob<'_> {
        Blob {
            labels: m,
            width: w,
            height: h,
            label,
            allowed: None,
        }
    }

    /// The palm of blob `label` found with no motion given.
    fn palm(m: &[i32], w: usize, h: usize, label: i32) -> Palm {
        PalmFinder::default().find(blob(m, w, h, label)).unwrap()
    }

    /// Asserts that `p` is less than `dx`, `dy` away from `(x, y)`.
    #[track_caller]
    fn assert_near(p: &Palm, (x, y): (f64, f64), (dx, dy): (f64, f64)) {
        assert!((p.x - x).abs() < dx && (p.y - y).abs() < dy, "{p:?}");
    }

    #[test]
    fn palm_not_forearm_when_arm_enters_from_bottom() {
        let (w, h) = (160, 120);
        // The forearm is as wide as the palm: the plain distance maximum is ambiguous.
        let m = hand_mask(w, h, 70.0, 45.0, 12.0, 11.5);
        let p = palm(&m, w, h, 1);
        assert!(p.has_entry);
        assert_near(&p, (70.0, 45.0), (2.0, 3.0));
    }

    #[test]
    fn blob_without_entry_uses_widest_point() {
        let (w, h) = (100, 100);
        let mut m = vec![0i32; w * h];
        for y in 30..60 {
            for x in 20..80 {
                let inside_disc =
                    ((x as f64 - 40.0).powi(2) + (y as f64 - 45.0).powi(2)).sqrt() < 14.0;
                if inside_disc || (y > 40 && y < 50) {
                    m[y * w + x] = 2;
                }
            }
        }
        let p = palm(&m, w, h, 2);
        assert!(!p.has_entry);
        assert_near(&p, (40.5, 45.5), (2.0, 2.0));
    }

    #[test]
    fn static_object_touching_the_hand_is_not_the_palm() {
        let (w, h) = (160, 120);
        let mut m = hand_mask(w, h, 60.0, 50.0, 10.0, 6.0);
        // A wide static block touching the palm on its right.
        for y in 35..75 {
            for x in 70..120 {
                m[y * w + x] = 1;
            }
        }
        let moved: Vec<u8> = (0..w * h).map(|i| u8::from(i % w < 71)).collect();
        let free = palm(&m, w, h, 1);
        assert!(free.x > 80.0, "without motion the block wins: {free:?}");
        let p = PalmFinder::default()
            .find(Blob {
                allowed: Some(&moved),
                ..blob(&m, w, h, 1)
            })
            .unwrap();
        assert_near(&p, (60.0, 50.0), (4.0, 4.0));
    }

    #[test]
    fn bounding_box_search_equals_full_search() {
        let (w, h) = (160, 120);
        let m = hand_mask(w, h, 70.0, 45.0, 12.0, 8.0);
        let full = palm(&m, w, h, 1);
        let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
        for (i, &l) in m.iter().enumerate() {
            if l == 1 {
                x0 = x0.min(i % w);
                x1 = x1.max(i % w);
                y0 = y0.min(i / w);
                y1 = y1.max(i / w);
            }
        }
        let boxed = PalmFinder::default()
            .find_in_box(blob(&m, w, h, 1), (x0, y0, x1 - x0 + 1, y1 - y0 + 1))
            .unwrap();
        assert!(
            (full.x - boxed.x).abs() < 1e-9 && (full.y - boxed.y).abs() < 1e-9,
            "{full:?} vs {boxed:?}"
        );
        assert_eq!(full.has_entry, boxed.has_entry);
    }

    #[test]
    fn empty_blob_gives_none() {
        let m = vec![0i32; 50 * 40];
        assert!(PalmFinder::default().find(blob(&m, 50, 40, 1)).is_none());
    }

    #[test]
    fn sub_pixel_centre_moves_smoothly() {
        let (w, h) = (160, 120);
        let mut f = PalmFinder::default();
        let mut last = None;
        for k in 0..10 {
            let cx = 60.0 + 0.3 * k as f64;
            let m = hand_mask(w, h, cx, 50.0, 12.0, 7.0);
            let p = f.find(blob(&m, w, h, 1)).unwrap();
            assert!((p.x - cx).abs() < 1.5, "{k}: {p:?}");
            if let Some(prev) = last {
                let step: f64 = p.x - prev;
                assert!(step.abs() < 1.5, "jump {step}");
            }
            last = Some(p.x);
        }
    }
}
