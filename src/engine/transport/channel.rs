//! The in-process backend on crossbeam channels.
//!
//! Services are found by name in a process-wide registry, like iceoryx2's
//! `local` services: a publisher and its subscribers can be created in any
//! order and from any thread. Each subscriber owns a bounded channel; the
//! publisher fans a message out to all of them.
//!
//! * Latest: a channel of capacity 1. When it is full the publisher takes the
//!   old message out (it keeps a clone of the receiver for that) and puts the
//!   new one in, so the subscriber always finds the newest.
//! * Fifo: a channel of capacity `depth`; the publisher blocks in crossbeam's
//!   `send_deadline` (the thread parks, it does not spin) until there is room
//!   or `fifo_timeout` has passed.
//!
//! Frames come in two representations:
//! * shared ([`SharedFrame`], the `crossbeam` transport): a pool of reusable
//!   `Arc` buffers. The publisher writes into a buffer nobody else holds, and
//!   sending clones the `Arc` into each subscriber's channel; no pixel is
//!   copied and, once the pool is warm, nothing is allocated. A buffer returns
//!   to the pool when the last subscriber drops its sample.
//! * copied ([`CopiedFrame`], `crossbeam-copy`): the publisher writes into its
//!   own staging buffer and every send copies the pixels into a buffer per
//!   subscriber (recycled through a free list, so still no allocation once
//!   warm). This is the conventional design, kept as the baseline that the
//!   benchmarks and the zero-copy tests compare against.

use core::any::Any;
use core::mem;
use core::time::Duration;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, OnceLock, PoisonError};
use std::time::Instant;

use crossbeam_channel::{bounded, Receiver, SendTimeoutError, Sender, TrySendError};

use super::error::TransportError;
use super::{poll_until, PortOptions, QueuePolicy, SeqTracker};
use crate::msg::{FrameHeader, Message};

/// Label of the shared frame representation in the registry.
pub(crate) const SHARED_FRAME: &str = "frame (shared buffers)";
/// Label of the copied frame representation in the registry.
pub(crate) const COPIED_FRAME: &str = "frame (copied buffers)";

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic while holding one of these locks leaves consistent data (every
    // critical section is a handful of Vec/HashMap operations), so carry on.
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

struct Entry {
    label: &'static str,
    topic: Arc<dyn Any + Send + Sync>,
}

fn registry() -> &'static Mutex<HashMap<String, Entry>> {
    static REGISTRY: OnceLock<Mutex<HashMap<String, Entry>>> = OnceLock::new();
    REGISTRY.get_or_init(|| Mutex::new(HashMap::new()))
}

struct SubEnd<M> {
    id: u64,
    tx: Sender<M>,
    /// Latest only: lets the publisher remove the stale message.
    evict: Option<Receiver<M>>,
}

impl<M> Clone for SubEnd<M> {
    fn clone(&self) -> Self {
        SubEnd {
            id: self.id,
            tx: self.tx.clone(),
            evict: self.evict.clone(),
        }
    }
}

struct TopicState<M> {
    subs: Vec<SubEnd<M>>,
    next_id: u64,
    /// Live publishers and subscribers; the topic leaves the registry at 0.
    ports: usize,
    has_publisher: bool,
}

/// One service: its settings and its subscribers' channels.
pub(crate) struct Topic<M> {
    service: String,
    opts: PortOptions,
    /// Bumped on every change of `subs`, so publishers know when to refresh
    /// their copy of the list without taking the lock on every send.
    version: AtomicU64,
    state: Mutex<TopicState<M>>,
}

/// A registered port; unregisters on drop.
struct TopicPort<M: Send + 'static> {
    topic: Arc<Topic<M>>,
}

impl<M: Stamped> TopicPort<M> {
    /// Registers a port of `service`, creating the topic if it is the first.
    fn open(service: &str, opts: &PortOptions) -> Result<Self, TransportError> {
        let label = M::LABEL;
        let mut reg = lock(registry());
        let topic = match reg.get(service) {
            Some(entry) => {
                let mismatch = || TransportError::TypeMismatch {
                    service: service.to_owned(),
                    existing: entry.label,
                    requested: label,
                };
                if entry.label != label {
                    return Err(mismatch());
                }
                let topic = Arc::clone(&entry.topic)
                    .downcast::<Topic<M>>()
                    .map_err(|_| mismatch())?;
                if topic.opts.policy != opts.policy {
                    return Err(TransportError::PolicyMismatch {
                        service: service.to_owned(),
                        existing: format!("{:?}", topic.opts.policy),
                        requested: opts.policy,
                    });
                }
                topic
            }
            None => {
                let topic = Arc::new(Topic {
                    service: service.to_owned(),
                    opts: *opts,
                    version: AtomicU64::new(0),
                    state: Mutex::new(TopicState {
                        subs: Vec::new(),
                        next_id: 0,
                        ports: 0,
                        has_publisher: false,
                    }),
                });
                reg.insert(
                    service.to_owned(),
                    Entry {
                        label,
                        topic: Arc::clone(&topic) as Arc<dyn Any + Send + Sync>,
                    },
                );
                topic
            }
        };
        lock(&topic.state).ports += 1;
        Ok(TopicPort { topic })
    }
}

