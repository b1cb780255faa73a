//! The streaming engine's commands: `run`, `node` (a child of `run
//! --mode processes`), `mirror` and `record`.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::Args;

use super::detector::DetectorArgs;
use mimic::app::mirror::{self, MirrorError, MirrorJob, MirrorSource};
pub use mimic::app::run::Tuning;
use mimic::app::run::{self, Ran, RunJobError};
use mimic::engine::affinity::CoreList;
use mimic::engine::runtime::{self, LiveStatus};
use mimic::engine::{Mode, Override, Pipeline};
use mimic::stages::source::paced::SourceSpec;

/// Loads `builtin:NAME` or a pipeline file.
pub fn load_pipeline(spec: &str, sets: &[Override]) -> Result<Pipeline> {
    Ok(mimic::stages::registry::load(spec, sets)?)
}

fn parse_sets(sets: &[String]) -> Result<Vec<Override>> {
    Ok(run::parse_sets(sets)?)
}

/// `sets` followed by the `--set` lines that give the pipeline's detect
/// nodes the detector `d` asks for (or the default, resolved once here so
/// that no node has to, and the fallback warning appears once).
pub fn with_detector(spec: &str, mut sets: Vec<String>, d: &DetectorArgs) -> Result<Vec<String>> {
    let extra = detector_sets(spec, &sets, d)?;
    sets.extend(extra);
    Ok(sets)
}

/// The `--set` lines alone that [`with_detector`] adds.
pub fn detector_sets(spec: &str, sets: &[String], d: &DetectorArgs) -> Result<Vec<String>> {
    d.sets(&load_pipeline(spec, &parse_sets(sets)?)?)
}

/// The options `run` and `mirror` share: how the nodes run, which arm, the
/// live view and the detector.
#[derive(Args)]
pub struct LiveArgs {
    /// Run every node as a thread or as a supervised child process (default: the pipeline's own mode)
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// Arm file for the whole pipeline: workspace map, IK and serial (default: the built-in arm)
    #[arg(long, env = "MIMIC_ARM")]
    pub arm: Option<PathBuf>,
    /// Serve a live view of the run as a web page on ADDR (default 127.0.0.1:8080)
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = DEFAULT_VIEW)]
    pub view: Option<String>,
    #[command(flatten)]
    pub detector: DetectorArgs,
}

#[derive(Args)]
pub struct RunArgs {
    /// Pipeline file (or builtin:mirror, builtin:replay, builtin:record, builtin:bench)
    pub pipeline: String,
    /// Print the pipeline file (a built-in one: to copy and edit) instead of running it
    #[arg(long, conflicts_with_all = ["mode", "arm", "sets"])]
    pub print: bool,
    #[command(flatten)]
    pub live: LiveArgs,
    /// Override one node setting: NODE.KEY=VALUE (repeatable)
    #[arg(long = "set", value_name = "NODE.KEY=VALUE")]
    pub sets: Vec<String>,
}

#[derive(Args)]
pub struct NodeArgs {
    pub pipeline: String,
    #[arg(long = "set", value_name = "NODE.KEY=VALUE")]
    pub sets: Vec<String>,
    #[arg(long)]
    pub node: String,
    /// The run this node belongs to (names its services)
    #[arg(long)]
    pub run: String,
    #[arg(long)]
    pub report: PathBuf,
    /// Messages before service time and latency are recorded
    #[arg(long, default_value_t = 0)]
    pub warmup: u64,
    /// Cores the pipeline's nodes are pinned to (this node takes its share)
    #[arg(long)]
    pub cores: Option<CoreList>,
    /// How often this node was restarted before (its rows say so)
    #[arg(long, default_value_t = 0)]
    pub restart: u32,
}

/// Runs a pipeline in its mode (`app::run`), the run's own error kept
/// as a [`runtime::RunError`] for the fronts to put in the user's terms.
pub fn run_tuned(spec: &str, sets: &[String], tuning: &Tuning) -> Result<Ran> {
    run::run(spec, sets, tuning).map_err(|e| match e {
        RunJobError::Run(r) => anyhow::Error::new(r),
        other => other.into(),
    })
}

