//! `mimic`: teach a 2-link servo arm a movement by showing it to a webcam.

mod cli;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};

use mimic::app::demo::{Demo, DemoError, DemoJob};
use mimic::app::replay::{self, ReplayJob};
use mimic::arm::Arm;
use mimic::plan::{self, PlanConfig, Summary};
use mimic::stages::outlier::Statistic;
use mimic::stages::smooth::spline::Lambda;
use mimic::stages::source::file::{quiet_opencv_logs, Trim};
use mimic::stages::workspace::Workspace;
use mimic::synth::{self, Motion, SynthConfig};

#[derive(Parser)]
#[command(
    name = "mimic",
    version,
    about = "Teach a 2-link servo arm a movement by showing it to a webcam",
    after_help = "\
Examples:
  mimic demo                                  learn a synthetic wave, report the accuracy
  mimic record --out wave.mp4 --seconds 8     record yourself with the webcam
  mimic replay wave.mp4 --from 1 --to 7       learn it: runs/wave/trajectory.csv and figures
  mimic replay wave.mp4 --serial /dev/ttyACM0 --name wave
  mimic play wave --serial /dev/ttyACM0       play a saved movement again
  mimic mirror --serial /dev/ttyACM0          the arm follows your hand, live

Environment: MIMIC_ARM (--arm), MIMIC_SERIAL (--serial), MIMIC_LIBRARY,
RUST_LOG or MIMIC_LOG (log filter, e.g. info or mimic=debug), NO_COLOR.
Exit status: 0 done, 1 error, 2 bad command line, 130 interrupted (Ctrl-C)."
)]
struct Cli {
    /// More log output (-v info, -vv debug, -vvv trace); RUST_LOG overrides
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// Only errors: no warnings, progress bars or status lines
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Learn a movement from a recorded video: detections, smooth path, joint angles, servo pulses, figures
    #[command(after_help = "\
Examples:
  mimic replay wave.mp4                          results in runs/wave/
  mimic replay wave.mp4 --from 1.5 --to 8 --render
  mimic replay wave.mp4 --serial /dev/ttyACM0    and play it on the arm
  mimic replay wave.mp4 --name wave              save it: mimic play wave")]
    Replay(ReplayArgs),
    /// Render a built-in synthetic demonstration, replay it and report accuracy against its ground truth
    #[command(after_help = "\
Examples:
  mimic demo
  mimic demo --motion figure8 --seconds 10 --render --out runs/f8")]
    Demo(DemoArgs),
    /// Render a synthetic demonstration video with exact ground truth (F.mp4 + F.truth.csv)
    #[command(after_help = "\
Examples:
  mimic synth --out clips/wave.mp4
  mimic synth --motion circle --size 1280x720 --face --out circle.mp4")]
    Synth(SynthArgs),
    /// Mirror the camera (or a file played as if it were the camera) on the arm, live
    #[command(after_help = "\
Examples:
  mimic mirror                                   /dev/video0, dry run (no arm)
  mimic mirror --serial /dev/ttyACM0 --out runs/live
  mimic mirror --source wave.mp4                 a file played as if it were the camera
  mimic mirror --mode processes --seconds 30")]
    Mirror(cli::engine::MirrorArgs),
    /// Run a pipeline file (threads or supervised processes)
    #[command(after_help = "\
Examples:
  mimic run builtin:mirror --print > my.toml     start your own from a built-in one
  mimic run my.toml --mode processes --set serial.port=/dev/ttyACM0
  mimic check my.toml                            validate it first")]
    Run(cli::engine::RunArgs),
    /// Validate a pipeline file and print its graph: nodes, message types, queue policies
    #[command(after_help = "\
Examples:
  mimic check pipelines/mirror.toml
  mimic check builtin:replay")]
    Check(cli::pipeline_file::CheckArgs),
    /// Write a pipeline's graph as Graphviz dot or Mermaid
    #[command(after_help = "\
Examples:
  mimic graph pipelines/mirror.toml | dot -Tsvg > mirror.svg
  mimic graph builtin:replay --format mermaid")]
    Graph(cli::pipeline_file::GraphArgs),
    /// Measure latency: per-stage service times and end to end, at one or more frame rates
    #[command(after_help = "\
Examples:
  mimic bench                                    synthetic 640x480 source, 30 fps, 10 s, one process per stage
  mimic bench --fps 30,60,120 --mode processes --cores 0,1 --baseline --repeat 3 --json bench.json
  mimic bench --detector skin --source wave.mp4 --plot bench.png")]
    Bench(cli::bench::BenchArgs),
    /// Record a demonstration from the camera (or a file source) to a video file
    #[command(after_help = "\
Examples:
  mimic record --out wave.mp4                    10 s from /dev/video0 after a 3 s countdown
  mimic record --out wave.mp4 --seconds 20 --size 1280x720 --fps 30
  Ctrl-C ends the recording early; the file keeps what was recorded.")]
    Record(cli::engine::RecordArgs),
    /// One node of a processes-mode pipeline (started by `mimic run`)
    #[command(hide = true)]
    Node(cli::engine::NodeArgs),
    /// List serial ports (where the arm's Arduino appears)
    #[command(after_help = "\
Examples:
  mimic ports                                    then: mimic jog --serial /dev/ttyACM0 ...")]
    Ports,
    /// Accuracy of a trajectory against a per-frame reference hand position
    #[command(after_help = "\
Examples:
  mimic eval runs/clip/trajectory.csv clip.hand.csv
  mimic eval runs/live/trajectory.csv clip.hand.csv --at emit    a live run, at the frame of each command
  mimic eval runs/clip/trajectory.csv clip.hand.csv --points raw --json")]
    Eval(EvalArgs),
    /// Show the installed hand-landmark models and onnxruntime, and check them
    #[command(after_help = "\
Examples:
  mimic models                                   what is installed, where, and its checksums
  ./setup.sh                                     installs them (again) when one is missing or damaged")]
    Models,
    /// Play a learned movement (a saved name, or a trajectory.csv) on the arm again
    #[command(after_help = "\
Examples:
  mimic play wave --serial /dev/ttyACM0
  mimic play runs/wave/trajectory.csv --speed 0.5 --loop 3")]
    Play(cli::arm_link::PlayArgs),
    /// List the movements saved with `replay --name` (name, duration, date, source)
    #[command(after_help = "\
Examples:
  mimic list
  mimic list --library /media/usb/movements")]
    List {
        /// Movement library (default: $MIMIC_LIBRARY, else ~/.local/share/mimic/movements)
        #[arg(long)]
        library: Option<PathBuf>,
    },
    /// Move the arm to one pose (θ1, θ2 in degrees) at the arm file's approach speed
    #[command(after_help = "\
Examples:
  mimic jog --serial /dev/ttyACM0 --theta1 60 --theta2 0
  mimic jog --serial /dev/ttyACM0 --theta1 90 --theta2 45 --arm my-calibrated.toml")]
    Jog(cli::arm_link::JogArgs),
    /// Find the servos' calibration by moving each joint from the terminal and marking 0°, 90° and its limits
    #[command(after_help = "\
Examples:
  mimic calibrate --serial /dev/ttyACM0 --arm my.toml --out my-calibrated.toml")]
    Calibrate(cli::calibrate::CalibrateArgs),
    /// Print the effective arm (built-in default or --arm FILE) and its workspace
    #[command(after_help = "\
Examples:
  mimic arm
  mimic arm --arm arms/my.toml                   check an arm file before using it")]
    Arm {
        /// Arm file (TOML); the built-in default when absent
        #[arg(long, env = "MIMIC_ARM")]
        arm: Option<PathBuf>,
    },
    /// Print a shell completion script
    #[command(after_help = "\
Examples:
  mimic completions bash > ~/.local/share/bash-completion/completions/mimic
  mimic completions zsh > ~/.zfunc/_mimic
  mimic completions fish > ~/.config/fish/completions/mimic.fish")]
    Completions { shell: clap_complete::Shell },
}

