//! Running a pipeline: every node in its own thread of this process, or in
//! its own child process under a supervisor ([`super::supervisor`]).
//!
//! A node is one loop: wait for an input message (blocking, with a timeout
//! so a stop request is seen), hand it to its stage wrapper
//! ([`super::nodes`]), publish what comes out. Sources publish frames
//! written straight into a loaned transport buffer — shared memory with
//! iceoryx2 — so a frame is never copied between stages. The end of a
//! stream travels as a message whose `seq` is [`END_SEQ`]; each node
//! forwards it and exits, so a finite source drains the whole pipeline.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use opencv::core::Mat;
use opencv::prelude::*;

use super::config::{Input, Mode, Node, Outlet, Pipeline, Queue, TransportKind};
use super::nodes::{DetectNode, IkNode, MapNode, NodeError, OutlierNode, SplineNode};
use super::sinks::{BatchPlanSink, CommandSink, SinkError};
use super::stages::{StageConfig, StageKind};
use crate::affinity::{self, CoreList};
use crate::live::{self, LiveError, SourceSpec};
use crate::msg::{
    AckMsg, ArmPointMsg, CommandMsg, DetectionMsg, FrameHeader, Message, MessageType, PathPointMsg,
    RecordStatusMsg,
};
use crate::replay::Summary;
use crate::source::Trim;
use crate::transport::{
    self, Context, FramePublisher, PortOptions, Publisher, Transport, TransportError,
};

/// `seq` of the message that ends a stream.
pub const END_SEQ: u64 = u64::MAX;

/// How long a node waits for input before looking at the stop flag.
const POLL: Duration = Duration::from_millis(50);

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("node {node:?}: {source}")]
    Node { node: String, source: NodeError },
    #[error("node {node:?}: {source}")]
    Source { node: String, source: LiveError },
    #[error("node {node:?}: {source}")]
    Sink { node: String, source: SinkError },
    #[error("node {node:?}: {source}")]
    Transport {
        node: String,
        source: TransportError,
    },
    #[error("node {node:?}: {reason}")]
    Other { node: String, reason: String },
    #[error("node {0:?} panicked")]
    Panic(String),
    #[error("node {0:?} stopped before the end of its input")]
    Stopped(String),
    #[error("pipeline has no node {0:?}")]
    NoSuchNode(String),
}

/// What one node did.
#[derive(Clone, Debug)]
pub struct NodeReport {
    pub id: String,
    pub kind: StageKind,
    /// Messages taken in (frames produced, for a source).
    pub received: u64,
    /// Messages published (or consumed, for a sink).
    pub sent: u64,
    /// Input messages lost on latest-only queues (counted from seq gaps).
    pub dropped: u64,
    /// Of those, the ones lost before the warm-up ended.
    pub dropped_in_warmup: u64,
    /// Service time per message, µs (after the warm-up): the stage's work
    /// on it, from receiving it to its result, before publishing (a source:
    /// making the frame, without waiting for it to be due).
    pub service_us: Histogram<u64>,
    /// A source: what it is, as the device granted it (a camera's format).
    pub note: Option<String>,
    /// A source whose stream broke off (an unplugged camera): why. The frames
    /// before it went through the pipeline; the run fails once they are written.
    pub failure: Option<String>,
}

impl NodeReport {
    pub(crate) fn new(node: &Node) -> Self {
        Self {
            id: node.id.clone(),
            kind: node.kind,
            received: 0,
            sent: 0,
            dropped: 0,
            dropped_in_warmup: 0,
            service_us: histogram(),
            note: None,
            failure: None,
        }
    }

    /// Called after receiving the message of frame `seq`: remembers the
    /// drops noticed during the warm-up (frames `0..warmup`).
    fn note_warmup_drops(&mut self, warmup: u64, seq: u64, dropped: u64) {
        if seq < warmup {
            self.dropped_in_warmup = dropped;
        }
    }

    /// Records the service time of the message of frame `seq`, unless that
    /// frame is part of the warm-up (frames `0..warmup` of the source: the
    /// same frames for every stage, whatever was dropped before it).
    pub(crate) fn served(&mut self, warmup: u64, seq: u64, us: u64) {
        if seq >= warmup {
            let _ = self.service_us.record(us.max(1));
        }
    }
}

pub fn histogram() -> Histogram<u64> {
    // 1 µs .. 60 s at 3 significant digits: always constructible.
    Histogram::new_with_bounds(1, 60_000_000, 3)
        .unwrap_or_else(|_| Histogram::new(3).expect("valid precision"))
}

/// What a sink produced.
#[derive(Debug)]
pub enum SinkOutcome {
    /// The batch plan (replay): the summary of stages 3–7.
    Batch(Box<Summary>),
    /// The live command sink: latency statistics and the trajectory path.
    Live {
        stats: Box<super::sinks::LiveStats>,
        lag_frames: u32,
        trajectory: Option<std::path::PathBuf>,
    },
    /// The recording sink: the video written.
    Record(Box<crate::record::Recorded>),
}

/// How a batch run gets on, as its sink reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Progress {
    /// The sink has received this many messages (frames detected).
    Received(u64),
    /// Every frame is in: the batch stages and the figures run.
    Planning,
    /// The overlay video: `done` of `total` frames rendered.
    Rendering { done: u64, total: u64 },
}

/// A progress observer ([`RunOptions::progress`]).
pub type ProgressFn = Arc<dyn Fn(Progress) + Send + Sync>;

/// What a live run is doing now, updated by its nodes (threads mode) and
/// read by whoever draws a status line. Relaxed atomics: a status line may
/// mix values of neighbouring frames.
#[derive(Debug, Default)]
pub struct LiveStatus {
    /// Frames the source has published.
    pub frames_in: AtomicU64,
    /// Commands the sink has handled.
    pub commands_out: AtomicU64,
    /// Frames on which the detector found a hand.
    pub found: AtomicU64,
    /// Whether the hand was found in the latest frame detected.
    pub hand: AtomicBool,
    /// Its confidence, in thousandths.
    pub confidence_milli: AtomicU64,
    /// The latest command's joint angles, in hundredths of a degree.
    pub theta_centideg: [std::sync::atomic::AtomicI64; 2],
    /// The latest command's end-to-end latency, µs.
    pub latency_us: AtomicU64,
    /// Frames lost on latest-only queues so far.
    pub dropped: AtomicU64,
    /// What the run is doing before its frames flow (processes mode
    /// starting its nodes); `None` once they do.
    pub phase: std::sync::Mutex<Option<String>>,
}