/// [`run_tuned`] in the pipeline's mode (or `mode`), with a live status.
pub fn run_pipeline(
    spec: &str,
    sets: &[String],
    mode: Option<Mode>,
    status: Option<Arc<LiveStatus>>,
) -> Result<Ran> {
    run_tuned(
        spec,
        sets,
        &Tuning {
            mode,
            status,
            ..Tuning::default()
        },
    )
}

/// Prints the per-node table and the sink's latency.
pub fn print_run(r: &Ran) {
    for note in r.nodes.iter().filter_map(|n| n.note.as_ref()) {
        println!("{note}");
    }
    println!(
        "{:<10} {:<15} {:>8} {:>8} {:>8} {:>9} {:>9} {:>9}",
        "node", "stage", "in", "out", "dropped", "p50 us", "p99 us", "max us"
    );
    for n in &r.nodes {
        println!(
            "{:<10} {:<15} {:>8} {:>8} {:>8} {:>9} {:>9} {:>9}{}",
            n.id,
            n.stage,
            n.received,
            n.sent,
            n.dropped,
            n.service_us.p50,
            n.service_us.p99,
            n.service_us.max,
            if n.restarts > 0 {
                format!("  ({} restarts)", n.restarts)
            } else {
                String::new()
            }
        );
    }
    for n in &r.nodes {
        if let Some(l) = n.latency_us {
            println!(
                "end to end       {} commands; latency p50 {} us, p99 {} us, max {} us (capture -> command handed to the sink); smoother lag {} frames",
                n.commands.unwrap_or(0),
                l.p50,
                l.p99,
                l.max,
                n.lag_frames.unwrap_or(0)
            );
            if let Some(t) = &n.trajectory {
                println!("trajectory       {t}/trajectory.csv");
            }
        }
        if let Some(s) = &n.summary {
            print!("{s}");
        }
    }
    println!("wall time        {:.2} s", r.wall_s);
}

pub fn cmd_run(a: RunArgs) -> Result<()> {
    if a.print {
        return super::pipeline_file::print(&a.pipeline);
    }
    let mut sets: Vec<String> = arm_set(a.live.arm.as_deref())?.into_iter().collect();
    sets.extend(view_set(a.live.view.as_deref())?);
    sets.extend(a.sets.iter().cloned());
    let sets = with_detector(&a.pipeline, sets, &a.live.detector)?;
    let status = Arc::new(LiveStatus::default());
    let r = {
        let _line = live_status_line("run", status.clone());
        run_pipeline(&a.pipeline, &sets, a.live.mode, Some(status)).map_err(|e| {
            match e.downcast::<runtime::RunError>() {
                Ok(runtime::RunError::Stopped(_)) => {
                    super::exit::Interrupted("stopped before the end".into()).into()
                }
                Ok(r) => r.into(),
                Err(e) => e,
            }
        })?
    };
    print_run(&r);
    if let Some(f) = r.failure() {
        bail!("{f}");
    }
    Ok(())
}

/// One node of a processes-mode pipeline (started by the supervisor).
pub fn cmd_node(a: NodeArgs) -> Result<()> {
    run::child(&run::ChildJob {
        pipeline: a.pipeline,
        sets: a.sets,
        node: a.node,
        run: a.run,
        report: a.report,
        warmup: a.warmup,
        cores: a.cores.unwrap_or_default(),
        restart: a.restart,
    })?;
    Ok(())
}

#[derive(Args)]
pub struct MirrorArgs {
    /// Play this video file as if it were the camera (paced at its frame rate)
    #[arg(long, conflicts_with = "device")]
    pub source: Option<PathBuf>,
    /// Camera device
    #[arg(long, default_value = "/dev/video0")]
    pub device: String,
    /// Serial port of the arm; without it, a dry run
    #[arg(long, env = "MIMIC_SERIAL")]
    pub serial: Option<String>,
    #[arg(long, default_value_t = 115_200)]
    pub baud: u32,
    /// Write DIR/trajectory.csv as it goes (replay's columns plus capture_ns,emit_ns,latency_us,emit_frame,run,restart)
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace DIR even if mimic did not write it (everything in it is lost)
    #[arg(long, requires = "out")]
    pub force: bool,
    /// Stop after this many seconds (default: until Ctrl-C, or the end of --source)
    #[arg(long, value_parser = super::values::positive, allow_negative_numbers = true)]
    pub seconds: Option<f64>,
    #[command(flatten)]
    pub live: LiveArgs,
    /// Override one node setting of pipelines/mirror.toml (repeatable)
    #[arg(long = "set", value_name = "NODE.KEY=VALUE")]
    pub sets: Vec<String>,
}

