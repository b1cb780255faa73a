//! Synthetic demonstration videos with exact ground truth.
//!
//! This module renders webcam-like clips of a waving hand: a shaded, skin-toned
//! palm with four fingers and a thumb, a wrist and a bare forearm (and upper
//! arm) that enters from the edge of the frame, moving along a known path in
//! front of a static, textured room. The ground truth is the **palm centre**
//! in pixels, for every frame, defined as the dev clips' references define it
//! (MediaPipe's landmarks): the mean of the wrist and the four knuckles where
//! the fingers join the palm — about a fifth of a palm length from the centre
//! of the drawn palm shape toward the fingers.
//!
//! Why it exists: the hand detector, the outlier rejection and the smoothing
//! stages need test input whose true hand position is known exactly, and
//! `mimic demo` needs a demonstration that works without a camera. The scene
//! is built to be *honest* rather than easy:
//!
//! * the forearm is skin-coloured and visible, so a detector must find the
//!   palm, not the centroid of all skin pixels;
//! * the background contains one wooden, skin-ish object, so colour alone is
//!   not enough (the real clips fail that way, see `NOTES.md`);
//! * small non-skin objects move briefly elsewhere in the frame, so the
//!   frame-difference detector sees more than one moving region;
//! * per-pixel sensor noise and a global brightness flicker make every frame
//!   differ from the last even where nothing moves;
//! * optionally a face-like skin-toned ellipse sits near the top.
//!
//! Coordinates follow OpenCV: the centre of the pixel in column `c`, row `r`
//! is `(c, r)`. Everything is drawn anti-aliased with fixed-point sub-pixel
//! coordinates, so the drawn palm is where the floating-point truth says.
//!
//! Rendering is deterministic and random-access: frame `k` depends only on the
//! configuration, the seed and `k`, never on which frames were rendered
//! before, so a live pipeline can render frames paced in real time, skip or
//! repeat them.

use std::f64::consts::{PI, TAU};
use std::fmt;
use std::fs;
use std::io::{self, BufRead, BufReader, BufWriter, Write};
use std::ops::{Add, Mul, Neg, Sub};
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, PoisonError};

use opencv::core::{self, Mat, Point, Rect, Scalar, Size, CV_32FC1, CV_32FC3, CV_8UC3};
use opencv::imgproc;
use opencv::prelude::*;
use opencv::videoio;

/// Fingers, index to little: root (across in palm half-widths, along in palm
/// half-lengths from the palm shape's centre), length (palm lengths), radius
/// (palm widths), splay angle towards the thumb (rad).
const FINGERS: [[f64; 5]; 4] = [
    [0.64, 0.78, 0.78, 0.107, 0.11],
    [0.21, 0.84, 0.88, 0.112, 0.02],
    [-0.22, 0.79, 0.81, 0.106, -0.07],
    [-0.63, 0.64, 0.63, 0.092, -0.18],
];

/// Header line of the truth CSV written next to every demo video.
pub const TRUTH_CSV_HEADER: &str = "frame,t_s,x_px,y_px";

/// FourCC of the written videos: MPEG-4 Part 2 in an MP4 container.
///
/// Chosen because Debian's OpenCV 4.6 FFmpeg backend both writes it (the
/// built-in `mpeg4` encoder, no external library) and reads it back with the
/// exact frame count, size and frame rate. `avc1` also works where libx264 is
/// present, but it is an optional, GPL-licensed encoder and OpenCV picks it up
/// only if FFmpeg was built with it, so it is the less reliable choice.
const VIDEO_FOURCC: [char; 4] = ['m', 'p', '4', 'v'];

/// Fractional bits used for sub-pixel drawing (1/16 pixel).
const SHIFT: i32 = 4;
const FIXED_ONE: f64 = (1 << SHIFT) as f64;

/// The noise field is this many pixels larger than the frame in each
/// direction; a per-frame offset into it gives every frame different noise
/// without generating fresh random numbers per pixel per frame.
const NOISE_PAD: i32 = 61;

/// Number of nested layers used to fake smooth shading on skin and objects.
const SHADE_LAYERS: usize = 6;

/// Length of one distractor window: one brief distracting motion per window.
const DISTRACTOR_PERIOD_S: f64 = 2.0;

const MIN_WIDTH: i32 = 160;
const MIN_HEIGHT: i32 = 120;
const MAX_WIDTH: i32 = 7680;
const MAX_HEIGHT: i32 = 4320;
const MAX_ASPECT: f64 = 3.0;
const MAX_SECONDS: f64 = 3600.0;
const MAX_FPS: f64 = 240.0;
const MAX_NOISE_SIGMA: f64 = 25.0;
const MAX_FLICKER: f64 = 0.25;

/// Errors of the synthetic renderer.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// A configuration value is out of range or not a number.
    #[error("invalid synth config: {field} = {value}: {reason}")]
    InvalidConfig {
        field: &'static str,
        value: String,
        reason: String,
    },
    /// A motion name that is not one of the known motions.
    #[error("unknown motion {name:?}; valid motions are: wave, circle, figure8 (or figure-eight)")]
    UnknownMotion { name: String },
    /// An OpenCV call failed.
    #[error("OpenCV failed while {context}: {source}")]
    OpenCv {
        context: &'static str,
        #[source]
        source: opencv::Error,
    },
    /// The output path cannot name a video file.
    #[error("bad output path {}: {reason}", path.display())]
    BadPath { path: PathBuf, reason: &'static str },
    /// Reading or writing a file failed.
    #[error("I/O error on {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    /// OpenCV could not open or finish the video file.
    #[error("cannot write video {}: {reason}", path.display())]
    VideoWriter { path: PathBuf, reason: String },
    /// A truth CSV line is malformed.
    #[error("{}:{line}: {reason}", path.display())]
    TruthCsv {
        path: PathBuf,
        line: usize,
        reason: String,
    },
}

/// Attaches a description of what was being done to OpenCV errors.
trait CvContext<T> {
    fn ctx(self, context: &'static str) -> Result<T, SynthError>;
}

impl<T> CvContext<T> for opencv::Result<T> {
    fn ctx(self, context: &'static str) -> Result<T, SynthError> {
        self.map_err(|source| SynthError::OpenCv { context, source })
    }
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> SynthError + '_ {
    move |source| SynthError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The demonstrated movement of the palm centre.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Motion {
    /// Side-to-side sweeps (~1 Hz) on a shallow arc, as when waving hello.
    Wave,
    /// A circle (an ellipse on frames much wider than tall), ~0.5 Hz.
    Circle,
    /// A lemniscate of Bernoulli lying on its side (∞), ~0.4 Hz.
    #[value(alias = "figure-eight", alias = "figure-8", alias = "figure_eight")]
    Figure8,
}

impl Motion {
    /// All motions, in a stable order.
    pub const ALL: [Motion; 3] = [Motion::Wave, Motion::Circle, Motion::Figure8];

    /// Canonical lower-case name, accepted by [`FromStr`].
    pub fn name(self) -> &'static str {
        match self {
            Motion::Wave => "wave",
            Motion::Circle => "circle",
            Motion::Figure8 => "figure8",
        }
    }
}

impl fmt::Display for Motion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Motion {
    type Err = SynthError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "wave" => Ok(Motion::Wave),
            "circle" => Ok(Motion::Circle),
            "figure8" | "figure-eight" | "figure-8" | "figure_eight" => Ok(Motion::Figure8),
            _ => Err(SynthError::UnknownMotion {
                name: s.to_string(),
            }),
        }
    }
}

/// What to render.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthConfig {
    pub motion: Motion,
    /// Clip length in seconds; the frame count is `round(seconds * fps)`.
    pub seconds: f64,
    pub fps: f64,
    pub width: i32,
    pub height: i32,
    /// Selects skin tone, hand size, path details, arm side, room layout and
    /// all noise. Same config and seed give identical frames.
    pub seed: u64,
    /// Standard deviation of the per-pixel Gaussian sensor noise, grey levels.
    pub noise_sigma: f64,
    /// Peak relative brightness change of the global flicker (0.03 = ±3 %).
    pub flicker: f64,
    /// Brief movements of small non-skin objects away from the hand.
    pub distractors: bool,
    /// A static face-like skin-toned ellipse (with hair and shoulders) near
    /// the top of the frame.
    pub face: bool,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            motion: Motion::Wave,
            seconds: 6.0,
            fps: 30.0,
            width: 640,
            height: 480,
            seed: 1,
            noise_sigma: 3.0,
            flicker: 0.03,
            distractors: true,
            face: false,
        }
    }
}

impl SynthConfig {
    /// Checks every value; the renderer relies on these bounds.
    pub fn validate(&self) -> Result<(), SynthError> {
        fn bad(field: &'static str, value: impl fmt::Display, reason: String) -> SynthError {
            SynthError::InvalidConfig {
                field,
                value: value.to_string(),
                reason,
            }
        }
        fn in_range(
            field: &'static str,
            v: f64,
            lo: f64,
            hi: f64,
            lo_open: bool,
        ) -> Result<(), SynthError> {
            let low_ok = if lo_open { v > lo } else { v >= lo };
            if v.is_finite() && low_ok && v <= hi {
                Ok(())
            } else {
                let open = if lo_open { "(" } else { "[" };
                Err(bad(
                    field,
                    v,
                    format!("must be a finite number in {open}{lo}, {hi}]"),
                ))
            }
        }
        in_range("seconds", self.seconds, 0.0, MAX_SECONDS, true)?;
        in_range("fps", self.fps, 0.0, MAX_FPS, true)?;
        in_range("noise_sigma", self.noise_sigma, 0.0, MAX_NOISE_SIGMA, false)?;
        in_range("flicker", self.flicker, 0.0, MAX_FLICKER, false)?;
        if !(MIN_WIDTH..=MAX_WIDTH).contains(&self.width) {
            return Err(bad(
                "width",
                self.width,
                format!("must be in [{MIN_WIDTH}, {MAX_WIDTH}]"),
            ));
        }
        if !(MIN_HEIGHT..=MAX_HEIGHT).contains(&self.height) {
            return Err(bad(
                "height",
                self.height,
                format!("must be in [{MIN_HEIGHT}, {MAX_HEIGHT}]"),
            ));
        }
        // Video encoders with 4:2:0 chroma want even sizes; refusing odd ones
        // here beats a writer that silently produces nothing.
        if self.width % 2 != 0 || self.height % 2 != 0 {
            return Err(bad(
                "width x height",
                format!("{}x{}", self.width, self.height),
                "must both be even".into(),
            ));
        }
        let aspect = f64::from(self.width) / f64::from(self.height);
        if !(1.0 / MAX_ASPECT..=MAX_ASPECT).contains(&aspect) {
            return Err(bad(
                "width x height",
                format!("{}x{}", self.width, self.height),
                format!("aspect ratio must be between 1:{MAX_ASPECT} and {MAX_ASPECT}:1"),
            ));
        }
        if frame_count_of(self.seconds, self.fps) == 0 {
            return Err(bad(
                "seconds",
                self.seconds,
                format!("is shorter than one frame at {} fps", self.fps),
            ));
        }
        Ok(())
    }
}

fn frame_count_of(seconds: f64, fps: f64) -> u64 {
    // Both are validated finite and bounded, so the product fits easily.
    (seconds * fps).round().max(0.0) as u64
}

/// Ground truth of one frame: the palm centre in pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthRow {
    pub frame: u64,
    /// `frame / fps`.
    pub t_s: f64,
    pub x_px: f64,
    pub y_px: f64,
}

// ---------------------------------------------------------------------------
// Deterministic randomness
// ---------------------------------------------------------------------------

use crate::rng::SplitMix64;

