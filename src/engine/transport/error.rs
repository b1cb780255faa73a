//! The transport's one error type.

use core::time::Duration;

use super::{QueuePolicy, Transport};

/// An error from iceoryx2, boxed: its many small error enums stay matchable
/// by downcasting (`err.downcast_ref::<PublisherCreateError>()`).
pub type IoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Everything that can go wrong in the transport. Variants name the service
/// (or node, or domain) involved, because with a dozen connections a bare
/// "buffer full" is useless.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TransportError {
    #[error("invalid {what} {name:?}: {reason}")]
    InvalidName {
        what: &'static str,
        name: String,
        reason: &'static str,
    },

    #[error("service {service}: invalid port options: {reason}")]
    InvalidOptions {
        service: String,
        reason: &'static str,
    },

    #[error("{transport} transport: cannot create node {node:?}: {source}")]
    Node {
        transport: Transport,
        node: String,
        #[source]
        source: IoxError,
    },

    #[error("service {service}: {op} failed: {source}")]
    Iceoryx {
        service: String,
        op: &'static str,
        #[source]
        source: IoxError,
    },

    #[error("service {service} carries {existing}, not {requested}")]
    TypeMismatch {
        service: String,
        existing: &'static str,
        requested: &'static str,
    },

    #[error("service {service} was created with queue policy {existing}, not {requested:?}")]
    PolicyMismatch {
        service: String,
        /// What the service has, as far as the backend can tell.
        existing: String,
        requested: QueuePolicy,
    },

    #[error("service {service} already has a publisher (one publisher per output)")]
    PublisherExists { service: String },

    #[error("service {service}: all {limit} subscriber slots are taken")]
    TooManySubscribers { service: String, limit: usize },

    #[error(
        "service {service}: a frame of {len} bytes exceeds the publisher's maximum of {max_len}"
    )]
    FrameTooLarge {
        service: String,
        len: usize,
        max_len: usize,
    },

    #[error("service {service}: all {limit} frame buffers are in use (subscribers hold on to too many frames)")]
    OutOfBuffers { service: String, limit: usize },

    #[error("service {service}: the subscriber already holds {limit} samples; drop one before receiving")]
    TooManyBorrowed { service: String, limit: usize },

    #[error("service {service}: a fifo subscriber stayed full for {timeout:?}")]
    FifoTimeout { service: String, timeout: Duration },

    #[error("service {service}: the frame loan belongs to another publisher")]
    ForeignLoan { service: String },

    #[error("pixel data of {got} bytes does not match the {len}-byte loan")]
    LengthMismatch { len: usize, got: usize },

    #[error("iceoryx2 domain {domain:?}: {op} failed: {source}")]
    Domain {
        domain: String,
        op: &'static str,
        #[source]
        source: IoxError,
    },
}

impl TransportError {
    pub(crate) fn iox(
        service: &str,
        op: &'static str,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        TransportError::Iceoryx {
            service: service.to_owned(),
            op,
            source: Box::new(source),
        }
    }
}
