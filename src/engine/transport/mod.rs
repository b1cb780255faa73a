//! How pipeline stages pass messages to each other, within a process or
//! between processes, behind one small interface.
//!
//! A stage sees four port types — [`FramePublisher`] / [`FrameSubscriber`]
//! for camera frames (a [`FrameHeader`](crate::msg::FrameHeader) plus the pixel bytes) and
//! [`Publisher<T>`] / [`Subscriber<T>`] for the small `Copy` messages of
//! [`crate::msg`] — created from a [`Context`] by service name. What moves the
//! bytes is chosen by the [`Transport`] the context was made with:
//!
//! | transport | scope | frames |
//! |---|---|---|
//! | [`Transport::Ipc`] | processes | iceoryx2 shared memory, zero-copy |
//! | [`Transport::Local`] | one process | iceoryx2 on heap memory, zero-copy |
//! | [`Transport::Crossbeam`] | one process | pooled `Arc` buffers, zero-copy |
//! | [`Transport::CrossbeamCopy`] | one process | copied into a buffer per subscriber (baseline) |
//!
//! **Zero-copy frames.** A publisher `loan`s a buffer (in iceoryx2's case a
//! chunk of the shared-memory segment the subscribers map), the stage writes
//! the pixels into it in place, and `send` passes only an offset. The
//! subscriber's [`FrameSample::pixels`] borrows the very same memory; the
//! sample is returned to the publisher when it is dropped, so a stage should
//! drop a frame as soon as it is done with it.
//!
//! **Queue policies** ([`QueuePolicy`]), per output:
//! * `Latest` — each subscriber buffers one message and a new one replaces
//!   the old. This is for live mode: a stage that falls behind skips to the
//!   newest frame instead of working through a backlog, so the arm follows
//!   the hand as it is now, not as it was a second ago.
//! * `Fifo { depth }` — lossless, for batch and replay: when a subscriber's
//!   `depth` messages are all unread the publisher waits (sleeping, not
//!   spinning; see the backends) until there is room, or fails with
//!   [`TransportError::FifoTimeout`] after [`PortOptions::fifo_timeout`].
//!
//! The policy is a property of the output (iceoryx2's overflow behaviour is
//! per service), so all subscribers of one output share it; opening one with
//! another policy fails with [`TransportError::PolicyMismatch`].
//!
//! **Drops.** Each send carries a transport-level hop number (1, 2, 3, … per
//! publisher); every subscriber counts the gaps in what it receives as
//! [`Subscriber::dropped`] / [`FrameSubscriber::dropped`]. These are the
//! messages lost *on this connection* (replaced under `Latest`, or sent before
//! the subscriber existed); upstream losses show as gaps in the messages'
//! own `seq`.
//!
//! **Start-up.** Services keep no history: a message sent before a
//! subscriber exists is not delivered to it. And iceoryx2 makes a fifo
//! publisher wait only for subscribers that are *connected* — that have
//! received (or called `connect`) since the publisher appeared; for one that
//! has not, the publisher queues `depth` messages and discards the rest
//! rather than risk waiting for a subscriber that never reads (counted in
//! [`Publisher::undelivered`] and in the subscriber's `dropped()`). A new
//! publisher notifies its subscribers, so one already waiting in
//! `recv_timeout` connects at once; a stage with several inputs may not be
//! waiting on each. So a pipeline starts in two steps: every stage creates
//! its ports, calls [`Subscriber::connect`] on each input (which waits for
//! the publisher to exist and connects to it) and reports ready; only when
//! all are ready do the sources start sending. ([`Publisher::wait_for_subscribers`]
//! tells a source its subscribers exist, not that they are connected.)
//!
//! **Waiting** ([`Subscriber::recv_timeout`]) never spins: iceoryx2 ports
//! sleep on an event service beside the data service, which every send
//! notifies; the crossbeam backends park in the channel.
//!
//! **Ports and threads.** Every port is `Send`: the iceoryx2 backends use
//! the thread-safe service flavours (`ipc_threadsafe`, `local_threadsafe`),
//! so a supervisor can create ports and move them into stage threads. The
//! price is an uncontended mutex per operation (measured: ≈0.15 µs per hop).
//!
//! **Service names** are `mimic/<pipeline>/<node>.<output>` ([`service_name`]).
//! iceoryx2 services of one [`domain`] see each other across processes;
//! local and crossbeam services are visible within the process.

mod channel;
pub mod domain;
mod error;
mod iox;

use core::fmt;
use core::time::Duration;

