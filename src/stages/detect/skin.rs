//! The built-in static detector: skin colour with per-video adaptation.
//!
//! OpenCV ships no hand cascade and mimic ships no third-party model, so the
//! default static detector needs no model file. Pixels are classified in the
//! chroma plane (Cr, Cb) of YCrCb, where skin of every tone clusters tightly
//! and brightness matters little. The classifier is a Gaussian in (Cr, Cb)
//! that starts as a broad prior covering human skin and then *adapts to this
//! video*: pixels inside each confident palm detection update its mean and
//! covariance (with forgetting), so near-skin backgrounds that differ from
//! this person's skin fall out of the mask as the clip goes on. The
//! adaptation is bounded — the model can tighten and move within the prior,
//! never grow past it — so one wrong detection cannot teach it a wall.
//!
//! Skin-coloured *background* (wooden furniture, a beige wall, mostly a still
//! face) is removed by a per-pixel static-skin memory: a pixel that stays
//! skin-coloured without motion for [`STATIC_FRAMES`] frames is masked until
//! motion wears the memory down again (hysteresis, so an arm sweeping past a
//! cabinet does not bring the cabinet back). The tracked palm's own
//! neighbourhood is exempt, so a hand that pauses is not eaten.
//!
//! Skin pixels are cleaned morphologically and split into blobs; each blob's
//! palm centre comes from [`super::palm::PalmFinder`].

use opencv::core::{self, Mat, Point, Size};
use opencv::imgproc;
use opencv::prelude::*;

use super::face::{self, Face};
use super::palm::{Blob, Palm, PalmFinder};
use super::{cv, mask_of_size, DetectError};

/// Frames between refreshes of the tabulated skin model.
const LUT_REFRESH_FRAMES: u32 = 4;
/// Frames of motionless skin colour after which a pixel counts as background.
pub const STATIC_FRAMES: u8 = 30;
/// How much one frame with motion wears down the static-skin memory.
const STATIC_WEAR: u8 = 3;
/// The protect disc's radius in tracked-hand radii (set by the caller).
pub const PROTECT_RADII: f64 = 1.5;
/// Skin connected to the tracked hand within this many tracked radii
/// (geodesic, from the protect disc) is exempt from static suppression: the
/// whole hand and wrist even when the track sits on a fingertip (the palm
/// centre is ~12 finger half-widths from it), not a whole skin-coloured
/// cupboard the hand touches. Measured on the dev clips (smooth median %):
/// coderenko_hand, whose still palm was erased (p90 21 % without the
/// flood), is fixed from 4 radii on (p90 6.7–7.1 %); huytung_volctl gives
/// 7.6 / 7.3 / 7.3 / 6.4 % at 4 / 8 / 12 / 16; temuge_cam0_test has 3.1 %
/// of its frames off by > 5 % at 4 radii and without the flood, 5.0 % from
/// 8 on (a forearm kept while the hand is cut off at the wrist).
const CONNECTED_KEEP_RADII: f64 = 16.0;

/// A skin-colour model: Gaussian in (Cr, Cb), adapted per video.
#[derive(Clone, Debug, PartialEq)]
pub struct SkinModel {
    mean: [f64; 2],
    cov: [[f64; 2]; 2],
    inv: [[f64; 2]; 2],
    /// Mahalanobis² below which a pixel is skin.
    pub threshold: f64,
    /// Weight of one update (exponential forgetting).
    pub rate: f64,
}

