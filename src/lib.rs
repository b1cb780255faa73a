//! mimic: teach a 2-link servo arm a movement by showing it to a webcam.
//!
//! The module tree follows the paper's seven stages:
//!
//! | stage | module |
//! |---|---|
//! | 1 record / read the demonstration | [`source`], [`synth`] (built-in demonstrations with ground truth) |
//! | 2 detect the hand per frame | [`detect`] (skin or cascade + frame derivative, fused) |
//! | 3 reject outliers | [`outlier`] |
//! | 4 smooth x(t), y(t) | [`spline`] |
//! | 5 scale into the workspace | [`workspace`] |
//! | 6 inverse kinematics | [`kinematics`] |
//! | 7 servo commands | [`servo`] |
//!
//! [`arm`] reads the arm file, [`replay`] runs the batch job, [`trajectory`],
//! [`figures`], [`render`] and [`output`] write its results, in the colours of
//! [`style`]; [`view`] shows a live run in a web page.

pub mod affinity;
pub mod arm;
pub mod bench;
pub mod branch;
pub mod calibrate;
pub mod camera;
pub mod clock;
pub mod detect;
pub mod eval;
pub mod figures;
pub mod files;
pub mod kinematics;
pub mod library;
pub mod live;
pub mod msg;
pub mod online;
pub mod outlier;
pub mod output;
pub mod pipeline;
pub mod playback;
pub mod protocol;
pub mod record;
pub mod render;
pub mod replay;
pub mod rng;
pub mod serial_arm;
pub mod servo;
pub mod signals;
pub mod source;
pub mod spline;
pub mod style;
pub mod synth;
pub mod timing;
pub mod trajectory;
pub mod transport;
pub mod view;
pub mod workspace;