pub fn cmd_mirror(a: MirrorArgs) -> Result<()> {
    if let Some(port) = &a.serial {
        mimic::arm::serial::check_port(port)?;
    }
    if let Some(f) = &a.live.arm {
        // Read it now: a bad arm file is an error before anything starts.
        mimic::arm::Arm::load(f)?;
    }
    let mut job = MirrorJob {
        source: match &a.source {
            Some(f) => MirrorSource::File(f.clone()),
            None => MirrorSource::Camera(a.device.clone()),
        },
        seconds: a.seconds,
        serial: a.serial.clone().map(|p| (p, a.baud)),
        out: a.out.clone(),
        force: a.force,
        arm: a.live.arm.clone(),
        sets: Vec::new(),
    };
    job.sets.extend(view_set(a.live.view.as_deref())?);
    job.sets.extend(a.sets.iter().cloned());
    let detector = detector_sets("builtin:mirror", &job.sets()?, &a.live.detector)?;
    job.sets.extend(detector);
    let status = Arc::new(LiveStatus::default());
    let r = {
        let _line = live_status_line("mirror", status.clone());
        let tuning = Tuning {
            mode: a.live.mode,
            status: Some(status),
            ..Tuning::default()
        };
        mirror::mirror(&job, &tuning).map_err(|e| user_terms(e, &a))?
    };
    print_run(&r);
    match job.verdict(&r) {
        Err(e @ MirrorError::NoCommand { .. }) => {
            bail!("{e}; {}", super::errors::NO_HAND_HINT)
        }
        other => Ok(other?),
    }
}

/// A mirror's error without the pipeline's node ids (the messages name the
/// camera, the file or the port themselves).
fn user_terms(e: MirrorError, a: &MirrorArgs) -> anyhow::Error {
    match e {
        MirrorError::Run(RunJobError::Run(r)) => {
            let source = a.source.as_ref().map(|f| f.display().to_string());
            super::errors::run(r, &|node| match node {
                "source" => source.clone(),
                _ => None,
            })
        }
        other => other.into(),
    }
}

/// The status line of a live run: frames in and commands out per second,
/// the hand, the joint angles, the latency and the drops; what start-up is
/// doing while it starts.
pub fn live_status_line(what: &str, st: Arc<LiveStatus>) -> super::term::Status {
    let mut last = (std::time::Instant::now(), 0u64, 0u64);
    super::term::Status::start(what, move || {
        if let Some(p) = st.phase() {
            return p;
        }
        let (frames, commands) = (
            st.frames_in.load(Ordering::Relaxed),
            st.commands_out.load(Ordering::Relaxed),
        );
        let dt = last.0.elapsed().as_secs_f64().max(1e-3);
        let (fin, fout) = (
            (frames - last.1.min(frames)) as f64 / dt,
            (commands - last.2.min(commands)) as f64 / dt,
        );
        last = (std::time::Instant::now(), frames, commands);
        if frames == 0 && commands == 0 {
            return "waiting for the first frame".into();
        }
        let hand = if st.hand.load(Ordering::Relaxed) {
            format!(
                "hand found {:.2}",
                st.confidence_milli.load(Ordering::Relaxed) as f64 / 1000.0
            )
        } else {
            "hand lost      ".into()
        };
        let [t1, t2] = [0, 1].map(|j| st.theta_centideg[j].load(Ordering::Relaxed) as f64 / 100.0);
        format!(
            "in {fin:5.1} fps  out {fout:5.1} fps  {hand}  θ1 {t1:7.1}°  θ2 {t2:7.1}°  e2e {:5.1} ms  drops {}",
            st.latency_us.load(Ordering::Relaxed) as f64 / 1000.0,
            st.dropped.load(Ordering::Relaxed)
        )
    })
}