/// A generator for one (seed, purpose, index) triple, so per-frame and
/// per-window randomness is random-access.
fn stream(seed: u64, purpose: u64, index: u64) -> SplitMix64 {
    let mut s = SplitMix64::new(seed ^ purpose.wrapping_mul(0xD6E8_FEB8_6659_FD93));
    let a = s.next_u64();
    SplitMix64::new(a ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

const STREAM_SCENE: u64 = 1;
const STREAM_FRAME: u64 = 2;
const STREAM_DISTRACTOR: u64 = 3;
const STREAM_NOISE: u64 = 4;

// ---------------------------------------------------------------------------
// Small geometry helpers
// ---------------------------------------------------------------------------

#[derive(Clone, Copy, Debug, PartialEq)]
struct V2 {
    x: f64,
    y: f64,
}

const fn v2(x: f64, y: f64) -> V2 {
    V2 { x, y }
}

impl Add for V2 {
    type Output = V2;
    fn add(self, o: V2) -> V2 {
        v2(self.x + o.x, self.y + o.y)
    }
}

impl Sub for V2 {
    type Output = V2;
    fn sub(self, o: V2) -> V2 {
        v2(self.x - o.x, self.y - o.y)
    }
}

impl Mul<f64> for V2 {
    type Output = V2;
    fn mul(self, k: f64) -> V2 {
        v2(self.x * k, self.y * k)
    }
}

impl Neg for V2 {
    type Output = V2;
    fn neg(self) -> V2 {
        v2(-self.x, -self.y)
    }
}

impl V2 {
    fn dot(self, o: V2) -> f64 {
        self.x * o.x + self.y * o.y
    }

    fn len(self) -> f64 {
        self.dot(self).sqrt()
    }

    /// Unit vector, or `fallback` for (near) zero vectors.
    fn unit_or(self, fallback: V2) -> V2 {
        let l = self.len();
        if l > 1e-9 {
            self * (1.0 / l)
        } else {
            fallback
        }
    }

    /// Rotated by +90° (in image coordinates: from "up" to "right").
    fn perp(self) -> V2 {
        v2(-self.y, self.x)
    }

    fn rotate(self, a: f64) -> V2 {
        let (s, c) = a.sin_cos();
        v2(self.x * c - self.y * s, self.x * s + self.y * c)
    }
}

const UP: V2 = v2(0.0, -1.0);

fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

/// A BGR colour with components in 0..=255 (as f64 for shading arithmetic).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Bgr([f64; 3]);

impl Bgr {
    const fn new(b: f64, g: f64, r: f64) -> Self {
        Bgr([b, g, r])
    }

    fn scaled(self, k: f64) -> Bgr {
        Bgr(self.0.map(|c| (c * k).clamp(0.0, 255.0)))
    }

    fn mix(self, o: Bgr, t: f64) -> Bgr {
        Bgr([
            lerp(self.0[0], o.0[0], t),
            lerp(self.0[1], o.0[1], t),
            lerp(self.0[2], o.0[2], t),
        ])
    }

    fn jitter(self, rng: &mut SplitMix64, amount: f64) -> Bgr {
        Bgr(self
            .0
            .map(|c| (c + rng.range(-amount, amount)).clamp(0.0, 255.0)))
    }

    fn scalar(self) -> Scalar {
        Scalar::new(self.0[0], self.0[1], self.0[2], 0.0)
    }
}

/// Realistic human skin under indoor light, light to dark (BGR). All of them
/// fall inside the usual YCrCb skin box (Cr 135..175, Cb 85..130).
const SKIN_ANCHORS: [Bgr; 4] = [
    Bgr::new(170.0, 196.0, 236.0),
    Bgr::new(120.0, 156.0, 205.0),
    Bgr::new(88.0, 122.0, 170.0),
    Bgr::new(54.0, 78.0, 118.0),
];

fn skin_tone(rng: &mut SplitMix64) -> Bgr {
    let t = rng.unit() * (SKIN_ANCHORS.len() - 1) as f64;
    let i = (t as usize).min(SKIN_ANCHORS.len() - 2);
    SKIN_ANCHORS[i]
        .mix(SKIN_ANCHORS[i + 1], t - i as f64)
        .jitter(rng, 4.0)
}

// ---------------------------------------------------------------------------
// Drawing
// ---------------------------------------------------------------------------

fn fixed(p: V2) -> Point {
    // Coordinates are bounded by a few frame sizes, far from i32 limits.
    Point::new(
        (p.x * FIXED_ONE).round() as i32,
        (p.y * FIXED_ONE).round() as i32,
    )
}

/// A convex outline that can be drawn filled and shrunk for shading layers.
#[derive(Clone, Copy, Debug)]
enum Shape {
    /// Convex hull of two circles (a possibly tapered capsule).
    Capsule { a: V2, ra: f64, b: V2, rb: f64 },
    /// Superellipse `|x/sx|^n + |y/sy|^n = 1` in the frame (`axis` = +y).
    Blob {
        c: V2,
        axis: V2,
        sx: f64,
        sy: f64,
        n: f64,
    },
}

impl Shape {
    fn circle(c: V2, r: f64) -> Shape {
        Shape::Blob {
            c,
            axis: UP,
            sx: r,
            sy: r,
            n: 2.0,
        }
    }

    fn min_radius(&self) -> f64 {
        match *self {
            Shape::Capsule { ra, rb, .. } => ra.min(rb),
            Shape::Blob { sx, sy, .. } => sx.min(sy),
        }
    }

    /// The shape scaled about its own skeleton by `s` and moved by `off`.
    fn shrunk(&self, s: f64, off: V2) -> Shape {
        match *self {
            Shape::Capsule { a, ra, b, rb } => Shape::Capsule {
                a: a + off,
                ra: ra * s,
                b: b + off,
                rb: rb * s,
            },
            Shape::Blob { c, axis, sx, sy, n } => Shape::Blob {
                c: c + off,
                axis,
                sx: sx * s,
                sy: sy * s,
                n,
            },
        }
    }

    /// Appends the outline in fixed-point coordinates.
    fn outline(&self, pts: &mut Vec<Point>) {
        fn arc(pts: &mut Vec<Point>, c: V2, r: f64, from: f64, to: f64) {
            let steps = ((r * 0.6) as usize).clamp(4, 28);
            for i in 0..=steps {
                let a = lerp(from, to, i as f64 / steps as f64);
                pts.push(fixed(c + v2(a.cos(), a.sin()) * r));
            }
        }
        match *self {
            Shape::Capsule { a, ra, b, rb } => {
                let d = b - a;
                let l = d.len();
                if l <= (ra - rb).abs() + 1e-6 {
                    // One end circle contains the other.
                    let (c, r) = if ra >= rb { (a, ra) } else { (b, rb) };
                    arc(pts, c, r, 0.0, TAU);
                } else {
                    // Outer tangents touch both circles where the normal makes
                    // angle g with the axis: cos g = (ra - rb) / l.
                    let th = d.y.atan2(d.x);
                    let g = ((ra - rb) / l).clamp(-1.0, 1.0).acos();
                    arc(pts, b, rb, th - g, th + g);
                    arc(pts, a, ra, th + g, th + TAU - g);
                }
            }
            Shape::Blob { c, axis, sx, sy, n } => {
                // Evenly spaced parameters with an even count make the polygon
                // point-symmetric, so its centroid is exactly `c`.
                const N: usize = 48;
                let across = axis.perp();
                let e = 2.0 / n;
                for i in 0..N {
                    let t = TAU * i as f64 / N as f64;
                    let (s, co) = t.sin_cos();
                    let x = sx * co.signum() * co.abs().powf(e);
                    let y = sy * s.signum() * s.abs().powf(e);
                    pts.push(fixed(c + across * x + axis * y));
                }
            }
        }
    }
}

/// Draws onto one image, reusing a point buffer between polygons.
struct Canvas<'a> {
    img: &'a mut Mat,
    pts: &'a mut Vec<Point>,
    /// Direction towards the light, for highlight placement.
    light: V2,
}

impl Canvas<'_> {
    /// Fills the convex polygon currently in `pts` (fixed point, anti-aliased).
    fn fill_pts(&mut self, color: Bgr) -> Result<(), SynthError> {
        // A header over our buffer, not a copy of the points.
        let poly = Mat::from_slice(self.pts.as_slice()).ctx("wrapping a polygon")?;
        imgproc::fill_convex_poly(self.img, &poly, color.scalar(), imgproc::LINE_AA, SHIFT)
            .ctx("filling a polygon")
    }

    fn fill(&mut self, shape: &Shape, color: Bgr) -> Result<(), SynthError> {
        self.pts.clear();
        shape.outline(self.pts);
        self.fill_pts(color)
    }

    /// Fake 3-D shading: nested, shrinking copies of the shape moving towards
    /// the light and getting brighter. With sensor noise on top the steps of
    /// a few grey levels are invisible.
    fn shaded(
        &mut self,
        shape: &Shape,
        base: Bgr,
        dark: f64,
        bright: f64,
    ) -> Result<(), SynthError> {
        self.shaded_group(std::slice::from_ref(shape), base, dark, bright)
    }

    /// Shades overlapping shapes layer by layer, so they read as one body.
    fn shaded_group(
        &mut self,
        shapes: &[Shape],
        base: Bgr,
        dark: f64,
        bright: f64,
    ) -> Result<(), SynthError> {
        for i in 0..SHADE_LAYERS {
            let f = i as f64 / (SHADE_LAYERS - 1) as f64;
            let s = lerp(1.0, 0.38, f);
            let colour = base.scaled(lerp(dark, bright, f.sqrt()));
            for shape in shapes {
                let off = self.light * ((1.0 - s) * shape.min_radius() * 0.55);
                self.fill(&shape.shrunk(s, off), colour)?;
            }
        }
        Ok(())
    }

    fn line(&mut self, a: V2, b: V2, color: Bgr, thickness: i32) -> Result<(), SynthError> {
        imgproc::line(
            self.img,
            fixed(a),
            fixed(b),
            color.scalar(),
            thickness,
            imgproc::LINE_AA,
            SHIFT,
        )
        .ctx("drawing a line")
    }

    fn polyline(&mut self, pts: &[V2], color: Bgr, thickness: i32) -> Result<(), SynthError> {
        for w in pts.windows(2) {
            self.line(w[0], w[1], color, thickness)?;
        }
        Ok(())
    }

    fn rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, color: Bgr) -> Result<(), SynthError> {
        self.pts.clear();
        self.pts
            .extend([v2(x0, y0), v2(x1, y0), v2(x1, y1), v2(x0, y1)].map(fixed));
        self.fill_pts(color)
    }
}

// ---------------------------------------------------------------------------
// Scene description (pure data derived from the config and seed)
// ---------------------------------------------------------------------------

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Entry {
    Bottom,
    Side,
}

#[derive(Clone, Debug)]
struct Scene {
    w: f64,
    h: f64,
    motion: Motion,
    // Path of the palm centre.
    cx: f64,
    cy: f64,
    ax: f64,
    ay: f64,
    freq: f64,
    phase: f64,
    /// +1 or -1: direction of travel for circle / figure-eight.
    dir: f64,
    drift_phase: f64,
    // Hand.
    palm_len: f64,
    palm_wid: f64,
    skin: Bgr,
    palm_skin: Bgr,
    arm_skin: Bgr,
    /// -1: the arm comes from the image-left half (the person's right hand),
    /// +1: from the right. The thumb points towards the body centre.
    arm_side: f64,
    /// Off-frame point the forearm points at: the elbow hangs below (or
    /// beside) the hand the way it does when a person waves.
    pivot: V2,
    /// Off-frame shoulder; the upper arm joins it to the elbow.
    shoulder: V2,
    fore_len: f64,
    finger_phase: f64,
    // Light and camera.
    light: V2,
    flicker_freq: f64,
    flicker_phase: f64,
    seed: u64,
}

/// Pose of the whole arm at one instant.
#[derive(Clone, Copy, Debug)]
struct Pose {
    palm: V2,
    /// Unit vector from the palm centre towards the fingers.
    axis: V2,
    wrist: V2,
    elbow: V2,
    shoulder: V2,
    spread: f64,
}

