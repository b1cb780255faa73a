//! The scene of one clip, drawn from the config and seed: where the palm
//! moves (the motion paths, pure functions of time), the hand's size and
//! skin, where the arm comes from, the light and the flicker.
//!
//! The scene is built to be *honest* rather than easy, so that the hand
//! detector, the outlier rejection and the smoothing are tested on input
//! whose true hand position is known exactly:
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

use std::f64::consts::TAU;

use super::draw::{v2, Bgr, UP, V2};
use super::hand::skin_tone;
use super::{stream, Motion, SynthConfig, STREAM_FRAME, STREAM_SCENE};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Entry {
    Bottom,
    Side,
}

#[derive(Clone, Debug)]
pub(super) struct Scene {
    pub(super) w: f64,
    pub(super) h: f64,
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
    pub(super) palm_len: f64,
    pub(super) palm_wid: f64,
    pub(super) skin: Bgr,
    pub(super) palm_skin: Bgr,
    pub(super) arm_skin: Bgr,
    /// -1: the arm comes from the image-left half (the person's right hand),
    /// +1: from the right. The thumb points towards the body centre.
    pub(super) arm_side: f64,
    /// Off-frame point the forearm points at: the elbow hangs below (or
    /// beside) the hand the way it does when a person waves.
    pivot: V2,
    /// Off-frame shoulder; the upper arm joins it to the elbow.
    shoulder: V2,
    fore_len: f64,
    finger_phase: f64,
    // Light and camera.
    pub(super) light: V2,
    flicker_freq: f64,
    flicker_phase: f64,
    pub(super) seed: u64,
}

/// Pose of the whole arm at one instant.
#[derive(Clone, Copy, Debug)]
pub(super) struct Pose {
    pub(super) palm: V2,
    /// Unit vector from the palm centre towards the fingers.
    pub(super) axis: V2,
    pub(super) wrist: V2,
    pub(super) elbow: V2,
    pub(super) shoulder: V2,
    pub(super) spread: f64,
}

impl Scene {
    pub(super) fn new(cfg: &SynthConfig) -> Scene {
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
    pub(super) fn palm_at(&self, t: f64) -> V2 {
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

    pub(super) fn pose(&self, t: f64) -> Pose {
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

    pub(super) fn flicker_gain(&self, flicker: f64, k: u64, t: f64) -> f64 {
        let mut rng = stream(self.seed, STREAM_FRAME, k);
        let slow = (TAU * self.flicker_freq * t + self.flicker_phase).sin();
        let jitter = rng.range(-1.0, 1.0);
        1.0 + flicker * (0.65 * slow + 0.35 * jitter)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::testing::*;
    use crate::synth::{SynthConfig, SynthRenderer};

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
}