impl LiveStatus {
    /// Says what the run is doing now (`None`: running).
    pub fn set_phase(&self, phase: Option<String>) {
        if let Ok(mut p) = self.phase.lock() {
            *p = phase;
        }
    }

    pub fn phase(&self) -> Option<String> {
        self.phase.lock().ok().and_then(|p| p.clone())
    }
}

/// Options for one run.
#[derive(Clone)]
pub struct RunOptions {
    /// Names this run's services, so concurrent runs never meet. All runs
    /// share one iceoryx2 domain, so a new run can clean up what a crashed
    /// earlier one left behind.
    pub run_id: String,
    /// Source frames (by `seq`) left out of service times and latency (warm-up).
    pub warmup: u64,
    /// Cores to pin the nodes to ([`CoreList::core_for`] the node's index); empty = no pinning.
    pub cores: CoreList,
    /// Force this transport in threads mode (the copying baseline); `None`: the pipeline's.
    pub transport: Option<Transport>,
    pub stop: Arc<AtomicBool>,
    /// Told how a batch sink gets on (for a progress bar).
    pub progress: Option<ProgressFn>,
    /// Updated by the nodes of a live run as it goes (for a status line).
    pub status: Option<Arc<LiveStatus>>,
    /// How often this node's process was restarted before (processes mode).
    pub restart: u32,
}

impl std::fmt::Debug for RunOptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunOptions")
            .field("run_id", &self.run_id)
            .field("warmup", &self.warmup)
            .field("cores", &self.cores)
            .field("transport", &self.transport)
            .finish_non_exhaustive()
    }
}

impl RunOptions {
    pub fn new(run_id: &str) -> Self {
        Self {
            run_id: run_id.to_string(),
            warmup: 0,
            cores: CoreList::default(),
            transport: None,
            stop: Arc::new(AtomicBool::new(false)),
            progress: None,
            status: None,
            restart: 0,
        }
    }

    /// Whether the run was asked to stop: its flag, or Ctrl-C / SIGTERM
    /// ([`crate::signals`]).
    pub fn stopped(&self) -> bool {
        self.stop.load(Ordering::Acquire) || crate::signals::requested()
    }

    /// The tag a live sink writes on its rows.
    pub fn tag(&self) -> super::sinks::RunTag {
        super::sinks::RunTag {
            run: self.run_id.clone(),
            restart: self.restart,
        }
    }
}

/// The transport of a node: iceoryx2 shared memory between processes,
/// and the pipeline's choice within one process.
pub fn transport_for(p: &Pipeline) -> Transport {
    match (p.mode, p.transport) {
        (Mode::Processes, _) => Transport::Ipc,
        (Mode::Threads, TransportKind::Iceoryx2) => Transport::Local,
        (Mode::Threads, TransportKind::Crossbeam) => Transport::Crossbeam,
    }
}

/// The service of one outlet of `node`'s output. Services are named after
/// the run's domain too: two runs in one process (tests, a library user)
/// must not meet on the same services. The first outlet has the plain
/// name; a second queue policy on the same output gets a service of its own.
fn service(p: &Pipeline, run_id: &str, node: &str, outlet: &Outlet) -> String {
    let output = p.node(node).map(|n| n.kind.output_name()).unwrap_or("out");
    let output = match (outlet.index, outlet.queue) {
        (0, _) => output.to_string(),
        (_, Queue::Latest) => format!("{output}-latest"),
        (_, Queue::Fifo) => format!("{output}-fifo"),
    };
    let run = format!("{}-{}", p.name, run_id);
    transport::service_name(&run, node, &output)
        .unwrap_or_else(|_| format!("mimic/{run}/{node}.{output}"))
}

/// Frames and messages in flight per fifo connection: enough to ride out a
/// slow frame, small enough that a stalled reader blocks its writer soon.
const FIFO_DEPTH: usize = 16;

/// Frames in flight per fifo frame connection: each one is a whole frame of
/// shared memory per subscriber, so fewer than for small messages.
const FRAME_FIFO_DEPTH: usize = 4;

/// The port settings of an outlet, the same on both ends.
fn outlet_options(o: &Outlet, ty: MessageType) -> PortOptions {
    let base = match (o.queue, ty) {
        (Queue::Latest, _) => PortOptions::latest(),
        // A fifo writer waits for ever: in a batch job, a slow reader is normal.
        (Queue::Fifo, MessageType::Frame) => {
            PortOptions::fifo(FRAME_FIFO_DEPTH).with_fifo_timeout(None)
        }
        (Queue::Fifo, _) => PortOptions::fifo(FIFO_DEPTH).with_fifo_timeout(None),
    };
    base.with_max_subscribers(o.readers.max(base.max_subscribers))
}

/// The service and port settings a connection reads from.
fn input_port(p: &Pipeline, run_id: &str, input: &Input) -> (String, PortOptions) {
    let o = p.outlet_of(input);
    (
        service(p, run_id, &input.node, &o),
        outlet_options(&o, input.ty),
    )
}

/// A node's output: one publisher per outlet, the control path's first
/// (outlets are in the order of their readers, and a view comes last).
struct Fanout<T: Message> {
    pubs: Vec<Publisher<T>>,
}

impl<T: Message> Fanout<T> {
    fn open(ctx: &Context, p: &Pipeline, run_id: &str, node: &str) -> Result<Self, TransportError> {
        let pubs = p
            .outlets(node)
            .iter()
            .map(|o| ctx.publisher::<T>(&service(p, run_id, node, o), &outlet_options(o, T::TYPE)))
            .collect::<Result<_, _>>()?;
        Ok(Self { pubs })
    }

