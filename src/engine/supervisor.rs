//! Processes mode: every node a child process (`mimic node`), supervised.
//!
//! Nodes start sink-first, each once the one downstream of it reports that
//! its ports exist (a `ready` line on its stdout), so no message is sent
//! before its reader is listening. A node that dies unexpectedly — a crash,
//! `kill -9` — is restarted after a back-off that doubles each time (its
//! neighbours keep running and reconnect through the same iceoryx2
//! services); after `max_restarts` failures the whole pipeline stops with a
//! clear message. Ctrl-C or SIGTERM stops the children with SIGTERM (then
//! SIGKILL after a grace period). Every child is reaped with `wait()`: an
//! unreaped zombie would keep its iceoryx2 resources from being cleaned.
//!
//! Each child writes a small TOML report when it ends; the supervisor
//! collects them for the run's summary.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::engine::config::Pipeline;
use crate::engine::runtime::{NodeReport, RunError, RunOptions};
use crate::engine::stage::Outcome;

/// Latency or service-time quantiles, µs.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Quantiles {
    pub count: u64,
    pub p50: u64,
    pub p90: u64,
    pub p99: u64,
    pub p999: u64,
    pub max: u64,
}

impl Quantiles {
    pub fn of(h: &hdrhistogram::Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        Self {
            count: h.len(),
            p50: h.value_at_quantile(0.5),
            p90: h.value_at_quantile(0.9),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            max: h.max(),
        }
    }
}

/// The distribution of `h` as `[quantile, value]` points, spaced evenly in
/// `-log10(1 - q)` from the median to 99.99 % (and the maximum, at q = 1),
/// the way latency tails are read.
pub fn spectrum(h: &hdrhistogram::Histogram<u64>) -> Vec<[f64; 2]> {
    if h.is_empty() {
        return Vec::new();
    }
    let mut pts: Vec<[f64; 2]> = (0..=35)
        .map(|i| {
            // From the median (0.301 nines) to 99.99 % (4 nines).
            let median = std::f64::consts::LOG10_2;
            let nines = median + i as f64 * (4.0 - median) / 35.0;
            let q = 1.0 - 10f64.powf(-nines);
            [q, h.value_at_quantile(q) as f64]
        })
        .collect();
    pts.insert(0, [0.0, h.min() as f64]);
    pts.push([1.0, h.max() as f64]);
    pts
}

/// A node's report as it crosses the process boundary.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct NodeSummary {
    pub id: String,
    pub stage: String,
    pub received: u64,
    pub sent: u64,
    pub dropped: u64,
    /// Of `dropped`, those before the warm-up ended.
    #[serde(default)]
    pub dropped_in_warmup: u64,
    pub restarts: u32,
    pub service_us: Quantiles,
    /// Live command sink only.
    pub commands: Option<u64>,
    pub latency_us: Option<Quantiles>,
    /// `[quantile, µs]` points of the latency distribution (see [`spectrum`]).
    pub latency_spectrum: Option<Vec<[f64; 2]>>,
    /// `[p50, p99, max]` µs of each second of the run.
    pub latency_per_second: Option<Vec<[u64; 3]>>,
    pub lag_frames: Option<u32>,
    pub trajectory: Option<String>,
    /// Batch plan sink only: the summary lines it printed.
    pub summary: Option<String>,
    /// A source: what it is (see `NodeReport::note`).
    #[serde(default)]
    pub note: Option<String>,
    /// A source whose stream broke off: why (see `NodeReport::failure`).
    #[serde(default)]
    pub failure: Option<String>,
}

impl NodeSummary {
    pub fn from_report(r: &NodeReport, sink: Option<&dyn Outcome>) -> Self {
        let mut s = NodeSummary {
            id: r.id.clone(),
            stage: r.kind.name().to_string(),
            received: r.received,
            sent: r.sent,
            dropped: r.dropped,
            dropped_in_warmup: r.dropped_in_warmup,
            restarts: 0,
            service_us: Quantiles::of(&r.service_us),
            note: r.note.clone(),
            failure: r.failure.clone(),
            ..NodeSummary::default()
        };
        if let Some(o) = sink {
            o.summarize(&mut s);
        }
        s
    }

    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let text = toml::to_string(self).map_err(std::io::Error::other)?;
        crate::files::write_atomic(path, text.as_bytes())
    }

    pub fn read(path: &Path) -> Option<Self> {
        toml::from_str(&std::fs::read_to_string(path).ok()?).ok()
    }
}

