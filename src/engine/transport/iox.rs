//! The iceoryx2 backend, generic over the service flavour: `ipc_threadsafe`
//! (shared memory in `/dev/shm`, across processes) and `local_threadsafe`
//! (the same machinery on heap memory, within one process).
//!
//! Each mimic service is two iceoryx2 services of the same name: a
//! publish-subscribe service for the data and an event service beside it,
//! whose notifier the publisher triggers after every send so a waiting
//! subscriber sleeps in the kernel instead of polling. A fifo output adds a
//! third, `<service>/ack`: subscribers notify it after every receive, and a
//! publisher whose subscriber is full sleeps on it (see [`fifo_publisher`]).
//!
//! Every sample carries a transport-level hop number in its user header
//! (1, 2, 3, … per publisher), from which the subscriber counts what it
//! missed.

use core::fmt::Debug;
use core::time::Duration;

use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisherPort;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriberPort;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo, LoanError, ReceiveError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::builder::publish_subscribe::{
    Builder as PubSubBuilder, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use iceoryx2::service::port_factory::publisher::PortFactoryPublisher;
use iceoryx2::service::Service;

use super::error::TransportError;
use super::{poll_until, PortOptions, QueuePolicy, SeqTracker};
use crate::msg::{FrameHeader, Message};

/// Longest a blocked fifo publisher sleeps before looking at its subscribers
/// again, even without an acknowledgement (a subscriber may have gone away).
const ACK_POLL: Duration = Duration::from_millis(50);

/// Counts ports of one side of a service (publishers or subscribers), read
/// from the service's dynamic configuration in shared memory.
type PortCount = Box<dyn Fn() -> usize + Send + Sync>;
/// A publisher of `P` with the outbox that wakes its subscribers.
type PublisherWithOutbox<S, P> = (IoxPublisherPort<S, P, <P as Payload>::Header>, Outbox<S>);

/// User header of a typed message: the hop number.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, ZeroCopySend)]
pub(crate) struct Hop {
    pub seq: u64,
}

/// User header of a frame: the hop number and the frame header.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, ZeroCopySend)]
pub(crate) struct FrameWire {
    pub hop: u64,
    pub header: FrameHeader,
}

/// The two payloads of mimic's services: a typed message (its hop number in
/// the [`Hop`] header) and a frame's pixel bytes (the [`FrameWire`] header).
pub(crate) trait Payload: Debug + IceoryxSend + 'static {
    type Header: Debug + ZeroCopySend + 'static;
    /// The payload as type-mismatch errors name it.
    const NAME: &'static str;
    /// `open_or_create`, which iceoryx2 has once for sized payloads and once
    /// for slices.
    fn open_or_create<S: Service>(
        builder: PubSubBuilder<Self, Self::Header, S>,
    ) -> Result<PubSubFactory<S, Self, Self::Header>, PublishSubscribeOpenOrCreateError>;
}

impl<T: Message> Payload for T {
    type Header = Hop;
    const NAME: &'static str = T::TYPE.name();
    fn open_or_create<S: Service>(
        builder: PubSubBuilder<T, Hop, S>,
    ) -> Result<PubSubFactory<S, T, Hop>, PublishSubscribeOpenOrCreateError> {
        builder.open_or_create()
    }
}

impl Payload for [u8] {
    type Header = FrameWire;
    const NAME: &'static str = "frame";
    fn open_or_create<S: Service>(
        builder: PubSubBuilder<[u8], FrameWire, S>,
    ) -> Result<PubSubFactory<S, [u8], FrameWire>, PublishSubscribeOpenOrCreateError> {
        builder.open_or_create()
    }
}

/// Opens (or creates) the publish-subscribe service of `P` with mimic's
/// quality of service.
fn open_service<S: Service, P: Payload + ?Sized>(
    node: &Node<S>,
    service: &str,
    opts: &PortOptions,
) -> Result<PubSubFactory<S, P, P::Header>, TransportError> {
    let builder = node
        .service_builder(&iox_name(service)?)
        .publish_subscribe::<P>()
        .user_header::<P::Header>();
    P::open_or_create(qos(builder, opts)).map_err(|e| open_error(service, opts, P::NAME, e))
}