impl<M: Send + 'static> TopicPort<M> {
    fn service(&self) -> &str {
        &self.topic.service
    }
}

impl<M: Send + 'static> Drop for TopicPort<M> {
    fn drop(&mut self) {
        // Lock order everywhere: registry, then topic state.
        let mut reg = lock(registry());
        let mut state = lock(&self.topic.state);
        state.ports = state.ports.saturating_sub(1);
        if state.ports == 0 {
            reg.remove(&self.topic.service);
        }
    }
}

/// The sending end: a cached copy of the subscriber list, the fan-out and
/// the hop counter.
pub(crate) struct Fanout<M: Send + 'static> {
    port: TopicPort<M>,
    cache: Vec<SubEnd<M>>,
    seen: u64,
    hop: u64,
}

impl<M: Stamped> Fanout<M> {
    fn open(service: &str, opts: &PortOptions) -> Result<Self, TransportError> {
        let port = TopicPort::open(service, opts)?;
        {
            let mut state = lock(&port.topic.state);
            if state.has_publisher {
                return Err(TransportError::PublisherExists {
                    service: service.to_owned(),
                });
            }
            state.has_publisher = true;
        }
        Ok(Fanout {
            cache: Vec::with_capacity(opts.max_subscribers),
            seen: u64::MAX,
            hop: 0,
            port,
        })
    }

    pub fn service(&self) -> &str {
        self.port.service()
    }

    /// Sends so far, counting any that failed.
    pub fn sent(&self) -> u64 {
        self.hop
    }

    /// Always 0: a channel delivers to every subscriber it has.
    pub fn undelivered(&self) -> u64 {
        0
    }

    pub fn wait_for_subscribers(&self, n: usize, timeout: Duration) -> bool {
        poll_until(timeout, || lock(&self.port.topic.state).subs.len() >= n)
    }

    /// The hop number of the next send.
    fn next_hop(&mut self) -> u64 {
        self.hop += 1;
        self.hop
    }

    fn refresh(&mut self) {
        let version = self.port.topic.version.load(Ordering::Acquire);
        if version != self.seen {
            let state = lock(&self.port.topic.state);
            self.cache.clear();
            self.cache.extend(state.subs.iter().cloned());
            self.seen = version;
        }
    }

    /// Delivers one item per subscriber, made by `make` (a clone, or a copy).
    fn deliver(
        &mut self,
        mut make: impl FnMut() -> Result<M, TransportError>,
    ) -> Result<(), TransportError> {
        self.refresh();
        let opts = self.port.topic.opts;
        let deadline = match opts.policy {
            QueuePolicy::Latest => None,
            QueuePolicy::Fifo { .. } => opts
                .fifo_timeout
                .and_then(|t| Instant::now().checked_add(t)),
        };
        for sub in &self.cache {
            let item = make()?;
            match opts.policy {
                QueuePolicy::Latest => {
                    if let Err(TrySendError::Full(item)) = sub.tx.try_send(item) {
                        if let Some(evict) = &sub.evict {
                            // Either we take the stale item or the subscriber
                            // just did; both leave room.
                            let _ = evict.try_recv();
                        }
                        let _ = sub.tx.try_send(item);
                    }
                }
                QueuePolicy::Fifo { .. } => {
                    let timed_out = match deadline {
                        Some(deadline) => matches!(
                            sub.tx.send_deadline(item, deadline),
                            Err(SendTimeoutError::Timeout(_))
                        ),
                        // A disconnected subscriber is skipped, not an error.
                        None => {
                            let _ = sub.tx.send(item);
                            false
                        }
                    };
                    if timed_out {
                        return Err(TransportError::FifoTimeout {
                            service: self.port.topic.service.clone(),
                            timeout: opts.fifo_timeout.unwrap_or_default(),
                        });
                    }
                }
            }
        }
        Ok(())
    }
}