/// Prior: centre and spread of human skin in (Cr, Cb) over tones and lighting
/// (surveys of YCrCb skin models put the box near Cr 133–173, Cb 77–127).
const PRIOR_MEAN: [f64; 2] = [150.0, 110.0];
const PRIOR_SIGMA: [f64; 2] = [9.0, 10.0];
/// Skin is *saturated* toward red: white walls, desks and shirts under warm
/// light sit near neutral chroma (Cr ≈ Cb ≈ 128) and would otherwise pass the
/// Gaussian's tail. Measured on the dev clips: hands and faces Cr − Cb ≈ 28–45;
/// a white shirt ≈ 5, white walls 11–14, a cream ceiling ≈ 17.
const MIN_CR_MINUS_CB: f64 = 20.0;
const MIN_CR: f64 = 136.0;
/// The adapted model never gets narrower than this (sensor noise, shading).
const MIN_SIGMA: f64 = 3.5;
/// Luma outside this range leaves chroma meaningless (shadow, blown highlights).
const Y_MIN: u8 = 45;
const Y_MAX: u8 = 250;

impl Default for SkinModel {
    fn default() -> Self {
        let cov = [[PRIOR_SIGMA[0].powi(2), 0.0], [0.0, PRIOR_SIGMA[1].powi(2)]];
        Self {
            mean: PRIOR_MEAN,
            cov,
            inv: invert(cov),
            threshold: 6.0,
            rate: 0.1,
        }
    }
}

#[inline]
fn in_gate(cr: f64, cb: f64) -> bool {
    cr >= MIN_CR && cr - cb >= MIN_CR_MINUS_CB
}

fn invert(c: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
    let det = c[0][0] * c[1][1] - c[0][1] * c[1][0];
    [
        [c[1][1] / det, -c[0][1] / det],
        [-c[1][0] / det, c[0][0] / det],
    ]
}

impl SkinModel {
    pub fn mean(&self) -> [f64; 2] {
        self.mean
    }

    /// Squared Mahalanobis distance of a chroma pair from the model.
    #[inline]
    pub fn is_skin(&self, cr: f64, cb: f64) -> bool {
        in_gate(cr, cb) && self.distance2(cr, cb) < self.threshold
    }

    #[inline]
    pub fn distance2(&self, cr: f64, cb: f64) -> f64 {
        let (a, b) = (cr - self.mean[0], cb - self.mean[1]);
        a * a * self.inv[0][0] + 2.0 * a * b * self.inv[0][1] + b * b * self.inv[1][1]
    }

    /// Squared Mahalanobis distance under the fixed prior (the adaptation's fence).
    #[inline]
    fn prior_distance2(cr: f64, cb: f64) -> f64 {
        ((cr - PRIOR_MEAN[0]) / PRIOR_SIGMA[0]).powi(2)
            + ((cb - PRIOR_MEAN[1]) / PRIOR_SIGMA[1]).powi(2)
    }

    /// Adapts the model toward the chroma samples of a confident palm.
    /// Samples far from the prior are ignored; too few samples change nothing.
    pub fn adapt(&mut self, samples: &[[u8; 2]]) {
        let mut n = 0.0;
        let (mut s0, mut s1) = (0.0, 0.0);
        let (mut s00, mut s01, mut s11) = (0.0, 0.0, 0.0);
        for &[cr, cb] in samples {
            let (cr, cb) = (cr as f64, cb as f64);
            if !in_gate(cr, cb) || Self::prior_distance2(cr, cb) > 6.0 {
                continue;
            }
            n += 1.0;
            s0 += cr;
            s1 += cb;
            s00 += cr * cr;
            s01 += cr * cb;
            s11 += cb * cb;
        }
        if n < 20.0 {
            return;
        }
        let m = [s0 / n, s1 / n];
        let c = [
            [s00 / n - m[0] * m[0], s01 / n - m[0] * m[1]],
            [s01 / n - m[0] * m[1], s11 / n - m[1] * m[1]],
        ];
        let r = self.rate;
        for ((mean, row), (mi, ci)) in self
            .mean
            .iter_mut()
            .zip(self.cov.iter_mut())
            .zip(m.iter().zip(&c))
        {
            *mean = (1.0 - r) * *mean + r * mi;
            for (v, cv) in row.iter_mut().zip(ci) {
                *v = (1.0 - r) * *v + r * cv;
            }
        }
        // Bound the spread: not narrower than noise, not wider than the prior.
        for (i, &prior_sigma) in PRIOR_SIGMA.iter().enumerate() {
            self.cov[i][i] = self.cov[i][i].clamp(MIN_SIGMA * MIN_SIGMA, prior_sigma * prior_sigma);
        }
        let max_cross = 0.95 * (self.cov[0][0] * self.cov[1][1]).sqrt();
        self.cov[0][1] = self.cov[0][1].clamp(-max_cross, max_cross);
        self.cov[1][0] = self.cov[0][1];
        self.inv = invert(self.cov);
    }
}

