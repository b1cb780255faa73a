//! Stage 7: servo commands sent to the arm over serial (or a dry run).

pub mod node;
pub mod serial;