use iceoryx2::node::Node;
use iceoryx2::prelude::{ipc_threadsafe, local_threadsafe};

pub use domain::{
    census, cleanup_stale, iceoryx2_config, remove_domain, CleanupReport, NodeCensus,
    DEFAULT_DOMAIN,
};
pub use error::{IoxError, TransportError};
pub use frames::{FrameLoan, FramePublisher, FrameSample, FrameSubscriber};
pub use ports::{Publisher, Subscriber};

use crate::msg::Message;

type IpcService = ipc_threadsafe::Service;
type LocalService = local_threadsafe::Service;

/// What carries the messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Transport {
    /// iceoryx2 shared memory: between processes (and threads).
    Ipc,
    /// iceoryx2 in-process services: between threads of one process.
    Local,
    /// crossbeam channels with pooled, shared frame buffers.
    Crossbeam,
    /// crossbeam channels, frames copied per subscriber (a baseline).
    CrossbeamCopy,
}

impl Transport {
    pub const ALL: [Transport; 4] = [
        Transport::Ipc,
        Transport::Local,
        Transport::Crossbeam,
        Transport::CrossbeamCopy,
    ];

    /// `"ipc"`, `"local"`, `"crossbeam"`, `"crossbeam-copy"`.
    pub const fn name(self) -> &'static str {
        match self {
            Transport::Ipc => "ipc",
            Transport::Local => "local",
            Transport::Crossbeam => "crossbeam",
            Transport::CrossbeamCopy => "crossbeam-copy",
        }
    }

    /// The inverse of [`Transport::name`].
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.name() == name)
    }

    /// Whether ports of this transport connect different processes.
    pub const fn crosses_processes(self) -> bool {
        matches!(self, Transport::Ipc)
    }

    /// Whether frames reach subscribers without their pixels being copied.
    pub const fn zero_copy_frames(self) -> bool {
        !matches!(self, Transport::CrossbeamCopy)
    }
}

impl fmt::Display for Transport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What happens when a subscriber does not keep up. See the module docs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum QueuePolicy {
    /// Keep only the newest message (live mode).
    Latest,
    /// Keep up to `depth` messages; the publisher waits when they are all
    /// unread (batch and replay mode; lossless).
    Fifo { depth: usize },
}

impl QueuePolicy {
    /// Messages buffered per subscriber.
    pub const fn depth(self) -> usize {
        match self {
            QueuePolicy::Latest => 1,
            QueuePolicy::Fifo { depth } => depth,
        }
    }
}

/// Settings of an output, given identically to its publisher and its
/// subscribers (whichever is created first defines the service; the others
/// are checked against it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PortOptions {
    pub policy: QueuePolicy,
    /// Subscribers the output can have. For frames, every subscriber costs
    /// the publisher `depth + max_borrowed` frame buffers of shared memory.
    pub max_subscribers: usize,
    /// Samples one subscriber may hold at once (received, not yet dropped).
    /// iceoryx2 refuses a further receive; the crossbeam frame backends
    /// size their buffer pool with it and refuse a further `loan`.
    pub max_borrowed: usize,
    /// Fifo only: how long a send may wait for a full subscriber before it
    /// fails with [`TransportError::FifoTimeout`]; `None` waits for ever.
    pub fifo_timeout: Option<Duration>,
}

impl PortOptions {
    /// Defaults for a live output: latest-only, up to 2 subscribers, each
    /// holding at most 2 samples.
    pub const fn latest() -> Self {
        PortOptions {
            policy: QueuePolicy::Latest,
            max_subscribers: 2,
            max_borrowed: 2,
            fifo_timeout: None,
        }
    }

    /// Defaults for a lossless output of `depth` messages per subscriber; a
    /// send fails after waiting 10 s for a stuck subscriber.
    pub const fn fifo(depth: usize) -> Self {
        PortOptions {
            policy: QueuePolicy::Fifo { depth },
            max_subscribers: 2,
            max_borrowed: 2,
            fifo_timeout: Some(Duration::from_secs(10)),
        }
    }

    pub const fn with_max_subscribers(mut self, n: usize) -> Self {
        self.max_subscribers = n;
        self
    }

    pub const fn with_max_borrowed(mut self, n: usize) -> Self {
        self.max_borrowed = n;
        self
    }

    pub const fn with_fifo_timeout(mut self, timeout: Option<Duration>) -> Self {
        self.fifo_timeout = timeout;
        self
    }