impl<M: Send + 'static> Drop for Fanout<M> {
    fn drop(&mut self) {
        lock(&self.port.topic.state).has_publisher = false;
    }
}

/// The receiving end: this subscriber's channel.
pub(crate) struct Inlet<M: Send + 'static> {
    port: TopicPort<M>,
    id: u64,
    rx: Receiver<M>,
    pub seq: SeqTracker,
}

impl<M: Stamped> Inlet<M> {
    fn open(service: &str, opts: &PortOptions) -> Result<Self, TransportError> {
        let port = TopicPort::open(service, opts)?;
        let (tx, rx) = bounded(opts.policy.depth());
        let id = {
            let mut state = lock(&port.topic.state);
            if state.subs.len() >= port.topic.opts.max_subscribers {
                return Err(TransportError::TooManySubscribers {
                    service: service.to_owned(),
                    limit: port.topic.opts.max_subscribers,
                });
            }
            let id = state.next_id;
            state.next_id += 1;
            let evict = (opts.policy == QueuePolicy::Latest).then(|| rx.clone());
            state.subs.push(SubEnd { id, tx, evict });
            port.topic.version.fetch_add(1, Ordering::Release);
            id
        };
        Ok(Inlet {
            port,
            id,
            rx,
            seq: SeqTracker::default(),
        })
    }

    pub fn service(&self) -> &str {
        self.port.service()
    }

    /// Waits until the service has a publisher (a channel needs no further
    /// connecting).
    pub fn connect(&self, timeout: Duration) -> bool {
        poll_until(timeout, || lock(&self.port.topic.state).has_publisher)
    }

    fn try_recv(&self) -> Option<M> {
        // Disconnected cannot happen while we are registered (the topic
        // holds the sender), so every error means "nothing there".
        self.rx.try_recv().ok()
    }

    fn recv_timeout(&self, timeout: Duration) -> Option<M> {
        if timeout.is_zero() {
            return self.try_recv();
        }
        self.rx.recv_timeout(timeout).ok()
    }
}

impl<M: Send + 'static> Drop for Inlet<M> {
    fn drop(&mut self) {
        let mut state = lock(&self.port.topic.state);
        state.subs.retain(|s| s.id != self.id);
        self.port.topic.version.fetch_add(1, Ordering::Release);
    }
}

// ------------------------------------------------------------- subscribers

/// What a service's channels carry: a value stamped with its hop number.
pub(crate) trait Stamped: Send + 'static {
    /// The registry label: the message type or the frame representation.
    const LABEL: &'static str;
    /// What a subscriber hands out.
    type Out;
    fn unstamp(self) -> (u64, Self::Out);
}

/// A subscriber of any of the three kinds of channel: messages, shared
/// frames, copied frames.
pub(crate) struct Subscriber<M: Stamped> {
    pub inlet: Inlet<M>,
}

pub(crate) type MsgSubscriber<T> = Subscriber<(u64, T)>;
pub(crate) type SharedFrameSubscriber = Subscriber<Arc<SharedFrame>>;
pub(crate) type CopyFrameSubscriber = Subscriber<CopiedFrame>;

impl<M: Stamped> Subscriber<M> {
    pub fn create(service: &str, opts: &PortOptions) -> Result<Self, TransportError> {
        Ok(Subscriber {
            inlet: Inlet::open(service, opts)?,
        })
    }

    fn take(&mut self, item: Option<M>) -> Option<M::Out> {
        let (hop, out) = item?.unstamp();
        self.inlet.seq.observe(hop);
        Some(out)
    }

    pub fn try_recv(&mut self) -> Option<M::Out> {
        let item = self.inlet.try_recv();
        self.take(item)
    }

    pub fn recv_timeout(&mut self, timeout: Duration) -> Option<M::Out> {
        let item = self.inlet.recv_timeout(timeout);
        self.take(item)
    }

    pub fn service(&self) -> &str {
        self.inlet.service()
    }

    pub fn tracker(&self) -> &SeqTracker {
        &self.inlet.seq
    }

    /// Waits until the service has a publisher (see [`Inlet::connect`]).
    pub fn connect(&mut self, timeout: Duration) -> Result<bool, TransportError> {
        Ok(self.inlet.connect(timeout))
    }
}

