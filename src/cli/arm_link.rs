//! `mimic ports`, `mimic play`, `mimic jog` and `mimic replay --serial`:
//! the arm link. Playing goes through the library's one
//! [`mimic::arm::playback::play`], with Ctrl-C wired to its cancel flag.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::Result;
use clap::Args;

use mimic::arm::playback::{self, PlayOptions, Played};
use mimic::arm::serial::{self, LinkEvent, LinkReport, SerialConfig};
use mimic::arm::Arm;
use mimic::output::trajectory::Command;

#[derive(Args)]
pub struct PlayArgs {
    /// A movement saved with `replay --name` (see `mimic list`), or a CSV file: a
    /// trajectory.csv of `mimic replay`, or any table with t_s and theta1_deg,theta2_deg
    /// (or pulse1_us,pulse2_us)
    pub trajectory: PathBuf,
    /// Movement library (default: $MIMIC_LIBRARY, else ~/.local/share/mimic/movements)
    #[arg(long)]
    pub library: Option<PathBuf>,
    /// Play it this many times (back to the first pose at the approach speed in between)
    #[arg(long = "loop", default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    pub loops: u32,
    /// Play only from this time of the movement (seconds)
    #[arg(long, allow_negative_numbers = true, value_parser = super::values::finite)]
    pub from: Option<f64>,
    /// Play only up to this time of the movement (seconds)
    #[arg(long, allow_negative_numbers = true, value_parser = super::values::finite)]
    pub to: Option<f64>,
    /// Serial port of the arm (see `mimic ports`)
    #[arg(long, env = "MIMIC_SERIAL")]
    pub serial: String,
    #[arg(long, default_value_t = serial::DEFAULT_BAUD)]
    pub baud: u32,
    /// Playback speed: 1 = the recorded frame rate, 0.5 = half speed
    #[arg(long, default_value_t = 1.0, value_parser = super::values::positive, allow_negative_numbers = true)]
    pub speed: f64,
    /// Arm file whose servo limits configure the firmware (default: built-in)
    #[arg(long, env = "MIMIC_ARM")]
    pub arm: Option<PathBuf>,
    /// At the end, hold the last pose instead of returning to the arm file's rest_deg
    #[arg(long)]
    pub no_rest: bool,
}

#[derive(Args)]
pub struct JogArgs {
    /// Serial port of the arm (see `mimic ports`)
    #[arg(long, env = "MIMIC_SERIAL")]
    pub serial: String,
    /// Shoulder angle, degrees
    #[arg(long, allow_negative_numbers = true, value_parser = super::values::finite)]
    pub theta1: f64,
    /// Elbow angle, degrees
    #[arg(long, allow_negative_numbers = true, value_parser = super::values::finite)]
    pub theta2: f64,
    /// Arm file (default: built-in)
    #[arg(long, env = "MIMIC_ARM")]
    pub arm: Option<PathBuf>,
    #[arg(long, default_value_t = serial::DEFAULT_BAUD)]
    pub baud: u32,
}

/// Ctrl-C or SIGTERM stopped the arm: `main` exits with status 130.
fn interrupted() -> anyhow::Error {
    super::exit::Interrupted("the arm holds where it is".into()).into()
}

fn pose(us: [u16; 2]) -> String {
    format!("[{}, {}] µs", us[0], us[1])
}

