//! Stage 4 as a pipeline node: the fixed-lag smoothing spline.

use crate::engine::stage::{Processed, RunCtx, Stage};
use crate::msg::{DetectionMsg, PathPointMsg, Track};
use crate::stages::smooth::fixed_lag::{FixedLagSmoother, OnlineError, SmootherConfig};
use crate::stages::smooth::spline::SplineError;
use serde::Deserialize;

/// Stage 4 live: the fixed-lag smoothing spline.
pub struct SplineNode {
    smoother: FixedLagSmoother,
    /// Raw detections of the frames in the lag, to report with their point.
    recent: std::collections::VecDeque<DetectionMsg>,
}

impl SplineNode {
    pub fn new(cfg: &SplineConfig) -> Result<Self, OnlineError> {
        let smoother = FixedLagSmoother::new(SmootherConfig {
            window: cfg.window,
            lag: cfg.lag,
            lambda: cfg.lambda,
            lead_s: cfg.lead_s,
        })?;
        Ok(Self {
            recent: std::collections::VecDeque::with_capacity(cfg.lag + 2),
            smoother,
        })
    }

    pub fn lag(&self) -> usize {
        self.smoother.config().lag
    }

    /// One output per input once the lag has filled (for `frame − lag`).
    pub fn process(&mut self, m: DetectionMsg) -> Result<Option<PathPointMsg>, SplineError> {
        let kept = (m.detected != 0 && m.kept != 0).then_some([m.x_px, m.y_px]);
        if m.restart != 0 && kept.is_some() {
            self.smoother.restart();
        }
        self.recent.push_back(m);
        while self.recent.len() > self.lag() + 1 {
            self.recent.pop_front();
        }
        let Some(p) = self.smoother.push(m.frame, m.t_ns as f64 * 1e-9, kept)? else {
            return Ok(None);
        };
        let src = self
            .recent
            .iter()
            .find(|r| r.frame == p.frame)
            .copied()
            .unwrap_or_default();
        Ok(Some(PathPointMsg {
            seq: m.seq,
            capture_ns: m.capture_ns,
            frame: m.frame,
            point_frame: p.frame,
            t_ns: (p.t_s * 1e9).round() as u64,
            x_px: p.x,
            y_px: p.y,
            valid: 1,
            lag_frames: (m.frame - p.frame) as u32,
            width: m.width,
            height: m.height,
            track: Track {
                point_frame: p.frame,
                t_ns: (p.t_s * 1e9).round() as u64,
                detected: src.detected,
                kept: src.kept,
                raw_x_px: src.x_px,
                raw_y_px: src.y_px,
                smooth_x_px: p.x,
                smooth_y_px: p.y,
                width: m.width,
                height: m.height,
                landmarks: src.landmarks,
                has_landmarks: src.has_landmarks,
                detector: m.detector,
                ..Track::default()
            },
        }))
    }
}

impl Stage for SplineNode {
    type In = DetectionMsg;
    type Out = PathPointMsg;
    fn process(&mut self, m: &DetectionMsg, _: &RunCtx) -> Processed<PathPointMsg> {
        Ok(SplineNode::process(self, *m)?)
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SplineConfig {
    pub window: usize,
    pub lag: usize,
    pub lambda: f64,
    /// Forecast past the newest frame, seconds.
    pub lead_s: f64,
}

impl Default for SplineConfig {
    fn default() -> Self {
        let d = crate::stages::smooth::fixed_lag::SmootherConfig::default();
        Self {
            window: d.window,
            lag: d.lag,
            lambda: d.lambda,
            lead_s: d.lead_s,
        }
    }
}
