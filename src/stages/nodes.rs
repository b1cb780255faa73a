//! Thin stage wrappers: each turns one input message into its output message
//! by calling the same algorithm code the batch replay uses.
//!
//! Nothing here knows about threads, processes or queues; the runtime feeds
//! messages in and publishes what comes out. Every output copies the
//! `capture_ns` of the frame whose arrival produced it, so the sink measures
//! end-to-end latency from the camera, whatever happened in between.

use std::time::Duration;

use opencv::core::Mat;

use crate::arm::kinematics::Joints;
use crate::arm::Arm;
use crate::msg::{
    ArmPointMsg, CommandMsg, DetectionMsg, FrameHeader, PathPointMsg, PixelFormat, Track,
};
use crate::stages::detect::landmarks::LandmarkConfig;
use crate::stages::detect::Source as DetSource;
use crate::stages::detect::{DetectConfig as DetectorConfig, DetectError, Detector, HandDetector};
use crate::stages::outlier::{Decision, OnlineLinkFilter, OutlierError, Statistic};
use crate::stages::registry;
use crate::stages::smooth::fixed_lag::{
    FixedLagSmoother, JointLimiter, OnlineError, SmootherConfig,
};
use crate::stages::smooth::spline::SplineError;
use crate::stages::workspace::{frame_map, ImageToArm, Workspace, WorkspaceError};

