//! `mimic bench`: what a run's reports say about latency, as a table, as
//! JSON for scripts and as a figure.
//!
//! The measurements themselves are made by the engine: every node records
//! its service time per message and the command sink records end-to-end
//! latency (capture timestamp → command handed to the sink) in HDR
//! histograms, skipping the warm-up. This module only turns the per-node
//! summaries of one run into a [`RunResult`], and a set of them into a
//! [`BenchReport`].

use std::fmt::Write as _;
use std::path::Path;

use serde::Serialize;

use crate::engine::supervisor::NodeSummary;

/// Quantiles of a latency distribution, µs (`count`, `p50` … `p999`, `max`).
pub use crate::engine::supervisor::Quantiles as Latency;

/// One stage's service time (time to handle one message), µs.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct StageResult {
    /// The node's id in the pipeline.
    pub name: String,
    /// Its stage kind.
    pub stage: String,
    /// The core it was pinned to, if pinned.
    pub core: Option<usize>,
    pub received: u64,
    pub sent: u64,
    pub dropped: u64,
    pub p50_us: u64,
    pub p99_us: u64,
    pub max_us: u64,
}

/// One run at one frame rate in one mode.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct RunResult {
    pub fps: f64,
    /// `processes`, `threads` or `floor` (the stages called one after
    /// another in one thread, no transport).
    pub mode: String,
    /// The transport between stages: `iceoryx2`, `crossbeam`, `crossbeam-copy` or `none`.
    pub transport: String,
    /// The detect stage's static detector (`landmarks`, `skin`, `cascade`).
    #[serde(default)]
    pub detector: String,
    /// Frames the source produced (warm-up included).
    pub frames_in: u64,
    /// Commands the sink received.
    pub frames_out: u64,
    /// Frames lost on latest-only queues (a stage was still busy), warm-up included.
    pub dropped: u64,
    /// Of those, the ones lost after the warm-up.
    pub dropped_measured: u64,
    /// Frames neither dropped nor out: inside the smoother's lag when the
    /// source ended, or before the first detection.
    pub held: u64,
    /// Source frames `0..warmup_frames` whose messages are left out of
    /// latency and service times (and whose drops are not in `dropped_measured`).
    pub warmup_frames: u64,
    pub e2e_us: Latency,
    /// `[quantile, µs]` points of the end-to-end distribution.
    pub e2e_spectrum: Vec<[f64; 2]>,
    /// `[p50, p99, max]` end-to-end µs of each second of the measured window.
    pub e2e_per_second_us: Vec<[u64; 3]>,
    pub stages: Vec<StageResult>,
    pub wall_s: f64,
    /// The same stages at the same rate in the baseline modes (`--baseline`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub baselines: Vec<RunResult>,
    /// e2e p50 of this run over that of the single-thread floor.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub p50_ratio_to_floor: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub p99_ratio_to_floor: Option<f64>,
    /// With `--repeat N`: every repeat at this rate (this object is the
    /// median one by e2e p99) and the spread over them.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub repeats: Vec<RunResult>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub spread: Option<Spread>,
}

/// `[min, max]` over the repeats of one rate.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Spread {
    pub runs: usize,
    pub e2e_p50_us: [u64; 2],
    pub e2e_p99_us: [u64; 2],
    pub dropped_measured: [u64; 2],
    #[serde(skip_serializing_if = "Option::is_none")]
    pub p50_ratio_to_floor: Option<[f64; 2]>,
}

fn span<T: PartialOrd + Copy>(v: impl Iterator<Item = T>) -> Option<[T; 2]> {
    v.fold(None, |acc: Option<[T; 2]>, x| match acc {
        None => Some([x, x]),
        Some([lo, hi]) => Some([if x < lo { x } else { lo }, if x > hi { x } else { hi }]),
    })
}

/// Why the reports of a run cannot be summarised.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum BenchError {
    #[error("the run has no latency-recording sink report")]
    NoLatency,
    #[error("writing {path}: {reason}")]
    Write { path: String, reason: String },
}