fn iox_name(service: &str) -> Result<ServiceName, TransportError> {
    ServiceName::new(service).map_err(|_| TransportError::InvalidName {
        what: "service name",
        name: service.to_owned(),
        reason: "not a valid iceoryx2 service name (empty or longer than 255 bytes)",
    })
}

/// Creates an iceoryx2 node in the given configuration. Signal handling is
/// left to the application: iceoryx2 would otherwise install SIGINT/SIGTERM
/// handlers that only `Node::wait` observes.
pub(crate) fn create_node<S: iceoryx2::service::Service>(
    name: &str,
    config: &iceoryx2::config::Config,
) -> Result<Node<S>, iceoryx2::node::NodeCreationFailure> {
    let mut builder = NodeBuilder::new()
        .config(config)
        .signal_handling_mode(SignalHandlingMode::Disabled);
    if let Ok(node_name) = NodeName::new(name) {
        builder = builder.name(&node_name);
    }
    builder.create::<S>()
}

/// The quality of service of a mimic pub/sub service. Both publisher and
/// subscriber ask for the same, so whichever comes first creates the service
/// and the other verifies it.
fn qos<P, H, S>(builder: PubSubBuilder<P, H, S>, opts: &PortOptions) -> PubSubBuilder<P, H, S>
where
    P: Debug + IceoryxSend + ?Sized,
    H: Debug + ZeroCopySend,
    S: iceoryx2::service::Service,
{
    builder
        // Latest-only: the newest sample replaces the oldest in a full buffer.
        .enable_safe_overflow(opts.policy == QueuePolicy::Latest)
        .subscriber_max_buffer_size(opts.policy.depth())
        .history_size(0)
        .subscriber_max_borrowed_samples(opts.max_borrowed)
        .max_publishers(1)
        .max_subscribers(opts.max_subscribers)
}

fn open_error(
    service: &str,
    opts: &PortOptions,
    requested: &'static str,
    e: PublishSubscribeOpenOrCreateError,
) -> TransportError {
    use PublishSubscribeOpenError as E;
    match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(E::IncompatibleTypes) => {
            TransportError::TypeMismatch {
                service: service.to_owned(),
                existing: "another payload type",
                requested,
            }
        }
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            E::IncompatibleOverflowBehavior | E::DoesNotSupportRequestedMinBufferSize,
        ) => TransportError::PolicyMismatch {
            service: service.to_owned(),
            existing: "another queue policy".to_owned(),
            requested: opts.policy,
        },
        other => TransportError::iox(service, "opening the publish-subscribe service", other),
    }
}

fn event_service<S: iceoryx2::service::Service>(
    node: &Node<S>,
    name: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<S>, TransportError> {
    node.service_builder(&iox_name(name)?)
        .event()
        .open_or_create()
        .map_err(|e| TransportError::iox(name, "opening the event service", e))
}

fn ack_name(service: &str) -> String {
    format!("{service}/ack")
}

/// Sets the publisher's behaviour for a full subscriber. Latest: never
/// happens (safe overflow). Fifo: iceoryx2's `RetryUntilDelivered` alone
/// would retry in a yield loop (10 000 `sched_yield`s before it starts to
/// sleep), which on a 2-core machine takes a core from the very stage it waits
/// for; so a backpressure handler sleeps on the `ack` event instead, until a
/// subscriber has taken a sample, and gives up after `fifo_timeout`.
fn fifo_publisher<'f, S, P, H>(
    builder: PortFactoryPublisher<'f, S, P, H>,
    node: &Node<S>,
    service: &str,
    opts: &PortOptions,
) -> Result<PortFactoryPublisher<'f, S, P, H>, TransportError>
where
    S: iceoryx2::service::Service,
    P: Debug + IceoryxSend + ?Sized,
    H: Debug + ZeroCopySend,
    Listener<S>: Send + Sync + 'static,
{
    match opts.policy {
        QueuePolicy::Latest => Ok(builder.backpressure_strategy(BackpressureStrategy::DiscardData)),
        QueuePolicy::Fifo { .. } => {
            let ack = ack_name(service);
            let listener = event_service(node, &ack)?
                .listener_builder()
                .create()
                .map_err(|e| TransportError::iox(&ack, "creating the ack listener", e))?;
            let timeout = opts.fifo_timeout;
            Ok(builder
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(move |info: &BackpressureInfo| {
                    let wait = match timeout {
                        Some(t) if info.elapsed_time >= t => {
                            return BackpressureAction::DiscardDataAndFail
                        }
                        Some(t) => (t - info.elapsed_time).min(ACK_POLL),
                        None => ACK_POLL,
                    };
                    // Woken by an ack, a timeout or a signal: in each case
                    // iceoryx2 retries and calls us again if still full.
                    let _ = listener.timed_wait(|_| {}, wait);
                    BackpressureAction::Retry
                }))
        }
    }
}