use mimic::engine::builtin::toml_str;

/// Where `--view` without an address serves.
pub const DEFAULT_VIEW: &str = "127.0.0.1:8080";

/// `--view ADDR` as the override that attaches a view node
/// (`view.addr=…`). The address is checked and bound once now, so a bad
/// address or a port in use is an error before anything starts.
pub fn view_set(view: Option<&str>) -> Result<Option<String>> {
    let Some(addr) = view else { return Ok(None) };
    let parsed: std::net::SocketAddr = addr.parse().map_err(|_| {
        anyhow::anyhow!("--view {addr:?} is not an address and port like {DEFAULT_VIEW}")
    })?;
    let probe = std::net::TcpListener::bind(parsed).map_err(|e| {
        let hint = match e.kind() {
            std::io::ErrorKind::AddrInUse => {
                " (another program, or another mimic --view, uses that port: pass --view HOST:PORT)"
            }
            std::io::ErrorKind::AddrNotAvailable => {
                " (no interface of this machine has that address)"
            }
            _ => "",
        };
        anyhow::anyhow!("--view {parsed}: cannot listen: {e}{hint}")
    })?;
    drop(probe);
    if mimic::stages::view::is_exposed(&parsed) {
        eprintln!("mimic: warning: --view {parsed} is reachable from the network: anyone who can reach it sees the camera");
    }
    eprintln!("mimic: live view on http://{parsed}/");
    Ok(Some(format!(
        "{}.addr={}",
        mimic::stages::registry::VIEW_NODE,
        toml_str(addr)
    )))
}

/// `--arm FILE` as the pipeline-wide override (`arm.file=…`).
pub fn arm_set(arm: Option<&std::path::Path>) -> Result<Option<String>> {
    let Some(f) = arm else { return Ok(None) };
    // Read it now: a bad arm file is an error before anything starts.
    mimic::arm::Arm::load(f)?;
    let (node, key) = mimic::engine::config::ARM_OVERRIDE;
    Ok(Some(format!(
        "{node}.{key}={}",
        mimic::app::replay::path_text(f, "arm file")?
    )))
}

/// A camera's pixel format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PixelFormat {
    /// YUYV if the camera offers it, else MJPEG
    Auto,
    Yuyv,
    Mjpeg,
}

#[derive(Args)]
pub struct RecordArgs {
    /// Camera device
    #[arg(long, default_value = "/dev/video0")]
    pub device: String,
    /// Record from this file (played in real time) instead of the camera
    #[arg(long, conflicts_with_all = ["device", "size", "fps", "format"])]
    pub source: Option<PathBuf>,
    /// Seconds to record (Ctrl-C ends it earlier and keeps what was recorded)
    #[arg(long, default_value_t = 10.0, value_parser = super::values::positive, allow_negative_numbers = true)]
    pub seconds: f64,
    /// Seconds of countdown before recording starts (on the terminal; with --view, on the page too)
    #[arg(long, default_value_t = 3)]
    pub countdown: u32,
    /// Frame size WIDTHxHEIGHT asked of the camera
    #[arg(long, default_value = "640x480")]
    pub size: super::values::Size,
    /// Frame rate asked of the camera
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..=240))]
    pub fps: u32,
    /// Camera pixel format
    #[arg(long, value_enum, default_value = "auto")]
    pub format: PixelFormat,
    /// The video file to write (its directory is made)
    #[arg(long)]
    pub out: PathBuf,
    /// Serve a live view on ADDR (default 127.0.0.1:8080): the camera, the countdown
    /// (shown, not recorded) and a recording indicator
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = DEFAULT_VIEW)]
    pub view: Option<String>,
}