fn observer() -> serial::Observer {
    Box::new(|e: &LinkEvent| match e {
        LinkEvent::Connected { port, firmware } => {
            eprintln!("mimic: arm on {port}, firmware {firmware}")
        }
        LinkEvent::WatchdogTripped { holding_us } => {
            eprintln!("mimic: arm watchdog: holding {holding_us:?} us")
        }
        LinkEvent::Refused { seq, outcome } => {
            eprintln!("mimic: arm refused frame {seq}: {outcome:?}")
        }
        LinkEvent::Lost { reason } => {
            eprintln!("mimic: arm link lost ({reason}); the arm holds, reconnecting")
        }
        LinkEvent::Reconnected { after, skipped } => eprintln!(
            "mimic: arm link back after {:.2} s ({skipped} frames skipped)",
            after.as_secs_f64()
        ),
        LinkEvent::Approaching {
            what,
            from_us,
            assumed_us,
            to_us,
            step_us,
        } => {
            let rate = format!("{step_us} µs per 20 ms");
            match (from_us, assumed_us) {
                (Some(f), _) => eprintln!(
                    "mimic: moving to {what} {} from {} at {rate}",
                    pose(*to_us),
                    pose(*f)
                ),
                (None, Some(a)) => eprintln!(
                    "mimic: moving to {what} {} at {rate}; the arm's position is unknown \
                     (the firmware has output no pulse since it started): taken to be at rest {}",
                    pose(*to_us),
                    pose(*a)
                ),
                (None, None) => eprintln!(
                    "mimic: moving to {what} {}: the arm's position is unknown (the firmware has \
                     output no pulse since it started) and the arm file gives no rest_deg: \
                     output at once",
                    pose(*to_us)
                ),
            }
        }
    })
}

pub fn print_link(r: &LinkReport) {
    println!(
        "arm link         {} firmware {}: {} targets sent, {} acknowledged, {} refused, {} skipped",
        r.port, r.firmware, r.sent, r.acked, r.refused, r.skipped
    );
    println!(
        "pacing           lateness mean {:.2} ms, max {:.2} ms; drift {:.3} ms over {:.1} s",
        1e3 * r.lateness.mean_s(),
        1e3 * r.lateness.max_s(),
        1e3 * r.lateness.drift_s(),
        r.lateness.span_s()
    );
    for o in &r.outages {
        println!(
            "outage           {:.2} s ({}), {} frames skipped",
            o.duration.as_secs_f64(),
            o.reason,
            o.skipped
        );
    }
}

pub fn cmd_ports() -> Result<()> {
    let ports = serial::list_ports()?;
    if ports.is_empty() {
        println!("no serial ports found (an Arduino appears as /dev/ttyACM0 or /dev/ttyUSB0)");
    }
    for p in ports {
        println!("{}\t{}", p.name, p.description);
    }
    Ok(())
}

pub fn cmd_play(a: PlayArgs) -> Result<()> {
    let arm = Arm::load_or_default(a.arm.as_deref())?;
    // A saved name unless a file of that name is here.
    let (path, origin) = match a.trajectory.to_str() {
        Some(n) if !a.trajectory.exists() && mimic::library::Library::check_name(n).is_ok() => {
            let e = mimic::library::Library::new(a.library.as_deref()).find(n)?;
            e.check_arm(&arm)?;
            (e.trajectory(), format!("movement {n}"))
        }
        _ => (a.trajectory.clone(), a.trajectory.display().to_string()),
    };
    let mut commands = playback::load(&path, &arm)?;
    if a.from.is_some() || a.to.is_some() {
        let t0 = commands.first().map_or(0.0, |c| c.t_s);
        let (from, to) = (
            a.from.unwrap_or(f64::NEG_INFINITY),
            a.to.unwrap_or(f64::INFINITY),
        );
        if !(from.is_finite() || a.from.is_none())
            || !(to.is_finite() || a.to.is_none())
            || from >= to
        {
            anyhow::bail!("--from {from} --to {to}: need finite seconds with --from below --to");
        }
        let total = commands.last().map_or(0.0, |c| c.t_s) - t0;
        commands.retain(|c| (from..=to).contains(&(c.t_s - t0)));
        if commands.is_empty() {
            anyhow::bail!(
                "--from {from} --to {to} keeps no command of {origin} (it lasts {total:.2} s)"
            );
        }
    }
    let mut opts = PlayOptions::for_arm(&arm);
    opts.serial.baud = a.baud;
    opts.speed = a.speed;
    opts.rest = !a.no_rest;
    opts.loops = a.loops;
    play_on_arm_with(&origin, &commands, &arm, &a.serial, &opts)
}

