//! The learned static detector: MediaPipe's palm-detection and
//! hand-landmark networks, run in-process with onnxruntime.
//!
//! ```text
//! let mut t = LandmarkTracker::new(&LandmarkConfig::default())?;
//! for frame in frames {
//!     if let Some(hand) = t.track(&frame)? { use_point(hand.palm); }
//! }
//! ```
//!
//! The tracking scheme is MediaPipe's: the palm detector (the whole frame,
//! letterboxed to 192×192) runs only while no hand is tracked; once one is,
//! the landmark network runs on a 224×224 crop rotated upright around where
//! the previous frame's landmarks predict the hand, and its presence score
//! decides whether the hand is still there. Each frame gives 21 landmarks in
//! image pixels; the hand point mimic follows is the palm centre, the mean
//! of the wrist and the four knuckles (MCP joints of the index, middle, ring
//! and little fingers) — the same definition as the dev clips' references.
//! Geometry is in [`rect`], the palm decoder in [`palm`], model files and the
//! onnxruntime library in [`models`].

pub mod models;
pub mod net;
pub mod palm;
pub mod rect;

use nalgebra::Point2;
use opencv::core::{Mat, Scalar, Size};
use opencv::imgproc;
use opencv::prelude::*;

pub use models::{Install, ModelError, Variant};
pub use net::Backend;
use net::Net;
use rect::{rotation_up, RotRect};

/// Side of the landmark network's square input, pixels.
pub const LANDMARK_INPUT: usize = 224;
/// Landmarks per hand.
pub const LANDMARKS: usize = 21;
/// The landmarks whose mean is the palm centre: wrist, index/middle/ring/little MCP.
pub const PALM_LANDMARKS: [usize; 5] = [0, 5, 9, 13, 17];
/// The landmarks that predict the next frame's crop (wrist, thumb base and
/// the two lower joints of each finger: the part of the hand that does not
/// curl away).
const ROI_LANDMARKS: [usize; 12] = [0, 1, 2, 3, 5, 6, 9, 10, 13, 14, 17, 18];

/// MediaPipe's crop settings: (scale, shift along the crop's y, as a
/// fraction of its height). From a palm box the crop grows 2.6× and moves
/// half a box toward the fingers; from landmarks it grows 2× and moves a
/// tenth up.
const PALM_CROP: (f64, f64) = (2.6, -0.5);
const LANDMARK_CROP: (f64, f64) = (2.0, -0.1);

/// Settings of the landmark detector.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LandmarkConfig {
    pub variant: Variant,
    /// What runs the networks; `None`: OpenVINO where installed, else
    /// onnxruntime's own kernels.
    pub backend: Option<Backend>,
    /// Threads per network.
    pub threads: usize,
    /// Palm detector score from which a palm is taken (MediaPipe's
    /// `min_detection_confidence`).
    pub min_detection: f32,
    /// Hand presence from which a tracked hand is kept (MediaPipe's
    /// `min_tracking_confidence`).
    pub min_presence: f32,
}

impl Default for LandmarkConfig {
    fn default() -> Self {
        Self {
            variant: Variant::Full,
            backend: None,
            threads: 1,
            min_detection: 0.5,
            min_presence: 0.5,
        }
    }
}

/// Why the landmark detector failed (not "no hand": that is `None`).
#[derive(Debug, thiserror::Error)]
pub enum LandmarkError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("OpenCV failed in {0}: {1}")]
    OpenCv(&'static str, opencv::Error),
    #[error("{what}: the network gave {got} values, expected {want}")]
    Shape {
        what: &'static str,
        got: usize,
        want: usize,
    },
}

fn cv<T>(r: opencv::Result<T>, what: &'static str) -> Result<T, LandmarkError> {
    r.map_err(|e| LandmarkError::OpenCv(what, e))
}

/// One hand found in a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hand {
    /// x, y in image pixels (OpenCV's convention: the centre of column c is
    /// x = c) and z, the network's relative depth, in the same pixel scale.
    pub landmarks: [[f32; 3]; LANDMARKS],
    /// The palm centre, image pixels.
    pub palm: [f64; 2],
    /// Half the palm's width, pixels (a size for the fusion and overlays).
    pub radius: f64,
    /// The network's confidence that a hand is in the crop, 0..1.
    pub presence: f32,
    /// Whether the palm detector ran for this frame (no hand was tracked).
    pub detected_palm: bool,
}