impl Scene {
    fn new(cfg: &SynthConfig) -> Scene {
        let mut rng = stream(cfg.seed, STREAM_SCENE, 0);
        let (w, h) = (f64::from(cfg.width), f64::from(cfg.height));
        let palm_len = h * rng.range(0.085, 0.115);
        let palm_wid = palm_len * rng.range(0.86, 0.94);
        let skin = skin_tone(&mut rng);
        // Palms are lighter and pinker than the back of the hand and arm.
        let palm_skin = skin.mix(Bgr::new(185.0, 195.0, 240.0), 0.12);
        let arm_skin = skin.scaled(0.96);
        let arm_side = if rng.chance(0.5) { -1.0 } else { 1.0 };
        let cx = w * (0.5 + rng.range(-0.035, 0.035));
        let cy = h * (0.5 + rng.range(-0.02, 0.03));
        let (mut ax, mut ay, freq) = match cfg.motion {
            Motion::Wave => (
                w * rng.range(0.21, 0.26),
                h * rng.range(0.03, 0.045),
                rng.range(0.85, 1.1),
            ),
            Motion::Circle => {
                let ax = w * rng.range(0.20, 0.23);
                (ax, ax.min(h * 0.26), rng.range(0.45, 0.55))
            }
            Motion::Figure8 => (
                w * rng.range(0.25, 0.29),
                h * rng.range(0.19, 0.23),
                rng.range(0.35, 0.45),
            ),
        };
        // Keep the whole hand (palm, fingers above, thumb beside) in frame
        // even on extreme aspect ratios.
        ax = ax
            .min(w * 0.5 - (cx - w * 0.5).abs() - 1.6 * palm_len)
            .max(0.0);
        ay = ay
            .min(cy - 2.1 * palm_len)
            .min(h - cy - 1.2 * palm_len)
            .max(0.0);
        let phase = rng.range(0.0, TAU);
        let dir = if rng.chance(0.5) { 1.0 } else { -1.0 };
        let entry = match cfg.motion {
            Motion::Wave => Entry::Bottom,
            _ if rng.chance(0.6) => Entry::Bottom,
            _ => Entry::Side,
        };
        let (pivot, shoulder) = match entry {
            Entry::Bottom => (
                v2(
                    cx + arm_side * w * rng.range(0.06, 0.14),
                    cy + h * rng.range(1.0, 1.3),
                ),
                v2(
                    cx + arm_side * w * rng.range(0.28, 0.36),
                    h * rng.range(1.25, 1.4),
                ),
            ),
            Entry::Side => (
                v2(
                    cx + arm_side * w * rng.range(0.9, 1.3),
                    cy + h * rng.range(0.8, 1.1),
                ),
                v2(0.5 * w + arm_side * w * 0.72, h * rng.range(0.72, 0.85)),
            ),
        };
        let light = v2(-0.55 * arm_side, -0.85).unit_or(UP);
        Scene {
            w,
            h,
            motion: cfg.motion,
            cx,
            cy,
            ax,
            ay,
            freq,
            phase,
            dir,
            drift_phase: rng.range(0.0, TAU),
            palm_len,
            palm_wid,
            skin,
            palm_skin,
            arm_skin,
            arm_side,
            pivot,
            shoulder,
            fore_len: palm_len * rng.range(2.4, 2.7),
            finger_phase: rng.range(0.0, TAU),
            light,
            flicker_freq: rng.range(0.6, 1.4),
            flicker_phase: rng.range(0.0, TAU),
            seed: cfg.seed,
        }
    }

    /// The ground-truth path: a pure function of time.
    fn palm_at(&self, t: f64) -> V2 {
        let th = TAU * self.freq * t + self.phase;
        // A slow, small drift so the motion is not perfectly periodic, as a
        // person's is not.
        let drift = v2(
            0.010 * self.w * (TAU * 0.11 * t + self.drift_phase).sin(),
            0.012 * self.h * (TAU * 0.07 * t + 1.3 * self.drift_phase).sin(),
        );
        let p = match self.motion {
            Motion::Wave => {
                // The palm swings about the elbow: lower at both ends.
                let s = th.sin();
                v2(self.cx + self.ax * s, self.cy + self.ay * (s * s - 0.5))
            }
            Motion::Circle => v2(
                self.cx + self.ax * th.cos(),
                self.cy + self.dir * self.ay * th.sin(),
            ),
            Motion::Figure8 => {
                // Lemniscate of Bernoulli, stretched vertically to ±ay.
                let (s, c) = th.sin_cos();
                let den = 1.0 + s * s;
                v2(
                    self.cx + self.ax * c / den,
                    self.cy + self.dir * self.ay * 2.0 * s * c / den,
                )
            }
        };
        p + drift
    }

    /// Direction of the hand (palm centre → fingers).
    fn axis_at(&self, t: f64, palm: V2) -> V2 {
        let th = TAU * self.freq * t + self.phase;
        let from_pivot = (palm - self.pivot).unit_or(UP);
        let base = (UP * 0.6 + from_pivot * 0.4).unit_or(UP);
        let tilt = match self.motion {
            // The hand leans into each sweep.
            Motion::Wave => 0.22 * th.sin(),
            _ => 0.08 * (th + 0.7).sin(),
        };
        base.rotate(tilt)
    }

    fn pose(&self, t: f64) -> Pose {
        let palm = self.palm_at(t);
        let axis = self.axis_at(t, palm);
        let wrist = palm - axis * (self.palm_len * 0.52);
        let elbow = wrist + (self.pivot - wrist).unit_or(-UP) * self.fore_len;
        let spread = 1.0 + 0.35 * (TAU * 0.6 * t + self.finger_phase).sin();
        Pose {
            palm,
            axis,
            wrist,
            elbow,
            shoulder: self.shoulder,
            spread,
        }
    }

    fn flicker_gain(&self, flicker: f64, k: u64, t: f64) -> f64 {
        let mut rng = stream(self.seed, STREAM_FRAME, k);
        let slow = (TAU * self.flicker_freq * t + self.flicker_phase).sin();
        let jitter = rng.range(-1.0, 1.0);
        1.0 + flicker * (0.65 * slow + 0.35 * jitter)
    }

    fn draw_arm(&self, cv: &mut Canvas<'_>, pose: &Pose) -> Result<(), SynthError> {
        let wp = self.palm_wid;
        let upper = Shape::Capsule {
            a: pose.shoulder,
            ra: 0.66 * wp,
            b: pose.elbow,
            rb: 0.50 * wp,
        };
        cv.shaded(&upper, self.arm_skin.scaled(0.97), 0.78, 1.06)?;
        let fore = Shape::Capsule {
            a: pose.elbow,
            ra: 0.47 * wp,
            b: pose.wrist,
            rb: 0.33 * wp,
        };
        cv.shaded(&fore, self.arm_skin, 0.78, 1.08)
    }

    /// The hand point of a pose: the mean of the wrist and the four finger
    /// roots (knuckles), as the references of real clips define it.
    fn hand_point(&self, pose: &Pose) -> V2 {
        let (a, b) = (0.5 * self.palm_len, 0.5 * self.palm_wid);
        let across = pose.axis.perp() * -self.arm_side;
        let mut sum = pose.wrist;
        for [root_x, root_y, ..] in FINGERS {
            sum = sum + pose.palm + across * (root_x * b) + pose.axis * (root_y * a);
        }
        sum * (1.0 / (1 + FINGERS.len()) as f64)
    }

    fn draw_hand(&self, cv: &mut Canvas<'_>, pose: &Pose) -> Result<(), SynthError> {
        let (lp, wp) = (self.palm_len, self.palm_wid);
        let (a, b) = (0.5 * lp, 0.5 * wp);
        let up = pose.axis;
        // Thumb side: towards the body centre, i.e. away from the arm side.
        let across = up.perp() * -self.arm_side;
        let local = |x: f64, y: f64| pose.palm + across * x + up * y;
        let dir = |ang: f64| (up * ang.cos() + across * ang.sin()).unit_or(up);

        // Thumb: two segments, abducted ~48° then bending back up.
        let t0 = local(0.45 * b, -0.35 * a);
        let t1 = t0 + dir(0.84) * (0.50 * lp);
        let t2 = t1 + dir(0.36 + 0.05 * (pose.spread - 1.0)) * (0.40 * lp);
        let thumb_r = 0.13 * wp;
        cv.shaded(
            &Shape::Capsule {
                a: t0,
                ra: thumb_r * 1.25,
                b: t1,
                rb: thumb_r,
            },
            self.skin,
            0.8,
            1.08,
        )?;
        cv.shaded(
            &Shape::Capsule {
                a: t1,
                ra: thumb_r,
                b: t2,
                rb: thumb_r * 0.88,
            },
            self.skin,
            0.8,
            1.08,
        )?;

        for [root_x, root_y, len, rad, splay] in FINGERS {
            let base = local(root_x * b, root_y * a);
            let d = dir(splay * pose.spread);
            let tip = base + d * (len * lp);
            let r = rad * wp;
            cv.shaded(
                &Shape::Capsule {
                    a: base,
                    ra: r,
                    b: tip,
                    rb: r * 0.86,
                },
                self.skin,
                0.8,
                1.08,
            )?;
            // Joint creases at the two finger joints.
            let crease = self.skin.scaled(0.8);
            let side = d.perp();
            for f in [0.42, 0.72] {
                let c = base + (tip - base) * f;
                let rr = r * lerp(1.0, 0.86, f) * 0.75;
                cv.line(c - side * rr, c + side * rr, crease, 1)?;
            }
        }

        // The palm, drawn last so it covers the finger and thumb roots.
        let palm = Shape::Blob {
            c: pose.palm,
            axis: up,
            sx: b,
            sy: a,
            n: 2.6,
        };
        cv.shaded(&palm, self.palm_skin, 0.82, 1.08)?;

        // Palm lines, faint: heart, head and life line.
        let line_col = self.palm_skin.scaled(0.84);
        let pts = |spec: &[(f64, f64)]| -> Vec<V2> {
            spec.iter().map(|&(x, y)| local(x * b, y * a)).collect()
        };
        cv.polyline(
            &pts(&[(-0.92, 0.50), (-0.45, 0.40), (0.05, 0.44), (0.50, 0.64)]),
            line_col,
            1,
        )?;
        cv.polyline(
            &pts(&[(0.82, 0.32), (0.30, 0.12), (-0.30, 0.02), (-0.72, -0.06)]),
            line_col,
            1,
        )?;
        cv.polyline(
            &pts(&[(0.80, 0.34), (0.45, 0.06), (0.30, -0.35), (0.34, -0.86)]),
            line_col,
            1,
        )
    }
}

// ---------------------------------------------------------------------------
// Distractors
// ---------------------------------------------------------------------------

/// Non-skin colours for the distracting objects (BGR).
const DISTRACTOR_COLOURS: [Bgr; 5] = [
    Bgr::new(200.0, 95.0, 40.0),
    Bgr::new(60.0, 150.0, 50.0),
    Bgr::new(55.0, 55.0, 58.0),
    Bgr::new(40.0, 190.0, 215.0),
    Bgr::new(150.0, 150.0, 40.0),
];

/// One brief movement of a small object, placed away from the hand's path.
#[derive(Clone, Copy, Debug)]
struct Distractor {
    from: V2,
    to: V2,
    radius: f64,
    colour: Bgr,
}

impl Distractor {
    /// The event of the window containing `t`, if one is under way at `t`.
    fn active_at(scene: &Scene, t: f64) -> Option<(Distractor, V2)> {
        // `t` is k / fps, never negative.
        let window = (t.max(0.0) / DISTRACTOR_PERIOD_S).floor();
        let mut rng = stream(scene.seed, STREAM_DISTRACTOR, window as u64);
        let dur = rng.range(0.4, 0.9);
        let t0 = window * DISTRACTOR_PERIOD_S + rng.range(0.0, DISTRACTOR_PERIOD_S - dur);
        let (w, h) = (scene.w, scene.h);
        // Corners the hand never reaches: both top corners and the bottom
        // corner away from the arm.
        let far_x = if scene.arm_side < 0.0 { 0.89 } else { 0.11 };
        let zone = rng.pick(&[(0.10, 0.13), (0.90, 0.13), (far_x, 0.88)]);
        let centre = v2(zone.0 * w, zone.1 * h);
        let half = v2(0.055 * w, 0.06 * h);
        let from = centre + v2(half.x * rng.range(-1.0, 1.0), half.y * rng.range(-1.0, 1.0));
        // Swing through the zone centre to the mirrored point.
        let to = centre * 2.0 - from;
        let d = Distractor {
            from,
            to,
            radius: h * rng.range(0.022, 0.034),
            colour: rng.pick(&DISTRACTOR_COLOURS),
        };
        let tau = (t - t0) / dur;
        if (0.0..=1.0).contains(&tau) {
            let ease = 0.5 - 0.5 * (PI * tau).cos();
            Some((d, d.from + (d.to - d.from) * ease))
        } else {
            None
        }
    }