#[derive(Args, Clone)]
struct PlanArgs {
    /// Arm file (TOML); the built-in default when absent
    #[arg(long, env = "MIMIC_ARM")]
    arm: Option<PathBuf>,
    /// Viola-Jones cascade XML used as the static detector instead of skin colour
    #[arg(long)]
    cascade: Option<PathBuf>,
    /// Outlier statistic of the link-distance rule
    #[arg(long, value_enum, default_value = "mean-std")]
    outliers: Statistic,
    /// Threshold multiplier of the link-distance rule (the paper's 2)
    #[arg(long, default_value_t = 2.0, value_parser = cli::values::positive, allow_negative_numbers = true)]
    k: f64,
    /// Smoothing parameter λ of the splines, > 0 (default: chosen by generalised cross-validation)
    #[arg(long, value_parser = cli::values::positive, allow_negative_numbers = true)]
    lambda: Option<f64>,
    /// Also write DIR/overlay.mp4 (video with detections, path and the drawn arm)
    #[arg(long)]
    render: bool,
    #[command(flatten)]
    detector: cli::detector::DetectorArgs,
}

#[derive(Args)]
struct ReplayArgs {
    /// The demonstration video (any file FFmpeg can read)
    video: PathBuf,
    /// Start of the demonstration in the video (seconds)
    #[arg(long, allow_negative_numbers = true, value_parser = cli::values::finite)]
    from: Option<f64>,
    /// End of the demonstration in the video (seconds)
    #[arg(long, allow_negative_numbers = true, value_parser = cli::values::finite)]
    to: Option<f64>,
    /// Output directory (default: runs/<video name>)
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace the output directory even if mimic did not write it (everything in it is lost);
    /// with --serial, also send a plan that had to be slowed down more than 4x to stay within
    /// the arm's joint limits
    #[arg(long)]
    force: bool,
    /// Execute the learned movement on the arm at this serial port
    #[arg(long, env = "MIMIC_SERIAL")]
    serial: Option<String>,
    #[arg(long, default_value_t = mimic::arm::serial::DEFAULT_BAUD)]
    baud: u32,
    /// With --serial: at the end, hold the last pose instead of returning to the arm file's rest_deg
    #[arg(long, requires = "serial")]
    no_rest: bool,
    /// Also save the learned movement under this name in the movement library (`mimic list`, `mimic play NAME`)
    #[arg(long)]
    name: Option<String>,
    /// Movement library (default: $MIMIC_LIBRARY, else ~/.local/share/mimic/movements)
    #[arg(long)]
    library: Option<PathBuf>,
    /// With --name: overwrite a saved movement of that name
    #[arg(long, requires = "name")]
    replace: bool,
    #[command(flatten)]
    plan: PlanArgs,
}

