//! Stage 4 live: a fixed-lag spline smoother.
//!
//! The batch replay fits one smoothing spline through the whole clip. Live,
//! the future is unknown, so [`FixedLagSmoother`] fits the same cubic
//! smoothing spline ([`crate::stages::smooth::spline::PathSpline`], the same code) through
//! the kept detections of the last `window` frames and reports the curve
//! `lag` frames behind the newest frame, optionally `lead_s` ahead along its
//! tangent. The default lag is 0: the command is computed for the frame that
//! just arrived, so the arm follows the hand with no delay but the
//! pipeline's own. A spline's end is its least certain part (nothing
//! constrains it from the future side), so a lag of a few frames buys more
//! smoothness for `lag / fps` of delay — 100 ms at 30 fps for a lag of 3,
//! which on a fast movement costs several times the detection error.
//! Measured on the dev clips with the landmark detector, against the
//! reference at the frame whose arrival produced the command (median / p90,
//! % of the diagonal): lag 3 gives 0.15–1.74 / 0.40–5.1, lag 0 0.01–0.25 /
//! 0.12–2.1; a forecast of 10 or 33 ms did not help on the 30 fps clips.
//! Every input frame yields one output point (for the frame `lag` before
//! it), whether or not it had a detection, so the arm moves at the frame
//! rate through gaps.

use std::collections::VecDeque;

use crate::stages::smooth::spline::{Lambda, PathSpline, SplineError, SplineWorkspace};

/// Settings of the fixed-lag smoother.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SmootherConfig {
    /// Frames of history the spline is fitted over.
    pub window: usize,
    /// Frames between the newest input and the point reported.
    pub lag: usize,
    /// Smoothing parameter (same units as the batch spline: px²·s³ per px²,
    /// i.e. time in seconds).
    pub lambda: f64,
    /// How far past the reported frame's time the curve is evaluated, s: a
    /// forecast along the curve's end (a natural spline continues in a
    /// straight line), to make up for the pipeline's own latency.
    pub lead_s: f64,
}

impl Default for SmootherConfig {
    fn default() -> Self {
        Self {
            window: 21,
            lag: 0,
            // Tuned on the synthetic clips: closest to the batch spline (0.1 %
            // of the diagonal) with the least jitter; the batch GCV picks
            // 1e-5..1e-4 on the same clips.
            lambda: 3e-5,
            lead_s: 0.0,
        }
    }
}

/// Why a smoother could not be built.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum OnlineError {
    #[error("smoother window must be at least 3 frames, got {0}")]
    Window(usize),
    #[error("smoother lag {lag} must be less than the window {window}")]
    Lag { lag: usize, window: usize },
    #[error("smoother lambda must be positive and finite, got {0}")]
    Lambda(f64),
    #[error("smoother lead must be between 0 and 1 s, got {0}")]
    Lead(f64),
}

/// One smoothed point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SmoothPoint {
    /// The frame the point is for (`lag` frames before the newest input).
    pub frame: u64,
    pub t_s: f64,
    pub x: f64,
    pub y: f64,
}

/// Fixed-lag smoothing spline over a sliding window.
pub struct FixedLagSmoother {
    cfg: SmootherConfig,
    /// Recent frames: (frame, t, kept point).
    frames: VecDeque<(u64, f64, Option<[f64; 2]>)>,
    ws: SplineWorkspace,
    /// Refitted to the window's kept points whenever a point is due
    /// (unfitted before the first).
    spline: PathSpline,
    t: Vec<f64>,
    x: Vec<f64>,
    y: Vec<f64>,
    last: Option<SmoothPoint>,
}

impl FixedLagSmoother {
    pub fn new(cfg: SmootherConfig) -> Result<Self, OnlineError> {
        if cfg.window < 3 {
            return Err(OnlineError::Window(cfg.window));
        }
        if cfg.lag >= cfg.window {
            return Err(OnlineError::Lag {
                lag: cfg.lag,
                window: cfg.window,
            });
        }
        if !(cfg.lambda.is_finite() && cfg.lambda > 0.0) {
            return Err(OnlineError::Lambda(cfg.lambda));
        }
        if !(0.0..=1.0).contains(&cfg.lead_s) {
            return Err(OnlineError::Lead(cfg.lead_s));
        }
        Ok(Self {
            cfg,
            frames: VecDeque::with_capacity(cfg.window + 1),
            ws: SplineWorkspace::new(),
            spline: PathSpline::unfitted(),
            t: Vec::with_capacity(cfg.window),
            x: Vec::with_capacity(cfg.window),
            y: Vec::with_capacity(cfg.window),
            last: None,
        })
    }

    pub fn config(&self) -> SmootherConfig {
        self.cfg
    }