    fn validate(&self, service: &str) -> Result<(), TransportError> {
        let bad = |reason| TransportError::InvalidOptions {
            service: service.to_owned(),
            reason,
        };
        if self.policy.depth() == 0 {
            return Err(bad("a fifo needs a depth of at least 1"));
        }
        if self.max_subscribers == 0 {
            return Err(bad("max_subscribers must be at least 1"));
        }
        if self.max_borrowed == 0 {
            return Err(bad("max_borrowed must be at least 1"));
        }
        Ok(())
    }
}

impl Default for PortOptions {
    fn default() -> Self {
        Self::latest()
    }
}

/// Longest accepted service name; leaves room for the `/ack` event service.
const MAX_SERVICE_LEN: usize = 240;

/// `mimic/<pipeline>/<node>.<output>`, each part 1+ characters of
/// `[A-Za-z0-9_-]`.
pub fn service_name(pipeline: &str, node: &str, output: &str) -> Result<String, TransportError> {
    for (what, part) in [
        ("pipeline name", pipeline),
        ("node name", node),
        ("output name", output),
    ] {
        let valid = !part.is_empty()
            && part
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !valid {
            return Err(TransportError::InvalidName {
                what,
                name: part.to_owned(),
                reason: "must be non-empty letters, digits, '_' or '-'",
            });
        }
    }
    let name = format!("mimic/{pipeline}/{node}.{output}");
    check_service(&name)?;
    Ok(name)
}

fn check_service(service: &str) -> Result<(), TransportError> {
    if service.is_empty() || service.len() > MAX_SERVICE_LEN {
        return Err(TransportError::InvalidName {
            what: "service name",
            name: service.to_owned(),
            reason: "must be 1 to 240 bytes long",
        });
    }
    Ok(())
}

/// How often `connect` / `wait_for_subscribers` look at a service's
/// registry while waiting (start-up only, never per message).
const REGISTRY_POLL: Duration = Duration::from_millis(1);

/// Polls `ready` every `REGISTRY_POLL` until it holds or `timeout` passes.
pub(crate) fn poll_until(timeout: Duration, mut ready: impl FnMut() -> bool) -> bool {
    let start = std::time::Instant::now();
    loop {
        if ready() {
            return true;
        }
        if start.elapsed() >= timeout {
            return false;
        }
        std::thread::sleep(REGISTRY_POLL);
    }
}

/// Counts what a subscriber received and, from gaps in the hop numbers, what
/// it missed. Hop numbers start at 1, so messages sent before the subscriber
/// existed count as missed; a hop number that goes backwards means a new
/// publisher (a restarted process), whose count starts afresh.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct SeqTracker {
    last: u64,
    received: u64,
    dropped: u64,
}

impl SeqTracker {
    pub(crate) fn observe(&mut self, hop: u64) {
        let base = if hop > self.last { self.last } else { 0 };
        self.dropped += hop.saturating_sub(base + 1);
        self.last = hop;
        self.received += 1;
    }
}

enum ContextInner {
    Ipc(Node<IpcService>),
    Local(Node<LocalService>),
    Channel,
}

/// Where ports come from: one per process or per stage thread. For the
/// iceoryx2 transports it holds an iceoryx2 node (which shows up in
/// [`census`] and is cleaned up after a crash); ports outlive it safely.
pub struct Context {
    transport: Transport,
    node: String,
    domain: String,
    inner: ContextInner,
}

impl fmt::Debug for Context {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Context")
            .field("transport", &self.transport)
            .field("node", &self.node)
            .field("domain", &self.domain)
            .finish()
    }
}

impl Context {
    /// A context in the [`DEFAULT_DOMAIN`]. `node` names the iceoryx2 node
    /// (it appears in `iox2 node list`); for crossbeam it is only a label.
    pub fn new(transport: Transport, node: &str) -> Result<Self, TransportError> {
        Self::in_domain(transport, node, DEFAULT_DOMAIN)
    }

    /// A context whose iceoryx2 resources live in `domain` (see [`domain`]).
    pub fn in_domain(
        transport: Transport,
        node: &str,
        domain: &str,
    ) -> Result<Self, TransportError> {
        domain::validate_domain(domain)?;
        let node_error = |source: iceoryx2::node::NodeCreationFailure| TransportError::Node {
            transport,
            node: node.to_owned(),
            source: Box::new(source),
        };
        let inner = match transport {
            Transport::Ipc | Transport::Local => {
                domain::init_iceoryx2_logging();
                let config = iceoryx2_config(domain)?;
                if transport == Transport::Ipc {
                    ContextInner::Ipc(iox::create_node(node, &config).map_err(node_error)?)
                } else {
                    ContextInner::Local(iox::create_node(node, &config).map_err(node_error)?)
                }
            }
            Transport::Crossbeam | Transport::CrossbeamCopy => ContextInner::Channel,
        };
        tracing::debug!(
            transport = transport.name(),
            node,
            domain,
            "transport context created"
        );
        Ok(Context {
            transport,
            node: node.to_owned(),
            domain: domain.to_owned(),
            inner,
        })
    }

