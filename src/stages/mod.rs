//! The paper's seven stages, one folder each, the algorithm and its
//! pipeline node (`node.rs`) side by side:
//!
//! | stage | folder | node |
//! |---|---|---|
//! | 1 record / read | [`source`] | camera, file, synthetic |
//! | 2 detect | [`detect`] | `detect` |
//! | 3 outliers | [`outlier`] | `outlier_online` |
//! | 4 smooth | [`smooth`] | `spline_online` |
//! | 5 workspace | [`workspace`] | `workspace_map` |
//! | 6 inverse kinematics | [`ik`] | `ik` |
//! | 7 commands | [`command`] | `commands` |
//!
//! and [`view`], the live web page's sink. [`registry`] is the one table of
//! stage kinds: name, ports, configuration, constructor. Every node copies
//! the `capture_ns` of the frame whose arrival produced its output, so the
//! sink measures end-to-end latency from the camera.

pub mod command;
pub mod detect;
pub mod ik;
pub mod outlier;
pub mod registry;
pub mod smooth;
pub mod source;
pub mod view;
pub mod workspace;

pub use registry::{StageConfig, StageKind};

use crate::arm::Arm;

/// An arm file a stage could not load.
#[derive(Debug, thiserror::Error)]
#[error("arm file: {0}")]
pub struct ArmFileError(String);

/// Why a sink failed.
#[derive(Debug, thiserror::Error)]
pub enum SinkError {
    #[error(transparent)]
    Arm(#[from] ArmFileError),
    #[error(transparent)]
    Output(#[from] crate::output::staged::OutputError),
    #[error("{what}: {source}")]
    Io {
        what: String,
        source: std::io::Error,
    },
    #[error("{0}")]
    Other(String),
    /// Asked to stop (Ctrl-C) before the results were complete: nothing
    /// is committed.
    #[error("stopped before the results were complete")]
    Stopped,
}

/// Loads the arm of a stage config (the built-in default when absent).
pub fn load_arm(path: Option<&str>) -> Result<Arm, ArmFileError> {
    // An empty string (the pipeline files' "unset") means the default too.
    Arm::load_or_default(path.filter(|p| !p.is_empty()).map(std::path::Path::new))
        .map_err(|e| ArmFileError(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::detect::node::DetectNode;
    use super::ik::node::IkNode;
    use super::outlier::node::OutlierNode;
    use super::smooth::node::SplineNode;
    use super::workspace::node::MapNode;
    use super::*;
    use crate::msg::{DetectionMsg, FrameHeader, PixelFormat};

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