    fn draw(&self, cv: &mut Canvas<'_>, at: V2) -> Result<(), SynthError> {
        cv.shaded(&Shape::circle(at, self.radius), self.colour, 0.7, 1.15)
    }
}

// ---------------------------------------------------------------------------
// Background
// ---------------------------------------------------------------------------

/// Non-skin wall colours (BGR): blue-grey, sage, lavender grey, light grey.
const WALL_COLOURS: [Bgr; 4] = [
    Bgr::new(196.0, 188.0, 176.0),
    Bgr::new(168.0, 188.0, 172.0),
    Bgr::new(200.0, 184.0, 186.0),
    Bgr::new(186.0, 186.0, 182.0),
];

const BOOK_COLOURS: [Bgr; 7] = [
    Bgr::new(110.0, 50.0, 30.0),
    Bgr::new(50.0, 90.0, 40.0),
    Bgr::new(130.0, 130.0, 128.0),
    Bgr::new(228.0, 228.0, 222.0),
    Bgr::new(38.0, 36.0, 36.0),
    Bgr::new(125.0, 120.0, 30.0),
    Bgr::new(40.0, 165.0, 195.0),
];

/// Fills `mat` (already allocated) with Gaussian values from OpenCV's RNG,
/// seeded from our own generator.
fn fill_normal(mat: &mut Mat, seed: u64, mean: f64, sigma: f64) -> Result<(), SynthError> {
    let mut rng = core::RNG::new(seed | 1).ctx("creating a random generator")?;
    rng.fill(
        mat,
        core::RNG_NORMAL,
        &Scalar::all(mean),
        &Scalar::all(sigma),
        false,
    )
    .ctx("generating noise")
}

/// The static room, drawn once. Laid out for an arm on the image-left and
/// mirrored for the other side, so the window (and the light) is always on
/// the arm's side and the wooden cabinet on the other.
fn render_background(scene: &Scene, cfg: &SynthConfig) -> Result<Mat, SynthError> {
    let (w, h) = (scene.w, scene.h);
    let size = Size::new(cfg.width, cfg.height);
    let mut rng = stream(cfg.seed, STREAM_SCENE, 1);
    let wall = rng.pick(&WALL_COLOURS).jitter(&mut rng, 6.0);

    // Lighting: a coarse grid of brightness, bright near the window (top
    // left), smoothly interpolated over the frame.
    let mut grid = Mat::new_rows_cols_with_default(3, 4, CV_32FC3, Scalar::all(0.0))
        .ctx("allocating the light grid")?;
    for r in 0..3 {
        for c in 0..4 {
            let d = (f64::from(c) / 3.0).hypot(f64::from(r) / 2.0 * 0.8);
            let k = 1.08 - 0.16 * d + rng.range(-0.025, 0.025);
            let col = wall.scaled(k).0;
            *grid
                .at_2d_mut::<core::Vec3f>(r, c)
                .ctx("writing the light grid")? = core::Vec3f::from(col.map(|v| v as f32));
        }
    }
    let mut lit = Mat::default();
    imgproc::resize(&grid, &mut lit, size, 0.0, 0.0, imgproc::INTER_CUBIC)
        .ctx("interpolating the wall light")?;

    // Plaster: low-frequency blotches of brightness.
    let small = Size::new((cfg.width / 12).max(2), (cfg.height / 12).max(2));
    let mut blotch = Mat::new_size_with_default(small, CV_32FC1, Scalar::all(0.0))
        .ctx("allocating the plaster")?;
    fill_normal(&mut blotch, rng.next_u64(), 0.0, 1.0)?;
    let mut blotch_big = Mat::default();
    imgproc::resize(
        &blotch,
        &mut blotch_big,
        size,
        0.0,
        0.0,
        imgproc::INTER_CUBIC,
    )
    .ctx("scaling the plaster")?;
    let mut blotch3 = Mat::default();
    imgproc::cvt_color(&blotch_big, &mut blotch3, imgproc::COLOR_GRAY2BGR, 0)
        .ctx("expanding the plaster")?;
    let mut textured = Mat::default();
    core::add_weighted(&lit, 1.0, &blotch3, 3.5, 0.0, &mut textured, -1)
        .ctx("texturing the wall")?;
    let mut img = Mat::default();
    textured
        .convert_to(&mut img, CV_8UC3, 1.0, 0.0)
        .ctx("converting the wall")?;

    let mut pts = Vec::new();
    let mut cv = Canvas {
        img: &mut img,
        pts: &mut pts,
        light: v2(-0.55, -0.85).unit_or(UP),
    };

    let floor_y = h * rng.range(0.84, 0.88);

    // Window, top left: frame, sky, a couple of clouds, glazing bars.
    let (wx0, wy0) = (w * rng.range(0.03, 0.07), h * rng.range(0.05, 0.08));
    let (wx1, wy1) = (
        wx0 + w * rng.range(0.2, 0.25),
        wy0 + h * rng.range(0.30, 0.36),
    );
    let frame_col = Bgr::new(232.0, 234.0, 234.0);
    cv.rect(
        wx0 - 6.0,
        wy0 - 6.0,
        wx1 + 6.0,
        wy1 + 6.0,
        frame_col.scaled(0.8),
    )?;
    cv.rect(wx0 - 4.0, wy0 - 4.0, wx1 + 4.0, wy1 + 4.0, frame_col)?;
    let sky = Bgr::new(238.0, 214.0, 186.0);
    let bands = 12;
    for i in 0..bands {
        let f = f64::from(i) / f64::from(bands);
        let y0 = lerp(wy0, wy1, f);
        let y1 = lerp(wy0, wy1, f + 1.0 / f64::from(bands));
        cv.rect(
            wx0,
            y0,
            wx1,
            y1 + 1.0,
            sky.mix(Bgr::new(245.0, 240.0, 232.0), f),
        )?;
    }
    for _ in 0..3 {
        let c = v2(
            rng.range(wx0 + 10.0, wx1 - 10.0),
            rng.range(wy0 + 10.0, wy0 + (wy1 - wy0) * 0.5),
        );
        let blob = Shape::Blob {
            c,
            axis: UP,
            sx: w * rng.range(0.025, 0.05),
            sy: h * rng.range(0.012, 0.022),
            n: 2.0,
        };
        cv.fill(&blob, Bgr::new(250.0, 249.0, 248.0))?;
    }
    let bar = (w * 0.006).max(2.0);
    let mx = 0.5 * (wx0 + wx1);
    let my = 0.5 * (wy0 + wy1);
    cv.rect(mx - bar, wy0, mx + bar, wy1, frame_col)?;
    cv.rect(wx0, my - bar, wx1, my + bar, frame_col)?;

    // Picture frame near the top centre with an abstract, non-skin print.
    let (px0, py0) = (w * rng.range(0.38, 0.44), h * rng.range(0.06, 0.10));
    let (px1, py1) = (
        px0 + w * rng.range(0.14, 0.18),
        py0 + h * rng.range(0.17, 0.21),
    );
    cv.rect(
        px0 - 3.0,
        py0 - 3.0,
        px1 + 5.0,
        py1 + 5.0,
        wall.scaled(0.75),
    )?; // shadow
    cv.rect(px0, py0, px1, py1, Bgr::new(30.0, 30.0, 32.0))?;
    let inset = (px1 - px0) * 0.08;
    cv.rect(
        px0 + inset,
        py0 + inset,
        px1 - inset,
        py1 - inset,
        Bgr::new(236.0, 238.0, 238.0),
    )?;
    let (ix0, iy0, ix1, iy1) = (
        px0 + 2.0 * inset,
        py0 + 2.0 * inset,
        px1 - 2.0 * inset,
        py1 - 2.0 * inset,
    );
    cv.rect(ix0, iy0, ix1, iy1, Bgr::new(150.0, 120.0, 60.0))?;
    cv.rect(
        ix0,
        lerp(iy0, iy1, 0.6),
        ix1,
        iy1,
        Bgr::new(70.0, 110.0, 40.0),
    )?;
    cv.fill(
        &Shape::circle(
            v2(lerp(ix0, ix1, 0.7), lerp(iy0, iy1, 0.3)),
            (ix1 - ix0) * 0.13,
        ),
        Bgr::new(70.0, 210.0, 235.0),
    )?;

    // Bookshelf, right side, above the cabinet.
    let (sx0, sx1) = (w * rng.range(0.74, 0.77), w * rng.range(0.96, 0.99));
    let shelf_y = h * rng.range(0.44, 0.48);
    let board = Bgr::new(215.0, 215.0, 212.0);
    let mut x = sx0 + 4.0;
    while x < sx1 - 8.0 {
        let bw = w * rng.range(0.012, 0.022);
        let bh = h * rng.range(0.09, 0.15);
        let col = rng.pick(&BOOK_COLOURS).jitter(&mut rng, 8.0);
        let lean = if rng.chance(0.12) { 0.25 * bh } else { 0.0 };
        let x1 = (x + bw).min(sx1 - 4.0);
        cv.fill_book(x, x1, shelf_y, bh, lean, col)?;
        x += bw + w * rng.range(0.0, 0.004);
    }
    cv.rect(sx0, shelf_y, sx1, shelf_y + h * 0.018, board)?;
    cv.rect(
        sx0,
        shelf_y + h * 0.018,
        sx1,
        shelf_y + h * 0.026,
        wall.scaled(0.72),
    )?;

    // Wooden cabinet, right side: the deliberately skin-ish object.
    let (cx0, cx1) = (w * rng.range(0.72, 0.76), w * rng.range(0.95, 0.985));
    let cy0 = h * rng.range(0.55, 0.6);
    let wood = Bgr::new(102.0, 148.0, 192.0).jitter(&mut rng, 6.0);
    cv.rect(
        cx0 + 4.0,
        cy0 + 4.0,
        cx1 + 6.0,
        floor_y + 2.0,
        wall.scaled(0.7),
    )?;
    cv.rect(cx0, cy0, cx1, floor_y, wood)?;
    cv.rect(cx0, cy0, cx1, cy0 + h * 0.02, wood.scaled(1.1))?;
    // Wood grain: wavy lines of slightly different tone.
    let grain_step = (w * 0.008).max(3.0);
    let mut gx = cx0 + grain_step * 0.5;
    while gx < cx1 {
        let phase = rng.range(0.0, TAU);
        let amp = rng.range(0.5, 2.0);
        let tone = wood.scaled(rng.range(0.86, 1.06));
        let n = 12;
        let line: Vec<V2> = (0..=n)
            .map(|i| {
                let y = lerp(cy0 + h * 0.02, floor_y, f64::from(i) / f64::from(n));
                v2(gx + amp * (y * 0.04 + phase).sin(), y)
            })
            .collect();
        cv.polyline(&line, tone, 1)?;
        gx += grain_step * rng.range(0.6, 1.4);
    }
    let mid = 0.5 * (cx0 + cx1);
    cv.line(
        v2(mid, cy0 + h * 0.03),
        v2(mid, floor_y - 2.0),
        wood.scaled(0.6),
        1,
    )?;
    for kx in [mid - w * 0.012, mid + w * 0.012] {
        cv.fill(
            &Shape::circle(v2(kx, lerp(cy0, floor_y, 0.35)), h * 0.007),
            Bgr::new(60.0, 60.0, 62.0),
        )?;
    }

    // Light switch beside the window.
    let (lx, ly) = (wx1 + w * 0.06, h * 0.5);
    cv.rect(
        lx + 2.0,
        ly + 2.0,
        lx + w * 0.028 + 2.0,
        ly + h * 0.05 + 2.0,
        wall.scaled(0.8),
    )?;
    cv.rect(
        lx,
        ly,
        lx + w * 0.028,
        ly + h * 0.05,
        Bgr::new(232.0, 234.0, 232.0),
    )?;

    if cfg.face {
        draw_face(&mut cv, scene, floor_y, &mut rng)?;
    }

    // The desk in front of everything standing on the floor.
    let desk = Bgr::new(92.0, 82.0, 74.0).jitter(&mut rng, 8.0);
    cv.rect(-1.0, floor_y, w + 1.0, h + 1.0, desk)?;
    cv.rect(
        -1.0,
        floor_y,
        w + 1.0,
        floor_y + h * 0.012,
        desk.scaled(1.45),
    )?;
    cv.rect(
        -1.0,
        floor_y + h * 0.012,
        w + 1.0,
        floor_y + h * 0.03,
        desk.scaled(0.7),
    )?;

    // Plant on the desk, left: a grey pot with green leaves.
    let pot_x = w * rng.range(0.06, 0.14);
    let pot_w = w * 0.05;
    let pot_top = floor_y - h * 0.075;
    cv.rect(
        pot_x - pot_w * 0.5,
        pot_top,
        pot_x + pot_w * 0.5,
        floor_y + h * 0.02,
        Bgr::new(120.0, 118.0, 115.0),
    )?;
    for i in 0..9 {
        let ang = lerp(-1.1, 1.1, f64::from(i) / 8.0) + rng.range(-0.12, 0.12);
        let len = h * rng.range(0.05, 0.09);
        let dir = UP.rotate(ang);
        let c = v2(pot_x, pot_top) + dir * (len * 0.55);
        let leaf = Shape::Blob {
            c,
            axis: dir,
            sx: len * 0.17,
            sy: len * 0.5,
            n: 2.0,
        };
        cv.shaded(
            &leaf,
            Bgr::new(45.0, 130.0, 55.0).jitter(&mut rng, 15.0),
            0.75,
            1.1,
        )?;
    }

    // Lens softness, then fine film grain on top (which stays sharp).
    let mut soft = Mat::default();
    imgproc::gaussian_blur(
        &img,
        &mut soft,
        Size::new(0, 0),
        0.7,
        0.7,
        core::BORDER_REFLECT,
    )
    .ctx("softening the background")?;
    let mut grain =
        Mat::new_size_with_default(size, CV_8UC3, Scalar::all(0.0)).ctx("allocating grain")?;
    fill_normal(&mut grain, rng.next_u64(), 128.0, 1.5)?;
    let mut grained = Mat::default();
    core::add_weighted(&soft, 1.0, &grain, 1.0, -128.0, &mut grained, -1).ctx("adding grain")?;

    if scene.arm_side > 0.0 {
        let mut flipped = Mat::default();
        core::flip(&grained, &mut flipped, 1).ctx("mirroring the background")?;
        Ok(flipped)
    } else {
        Ok(grained)
    }
}

