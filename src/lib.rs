//! mimic: teach a 2-link servo arm a movement by showing it to a webcam.
//!
//! The tree follows the paper's seven stages (see the README's "Layout"):
//!
//! | stage | module |
//! |---|---|
//! | 1 record / read the demonstration | [`stages::source`], [`synth`] (built-in demonstrations with ground truth) |
//! | 2 detect the hand per frame | [`stages::detect`] (landmark network, or skin / cascade + frame derivative, fused) |
//! | 3 reject outliers | [`stages::outlier`] |
//! | 4 smooth x(t), y(t) | [`stages::smooth`] |
//! | 5 scale into the workspace | [`stages::workspace`] |
//! | 6 inverse kinematics | [`stages::ik`] |
//! | 7 servo commands | [`stages::command`] |
//!
//! [`engine`] runs pipelines of stages (threads, processes or one thread)
//! and knows no stage; [`arm`] is the robot below every stage (arm file,
//! kinematics, servo calibration, protocol, serial link, playback);
//! [`plan`] is the batch replay's stages 3–7 as a pure function; [`output`]
//! writes its results (staged directory, trajectory, figures, overlay).

pub mod app;
pub mod arm;
pub mod engine;
pub mod eval;
pub mod files;
pub mod library;
pub mod msg;
pub mod output;
pub mod plan;
pub mod rng;
pub mod stages;
pub mod synth;
pub mod video;
