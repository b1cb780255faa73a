//! Stage 4: smoothing x(t), y(t) with splines.

pub mod fixed_lag;
pub mod node;
pub mod spline;