impl Canvas<'_> {
    fn fill_book(
        &mut self,
        x0: f64,
        x1: f64,
        bottom: f64,
        height: f64,
        lean: f64,
        col: Bgr,
    ) -> Result<(), SynthError> {
        self.pts.clear();
        self.pts.extend(
            [
                v2(x0, bottom),
                v2(x1, bottom),
                v2(x1 + lean, bottom - height),
                v2(x0 + lean, bottom - height),
            ]
            .map(fixed),
        );
        self.fill_pts(col)?;
        // A lighter band on the spine, like a label.
        let y = bottom - height * 0.75;
        self.line(
            v2(x0 + 1.5 + lean * 0.75, y),
            v2(x1 - 1.5 + lean * 0.75, y),
            col.scaled(1.5),
            1,
        )
    }
}

/// A face-like ellipse with hair, features, neck and shoulders, opposite the
/// window (it is mirrored with the rest of the background).
fn draw_face(
    cv: &mut Canvas<'_>,
    scene: &Scene,
    floor_y: f64,
    rng: &mut SplitMix64,
) -> Result<(), SynthError> {
    let (w, h) = (scene.w, scene.h);
    let c = v2(w * 0.63, h * 0.17);
    let (fx, fy) = (h * 0.062, h * 0.085);
    let skin = scene.skin.jitter(rng, 5.0);
    let shirt = rng.pick(&[
        Bgr::new(120.0, 70.0, 40.0),
        Bgr::new(90.0, 90.0, 90.0),
        Bgr::new(60.0, 100.0, 50.0),
    ]);
    // Rounded shoulders and a torso that continues behind the desk, shaded
    // as one piece.
    let shoulder_y = c.y + fy * 1.45 + h * 0.07;
    let half_width = (w * 0.15).min(h * 0.22);
    let r = h * 0.07;
    let body = Shape::Blob {
        c: v2(c.x, floor_y),
        axis: UP,
        sx: half_width * 0.88,
        sy: floor_y - shoulder_y,
        n: 4.0,
    };
    let shoulders = Shape::Capsule {
        a: v2(c.x - half_width + r, shoulder_y),
        ra: r,
        b: v2(c.x + half_width - r, shoulder_y),
        rb: r,
    };
    // Flat fabric (layered shading would show a seam between the pieces),
    // with folds where the arms hang.
    cv.fill(&body, shirt)?;
    cv.fill(&shoulders, shirt)?;
    for side in [-1.0, 1.0] {
        let x = c.x + side * half_width * 0.62;
        cv.line(
            v2(x, shoulder_y + r),
            v2(x + side * half_width * 0.05, floor_y),
            shirt.scaled(0.75),
            2,
        )?;
    }
    let neck = Shape::Capsule {
        a: c + v2(0.0, fy * 0.6),
        ra: fx * 0.55,
        b: c + v2(0.0, fy * 1.55),
        rb: fx * 0.6,
    };
    cv.shaded(&neck, skin.scaled(0.85), 0.8, 1.0)?;
    let hair_col = Bgr::new(30.0, 38.0, 50.0).jitter(rng, 10.0);
    cv.fill(
        &Shape::Blob {
            c: c - v2(0.0, fy * 0.18),
            axis: UP,
            sx: fx * 1.12,
            sy: fy * 1.02,
            n: 2.2,
        },
        hair_col,
    )?;
    for side in [-1.0, 1.0] {
        cv.fill(
            &Shape::circle(c + v2(side * fx * 1.0, fy * 0.05), fx * 0.2),
            skin.scaled(0.88),
        )?;
    }
    let face = Shape::Blob {
        c,
        axis: UP,
        sx: fx,
        sy: fy,
        n: 2.0,
    };
    cv.shaded(&face, skin, 0.82, 1.08)?;
    // Fringe.
    cv.fill(
        &Shape::Blob {
            c: c - v2(0.0, fy * 0.78),
            axis: UP,
            sx: fx * 0.9,
            sy: fy * 0.3,
            n: 2.0,
        },
        hair_col,
    )?;
    for side in [-1.0, 1.0] {
        let e = c + v2(side * fx * 0.4, -fy * 0.12);
        cv.line(
            e + v2(-fx * 0.2, -fy * 0.16),
            e + v2(fx * 0.2, -fy * 0.18),
            hair_col,
            2,
        )?;
        cv.fill(
            &Shape::Blob {
                c: e,
                axis: UP,
                sx: fx * 0.17,
                sy: fy * 0.07,
                n: 2.0,
            },
            Bgr::new(235.0, 235.0, 235.0),
        )?;
        cv.fill(&Shape::circle(e, fy * 0.055), Bgr::new(40.0, 45.0, 50.0))?;
    }
    cv.line(
        c + v2(0.0, -fy * 0.05),
        c + v2(fx * 0.08, fy * 0.25),
        skin.scaled(0.75),
        1,
    )?;
    cv.polyline(
        &[
            c + v2(-fx * 0.3, fy * 0.48),
            c + v2(0.0, fy * 0.53),
            c + v2(fx * 0.3, fy * 0.48),
        ],
        Bgr::new(80.0, 80.0, 150.0).mix(skin, 0.4),
        2,
    )
}

// ---------------------------------------------------------------------------
// Renderer
// ---------------------------------------------------------------------------

/// Per-render working memory, kept between frames so that, once warmed up,
/// rendering makes no frame-sized (or point-buffer) allocations.
struct Scratch {
    canvas: Mat,
    pts: Vec<Point>,
}

/// Renders the frames of one configured clip.
///
/// `render` takes `&self`, so one renderer can be shared between threads;
/// its working buffer is behind a mutex (renders are serialised).
pub struct SynthRenderer {
    cfg: SynthConfig,
    frames: u64,
    scene: Scene,
    background: Mat,
    /// Sensor noise around 128, `NOISE_PAD` larger than the frame each way;
    /// `None` when `noise_sigma` is 0.
    noise: Option<Mat>,
    scratch: Mutex<Scratch>,
}

impl fmt::Debug for SynthRenderer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SynthRenderer")
            .field("cfg", &self.cfg)
            .field("frames", &self.frames)
            .finish_non_exhaustive()
    }
}

impl SynthRenderer {
    /// Validates the config and precomputes the background and noise field.
    pub fn new(cfg: SynthConfig) -> Result<Self, SynthError> {
        cfg.validate()?;
        let scene = Scene::new(&cfg);
        let background = render_background(&scene, &cfg)?;
        let noise = if cfg.noise_sigma > 0.0 {
            let size = Size::new(cfg.width + NOISE_PAD, cfg.height + NOISE_PAD);
            let mut n = Mat::new_size_with_default(size, CV_8UC3, Scalar::all(128.0))
                .ctx("allocating the noise field")?;
            fill_normal(
                &mut n,
                stream(cfg.seed, STREAM_NOISE, 0).next_u64(),
                128.0,
                cfg.noise_sigma,
            )?;
            Some(n)
        } else {
            None
        };
        let frames = frame_count_of(cfg.seconds, cfg.fps);
        Ok(Self {
            cfg,
            frames,
            scene,
            background,
            noise,
            scratch: Mutex::new(Scratch {
                canvas: Mat::default(),
                pts: Vec::with_capacity(128),
            }),
        })
    }

    pub fn config(&self) -> &SynthConfig {
        &self.cfg
    }

    /// Number of frames in the clip: `round(seconds * fps)`.
    pub fn frame_count(&self) -> u64 {
        self.frames
    }

    /// Palm length (heel to finger roots) in pixels, a natural unit for
    /// detector error tolerances.
    pub fn palm_length_px(&self) -> f64 {
        self.scene.palm_len
    }

    /// The palm centre of frame `k` (the mean of wrist and knuckles).
    /// Defined for every `k`, also past the end of the clip (the motion
    /// simply continues).
    pub fn truth(&self, k: u64) -> TruthRow {
        let t_s = k as f64 / self.cfg.fps;
        let p = self.scene.hand_point(&self.scene.pose(t_s));
        TruthRow {
            frame: k,
            t_s,
            x_px: p.x,
            y_px: p.y,
        }
    }

    /// Renders frame `k` (BGR, `width`×`height`) into `out`, reusing its
    /// buffer when it already has that size and type. Like [`Self::truth`],
    /// any `k` is valid.
    pub fn render(&self, k: u64, out: &mut Mat) -> Result<(), SynthError> {
        let t = k as f64 / self.cfg.fps;
        // The scratch content is fully rewritten each frame, so a panic in
        // another thread mid-render leaves nothing worth refusing over.
        let mut guard = self.scratch.lock().unwrap_or_else(PoisonError::into_inner);
        let Scratch { canvas, pts } = &mut *guard;
        self.background
            .copy_to(canvas)
            .ctx("copying the background")?;
        let mut cv = Canvas {
            img: canvas,
            pts,
            light: self.scene.light,
        };
        if self.cfg.distractors {
            if let Some((d, at)) = Distractor::active_at(&self.scene, t) {
                d.draw(&mut cv, at)?;
            }
        }
        let pose = self.scene.pose(t);
        self.scene.draw_arm(&mut cv, &pose)?;
        self.scene.draw_hand(&mut cv, &pose)?;

        // Camera: global gain (flicker) on the scene, then sensor noise,
        // which does not flicker. One pass either way.
        let gain = self.scene.flicker_gain(self.cfg.flicker, k, t);
        match &self.noise {
            Some(noise) => {
                let mut rng = stream(self.cfg.seed, STREAM_NOISE, k.wrapping_add(1));
                let ox = (rng.next_u64() % NOISE_PAD as u64) as i32;
                let oy = (rng.next_u64() % NOISE_PAD as u64) as i32;
                let window = Mat::roi(noise, Rect::new(ox, oy, self.cfg.width, self.cfg.height))
                    .ctx("selecting the noise window")?;
                core::add_weighted(&*canvas, gain, &window, 1.0, -128.0, out, -1)
                    .ctx("adding sensor noise")
            }
            None => canvas
                .convert_to(out, CV_8UC3, gain, 0.0)
                .ctx("applying flicker"),
        }
    }
}