/// Why a stage failed (the runtime reports it with the node's id).
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Detect(#[from] DetectError),
    #[error(transparent)]
    Outlier(#[from] OutlierError),
    #[error(transparent)]
    Online(#[from] OnlineError),
    #[error(transparent)]
    Spline(#[from] SplineError),
    #[error(transparent)]
    Workspace(#[from] WorkspaceError),
    #[error("arm file: {0}")]
    Arm(String),
    #[error("frame {frame}: {reason}")]
    BadFrame { frame: u64, reason: String },
    #[error("unknown outlier statistic {0:?} (mean_std or median_mad)")]
    Statistic(String),
}

/// Loads the arm of a stage config (the built-in default when absent).
pub fn load_arm(path: Option<&str>) -> Result<Arm, NodeError> {
    // An empty string (the pipeline files' "unset") means the default too.
    Arm::load_or_default(path.filter(|p| !p.is_empty()).map(std::path::Path::new))
        .map_err(|e| NodeError::Arm(e.to_string()))
}

pub fn statistic(name: &str) -> Result<Statistic, NodeError> {
    match name {
        "mean_std" => Ok(Statistic::MeanStd),
        "median_mad" => Ok(Statistic::MedianMad),
        other => Err(NodeError::Statistic(other.to_string())),
    }
}

/// Stage 2 on frame messages.
pub struct DetectNode {
    detector: HandDetector,
    delay: Duration,
    code: u8,
}

impl DetectNode {
    pub fn new(cfg: &registry::DetectConfig) -> Result<Self, NodeError> {
        let kind = match (cfg.detector, &cfg.cascade) {
            (Some(d), _) => d,
            (None, Some(_)) => Detector::Cascade,
            (None, None) => {
                let (d, warning) = Detector::default_choice();
                if let Some(w) = warning {
                    tracing::warn!(reason = %w, "detector");
                }
                d
            }
        };
        let detector = HandDetector::new(DetectorConfig {
            work_size: cfg.work_size,
            cascade: cfg.cascade.as_ref().map(Into::into),
            detector: kind,
            landmarks: LandmarkConfig {
                variant: cfg.model,
                threads: cfg.threads,
                ..LandmarkConfig::default()
            },
            ..DetectorConfig::default()
        })?;
        Ok(Self {
            detector,
            delay: Duration::from_secs_f64((cfg.extra_delay_ms / 1000.0).max(0.0)),
            code: match kind {
                _ if cfg.cascade.is_some() => DetectionMsg::DETECTOR_CASCADE,
                Detector::Landmarks => DetectionMsg::DETECTOR_LANDMARKS,
                Detector::Skin => DetectionMsg::DETECTOR_SKIN,
                Detector::Cascade => DetectionMsg::DETECTOR_CASCADE,
            },
        })
    }

    /// Detects the hand in a frame whose pixels are `pixels` (read in place).
    pub fn process(&mut self, h: &FrameHeader, pixels: &[u8]) -> Result<DetectionMsg, NodeError> {
        let bad = |reason: String| NodeError::BadFrame {
            frame: h.frame,
            reason,
        };
        if h.format != PixelFormat::BGR8 {
            return Err(bad(format!("pixel format {:?} is not BGR8", h.format)));
        }
        let need = h.stride as usize * h.height as usize;
        if pixels.len() < need
            || (h.stride as usize) < 3 * h.width as usize
            || h.width == 0
            || h.height == 0
        {
            return Err(bad(format!(
                "{} bytes for {}x{} stride {}",
                pixels.len(),
                h.width,
                h.height,
                h.stride
            )));
        }
        // SAFETY: `pixels` holds `stride * height` bytes (checked above) and outlives
        // `frame`, which only lives for this call. The detector reads the frame and
        // never writes to it, so handing OpenCV a mutable pointer to shared,
        // read-only memory is sound.
        let frame = unsafe {
            Mat::new_rows_cols_with_data_unsafe(
                h.height as i32,
                h.width as i32,
                opencv::core::CV_8UC3,
                pixels.as_ptr() as *mut std::ffi::c_void,
                h.stride as usize,
            )
        }
        .map_err(|e| bad(e.message))?;
        let found = self.detector.detect(&frame, h.frame)?;
        if !self.delay.is_zero() {
            std::thread::sleep(self.delay);
        }
        let mut m = DetectionMsg {
            seq: h.seq,
            capture_ns: h.capture_ns,
            frame: h.frame,
            t_ns: h.t_ns,
            width: h.width,
            height: h.height,
            detector: self.code,
            ..DetectionMsg::default()
        };
        if let Some(d) = found.hand {
            m.detected = 1;
            m.kept = 1;
            m.x_px = d.x;
            m.y_px = d.y;
            m.radius_px = d.radius;
            m.confidence = d.confidence as f32;
            m.source = match d.source {
                DetSource::Skin => DetectionMsg::SOURCE_SKIN,
                DetSource::Cascade => DetectionMsg::SOURCE_CASCADE,
                DetSource::Motion => DetectionMsg::SOURCE_MOTION,
                DetSource::Landmarks => DetectionMsg::SOURCE_LANDMARKS,
            };
        }
        if let Some(hand) = found.landmarks {
            m.has_landmarks = 1;
            m.landmarks = hand.landmarks;
        }
        Ok(m)
    }
}

/// Stage 3 live: the sliding-window link-distance rule.
pub struct OutlierNode {
    filter: OnlineLinkFilter,
}

impl OutlierNode {
    pub fn new(cfg: &registry::OutlierConfig) -> Result<Self, NodeError> {
        Ok(Self {
            filter: OnlineLinkFilter::new(cfg.k, statistic(&cfg.statistic)?, cfg.window)?,
        })
    }

    pub fn process(&mut self, mut m: DetectionMsg) -> DetectionMsg {
        if m.detected != 0 {
            m.kept = match self.filter.push(m.frame, [m.x_px, m.y_px]) {
                Decision::Accept => 1,
                Decision::Reject => 0,
            };
        } else {
            m.kept = 0;
        }
        m
    }
}

/// Stage 4 live: the fixed-lag smoothing spline.
pub struct SplineNode {
    smoother: FixedLagSmoother,
    /// Raw detections of the frames in the lag, to report with their point.
    recent: std::collections::VecDeque<DetectionMsg>,
}

impl SplineNode {
    pub fn new(cfg: &registry::SplineConfig) -> Result<Self, NodeError> {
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
    pub fn process(&mut self, m: DetectionMsg) -> Result<Option<PathPointMsg>, NodeError> {
        let kept = (m.detected != 0 && m.kept != 0).then_some([m.x_px, m.y_px]);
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

/// Stage 5 live: one fixed image → workspace map, the largest frame-shaped
/// rectangle inside the workspace, so every live point lands in reach.
pub struct MapNode {
    workspace: Workspace,
    map: Option<((u32, u32), ImageToArm)>,
}

impl MapNode {
    pub fn new(cfg: &registry::MapConfig) -> Result<Self, NodeError> {
        let arm = load_arm(cfg.arm.as_deref())?;
        Ok(Self {
            workspace: Workspace::new(&arm.kin)?,
            map: None,
        })
    }

    pub fn process(&mut self, m: PathPointMsg) -> Result<ArmPointMsg, NodeError> {
        let size = (m.width, m.height);
        let map = match self.map {
            Some((s, map)) if s == size => map,
            _ => {
                let map = frame_map(m.width, m.height, &self.workspace)?;
                self.map = Some((size, map));
                map
            }
        };
        // Points are clamped into the frame first: the smoother can overshoot
        // a little past a frame edge, and the map's guarantee is for the frame.
        let x = m
            .track
            .smooth_x_px
            .clamp(0.0, m.width.saturating_sub(1) as f64);
        let y = m
            .track
            .smooth_y_px
            .clamp(0.0, m.height.saturating_sub(1) as f64);
        let [ax, ay] = map.apply([x, y]);
        let mut track = m.track;
        track.arm_x_m = ax;
        track.arm_y_m = ay;
        Ok(ArmPointMsg {
            seq: m.seq,
            capture_ns: m.capture_ns,
            frame: m.frame,
            point_frame: track.point_frame,
            x_m: ax,
            y_m: ay,
            track,
        })
    }
}

/// Stages 6–7 live: IK with branch continuity, the arm file's joint speed
/// and acceleration limits, pulses.
pub struct IkNode {
    arm: Arm,
    limiter: JointLimiter,
    prev: Option<Joints>,
    failures: u64,
}

impl IkNode {
    pub fn new(cfg: &registry::IkConfig) -> Result<Self, NodeError> {
        let arm = load_arm(cfg.arm.as_deref())?;
        let mut limits = arm.joint_motion;
        // The setting can only make the arm slower than its file allows.
        if let Some(cap) = cfg.max_joint_speed_deg_s {
            for m in &mut limits {
                m.max_speed_deg_s = m.max_speed_deg_s.min(cap);
            }
        }
        Ok(Self {
            limiter: JointLimiter::new(limits)?,
            arm,
            prev: None,
            failures: 0,
        })
    }

    /// Unreachable points (not expected after the workspace map) hold the
    /// previous command and are counted.
    pub fn failures(&self) -> u64 {
        self.failures
    }

    pub fn process(&mut self, m: ArmPointMsg) -> Option<CommandMsg> {
        let target = [m.track.arm_x_m, m.track.arm_y_m];
        let j = match self.arm.kin.ik(target, self.prev) {
            Ok(j) => j,
            Err(e) => {
                self.failures += 1;
                // Once: on the hot path the rest are counted, not logged.
                if self.failures == 1 {
                    tracing::warn!(frame = m.track.point_frame, error = %e, "unreachable target, holding (further ones are only counted)");
                }
                self.prev?
            }
        };
        let j = self.limiter.apply(m.track.t_ns as f64 * 1e-9, j);
        self.prev = Some(j);
        let deg = j.to_deg();
        let p1 = self.arm.shoulder_servo.pulse_us_clamped(deg[0]).ok()?;
        let p2 = self.arm.elbow_servo.pulse_us_clamped(deg[1]).ok()?;
        Some(CommandMsg {
            seq: m.seq,
            capture_ns: m.capture_ns,
            frame: m.frame,
            point_frame: m.track.point_frame,
            track: m.track,
            theta1_deg: deg[0],
            theta2_deg: deg[1],
            pulse_us: [p1, p2],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(frame: u64, x: f64, y: f64) -> DetectionMsg {
        DetectionMsg {
            seq: frame,
            capture_ns: 1_000 + frame,
            frame,
            t_ns: frame * 33_333_333,
            width: 640,
            height: 480,
            detected: 1,
            kept: 1,
            x_px: x,
            y_px: y,
            ..DetectionMsg::default()
        }
    }

    #[test]
    fn live_chain_carries_capture_time_and_lands_in_reach() {
        let mut out = OutlierNode::new(&registry::OutlierConfig::default()).unwrap();
        let mut spl = SplineNode::new(&registry::SplineConfig {
            lag: 3,
            ..registry::SplineConfig::default()
        })
        .unwrap();
        let mut map = MapNode::new(&registry::MapConfig::default()).unwrap();
        let mut ik = IkNode::new(&registry::IkConfig::default()).unwrap();
        let arm = Arm::default_arm();
        let mut n = 0;
        for k in 0..90u64 {
            let t = k as f64 / 30.0;
            let (x, y) = if k == 40 {
                (630.0, 10.0)
            } else {
                (320.0 + 250.0 * t.sin(), 240.0 + 200.0 * (2.0 * t).cos())
            };
            let d = out.process(det(k, x, y));
            if k == 40 {
                assert_eq!(d.kept, 0, "spike kept");
            }
            let Some(p) = spl.process(d).unwrap() else {
                continue;
            };
            assert_eq!(p.capture_ns, 1_000 + k);
            assert_eq!(p.track.point_frame + 3, k);
            let a = map.process(p).unwrap();
            assert!(arm.kin.reachable([a.track.arm_x_m, a.track.arm_y_m]));
            let c = ik.process(a).unwrap();
            assert_eq!(c.capture_ns, 1_000 + k);
            assert!(c.pulse_us[0] >= 500 && c.pulse_us[0] <= 2500);
            n += 1;
        }
        assert_eq!(n, 87);
        assert_eq!(ik.failures(), 0);
    }

    #[test]
    fn detect_node_refuses_a_short_frame() {
        let mut d = DetectNode::new(&registry::DetectConfig::default()).unwrap();
        let h = FrameHeader {
            width: 64,
            height: 48,
            stride: 64 * 3,
            format: PixelFormat::BGR8,
            ..FrameHeader::default()
        };
        let e = d.process(&h, &[0u8; 100]).unwrap_err().to_string();
        assert!(e.contains("100 bytes for 64x48"), "{e}");
    }
}