    fn send(&mut self, m: T) -> Result<(), TransportError> {
        for p in &mut self.pubs {
            p.send(m)?;
        }
        Ok(())
    }
}

/// A source's frame output: the first outlet's frames are written in place
/// (zero-copy); a second queue policy on the same output costs one copy per
/// frame into its own service.
struct FrameFanout {
    first: FramePublisher,
    more: Vec<FramePublisher>,
    any_latest: bool,
}

impl FrameFanout {
    fn open(
        ctx: &Context,
        p: &Pipeline,
        run_id: &str,
        node: &str,
        len: usize,
    ) -> Result<Self, TransportError> {
        let outlets = p.outlets(node);
        let mut pubs = outlets
            .iter()
            .map(|o| {
                ctx.frame_publisher(
                    &service(p, run_id, node, o),
                    &outlet_options(o, MessageType::Frame),
                    len,
                )
            })
            .collect::<Result<Vec<_>, _>>()?;
        let first = pubs.remove(0);
        Ok(Self {
            first,
            more: pubs,
            any_latest: outlets.iter().any(|o| o.queue == Queue::Latest),
        })
    }

    fn send(&mut self, mut loan: transport::FrameLoan) -> Result<(), TransportError> {
        let header = *loan.header();
        for extra in &mut self.more {
            extra.send_copy(header, loan.pixels_mut())?;
        }
        self.first.send(loan)
    }

    fn send_end(&mut self) -> Result<(), TransportError> {
        let end = FrameHeader {
            seq: END_SEQ,
            ..FrameHeader::default()
        };
        for p in std::iter::once(&mut self.first).chain(self.more.iter_mut()) {
            let loan = p.loan(end, 0)?;
            p.send(loan)?;
        }
        Ok(())
    }
}

/// The result of running one node.
pub struct NodeOutcome {
    pub report: NodeReport,
    pub sink: Option<SinkOutcome>,
}

/// Runs every node of `p` as a thread of this process and waits for the end.
pub fn run_threads(
    p: &Pipeline,
    opts: &RunOptions,
) -> Result<(Vec<NodeReport>, Option<SinkOutcome>), RunError> {
    let transport = opts.transport.unwrap_or_else(|| transport_for(p));
    let failed = AtomicBool::new(false);
    let failed = &failed;
    let results = std::thread::scope(|s| {
        // Sinks first, sources last: every subscriber exists before data flows.
        let handles: Vec<_> = p
            .nodes
            .iter()
            .rev()
            .map(|n| {
                // A node that failed while starting (a view's port in use)
                // stops the run before anything upstream starts. (A stop
                // asked for, Ctrl-C, starts them all the same: they end at
                // once, cleanly.)
                if failed.load(Ordering::Acquire) {
                    return (n.id.clone(), Err(RunError::Stopped(n.id.clone())));
                }
                let ready = Arc::new(AtomicBool::new(false));
                let r2 = ready.clone();
                let h = std::thread::Builder::new()
                    .name(n.id.clone())
                    .spawn_scoped(s, move || {
                        let r = run_node(p, n, transport, opts, Some(&r2));
                        if r.is_err() {
                            // One failed node stops the others instead of leaving them waiting.
                            failed.store(true, Ordering::Release);
                            opts.stop.store(true, Ordering::Release);
                        }
                        r
                    })
                    .map_err(|e| RunError::Other {
                        node: n.id.clone(),
                        reason: format!("cannot start thread: {e}"),
                    });
                // Wait until the node has created its ports before starting the next one upstream.
                let t0 = Instant::now();
                while !ready.load(Ordering::Acquire) && t0.elapsed() < Duration::from_secs(10) {
                    if h.as_ref().map(|h| h.is_finished()).unwrap_or(true) {
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(2));
                }
                (n.id.clone(), h)
            })
            .collect();
        handles
            .into_iter()
            .map(|(id, h)| match h {
                Ok(h) => h.join().unwrap_or_else(|_| Err(RunError::Panic(id))),
                Err(e) => Err(e),
            })
            .collect::<Vec<_>>()
    });
    let mut reports = Vec::new();
    let mut sink = None;
    let mut first_err = None;
    for r in results {
        match r {
            Ok(o) => {
                reports.push(o.report);
                if o.sink.is_some() {
                    sink = o.sink;
                }
            }
            Err(e) => {
                opts.stop.store(true, Ordering::Release);
                // A node stopped by another's failure is not the cause.
                let replace = match &first_err {
                    None => true,
                    Some(RunError::Stopped(_)) => !matches!(e, RunError::Stopped(_)),
                    Some(_) => false,
                };
                if replace {
                    first_err = Some(e);
                }
            }
        }
    }
    if let Some(e) = first_err {
        return Err(e);
    }
    reports.reverse();
    Ok((reports, sink))
}