/// The synthetic clip `demo` and `synth` render.
#[derive(Args)]
struct ClipArgs {
    /// Motion of the palm centre
    #[arg(long, value_enum, default_value = "wave")]
    motion: Motion,
    /// Length of the clip (seconds)
    #[arg(long, default_value_t = 6.0, value_parser = cli::values::positive, allow_negative_numbers = true)]
    seconds: f64,
    /// Seed of the rendering's noise and jitter
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[derive(Args)]
struct DemoArgs {
    #[command(flatten)]
    clip: ClipArgs,
    /// Output directory
    #[arg(long, default_value = "runs/demo")]
    out: PathBuf,
    /// Replace the output directory even if mimic did not write it (everything in it is lost)
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    plan: PlanArgs,
}

#[derive(Args)]
struct EvalArgs {
    /// A trajectory.csv written by replay, demo or mirror --out
    trajectory: PathBuf,
    /// Reference positions: frame,t_s,cx,cy,found (e.g. ../shared/data/dev/NAME.hand.csv)
    reference: PathBuf,
    /// Frame size WIDTHxHEIGHT (default: from summary.json beside the trajectory)
    #[arg(long)]
    size: Option<cli::values::Size>,
    /// Which points to evaluate
    #[arg(long, value_enum, default_value = "smooth")]
    points: mimic::eval::Points,
    /// Compare with the reference at the point's frame or at the frame that emitted it
    #[arg(long, value_enum, default_value = "auto")]
    at: mimic::eval::At,
    /// Print the report as JSON
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct SynthArgs {
    #[command(flatten)]
    clip: ClipArgs,
    /// Frame rate
    #[arg(long, default_value_t = 30.0, value_parser = cli::values::positive, allow_negative_numbers = true)]
    fps: f64,
    /// Frame size WIDTHxHEIGHT
    #[arg(long, default_value = "640x480")]
    size: cli::values::Size,
    /// Draw a face-like distractor near the top
    #[arg(long)]
    face: bool,
    /// Output video (the truth goes to <name>.truth.csv beside it)
    #[arg(long)]
    out: PathBuf,
}

fn main() -> ExitCode {
    // Before anything else: from here on the first Ctrl-C is a clean stop.
    mimic::engine::signals::install();
    cli::exit::quiet_broken_pipe();
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => return cli::exit::usage(e),
    };
    cli::term::init(cli.verbose, cli.quiet);
    quiet_opencv_logs();
    // A node of processes mode is stopped by its supervisor's SIGTERM as
    // its normal end: its status is its own outcome, not "interrupted".
    if let Command::Node(a) = cli.command {
        let status = match cli::engine::cmd_node(a) {
            Ok(()) => 0,
            Err(e) => {
                eprintln!("mimic: error: {}", cli::exit::one_line(&e));
                1
            }
        };
        cli::exit::now(status);
    }
    let command = cli.command;
    let status = cli::exit::finish(std::panic::catch_unwind(std::panic::AssertUnwindSafe(
        || dispatch(command),
    )));
    cli::exit::now(status)
}

fn dispatch(command: Command) -> Result<()> {
    match command {
        Command::Replay(a) => cmd_replay(a),
        Command::Demo(a) => cmd_demo(a),
        Command::Synth(a) => cmd_synth(a),
        Command::Arm { arm } => cmd_arm(arm.as_deref()),
        Command::Mirror(a) => cli::engine::cmd_mirror(a),
        Command::Ports => cli::arm_link::cmd_ports(),
        Command::Eval(a) => cmd_eval(a),
        Command::Models => cli::detector::cmd_models(),
        Command::Play(a) => cli::arm_link::cmd_play(a),
        Command::List { library } => cli::arm_link::cmd_list(library.as_deref()),
        Command::Jog(a) => cli::arm_link::cmd_jog(a),
        Command::Calibrate(a) => cli::calibrate::cmd_calibrate(a),
        Command::Run(a) => cli::engine::cmd_run(a),
        Command::Check(a) => cli::pipeline_file::cmd_check(a),
        Command::Graph(a) => cli::pipeline_file::cmd_graph(a),
        Command::Record(a) => cli::engine::cmd_record(a),
        Command::Bench(a) => cli::bench::cmd_bench(a),
        Command::Node(a) => cli::engine::cmd_node(a),
        Command::Completions { shell } => {
            use clap::CommandFactory;
            use std::io::Write as _;
            let mut script = Vec::new();
            clap_complete::generate(shell, &mut Cli::command(), "mimic", &mut script);
            match std::io::stdout().write_all(&script) {
                // The reader went away (`| head`): not an error.
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
                r => Ok(r.context("writing the completion script")?),
            }
        }
    }
}

fn plan_config(a: &PlanArgs) -> PlanConfig {
    // --k and --lambda are positive: their value parsers saw to it.
    let lambda = match a.lambda {
        None => Lambda::Gcv,
        Some(l) => Lambda::Fixed(l),
    };
    PlanConfig {
        statistic: a.outliers,
        k: a.k,
        lambda,
        ..PlanConfig::default()
    }
}

/// The replay of `video` into `out` with the command line's settings.
fn replay_job(
    video: &Path,
    trim: Trim,
    out: &Path,
    a: &PlanArgs,
    force: bool,
) -> Result<ReplayJob> {
    let cfg = plan_config(a);
    Ok(ReplayJob {
        video: video.to_path_buf(),
        trim,
        out: out.to_path_buf(),
        arm: a.arm.clone(),
        cascade: a.cascade.clone(),
        outliers: Some(cfg.statistic),
        k: Some(cfg.k),
        lambda: a.lambda,
        render: a.render,
        detector: Some(a.detector.resolve(a.cascade.is_some())?),
        model: a.detector.model,
        backend: a.detector.backend,
        detector_threads: a.detector.detector_threads,
        force,
        ..ReplayJob::default()
    })
}

/// Runs `job` with a progress bar.
fn run_replay(job: &ReplayJob) -> Result<Summary> {
    let expected = mimic::stages::source::file::VideoSource::open(&job.video, job.trim)
        .map(|s| s.info().frame_count)
        .unwrap_or(0);
    let (progress, bar) = cli::term::replay_progress(expected);
    let summary = replay::replay(job, Some(progress));
    bar.finish_and_clear();
    summary.map_err(|e| cli::errors::replay(e, &job.video, &job.out))
}

fn print_summary(s: &Summary) {
    print!("{}", plan::summary_text(s));
}

fn cmd_replay(a: ReplayArgs) -> Result<()> {
    let out = match a.out {
        Some(o) => o,
        None => {
            let stem = a
                .video
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "replay".into());
            PathBuf::from("runs").join(stem)
        }
    };
    // The arm's port is checked before the long work, not after it.
    if let Some(port) = &a.serial {
        mimic::arm::serial::check_port(port)?;
    }
    let trim = Trim {
        from_s: a.from,
        to_s: a.to,
    };
    // A name is checked, and the library made ready, before any work: a
    // taken name or an unwritable library costs nothing and writes nothing.
    let library = mimic::library::Library::new(a.library.as_deref());
    let saving = match &a.name {
        Some(name) => Some((name.clone(), library.prepare(name, a.replace)?)),
        None => None,
    };
    let summary = run_replay(&replay_job(&a.video, trim, &out, &a.plan, a.force)?)?;
    print_summary(&summary);
    if let Some((name, staged)) = saving {
        let arm = Arm::load_or_default(a.plan.arm.as_deref())?;
        let movement = replay::movement(&name, &a.video, trim, &arm, &summary);
        let e = library.save(staged, &summary.out_dir, &arm, &movement)?;
        println!(
            "saved as         {name} ({}; mimic play {name} --serial PORT)",
            e.dir.display()
        );
    }
    if let Some(port) = &a.serial {
        let timing = &summary.plan.timing;
        if !timing.sendable() && !a.force {
            bail!(
                "not sent to the arm: the movement is {} to keep the joints within the arm file's \
                 speed and acceleration limits, more than x{} (unrecognisably slow); the plan is in {}, \
                 --force sends it anyway",
                timing.scaling,
                plan::PlanTiming::MAX_SEND_FACTOR,
                summary.out_dir.display()
            );
        }
        // The plan held in memory, through the same playback as `mimic play`.
        let arm = Arm::load_or_default(a.plan.arm.as_deref())?;
        let commands = mimic::arm::playback::commands_of(&summary.plan.rows);
        cli::arm_link::play_on_arm("the replay", &commands, &arm, port, a.baud, 1.0, !a.no_rest)?;
    }
    Ok(())
}