/// Marks in `keep` (non-zero) the skin pixels of `mask` (`width` wide,
/// non-zero = skin) inside the disc `(x, y, r)` and those 8-connected to them
/// within `limit` steps beyond it. `queue` is scratch space.
pub fn flood_from_disc(
    mask: &[u8],
    width: usize,
    disc: (f64, f64, f64),
    limit: f64,
    keep: &mut [u8],
    queue: &mut Vec<u32>,
) {
    if width == 0 || keep.len() != mask.len() {
        return;
    }
    let height = mask.len() / width;
    queue.clear();
    for i in disc_pixels(width, height, disc) {
        if mask[i] != 0 {
            // 1 = seed; a pixel k steps out holds k + 1 (saturating).
            keep[i] = 1;
            queue.push(i as u32);
        }
    }
    let limit = limit.clamp(0.0, 254.0) as u8;
    let mut head = 0;
    while head < queue.len() {
        let i = queue[head] as usize;
        head += 1;
        let step = keep[i];
        if step > limit {
            continue;
        }
        let (x, y) = (i % width, i / width);
        for ny in y.saturating_sub(1)..(y + 2).min(height) {
            for nx in x.saturating_sub(1)..(x + 2).min(width) {
                let j = ny * width + nx;
                if mask[j] != 0 && keep[j] == 0 {
                    keep[j] = step + 1;
                    queue.push(j as u32);
                }
            }
        }
    }
}

/// Sets `out` (`width` wide) to 255 inside the disc, where `mask` (same
/// size) is non-zero if given.
fn mark_disc(mask: Option<&[u8]>, width: usize, disc: (f64, f64, f64), out: &mut [u8]) {
    if width == 0 || mask.is_some_and(|m| m.len() != out.len()) {
        return;
    }
    let height = out.len() / width;
    for i in disc_pixels(width, height, disc) {
        if mask.is_none_or(|m| m[i] != 0) {
            out[i] = 255;
        }
    }
}

/// The indices, row by row, of the pixels of a `width` x `height` image
/// whose centres lie in the disc `(x, y, r)`.
fn disc_pixels(
    width: usize,
    height: usize,
    (cx, cy, r): (f64, f64, f64),
) -> impl Iterator<Item = usize> {
    let x0 = (cx - r).floor().max(0.0) as usize;
    let x1 = ((cx + r).ceil().max(0.0) as usize).min(width);
    let y0 = (cy - r).floor().max(0.0) as usize;
    let y1 = ((cy + r).ceil().max(0.0) as usize).min(height);
    (y0..y1).flat_map(move |y| {
        (x0..x1).filter_map(move |x| {
            let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
            (dx * dx + dy * dy <= r * r).then_some(y * width + x)
        })
    })
}

/// One skin blob with its palm candidate, in working-image pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SkinBlob {
    pub label: i32,
    pub area: i32,
    pub palm: Palm,
}