/// Runs one node until its input ends or `opts.stop` is set. `ready` is set
/// once its ports exist.
pub fn run_node(
    p: &Pipeline,
    node: &Node,
    transport: Transport,
    opts: &RunOptions,
    ready: Option<&AtomicBool>,
) -> Result<NodeOutcome, RunError> {
    let tr = |source| RunError::Transport {
        node: node.id.clone(),
        source,
    };
    let ne = |source| RunError::Node {
        node: node.id.clone(),
        source,
    };
    let mut report = NodeReport::new(node);
    if let Some(core) = p
        .nodes
        .iter()
        .position(|n| n.id == node.id)
        .and_then(|i| opts.cores.core_for(i))
    {
        affinity::pin_current_thread(core).map_err(|e| RunError::Other {
            node: node.id.clone(),
            reason: e.to_string(),
        })?;
    }
    let ctx = Context::in_domain(transport, &node.id, transport::DEFAULT_DOMAIN).map_err(tr)?;
    let signal_ready = || {
        if let Some(r) = ready {
            r.store(true, Ordering::Release);
        }
    };
    let stopped = || opts.stopped();
    // The queue policy belongs to the connection, which the reader declares.
    let first_input = node.inputs.first().map(|i| input_port(p, &opts.run_id, i));
    let input_service = first_input.as_ref().map(|i| i.0.as_str()).unwrap_or("");

    // The closures differ in type per stage, so a macro, not a closure, wraps them.
    macro_rules! run_transform {
        ($f:expr) => {{
            transform(p, node, &ctx, opts, ready, &mut report, $f)?;
            Ok(NodeOutcome { report, sink: None })
        }};
    }
    match &node.config {
        StageConfig::Camera(_) | StageConfig::File(_) | StageConfig::Synthetic(_) => {
            let spec = source_spec(&node.config).map_err(|reason| RunError::Other {
                node: node.id.clone(),
                reason,
            })?;
            let mut src = live::open(&spec).map_err(|source| RunError::Source {
                node: node.id.clone(),
                source,
            })?;
            let info = src.info();
            report.note = src.describe();
            let len = (info.width * info.height * 3) as usize;
            let mut publisher =
                FrameFanout::open(&ctx, p, &opts.run_id, &node.id, len).map_err(tr)?;
            signal_ready();
            // Readers are started first and poll every POLL; give each a
            // couple of periods to notice this publisher and connect
            // (iceoryx2 holds a fifo publisher back only for subscribers that
            // have connected), so the first frames are not lost. Crossbeam
            // connects at creation and needs no such pause.
            if matches!(transport, Transport::Ipc | Transport::Local) {
                std::thread::sleep(2 * POLL);
            }
            let mut seq = 0u64;
            // A camera runs until stopped, or for `seconds` when set.
            let limit = match &node.config {
                StageConfig::Camera(c) if c.seconds > 0.0 => {
                    Some(Duration::from_secs_f64(c.seconds))
                }
                _ => None,
            };
            let started = Instant::now();
            while !stopped() && limit.is_none_or(|l| started.elapsed() < l) {
                let mut loan = publisher
                    .first
                    .loan(FrameHeader::default(), len)
                    .map_err(tr)?;
                // Decode/render straight into the loaned buffer: the frame is
                // written once and never copied between stages.
                let captured = {
                    let pixels = loan.pixels_mut();
                    // SAFETY: `pixels` is a live, exclusively borrowed buffer of
                    // `width * height * 3` bytes for the duration of this block, and
                    // `m` does not outlive it. OpenCV writes into it in place because
                    // size and type match (it would reallocate, not overflow, otherwise).
                    let mut m = unsafe {
                        Mat::new_rows_cols_with_data_unsafe(
                            info.height,
                            info.width,
                            opencv::core::CV_8UC3,
                            pixels.as_mut_ptr() as *mut std::ffi::c_void,
                            (info.width * 3) as usize,
                        )
                    }
                    .map_err(|e| RunError::Other {
                        node: node.id.clone(),
                        reason: e.message,
                    })?;
                    let ptr = m.data();
                    let source_error = |source| RunError::Source {
                        node: node.id.clone(),
                        source,
                    };
                    let c = match src.next(&mut m) {
                        Ok(c) => c,
                        // The stream ends here; what came before is finished downstream.
                        Err(e) if seq > 0 => {
                            report.failure = Some(source_error(e).to_string());
                            None
                        }
                        Err(e) => return Err(source_error(e)),
                    };
                    if c.is_some()
                        && (m.data() != ptr || m.cols() != info.width || m.rows() != info.height)
                    {
                        return Err(RunError::Other {
                            node: node.id.clone(),
                            reason: format!(
                                "the source changed frame size to {}x{}",
                                m.cols(),
                                m.rows()
                            ),
                        });
                    }
                    c
                };
                let Some(c) = captured else { break };
                *loan.header_mut() = c.header(seq, &info);
                publisher.send(loan).map_err(tr)?;
                seq += 1;
                report.received += 1;
                report.sent += 1;
                if let Some(st) = &opts.status {
                    st.frames_in.fetch_add(1, Ordering::Relaxed);
                }
                // Making the frame; not the wait for it to be due.
                report.served(opts.warmup, seq - 1, c.work_ns / 1000);
            }
            // On a latest-only connection the end marker would replace a last
            // frame not yet taken; it comes when the next frame would have.
            if publisher.any_latest && !stopped() && info.fps > 0.0 {
                std::thread::sleep(Duration::from_secs_f64(1.0 / info.fps.max(1.0)));
            }
            publisher.send_end().map_err(tr)?;
            Ok(NodeOutcome { report, sink: None })
        }
        StageConfig::Detect(cfg) => {
            let mut stage = DetectNode::new(cfg).map_err(ne)?;
            let in_opts = first_input.as_ref().map(|i| i.1).unwrap_or_default();
            let mut sub = ctx.frame_subscriber(input_service, &in_opts).map_err(tr)?;
            let mut publisher =
                Fanout::<DetectionMsg>::open(&ctx, p, &opts.run_id, &node.id).map_err(tr)?;
            signal_ready();
            loop {
                let Some(frame) = sub.recv_timeout(POLL).map_err(tr)? else {
                    if stopped() {
                        break;
                    }
                    continue;
                };
                let h = *frame.header();
                if h.seq == END_SEQ {
                    publisher.send(end_of::<DetectionMsg>()).map_err(tr)?;
                    break;
                }
                report.received += 1;
                report.note_warmup_drops(opts.warmup, h.seq, sub.dropped());
                let t0 = Instant::now();
                let d = stage.process(&h, frame.pixels()).map_err(ne)?;
                let us = t0.elapsed().as_micros() as u64;
                drop(frame);
                if let Some(st) = &opts.status {
                    let found = d.detected != 0;
                    st.hand.store(found, Ordering::Relaxed);
                    if found {
                        st.found.fetch_add(1, Ordering::Relaxed);
                        st.confidence_milli.store(
                            (d.confidence.clamp(0.0, 1.0) * 1000.0) as u64,
                            Ordering::Relaxed,
                        );
                    }
                    st.dropped.store(sub.dropped(), Ordering::Relaxed);
                }
                publisher.send(d).map_err(tr)?;
                report.sent += 1;
                report.served(opts.warmup, h.seq, us);
            }
            report.dropped = sub.dropped();
            Ok(NodeOutcome { report, sink: None })
        }
        // A message → message stage: its wrapper and the loop around it.
        StageConfig::OutlierOnline(cfg) => {
            let mut stage = OutlierNode::new(cfg).map_err(ne)?;
            run_transform!(|m: DetectionMsg| Ok(Some(stage.process(m))))
        }
        StageConfig::SplineOnline(cfg) => {
            let mut stage = SplineNode::new(cfg).map_err(ne)?;
            run_transform!(|m: DetectionMsg| stage.process(m))
        }
        StageConfig::WorkspaceMap(cfg) => {
            let mut stage = MapNode::new(cfg).map_err(ne)?;
            run_transform!(|m: PathPointMsg| stage.process(m).map(Some))
        }
        StageConfig::Ik(cfg) => {
            let mut stage = IkNode::new(cfg).map_err(ne)?;
            run_transform!(|m: ArmPointMsg| -> Result<Option<CommandMsg>, NodeError> {
                Ok(stage.process(m))
            })
        }
        StageConfig::Commands(cfg) => {
            let se = |source| RunError::Sink {
                node: node.id.clone(),
                source,
            };
            let mut sink = CommandSink::new(cfg, opts.warmup, &opts.tag()).map_err(se)?;
            if !cfg.port.is_empty() {
                sink = sink.with_serial(super::serial_link::LiveLink::open(cfg).map_err(se)?);
            }
            let mut lag = 0u32;
            // What the arm acknowledged, for a view (no reader: nothing sent).
            let mut acks = Fanout::<AckMsg>::open(&ctx, p, &opts.run_id, &node.id).map_err(tr)?;
            let mut last_ack = None;
            consume(p, node, &ctx, opts, ready, &mut report, |c: CommandMsg| {
                lag = (c.frame - c.track.point_frame) as u32;
                if let Some(st) = &opts.status {
                    st.commands_out.fetch_add(1, Ordering::Relaxed);
                    for (slot, deg) in st.theta_centideg.iter().zip([c.theta1_deg, c.theta2_deg]) {
                        slot.store((deg * 100.0).round() as i64, Ordering::Relaxed);
                    }
                    let age = crate::clock::monotonic_ns().saturating_sub(c.capture_ns);
                    st.latency_us.store(age / 1000, Ordering::Relaxed);
                }
                sink.push(&c).map_err(se)?;
                if let Some(a) = sink.acknowledged().filter(|a| Some(*a) != last_ack) {
                    last_ack = Some(a);
                    acks.send(AckMsg {
                        seq: c.seq,
                        capture_ns: c.capture_ns,
                        frame: c.frame,
                        pulse_us: a.0,
                        acked: a.1,
                        refused: a.2,
                    })
                    .map_err(|source| RunError::Transport {
                        node: node.id.clone(),
                        source,
                    })?;
                }
                Ok(())
            })?;
            acks.send(end_of::<AckMsg>()).map_err(tr)?;
            let mut stats = sink.stats.clone();
            stats.finish();
            let trajectory = sink.finish().map_err(se)?;
            Ok(NodeOutcome {
                report,
                sink: Some(SinkOutcome::Live {
                    stats: Box::new(stats),
                    lag_frames: lag,
                    trajectory,
                }),
            })
        }
        StageConfig::View(cfg) => {
            run_view(p, node, &ctx, cfg, opts, ready, &mut report)?;
            Ok(NodeOutcome { report, sink: None })
        }
        StageConfig::Record(cfg) => {
            let r = run_record(p, node, &ctx, cfg, opts, ready, &mut report)?;
            Ok(NodeOutcome {
                report,
                sink: Some(SinkOutcome::Record(Box::new(r))),
            })
        }
        StageConfig::BatchPlan(cfg) => {
            let se = |source| RunError::Sink {
                node: node.id.clone(),
                source,
            };
            let mut sink = BatchPlanSink::new(cfg).map_err(se)?;
            let progress = opts.progress.clone();
            let mut received = 0u64;
            let complete = consume(
                p,
                node,
                &ctx,
                opts,
                ready,
                &mut report,
                |m: DetectionMsg| {
                    sink.push(&m);
                    received += 1;
                    if let Some(p) = &progress {
                        p(Progress::Received(received));
                    }
                    Ok(())
                },
            )?;
            // A source stopped by Ctrl-C ends its stream early too.
            if !complete || opts.stopped() {
                // Never write a plan of half a clip.
                return Err(RunError::Stopped(node.id.clone()));
            }
            let trim = p
                .nodes
                .iter()
                .find_map(|n| match &n.config {
                    StageConfig::File(f) => Some(Trim {
                        from_s: f.from_s,
                        to_s: f.to_s,
                    }),
                    _ => None,
                })
                .unwrap_or_default();
            let summary = sink
                .finish(trim, opts.progress.as_ref(), &|| opts.stopped())
                .map_err(|e| match e {
                    SinkError::Stopped => RunError::Stopped(node.id.clone()),
                    e => se(e),
                })?;
            Ok(NodeOutcome {
                report,
                sink: Some(SinkOutcome::Batch(Box::new(summary))),
            })
        }
    }
}