    pub fn transport(&self) -> Transport {
        self.transport
    }

    pub fn domain(&self) -> &str {
        &self.domain
    }

    /// A publisher of `T` messages on `service`.
    pub fn publisher<T: Message>(
        &self,
        service: &str,
        opts: &PortOptions,
    ) -> Result<Publisher<T>, TransportError> {
        check_service(service)?;
        opts.validate(service)?;
        let inner = match &self.inner {
            ContextInner::Ipc(node) => {
                PubInner::Ipc(Box::new(iox::MsgPublisher::create(node, service, opts)?))
            }
            ContextInner::Local(node) => {
                PubInner::Local(Box::new(iox::MsgPublisher::create(node, service, opts)?))
            }
            ContextInner::Channel => {
                PubInner::Channel(channel::MsgPublisher::create(service, opts)?)
            }
        };
        tracing::debug!(service, kind = T::TYPE.name(), transport = self.transport.name(), policy = ?opts.policy, "publisher created");
        Ok(Publisher { inner })
    }

    /// A subscriber of `T` messages on `service`.
    pub fn subscriber<T: Message>(
        &self,
        service: &str,
        opts: &PortOptions,
    ) -> Result<Subscriber<T>, TransportError> {
        check_service(service)?;
        opts.validate(service)?;
        let inner = match &self.inner {
            ContextInner::Ipc(node) => {
                SubInner::Ipc(Box::new(iox::MsgSubscriber::create(node, service, opts)?))
            }
            ContextInner::Local(node) => {
                SubInner::Local(Box::new(iox::MsgSubscriber::create(node, service, opts)?))
            }
            ContextInner::Channel => {
                SubInner::Channel(channel::MsgSubscriber::create(service, opts)?)
            }
        };
        tracing::debug!(service, kind = T::TYPE.name(), transport = self.transport.name(), policy = ?opts.policy, "subscriber created");
        Ok(Subscriber { inner })
    }

    /// A frame publisher on `service` for frames of up to `max_len` pixel
    /// bytes. On iceoryx2 this allocates the shared-memory segment up front:
    /// about `(max_subscribers × (depth + max_borrowed) + 1) × max_len`.
    pub fn frame_publisher(
        &self,
        service: &str,
        opts: &PortOptions,
        max_len: usize,
    ) -> Result<FramePublisher, TransportError> {
        check_service(service)?;
        opts.validate(service)?;
        let inner = match &self.inner {
            ContextInner::Ipc(node) => FramePubInner::Ipc(Box::new(iox::FramePublisher::create(
                node, service, opts, max_len,
            )?)),
            ContextInner::Local(node) => FramePubInner::Local(Box::new(
                iox::FramePublisher::create(node, service, opts, max_len)?,
            )),
            ContextInner::Channel if self.transport == Transport::CrossbeamCopy => {
                FramePubInner::Copy(channel::CopyFramePublisher::create(service, opts, max_len)?)
            }
            ContextInner::Channel => FramePubInner::Shared(channel::SharedFramePublisher::create(
                service, opts, max_len,
            )?),
        };
        tracing::debug!(service, max_len, transport = self.transport.name(), policy = ?opts.policy, "frame publisher created");
        Ok(FramePublisher { inner })
    }

    /// A frame subscriber on `service`.
    pub fn frame_subscriber(
        &self,
        service: &str,
        opts: &PortOptions,
    ) -> Result<FrameSubscriber, TransportError> {
        check_service(service)?;
        opts.validate(service)?;
        let inner = match &self.inner {
            ContextInner::Ipc(node) => {
                FrameSubInner::Ipc(Box::new(iox::FrameSubscriber::create(node, service, opts)?))
            }
            ContextInner::Local(node) => {
                FrameSubInner::Local(Box::new(iox::FrameSubscriber::create(node, service, opts)?))
            }
            ContextInner::Channel if self.transport == Transport::CrossbeamCopy => {
                FrameSubInner::Copy(channel::CopyFrameSubscriber::create(service, opts)?)
            }
            ContextInner::Channel => {
                FrameSubInner::Shared(channel::SharedFrameSubscriber::create(service, opts)?)
            }
        };
        tracing::debug!(service, transport = self.transport.name(), policy = ?opts.policy, "frame subscriber created");
        Ok(FrameSubscriber { inner })
    }
}