impl<T: Message> Stamped for (u64, T) {
    const LABEL: &'static str = T::TYPE.name();
    type Out = T;
    fn unstamp(self) -> (u64, T) {
        self
    }
}

impl Stamped for Arc<SharedFrame> {
    const LABEL: &'static str = SHARED_FRAME;
    type Out = Self;
    fn unstamp(self) -> (u64, Self) {
        (self.hop, self)
    }
}

impl Stamped for CopiedFrame {
    const LABEL: &'static str = COPIED_FRAME;
    type Out = Self;
    fn unstamp(self) -> (u64, Self) {
        (self.hop, self)
    }
}

// ---------------------------------------------------------------- messages

pub(crate) struct MsgPublisher<T: Message> {
    pub out: Fanout<(u64, T)>,
}

impl<T: Message> MsgPublisher<T> {
    pub fn create(service: &str, opts: &PortOptions) -> Result<Self, TransportError> {
        Ok(MsgPublisher {
            out: Fanout::open(service, opts)?,
        })
    }

    pub fn send(&mut self, msg: T) -> Result<(), TransportError> {
        let hop = self.out.next_hop();
        self.out.deliver(|| Ok((hop, msg)))
    }
}

// ------------------------------------------------------- frames: buffer cap

/// Counts the frame buffers in existence, so a subscriber that hoards
/// samples makes `loan` fail instead of growing memory without bound (the
/// equivalent of iceoryx2's fixed data segment).
struct Live(Arc<AtomicUsize>);