/// Skin-colour hand detector on the small working image.
pub struct SkinDetector {
    pub model: SkinModel,
    /// Blobs smaller than this fraction of the image are noise.
    pub min_area_frac: f64,
    /// At most this many (largest) blobs become candidates.
    pub max_blobs: usize,
    ycrcb: Mat,
    mask: Mat,
    cleaned: Mat,
    components: Components,
    open_kernel: Mat,
    close_kernel: Mat,
    label_buf: Vec<i32>,
    palm: PalmFinder,
    blobs: Vec<SkinBlob>,
    samples: Vec<[u8; 2]>,
    static_count: Vec<u8>,
    /// Skin verdict per (Cr, Cb), 255 = skin, and frames since it was built.
    lut: Vec<u8>,
    lut_age: u32,
    /// Pixels that may hold the palm: moved recently, or near the tracked hand.
    allowed: Vec<u8>,
    /// Skin connected to the tracked hand (exempt from static suppression).
    keep: Vec<u8>,
    /// Last frame's `keep` (the tracked hand's pixels then).
    member: Vec<u8>,
    /// Skin the flood may cross: not yet static, or part of the hand before.
    passable: Vec<u8>,
    queue: Vec<u32>,
    /// The faces of the last call that held enough skin to be masked.
    faces: Vec<Face>,
}

impl SkinDetector {
    pub fn new() -> Result<Self, DetectError> {
        let ellipse = |k| {
            imgproc::get_structuring_element(
                imgproc::MORPH_ELLIPSE,
                Size::new(k, k),
                Point::new(-1, -1),
            )
        };
        Ok(Self {
            model: SkinModel::default(),
            min_area_frac: 0.002,
            max_blobs: 3,
            ycrcb: Mat::default(),
            mask: Mat::default(),
            cleaned: Mat::default(),
            components: Components::default(),
            open_kernel: cv(ellipse(3), "skin kernel")?,
            close_kernel: cv(ellipse(3), "skin kernel")?,
            label_buf: Vec::new(),
            palm: PalmFinder::default(),
            blobs: Vec::new(),
            samples: Vec::new(),
            static_count: Vec::new(),
            lut: vec![0; 256 * 256],
            lut_age: 0,
            allowed: Vec::new(),
            keep: Vec::new(),
            member: Vec::new(),
            passable: Vec::new(),
            queue: Vec::new(),
            faces: Vec::new(),
        })
    }

    /// The cleaned skin mask of the last call (255 = skin), for overlays and tests.
    pub fn cleaned_mask(&self) -> &Mat {
        &self.cleaned
    }

    /// The faces masked in the last call (cascade hits with enough skin).
    pub fn faces(&self) -> &[Face] {
        &self.faces
    }

    /// The blobs of the last call.
    pub fn blobs(&self) -> &[SkinBlob] {
        &self.blobs
    }

    /// Labels of the last call's blobs (0 = background).
    pub fn labels(&self) -> &[i32] {
        &self.label_buf
    }

