//! The streaming engine: declared pipelines of stages run as threads, as
//! supervised processes, or one after another in one thread.
//!
//! [`config`] reads and validates pipeline files; [`runtime`] runs them in
//! threads, [`supervisor`] in processes, [`sequential`] in one thread;
//! [`transport`] moves messages between nodes (zero-copy iceoryx2 shared
//! memory, or crossbeam channels).

pub mod affinity;
pub mod builtin;
pub mod catalog;
pub mod clock;
pub mod config;
pub mod node;
pub mod runtime;
pub mod sequential;
pub mod signals;
pub mod stage;
pub mod supervisor;
pub mod transport;

pub use config::{ConfigError, Mode, Node, Override, Pipeline, Queue, TransportKind};