impl Live {
    fn new(count: &Arc<AtomicUsize>) -> Self {
        count.fetch_add(1, Ordering::AcqRel);
        Live(Arc::clone(count))
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

/// The frame buffers of one publisher, each of `max_len` bytes, and how many
/// may be in existence: every subscriber's queue and borrowed samples, plus
/// one being written and one spare.
struct Buffers {
    live: Arc<AtomicUsize>,
    limit: usize,
    max_len: usize,
}

impl Buffers {
    fn new(opts: &PortOptions, max_len: usize) -> Self {
        Buffers {
            live: Arc::new(AtomicUsize::new(0)),
            limit: opts.max_subscribers * (opts.policy.depth() + opts.max_borrowed) + 2,
            max_len,
        }
    }

    /// Refuses a frame longer than the buffers.
    fn check_len(&self, service: &str, len: usize) -> Result<(), TransportError> {
        if len > self.max_len {
            return Err(TransportError::FrameTooLarge {
                service: service.to_owned(),
                len,
                max_len: self.max_len,
            });
        }
        Ok(())
    }

    /// Refuses another buffer when `limit` of them exist.
    fn check_room(&self, service: &str) -> Result<(), TransportError> {
        if self.live.load(Ordering::Acquire) >= self.limit {
            return Err(TransportError::OutOfBuffers {
                service: service.to_owned(),
                limit: self.limit,
            });
        }
        Ok(())
    }
}

// ------------------------------------------------------ frames: shared Arc

pub(crate) struct SharedFrame {
    hop: u64,
    pub header: FrameHeader,
    len: usize,
    data: Box<[u8]>,
    _live: Live,
}

impl SharedFrame {
    pub fn pixels(&self) -> &[u8] {
        &self.data[..self.len]
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn pixels_mut(&mut self) -> &mut [u8] {
        &mut self.data[..self.len]
    }
}

pub(crate) struct SharedFramePublisher {
    pub out: Fanout<Arc<SharedFrame>>,
    /// Buffers not loaned out; some may still be held by subscribers.
    pool: Vec<Arc<SharedFrame>>,
    buffers: Buffers,
}

impl SharedFramePublisher {
    pub fn create(
        service: &str,
        opts: &PortOptions,
        max_len: usize,
    ) -> Result<Self, TransportError> {
        let buffers = Buffers::new(opts, max_len);
        Ok(SharedFramePublisher {
            out: Fanout::open(service, opts)?,
            pool: Vec::with_capacity(buffers.limit),
            buffers,
        })
    }

    pub fn max_len(&self) -> usize {
        self.buffers.max_len
    }

    /// A buffer no subscriber holds, of `len` bytes.
    pub fn loan(&mut self, len: usize) -> Result<Arc<SharedFrame>, TransportError> {
        self.buffers.check_len(self.out.service(), len)?;
        let mut frame = match self.pool.iter_mut().position(|f| Arc::get_mut(f).is_some()) {
            Some(i) => self.pool.swap_remove(i),
            None => {
                self.buffers.check_room(self.out.service())?;
                // Warm-up (or after a loan was dropped unsent): a new buffer.
                Arc::new(SharedFrame {
                    hop: 0,
                    header: FrameHeader::default(),
                    len,
                    data: vec![0; self.buffers.max_len].into_boxed_slice(),
                    _live: Live::new(&self.buffers.live),
                })
            }
        };
        // Unique: either just created, or found unique in the pool, and
        // nobody can clone an Arc they do not have.
        if let Some(f) = Arc::get_mut(&mut frame) {
            f.len = len;
        }
        Ok(frame)
    }

    pub fn send(
        &mut self,
        mut frame: Arc<SharedFrame>,
        header: FrameHeader,
    ) -> Result<(), TransportError> {
        let hop = self.out.next_hop();
        match Arc::get_mut(&mut frame) {
            Some(f) => {
                f.hop = hop;
                f.header = header;
            }
            // Only a loan of another publisher can be shared already.
            None => {
                return Err(TransportError::ForeignLoan {
                    service: self.out.service().to_owned(),
                })
            }
        }
        let result = self.out.deliver(|| Ok(Arc::clone(&frame)));
        if self.pool.len() < self.buffers.limit {
            self.pool.push(frame);
        }
        result
    }
}

// --------------------------------------------------- frames: copied buffers

pub(crate) struct CopiedFrame {
    hop: u64,
    pub header: FrameHeader,
    data: Vec<u8>,
    recycle: Sender<Vec<u8>>,
    _live: Live,
}

impl CopiedFrame {
    pub fn pixels(&self) -> &[u8] {
        &self.data
    }
}

impl Drop for CopiedFrame {
    fn drop(&mut self) {
        // Back to the publisher's free list; dropped if that is full or gone.
        let _ = self.recycle.try_send(mem::take(&mut self.data));
    }
}

/// A loan of the copying publisher: its staging buffer, lent out.
pub(crate) struct Staged {
    pub buf: Vec<u8>,
    pub header: FrameHeader,
    pub len: usize,
}

pub(crate) struct CopyFramePublisher {
    pub out: Fanout<CopiedFrame>,
    service: String,
    /// Where the publisher writes; `None` while loaned.
    staging: Option<Vec<u8>>,
    free_tx: Sender<Vec<u8>>,
    free_rx: Receiver<Vec<u8>>,
    buffers: Buffers,
    copies: u64,
}

impl CopyFramePublisher {
    pub fn create(
        service: &str,
        opts: &PortOptions,
        max_len: usize,
    ) -> Result<Self, TransportError> {
        let buffers = Buffers::new(opts, max_len);
        let (free_tx, free_rx) = bounded(buffers.limit);
        Ok(CopyFramePublisher {
            out: Fanout::open(service, opts)?,
            service: service.to_owned(),
            staging: Some(vec![0; max_len]),
            free_tx,
            free_rx,
            buffers,
            copies: 0,
        })
    }

    pub fn copies(&self) -> u64 {
        self.copies
    }

    pub fn max_len(&self) -> usize {
        self.buffers.max_len
    }

    pub fn loan(&mut self, header: FrameHeader, len: usize) -> Result<Staged, TransportError> {
        self.buffers.check_len(self.out.service(), len)?;
        // After a loan that was dropped unsent the staging buffer is gone.
        let buf = self
            .staging
            .take()
            .unwrap_or_else(|| vec![0; self.buffers.max_len]);
        Ok(Staged { buf, header, len })
    }

    pub fn send(&mut self, staged: Staged) -> Result<(), TransportError> {
        if staged.buf.len() != self.buffers.max_len {
            return Err(TransportError::ForeignLoan {
                service: self.out.service().to_owned(),
            });
        }
        let hop = self.out.next_hop();
        let pixels = &staged.buf[..staged.len];
        let (free_rx, free_tx, buffers) = (&self.free_rx, &self.free_tx, &self.buffers);
        let copies = &mut self.copies;
        let service = &self.service;
        let result = self.out.deliver(|| {
            let mut data = match free_rx.try_recv() {
                Ok(v) => v,
                Err(_) => {
                    buffers.check_room(service)?;
                    Vec::with_capacity(buffers.max_len)
                }
            };
            data.clear();
            data.extend_from_slice(pixels);
            *copies += 1;
            Ok(CopiedFrame {
                hop,
                header: staged.header,
                data,
                recycle: free_tx.clone(),
                _live: Live::new(&buffers.live),
            })
        });
        self.staging = Some(staged.buf);
        result
    }
}
