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

impl<M: Send + 'static> TopicPort<M> {
    fn open(
        service: &str,
        label: &'static str,
        opts: &PortOptions,
    ) -> Result<Self, TransportError> {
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

/// The sending end: a cached copy of the subscriber list and the fan-out.
pub(crate) struct Fanout<M: Send + 'static> {
    port: TopicPort<M>,
    cache: Vec<SubEnd<M>>,
    seen: u64,
}

impl<M: Send + 'static> Fanout<M> {
    fn open(
        service: &str,
        label: &'static str,
        opts: &PortOptions,
    ) -> Result<Self, TransportError> {
        let port = TopicPort::open(service, label, opts)?;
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
            port,
        })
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

impl<M: Send + 'static> Fanout<M> {
    fn wait_for_subscribers(&self, n: usize, timeout: Duration) -> bool {
        poll_until(timeout, || lock(&self.port.topic.state).subs.len() >= n)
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

impl<M: Send + 'static> Inlet<M> {
    fn open(
        service: &str,
        label: &'static str,
        opts: &PortOptions,
    ) -> Result<Self, TransportError> {
        let port = TopicPort::open(service, label, opts)?;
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

// ---------------------------------------------------------------- messages

pub(crate) struct MsgPublisher<T: Message> {
    out: Fanout<(u64, T)>,
    hop: u64,
}

impl<T: Message> MsgPublisher<T> {
    pub fn create(service: &str, opts: &PortOptions) -> Result<Self, TransportError> {
        Ok(MsgPublisher {
            out: Fanout::open(service, T::TYPE.name(), opts)?,
            hop: 0,
        })
    }

    pub fn service(&self) -> &str {
        self.out.port.service()
    }

    pub fn sent(&self) -> u64 {
        self.hop
    }

    pub fn wait_for_subscribers(&self, n: usize, timeout: Duration) -> bool {
        self.out.wait_for_subscribers(n, timeout)
    }

    pub fn send(&mut self, msg: T) -> Result<(), TransportError> {
        self.hop += 1;
        let hop = self.hop;
        self.out.deliver(|| Ok((hop, msg)))
    }
}

pub(crate) struct MsgSubscriber<T: Message> {
    pub inlet: Inlet<(u64, T)>,
}

impl<T: Message> MsgSubscriber<T> {
    pub fn create(service: &str, opts: &PortOptions) -> Result<Self, TransportError> {
        Ok(MsgSubscriber {
            inlet: Inlet::open(service, T::TYPE.name(), opts)?,
        })
    }

    fn take(&mut self, item: Option<(u64, T)>) -> Option<T> {
        let (hop, msg) = item?;
        self.inlet.seq.observe(hop);
        Some(msg)
    }

    pub fn try_recv(&mut self) -> Option<T> {
        let item = self.inlet.try_recv();
        self.take(item)
    }

    pub fn recv_timeout(&mut self, timeout: Duration) -> Option<T> {
        let item = self.inlet.recv_timeout(timeout);
        self.take(item)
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

/// Buffers a frame publisher may have in existence: every subscriber's queue
/// and borrowed samples, plus one being written and one spare.
fn buffer_limit(opts: &PortOptions) -> usize {
    opts.max_subscribers * (opts.policy.depth() + opts.max_borrowed) + 2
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
    out: Fanout<Arc<SharedFrame>>,
    /// Buffers not loaned out; some may still be held by subscribers.
    pool: Vec<Arc<SharedFrame>>,
    live: Arc<AtomicUsize>,
    limit: usize,
    max_len: usize,
    hop: u64,
}

impl SharedFramePublisher {
    pub fn create(
        service: &str,
        opts: &PortOptions,
        max_len: usize,
    ) -> Result<Self, TransportError> {
        let limit = buffer_limit(opts);
        Ok(SharedFramePublisher {
            out: Fanout::open(service, SHARED_FRAME, opts)?,
            pool: Vec::with_capacity(limit),
            live: Arc::new(AtomicUsize::new(0)),
            limit,
            max_len,
            hop: 0,
        })
    }

    pub fn service(&self) -> &str {
        self.out.port.service()
    }

    pub fn sent(&self) -> u64 {
        self.hop
    }

    pub fn wait_for_subscribers(&self, n: usize, timeout: Duration) -> bool {
        self.out.wait_for_subscribers(n, timeout)
    }

    pub fn max_len(&self) -> usize {
        self.max_len
    }

    /// A buffer no subscriber holds, of `len` bytes.
    pub fn loan(&mut self, len: usize) -> Result<Arc<SharedFrame>, TransportError> {
        if len > self.max_len {
            return Err(TransportError::FrameTooLarge {
                service: self.service().to_owned(),
                len,
                max_len: self.max_len,
            });
        }
        let mut frame = match self.pool.iter_mut().position(|f| Arc::get_mut(f).is_some()) {
            Some(i) => self.pool.swap_remove(i),
            None => {
                if self.live.load(Ordering::Acquire) >= self.limit {
                    return Err(TransportError::OutOfBuffers {
                        service: self.service().to_owned(),
                        limit: self.limit,
                    });
                }
                // Warm-up (or after a loan was dropped unsent): a new buffer.
                Arc::new(SharedFrame {
                    hop: 0,
                    header: FrameHeader::default(),
                    len,
                    data: vec![0; self.max_len].into_boxed_slice(),
                    _live: Live::new(&self.live),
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
        self.hop += 1;
        match Arc::get_mut(&mut frame) {
            Some(f) => {
                f.hop = self.hop;
                f.header = header;
            }
            // Only a loan of another publisher can be shared already.
            None => {
                return Err(TransportError::ForeignLoan {
                    service: self.service().to_owned(),
                })
            }
        }
        let result = self.out.deliver(|| Ok(Arc::clone(&frame)));
        if self.pool.len() < self.limit {
            self.pool.push(frame);
        }
        result
    }
}

pub(crate) struct SharedFrameSubscriber {
    pub inlet: Inlet<Arc<SharedFrame>>,
}

impl SharedFrameSubscriber {
    pub fn create(service: &str, opts: &PortOptions) -> Result<Self, TransportError> {
        Ok(SharedFrameSubscriber {
            inlet: Inlet::open(service, SHARED_FRAME, opts)?,
        })
    }

    fn take(&mut self, item: Option<Arc<SharedFrame>>) -> Option<Arc<SharedFrame>> {
        let frame = item?;
        self.inlet.seq.observe(frame.hop);
        Some(frame)
    }

    pub fn try_recv(&mut self) -> Option<Arc<SharedFrame>> {
        let item = self.inlet.try_recv();
        self.take(item)
    }

    pub fn recv_timeout(&mut self, timeout: Duration) -> Option<Arc<SharedFrame>> {
        let item = self.inlet.recv_timeout(timeout);
        self.take(item)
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
    out: Fanout<CopiedFrame>,
    service: String,
    /// Where the publisher writes; `None` while loaned.
    staging: Option<Vec<u8>>,
    free_tx: Sender<Vec<u8>>,
    free_rx: Receiver<Vec<u8>>,
    live: Arc<AtomicUsize>,
    limit: usize,
    max_len: usize,
    hop: u64,
    copies: u64,
}

impl CopyFramePublisher {
    pub fn create(
        service: &str,
        opts: &PortOptions,
        max_len: usize,
    ) -> Result<Self, TransportError> {
        let limit = buffer_limit(opts);
        let (free_tx, free_rx) = bounded(limit);
        Ok(CopyFramePublisher {
            out: Fanout::open(service, COPIED_FRAME, opts)?,
            service: service.to_owned(),
            staging: Some(vec![0; max_len]),
            free_tx,
            free_rx,
            live: Arc::new(AtomicUsize::new(0)),
            limit,
            max_len,
            hop: 0,
            copies: 0,
        })
    }

    pub fn service(&self) -> &str {
        self.out.port.service()
    }

    pub fn sent(&self) -> u64 {
        self.hop
    }

    pub fn wait_for_subscribers(&self, n: usize, timeout: Duration) -> bool {
        self.out.wait_for_subscribers(n, timeout)
    }

    pub fn copies(&self) -> u64 {
        self.copies
    }

    pub fn max_len(&self) -> usize {
        self.max_len
    }

    pub fn loan(&mut self, header: FrameHeader, len: usize) -> Result<Staged, TransportError> {
        if len > self.max_len {
            return Err(TransportError::FrameTooLarge {
                service: self.service().to_owned(),
                len,
                max_len: self.max_len,
            });
        }
        // After a loan that was dropped unsent the staging buffer is gone.
        let buf = self.staging.take().unwrap_or_else(|| vec![0; self.max_len]);
        Ok(Staged { buf, header, len })
    }

    pub fn send(&mut self, staged: Staged) -> Result<(), TransportError> {
        if staged.buf.len() != self.max_len {
            return Err(TransportError::ForeignLoan {
                service: self.service().to_owned(),
            });
        }
        self.hop += 1;
        let hop = self.hop;
        let pixels = &staged.buf[..staged.len];
        let (free_rx, free_tx, live, limit, max_len) = (
            &self.free_rx,
            &self.free_tx,
            &self.live,
            self.limit,
            self.max_len,
        );
        let copies = &mut self.copies;
        let service = &self.service;
        let result = self.out.deliver(|| {
            let mut data = match free_rx.try_recv() {
                Ok(v) => v,
                Err(_) if live.load(Ordering::Acquire) >= limit => {
                    return Err(TransportError::OutOfBuffers {
                        service: service.clone(),
                        limit,
                    })
                }
                Err(_) => Vec::with_capacity(max_len),
            };
            data.clear();
            data.extend_from_slice(pixels);
            *copies += 1;
            Ok(CopiedFrame {
                hop,
                header: staged.header,
                data,
                recycle: free_tx.clone(),
                _live: Live::new(live),
            })
        });
        self.staging = Some(staged.buf);
        result
    }
}

pub(crate) struct CopyFrameSubscriber {
    pub inlet: Inlet<CopiedFrame>,
}

impl CopyFrameSubscriber {
    pub fn create(service: &str, opts: &PortOptions) -> Result<Self, TransportError> {
        Ok(CopyFrameSubscriber {
            inlet: Inlet::open(service, COPIED_FRAME, opts)?,
        })
    }

    fn take(&mut self, item: Option<CopiedFrame>) -> Option<CopiedFrame> {
        let frame = item?;
        self.inlet.seq.observe(frame.hop);
        Some(frame)
    }

    pub fn try_recv(&mut self) -> Option<CopiedFrame> {
        let item = self.inlet.try_recv();
        self.take(item)
    }

    pub fn recv_timeout(&mut self, timeout: Duration) -> Option<CopiedFrame> {
        let item = self.inlet.recv_timeout(timeout);
        self.take(item)
    }
}