impl RunResult {
    /// Summarises the per-node reports of one run. `cores[i]` is the core
    /// of the pipeline's `i`-th node.
    pub fn from_nodes(
        fps: f64,
        mode: &str,
        transport: &str,
        warmup_frames: u64,
        nodes: &[NodeSummary],
        cores: &[Option<usize>],
        wall_s: f64,
    ) -> Result<Self, BenchError> {
        let sink = nodes
            .iter()
            .find(|n| n.latency_us.is_some())
            .ok_or(BenchError::NoLatency)?;
        let e2e_us = sink.latency_us.unwrap_or_default();
        let frames_in = nodes
            .iter()
            .find(|n| matches!(n.stage.as_str(), "synthetic" | "file" | "camera"))
            .or(nodes.first())
            .map(|n| n.sent)
            .unwrap_or(0);
        let frames_out = sink.received;
        let dropped: u64 = nodes.iter().map(|n| n.dropped).sum();
        let dropped_measured: u64 = nodes
            .iter()
            .map(|n| n.dropped.saturating_sub(n.dropped_in_warmup))
            .sum();
        Ok(Self {
            fps,
            mode: mode.to_string(),
            transport: transport.to_string(),
            detector: String::new(),
            frames_in,
            frames_out,
            dropped,
            dropped_measured,
            held: frames_in.saturating_sub(frames_out + dropped),
            warmup_frames,
            e2e_us,
            e2e_spectrum: sink.latency_spectrum.clone().unwrap_or_default(),
            e2e_per_second_us: sink.latency_per_second.clone().unwrap_or_default(),
            stages: nodes
                .iter()
                .enumerate()
                .map(|(i, n)| StageResult {
                    name: n.id.clone(),
                    stage: n.stage.clone(),
                    core: cores.get(i).copied().flatten(),
                    received: n.received,
                    sent: n.sent,
                    dropped: n.dropped,
                    p50_us: n.service_us.p50,
                    p99_us: n.service_us.p99,
                    max_us: n.service_us.max,
                })
                .collect(),
            wall_s,
            baselines: Vec::new(),
            p50_ratio_to_floor: None,
            p99_ratio_to_floor: None,
            repeats: Vec::new(),
            spread: None,
        })
    }

    /// One result for repeated runs at one rate: the median run by e2e p99
    /// (a real run, so its counts, stages and ratios to its own floor stay
    /// consistent), holding all of them and their spread.
    pub fn median_of(mut reps: Vec<RunResult>) -> Option<RunResult> {
        if reps.len() <= 1 {
            return reps.pop();
        }
        let mut order: Vec<usize> = (0..reps.len()).collect();
        order.sort_by_key(|&i| reps[i].e2e_us.p99);
        let mut head = reps[order[(order.len() - 1) / 2]].clone();
        head.spread = Some(Spread {
            runs: reps.len(),
            e2e_p50_us: span(reps.iter().map(|r| r.e2e_us.p50))?,
            e2e_p99_us: span(reps.iter().map(|r| r.e2e_us.p99))?,
            dropped_measured: span(reps.iter().map(|r| r.dropped_measured))?,
            p50_ratio_to_floor: span(reps.iter().filter_map(|r| r.p50_ratio_to_floor)),
        });
        head.repeats = std::mem::take(&mut reps);
        Some(head)
    }

    /// Adds the baseline runs and this run's ratios to the floor among them.
    pub fn with_baselines(mut self, mut baselines: Vec<RunResult>) -> Self {
        let floor = baselines.iter().find(|b| b.mode == "floor").cloned();
        let ratio = |a: u64, b: u64| (b > 0).then(|| a as f64 / b as f64);
        if let Some(f) = floor {
            self.p50_ratio_to_floor = ratio(self.e2e_us.p50, f.e2e_us.p50);
            self.p99_ratio_to_floor = ratio(self.e2e_us.p99, f.e2e_us.p99);
            for b in &mut baselines {
                b.p50_ratio_to_floor = ratio(b.e2e_us.p50, f.e2e_us.p50);
                b.p99_ratio_to_floor = ratio(b.e2e_us.p99, f.e2e_us.p99);
            }
        }
        self.baselines = baselines;
        self
    }

    /// The median over the seconds of each half of the measured window of
    /// each second's p99: about equal when latency does not grow with the
    /// run's length (a median, so one pause of the machine does not decide).
    pub fn p99_halves(&self) -> Option<(u64, u64)> {
        let s = &self.e2e_per_second_us;
        if s.len() < 2 {
            return None;
        }
        let half = s.len() / 2;
        let median = |w: &[[u64; 3]]| {
            let mut v: Vec<u64> = w.iter().map(|x| x[1]).collect();
            v.sort_unstable();
            v[v.len() / 2]
        };
        Some((median(&s[..half]), median(&s[half..])))
    }

