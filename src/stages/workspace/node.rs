//! Stage 5 as a pipeline node: one fixed image → workspace map.

use crate::engine::stage::{Processed, RunCtx, Stage, StageError};
use crate::msg::{ArmPointMsg, PathPointMsg};
use crate::stages::load_arm;
use crate::stages::workspace::{frame_map, ImageToArm, Workspace, WorkspaceError};
use serde::Deserialize;

/// Stage 5 live: one fixed image → workspace map, the largest frame-shaped
/// rectangle inside the workspace, so every live point lands in reach.
pub struct MapNode {
    workspace: Workspace,
    map: Option<((u32, u32), ImageToArm)>,
}

impl MapNode {
    /// The arm file's workspace (its error boxed: the arm file's or the
    /// workspace's).
    pub fn new(cfg: &MapConfig) -> Result<Self, StageError> {
        let arm = load_arm(cfg.arm.as_deref())?;
        Ok(Self {
            workspace: Workspace::new(&arm.kin)?,
            map: None,
        })
    }

    pub fn process(&mut self, m: PathPointMsg) -> Result<ArmPointMsg, WorkspaceError> {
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

impl Stage for MapNode {
    type In = PathPointMsg;
    type Out = ArmPointMsg;
    fn process(&mut self, m: &PathPointMsg, _: &RunCtx) -> Processed<ArmPointMsg> {
        Ok(Some(MapNode::process(self, *m)?))
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct MapConfig {
    /// Arm file; the built-in default when absent.
    pub arm: Option<String>,
}