/// `mimic list`: the saved movements.
pub fn cmd_list(library: Option<&Path>) -> Result<()> {
    let lib = mimic::library::Library::new(library);
    let entries = lib.list()?;
    if entries.is_empty() {
        println!(
            "no movements in {} (save one with mimic replay CLIP --name NAME)",
            lib.dir().display()
        );
        return Ok(());
    }
    println!(
        "{:<20} {:>9} {:<20} {:<14} source",
        "name", "duration", "saved (UTC)", "arm"
    );
    for e in entries {
        let m = &e.movement;
        let trim = match (m.from_s, m.to_s) {
            (None, None) => String::new(),
            (f, t) => format!(
                " [{}..{}]",
                f.map_or(String::new(), |v| format!("{v}")),
                t.map_or(String::new(), |v| format!("{v}"))
            ),
        };
        println!(
            "{:<20} {:>8.2}s {:<20} {:<14} {}{trim}",
            m.name,
            m.duration_s,
            utc(m.saved_unix_s),
            m.arm,
            m.source
        );
    }
    Ok(())
}

/// `YYYY-MM-DD HH:MM` of Unix seconds, UTC (civil-from-days, no time zone
/// database needed for a listing).
fn utc(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02} {:02}:{:02}",
        secs / 3600,
        secs % 3600 / 60
    )
}

/// Plays commands on the arm through [`playback::play`], Ctrl-C and
/// SIGTERM wired to its cancel flag; prints the link report. An
/// interruption is [`super::exit::Interrupted`] (after the report).
pub fn play_on_arm(
    origin: &str,
    commands: &[Command],
    arm: &Arm,
    port: &str,
    baud: u32,
    speed: f64,
    rest: bool,
) -> Result<()> {
    let mut opts = PlayOptions::for_arm(arm);
    opts.serial.baud = baud;
    opts.speed = speed;
    opts.rest = rest;
    play_on_arm_with(origin, commands, arm, port, &opts)
}

/// [`play_on_arm`] with all of [`PlayOptions`] (loops, for one).
pub fn play_on_arm_with(
    origin: &str,
    commands: &[Command],
    arm: &Arm,
    port: &str,
    opts: &PlayOptions,
) -> Result<()> {
    let cancel = Arc::new(AtomicBool::new(false));
    let _watch = mimic::engine::signals::watch(cancel.clone());
    let played: Played = playback::play(
        origin,
        commands,
        arm,
        port,
        opts,
        Some(&cancel),
        Some(observer()),
    )?;
    print_link(&played.report);
    played.report.check().map_err(anyhow::Error::msg)?;
    if played.interrupted {
        return Err(interrupted());
    }
    Ok(())
}

pub fn cmd_jog(a: JogArgs) -> Result<()> {
    let arm = Arm::load_or_default(a.arm.as_deref())?;
    let cancel = Arc::new(AtomicBool::new(false));
    let _watch = mimic::engine::signals::watch(cancel.clone());
    let serial = SerialConfig {
        baud: a.baud,
        max_step_us: playback::playing_step_us(&arm),
        ..SerialConfig::default()
    };
    let (moved, report) = playback::jog(
        [a.theta1, a.theta2],
        &arm,
        &a.serial,
        &serial,
        Some(&cancel),
        Some(observer()),
    )?;
    report.check().map_err(anyhow::Error::msg)?;
    if moved.cancelled {
        return Err(interrupted());
    }
    println!(
        "at θ1 = {}°, θ2 = {}°: {} ({:.2} s)",
        a.theta1,
        a.theta2,
        pose(moved.to_us),
        moved.duration.as_secs_f64()
    );
    Ok(())
}