fn cmd_demo(a: DemoArgs) -> Result<()> {
    let clip = SynthConfig {
        motion: a.clip.motion,
        seconds: a.clip.seconds,
        seed: a.clip.seed,
        ..SynthConfig::default()
    };
    let job = DemoJob {
        clip,
        replay: replay_job(Path::new(""), Trim::default(), &a.out, &a.plan, a.force)?,
    };
    let mut demo = Demo::new(job)?;
    println!(
        "rendering a {:.0} s {} demonstration (seed {}) ...",
        a.clip.seconds,
        a.clip.motion.name(),
        a.clip.seed
    );
    demo.render()?;
    let (progress, bar) = cli::term::replay_progress(demo.frames());
    let run = demo.replay(Some(progress));
    bar.finish_and_clear();
    let run = run.map_err(|e| match e {
        DemoError::Replay { source, video } => cli::errors::replay(source, &video, &a.out),
        other => other.into(),
    })?;
    let acc = run.accuracy;
    print_summary(&run.summary);
    println!(
        "accuracy         smooth path RMSE {:.2} px = {:.3} % of the frame diagonal (raw detections: {:.2} px)",
        acc.smooth_rmse_px, acc.smooth_rmse_pct, acc.raw_rmse_px
    );
    Ok(())
}

fn cmd_synth(a: SynthArgs) -> Result<()> {
    let (width, height) = (a.size.width as i32, a.size.height as i32);
    let cfg = SynthConfig {
        motion: a.clip.motion,
        seconds: a.clip.seconds,
        fps: a.fps,
        seed: a.clip.seed,
        width,
        height,
        face: a.face,
        ..SynthConfig::default()
    };
    let rows = synth::write_demo(&cfg, &a.out)?;
    println!(
        "wrote {} ({} frames) and {}",
        a.out.display(),
        rows.len(),
        synth::truth_csv_path(&a.out).display()
    );
    Ok(())
}

