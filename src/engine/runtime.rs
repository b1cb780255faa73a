//! Running a pipeline: every node in its own thread of this process, or in
//! its own child process under a supervisor ([`crate::engine::supervisor`]).
//! Each node runs the loop of its role ([`crate::engine::node`]).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;

use crate::engine::affinity::CoreList;
use crate::engine::catalog::Kind;
use crate::engine::config::{Mode, Node, Pipeline, TransportKind};
use crate::engine::stage::Outcome;
use crate::engine::transport::{self, Transport, TransportError};

pub use crate::engine::node::{NodeOutcome, END_SEQ};

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("node {node:?}: {source}")]
    Stage {
        node: String,
        source: crate::engine::stage::StageError,
    },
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

/// What a run ends with: every node's report, and the outcome of the
/// sink whose result the run is for (the batch plan, the command sink's
/// trajectory, the recording).
pub type Finished = (Vec<NodeReport>, Option<Box<dyn Outcome>>);

/// What one node did.
#[derive(Clone, Debug)]
pub struct NodeReport {
    pub id: String,
    pub kind: Kind,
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
    pub(crate) fn note_warmup_drops(&mut self, warmup: u64, seq: u64, dropped: u64) {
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
    /// Options of a new run of this process, `PREFIX<pid>-<n>`: runs one
    /// after another (or side by side) never meet on each other's services.
    pub fn fresh(prefix: &str) -> Self {
        static RUNS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = RUNS.fetch_add(1, Ordering::Relaxed);
        Self::new(&format!("{prefix}{}-{n}", std::process::id()))
    }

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
    /// ([`crate::engine::signals`]).
    pub fn stopped(&self) -> bool {
        self.stop.load(Ordering::Acquire) || crate::engine::signals::requested()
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

/// Runs every node of `p` as a thread of this process and waits for the end.
pub fn run_threads(p: &Pipeline, opts: &RunOptions) -> Result<Finished, RunError> {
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
                        let r = crate::engine::node::run_node(p, n, transport, opts, Some(&r2));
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

/// Removes iceoryx2 resources left by dead processes of earlier runs.
pub fn cleanup_stale(domain: &str) {
    match transport::cleanup_stale(domain) {
        Ok(r) => tracing::debug!(domain, report = ?r, "stale iceoryx2 resources cleaned"),
        Err(e) => tracing::warn!(domain, error = %e, "could not clean stale iceoryx2 resources"),
    }
}