fn send_error(service: &str, opts: &PortOptions, e: SendError) -> TransportError {
    match (e, opts.fifo_timeout) {
        (SendError::UnableToDeliver, Some(timeout)) => TransportError::FifoTimeout {
            service: service.to_owned(),
            timeout,
        },
        (e, _) => TransportError::iox(service, "send", e),
    }
}

fn receive_error(service: &str, opts: &PortOptions, e: ReceiveError) -> TransportError {
    match e {
        ReceiveError::ExceedsMaxBorrows => TransportError::TooManyBorrowed {
            service: service.to_owned(),
            limit: opts.max_borrowed,
        },
        e => TransportError::iox(service, "receive", e),
    }
}

/// The subscriber side shared by messages and frames: the wake-up listener,
/// the optional ack notifier and the drop counter.
pub(crate) struct Inbox<S: iceoryx2::service::Service> {
    pub service: String,
    pub opts: PortOptions,
    publishers: PortCount,
    listener: Listener<S>,
    ack: Option<Notifier<S>>,
    pub seq: SeqTracker,
}

impl<S: iceoryx2::service::Service> Inbox<S> {
    fn create(
        node: &Node<S>,
        service: &str,
        opts: &PortOptions,
        publishers: PortCount,
    ) -> Result<Self, TransportError> {
        let listener = event_service(node, service)?
            .listener_builder()
            .create()
            .map_err(|e| TransportError::iox(service, "creating the listener", e))?;
        let ack = match opts.policy {
            QueuePolicy::Latest => None,
            QueuePolicy::Fifo { .. } => {
                let ack = ack_name(service);
                Some(
                    event_service(node, &ack)?
                        .notifier_builder()
                        .create()
                        .map_err(|e| TransportError::iox(&ack, "creating the ack notifier", e))?,
                )
            }
        };
        Ok(Inbox {
            service: service.to_owned(),
            opts: *opts,
            publishers,
            listener,
            ack,
            seq: SeqTracker::default(),
        })
    }

    /// Book-keeping after a sample was taken from the buffer.
    fn taken(&mut self, hop: u64) {
        self.seq.observe(hop);
        if let Some(ack) = &self.ack {
            if let Err(error) = ack.notify() {
                // Not fatal here: the publisher also re-checks every ACK_POLL.
                tracing::debug!(service = %self.service, ?error, "cannot notify the ack event");
            }
        }
    }

    /// Waits until the service has a publisher.
    fn wait_for_publisher(&self, timeout: Duration) -> bool {
        poll_until(timeout, || (self.publishers)() > 0)
    }

    /// Sleeps until the publisher signals a send, or `timeout` passes.
    pub fn wait(&self, timeout: Duration) -> Result<(), TransportError> {
        match self.listener.timed_wait(|_| {}, timeout) {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
            Err(e) => Err(TransportError::iox(&self.service, "waiting for data", e)),
        }
    }
}

/// The publisher side shared by messages and frames.
pub(crate) struct Outbox<S: iceoryx2::service::Service> {
    service: String,
    opts: PortOptions,
    subscribers: PortCount,
    notifier: Notifier<S>,
    hop: u64,
    /// Fifo sends that reached fewer subscribers than the service has.
    undelivered: u64,
}

impl<S: iceoryx2::service::Service> Outbox<S> {
    fn create(
        node: &Node<S>,
        service: &str,
        opts: &PortOptions,
        subscribers: PortCount,
    ) -> Result<Self, TransportError> {
        let notifier = event_service(node, service)?
            .notifier_builder()
            .create()
            .map_err(|e| TransportError::iox(service, "creating the notifier", e))?;
        let out = Outbox {
            service: service.to_owned(),
            opts: *opts,
            subscribers,
            notifier,
            hop: 0,
            undelivered: 0,
        };
        // Wakes subscribers already waiting, so they connect to the new
        // publisher now rather than at its first send.
        out.notify()?;
        Ok(out)
    }

