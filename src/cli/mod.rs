//! Command-line front ends that are thin layers over the library.
pub mod engine;