    /// Forgets everything (a new demonstration).
    pub fn reset(&mut self) {
        self.frames.clear();
        self.last = None;
    }

    /// Forgets the points of the window but not its frames: the track
    /// restarts at the next point (the detections before it were not the
    /// hand), and a point is still due for every frame.
    pub fn restart(&mut self) {
        for f in &mut self.frames {
            f.2 = None;
        }
        self.last = None;
    }

    /// Takes frame `frame` at time `t_s` with its kept detection, if any, and
    /// returns the smooth point for `frame − lag` — or `None` until the lag
    /// has filled or while no detection has been seen yet.
    pub fn push(
        &mut self,
        frame: u64,
        t_s: f64,
        point: Option<[f64; 2]>,
    ) -> Result<Option<SmoothPoint>, SplineError> {
        if self.frames.len() == self.cfg.window {
            self.frames.pop_front();
        }
        self.frames.push_back((frame, t_s, point));
        if self.frames.len() <= self.cfg.lag {
            return Ok(None);
        }
        let (target_frame, target_t, _) = self.frames[self.frames.len() - 1 - self.cfg.lag];
        self.t.clear();
        self.x.clear();
        self.y.clear();
        for &(_, t, p) in &self.frames {
            if let Some([px, py]) = p {
                self.t.push(t);
                self.x.push(px);
                self.y.push(py);
            }
        }
        if self.t.is_empty() {
            // A gap longer than the window: hold the last point.
            return Ok(self.last.map(|l| SmoothPoint {
                frame: target_frame,
                t_s: target_t,
                ..l
            }));
        }
        let lambda = Lambda::Fixed(self.cfg.lambda);
        self.spline
            .refit(&mut self.ws, &self.t, &self.x, &self.y, None, lambda)?;
        let (x, y) = forecast(&self.spline, target_t, self.cfg.lead_s);
        let p = SmoothPoint {
            frame: target_frame,
            t_s: target_t,
            x,
            y,
        };
        self.last = Some(p);
        Ok(Some(p))
    }
}

