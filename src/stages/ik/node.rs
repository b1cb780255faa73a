//! Stages 6–7 as a pipeline node: inverse kinematics, the joint limits in
//! time, servo pulses.

use crate::arm::kinematics::Joints;
use crate::arm::Arm;
use crate::engine::stage::{Processed, RunCtx, Stage, StageError};
use crate::msg::{ArmPointMsg, CommandMsg};
use crate::stages::ik::limiter::JointLimiter;
use crate::stages::load_arm;
use serde::Deserialize;

/// Stages 6–7 live: IK with branch continuity, the arm file's joint speed
/// and acceleration limits, pulses.
pub struct IkNode {
    arm: Arm,
    limiter: JointLimiter,
    prev: Option<Joints>,
    failures: u64,
}

impl IkNode {
    /// The arm file's IK and joint limiter (its error boxed: the arm file's
    /// or the limiter's).
    pub fn new(cfg: &IkConfig) -> Result<Self, StageError> {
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

impl Stage for IkNode {
    type In = ArmPointMsg;
    type Out = CommandMsg;
    fn process(&mut self, m: &ArmPointMsg, _: &RunCtx) -> Processed<CommandMsg> {
        Ok(IkNode::process(self, *m))
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct IkConfig {
    pub arm: Option<String>,
    /// A cap on every joint's speed below the arm file's `max_speed_deg_s`
    /// (deg/s); absent: the arm file's limits alone (speed and acceleration
    /// per joint).
    pub max_joint_speed_deg_s: Option<f64>,
}