// ---------------------------------------------------------------------------
// Files
// ---------------------------------------------------------------------------

/// `dir/F.mp4` → `dir/F.truth.csv`.
pub fn truth_csv_path(video_path: &Path) -> PathBuf {
    let stem = video_path
        .file_stem()
        .map(|s| s.to_os_string())
        .unwrap_or_default();
    let mut name = stem;
    name.push(".truth.csv");
    video_path.with_file_name(name)
}

/// Removes the temporary files on drop unless the write completed.
struct TempFiles {
    paths: Vec<PathBuf>,
}

impl Drop for TempFiles {
    fn drop(&mut self) {
        for p in &self.paths {
            // Best effort: the file may never have been created.
            let _ = fs::remove_file(p);
        }
    }
}

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes the clip to `video_path` (MP4, fourcc `mp4v`) and its ground truth
/// to [`truth_csv_path`]`(video_path)`, returning the truth rows.
///
/// Both files are written under temporary names in the target directory and
/// renamed at the end, so a failure never leaves half-written files (the
/// truth file is renamed first: a video never appears without its truth).
pub fn write_demo(cfg: &SynthConfig, video_path: &Path) -> Result<Vec<TruthRow>, SynthError> {
    let renderer = SynthRenderer::new(cfg.clone())?;
    let file_name = video_path.file_name().ok_or_else(|| SynthError::BadPath {
        path: video_path.to_path_buf(),
        reason: "has no file name",
    })?;
    let dir = match video_path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    // FFmpeg picks the container from the extension, so the temporary name
    // keeps it (MP4 when there is none).
    let ext = video_path
        .extension()
        .map(|e| e.to_string_lossy().into_owned())
        .unwrap_or_else(|| "mp4".into());
    let unique = format!(
        "{}-{}",
        std::process::id(),
        TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    );
    let base = file_name.to_string_lossy();
    // The directory the user named is made, as every output directory is.
    std::fs::create_dir_all(&dir).map_err(|source| SynthError::Io {
        path: video_path.to_path_buf(),
        source,
    })?;
    let tmp_video = dir.join(format!(".{base}.{unique}.partial.{ext}"));
    let tmp_truth = dir.join(format!(".{base}.{unique}.partial.truth.csv"));
    let truth_path = truth_csv_path(video_path);
    let mut temps = TempFiles {
        paths: vec![tmp_truth.clone(), tmp_video.clone()],
    };

    // The truth first: it is cheap, and an unwritable directory then shows
    // up as a clear I/O error rather than an opaque video-writer failure.
    let rows: Vec<TruthRow> = (0..renderer.frame_count())
        .map(|k| renderer.truth(k))
        .collect();
    write_truth_csv(&tmp_truth, &rows)?;

    let fourcc = videoio::VideoWriter::fourcc(
        VIDEO_FOURCC[0],
        VIDEO_FOURCC[1],
        VIDEO_FOURCC[2],
        VIDEO_FOURCC[3],
    )
    .ctx("computing the fourcc")?;
    let size = Size::new(cfg.width, cfg.height);
    let mut writer = videoio::VideoWriter::new_with_backend(
        &tmp_video,
        videoio::CAP_FFMPEG,
        fourcc,
        cfg.fps,
        size,
        true,
    )
    .ctx("creating the video writer")?;
    if !writer.is_opened().ctx("opening the video writer")? {
        return Err(SynthError::VideoWriter {
            path: video_path.to_path_buf(),
            reason: format!(
                "OpenCV's FFmpeg backend cannot open it with fourcc {} (unknown extension .{ext}?)",
                VIDEO_FOURCC.iter().collect::<String>()
            ),
        });
    }
    let mut frame = Mat::default();
    for k in 0..renderer.frame_count() {
        renderer.render(k, &mut frame)?;
        writer.write(&frame).ctx("writing a video frame")?;
    }
    writer.release().ctx("finishing the video")?;
    crate::stages::source::file::check_written(&tmp_video, renderer.frame_count()).map_err(
        |reason| SynthError::VideoWriter {
            path: video_path.to_path_buf(),
            reason,
        },
    )?;

    fs::rename(&tmp_truth, &truth_path).map_err(io_err(&truth_path))?;
    if let Err(e) = fs::rename(&tmp_video, video_path) {
        // Do not leave a truth file that describes no video.
        let _ = fs::remove_file(&truth_path);
        return Err(io_err(video_path)(e));
    }
    temps.paths.clear();
    Ok(rows)
}

fn write_truth_csv(path: &Path, rows: &[TruthRow]) -> Result<(), SynthError> {
    let file = fs::File::create(path).map_err(io_err(path))?;
    let mut out = BufWriter::new(file);
    // `{}` prints the shortest decimal that parses back to the same f64, so
    // the CSV round-trips exactly.
    let mut write_all = || -> io::Result<()> {
        writeln!(out, "{TRUTH_CSV_HEADER}")?;
        for r in rows {
            writeln!(out, "{},{},{},{}", r.frame, r.t_s, r.x_px, r.y_px)?;
        }
        out.flush()
    };
    write_all().map_err(io_err(path))
}