    fn notify(&self) -> Result<(), TransportError> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|e| TransportError::iox(&self.service, "notify", e))
    }

    /// After a send that reached `recipients` subscribers. iceoryx2 does not
    /// block on (and so discards for) a fifo subscriber that is full but has
    /// not yet connected, i.e. has not received since this publisher
    /// appeared. Such a loss is counted here, and shows in that subscriber's
    /// `dropped()`.
    fn delivered(&mut self, recipients: usize) -> Result<(), TransportError> {
        if matches!(self.opts.policy, QueuePolicy::Fifo { .. }) {
            let subscribers = (self.subscribers)();
            if recipients < subscribers {
                self.undelivered += 1;
                if self.undelivered == 1 {
                    tracing::warn!(
                        service = %self.service,
                        recipients,
                        subscribers,
                        "fifo message discarded for a subscriber that has not connected yet \
                         (subscribers should call connect() before the publisher starts)"
                    );
                }
            }
        }
        self.notify()
    }

    pub fn wait_for_subscribers(&self, n: usize, timeout: Duration) -> bool {
        poll_until(timeout, || (self.subscribers)() >= n)
    }

    pub fn service(&self) -> &str {
        &self.service
    }

    /// Sends so far, counting any that failed.
    pub fn sent(&self) -> u64 {
        self.hop
    }

    pub fn undelivered(&self) -> u64 {
        self.undelivered
    }
}

/// Opens `P`'s service and creates a publisher on it (the builder set up by
/// `configure`, then with one loan at a time and the fifo back-pressure
/// handler) with its outbox.
fn publisher_port<S: Service, P: Payload + ?Sized>(
    node: &Node<S>,
    service: &str,
    opts: &PortOptions,
    configure: impl for<'f> FnOnce(
        PortFactoryPublisher<'f, S, P, P::Header>,
    ) -> PortFactoryPublisher<'f, S, P, P::Header>,
) -> Result<PublisherWithOutbox<S, P>, TransportError>
where
    Listener<S>: Send + Sync + 'static,
    PubSubFactory<S, P, P::Header>: Send + Sync,
{
    let factory = open_service::<S, P>(node, service, opts)?;
    let builder = configure(factory.publisher_builder()).max_loaned_samples(1);
    let port = fifo_publisher(builder, node, service, opts)?
        .create()
        .map_err(|e| publisher_error(service, e))?;
    let subscribers: PortCount = Box::new(move || factory.dynamic_config().number_of_subscribers());
    Ok((port, Outbox::create(node, service, opts, subscribers)?))
}

fn publisher_error(
    service: &str,
    e: iceoryx2::port::publisher::PublisherCreateError,
) -> TransportError {
    use iceoryx2::port::publisher::PublisherCreateError as E;
    match e {
        E::ExceedsMaxSupportedPublishers => TransportError::PublisherExists {
            service: service.to_owned(),
        },
        e => TransportError::iox(service, "creating the publisher", e),
    }
}

fn subscriber_error(
    service: &str,
    opts: &PortOptions,
    e: iceoryx2::port::subscriber::SubscriberCreateError,
) -> TransportError {
    use iceoryx2::port::subscriber::SubscriberCreateError as E;
    match e {
        E::ExceedsMaxSupportedSubscribers => TransportError::TooManySubscribers {
            service: service.to_owned(),
            limit: opts.max_subscribers,
        },
        e => TransportError::iox(service, "creating the subscriber", e),
    }
}

// ---------------------------------------------------------------- messages

pub(crate) struct MsgPublisher<S: iceoryx2::service::Service, T: Message> {
    port: IoxPublisherPort<S, T, Hop>,
    pub out: Outbox<S>,
}

impl<S: iceoryx2::service::Service, T: Message> MsgPublisher<S, T> {
    pub fn create(node: &Node<S>, service: &str, opts: &PortOptions) -> Result<Self, TransportError>
    where
        Listener<S>: Send + Sync + 'static,
        PubSubFactory<S, T, Hop>: Send + Sync,
    {
        let (port, out) = publisher_port::<S, T>(node, service, opts, |b| b)?;
        Ok(MsgPublisher { port, out })
    }

