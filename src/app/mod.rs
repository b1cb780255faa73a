//! What the commands do, as library calls the binary and the tests share:
//! [`replay`] runs the batch job, [`demo`] the built-in demonstration, [`mirror`] the live one, [`record`] a recording
//! with a view, [`run`] runs a pipeline in its mode
//! (threads, supervised processes, the sequential floor) and is a child
//! node's side of processes mode, [`bench`](mod@bench) turns benchmark runs into a report.

pub mod bench;
pub mod demo;
pub mod mirror;
pub mod record;
pub mod replay;
pub mod run;