    /// The table printed for this run.
    pub fn table(&self) -> String {
        let mut t = String::new();
        let _ = writeln!(
            t,
            "{:<10} {:<15} {:>4} {:>7} {:>7} {:>7} {:>9} {:>9} {:>9}",
            "stage", "kind", "core", "in", "out", "dropped", "p50 us", "p99 us", "max us"
        );
        for s in &self.stages {
            let _ = writeln!(
                t,
                "{:<10} {:<15} {:>4} {:>7} {:>7} {:>7} {:>9} {:>9} {:>9}",
                s.name,
                s.stage,
                s.core.map(|c| c.to_string()).unwrap_or_else(|| "-".into()),
                s.received,
                s.sent,
                s.dropped,
                s.p50_us,
                s.p99_us,
                s.max_us
            );
        }
        let e = self.e2e_us;
        let _ = writeln!(
            t,
            "end to end: p50 {} us, p90 {} us, p99 {} us, p99.9 {} us, max {} us over {} commands (capture -> command handed to the sink)",
            e.p50, e.p90, e.p99, e.p999, e.max, e.count
        );
        let _ = writeln!(
            t,
            "frames:     in {}, out {}, dropped {} ({} of the {} after the warm-up), held {} (in the smoother's lag at the end, or before the first detection)",
            self.frames_in,
            self.frames_out,
            self.dropped,
            self.dropped_measured,
            self.frames_in.saturating_sub(self.warmup_frames),
            self.held
        );
        if let Some(sp) = &self.spread {
            let ratio = sp
                .p50_ratio_to_floor
                .map(|[a, b]| format!(", p50/floor {a:.2}-{b:.2}"))
                .unwrap_or_default();
            let _ = writeln!(
                t,
                "repeats:    {} runs, this is the median by e2e p99; over all: p50 {}-{} us, p99 {}-{} us, dropped after the warm-up {}-{}{ratio}",
                sp.runs,
                sp.e2e_p50_us[0],
                sp.e2e_p50_us[1],
                sp.e2e_p99_us[0],
                sp.e2e_p99_us[1],
                sp.dropped_measured[0],
                sp.dropped_measured[1]
            );
        }
        if let Some((a, b)) = self.p99_halves() {
            let _ = writeln!(
                t,
                "per second: p99 of a second, median {a} us in the first half of the run, {b} us in the second"
            );
        }
        t
    }

    /// The baselines' comparison, if any.
    pub fn baseline_table(&self) -> String {
        if self.baselines.is_empty() {
            return String::new();
        }
        let mut t = String::new();
        let _ = writeln!(
            t,
            "{:<28} {:>9} {:>9} {:>9} {:>8} {:>8}",
            "compared at the same rate", "p50 us", "p99 us", "max us", "p50/floor", "p99/floor"
        );
        let ratio = |r: Option<f64>| r.map(|r| format!("{r:.2}")).unwrap_or_else(|| "-".into());
        let row = |t: &mut String, label: String, r: &RunResult| {
            let _ = writeln!(
                t,
                "{:<28} {:>9} {:>9} {:>9} {:>8} {:>8}",
                label,
                r.e2e_us.p50,
                r.e2e_us.p99,
                r.e2e_us.max,
                ratio(r.p50_ratio_to_floor),
                ratio(r.p99_ratio_to_floor)
            );
        };
        row(&mut t, format!("{} ({})", self.mode, self.transport), self);
        for b in &self.baselines {
            let label = match b.mode.as_str() {
                "floor" => "floor (one thread, no hops)".to_string(),
                m => format!("{m} ({})", b.transport),
            };
            row(&mut t, label, b);
        }
        t
    }
}

/// The machine a benchmark ran on.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Machine {
    pub cpu: String,
    /// Cores this process may use.
    pub cores_allowed: usize,
    pub kernel: String,
}

