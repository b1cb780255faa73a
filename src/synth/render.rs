//! The renderer: the background and noise field made once, then each frame
//! the distractor, the arm and hand, flicker and sensor noise on top.
//!
//! Rendering is deterministic and random-access: frame `k` depends only on the
//! configuration, the seed and `k`, never on which frames were rendered
//! before, so a live pipeline can render frames paced in real time, skip or
//! repeat them.

use std::fmt;
use std::sync::{Mutex, PoisonError};

use opencv::core::{self, Mat, Point, Rect, Scalar, Size, CV_8UC3};
use opencv::prelude::*;

use super::background::{fill_normal, render_background, Distractor};
use super::draw::Canvas;
use super::scene::Scene;
use super::{frame_count_of, stream, CvContext, SynthConfig, SynthError, TruthRow, STREAM_NOISE};

/// The noise field is this many pixels larger than the frame in each
/// direction; a per-frame offset into it gives every frame different noise
/// without generating fresh random numbers per pixel per frame.
const NOISE_PAD: i32 = 61;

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
    pub(super) scene: Scene,
    pub(super) background: Mat,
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

#[cfg(test)]
mod tests {
    use opencv::core::CV_32FC3;

    use super::*;
    use crate::synth::testing::*;
    use crate::synth::Motion;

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
}