// ---------------------------------------------------- shared port methods

/// The book-keeping methods `Publisher<T>` and `FramePublisher` share,
/// written once for the backend enum `$Inner` with variants `$V`: each is a
/// `match` whose arms make the same call on that backend's outbox, every arm
/// compiled for its own type (static dispatch, as if written out by hand).
/// `$what` names what is sent, for the docs.
macro_rules! publisher_bookkeeping {
    ($Inner:ident [$($V:ident),+], $what:literal) => {
        pub fn service(&self) -> &str {
            match &self.inner {
                $($Inner::$V(p) => p.out.service(),)+
            }
        }

        #[doc = concat!($what, " sent so far (including any that failed to be delivered).")]
        pub fn sent(&self) -> u64 {
            match &self.inner {
                $($Inner::$V(p) => p.out.sent(),)+
            }
        }

        /// Waits up to `timeout` until the service has at least `n` subscribers;
        /// `false` if it has not. A subscriber that exists has not necessarily
        /// connected yet: for a lossless fifo start, wait for the stages' own
        /// "connected" signal (see "Start-up" in the module docs).
        pub fn wait_for_subscribers(&self, n: usize, timeout: Duration) -> bool {
            match &self.inner {
                $($Inner::$V(p) => p.out.wait_for_subscribers(n, timeout),)+
            }
        }

        /// Fifo sends that did not reach every subscriber because one had not
        /// connected yet (iceoryx2 only; see "Start-up" in the module docs).
        pub fn undelivered(&self) -> u64 {
            match &self.inner {
                $($Inner::$V(p) => p.out.undelivered(),)+
            }
        }
    };
}

/// The methods `Subscriber<T>` and `FrameSubscriber` share, written once for
/// the backend enum `$Inner` with variants `$V` (as `publisher_bookkeeping`
/// does for publishers). `$what` names what is received, for the docs.
macro_rules! subscriber_bookkeeping {
    ($Inner:ident [$($V:ident),+], $what:literal) => {
        /// Waits up to `timeout` for the service's publisher to exist and
        /// connects to it; `Ok(false)` if there is none yet. See "Start-up" in
        /// the module docs.
        pub fn connect(&mut self, timeout: Duration) -> Result<bool, TransportError> {
            match &mut self.inner {
                $($Inner::$V(s) => s.connect(timeout),)+
            }
        }

        #[doc = concat!($what, " missed on this connection so far (see the module docs).")]
        pub fn dropped(&self) -> u64 {
            self.tracker().dropped
        }

        #[doc = concat!($what, " received so far.")]
        pub fn received(&self) -> u64 {
            self.tracker().received
        }

        pub fn service(&self) -> &str {
            match &self.inner {
                $($Inner::$V(s) => s.service(),)+
            }
        }

        fn tracker(&self) -> &SeqTracker {
            match &self.inner {
                $($Inner::$V(s) => s.tracker(),)+
            }
        }
    };
}

// The ports use the bookkeeping macros above, so they are declared after them.
mod frames;
mod ports;

use frames::{FramePubInner, FrameSubInner};
use ports::{PubInner, SubInner};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seq_tracker_counts_gaps() {
        let mut t = SeqTracker::default();
        for hop in [1, 2, 5, 6, 10] {
            t.observe(hop);
        }
        assert_eq!((t.received, t.dropped), (5, 5));
        // A restarted publisher starts again at 1.
        t.observe(1);
        assert_eq!((t.received, t.dropped), (6, 5));
        // A late subscriber counts what it never saw.
        let mut late = SeqTracker::default();
        late.observe(100);
        assert_eq!(late.dropped, 99);
    }

    #[test]
    fn service_names() {
        assert_eq!(
            service_name("live", "detect", "hand").ok().as_deref(),
            Some("mimic/live/detect.hand")
        );
        assert!(service_name("live", "de.tect", "hand").is_err());
        assert!(service_name("", "detect", "hand").is_err());
        assert!(service_name("live", "detect", &"x".repeat(300)).is_err());
    }

    #[test]
    fn transport_names_round_trip() {
        for t in Transport::ALL {
            assert_eq!(Transport::from_name(t.name()), Some(t));
        }
    }
}