fn end_of<T: Message + SeqMut>() -> T {
    let mut m = T::default();
    m.set_end();
    m
}

/// Messages that can mark the end of a stream.
pub trait SeqMut {
    fn set_end(&mut self);
    fn is_end(&self) -> bool;
}

macro_rules! seq_mut {
    ($($t:ty),*) => {$(
        impl SeqMut for $t {
            fn set_end(&mut self) { self.seq = END_SEQ; }
            fn is_end(&self) -> bool { self.seq == END_SEQ }
        }
    )*};
}
seq_mut!(
    DetectionMsg,
    PathPointMsg,
    ArmPointMsg,
    CommandMsg,
    RecordStatusMsg,
    AckMsg
);

/// The loop of a message → message stage.
fn transform<I, O, F>(
    p: &Pipeline,
    node: &Node,
    ctx: &Context,
    opts: &RunOptions,
    ready: Option<&AtomicBool>,
    report: &mut NodeReport,
    mut f: F,
) -> Result<(), RunError>
where
    I: Message + SeqMut,
    O: Message + SeqMut,
    F: FnMut(I) -> Result<Option<O>, NodeError>,
{
    let tr = |source| RunError::Transport {
        node: node.id.clone(),
        source,
    };
    let input = node.input_of(I::TYPE).ok_or_else(|| RunError::Other {
        node: node.id.clone(),
        reason: format!("no {} input", I::TYPE),
    })?;
    let (service, in_opts) = input_port(p, &opts.run_id, input);
    let mut sub = ctx.subscriber::<I>(&service, &in_opts).map_err(tr)?;
    let mut publisher = Fanout::<O>::open(ctx, p, &opts.run_id, &node.id).map_err(tr)?;
    if let Some(r) = ready {
        r.store(true, Ordering::Release);
    }
    loop {
        let Some(m) = sub.recv_timeout(POLL).map_err(tr)? else {
            if opts.stopped() {
                break;
            }
            continue;
        };
        if m.is_end() {
            publisher.send(end_of::<O>()).map_err(tr)?;
            break;
        }
        report.received += 1;
        let seq = m.seq();
        report.note_warmup_drops(opts.warmup, seq, sub.dropped());
        let t0 = Instant::now();
        let out = f(m).map_err(|source| RunError::Node {
            node: node.id.clone(),
            source,
        })?;
        let us = t0.elapsed().as_micros() as u64;
        if let Some(o) = out {
            publisher.send(o).map_err(tr)?;
            report.sent += 1;
        }
        report.served(opts.warmup, seq, us);
    }
    report.dropped = sub.dropped();
    Ok(())
}