    pub fn send(&mut self, msg: T) -> Result<(), TransportError> {
        let mut sample = self
            .port
            .loan_uninit()
            .map_err(|e| TransportError::iox(&self.out.service, "loan", e))?;
        self.out.hop += 1;
        sample.user_header_mut().seq = self.out.hop;
        let recipients = sample
            .write_payload(msg)
            .send()
            .map_err(|e| send_error(&self.out.service, &self.out.opts, e))?;
        self.out.delivered(recipients)
    }
}

/// A subscriber port of either payload, and its inbox.
pub(crate) struct SubPort<S: iceoryx2::service::Service, P: Payload + ?Sized> {
    port: IoxSubscriberPort<S, P, P::Header>,
    pub inbox: Inbox<S>,
}

pub(crate) type MsgSubscriber<S, T> = SubPort<S, T>;
pub(crate) type FrameSubscriber<S> = SubPort<S, [u8]>;

impl<S: iceoryx2::service::Service, P: Payload + ?Sized> SubPort<S, P> {
    pub fn create(node: &Node<S>, service: &str, opts: &PortOptions) -> Result<Self, TransportError>
    where
        S: 'static,
        PubSubFactory<S, P, P::Header>: Send + Sync,
    {
        let factory = open_service::<S, P>(node, service, opts)?;
        let port = factory
            .subscriber_builder()
            .buffer_size(opts.policy.depth())
            .create()
            .map_err(|e| subscriber_error(service, opts, e))?;
        let publishers: PortCount =
            Box::new(move || factory.dynamic_config().number_of_publishers());
        Ok(SubPort {
            port,
            inbox: Inbox::create(node, service, opts, publishers)?,
        })
    }

    pub fn connect(&mut self, timeout: Duration) -> Result<bool, TransportError> {
        if !self.inbox.wait_for_publisher(timeout) {
            return Ok(false);
        }
        self.port
            .update_connections()
            .map_err(|e| TransportError::iox(&self.inbox.service, "connecting", e))?;
        Ok(true)
    }

    pub fn service(&self) -> &str {
        &self.inbox.service
    }

    pub fn tracker(&self) -> &SeqTracker {
        &self.inbox.seq
    }
}

// ------------------------------------------------------------------ frames

pub(crate) type FrameSampleMut<S> = SampleMut<S, [u8], FrameWire>;
pub(crate) type FrameSampleRef<S> = Sample<S, [u8], FrameWire>;

pub(crate) struct FramePublisher<S: iceoryx2::service::Service> {
    port: IoxPublisherPort<S, [u8], FrameWire>,
    pub out: Outbox<S>,
    max_len: usize,
    /// Shared-memory chunks this publisher has handed out, by payload
    /// address, and how many of their leading bytes are initialised. A chunk
    /// is zeroed the first time it is loaned (only the part never written
    /// before), so `FrameLoan::pixels_mut` can hand out `&mut [u8]` soundly
    /// without paying a memset on every frame.
    initialised: Vec<(usize, usize)>,
}

impl<S: iceoryx2::service::Service> FramePublisher<S> {
    pub fn create(
        node: &Node<S>,
        service: &str,
        opts: &PortOptions,
        max_len: usize,
    ) -> Result<Self, TransportError>
    where
        Listener<S>: Send + Sync + 'static,
        PubSubFactory<S, [u8], FrameWire>: Send + Sync,
    {
        let (port, out) = publisher_port::<S, [u8]>(node, service, opts, |b| {
            b.initial_max_slice_len(max_len)
                .allocation_strategy(AllocationStrategy::Static)
        })?;
        Ok(FramePublisher {
            port,
            out,
            max_len,
            initialised: Vec::with_capacity(64),
        })
    }

    pub fn max_len(&self) -> usize {
        self.max_len
    }

