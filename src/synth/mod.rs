//! Synthetic demonstration clips with exact ground truth: a drawn, shaded
//! hand and bare forearm moving along a known path ([`Motion`]) in front of a
//! textured room, with sensor noise, flicker and brief distracting motion.
//! The truth of every frame is the palm centre in pixels ([`TruthRow`]).
//!
//! ```text
//! let cfg = SynthConfig { motion: Motion::Circle, seed: 7, ..SynthConfig::default() };
//! let r = SynthRenderer::new(cfg.clone())?;  // validates; draws the room once
//! r.render(k, &mut frame)?;                  // frame k, any k, in any order
//! let TruthRow { x_px, y_px, .. } = r.truth(k);
//! let rows = write_demo(&cfg, Path::new("demo.mp4"))?;  // + demo.truth.csv
//! assert_eq!(read_truth_csv(&truth_csv_path(Path::new("demo.mp4")))?, rows);
//! ```
//!
//! Parts: `scene` (motion paths), `hand`, `background`, `draw`, `render`, `clip`.

mod background;
mod clip;
mod draw;
mod hand;
mod render;
mod scene;
#[cfg(test)]
mod testing;

use std::fmt;
use std::io;
use std::path::{Path, PathBuf};
use std::str::FromStr;

pub use clip::{read_truth_csv, truth_csv_path, write_demo, TRUTH_CSV_HEADER};
pub use render::SynthRenderer;

use crate::rng::SplitMix64;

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
    /// The video file could not be opened, written or finished.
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

impl SynthConfig {
    /// The clip's frame count, `round(seconds * fps)`.
    pub fn frame_count(&self) -> u64 {
        frame_count_of(self.seconds, self.fps)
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