/// How children are started and watched.
#[derive(Clone, Debug)]
pub struct Supervision {
    /// The `mimic` executable.
    pub exe: PathBuf,
    /// Arguments that make a child load the same pipeline (file and `--set`s).
    pub pipeline_args: Vec<String>,
    /// More arguments for every child (`--warmup`, `--cores`).
    pub node_args: Vec<String>,
    pub max_restarts: u32,
    pub first_backoff: Duration,
    pub grace: Duration,
    /// Where children write their reports.
    pub report_dir: PathBuf,
}

struct Managed {
    id: String,
    child: Option<Child>,
    restarts: u32,
    done: bool,
    next_start: Option<Instant>,
    report: PathBuf,
}

/// Why a child did not become ready.
struct StartFailure {
    error: RunError,
    /// It was killed by a signal (from outside: worth another try), rather
    /// than exiting with an error of its own (a bad setting: fatal).
    killed: bool,
}

impl From<StartFailure> for RunError {
    fn from(f: StartFailure) -> Self {
        f.error
    }
}

/// Whether the run was asked to stop (its flag, or Ctrl-C / SIGTERM).
fn stopping(stop: &std::sync::atomic::AtomicBool) -> bool {
    stop.load(Ordering::Acquire) || crate::engine::signals::requested()
}

/// Sleeps `d`, waking early when the run is asked to stop.
fn pause(d: Duration, stop: &std::sync::atomic::AtomicBool) {
    let end = Instant::now() + d;
    while !stopping(stop) && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(10).min(end - Instant::now()));
    }
}

/// The error of a node that failed once more after `restarts` restarts.
fn give_up(id: &str, restarts: u32, last: RunError) -> RunError {
    match last {
        RunError::Stopped(_) => last,
        other => {
            let why = match other {
                RunError::Other { reason, .. } => reason,
                e => e.to_string(),
            };
            RunError::Other {
                node: id.to_string(),
                reason: format!("failed {} times (the last: {why}); giving up", restarts + 1),
            }
        }
    }
}

/// How long a node may take to become ready (loading models, cleaning up).
const START_TIMEOUT: Duration = Duration::from_secs(20);

fn spawn(
    sup: &Supervision,
    id: &str,
    run_id: &str,
    report: &Path,
    restart: u32,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<Child, StartFailure> {
    use std::os::unix::process::CommandExt;
    let mut cmd = Command::new(&sup.exe);
    cmd.arg("node")
        .args(&sup.pipeline_args)
        .args(["--node", id, "--run", run_id, "--report"])
        .arg(report)
        .args(["--restart", &restart.to_string()])
        .args(&sup.node_args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit());
    // A node dies with its supervisor: no orphan keeps driving the arm. The
    // kernel sends SIGTERM (a clean stop) when the supervising thread ends,
    // however it ends; a supervisor already gone before the request took
    // effect is caught by comparing the parent.
    let parent = std::process::id() as libc::pid_t;
    // SAFETY: the closure runs in the child between fork and exec and only
    // makes async-signal-safe calls (prctl, getppid, _exit).
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM, 0, 0, 0) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            if libc::getppid() != parent {
                libc::_exit(1);
            }
            Ok(())
        });
    }
    let mut child = cmd.spawn().map_err(|e| StartFailure {
        error: RunError::Other {
            node: id.to_string(),
            reason: format!("cannot start {}: {e}", sup.exe.display()),
        },
        killed: false,
    })?;
    // Wait for "ready" (ports created) so that upstream nodes start after it.
    let Some(out) = child.stdout.take() else {
        return Ok(child);
    };
    let (tx, rx) = crossbeam_channel::bounded(1);
    std::thread::spawn(move || {
        let mut lines = BufReader::new(out).lines();
        let ready = matches!(lines.next(), Some(Ok(l)) if l.trim() == "ready");
        let _ = tx.send(ready);
        // Keep draining so the child never blocks on a full pipe.
        for _ in lines {}
    });
    // Waits for "ready" in short steps: Ctrl-C during start-up is honoured
    // at once, not after the node (or its timeout) is done.
    let deadline = Instant::now() + START_TIMEOUT;
    let ready = loop {
        match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(r) => break r,
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break false,
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => {
                if stopping(stop) || Instant::now() >= deadline {
                    break false;
                }
            }
        }
    };
    match ready {
        true => Ok(child),
        false if stopping(stop) => {
            let _ = child.kill();
            let _ = child.wait();
            Err(StartFailure {
                killed: false,
                error: RunError::Stopped(id.to_string()),
            })
        }
        false => {
            // Whether it died on its own before the kill below (its output
            // closes a moment before it can be reaped).
            let mut died = child.try_wait().ok().flatten();
            let t = Instant::now();
            while died.is_none() && t.elapsed() < Duration::from_millis(200) {
                std::thread::sleep(Duration::from_millis(2));
                died = child.try_wait().ok().flatten();
            }
            let _ = child.kill();
            let status = child.wait().ok();
            use std::os::unix::process::ExitStatusExt;
            Err(StartFailure {
                killed: died.is_some_and(|s| s.signal().is_some()),
                error: RunError::Other {
                    node: id.to_string(),
                    reason: format!(
                        "did not start ({})",
                        status
                            .map(|s| s.to_string())
                            .unwrap_or_else(|| "exit status unknown".into())
                    ),
                },
            })
        }
    }
}