    /// Classifies the working image and returns its largest skin blobs with
    /// palms. `motion` is the motion history of the same image (may be empty);
    /// `protect` a disc (x, y, r in working pixels) exempt from static-skin
    /// suppression: the tracked hand. Still skin inside `faces` is removed.
    pub fn detect(
        &mut self,
        small_bgr: &Mat,
        motion: &[u8],
        protect: Option<(f64, f64, f64)>,
        faces: &[Face],
    ) -> Result<&[SkinBlob], DetectError> {
        cv(
            imgproc::cvt_color(small_bgr, &mut self.ycrcb, imgproc::COLOR_BGR2YCrCb, 0),
            "skin: colour conversion",
        )?;
        let (w, h) = (self.ycrcb.cols(), self.ycrcb.rows());
        mask_of_size(&mut self.mask, w, h, "skin: mask")?;
        {
            let src = cv(self.ycrcb.data_bytes(), "skin: pixels")?;
            let dst = cv(self.mask.data_bytes_mut(), "skin: mask")?;
            // The model changes slowly (a few % per confident frame), so its
            // verdict per (Cr, Cb) pair is tabulated and refreshed every few
            // frames instead of evaluating the Gaussian per pixel.
            if self.lut_age == 0 || self.lut_age >= LUT_REFRESH_FRAMES {
                for cr in 0..256usize {
                    for cb in 0..256usize {
                        self.lut[cr * 256 + cb] =
                            u8::from(self.model.is_skin(cr as f64, cb as f64)) * 255;
                    }
                }
                self.lut_age = 0;
            }
            self.lut_age += 1;
            let lut = &self.lut;
            for (px, out) in src.chunks_exact(3).zip(dst.iter_mut()) {
                let y = px[0];
                *out = if (Y_MIN..=Y_MAX).contains(&y) {
                    lut[(px[1] as usize) << 8 | px[2] as usize]
                } else {
                    0
                };
            }
            self.faces.clear();
            face::suppress(faces, dst, w as usize, motion, &mut self.faces);
            let n = (w * h) as usize;
            if self.static_count.len() != n {
                self.static_count.clear();
                self.static_count.resize(n, 0);
            }
            self.allowed.clear();
            if motion.len() == n {
                let wu = w as usize;
                self.allowed
                    .extend(motion.iter().map(|&m| u8::from(m != 0)));
                if let Some(disc) = protect {
                    mark_disc(None, wu, disc, &mut self.allowed);
                }
                // The tracked hand and the skin connected to it are not
                // static background: a still palm next to a moving finger is
                // still the hand. Membership is carried from frame to frame,
                // and static skin can only join while it is not yet static:
                // a face or a cupboard the hand touches later stays
                // background, a palm tracked since it arrived stays hand.
                std::mem::swap(&mut self.keep, &mut self.member);
                self.keep.clear();
                self.keep.resize(n, 0);
                if self.member.len() != n {
                    self.member.clear();
                    self.member.resize(n, 0);
                }
                if let Some((px, py, pr)) = protect {
                    let limit = CONNECTED_KEEP_RADII * pr / PROTECT_RADII;
                    self.passable.clear();
                    self.passable
                        .extend(dst.iter().zip(&self.static_count).zip(&self.member).map(
                            |((&s, &c), &m)| {
                                u8::from(s != 0 && (c < STATIC_FRAMES || m != 0)) * 255
                            },
                        ));
                    // The disc itself is always the hand (as before the flood).
                    mark_disc(Some(dst), wu, (px, py, pr), &mut self.passable);
                    flood_from_disc(
                        &self.passable,
                        wu,
                        (px, py, pr),
                        limit,
                        &mut self.keep,
                        &mut self.queue,
                    );
                }
                for (i, ((out, count), &keep)) in dst
                    .iter_mut()
                    .zip(self.static_count.iter_mut())
                    .zip(&self.keep)
                    .enumerate()
                {
                    if motion[i] != 0 {
                        *count = count.saturating_sub(STATIC_WEAR);
                    } else if *out != 0 {
                        *count = count.saturating_add(1);
                    }
                    if *out != 0 && *count >= STATIC_FRAMES && keep == 0 {
                        *out = 0;
                    }
                }
            }
        }
        let mut opened = Mat::default();
        morphology(
            &self.mask,
            &mut opened,
            imgproc::MORPH_OPEN,
            &self.open_kernel,
            1,
            "skin: opening",
        )?;
        morphology(
            &opened,
            &mut self.cleaned,
            imgproc::MORPH_CLOSE,
            &self.close_kernel,
            1,
            "skin: closing",
        )?;
        let n = self.components.label(&self.cleaned, "skin: components")?;
        self.label_buf.clear();
        self.label_buf.extend_from_slice(cv(
            self.components.labels.data_typed::<i32>(),
            "skin: labels",
        )?);

        let min_area = (self.min_area_frac * (w * h) as f64).max(4.0) as i32;
        let mut by_area: Vec<(i32, i32)> = (1..n)
            .filter_map(|l| {
                let area = self.components.stat(l, imgproc::CC_STAT_AREA);
                (area >= min_area).then_some((area, l))
            })
            .collect();
        by_area.sort_unstable_by(|a, b| b.cmp(a));
        self.blobs.clear();
        for &(area, label) in by_area.iter().take(self.max_blobs) {
            let allowed = (self.allowed.len() == self.label_buf.len()).then_some(&self.allowed[..]);
            let stat = |k| self.components.stat(label, k).max(0) as usize;
            let bbox = (
                stat(imgproc::CC_STAT_LEFT),
                stat(imgproc::CC_STAT_TOP),
                stat(imgproc::CC_STAT_WIDTH),
                stat(imgproc::CC_STAT_HEIGHT),
            );
            let blob = Blob {
                labels: &self.label_buf,
                width: w as usize,
                height: h as usize,
                label,
                allowed,
            };
            if let Some(palm) = self.palm.find_in_box(blob, bbox) {
                self.blobs.push(SkinBlob { label, area, palm });
            }
        }
        Ok(&self.blobs)
    }

