//! Command-line front ends that are thin layers over the library.
pub mod arm_link;
pub mod bench;
pub mod calibrate;
pub mod detector;
pub mod engine;
pub mod errors;
pub mod exit;
pub mod pipeline_file;
pub mod term;
pub mod values;