/// Reads a truth CSV written by [`write_demo`]. Strict: the exact header,
/// four fields per line, finite numbers, frames numbered 0, 1, 2, … and at
/// least one row; errors name the line.
pub fn read_truth_csv(path: &Path) -> Result<Vec<TruthRow>, SynthError> {
    let file = fs::File::open(path).map_err(io_err(path))?;
    let err = |line: usize, reason: String| SynthError::TruthCsv {
        path: path.to_path_buf(),
        line,
        reason,
    };
    let mut rows = Vec::new();
    let mut saw_header = false;
    let mut blank_at: Option<usize> = None;
    for (i, line) in BufReader::new(file).lines().enumerate() {
        let n = i + 1;
        let line = line.map_err(io_err(path))?;
        let line = line.strip_suffix('\r').unwrap_or(&line);
        if let Some(b) = blank_at {
            return Err(err(b, "empty line before the end of the file".into()));
        }
        if !saw_header {
            if line != TRUTH_CSV_HEADER {
                return Err(err(
                    n,
                    format!("expected header {TRUTH_CSV_HEADER:?}, found {line:?}"),
                ));
            }
            saw_header = true;
            continue;
        }
        if line.is_empty() {
            blank_at = Some(n);
            continue;
        }
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != 4 {
            return Err(err(n, format!("expected 4 fields, found {}", fields.len())));
        }
        let frame: u64 = fields[0].parse().map_err(|_| {
            err(
                n,
                format!("frame {:?} is not a non-negative integer", fields[0]),
            )
        })?;
        let expected = rows.len() as u64;
        if frame != expected {
            return Err(err(
                n,
                format!("frame {frame} out of sequence, expected {expected}"),
            ));
        }
        let num = |idx: usize, name: &str| -> Result<f64, SynthError> {
            match fields[idx].parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(err(
                    n,
                    format!("{name} {:?} is not a finite number", fields[idx]),
                )),
            }
        };
        rows.push(TruthRow {
            frame,
            t_s: num(1, "t_s")?,
            x_px: num(2, "x_px")?,
            y_px: num(3, "y_px")?,
        });
    }
    if !saw_header {
        return Err(err(1, "empty file, expected the header".into()));
    }
    if rows.is_empty() {
        return Err(err(2, "no data rows".into()));
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::Vec3b;

    fn cfg(motion: Motion, seed: u64, seconds: f64) -> SynthConfig {
        SynthConfig {
            motion,
            seed,
            seconds,
            ..SynthConfig::default()
        }
    }

    fn rendered(r: &SynthRenderer, k: u64) -> Mat {
        let mut m = Mat::default();
        r.render(k, &mut m).unwrap();
        m
    }

    fn bytes(m: &Mat) -> Vec<u8> {
        m.data_bytes().unwrap().to_vec()
    }

    /// A self-cleaning directory for file tests (no tempfile crate here).
    struct TestDir(PathBuf);

    impl TestDir {
        fn new(name: &str) -> TestDir {
            let p = std::env::temp_dir().join(format!("mimic-synth-{name}-{}", std::process::id()));
            let _ = fs::remove_dir_all(&p);
            fs::create_dir_all(&p).unwrap();
            TestDir(p)
        }

        fn entries(&self) -> Vec<String> {
            let mut v: Vec<String> = fs::read_dir(&self.0)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            v.sort();
            v
        }
    }

    impl Drop for TestDir {
        fn drop(&mut self) {
            let _ = fs::remove_dir_all(&self.0);
        }
    }

    /// Classic YCrCb skin box, the kind of rule a naive detector uses.
    fn skin_mask(frame: &Mat) -> Mat {
        let mut ycc = Mat::default();
        imgproc::cvt_color(frame, &mut ycc, imgproc::COLOR_BGR2YCrCb, 0).unwrap();
        let mut mask = Mat::default();
        core::in_range(
            &ycc,
            &Scalar::new(40.0, 135.0, 80.0, 0.0),
            &Scalar::new(255.0, 180.0, 135.0, 0.0),
            &mut mask,
        )
        .unwrap();
        mask
    }

    #[test]
    fn skin_tones_span_light_to_dark_and_stay_in_the_skin_box() {
        let mut tones = SKIN_ANCHORS.to_vec();
        let mut rng = SplitMix64::new(99);
        tones.extend((0..200).map(|_| skin_tone(&mut rng)));
        // Shadow and highlight extremes of the shading, too.
        let shaded: Vec<Bgr> = tones
            .iter()
            .flat_map(|t| [t.scaled(0.78), *t, t.scaled(1.1)])
            .collect();
        let mut img =
            Mat::new_rows_cols_with_default(1, shaded.len() as i32, CV_8UC3, Scalar::all(0.0))
                .unwrap();
        for (i, t) in shaded.iter().enumerate() {
            *img.at_2d_mut::<Vec3b>(0, i as i32).unwrap() =
                Vec3b::from(t.0.map(|c| c.round() as u8));
        }
        let mask = skin_mask(&img);
        assert_eq!(core::count_non_zero(&mask).unwrap(), shaded.len() as i32);
        let luma = |b: &Bgr| 0.114 * b.0[0] + 0.587 * b.0[1] + 0.299 * b.0[2];
        let (lo, hi) = tones
            .iter()
            .map(luma)
            .fold((f64::MAX, f64::MIN), |(lo, hi), y| (lo.min(y), hi.max(y)));
        assert!(lo < 90.0 && hi > 190.0, "luma range {lo}..{hi}");
    }

    #[test]
    fn motion_names_parse_and_errors_list_valid_names() {
        assert_eq!("wave".parse::<Motion>().unwrap(), Motion::Wave);
        assert_eq!(" Circle ".parse::<Motion>().unwrap(), Motion::Circle);
        assert_eq!("figure8".parse::<Motion>().unwrap(), Motion::Figure8);
        assert_eq!("figure-eight".parse::<Motion>().unwrap(), Motion::Figure8);
        for m in Motion::ALL {
            assert_eq!(m.to_string().parse::<Motion>().unwrap(), m);
        }
        let e = "zigzag".parse::<Motion>().unwrap_err().to_string();
        for name in ["zigzag", "wave", "circle", "figure8", "figure-eight"] {
            assert!(e.contains(name), "{e}");
        }
    }

    #[test]
    fn default_config_is_valid_with_180_frames() {
        let c = SynthConfig::default();
        c.validate().unwrap();
        assert_eq!(
            (c.motion, c.width, c.height, c.seed),
            (Motion::Wave, 640, 480, 1)
        );
        assert!(c.distractors && !c.face);
        assert_eq!(SynthRenderer::new(c).unwrap().frame_count(), 180);
    }

    #[test]
    fn bad_config_values_are_rejected_with_the_field_named() {
        let d = SynthConfig::default();
        let cases: Vec<(SynthConfig, &str)> = vec![
            (
                SynthConfig {
                    seconds: 0.0,
                    ..d.clone()
                },
                "seconds",
            ),
            (
                SynthConfig {
                    seconds: -1.0,
                    ..d.clone()
                },
                "seconds",
            ),
            (
                SynthConfig {
                    seconds: f64::NAN,
                    ..d.clone()
                },
                "seconds",
            ),
            (
                SynthConfig {
                    seconds: f64::INFINITY,
                    ..d.clone()
                },
                "seconds",
            ),
            (
                SynthConfig {
                    seconds: 0.01,
                    ..d.clone()
                },
                "seconds",
            ),
            (
                SynthConfig {
                    fps: 0.0,
                    ..d.clone()
                },
                "fps",
            ),
            (
                SynthConfig {
                    fps: -30.0,
                    ..d.clone()
                },
                "fps",
            ),
            (
                SynthConfig {
                    fps: f64::NAN,
                    ..d.clone()
                },
                "fps",
            ),
            (
                SynthConfig {
                    width: 32,
                    ..d.clone()
                },
                "width",
            ),
            (
                SynthConfig {
                    height: 0,
                    ..d.clone()
                },
                "height",
            ),
            (
                SynthConfig {
                    width: -640,
                    ..d.clone()
                },
                "width",
            ),
            (
                SynthConfig {
                    width: 641,
                    ..d.clone()
                },
                "even",
            ),
            (
                SynthConfig {
                    width: 4000,
                    height: 480,
                    ..d.clone()
                },
                "aspect",
            ),
            (
                SynthConfig {
                    noise_sigma: f64::NAN,
                    ..d.clone()
                },
                "noise_sigma",
            ),
            (
                SynthConfig {
                    noise_sigma: -1.0,
                    ..d.clone()
                },
                "noise_sigma",
            ),
            (
                SynthConfig {
                    flicker: f64::NAN,
                    ..d.clone()
                },
                "flicker",
            ),
            (
                SynthConfig {
                    flicker: 2.0,
                    ..d.clone()
                },
                "flicker",
            ),
        ];
        for (c, word) in cases {
            let e = c.validate().expect_err(word);
            assert!(matches!(e, SynthError::InvalidConfig { .. }), "{e}");
            assert!(e.to_string().contains(word), "{e} should mention {word}");
            assert!(SynthRenderer::new(c).is_err());
        }
    }

    #[test]
    fn same_seed_gives_identical_frames_and_different_seeds_differ() {
        let a = SynthRenderer::new(cfg(Motion::Circle, 7, 2.0)).unwrap();
        let b = SynthRenderer::new(cfg(Motion::Circle, 7, 2.0)).unwrap();
        let c = SynthRenderer::new(cfg(Motion::Circle, 8, 2.0)).unwrap();
        for k in [0, 1, 29, 59] {
            assert_eq!(
                bytes(&rendered(&a, k)),
                bytes(&rendered(&b, k)),
                "frame {k}"
            );
            assert_ne!(
                bytes(&rendered(&a, k)),
                bytes(&rendered(&c, k)),
                "frame {k}"
            );
            assert_eq!(a.truth(k), b.truth(k));
            assert_ne!(a.truth(k), c.truth(k));
        }
    }

    #[test]
    fn frames_are_random_access() {
        let r = SynthRenderer::new(cfg(Motion::Figure8, 3, 4.0)).unwrap();
        let first = bytes(&rendered(&r, 37));
        for k in [0, 36, 38, 119, 5] {
            rendered(&r, k);
        }
        assert_eq!(first, bytes(&rendered(&r, 37)));
        // A fresh renderer whose first frame is 37 agrees too.
        let fresh = SynthRenderer::new(cfg(Motion::Figure8, 3, 4.0)).unwrap();
        assert_eq!(first, bytes(&rendered(&fresh, 37)));
        // And consecutive frames really differ (motion, noise, flicker).
        assert_ne!(first, bytes(&rendered(&r, 38)));
    }

    #[test]
    fn render_reuses_the_output_buffer_and_has_the_configured_format() {
        let c = SynthConfig {
            width: 320,
            height: 240,
            seconds: 1.0,
            ..SynthConfig::default()
        };
        let r = SynthRenderer::new(c).unwrap();
        let mut out = Mat::default();
        r.render(0, &mut out).unwrap();
        assert_eq!((out.cols(), out.rows(), out.typ()), (320, 240, CV_8UC3));
        let ptr = out.data();
        for k in 1..10 {
            r.render(k, &mut out).unwrap();
            assert_eq!(out.data(), ptr, "frame {k} reallocated the output");
        }
    }

    #[test]
    fn renderer_can_be_shared_between_threads() {
        fn assert_send_sync<T: Send + Sync>() {}
        assert_send_sync::<SynthRenderer>();
    }

    #[test]
    fn truth_stays_inside_the_frame_with_margin() {
        for (w, h) in [(640, 480), (1280, 720), (480, 640), (320, 240)] {
            for motion in Motion::ALL {
                for seed in 1..=16 {
                    let c = SynthConfig {
                        motion,
                        seed,
                        width: w,
                        height: h,
                        ..SynthConfig::default()
                    };
                    let r = SynthRenderer::new(c).unwrap();
                    let m = r.palm_length_px();
                    assert!((0.08..=0.12).contains(&(m / f64::from(h))), "palm {m} px");
                    let (mut xmin, mut xmax) = (f64::INFINITY, f64::NEG_INFINITY);
                    for k in 0..r.frame_count() {
                        let t = r.truth(k);
                        assert_eq!(t.frame, k);
                        assert_eq!(t.t_s, k as f64 / 30.0);
                        // Palm and thumb beside it, fingers above, the wrist below
                        // (the truth sits a fifth of a palm above the palm shape's centre).
                        let ok = t.x_px >= 1.4 * m
                            && t.x_px <= f64::from(w) - 1.4 * m
                            && t.y_px >= 1.7 * m
                            && t.y_px <= f64::from(h) - m;
                        assert!(
                            ok,
                            "{motion} seed {seed} {w}x{h} frame {k}: {t:?}, palm {m}"
                        );
                        xmin = xmin.min(t.x_px);
                        xmax = xmax.max(t.x_px);
                    }
                    // The path spans a good part of the width.
                    let span = (xmax - xmin) / f64::from(w);
                    assert!(span > 0.35, "{motion} seed {seed} {w}x{h}: span {span}");
                }
            }
        }
    }

    #[test]
    fn paths_are_smooth() {
        for motion in Motion::ALL {
            let r = SynthRenderer::new(cfg(motion, 5, 6.0)).unwrap();
            let n = r.frame_count();
            let p: Vec<V2> = (0..n)
                .map(|k| v2(r.truth(k).x_px, r.truth(k).y_px))
                .collect();
            for k in 1..p.len() - 1 {
                let step = (p[k + 1] - p[k]).len();
                let accel = (p[k + 1] - p[k] * 2.0 + p[k - 1]).len();
                // Under 45 px per frame and no jerks.
                assert!(step < 45.0, "{motion} frame {k}: step {step}");
                assert!(accel < 8.0, "{motion} frame {k}: acceleration {accel}");
            }
        }
    }

    #[test]
    fn palm_is_skin_coloured_at_the_truth_and_an_arm_reaches_the_edge() {
        let mut offsets = Vec::new();
        for motion in Motion::ALL {
            for seed in 1..=5 {
                let r = SynthRenderer::new(cfg(motion, seed, 6.0)).unwrap();
                let m = r.palm_length_px();
                for k in [0, 17, 50, 101, 163] {
                    let frame = rendered(&r, k);
                    let t = r.truth(k);
                    let (x, y) = (t.x_px.round() as i32, t.y_px.round() as i32);
                    let mask = skin_mask(&frame);
                    assert_eq!(
                        *mask.at_2d::<u8>(y, x).unwrap(),
                        255,
                        "{motion} seed {seed} frame {k}: pixel {:?} at truth is not skin",
                        frame.at_2d::<Vec3b>(y, x).unwrap()
                    );
                    let (mut labels, mut stats, mut cents) =
                        (Mat::default(), Mat::default(), Mat::default());
                    imgproc::connected_components_with_stats(
                        &mask,
                        &mut labels,
                        &mut stats,
                        &mut cents,
                        8,
                        core::CV_32S,
                    )
                    .unwrap();
                    let id = *labels.at_2d::<i32>(y, x).unwrap();
                    let stat = |c: i32| *stats.at_2d::<i32>(id, c).unwrap();
                    let (left, top) = (stat(imgproc::CC_STAT_LEFT), stat(imgproc::CC_STAT_TOP));
                    let (cw, ch) = (stat(imgproc::CC_STAT_WIDTH), stat(imgproc::CC_STAT_HEIGHT));
                    let area = f64::from(stat(imgproc::CC_STAT_AREA));
                    let touches = left == 0
                        || top == 0
                        || left + cw == frame.cols()
                        || top + ch == frame.rows();
                    assert!(touches, "{motion} seed {seed} frame {k}: the hand's skin region does not reach an edge");
                    // Much more skin than the hand alone (about 1.5 m²): the
                    // forearm is there.
                    assert!(
                        area > 2.5 * m * m,
                        "{motion} seed {seed} frame {k}: area {area}"
                    );
                    let c = v2(
                        *cents.at_2d::<f64>(id, 0).unwrap(),
                        *cents.at_2d::<f64>(id, 1).unwrap(),
                    );
                    offsets.push((c - v2(t.x_px, t.y_px)).len() / m);
                }
            }
        }
        // The palm is not the centre of its skin region: a detector that
        // takes the blob centroid is off by about a palm length or more.
        offsets.sort_by(f64::total_cmp);
        let median = offsets[offsets.len() / 2];
        assert!(median > 1.0, "median centroid offset {median} palm lengths");
    }

    #[test]
    fn truth_is_the_mean_of_wrist_and_knuckles() {
        let r = SynthRenderer::new(cfg(Motion::Wave, 3, 2.0)).unwrap();
        let m = r.palm_length_px();
        for k in 0..60 {
            let t = k as f64 / 30.0;
            let pose = r.scene.pose(t);
            let truth = r.truth(k);
            let d = v2(truth.x_px, truth.y_px) - pose.palm;
            // Along the hand: (−0.52 + (0.78 + 0.84 + 0.79 + 0.64) / 2) / 5 =
            // 0.201 palm lengths; across, the knuckles balance.
            let along = d.x * pose.axis.x + d.y * pose.axis.y;
            let across = (d - pose.axis * along).len();
            assert!((along / m - 0.201).abs() < 1e-9, "frame {k}: {}", along / m);
            assert!(across / m < 0.01, "frame {k}: {}", across / m);
        }
    }

    #[test]
    fn palm_shape_is_drawn_exactly_where_the_pose_says() {
        let r = SynthRenderer::new(cfg(Motion::Circle, 11, 2.0)).unwrap();
        let mut pts = Vec::new();
        for k in 0..40 {
            let t = k as f64 / 30.0;
            let pose = r.scene.pose(t);
            let mut img =
                Mat::new_rows_cols_with_default(480, 640, core::CV_8UC1, Scalar::all(0.0)).unwrap();
            let mut cv = Canvas {
                img: &mut img,
                pts: &mut pts,
                light: UP,
            };
            let palm = Shape::Blob {
                c: pose.palm,
                axis: pose.axis,
                sx: r.scene.palm_wid * 0.5,
                sy: r.scene.palm_len * 0.5,
                n: 2.6,
            };
            cv.fill(&palm, Bgr::new(255.0, 255.0, 255.0)).unwrap();
            let mo = imgproc::moments(&img, false).unwrap();
            let truth = v2(pose.palm.x, pose.palm.y);
            let truth = TruthRow {
                frame: k,
                t_s: t,
                x_px: truth.x,
                y_px: truth.y,
            };
            let (cx, cy) = (mo.m10 / mo.m00, mo.m01 / mo.m00);
            // Anti-aliased fixed-point rasterisation: unbiased, ~0.03 px.
            assert!(
                (cx - truth.x_px).abs() < 0.05,
                "frame {k}: x {cx} vs {}",
                truth.x_px
            );
            assert!(
                (cy - truth.y_px).abs() < 0.05,
                "frame {k}: y {cy} vs {}",
                truth.y_px
            );
        }
    }

    #[test]
    fn background_has_a_skin_coloured_decoy_but_is_mostly_not_skin() {
        for seed in 1..=6 {
            let r = SynthRenderer::new(cfg(Motion::Wave, seed, 1.0)).unwrap();
            let mask = skin_mask(&r.background);
            let frac = f64::from(core::count_non_zero(&mask).unwrap()) / (640.0 * 480.0);
            assert!(
                (0.02..0.15).contains(&frac),
                "seed {seed}: skin fraction {frac}"
            );
        }
    }

    #[test]
    fn distractors_happen_a_few_times_away_from_the_hand() {
        for motion in Motion::ALL {
            for seed in 1..=10 {
                let r = SynthRenderer::new(cfg(motion, seed, 6.0)).unwrap();
                let m = r.palm_length_px();
                let mut events = std::collections::BTreeSet::new();
                for k in 0..r.frame_count() {
                    let t = k as f64 / 30.0;
                    if let Some((d, at)) = Distractor::active_at(&r.scene, t) {
                        events.insert((t / DISTRACTOR_PERIOD_S) as u64);
                        let palm = r.scene.palm_at(t);
                        let gap = (at - palm).len() - d.radius;
                        // Fingertips reach about 1.35 palm lengths from the
                        // palm centre: the object never touches the hand.
                        assert!(
                            gap > 1.6 * m,
                            "{motion} seed {seed} frame {k}: {gap} px from the palm"
                        );
                        let p = v2(at.x, at.y);
                        assert!(p.x > 0.0 && p.y > 0.0 && p.x < 640.0 && p.y < 480.0);
                    }
                }
                assert!(
                    events.len() >= 2,
                    "{motion} seed {seed}: {} events",
                    events.len()
                );
            }
        }
        // Off means off: frames with and without them differ only where one is.
        let on = SynthRenderer::new(cfg(Motion::Wave, 1, 6.0)).unwrap();
        let off = SynthRenderer::new(SynthConfig {
            distractors: false,
            ..cfg(Motion::Wave, 1, 6.0)
        })
        .unwrap();
        let mut differing = 0;
        for k in (0..180).step_by(3) {
            if bytes(&rendered(&on, k)) != bytes(&rendered(&off, k)) {
                differing += 1;
                assert!(Distractor::active_at(&on.scene, k as f64 / 30.0).is_some());
            }
        }
        assert!(differing > 0);
    }

    #[test]
    fn sensor_noise_has_the_configured_strength_and_flicker_stays_bounded() {
        // Top-left corner: static wall/window, far from hand and arm.
        let patch = Rect::new(0, 0, 40, 40);
        let diff_std = |c: SynthConfig| -> f64 {
            let r = SynthRenderer::new(c).unwrap();
            let (a, b) = (rendered(&r, 10), rendered(&r, 11));
            let (a, b) = (Mat::roi(&a, patch).unwrap(), Mat::roi(&b, patch).unwrap());
            let (mut fa, mut fb, mut d) = (Mat::default(), Mat::default(), Mat::default());
            a.convert_to(&mut fa, CV_32FC3, 1.0, 0.0).unwrap();
            b.convert_to(&mut fb, CV_32FC3, 1.0, 0.0).unwrap();
            core::subtract(&fa, &fb, &mut d, &core::no_array(), -1).unwrap();
            let (mut mean, mut std) = (Mat::default(), Mat::default());
            core::mean_std_dev(&d, &mut mean, &mut std, &core::no_array()).unwrap();
            (0..3).map(|i| *std.at::<f64>(i).unwrap()).sum::<f64>() / 3.0
        };
        let quiet = SynthConfig {
            flicker: 0.0,
            distractors: false,
            ..SynthConfig::default()
        };
        for sigma in [2.0, 4.0] {
            let s = diff_std(SynthConfig {
                noise_sigma: sigma,
                ..quiet.clone()
            });
            let expected = sigma * std::f64::consts::SQRT_2;
            assert!(
                (s - expected).abs() < 0.25 * expected,
                "sigma {sigma}: difference std {s}"
            );
        }
        assert_eq!(
            diff_std(SynthConfig {
                noise_sigma: 0.0,
                ..quiet
            }),
            0.0
        );

        let r = SynthRenderer::new(SynthConfig::default()).unwrap();
        let gains: Vec<f64> = (0..300)
            .map(|k| r.scene.flicker_gain(0.03, k, k as f64 / 30.0))
            .collect();
        assert!(gains.iter().all(|g| (0.97..=1.03).contains(g)));
        let spread = gains.iter().cloned().fold(f64::MIN, f64::max)
            - gains.iter().cloned().fold(f64::MAX, f64::min);
        assert!(spread > 0.02, "flicker spread {spread}");
    }

    #[test]
    fn face_option_adds_a_skin_region_near_the_top() {
        let plain = SynthRenderer::new(cfg(Motion::Wave, 2, 1.0)).unwrap();
        let face = SynthRenderer::new(SynthConfig {
            face: true,
            ..cfg(Motion::Wave, 2, 1.0)
        })
        .unwrap();
        let top = Rect::new(0, 0, 640, 160);
        let skin_top = |r: &SynthRenderer| {
            let m = skin_mask(&r.background);
            core::count_non_zero(&Mat::roi(&m, top).unwrap()).unwrap()
        };
        let added = skin_top(&face) - skin_top(&plain);
        assert!(added > 2000, "face added {added} skin pixels");
    }

    #[test]
    fn truth_csv_path_sits_next_to_the_video() {
        assert_eq!(
            truth_csv_path(Path::new("dir/F.mp4")),
            PathBuf::from("dir/F.truth.csv")
        );
        assert_eq!(truth_csv_path(Path::new("F")), PathBuf::from("F.truth.csv"));
        assert_eq!(
            truth_csv_path(Path::new("/a/b.c.mp4")),
            PathBuf::from("/a/b.c.truth.csv")
        );
    }

    #[test]
    fn write_demo_round_trips_video_and_truth() {
        let dir = TestDir::new("roundtrip");
        let video = dir.0.join("clip.mp4");
        let c = SynthConfig {
            motion: Motion::Figure8,
            seconds: 1.0,
            seed: 4,
            ..SynthConfig::default()
        };
        let rows = write_demo(&c, &video).unwrap();
        assert_eq!(
            dir.entries(),
            vec!["clip.mp4", "clip.truth.csv"],
            "no temporary files left"
        );
        assert_eq!(rows.len(), 30);
        assert_eq!(read_truth_csv(&dir.0.join("clip.truth.csv")).unwrap(), rows);
        let r = SynthRenderer::new(c).unwrap();
        for (k, row) in rows.iter().enumerate() {
            assert_eq!(*row, r.truth(k as u64));
        }

        let mut cap =
            videoio::VideoCapture::from_file(video.to_str().unwrap(), videoio::CAP_ANY).unwrap();
        assert!(cap.is_opened().unwrap());
        assert_eq!(cap.get(videoio::CAP_PROP_FRAME_WIDTH).unwrap(), 640.0);
        assert_eq!(cap.get(videoio::CAP_PROP_FRAME_HEIGHT).unwrap(), 480.0);
        assert!((cap.get(videoio::CAP_PROP_FPS).unwrap() - 30.0).abs() < 1e-6);
        assert_eq!(cap.get(videoio::CAP_PROP_FRAME_COUNT).unwrap(), 30.0);
        let mut m = Mat::default();
        let mut n = 0u64;
        while cap.read(&mut m).unwrap() && !m.empty() {
            assert_eq!((m.cols(), m.rows(), m.typ()), (640, 480, CV_8UC3));
            // Lossy, but the same picture (and not, say, channel-swapped).
            let psnr = core::psnr(&m, &rendered(&r, n), 255.0).unwrap();
            assert!(psnr > 30.0, "frame {n}: PSNR {psnr}");
            n += 1;
        }
        assert_eq!(n, 30);
    }

    #[test]
    fn write_demo_failures_leave_nothing_behind() {
        let c = SynthConfig {
            seconds: 0.2,
            ..SynthConfig::default()
        };
        let dir = TestDir::new("failures");

        // A directory that does not exist is made (as every output's is).
        let missing = dir.0.join("no/such/dir/clip.mp4");
        write_demo(&c, &missing).unwrap();
        assert!(missing.is_file());
        fs::remove_dir_all(dir.0.join("no")).unwrap();
        // A "directory" that is a file (unwritable even for root).
        fs::write(dir.0.join("plain"), b"x").unwrap();
        let e = write_demo(&c, &dir.0.join("plain/clip.mp4")).unwrap_err();
        assert!(matches!(e, SynthError::Io { .. }), "{e}");
        // A container FFmpeg does not know: fails after the truth file was
        // started, which must be cleaned up.
        let e = write_demo(&c, &dir.0.join("clip.notavideo")).unwrap_err();
        assert!(matches!(e, SynthError::VideoWriter { .. }), "{e}");
        // No file name at all.
        let e = write_demo(&c, Path::new("/")).unwrap_err();
        assert!(matches!(e, SynthError::BadPath { .. }), "{e}");
        // A bad config is refused before touching the disk.
        let bad = SynthConfig {
            fps: 0.0,
            ..c.clone()
        };
        assert!(matches!(
            write_demo(&bad, &dir.0.join("x.mp4")),
            Err(SynthError::InvalidConfig { .. })
        ));

        assert_eq!(dir.entries(), vec!["plain"]);
    }

    #[test]
    fn read_truth_csv_is_strict_and_names_the_line() {
        let dir = TestDir::new("csv");
        let good = "frame,t_s,x_px,y_px\n0,0,1.5,2.5\n1,0.1,3,4\n";
        let p = dir.0.join("ok.truth.csv");
        fs::write(&p, good).unwrap();
        let rows = read_truth_csv(&p).unwrap();
        assert_eq!(
            rows[1],
            TruthRow {
                frame: 1,
                t_s: 0.1,
                x_px: 3.0,
                y_px: 4.0
            }
        );
        fs::write(&p, good.replace('\n', "\r\n")).unwrap();
        assert_eq!(read_truth_csv(&p).unwrap(), rows);

        let cases = [
            ("", 1),
            ("frame,t,x,y\n0,0,1,2\n", 1),
            ("frame,t_s,x_px,y_px\n", 2),
            ("frame,t_s,x_px,y_px\n0,0,1\n", 2),
            ("frame,t_s,x_px,y_px\n0,0,1,2,3\n", 2),
            ("frame,t_s,x_px,y_px\n0,0,1,2\n2,0.1,1,2\n", 3),
            ("frame,t_s,x_px,y_px\n0,0,1,2\n-1,0.1,1,2\n", 3),
            ("frame,t_s,x_px,y_px\n0,0,abc,2\n", 2),
            ("frame,t_s,x_px,y_px\n0,0,NaN,2\n", 2),
            ("frame,t_s,x_px,y_px\n0,0,1,inf\n", 2),
            ("frame,t_s,x_px,y_px\n0,0,1,2\n\n1,0.1,1,2\n", 3),
        ];
        for (text, line) in cases {
            fs::write(&p, text).unwrap();
            match read_truth_csv(&p) {
                Err(SynthError::TruthCsv { line: l, .. }) => assert_eq!(l, line, "{text:?}"),
                other => panic!("{text:?}: expected a line-{line} error, got {other:?}"),
            }
        }
        let e = read_truth_csv(&dir.0.join("missing.csv")).unwrap_err();
        assert!(matches!(e, SynthError::Io { .. }));
    }
}
