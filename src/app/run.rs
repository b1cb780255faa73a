//! Running a pipeline in its mode: the choice between threads, supervised
//! processes and the sequential floor, for `mimic run`, `mirror`, `bench`.
//!
//! ```ignore
//! let ran = app::run::run("builtin:mirror", &sets, &Tuning { mode: Some(Mode::Processes), ..Tuning::default() })?;
//! for n in &ran.nodes { println!("{} {} in, {} out", n.id, n.received, n.sent); }
//! ```
//!
//! Settings reach the pipeline as `--set NODE.KEY=VALUE` text because, in
//! processes mode, every child reads the same pipeline with the same
//! settings from its command line; [`child`] is that child's side.

use std::io::Write as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::engine::affinity::CoreList;
use crate::engine::builtin::LoadError;
use crate::engine::config::{ConfigError, Mode, Override, Pipeline, TransportKind};
use crate::engine::runtime::{self, LiveStatus, RunError, RunOptions};
use crate::engine::supervisor::{self, NodeSummary, Supervision};
use crate::engine::transport::{Transport, DEFAULT_DOMAIN};
use crate::stages::registry;

/// How a run is set up beyond its pipeline file.
#[derive(Clone, Debug, Default)]
pub struct Tuning {
    /// Run every node as a thread or as a process (overrides the file).
    pub mode: Option<Mode>,
    /// The in-process transport (threads mode; overrides the file).
    pub transport: Option<TransportKind>,
    /// Force the copying crossbeam transport (the baseline).
    pub copy: bool,
    /// Call the stages one after another in this thread (the floor).
    pub floor: bool,
    pub warmup: u64,
    pub cores: CoreList,
    /// Kept up to date by the run's nodes (threads mode) and start-up.
    pub status: Option<Arc<LiveStatus>>,
}

/// The outcome of a run: each node's summary, in pipeline order.
pub struct Ran {
    pub nodes: Vec<NodeSummary>,
    pub wall_s: f64,
}

impl Ran {
    /// Why a source's stream broke off (an unplugged camera), if it did:
    /// the run's outputs hold what came before, and the run failed.
    pub fn failure(&self) -> Option<&str> {
        self.nodes.iter().find_map(|n| n.failure.as_deref())
    }
}