fn terminate(children: &mut [Managed], grace: Duration) {
    for m in children.iter_mut() {
        if let Some(c) = m.child.as_mut() {
            // SAFETY: kill(2) on a pid we spawned and have not reaped; at worst
            // the process has exited and the signal is ignored.
            unsafe {
                libc::kill(c.id() as libc::pid_t, libc::SIGTERM);
            }
        }
    }
    let deadline = Instant::now() + grace;
    for m in children.iter_mut() {
        if let Some(mut c) = m.child.take() {
            loop {
                match c.try_wait() {
                    Ok(Some(_)) => break,
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(10))
                    }
                    _ => {
                        let _ = c.kill();
                        let _ = c.wait();
                        break;
                    }
                }
            }
        }
    }
}

/// Runs `p` with one child process per node until the sink finishes, the
/// stop flag is set, or a node fails too often.
pub fn run_processes(
    p: &Pipeline,
    opts: &RunOptions,
    sup: &Supervision,
) -> Result<Vec<NodeSummary>, RunError> {
    crate::engine::runtime::cleanup_stale(crate::engine::transport::DEFAULT_DOMAIN);
    std::fs::create_dir_all(&sup.report_dir).map_err(|e| RunError::Other {
        node: "supervisor".into(),
        reason: format!("cannot create {}: {e}", sup.report_dir.display()),
    })?;
    let mut nodes: Vec<Managed> = p
        .nodes
        .iter()
        .rev()
        .map(|n| Managed {
            id: n.id.clone(),
            child: None,
            restarts: 0,
            done: false,
            next_start: None,
            report: sup.report_dir.join(format!("{}.toml", n.id)),
        })
        .collect();
    let phase = |text: Option<String>| {
        if let Some(st) = &opts.status {
            st.set_phase(text);
        }
    };
    for i in 0..nodes.len() {
        let _ = std::fs::remove_file(&nodes[i].report);
        tracing::info!(node = %nodes[i].id, index = i + 1, of = nodes.len(), "starting node process");
        phase(Some(format!(
            "starting node {} of {} ({}), sink first",
            i + 1,
            nodes.len(),
            nodes[i].id
        )));
        loop {
            if stopping(&opts.stop) {
                terminate(&mut nodes, sup.grace);
                crate::engine::runtime::cleanup_stale(crate::engine::transport::DEFAULT_DOMAIN);
                return Err(RunError::Stopped(nodes[i].id.clone()));
            }
            match spawn(
                sup,
                &nodes[i].id,
                &opts.run_id,
                &nodes[i].report,
                nodes[i].restarts,
                &opts.stop,
            ) {
                Ok(c) => nodes[i].child = Some(c),
                // Killed while starting (not a failure of its own): the
                // restart policy applies, as it does once running.
                Err(f) if f.killed && nodes[i].restarts < sup.max_restarts => {
                    tracing::warn!(node = %nodes[i].id, error = %f.error, "killed while starting; trying again");
                    pause(
                        sup.first_backoff * 2u32.saturating_pow(nodes[i].restarts),
                        &opts.stop,
                    );
                    nodes[i].restarts += 1;
                    crate::engine::runtime::cleanup_stale(crate::engine::transport::DEFAULT_DOMAIN);
                    continue;
                }
                Err(f) => {
                    terminate(&mut nodes, sup.grace);
                    // The first failure of its own is fatal at once (a bad
                    // setting); after restarts, say how many there were.
                    return Err(if nodes[i].restarts > 0 {
                        give_up(&nodes[i].id, nodes[i].restarts, f.error)
                    } else {
                        f.error
                    });
                }
            }
            break;
        }
    }
    // Each node counts in its own process: the status line says what runs.
    phase(Some(format!(
        "running: {} node processes (Ctrl-C stops them)",
        nodes.len()
    )));
    // The run is over when the sink it is for is (a view only watches).
    let is_sink = |id: &str| p.node(id).is_some_and(|n| n.kind.ends_run());
    let outcome = loop {
        if stopping(&opts.stop) {
            break Ok(());
        }
        let mut sink_done = false;
        let mut failure = None;
        for m in nodes.iter_mut() {
            if let Some(at) = m.next_start {
                if Instant::now() >= at {
                    m.next_start = None;
                    crate::engine::runtime::cleanup_stale(crate::engine::transport::DEFAULT_DOMAIN);
                    match spawn(sup, &m.id, &opts.run_id, &m.report, m.restarts, &opts.stop) {
                        Ok(c) => m.child = Some(c),
                        // A restart that dies before it is ready is one more failure.
                        Err(f) if m.restarts < sup.max_restarts => {
                            tracing::warn!(node = %m.id, error = %f.error, "restart failed; trying again");
                            m.next_start = Some(
                                Instant::now()
                                    + sup.first_backoff * 2u32.saturating_pow(m.restarts),
                            );
                            m.restarts += 1;
                        }
                        Err(StartFailure {
                            error: e @ RunError::Stopped(_),
                            ..
                        }) => failure = Some(e),
                        Err(f) => failure = Some(give_up(&m.id, m.restarts, f.error)),
                    }
                }
                continue;
            }
            let Some(c) = m.child.as_mut() else { continue };
            let Ok(Some(status)) = c.try_wait() else {
                continue;
            };
            m.child = None;
            if status.success() {
                m.done = true;
                sink_done |= is_sink(&m.id);
                continue;
            }
            if m.restarts >= sup.max_restarts {
                failure = Some(RunError::Other {
                    node: m.id.clone(),
                    reason: format!("failed {} times ({status}); giving up", m.restarts + 1),
                });
                break;
            }
            let backoff = sup.first_backoff * 2u32.saturating_pow(m.restarts);
            m.restarts += 1;
            tracing::warn!(node = %m.id, %status, restart = m.restarts, backoff_ms = backoff.as_millis() as u64, "node died; restarting");
            m.next_start = Some(Instant::now() + backoff.min(Duration::from_secs(5)));
        }
        if let Some(e) = failure {
            break Err(e);
        }
        if sink_done || nodes.iter().all(|m| m.done) {
            break Ok(());
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    terminate(&mut nodes, sup.grace);
    crate::engine::runtime::cleanup_stale(crate::engine::transport::DEFAULT_DOMAIN);
    outcome?;
    let mut summaries: Vec<NodeSummary> = nodes
        .iter()
        .rev()
        .map(|m| {
            let mut s = NodeSummary::read(&m.report).unwrap_or_else(|| NodeSummary {
                id: m.id.clone(),
                stage: p
                    .node(&m.id)
                    .map(|n| n.kind.name())
                    .unwrap_or("")
                    .to_string(),
                ..NodeSummary::default()
            });
            s.restarts = m.restarts;
            s
        })
        .collect();
    summaries.sort_by_key(|s| p.nodes.iter().position(|n| n.id == s.id));
    Ok(summaries)
}