/// The loop of a sink.
fn consume<I, F>(
    p: &Pipeline,
    node: &Node,
    ctx: &Context,
    opts: &RunOptions,
    ready: Option<&AtomicBool>,
    report: &mut NodeReport,
    mut f: F,
) -> Result<bool, RunError>
where
    I: Message + SeqMut,
    F: FnMut(I) -> Result<(), RunError>,
{
    let tr = |source| RunError::Transport {
        node: node.id.clone(),
        source,
    };
    let input = node.input_of(I::TYPE).ok_or_else(|| RunError::Other {
        node: node.id.clone(),
        reason: format!("no {} input", I::TYPE),
    })?;
    let (service, in_opts) = input_port(p, &opts.run_id, input);
    let mut sub = ctx.subscriber::<I>(&service, &in_opts).map_err(tr)?;
    if let Some(r) = ready {
        r.store(true, Ordering::Release);
    }
    loop {
        let Some(m) = sub.recv_timeout(POLL).map_err(tr)? else {
            if opts.stopped() {
                break;
            }
            continue;
        };
        if m.is_end() {
            report.dropped = sub.dropped();
            return Ok(true);
        }
        report.received += 1;
        let seq = m.seq();
        report.note_warmup_drops(opts.warmup, seq, sub.dropped());
        let t0 = Instant::now();
        f(m)?;
        report.sent += 1;
        report.served(opts.warmup, seq, t0.elapsed().as_micros() as u64);
    }
    report.dropped = sub.dropped();
    Ok(false)
}

/// How long the view waits for a message before looking after a frame
/// left without its command, and at the stop flag.
const VIEW_POLL: Duration = Duration::from_millis(20);

/// The loop of a view: frames, detections and commands on their own
/// (latest-only) connections. It waits on the commands when it has them
/// (each one shows the frame it is for), else on the frames, and takes
/// whatever else is waiting when it wakes. It ends when every input has.
fn run_view(
    p: &Pipeline,
    node: &Node,
    ctx: &Context,
    cfg: &super::stages::ViewConfig,
    opts: &RunOptions,
    ready: Option<&AtomicBool>,
    report: &mut NodeReport,
) -> Result<(), RunError> {
    let tr = |source| RunError::Transport {
        node: node.id.clone(),
        source,
    };
    let ve = |e: crate::view::ViewError| RunError::Other {
        node: node.id.clone(),
        reason: e.to_string(),
    };
    // Bound first: a port in use fails here, before any frame flows.
    let mut view = crate::view::ViewNode::start(cfg).map_err(ve)?;
    let port = |ty| node.input_of(ty).map(|i| input_port(p, &opts.run_id, i));
    let Some((fs, fo)) = port(MessageType::Frame) else {
        return Err(RunError::Other {
            node: node.id.clone(),
            reason: "no frame input".into(),
        });
    };
    let mut frames = ctx.frame_subscriber(&fs, &fo).map_err(tr)?;
    let mut dets = match port(MessageType::Detection) {
        Some((s, o)) => Some(ctx.subscriber::<DetectionMsg>(&s, &o).map_err(tr)?),
        None => None,
    };
    let mut cmds = match port(MessageType::Command) {
        Some((s, o)) => Some(ctx.subscriber::<CommandMsg>(&s, &o).map_err(tr)?),
        None => None,
    };
    let mut acks = match port(MessageType::Ack) {
        Some((s, o)) => Some(ctx.subscriber::<AckMsg>(&s, &o).map_err(tr)?),
        None => None,
    };
    let mut recs = match port(MessageType::RecordStatus) {
        Some((s, o)) => Some(ctx.subscriber::<RecordStatusMsg>(&s, &o).map_err(tr)?),
        None => None,
    };
    // Nothing to wait for: each frame is shown as it comes.
    view.set_paired(cmds.is_some());
    if let Some(r) = ready {
        r.store(true, Ordering::Release);
    }
    // Per input: ended (an input the node does not have has "ended").
    let (mut f_end, mut d_end, mut c_end) = (false, dets.is_none(), cmds.is_none());
    let mut r_end = recs.is_none();
    let mut a_end = acks.is_none();
    let stopped = || opts.stop.load(Ordering::Acquire);
    while !(stopped() || f_end && d_end && c_end && r_end && a_end) {
        if let Some(a) = acks.as_mut().filter(|_| !a_end) {
            while let Some(m) = a.try_recv().map_err(tr)? {
                if m.is_end() {
                    a_end = true;
                    break;
                }
                view.ack(&m);
            }
        }
        // The recording's state first: the frame shown next says it.
        if let Some(r) = recs.as_mut().filter(|_| !r_end) {
            while let Some(m) = r.try_recv().map_err(tr)? {
                if m.is_end() {
                    r_end = true;
                    break;
                }
                view.record_status(&m);
            }
        }
        // The message woken for, held until the others are taken.
        let mut woke_cmd = None;
        let mut woke_frame = None;
        match cmds.as_mut().filter(|_| !c_end) {
            Some(c) => woke_cmd = c.recv_timeout(VIEW_POLL).map_err(tr)?,
            None if !f_end => woke_frame = frames.recv_timeout(VIEW_POLL).map_err(tr)?,
            None => std::thread::sleep(VIEW_POLL),
        }
        let frame = match woke_frame {
            Some(f) => Some(f),
            None if !f_end => frames.try_recv().map_err(tr)?,
            None => None,
        };
        if let Some(f) = frame {
            let h = *f.header();
            if h.seq == END_SEQ {
                f_end = true;
            } else {
                report.received += 1;
                let t0 = Instant::now();
                view.frame(&h, f.pixels()).map_err(ve)?;
                report.served(opts.warmup, h.seq, t0.elapsed().as_micros() as u64);
            }
        }
        if let Some(d) = dets.as_mut().filter(|_| !d_end) {
            while let Some(m) = d.try_recv().map_err(tr)? {
                if m.is_end() {
                    d_end = true;
                    break;
                }
                view.detection(&m);
            }
        }
        if let Some(c) = cmds.as_mut() {
            let mut next = woke_cmd;
            while let Some(m) = next.take() {
                if m.is_end() {
                    c_end = true;
                    break;
                }
                view.command(&m).map_err(ve)?;
                next = c.try_recv().map_err(tr)?;
            }
        }
        view.set_skipped(
            frames.dropped(),
            cmds.as_ref().map(|c| c.dropped()).unwrap_or(0),
        );
        view.idle().map_err(ve)?;
    }
    report.dropped = frames.dropped();
    report.sent = view.frames_shown();
    view.finish();
    Ok(())
}