/// The palm detector, the landmark network and the tracked crop.
pub struct LandmarkTracker {
    cfg: LandmarkConfig,
    palm_net: Net,
    landmark_net: Net,
    /// The landmark network's outputs, in its order (landmarks, presence,
    /// handedness, world landmarks).
    outs: [Vec<f32>; 4],
    /// The crop cut by [`LandmarkTracker::start`] and not yet run: where it
    /// is and whether the palm detector made it.
    pending: Option<(RotRect, bool)>,
    anchors: Vec<palm::Anchor>,
    /// Where the next frame's landmark crop goes, if a hand is tracked.
    roi: Option<RotRect>,
    /// The frame's pixels under the crop, copied out (see [`cut`]).
    patch: Mat,
    crop: Mat,
    boxes: Vec<f32>,
    logits: Vec<f32>,
    palms: Vec<palm::PalmBox>,
}

/// Cuts the `side`² crop whose pixel (u, v) is the frame's point
/// `m`·(u, v, 1) (bilinear, `border` outside the frame) into `crop`.
///
/// The frame has just been written by the decoder on the other core, and a
/// rotated crop walks it diagonally, a new cache line every few pixels, out
/// of reach of the prefetcher: `warpAffine` straight from the frame took
/// 0.6–0.7 ms of a 720p frame's ~8, against 0.2 ms when the same pixels
/// were in cache. So the frame's rectangle under the crop (with a margin of
/// 2 px for the interpolation) is copied out first, row by row, and the
/// crop cut from that copy: 0.4 ms together, and the same pixels, since the
/// rectangle is only ever clipped at the frame's own edges, where `border`
/// applies either way.
fn cut(
    frame: &Mat,
    m: [[f64; 3]; 2],
    side: i32,
    border: i32,
    patch: &mut Mat,
    crop: &mut Mat,
) -> Result<(), LandmarkError> {
    let s = side as f64;
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for (u, v) in [(0.0, 0.0), (s, 0.0), (0.0, s), (s, s)] {
        let x = m[0][0] * u + m[0][1] * v + m[0][2];
        let y = m[1][0] * u + m[1][1] * v + m[1][2];
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    let clip = |v: f64, hi: i32| (v.clamp(-1.0, hi as f64 + 1.0) as i32).clamp(0, hi);
    let (xa, xb) = (
        clip(x0.floor() - 2.0, frame.cols()),
        clip(x1.ceil() + 3.0, frame.cols()),
    );
    let (ya, yb) = (
        clip(y0.floor() - 2.0, frame.rows()),
        clip(y1.ceil() + 3.0, frame.rows()),
    );
    let size = Size::new(side, side);
    let flags = imgproc::INTER_LINEAR | imgproc::WARP_INVERSE_MAP;
    if xb <= xa || yb <= ya {
        // Entirely outside the frame: nothing to copy, all border.
        let m = cv(Mat::from_slice_2d(&m), "crop transform")?;
        return cv(
            imgproc::warp_affine(frame, crop, &m, size, flags, border, Scalar::all(0.0)),
            "crop",
        );
    }
    let under = cv(
        Mat::roi(frame, opencv::core::Rect::new(xa, ya, xb - xa, yb - ya)),
        "crop rectangle",
    )?;
    cv(under.copy_to(patch), "crop rectangle")?;
    let mut m = m;
    m[0][2] -= xa as f64;
    m[1][2] -= ya as f64;
    let m = cv(Mat::from_slice_2d(&m), "crop transform")?;
    cv(
        imgproc::warp_affine(patch, crop, &m, size, flags, border, Scalar::all(0.0)),
        "crop",
    )
}

impl LandmarkTracker {
    /// Loads both networks of `cfg.variant` from the installed models.
    pub fn new(cfg: &LandmarkConfig) -> Result<Self, LandmarkError> {
        Self::from_install(&Install::locate()?, cfg)
    }

    pub fn from_install(install: &Install, cfg: &LandmarkConfig) -> Result<Self, LandmarkError> {
        let backend = install.check(cfg.variant, cfg.backend)?;
        let env = models::environment(install)?;
        let palm_path = install.verified(cfg.variant.palm_file())?;
        let landmark_path = install.verified(cfg.variant.landmark_file())?;
        let t = cfg.threads;
        // Both at once: compiling for OpenVINO takes ~0.2 s per network.
        let load = |b: Backend| {
            models::forget_load_failure();
            std::thread::scope(|scope| {
                let palm = scope.spawn(|| Net::load(&env, &palm_path, palm::INPUT, t, b));
                let landmark = Net::load(&env, &landmark_path, LANDMARK_INPUT, t, b);
                let palm = palm.join().unwrap_or_else(|_| {
                    Err(ModelError::Ort("the palm network's loader panicked".into()))
                });
                Ok::<_, ModelError>((palm?, landmark?))
            })
            .map_err(|e| e.explained(install))
        };
        // OpenVINO chosen by default but failing here (a network it cannot
        // compile, a system it does not support) is no reason to stop:
        // onnxruntime's own kernels run the same networks. Asked for by name,
        // its failure is the error, also where its provider library does
        // not load.
        let (backend, (palm_net, landmark_net)) = match load(backend) {
            Err(e) if cfg.backend.is_none() && backend == Backend::Openvino => {
                tracing::warn!(
                    reason = %e,
                    "OpenVINO cannot run the landmark networks here; running them on onnxruntime's own kernels (--backend cpu)"
                );
                (Backend::Cpu, load(Backend::Cpu)?)
            }
            loaded => (backend, loaded?),
        };
        tracing::info!(
            model = cfg.variant.name(),
            backend = backend.name(),
            precision = net::precision(backend),
            threads = t,
            "landmark networks loaded"
        );
        Ok(Self {
            cfg: *cfg,
            palm_net,
            landmark_net,
            outs: Default::default(),
            pending: None,
            anchors: palm::anchors(),
            roi: None,
            patch: Mat::default(),
            crop: Mat::default(),
            boxes: Vec::new(),
            logits: Vec::new(),
            palms: Vec::new(),
        })
    }

    /// Forgets the tracked hand: the next frame runs the palm detector.
    pub fn reset(&mut self) {
        self.roi = None;
    }

    /// Whether a hand is being tracked (the next frame skips palm detection).
    pub fn tracking(&self) -> bool {
        self.roi.is_some()
    }

    /// Whether a crop waits for the landmark network (between
    /// [`start`](Self::start) and [`finish`](Self::finish)).
    pub fn has_crop(&self) -> bool {
        self.pending.is_some()
    }

    /// The crop the next frame's landmarks will be looked for in.
    pub fn roi(&self) -> Option<RotRect> {
        self.roi
    }

    /// Finds the hand in one BGR frame ([`start`](Self::start) then
    /// [`finish`](Self::finish)).
    pub fn track(&mut self, frame: &Mat) -> Result<Option<Hand>, LandmarkError> {
        self.start(frame)?;
        self.finish()
    }

    /// Starts looking for the hand in `frame`: the crop is cut here (and,
    /// when no hand is tracked, the palm detector runs here); the landmark
    /// network runs on it in [`finish`](Self::finish), which the caller may
    /// do while other work on the frame goes on beside it. The frame is not
    /// used after this returns.
    pub fn start(&mut self, frame: &Mat) -> Result<(), LandmarkError> {
        self.pending = None;
        let (w, h) = (frame.cols() as f64, frame.rows() as f64);
        let detected_palm = self.roi.is_none();
        let roi = match self.roi {
            Some(r) => r,
            None => match self.detect_palm(frame, w, h)? {
                Some(r) => r,
                None => return Ok(()),
            },
        };
        Self::fill_input(
            (&mut self.patch, &mut self.crop),
            &mut self.landmark_net.input,
            LANDMARK_INPUT,
            frame,
            &roi,
            opencv::core::BORDER_REPLICATE,
        )?;
        self.pending = Some((roi, detected_palm));
        Ok(())
    }

    /// Runs the landmark network on the crop [`start`](Self::start) cut: the
    /// hand of its frame, if one was found.
    pub fn finish(&mut self) -> Result<Option<Hand>, LandmarkError> {
        let Some((roi, detected_palm)) = self.pending.take() else {
            // No palm was found: the next frame runs the detector again.
            self.roi = None;
            return Ok(None);
        };
        let [a, b, c, d] = &mut self.outs;
        let hand = self
            .landmark_net
            .run(&mut [a, b, c, d])
            .map_err(LandmarkError::from)
            .and_then(|()| self.landmarks(&self.outs, &roi, detected_palm));
        // The next crop comes from this frame's landmarks; a lost hand (or a
        // failed inference) sends the next frame back to the palm detector.
        self.roi = hand
            .as_ref()
            .ok()
            .and_then(|h| h.as_ref())
            .and_then(next_roi);
        hand
    }

    /// Writes the crop `roi` of `frame` into `input` (a `side`² RGB tensor
    /// in 0..1).
    fn fill_input(
        (patch, crop): (&mut Mat, &mut Mat),
        input: &mut [f32],
        side: usize,
        frame: &Mat,
        roi: &RotRect,
        border: i32,
    ) -> Result<(), LandmarkError> {
        cut(
            frame,
            roi.tensor_to_image(side as f64),
            side as i32,
            border,
            patch,
            crop,
        )?;
        let px = cv(crop.data_bytes(), "crop pixels")?;
        if px.len() != input.len() {
            return Err(LandmarkError::Shape {
                what: "crop",
                got: px.len(),
                want: input.len(),
            });
        }
        const INV: f32 = 1.0 / 255.0;
        for (dst, bgr) in input.chunks_exact_mut(3).zip(px.chunks_exact(3)) {
            dst[0] = bgr[2] as f32 * INV;
            dst[1] = bgr[1] as f32 * INV;
            dst[2] = bgr[0] as f32 * INV;
        }
        Ok(())
    }

    /// Runs the palm detector on the whole frame; the crop for the best palm.
    fn detect_palm(
        &mut self,
        frame: &Mat,
        w: f64,
        h: f64,
    ) -> Result<Option<RotRect>, LandmarkError> {
        let letterbox = RotRect::letterbox(w, h);
        let side = self.palm_net.side();
        Self::fill_input(
            (&mut self.patch, &mut self.crop),
            &mut self.palm_net.input,
            side,
            frame,
            &letterbox,
            opencv::core::BORDER_CONSTANT,
        )?;
        self.palm_net
            .run(&mut [&mut self.boxes, &mut self.logits])?;
        // The outputs' order is the converter's; tell them apart by size.
        if self.boxes.len() < self.logits.len() {
            std::mem::swap(&mut self.boxes, &mut self.logits);
        }
        for (what, got, want) in [
            ("palm boxes", self.boxes.len(), palm::ANCHORS * palm::COORDS),
            ("palm scores", self.logits.len(), palm::ANCHORS),
        ] {
            if got != want {
                return Err(LandmarkError::Shape { what, got, want });
            }
        }
        palm::decode(
            &self.anchors,
            &self.boxes,
            &self.logits,
            self.cfg.min_detection,
            &mut self.palms,
        );
        let Some(b) = palm::best(&self.palms) else {
            return Ok(None);
        };
        let side = palm::INPUT as f64;
        let to_img = |p: Point2<f64>| letterbox.to_image(p * side, side);
        let center = to_img(Point2::new(b.cx, b.cy));
        // The box is axis-aligned in the (unrotated) letterbox: only scale.
        let scale = letterbox.width / side;
        let rotation = rotation_up(to_img(b.keypoints[0]), to_img(b.keypoints[2]));
        let boxed = RotRect {
            center,
            width: b.w * side * scale,
            height: b.h * side * scale,
            rotation,
        };
        Ok(Some(boxed.transformed(PALM_CROP.0, 0.0, PALM_CROP.1, true)))
    }

    /// The hand in the landmark network's outputs for the crop `roi`.
    fn landmarks(
        &self,
        outs: &[Vec<f32>; 4],
        roi: &RotRect,
        detected_palm: bool,
    ) -> Result<Option<Hand>, LandmarkError> {
        let (lm, presence) = (&outs[0], &outs[1]);
        if lm.len() != 3 * LANDMARKS {
            return Err(LandmarkError::Shape {
                what: "landmarks",
                got: lm.len(),
                want: 3 * LANDMARKS,
            });
        }
        let presence = presence.first().copied().unwrap_or(0.0);
        if presence.is_nan() || presence < self.cfg.min_presence {
            return Ok(None);
        }
        let side = LANDMARK_INPUT as f64;
        let z_scale = roi.width / side;
        let mut landmarks = [[0.0f32; 3]; LANDMARKS];
        for (out, v) in landmarks.iter_mut().zip(lm.chunks_exact(3)) {
            let p = roi.to_image(Point2::new(v[0] as f64, v[1] as f64), side);
            // MediaPipe's coordinates put a pixel's centre at +0.5; mimic's
            // (OpenCV's) at the integer.
            *out = [
                (p.x - 0.5) as f32,
                (p.y - 0.5) as f32,
                (v[2] as f64 * z_scale) as f32,
            ];
        }
        if landmarks.iter().flatten().any(|v| !v.is_finite()) {
            return Ok(None);
        }
        let mut palm = [0.0f64; 2];
        for &i in &PALM_LANDMARKS {
            palm[0] += landmarks[i][0] as f64 / PALM_LANDMARKS.len() as f64;
            palm[1] += landmarks[i][1] as f64 / PALM_LANDMARKS.len() as f64;
        }
        let dist = |a: usize, b: usize| {
            ((landmarks[a][0] - landmarks[b][0]) as f64)
                .hypot((landmarks[a][1] - landmarks[b][1]) as f64)
        };
        // Across the knuckles, or along the palm when the hand is edge-on.
        let radius = 0.5 * dist(5, 17).max(0.8 * dist(0, 9));
        Ok(Some(Hand {
            landmarks,
            palm,
            radius,
            presence,
            detected_palm,
        }))
    }
}

/// The crop for the next frame, from this frame's landmarks (MediaPipe's
/// scheme: rotation from the wrist toward the middle of the knuckles, the
/// tightest box around the non-curling landmarks, grown 2× and moved up a
/// tenth).
pub fn next_roi(hand: &Hand) -> Option<RotRect> {
    // Back to MediaPipe's pixel convention, in which the crops are defined.
    let p = |i: usize| {
        Point2::new(
            hand.landmarks[i][0] as f64 + 0.5,
            hand.landmarks[i][1] as f64 + 0.5,
        )
    };
    let knuckles = Point2::from((p(5).coords + p(13).coords) / 2.0);
    let toward = Point2::from((knuckles.coords + p(9).coords) / 2.0);
    let rotation = rotation_up(p(0), toward);
    let pts: Vec<Point2<f64>> = ROI_LANDMARKS.iter().map(|&i| p(i)).collect();
    let r = RotRect::around(&pts, rotation)?;
    let r = r.transformed(LANDMARK_CROP.0, 0.0, LANDMARK_CROP.1, true);
    (r.width > 1.0 && r.width.is_finite()).then_some(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `w` × `h` BGR frame of pseudo-random pixels.
    fn noise(w: i32, h: i32) -> Mat {
        let mut m =
            Mat::new_rows_cols_with_default(h, w, opencv::core::CV_8UC3, Scalar::all(0.0)).unwrap();
        let mut state = 0x2545_f491_u32;
        for b in m.data_bytes_mut().unwrap() {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            *b = (state >> 24) as u8;
        }
        m
    }

    #[test]
    fn cut_gives_the_pixels_of_a_warp_of_the_whole_frame() {
        let frame = noise(320, 200);
        let (mut patch, mut crop) = (Mat::default(), Mat::default());
        // Inside, across each edge and a corner, and wholly outside, rotated.
        let rects = [
            (160.0, 100.0, 80.0, 0.3),
            (10.0, 100.0, 90.0, -0.7),
            (300.0, 190.0, 120.0, 2.0),
            (160.0, -5.0, 60.0, 1.1),
            (-200.0, -200.0, 50.0, 0.5),
            (150.5, 99.25, 500.0, 0.0),
            (100.3, 80.6, 64.0, 0.0),
        ];
        for (cx, cy, size, rotation) in rects {
            let roi = RotRect {
                center: nalgebra::Point2::new(cx, cy),
                width: size,
                height: size,
                rotation,
            };
            let m = roi.tensor_to_image(64.0);
            for border in [
                opencv::core::BORDER_REPLICATE,
                opencv::core::BORDER_CONSTANT,
            ] {
                cut(&frame, m, 64, border, &mut patch, &mut crop).unwrap();
                let mut whole = Mat::default();
                imgproc::warp_affine(
                    &frame,
                    &mut whole,
                    &Mat::from_slice_2d(&m).unwrap(),
                    Size::new(64, 64),
                    imgproc::INTER_LINEAR | imgproc::WARP_INVERSE_MAP,
                    border,
                    Scalar::all(0.0),
                )
                .unwrap();
                assert_eq!(
                    crop.data_bytes().unwrap(),
                    whole.data_bytes().unwrap(),
                    "rect {cx} {cy} {size} {rotation}, border {border}"
                );
            }
        }
    }
}
