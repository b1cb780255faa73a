//! `mimic bench`: end-to-end and per-stage latency of a pipeline at one or
//! more frame rates, optionally against the single-thread floor and the
//! copying transport.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};

use mimic::app::bench::{BenchReport, Machine, RunResult};
use mimic::engine::affinity::CoreList;
use mimic::engine::builtin::toml_str;
use mimic::engine::{Mode, Pipeline, TransportKind};
use mimic::stages::detect::Detector;
use mimic::stages::StageConfig;

use super::detector::DetectorArgs;
use super::engine::{load_pipeline, run_tuned, Tuning};

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum TransportArg {
    /// iceoryx2 shared memory (always, between processes)
    Iceoryx2,
    /// crossbeam channels with shared buffers (threads mode only)
    Crossbeam,
}

#[derive(Args)]
pub struct BenchArgs {
    /// Pipeline to measure (a file, or builtin:bench / builtin:mirror)
    #[arg(long, default_value = "builtin:bench")]
    pub pipeline: String,
    /// Frame rates, comma-separated (default 30; a file's own rate for --source FILE)
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub fps: Vec<String>,
    /// Measured seconds per rate (after the warm-up)
    #[arg(long, default_value_t = 10.0, allow_hyphen_values = true)]
    pub seconds: f64,
    /// Seconds at the start of each run left out of every statistic
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true)]
    pub warmup: f64,
    /// Threads or processes (default: the pipeline's, processes for builtin:bench)
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// Pin the stages to these cores, e.g. 0,1: the source on the first, the others spread over the rest
    #[arg(long)]
    pub cores: Option<String>,
    /// `synthetic` (the built-in demonstration, rendered live), a video FILE, or a camera (/dev/videoN)
    #[arg(long, default_value = "synthetic")]
    pub source: String,
    /// Frame size of the synthetic source (or the camera's requested size)
    #[arg(long)]
    pub size: Option<String>,
    /// Transport between threads (processes always use iceoryx2)
    #[arg(long, value_enum)]
    pub transport: Option<TransportArg>,
    /// Also run the single-thread floor and the copying crossbeam transport, and report ratios to the floor
    #[arg(long)]
    pub baseline: bool,
    /// Run each rate this many times and report the median run (by e2e p99) with the spread
    #[arg(long, default_value_t = 1)]
    pub repeat: u32,
    /// Seconds of spinning on each core first, to count the machine's own pauses (0: skip)
    #[arg(long, default_value_t = 2.0, allow_hyphen_values = true)]
    pub probe: f64,
    /// Write the results as JSON
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write the latency figure (default: next to --json, as .png)
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Static detectors to measure, comma-separated [default: landmarks,skin when the models are installed, else skin]
    #[arg(long, value_delimiter = ',', value_enum)]
    pub detector: Vec<Detector>,
    /// Size of the landmark networks [default: full]
    #[arg(long, value_enum)]
    pub model: Option<mimic::stages::detect::landmarks::Variant>,
    /// Arm file for the whole pipeline (default: the built-in arm)
    #[arg(long, env = "MIMIC_ARM")]
    pub arm: Option<PathBuf>,
    /// Override one node setting: NODE.KEY=VALUE (repeatable)
    #[arg(long = "set", value_name = "NODE.KEY=VALUE")]
    pub sets: Vec<String>,
}

fn parse_size(s: &str) -> Result<(u32, u32)> {
    let bad = || anyhow::anyhow!("bad --size {s:?}: expected WIDTHxHEIGHT, e.g. 640x480");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let w: u32 = w.trim().parse().map_err(|_| bad())?;
    let h: u32 = h.trim().parse().map_err(|_| bad())?;
    Ok((w, h))
}

fn parse_rates(rates: &[String]) -> Result<Vec<f64>> {
    rates
        .iter()
        .map(|r| match r.trim().parse::<f64>() {
            Ok(f) if f.is_finite() && f > 0.0 => Ok(f),
            _ => bail!(
                "--fps {r:?} is not a frame rate: give positive numbers, e.g. --fps 30,60,120"
            ),
        })
        .collect()
}