    /// Feeds the chroma of skin pixels around a confident palm back into the
    /// model (per-video adaptation). Coordinates in working pixels.
    /// Pixels inside the last call's faces are not samples: a hand in front
    /// of a face drags face pixels into its moving region, and a model
    /// taught a face loses the hand (on huytung_volctl, before the in-face
    /// appearance penalty, the mean drifted from Cr 152 to 157 and the
    /// washed-out hand left the mask; with the penalty the dev clips are
    /// the same with or without this).
    pub fn adapt_at(&mut self, x: f64, y: f64, radius: f64) -> Result<(), DetectError> {
        let (w, h) = (self.ycrcb.cols() as i64, self.ycrcb.rows() as i64);
        if w == 0 || h == 0 {
            return Ok(());
        }
        let src = cv(self.ycrcb.data_bytes(), "skin: pixels")?;
        let mask = cv(self.cleaned.data_bytes(), "skin: mask")?;
        self.samples.clear();
        let r = radius.max(1.0);
        let (x0, x1) = (
            ((x - r).floor() as i64).max(0),
            ((x + r).ceil() as i64).min(w - 1),
        );
        let (y0, y1) = (
            ((y - r).floor() as i64).max(0),
            ((y + r).ceil() as i64).min(h - 1),
        );
        for py in y0..=y1 {
            for px in x0..=x1 {
                let (dx, dy) = (px as f64 + 0.5 - x, py as f64 + 0.5 - y);
                let i = (py * w + px) as usize;
                if dx * dx + dy * dy <= r * r
                    && mask[i] != 0
                    && !self
                        .faces
                        .iter()
                        .any(|f| f.contains(px as f64 + 0.5, py as f64 + 0.5))
                {
                    self.samples.push([src[3 * i + 1], src[3 * i + 2]]);
                }
            }
        }
        let samples = std::mem::take(&mut self.samples);
        self.model.adapt(&samples);
        self.samples = samples;
        Ok(())
    }
}

/// The connected components of a mask (8-connected) with their statistics
/// and centroids, in buffers reused from frame to frame.
#[derive(Default)]
pub(super) struct Components {
    pub labels: Mat,
    stats: Mat,
    centroids: Mat,
}

impl Components {
    /// Labels `mask`; returns the number of labels, the background's included.
    pub(super) fn label(&mut self, mask: &Mat, what: &'static str) -> Result<i32, DetectError> {
        cv(
            imgproc::connected_components_with_stats(
                mask,
                &mut self.labels,
                &mut self.stats,
                &mut self.centroids,
                8,
                core::CV_32S,
            ),
            what,
        )
    }

    /// Statistic `k` (an `imgproc::CC_STAT_*`) of component `label`; 0 if
    /// there is no such component.
    pub(super) fn stat(&self, label: i32, k: i32) -> i32 {
        self.stats.at_2d::<i32>(label, k).copied().unwrap_or(0)
    }