/// Why a run did not happen or did not end well.
#[derive(Debug, thiserror::Error)]
pub enum RunJobError {
    #[error(transparent)]
    Load(#[from] LoadError),
    #[error(transparent)]
    Set(#[from] ConfigError),
    #[error(transparent)]
    Run(#[from] RunError),
    #[error("locating the mimic executable: {0}")]
    Exe(std::io::Error),
    #[error("pipeline has no node {0:?}")]
    NoNode(String),
    #[error("node {0:?} panicked")]
    Panicked(String),
    #[error("writing {path}: {source}")]
    Report {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// `NODE.KEY=VALUE` lines as overrides.
pub fn parse_sets(sets: &[String]) -> Result<Vec<Override>, ConfigError> {
    sets.iter().map(|s| s.parse()).collect()
}

/// Runs pipeline `spec` (a file or `builtin:NAME`) with `sets`, as
/// `tuning` says; service names unique to the run keep it apart from any
/// other in the shared iceoryx2 domain.
pub fn run(spec: &str, sets: &[String], tuning: &Tuning) -> Result<Ran, RunJobError> {
    let mut p = registry::load(spec, &parse_sets(sets)?)?;
    if let Some(m) = tuning.mode {
        p.set_mode(m);
    }
    if let Some(t) = tuning.transport {
        p.transport = t;
    }
    let mut opts = RunOptions::fresh("r");
    opts.warmup = tuning.warmup;
    opts.cores = tuning.cores.clone();
    opts.status = tuning.status.clone();
    if tuning.copy {
        opts.transport = Some(Transport::CrossbeamCopy);
    }
    let clock = Instant::now();
    let in_processes =
        p.mode == Mode::Processes || p.nodes.iter().any(|n| n.mode == Mode::Processes);
    let nodes = if in_processes && !tuning.floor && !tuning.copy {
        in_processes_mode(&p, spec, sets, tuning, &opts)?
    } else {
        runtime::cleanup_stale(DEFAULT_DOMAIN);
        let result = if tuning.floor {
            // Its own thread: the floor pins the thread it runs on.
            std::thread::scope(|s| {
                s.spawn(|| crate::engine::sequential::run_sequential(&p, &opts))
                    .join()
                    .unwrap_or_else(|_| Err(RunError::Panic("floor".into())))
            })
        } else {
            runtime::run_threads(&p, &opts)
        };
        let (reports, sink) = result?;
        reports
            .iter()
            .map(|r| NodeSummary::from_report(r, sink.as_deref().filter(|_| r.kind.ends_run())))
            .collect()
    };
    Ok(Ran {
        nodes,
        wall_s: clock.elapsed().as_secs_f64(),
    })
}

/// Every node a child process of this executable (`mimic node`), supervised.
fn in_processes_mode(
    p: &Pipeline,
    spec: &str,
    sets: &[String],
    tuning: &Tuning,
    opts: &RunOptions,
) -> Result<Vec<NodeSummary>, RunJobError> {
    let exe = std::env::current_exe().map_err(RunJobError::Exe)?;
    let mut pipeline_args = vec![spec.to_string()];
    for s in sets {
        pipeline_args.push("--set".into());
        pipeline_args.push(s.clone());
    }
    let report_dir = std::env::temp_dir().join(format!("mimic-run-{}", std::process::id()));
    let mut node_args = vec!["--warmup".to_string(), tuning.warmup.to_string()];
    if !tuning.cores.is_empty() {
        node_args.push("--cores".into());
        node_args.push(tuning.cores.to_string());
    }
    let sup = Supervision {
        exe,
        pipeline_args,
        node_args,
        max_restarts: 5,
        first_backoff: Duration::from_millis(100),
        grace: Duration::from_secs(3),
        report_dir: report_dir.clone(),
    };
    let r = supervisor::run_processes(p, opts, &sup);
    let _ = std::fs::remove_dir_all(&report_dir);
    Ok(r?)
}

/// One node of a processes-mode run, as its supervisor started it.
pub struct ChildJob {
    pub pipeline: String,
    pub sets: Vec<String>,
    pub node: String,
    /// The run it belongs to (names its services).
    pub run: String,
    /// Where its summary goes when it ends.
    pub report: PathBuf,
    pub warmup: u64,
    pub cores: CoreList,
    /// How often it was restarted before (its rows say so).
    pub restart: u32,
}

/// Runs one node of a processes-mode pipeline over iceoryx2: prints
/// `ready` on stdout once its ports are open (the supervisor waits for
/// it), and writes its summary to `job.report` at the end.
pub fn child(job: &ChildJob) -> Result<NodeSummary, RunJobError> {
    let p = registry::load(&job.pipeline, &parse_sets(&job.sets)?)?;
    let node = p
        .node(&job.node)
        .ok_or_else(|| RunJobError::NoNode(job.node.clone()))?
        .clone();
    let mut opts = RunOptions::new(&job.run);
    opts.warmup = job.warmup;
    opts.cores = job.cores.clone();
    opts.restart = job.restart;
    let ready = AtomicBool::new(false);
    let outcome = std::thread::scope(|s| {
        let h = s.spawn(|| {
            crate::engine::node::run_node(&p, &node, Transport::Ipc, &opts, Some(&ready))
        });
        while !ready.load(Ordering::Acquire) && !h.is_finished() {
            std::thread::sleep(Duration::from_millis(2));
        }
        if ready.load(Ordering::Acquire) {
            println!("ready");
            let _ = std::io::stdout().flush();
        }
        h.join()
    })
    .map_err(|_| RunJobError::Panicked(job.node.clone()))??;
    let summary = NodeSummary::from_report(&outcome.report, outcome.sink.as_deref());
    if let Some(b) = outcome
        .sink
        .as_ref()
        .and_then(|o| o.downcast_ref::<crate::plan::sink::BatchOutcome>())
    {
        tracing::info!(frames = b.0.frames, "batch plan written");
    }
    summary
        .write(&job.report)
        .map_err(|source| RunJobError::Report {
            path: job.report.clone(),
            source,
        })?;
    Ok(summary)
}