/// The path at `t + lead`: on the curve while that is inside its knots, and
/// along the tangent at its last knot beyond (the spline itself holds its
/// end value there).
fn forecast(s: &PathSpline, t: f64, lead: f64) -> (f64, f64) {
    let at = t + lead;
    let end = s.knots().last().copied().unwrap_or(at);
    if lead <= 0.0 || at <= end {
        return s.eval(at);
    }
    // The derivative just inside the last knot (at the knot itself the spline
    // reports the held value's zero slope).
    let inside = end - 1e-9 * end.abs().max(1.0);
    let (x, y) = s.eval(end);
    let (dx, dy) = s.eval_derivative(inside);
    (x + dx * (at - end), y + dy * (at - end))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth(t: f64) -> [f64; 2] {
        [
            320.0 + 150.0 * (2.0 * t).sin(),
            240.0 + 60.0 * (3.0 * t).cos(),
        ]
    }

    /// Deterministic pseudo-noise in [-1, 1].
    fn noise(i: u64) -> f64 {
        let z = crate::rng::mix(i.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        (z as f64 / u64::MAX as f64) * 2.0 - 1.0
    }

    fn lagged(lag: usize) -> SmootherConfig {
        SmootherConfig {
            lag,
            ..SmootherConfig::default()
        }
    }

    #[test]
    fn with_no_lag_every_frame_gets_its_own_point_and_a_forecast_leads() {
        let mut s = FixedLagSmoother::new(SmootherConfig::default()).unwrap();
        let mut lead = FixedLagSmoother::new(SmootherConfig {
            lead_s: 0.1,
            ..SmootherConfig::default()
        })
        .unwrap();
        for k in 0..30u64 {
            let t = k as f64 / 30.0;
            // A straight line at 300 px/s: the forecast is 30 px ahead.
            let p = [100.0 + 300.0 * t, 200.0];
            let o = s.push(k, t, Some(p)).unwrap().unwrap();
            assert_eq!(o.frame, k);
            assert!((o.x - p[0]).abs() < 1e-6, "{k}: {o:?}");
            let f = lead.push(k, t, Some(p)).unwrap().unwrap();
            if k >= 2 {
                assert!((f.x - (p[0] + 30.0)).abs() < 1e-6, "{k}: {f:?}");
            }
        }
    }

    #[test]
    fn a_restart_jumps_to_the_new_track_without_losing_a_frame() {
        for lag in [0, 3] {
            let mut s = FixedLagSmoother::new(lagged(lag)).unwrap();
            let mut glide = FixedLagSmoother::new(lagged(lag)).unwrap();
            let mut outs = 0;
            for k in 0..20u64 {
                let t = k as f64 / 30.0;
                // The wrong track at x = 100, then the hand at x = 400.
                let p = [if k < 10 { 100.0 } else { 400.0 }, 200.0];
                if k == 10 {
                    s.restart();
                }
                let o = s.push(k, t, Some(p)).unwrap();
                let g = glide.push(k, t, Some(p)).unwrap();
                outs += usize::from(o.is_some());
                if k >= 10 {
                    let (o, g) = (o.unwrap(), g.unwrap());
                    assert!((o.x - 400.0).abs() < 1e-6, "lag {lag}, {k}: {o:?}");
                    // Without the restart the spline glides across the jump.
                    if k == 10 + lag as u64 {
                        assert!(g.x < 390.0, "lag {lag}: {g:?}");
                    }
                }
            }
            assert_eq!(outs, 20 - lag, "lag {lag}");
        }
    }

    #[test]
    fn every_frame_after_the_lag_gets_a_point_for_frame_minus_lag() {
        let mut s = FixedLagSmoother::new(lagged(3)).unwrap();
        let mut outs = Vec::new();
        for k in 0..60u64 {
            let t = k as f64 / 30.0;
            let p = (k % 7 != 3).then(|| truth(t));
            if let Some(o) = s.push(k, t, p).unwrap() {
                assert_eq!(o.frame, k - 3);
                outs.push(o);
            }
        }
        assert_eq!(outs.len(), 57);
    }

    #[test]
    fn smooths_noise_and_follows_the_path() {
        let mut s = FixedLagSmoother::new(lagged(3)).unwrap();
        let (mut raw_err, mut out_err, mut n) = (0.0, 0.0, 0);
        let mut raw = Vec::new();
        let mut out = Vec::new();
        for k in 0..300u64 {
            let t = k as f64 / 30.0;
            let tr = truth(t);
            let p = [tr[0] + 4.0 * noise(2 * k), tr[1] + 4.0 * noise(2 * k + 1)];
            raw.push(p);
            if let Some(o) = s.push(k, t, Some(p)).unwrap() {
                let tt = truth(o.t_s);
                out_err += (o.x - tt[0]).powi(2) + (o.y - tt[1]).powi(2);
                raw_err += (raw[o.frame as usize][0] - tt[0]).powi(2)
                    + (raw[o.frame as usize][1] - tt[1]).powi(2);
                out.push([o.x, o.y]);
                n += 1;
            }
        }
        let (raw_rmse, out_rmse) = ((raw_err / n as f64).sqrt(), (out_err / n as f64).sqrt());
        assert!(
            out_rmse < 0.7 * raw_rmse,
            "smoothed {out_rmse} vs raw {raw_rmse}"
        );
        let jitter = |v: &[[f64; 2]]| {
            let s: f64 = v
                .windows(3)
                .map(|w| {
                    (w[2][0] - 2.0 * w[1][0] + w[0][0]).powi(2)
                        + (w[2][1] - 2.0 * w[1][1] + w[0][1]).powi(2)
                })
                .sum();
            (s / (v.len() - 2) as f64).sqrt()
        };
        assert!(
            jitter(&raw) > 5.0 * jitter(&out),
            "jitter raw {} vs smooth {}",
            jitter(&raw),
            jitter(&out)
        );
    }

    #[test]
    fn long_gap_holds_the_last_point() {
        let cfg = SmootherConfig {
            window: 5,
            lag: 1,
            lambda: 1e-4,
            lead_s: 0.0,
        };
        let mut s = FixedLagSmoother::new(cfg).unwrap();
        for k in 0..5u64 {
            s.push(k, k as f64 / 30.0, Some([10.0, 20.0])).unwrap();
        }
        let mut last = None;
        for k in 5..20u64 {
            last = s.push(k, k as f64 / 30.0, None).unwrap();
        }
        let l = last.unwrap();
        assert_eq!(l.frame, 18);
        assert!((l.x - 10.0).abs() < 1e-6 && (l.y - 20.0).abs() < 1e-6);
    }

    #[test]
    fn bad_settings_are_refused() {
        let bad = |window, lag, lambda| {
            FixedLagSmoother::new(SmootherConfig {
                window,
                lag,
                lambda,
                lead_s: 0.0,
            })
            .err()
        };
        assert_eq!(bad(2, 1, 1.0), Some(OnlineError::Window(2)));
        assert_eq!(bad(5, 5, 1.0), Some(OnlineError::Lag { lag: 5, window: 5 }));
        assert!(matches!(bad(5, 2, 0.0), Some(OnlineError::Lambda(_))));
        assert!(FixedLagSmoother::new(SmootherConfig {
            lead_s: -0.1,
            ..SmootherConfig::default()
        })
        .is_err());
    }
}