fn cmd_eval(a: EvalArgs) -> Result<()> {
    use mimic::eval::{evaluate, Reference, RunInfo, Track};
    let diagonal = match &a.size {
        Some(s) => (s.width as f64).hypot(s.height as f64),
        None => {
            let dir = a
                .trajectory
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            RunInfo::read(dir)
                .with_context(|| "the frame size is unknown: pass --size WIDTHxHEIGHT".to_string())?
                .diagonal_px()
        }
    };
    let track = Track::read(&a.trajectory, a.points)?;
    let reference = Reference::read(&a.reference)?;
    let report = evaluate(&track, &reference, diagonal, a.at);
    if report.error.n == 0 {
        bail!(
            "no frame of {} has both a point and a reference hand: wrong reference file?",
            a.trajectory.display()
        );
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.text());
    }
    Ok(())
}

fn cmd_arm(path: Option<&Path>) -> Result<()> {
    let arm = Arm::load_or_default(path)?;
    let ws = Workspace::new(&arm.kin)?;
    print!("{}", arm.to_toml());
    let bb = ws.bounding_box();
    println!();
    println!(
        "# workspace: area {:.1} cm^2, bounding box x {:.3}..{:.3} m, y {:.3}..{:.3} m",
        ws.area_m2() * 1e4,
        bb.x0,
        bb.x1,
        bb.y0,
        bb.y1
    );
    for (name, aspect) in [("4:3", 4.0 / 3.0), ("16:9", 16.0 / 9.0)] {
        let r = ws.inscribed_rect(aspect)?;
        println!(
            "# inscribed {name} rectangle: {:.1} x {:.1} cm centred at ({:.3}, {:.3}) m",
            100.0 * r.width(),
            100.0 * r.height(),
            r.center()[0],
            r.center()[1]
        );
    }
    Ok(())
}
