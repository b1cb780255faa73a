//! The paper's seven stages, one folder each, the algorithm and its
//! pipeline node side by side; [`registry`] is the one table of stage kinds.

pub mod command;
pub mod detect;
pub mod nodes;
pub mod outlier;
pub mod registry;
pub mod sinks;
pub mod smooth;
pub mod source;
pub mod view;
pub mod workspace;

pub use registry::{StageConfig, StageKind};
