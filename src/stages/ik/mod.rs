//! Stage 6: inverse kinematics. The closed-form solver and the arm's
//! geometry are the arm's ([`crate::arm::kinematics`]); the batch plan
//! chooses one elbow branch per movement ([`crate::plan::branch`]). Live,
//! [`node`] solves each target with the in-limit branch nearest the previous
//! command and [`limiter`] bounds each joint's speed and acceleration.

pub mod limiter;
pub mod node;