impl Machine {
    pub fn this() -> Self {
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split_once(':'))
                    .map(|(_, v)| v.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".into());
        let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
            .map(|s| format!("Linux {}", s.trim()))
            .unwrap_or_else(|_| "unknown".into());
        Self {
            cpu,
            cores_allowed: crate::engine::affinity::allowed_cores()
                .map(|c| c.0.len())
                .unwrap_or(0),
            kernel,
        }
    }
}

/// How often the machine itself stopped a busy core: gaps in a spinning
/// thread's reading of the clock. A virtual machine whose host deschedules
/// its vCPUs shows tens of milliseconds here, and every pipeline's tail
/// latency inherits them; on a quiet bare-metal machine gaps stay in the
/// tens of microseconds.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct Stalls {
    pub core: Option<usize>,
    pub seconds: f64,
    pub over_1ms: u64,
    pub over_5ms: u64,
    pub over_10ms: u64,
    pub worst_us: u64,
}

/// Spins one thread per core in `cores` (or one unpinned thread) for
/// `seconds` and counts the gaps.
pub fn stall_probe(cores: &[usize], seconds: f64) -> Vec<Stalls> {
    let targets: Vec<Option<usize>> = if cores.is_empty() {
        vec![None]
    } else {
        cores.iter().map(|&c| Some(c)).collect()
    };
    std::thread::scope(|s| {
        let handles: Vec<_> = targets
            .iter()
            .map(|&core| {
                s.spawn(move || {
                    if let Some(c) = core {
                        let _ = crate::engine::affinity::pin_current_thread(c);
                    }
                    let end = crate::engine::clock::monotonic_ns() + (seconds * 1e9) as u64;
                    let mut st = Stalls {
                        core,
                        seconds,
                        ..Stalls::default()
                    };
                    let mut last = crate::engine::clock::monotonic_ns();
                    while last < end {
                        let now = crate::engine::clock::monotonic_ns();
                        let gap = now - last;
                        last = now;
                        if gap > 1_000_000 {
                            st.over_1ms += 1;
                            st.over_5ms += u64::from(gap > 5_000_000);
                            st.over_10ms += u64::from(gap > 10_000_000);
                        }
                        st.worst_us = st.worst_us.max(gap / 1000);
                    }
                    st
                })
            })
            .collect();
        handles.into_iter().filter_map(|h| h.join().ok()).collect()
    })
}

/// Everything `mimic bench` measured.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct BenchReport {
    pub pipeline: String,
    /// The source: `synthetic <motion> WxH` or a file's path.
    pub source: String,
    pub width: u32,
    pub height: u32,
    /// Measured seconds per run (after the warm-up).
    pub seconds: f64,
    pub warmup_s: f64,
    pub cores: Vec<usize>,
    pub machine: Machine,
    /// The machine's own pauses, probed before the runs (empty if not probed).
    pub stalls: Vec<Stalls>,
    pub runs: Vec<RunResult>,
}