    pub fn loan(
        &mut self,
        header: FrameHeader,
        len: usize,
    ) -> Result<FrameSampleMut<S>, TransportError> {
        if len > self.max_len {
            return Err(TransportError::FrameTooLarge {
                service: self.out.service.clone(),
                len,
                max_len: self.max_len,
            });
        }
        let mut sample = self.port.loan_slice_uninit(len).map_err(|e| match e {
            LoanError::ExceedsMaxLoans => TransportError::iox(
                &self.out.service,
                "loan (the previous loan was neither sent nor dropped)",
                e,
            ),
            e => TransportError::iox(&self.out.service, "loan", e),
        })?;
        *sample.user_header_mut() = FrameWire { hop: 0, header };

        let payload = sample.payload_mut();
        let addr = payload.as_ptr() as usize;
        let index = match self.initialised.iter().position(|(a, _)| *a == addr) {
            Some(i) => i,
            None => {
                self.initialised.push((addr, 0));
                self.initialised.len() - 1
            }
        };
        let done = &mut self.initialised[index].1;
        if *done < len {
            payload[*done..].fill(core::mem::MaybeUninit::new(0));
            *done = len;
        }
        // SAFETY: all `len` payload bytes are initialised: the ones beyond
        // what this chunk ever held were zeroed just above, the others were
        // written by an earlier loan of the same chunk (zeroed or filled with
        // pixels). The chunk belongs to this publisher's data segment, which
        // is never freed or written by anyone else while the publisher lives
        // (subscribers map it read-only), so those bytes are still there.
        Ok(unsafe { sample.assume_init() })
    }

    pub fn send(&mut self, mut sample: FrameSampleMut<S>) -> Result<(), TransportError> {
        if sample.header().publisher_id() != self.port.id() {
            return Err(TransportError::ForeignLoan {
                service: self.out.service.clone(),
            });
        }
        self.out.hop += 1;
        sample.user_header_mut().hop = self.out.hop;
        let recipients = sample
            .send()
            .map_err(|e| send_error(&self.out.service, &self.out.opts, e))?;
        self.out.delivered(recipients)
    }
}

// ----------------------------------------------------------------- waiting

/// A subscriber that can be polled: the part that differs between messages
/// (copied out of the sample) and frames (the sample itself).
pub(crate) trait Receive {
    type Item;
    fn try_recv(&mut self) -> Result<Option<Self::Item>, TransportError>;
}

impl<S: iceoryx2::service::Service, T: Message> Receive for MsgSubscriber<S, T> {
    type Item = T;
    fn try_recv(&mut self) -> Result<Option<T>, TransportError> {
        match self.port.receive() {
            Ok(Some(sample)) => {
                let msg = *sample.payload();
                let hop = sample.user_header().seq;
                // Release the shared-memory slot before anything else.
                drop(sample);
                self.inbox.taken(hop);
                Ok(Some(msg))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(receive_error(&self.inbox.service, &self.inbox.opts, e)),
        }
    }
}

impl<S: iceoryx2::service::Service> Receive for FrameSubscriber<S> {
    type Item = FrameSampleRef<S>;
    fn try_recv(&mut self) -> Result<Option<Self::Item>, TransportError> {
        match self.port.receive() {
            Ok(Some(sample)) => {
                self.inbox.taken(sample.user_header().hop);
                Ok(Some(sample))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(receive_error(&self.inbox.service, &self.inbox.opts, e)),
        }
    }
}

/// Receives, sleeping on the event listener between attempts, until
/// `timeout` has passed. A notification that arrived while the subscriber
/// was busy is still pending in the listener, so the first wait after it
/// returns at once and the loop looks again: no sample is slept through.
pub(crate) fn recv_timeout<S: iceoryx2::service::Service, P: Payload + ?Sized>(
    port: &mut SubPort<S, P>,
    timeout: Duration,
) -> Result<Option<<SubPort<S, P> as Receive>::Item>, TransportError>
where
    SubPort<S, P>: Receive,
{
    if let Some(item) = port.try_recv()? {
        return Ok(Some(item));
    }
    if timeout.is_zero() {
        return Ok(None);
    }
    let deadline = std::time::Instant::now().checked_add(timeout);
    loop {
        let left = match deadline {
            Some(d) => d.saturating_duration_since(std::time::Instant::now()),
            // A timeout too large for Instant: wait in long slices for ever.
            None => Duration::from_secs(3600),
        };
        if left.is_zero() {
            return Ok(None);
        }
        port.inbox.wait(left)?;
        if let Some(item) = port.try_recv()? {
            return Ok(Some(item));
        }
    }
}