    /// The centroid of component `label` (`(0, 0)` if there is none).
    pub(super) fn centroid(&self, label: i32) -> (f64, f64) {
        let at = |c| {
            self.centroids
                .at_2d::<f64>(label, c)
                .copied()
                .unwrap_or(0.0)
        };
        (at(0), at(1))
    }
}

/// `iterations` of the morphological operation `op` (an `imgproc::MORPH_*`)
/// on the mask `src` into `dst`, as the detectors clean their masks: the
/// kernel centred on each pixel and OpenCV's default border value, so the
/// frame edge neither grows nor erodes a blob.
pub(super) fn morphology(
    src: &Mat,
    dst: &mut Mat,
    op: i32,
    kernel: &Mat,
    iterations: i32,
    what: &'static str,
) -> Result<(), DetectError> {
    let border_value = imgproc::morphology_default_border_value().unwrap_or_default();
    cv(
        imgproc::morphology_ex(
            src,
            dst,
            op,
            kernel,
            Point::new(-1, -1),
            iterations,
            core::BORDER_CONSTANT,
            border_value,
        ),
        what,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prior_accepts_typical_skin_and_rejects_blue_and_grey() {
        let m = SkinModel::default();
        // Light and darker skin tones (BGR → YCrCb computed offline).
        assert!(m.is_skin(150.0, 110.0));
        assert!(m.is_skin(156.0, 104.0));
        assert!(m.is_skin(143.0, 114.0));
        // A cream ceiling in daylight.
        assert!(!m.is_skin(135.5, 118.8));
        // Neutral grey (Cr = Cb = 128), a white shirt in warm light, sky blue.
        assert!(!m.is_skin(128.0, 128.0));
        assert!(!m.is_skin(132.0, 126.5));
        assert!(!m.is_skin(110.0, 160.0));
    }

    #[test]
    fn adaptation_moves_toward_this_skin_but_stays_in_the_prior() {
        let mut m = SkinModel::default();
        let skin: Vec<[u8; 2]> = (0..200)
            .map(|i| [156 + (i % 3) as u8, 104 + (i % 2) as u8])
            .collect();
        for _ in 0..100 {
            m.adapt(&skin);
        }
        assert!((m.mean()[0] - 157.0).abs() < 1.0 && (m.mean()[1] - 104.5).abs() < 1.0);
        // A beige wall a little off this person's skin is now outside the model.
        assert!(!m.is_skin(144.0, 115.0));
        // Samples far outside the prior (a blue shirt) are ignored.
        let before = m.clone();
        let blue: Vec<[u8; 2]> = vec![[100, 170]; 200];
        m.adapt(&blue);
        assert_eq!(m, before);
    }

    #[test]
    fn too_few_samples_change_nothing() {
        let mut m = SkinModel::default();
        let before = m.clone();
        m.adapt(&[[150, 110]; 5]);
        assert_eq!(m, before);
    }

    /// A BGR image from a YCrCb painter (skin = Y 150, Cr 150, Cb 110).
    fn scene(w: i32, h: i32, skin: impl Fn(i32, i32) -> bool) -> Mat {
        let mut ycc =
            Mat::new_rows_cols_with_default(h, w, core::CV_8UC3, core::Scalar::all(128.0)).unwrap();
        {
            let d = ycc.data_bytes_mut().unwrap();
            for y in 0..h {
                for x in 0..w {
                    let i = 3 * (y * w + x) as usize;
                    if skin(x, y) {
                        d[i..i + 3].copy_from_slice(&[150, 150, 110]);
                    } else {
                        d[i..i + 3].copy_from_slice(&[120, 128, 128]);
                    }
                }
            }
        }
        let mut bgr = Mat::default();
        imgproc::cvt_color(&ycc, &mut bgr, imgproc::COLOR_YCrCb2BGR, 0).unwrap();
        bgr
    }

    #[test]
    fn still_palm_connected_to_the_tracked_fingertip_is_kept() {
        let (w, h) = (160, 120);
        let palm = |x: i32, y: i32| (x - 60).pow(2) + (y - 70).pow(2) <= 15 * 15;
        let finger = |x: i32, y: i32| (56..64).contains(&x) && (25..60).contains(&y);
        let cupboard = |x: i32, y: i32| (120..150).contains(&x) && (20..60).contains(&y);
        // A face below the palm, touching it (in `img`; 10 px apart before).
        let face = |x: i32, y: i32| (x - 60).pow(2) + (y - 101).pow(2) <= 16 * 16;
        let img = scene(w, h, |x, y| {
            palm(x, y) || finger(x, y) || cupboard(x, y) || face(x, y)
        });
        // Only the fingertip moves; the tracker sits on it.
        let mut motion = vec![0u8; (w * h) as usize];
        for y in 25..35 {
            for x in 56..64 {
                motion[(y * w + x) as usize] = 255;
            }
        }
        let before = scene(w, h, |x, y| palm(x, y) || finger(x, y) || face(x, y - 10));
        let mut det = SkinDetector::new().unwrap();
        // The face is there from the start but only touches the hand after
        // it has been still for long (the hand moved next to it).
        for k in 0..3 * STATIC_FRAMES as usize {
            let frame = if k < 2 * STATIC_FRAMES as usize {
                &before
            } else {
                &img
            };
            det.detect(frame, &motion, Some((60.0, 30.0, 6.0)), &[])
                .unwrap();
        }
        let mask = det.cleaned_mask().data_bytes().unwrap();
        assert_ne!(mask[(70 * w + 60) as usize], 0, "the still palm was erased");
        assert_ne!(
            mask[(50 * w + 60) as usize],
            0,
            "the still finger was erased"
        );
        assert_eq!(
            mask[(40 * w + 135) as usize],
            0,
            "a still skin-coloured object apart from the hand stays"
        );
        assert_eq!(
            mask[(95 * w + 60) as usize],
            0,
            "a never-moving face touching the hand stays background"
        );
    }

    #[test]
    fn flood_stops_at_its_limit_and_at_gaps() {
        let (w, h) = (100usize, 10usize);
        let mut mask = vec![0u8; w * h];
        // A strip from x = 0 to 59, a gap, another strip from 62.
        for y in 3..6 {
            for x in (0..60).chain(62..100) {
                mask[y * w + x] = 255;
            }
        }
        let mut keep = vec![0u8; w * h];
        let mut q = Vec::new();
        flood_from_disc(&mask, w, (2.0, 4.5, 2.0), 30.0, &mut keep, &mut q);
        assert_ne!(keep[4 * w + 20], 0);
        assert_eq!(keep[4 * w + 50], 0, "beyond the limit");
        keep.iter_mut().for_each(|k| *k = 0);
        flood_from_disc(&mask, w, (2.0, 4.5, 2.0), 200.0, &mut keep, &mut q);
        assert_ne!(keep[4 * w + 59], 0);
        assert_eq!(keep[4 * w + 70], 0, "across a gap");
    }

    #[test]
    fn face_pixels_do_not_teach_the_model() {
        let (w, h) = (160, 120);
        let img = scene(w, h, |x, y| (x - 80).pow(2) + (y - 60).pow(2) <= 30 * 30);
        let face = Face {
            x: 40.0,
            y: 20.0,
            w: 80.0,
            h: 80.0,
        };
        // Moving, so the face mask leaves the pixels in (a hand in front of it).
        let motion = vec![255u8; (w * h) as usize];
        let mut det = SkinDetector::new().unwrap();
        det.detect(&img, &motion, None, &[face]).unwrap();
        assert_eq!(det.faces(), &[face]);
        let before = det.model.clone();
        det.adapt_at(80.0, 60.0, 20.0).unwrap();
        assert_eq!(det.model, before);
        det.detect(&img, &motion, None, &[]).unwrap();
        det.adapt_at(80.0, 60.0, 20.0).unwrap();
        assert_ne!(det.model, before);
    }
}