/// The rate a source node's frames come at: a camera's asked rate, a
/// file's own (or the rate it is released at), a synthetic clip's.
fn source_fps(p: &Pipeline, id: &str) -> Result<f64, String> {
    match p.node(id).map(|n| &n.config) {
        Some(StageConfig::Camera(c)) => Ok(c.fps as f64),
        Some(StageConfig::Synthetic(s)) => Ok(s.fps),
        Some(StageConfig::File(f)) => match f.fps {
            Some(r) => Ok(r),
            None => crate::source::VideoSource::open(
                std::path::Path::new(&f.path),
                Trim {
                    from_s: f.from_s,
                    to_s: f.to_s,
                },
            )
            .map(|v| v.info().fps)
            .map_err(|e| e.to_string()),
        },
        _ => Err(format!(
            "reads frames from {id:?}, which is not a source: set fps = F"
        )),
    }
}

/// How long a finished recording goes on taking frames it does not write.
const DRAIN: Duration = Duration::from_secs(1);

/// The loop of a recording: frames on a lossless connection, the first
/// `countdown_s` (by capture time) passed over, then written until
/// `seconds` of them are ([`crate::record::Recorder`]: lost frames
/// repeated, temporary name until complete). Each frame taken is answered
/// on the `status` output (countdown, frames written), and the status line
/// says the same. At the limit it asks the run to stop (a camera would go
/// on) and takes what is still queued without writing it.
fn run_record(
    p: &Pipeline,
    node: &Node,
    ctx: &Context,
    cfg: &super::stages::RecordConfig,
    opts: &RunOptions,
    ready: Option<&AtomicBool>,
    report: &mut NodeReport,
) -> Result<crate::record::Recorded, RunError> {
    use crate::record::Recorder;
    let tr = |source| RunError::Transport {
        node: node.id.clone(),
        source,
    };
    let other = |reason: String| RunError::Other {
        node: node.id.clone(),
        reason,
    };
    let re = |e: crate::record::RecordError| other(e.to_string());
    if cfg.out.is_empty() {
        return Err(other("`out` is not set; use --set record.out=VIDEO".into()));
    }
    let out = std::path::PathBuf::from(&cfg.out);
    let input = node
        .input_of(MessageType::Frame)
        .ok_or_else(|| other("no frame input".into()))?;
    let fps = if cfg.fps > 0.0 {
        cfg.fps
    } else {
        source_fps(p, &input.node).map_err(other)?
    };
    if !(fps.is_finite() && fps > 0.0) {
        return Err(other(format!(
            "the source's frame rate {fps} is not positive"
        )));
    }
    let (service, in_opts) = input_port(p, &opts.run_id, input);
    let mut sub = ctx.frame_subscriber(&service, &in_opts).map_err(tr)?;
    let mut status = Fanout::<RecordStatusMsg>::open(ctx, p, &opts.run_id, &node.id).map_err(tr)?;
    if let Some(r) = ready {
        r.store(true, Ordering::Release);
    }
    let limit = (cfg.seconds * fps).round().max(1.0) as u64;
    let countdown_ns = (cfg.countdown_s * 1e9) as u64;
    let mut rec: Option<Recorder> = None;
    let mut size = (0i32, 0i32);
    let mut first_ns = None;
    let mut done = false;
    // When the limit was reached: the frames still coming are taken for a
    // while (a source in this process stops at once; one in another
    // process is stopped by the supervisor once this node has ended).
    let mut done_at: Option<Instant> = None;
    let mut phase = String::new();
    loop {
        if done_at.is_some_and(|t| t.elapsed() > DRAIN) {
            break;
        }
        let Some(frame) = sub.recv_timeout(POLL).map_err(tr)? else {
            if opts.stopped() {
                break;
            }
            continue;
        };
        let h = *frame.header();
        if h.seq == END_SEQ {
            break;
        }
        report.received += 1;
        report.note_warmup_drops(opts.warmup, h.seq, sub.dropped());
        if done {
            continue;
        }
        let t0 = Instant::now();
        let since = h
            .capture_ns
            .saturating_sub(*first_ns.get_or_insert(h.capture_ns));
        let mut msg = RecordStatusMsg {
            seq: h.seq,
            capture_ns: h.capture_ns,
            frame: h.frame,
            limit,
            fps,
            ..RecordStatusMsg::default()
        };
        if since < countdown_ns {
            msg.state = RecordStatusMsg::STATE_COUNTDOWN;
            msg.countdown_ms = (countdown_ns - since).div_ceil(1_000_000);
        } else {
            let bad = |reason: String| other(format!("frame {}: {reason}", h.frame));
            let (w, hgt) = (h.width as i32, h.height as i32);
            let row = 3 * h.width as usize;
            let stride = h.stride as usize;
            let pixels = frame.pixels();
            if h.format != crate::msg::PixelFormat::BGR8
                || w <= 0
                || hgt <= 0
                || stride < row
                || pixels.len() < stride * (h.height as usize - 1) + row
            {
                return Err(bad(format!(
                    "{}x{} {:?} in {} bytes is not a BGR8 image",
                    h.width,
                    h.height,
                    h.format,
                    pixels.len()
                )));
            }
            if rec.is_none() {
                rec = Some(Recorder::create(&out, cfg.seconds, fps, w, hgt).map_err(re)?);
                size = (w, hgt);
            }
            if size != (w, hgt) {
                return Err(bad(format!(
                    "the frame size changed from {}x{} to {w}x{hgt}",
                    size.0, size.1
                )));
            }
            let r = rec.as_mut().ok_or_else(|| other("no recorder".into()))?;
            let mut m = match r.spare() {
                m if m.cols() == w && m.rows() == hgt => m,
                _ => Mat::new_rows_cols_with_default(
                    hgt,
                    w,
                    opencv::core::CV_8UC3,
                    opencv::core::Scalar::all(0.0),
                )
                .map_err(|e| other(e.message))?,
            };
            {
                let dst = m.data_bytes_mut().map_err(|e| other(e.message))?;
                for y in 0..h.height as usize {
                    dst[y * row..(y + 1) * row]
                        .copy_from_slice(&pixels[y * stride..y * stride + row]);
                }
            }
            let stop = r.push(m, h.frame, &mut |_, _| opts.stopped()).map_err(re)?;
            (msg.written, msg.repeated) = r.written();
            done = stop || r.full();
            msg.state = if done {
                RecordStatusMsg::STATE_DONE
            } else {
                RecordStatusMsg::STATE_RECORDING
            };
        }
        drop(frame);
        if let Some(st) = &opts.status {
            let text = match msg.state {
                RecordStatusMsg::STATE_COUNTDOWN => {
                    format!("recording in {}…", msg.countdown_ms.div_ceil(1000))
                }
                _ => format!(
                    "● REC {:.1} of {:.1} s ({} frames{})",
                    msg.written as f64 / fps,
                    limit as f64 / fps,
                    msg.written,
                    if msg.repeated > 0 {
                        format!(", {} repeated", msg.repeated)
                    } else {
                        String::new()
                    }
                ),
            };
            if text != phase {
                st.set_phase(Some(text.clone()));
                phase = text;
            }
            st.frames_in.fetch_add(1, Ordering::Relaxed);
        }
        status.send(msg).map_err(tr)?;
        report.sent += 1;
        report.served(opts.warmup, h.seq, t0.elapsed().as_micros() as u64);
        if done {
            // The rest of the run stops; what is still queued is taken, not written.
            opts.stop.store(true, Ordering::Release);
            done_at = Some(Instant::now());
        }
    }
    report.dropped = sub.dropped();
    let Some(rec) = rec else {
        return Err(re(crate::record::RecordError::NoFrames));
    };
    let (frames, repeated) = rec.finish().map_err(re)?;
    let _ = status.send(end_of::<RecordStatusMsg>());
    if let Some(st) = &opts.status {
        st.set_phase(None);
    }
    Ok(crate::record::Recorded {
        path: out,
        frames,
        width: size.0,
        height: size.1,
        fps,
        repeated,
        source: None,
    })
}