/// The id of the pipeline's one source and the id of its latency sink.
fn ends(p: &Pipeline) -> Result<(String, String)> {
    let sources: Vec<_> = p.nodes.iter().filter(|n| n.inputs.is_empty()).collect();
    let [source] = sources.as_slice() else {
        bail!(
            "{}: bench needs a pipeline with one source, this one has {}",
            p.path.display(),
            sources.len()
        );
    };
    let sinks: Vec<_> = p
        .nodes
        .iter()
        // The command sink has an output too (a serial arm's acks, for a view).
        .filter(|n| n.kind.output().is_none() || n.kind.ends_run())
        .collect();
    let latency = sinks.iter().find_map(|n| match n.config.get() {
        Some(StageConfig::Commands(c)) => Some((n, c.latency)),
        _ => None,
    });
    match latency {
        Some((n, true)) => Ok((source.id.clone(), n.id.clone())),
        Some((n, false)) => bail!(
            "{}: sink {:?} does not record latency (latency = false); set latency = true in its [node.config] or pass --set {}.latency=true",
            p.path.display(),
            n.id,
            n.id
        ),
        None => bail!(
            "{}: no latency-recording sink (it ends in {}); end the pipeline with a node of stage = \"commands\" (latency = true), as pipelines/bench.toml does",
            p.path.display(),
            sinks
                .iter()
                .map(|n| format!("{:?} ({})", n.id, n.kind.name()))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// What feeds the pipeline during the benchmark.
enum Feed {
    Synthetic {
        width: u32,
        height: u32,
    },
    File {
        path: PathBuf,
        width: u32,
        height: u32,
        fps: f64,
        /// The clip's length, s.
        clip_s: f64,
    },
    Camera {
        device: String,
        width: u32,
        height: u32,
    },
}

impl Feed {
    fn label(&self, p: &Pipeline, source: &str) -> String {
        match self {
            Feed::Synthetic { width, height } => {
                let motion = match p.node(source).and_then(|n| n.config.get()) {
                    Some(StageConfig::Synthetic(s)) => s.motion.clone(),
                    _ => "wave".into(),
                };
                format!("synthetic {motion} {width}x{height}")
            }
            Feed::File {
                path,
                width,
                height,
                ..
            } => {
                format!("{} {width}x{height}", path.display())
            }
            Feed::Camera {
                device,
                width,
                height,
            } => format!("{device} {width}x{height}"),
        }
    }

    fn size(&self) -> (u32, u32) {
        match self {
            Feed::Synthetic { width, height }
            | Feed::File { width, height, .. }
            | Feed::Camera { width, height, .. } => (*width, *height),
        }
    }

    /// `--set`s that make the pipeline's source this feed at `fps` for `seconds`.
    fn sets(&self, p: &Pipeline, id: &str, fps: f64, seconds: f64) -> Vec<String> {
        let kind = p.node(id).map(|n| n.kind.name()).unwrap_or("");
        let mut s = Vec::new();
        let stage = |want: &str, s: &mut Vec<String>| {
            if kind != want {
                s.push(format!("{id}.stage={want}"));
            }
        };
        match self {
            Feed::Synthetic { width, height } => {
                stage("synthetic", &mut s);
                s.push(format!("{id}.width={width}"));
                s.push(format!("{id}.height={height}"));
                s.push(format!("{id}.fps={fps}"));
                s.push(format!("{id}.seconds={seconds}"));
                s.push(format!("{id}.realtime=true"));
            }
            Feed::File { path, fps: own, .. } => {
                stage("file", &mut s);
                s.push(format!(
                    "{id}.path={}",
                    toml_str(&path.display().to_string())
                ));
                s.push(format!("{id}.realtime=true"));
                // `seconds` of frames at `fps`, in the clip's own time.
                s.push(format!("{id}.to_s={}", seconds * fps / own));
                if (fps - own).abs() > 1e-9 {
                    s.push(format!("{id}.fps={fps}"));
                }
            }
            Feed::Camera {
                device,
                width,
                height,
            } => {
                stage("camera", &mut s);
                s.push(format!("{id}.device={}", toml_str(device)));
                s.push(format!("{id}.width={width}"));
                s.push(format!("{id}.height={height}"));
                s.push(format!("{id}.fps={}", fps.round() as u32));
                s.push(format!("{id}.seconds={seconds}"));
            }
        }
        s
    }
}

fn feed(a: &BenchArgs, p: &Pipeline, source: &str, seconds: f64) -> Result<Feed> {
    let size = a.size.as_deref().map(parse_size).transpose()?;
    if a.source == "synthetic" {
        let (width, height) = size.unwrap_or((640, 480));
        let (motion, seed) = match p.node(source).and_then(|n| n.config.get()) {
            Some(StageConfig::Synthetic(s)) => (s.motion.clone(), s.seed),
            _ => ("wave".into(), 1),
        };
        // Refuse a size the renderer cannot make before anything runs.
        mimic::stages::source::paced::SyntheticSource::config(
            &motion,
            seconds,
            30.0,
            width as i32,
            height as i32,
            seed,
        )
        .map_err(|e| {
            anyhow::anyhow!("--size {width}x{height}: the synthetic source cannot make it: {e}")
        })?;
        return Ok(Feed::Synthetic { width, height });
    }
    if a.source.starts_with("/dev/video") {
        if !Path::new(&a.source).exists() {
            bail!(
                "--source {}: no such camera (is a webcam connected? `ls /dev/video*` lists them)",
                a.source
            );
        }
        let (width, height) = size.unwrap_or((640, 480));
        return Ok(Feed::Camera {
            device: a.source.clone(),
            width,
            height,
        });
    }
    let path = PathBuf::from(&a.source);
    if !path.exists() {
        bail!(
            "--source {}: no such file (give `synthetic`, a video file or a camera device)",
            a.source
        );
    }
    let v = mimic::stages::source::file::VideoSource::open(
        &path,
        mimic::stages::source::file::Trim::default(),
    )
    .with_context(|| format!("--source {}", a.source))?;
    let info = v.info().clone();
    let (width, height) = (info.width as u32, info.height as u32);
    if let Some((w, h)) = size {
        if (w, h) != (width, height) {
            bail!(
                "--size {w}x{h}: {} is {width}x{height} and a file source cannot resize; drop --size or use --source synthetic",
                path.display()
            );
        }
    }
    Ok(Feed::File {
        path,
        width,
        height,
        fps: info.fps,
        clip_s: info.frame_count as f64 / info.fps.max(1e-9),
    })
}

pub fn cmd_bench(mut a: BenchArgs) -> Result<()> {
    if let Some(set) = super::engine::arm_set(a.arm.as_deref())? {
        a.sets.insert(0, set);
    }
    if !(a.seconds.is_finite() && a.seconds > 0.0 && a.seconds + a.warmup.max(0.0) <= 86_400.0) {
        bail!(
            "--seconds must be a positive number (with --warmup, at most a day), got {}",
            a.seconds
        );
    }
    if !(1..=100).contains(&a.repeat) {
        bail!("--repeat must be between 1 and 100, got {}", a.repeat);
    }
    if !(a.probe.is_finite() && (0.0..=60.0).contains(&a.probe)) {
        bail!("--probe must be between 0 and 60 seconds, got {}", a.probe);
    }
    if !(a.warmup.is_finite() && a.warmup >= 0.0) {
        bail!(
            "--warmup must be zero or a positive number of seconds, got {}",
            a.warmup
        );
    }
    let cores: CoreList = match &a.cores {
        Some(c) => {
            let list: CoreList = c.parse().map_err(|e| anyhow::anyhow!("--cores: {e}"))?;
            list.check()
                .map_err(|e| anyhow::anyhow!("--cores {c}: {e}"))?;
            list
        }
        None => CoreList::default(),
    };
    let user_sets: Vec<mimic::engine::Override> = a
        .sets
        .iter()
        .map(|s| s.parse().map_err(anyhow::Error::new))
        .collect::<Result<_>>()?;
    let p = load_pipeline(&a.pipeline, &user_sets)?;
    let (source, _sink) = ends(&p)?;
    let detectors: Vec<Detector> = if a.detector.is_empty() {
        match Detector::default_choice() {
            (Detector::Landmarks, _) => vec![Detector::Landmarks, Detector::Skin],
            (d, warning) => {
                if let Some(w) = warning {
                    eprintln!("mimic: warning: {w}");
                }
                vec![d]
            }
        }
    } else {
        a.detector.clone()
    };
    // Each detector's `--set`s, checked (models installed, a cascade given) before any run.
    let mut detector_sets = Vec::new();
    for &d in &detectors {
        let args = DetectorArgs {
            detector: Some(d),
            model: a.model,
            backend: None,
            detector_threads: None,
        };
        detector_sets.push((d, args.sets(&p)?));
    }
    let mode = a.mode.unwrap_or(p.mode);
    let transport = match (mode, a.transport) {
        (Mode::Processes, Some(TransportArg::Crossbeam)) => bail!(
            "--transport crossbeam connects threads of one process; use it with --mode threads (processes always use iceoryx2)"
        ),
        (_, Some(TransportArg::Iceoryx2)) => TransportKind::Iceoryx2,
        (_, Some(TransportArg::Crossbeam)) => TransportKind::Crossbeam,
        (_, None) => p.transport,
    };
    let transport_name = match (mode, transport) {
        (Mode::Processes, _) | (_, TransportKind::Iceoryx2) => "iceoryx2",
        (_, TransportKind::Crossbeam) => "crossbeam",
    };
    let total_s = a.seconds + a.warmup;
    let feed = feed(&a, &p, &source, total_s)?;
    let rates = if a.fps.is_empty() {
        match &feed {
            Feed::File { fps, .. } => vec![*fps],
            _ => vec![30.0],
        }
    } else {
        parse_rates(&a.fps)?
    };
    match &feed {
        Feed::Camera { .. } => {
            if let Some(f) = rates.iter().find(|f| f.fract() != 0.0 || **f < 1.0) {
                bail!("--fps {f}: a camera is asked for whole frames per second");
            }
        }
        Feed::File {
            path,
            fps: own,
            clip_s,
            ..
        } => {
            for f in &rates {
                let wanted = total_s * f / own;
                if *clip_s > 0.0 && wanted > clip_s + 1e-6 {
                    eprintln!(
                        "note: at {f} fps, {total_s} s needs {wanted:.1} s of {}, which has {clip_s:.1} s; that run is shorter",
                        path.display()
                    );
                }
            }
        }
        Feed::Synthetic { .. } => {}
    }
    // Outputs are checked before minutes of measuring, not after.
    let json = a.json.clone();
    let plot = a
        .plot
        .clone()
        .or_else(|| json.as_ref().map(|j| j.with_extension("png")));
    for f in json.iter().chain(plot.iter()) {
        check_writable(f)?;
    }
    if a.baseline {
        mimic::engine::sequential::check_linear(&p)
            .map_err(|e| anyhow::anyhow!("--baseline: {e}"))?;
    }

    let mode_name = match mode {
        Mode::Processes => "processes",
        Mode::Threads => "threads",
    };
    let node_cores: Vec<Option<usize>> = (0..p.nodes.len()).map(|i| cores.core_for(i)).collect();
    let label = feed.label(&p, &source);
    println!(
        "bench: {} | {label} | {} s measured after {} s warm-up | {mode_name} over {transport_name}{}",
        p.name,
        a.seconds,
        a.warmup,
        if cores.is_empty() {
            String::new()
        } else {
            format!(" | cores {cores}")
        }
    );
    let stalls = if a.probe > 0.0 {
        let st = mimic::app::bench::stall_probe(&cores.0, a.probe);
        for s in &st {
            println!(
                "machine pauses{}: {} over 1 ms, {} over 5 ms, {} over 10 ms in {} s of spinning; worst {:.1} ms",
                s.core.map(|c| format!(" on core {c}")).unwrap_or_default(),
                s.over_1ms,
                s.over_5ms,
                s.over_10ms,
                s.seconds,
                s.worst_us as f64 / 1000.0
            );
        }
        st
    } else {
        Vec::new()
    };
    let mut runs = Vec::new();
    // A failure (or Ctrl-C) part-way keeps the rates already measured.
    let mut failure: Option<anyhow::Error> = None;
    for (detector, dsets) in &detector_sets {
        for &fps in &rates {
            let warmup_frames = (a.warmup * fps).round() as u64;
            let mut sets = a.sets.clone();
            sets.extend(feed.sets(&p, &source, fps, total_s));
            sets.extend(dsets.iter().cloned());
            let detector = detector.name();
            let tuning = Tuning {
                mode: Some(mode),
                transport: Some(transport),
                warmup: warmup_frames,
                cores: cores.clone(),
                ..Tuning::default()
            };
            eprintln!("running {fps} fps for {total_s} s ({mode_name}, {detector} detector)...");
            let one = |t: &Tuning, mode: &str, transport: &str| -> Result<RunResult> {
                let ran = run_tuned(&a.pipeline, &sets, t)?;
                if mimic::engine::signals::requested() {
                    bail!("interrupted");
                }
                // A source that broke off (an unplugged camera) measured a shorter run.
                if let Some(f) = ran.failure() {
                    bail!("{fps} fps {mode}: {f}");
                }
                RunResult::from_nodes(
                    fps,
                    mode,
                    transport,
                    warmup_frames,
                    &ran.nodes,
                    &node_cores,
                    ran.wall_s,
                )
                .map(|r| RunResult {
                    detector: detector.to_string(),
                    ..r
                })
                .map_err(|e| anyhow::anyhow!("{fps} fps {mode}: {e}"))
            };
            let measure_once = || -> Result<RunResult> {
                let mut run = one(&tuning, mode_name, transport_name)?;
                if a.baseline {
                    eprintln!("running {fps} fps baselines: the single-thread floor, then threads over crossbeam-copy...");
                    let floor_cores = cores
                        .core_for(1)
                        .map(|c| CoreList(vec![c]))
                        .unwrap_or_default();
                    let floor = one(
                        &Tuning {
                            floor: true,
                            cores: floor_cores.clone(),
                            ..tuning.clone()
                        },
                        "floor",
                        "none",
                    )?;
                    let floor = RunResult {
                        stages: floor
                            .stages
                            .into_iter()
                            .map(|mut s| {
                                s.core = floor_cores.core_for(0);
                                s
                            })
                            .collect(),
                        ..floor
                    };
                    let copy = one(
                        &Tuning {
                            mode: Some(Mode::Threads),
                            copy: true,
                            ..tuning.clone()
                        },
                        "threads",
                        "crossbeam-copy",
                    )?;
                    run = run.with_baselines(vec![floor, copy]);
                }
                Ok(run)
            };
            let mut reps = Vec::new();
            for k in 0..a.repeat {
                if a.repeat > 1 {
                    eprintln!("repeat {} of {} at {fps} fps", k + 1, a.repeat);
                }
                match measure_once() {
                    Ok(r) => reps.push(r),
                    Err(e) => {
                        failure = Some(e);
                        break;
                    }
                }
            }
            // The repeats done so far count even if a later one failed.
            let Some(run) = RunResult::median_of(reps) else {
                break;
            };
            println!();
            println!(
            "== {fps} fps, {detector} detector, {mode_name} ({transport_name}): warm-up {warmup_frames} frames excluded"
        );
            print!("{}", run.table());
            print!("{}", run.baseline_table());
            runs.push(run);
            if failure.is_some() {
                break;
            }
        }
        if failure.is_some() {
            break;
        }
    }
    if runs.is_empty() {
        return Err(failure.unwrap_or_else(|| anyhow::anyhow!("nothing was measured")));
    }
    let (width, height) = feed.size();
    let measured = runs.len();
    let report = BenchReport {
        pipeline: p.path.display().to_string(),
        source: label,
        width,
        height,
        seconds: a.seconds,
        warmup_s: a.warmup,
        cores: cores.0.clone(),
        machine: Machine::this(),
        stalls,
        runs,
    };
    println!();
    println!(
        "machine: {} ({} cores allowed), {}",
        report.machine.cpu, report.machine.cores_allowed, report.machine.kernel
    );
    // A write error is reported along with a failed run, not instead of it.
    let mut write_errors = Vec::new();
    if let Some(j) = &json {
        match report.write_json(j) {
            Ok(()) => println!("json:    {}", j.display()),
            Err(e) => write_errors.push(e.to_string()),
        }
    }
    if let Some(f) = &plot {
        match mimic::output::figures::bench::write_plot(&report, f) {
            Ok(()) => println!("figure:  {}", f.display()),
            Err(e) => write_errors.push(e.to_string()),
        }
    }
    if !write_errors.is_empty() {
        let written = write_errors.join("; ");
        return Err(match failure {
            Some(e) => e.context(format!("{written}; and the run stopped early")),
            None => anyhow::anyhow!(written),
        });
    }
    if json.is_none() && plot.is_none() {
        println!("(--json F writes these numbers to F and the latency figure to F with .png)");
    }
    match failure {
        Some(e) => Err(e.context(format!(
            "stopped after {measured} of {} runs (the ones measured are reported above{})",
            rates.len() * detector_sets.len(),
            if json.is_some() {
                " and in the JSON"
            } else {
                ""
            }
        ))),
        None => Ok(()),
    }
}

/// Fails now if `path` could not be written later.
fn check_writable(path: &Path) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if !dir.is_dir() {
        std::fs::create_dir_all(&dir).with_context(|| {
            format!(
                "cannot write {}: cannot create {}",
                path.display(),
                dir.display()
            )
        })?;
    }
    if path.is_dir() {
        bail!("cannot write {}: it is a directory", path.display());
    }
    let probe = dir.join(format!(".mimic-bench-probe-{}", std::process::id()));
    std::fs::write(&probe, b"").with_context(|| format!("cannot write {}", path.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}