impl BenchReport {
    pub fn write_json(&self, path: &Path) -> Result<(), BenchError> {
        let werr = |reason: String| BenchError::Write {
            path: path.display().to_string(),
            reason,
        };
        let mut text = serde_json::to_string_pretty(self).map_err(|e| werr(e.to_string()))?;
        text.push('\n');
        crate::files::write_atomic(path, text.as_bytes()).map_err(|e| werr(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::supervisor::Quantiles;

    fn node(id: &str, received: u64, sent: u64, dropped: u64) -> NodeSummary {
        NodeSummary {
            id: id.into(),
            stage: id.into(),
            received,
            sent,
            dropped,
            service_us: Quantiles {
                count: received,
                p50: 10,
                p90: 20,
                p99: 30,
                p999: 40,
                max: 50,
            },
            ..NodeSummary::default()
        }
    }

    fn run(p50: u64) -> Vec<NodeSummary> {
        let mut sink = node("sink", 90, 90, 0);
        sink.latency_us = Some(Quantiles {
            count: 60,
            p50,
            p90: p50 + 1,
            p99: p50 + 2,
            p999: p50 + 3,
            max: p50 + 4,
        });
        sink.latency_per_second = Some(vec![
            [1, 5, 9],
            [1, 90, 99],
            [1, 6, 9],
            [1, 7, 9],
            [1, 8, 9],
            [1, 7, 9],
        ]);
        vec![node("source", 100, 100, 0), node("detect", 95, 95, 5), sink]
    }

    #[test]
    fn counts_frames_in_out_dropped_and_held() {
        let r = RunResult::from_nodes(
            30.0,
            "processes",
            "iceoryx2",
            30,
            &run(3000),
            &[Some(0)],
            1.0,
        )
        .unwrap();
        assert_eq!(
            (r.frames_in, r.frames_out, r.dropped, r.held),
            (100, 90, 5, 5)
        );
        assert_eq!(r.e2e_us.p50, 3000);
        assert_eq!(r.stages.len(), 3);
        assert_eq!(r.stages[0].core, Some(0));
        assert_eq!(r.stages[1].core, None);
        // Medians: the one bad second does not decide.
        assert_eq!(r.p99_halves(), Some((6, 7)));
    }

    #[test]
    fn ratios_are_to_the_floor() {
        let r =
            RunResult::from_nodes(30.0, "processes", "iceoryx2", 0, &run(3000), &[], 1.0).unwrap();
        let floor = RunResult::from_nodes(30.0, "floor", "none", 0, &run(2000), &[], 1.0).unwrap();
        let copy =
            RunResult::from_nodes(30.0, "threads", "crossbeam-copy", 0, &run(4000), &[], 1.0)
                .unwrap();
        let r = r.with_baselines(vec![floor, copy]);
        assert_eq!(r.p50_ratio_to_floor, Some(1.5));
        assert_eq!(r.baselines[0].p50_ratio_to_floor, Some(1.0));
        assert_eq!(r.baselines[1].p50_ratio_to_floor, Some(2.0));
        assert!(r.baseline_table().contains("floor (one thread, no hops)"));
    }

    #[test]
    fn repeats_report_the_median_run_and_the_spread() {
        let at = |p50: u64| {
            RunResult::from_nodes(30.0, "processes", "iceoryx2", 0, &run(p50), &[], 1.0).unwrap()
        };
        // p99 = p50 + 2 in `run`: the median by p99 is the 3000 run.
        let m = RunResult::median_of(vec![at(5000), at(1000), at(3000)]).unwrap();
        assert_eq!(m.e2e_us.p50, 3000);
        assert_eq!(m.repeats.len(), 3);
        let sp = m.spread.clone().unwrap();
        assert_eq!(sp.runs, 3);
        assert_eq!(sp.e2e_p50_us, [1000, 5000]);
        assert_eq!(sp.e2e_p99_us, [1002, 5002]);
        assert_eq!(sp.p50_ratio_to_floor, None);
        assert!(m.table().contains("3 runs, this is the median"));
        // One run stays as it is.
        let one = RunResult::median_of(vec![at(2000)]).unwrap();
        assert!(one.spread.is_none() && one.repeats.is_empty());
        assert!(RunResult::median_of(Vec::new()).is_none());
    }

    #[test]
    fn a_run_without_latency_is_refused() {
        let nodes = vec![node("source", 1, 1, 0), node("sink", 1, 1, 0)];
        assert_eq!(
            RunResult::from_nodes(30.0, "threads", "crossbeam", 0, &nodes, &[], 1.0),
            Err(BenchError::NoLatency)
        );
    }

    #[test]
    fn json_has_the_fields_scripts_read() {
        let r =
            RunResult::from_nodes(60.0, "threads", "crossbeam", 0, &run(1000), &[], 1.0).unwrap();
        let rep = BenchReport {
            pipeline: "bench".into(),
            source: "synthetic wave".into(),
            width: 640,
            height: 480,
            seconds: 1.0,
            warmup_s: 0.5,
            cores: vec![0, 1],
            machine: Machine::this(),
            stalls: stall_probe(&[], 0.05),
            runs: vec![r],
        };
        let v = serde_json::to_value(&rep).unwrap();
        let run = &v["runs"][0];
        for k in ["fps", "mode", "frames_in", "frames_out", "dropped"] {
            assert!(!run[k].is_null(), "{k} missing");
        }
        for k in ["p50", "p90", "p99", "p999", "max"] {
            assert!(run["e2e_us"][k].is_u64(), "e2e_us.{k} missing");
        }
        for k in ["name", "p50_us", "p99_us", "max_us"] {
            assert!(!run["stages"][0][k].is_null(), "stages[0].{k} missing");
        }
        assert!(run.get("baselines").is_none());
        assert_eq!(v["stalls"][0]["seconds"], 0.05);
    }
}