/// The live source a source node's config describes.
pub fn source_spec(cfg: &StageConfig) -> Result<SourceSpec, String> {
    Ok(match cfg {
        StageConfig::Camera(c) => SourceSpec::Camera(crate::camera::CameraRequest {
            device: c.device.clone().into(),
            width: c.width,
            height: c.height,
            fps: c.fps,
            format: c.format.clone(),
        }),
        StageConfig::File(f) => {
            if f.path.is_empty() {
                return Err("file source: `path` is not set; use --set source.path=VIDEO".into());
            }
            SourceSpec::File {
                path: f.path.clone().into(),
                realtime: f.realtime,
                trim: Trim {
                    from_s: f.from_s,
                    to_s: f.to_s,
                },
                fps: f.fps,
            }
        }
        StageConfig::Synthetic(s) => SourceSpec::Synthetic {
            cfg: live::SyntheticSource::config(
                &s.motion, s.seconds, s.fps, s.width, s.height, s.seed,
            )
            .map_err(|e| e.to_string())?,
            realtime: s.realtime,
        },
        _ => return Err("not a source stage".into()),
    })
}

/// Removes iceoryx2 resources left by dead processes of earlier runs.
pub fn cleanup_stale(domain: &str) {
    match transport::cleanup_stale(domain) {
        Ok(r) => tracing::debug!(domain, report = ?r, "stale iceoryx2 resources cleaned"),
        Err(e) => tracing::warn!(domain, error = %e, "could not clean stale iceoryx2 resources"),
    }
}