/// `record --view`: the recording as a pipeline (`pipelines/record.toml`),
/// source → record sink, with the view node on the same frames and the
/// recorder's status. The countdown runs on the live frames: they are
/// shown, not written.
fn record_with_view(a: &RecordArgs, source: SourceSpec, view: &str) -> Result<()> {
    if let Some(src) = a.source.as_ref().filter(|s| !s.exists()) {
        return Err(mimic::stages::source::file::SourceError::NotFound(src.clone()).into());
    }
    let view = view_set(Some(view))?.context("the view's address")?;
    let job = mimic::app::record::RecordJob {
        source,
        out: a.out.clone(),
        seconds: a.seconds,
        countdown_s: f64::from(a.countdown),
        view: view.parse()?,
    };
    let status = Arc::new(LiveStatus::default());
    let result = {
        let _line = live_status_line("record", status.clone());
        mimic::app::record::record(&job, Some(status))
    };
    let source = a.source.as_ref().map(|f| f.display().to_string());
    let out = a.out.display().to_string();
    let (reports, r) = result.map_err(|e| match e {
        mimic::app::record::RecordError::Run(e) => super::errors::run(e, &|node| match node {
            "source" => source.clone(),
            "record" => Some(out.clone()),
            _ => None,
        }),
        other => other.into(),
    })?;
    let note = reports.iter().find_map(|n| n.note.as_deref());
    let failure = reports.iter().find_map(|n| n.failure.as_deref());
    end_recording(note, &r, failure)
}

/// Prints what the source said and what was recorded; an error if a node
/// failed or Ctrl-C stopped it (the frames before stay in the file).
fn end_recording(
    note: Option<&str>,
    r: &mimic::stages::source::record::Recorded,
    failure: Option<&str>,
) -> Result<()> {
    if let Some(note) = note {
        println!("{note}");
    }
    print_recorded(r);
    let kept = format!("the {} frames before are in {}", r.frames, r.path.display());
    if let Some(f) = failure {
        bail!("{f}; {kept}");
    }
    if mimic::engine::signals::requested() {
        return Err(super::exit::Interrupted(kept).into());
    }
    Ok(())
}

fn print_recorded(r: &mimic::stages::source::record::Recorded) {
    let repeated = if r.repeated > 0 {
        format!(
            ", {} of them repeated for frames the camera lost",
            r.repeated
        )
    } else {
        String::new()
    };
    println!(
        "recorded {} frames ({}x{}, {:.2} fps{repeated}) to {}",
        r.frames,
        r.width,
        r.height,
        r.fps,
        r.path.display()
    );
    println!("next: mimic replay {} --from S --to S", r.path.display());
}

pub fn cmd_record(a: RecordArgs) -> Result<()> {
    let spec = match &a.source {
        Some(p) => SourceSpec::File {
            path: p.clone(),
            realtime: true,
            trim: mimic::stages::source::file::Trim::default(),
            fps: None,
        },
        None => SourceSpec::Camera(mimic::stages::source::camera::CameraRequest {
            device: a.device.clone().into(),
            width: a.size.width,
            height: a.size.height,
            fps: a.fps,
            format: match a.format {
                PixelFormat::Auto => "auto",
                PixelFormat::Yuyv => "yuyv",
                PixelFormat::Mjpeg => "mjpeg",
            }
            .into(),
        }),
    };
    if let Some(view) = &a.view {
        return record_with_view(&a, spec, view);
    }
    for k in (1..=a.countdown).rev() {
        eprint!("recording in {k}... ");
        for _ in 0..20 {
            if mimic::engine::signals::requested() {
                eprintln!();
                return Err(super::exit::Interrupted("nothing recorded".into()).into());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    if a.countdown > 0 {
        eprintln!("go");
    }
    // Frames are counted, seconds shown.
    let bar = super::term::bar(1, "frames", "record");
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{msg:>8}} [{{bar:40}}] {{prefix}} of {:.1} s",
            a.seconds
        ))
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let mut on_frame = |p: &mimic::stages::source::record::Progress| {
        bar.set_length(p.limit.max(1));
        bar.set_position(p.frames);
        bar.set_prefix(format!("{:.1}", p.frames as f64 / p.fps.max(1e-9)));
        bar.set_message(if p.repeated > 0 {
            format!("record ({} repeated)", p.repeated)
        } else {
            "record".to_string()
        });
        if mimic::engine::signals::requested() {
            std::ops::ControlFlow::Break(())
        } else {
            std::ops::ControlFlow::Continue(())
        }
    };
    let r = mimic::stages::source::record::record(&spec, a.seconds, &a.out, &mut on_frame);
    bar.finish_and_clear();
    let r = r?;
    end_recording(r.source.as_deref(), &r, None)
}
