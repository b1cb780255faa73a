//! What the commands do, as library calls the binary and the tests share:
//! [`replay`] runs the batch job, [`bench`] turns benchmark runs into a report.

pub mod bench;
pub mod replay;
