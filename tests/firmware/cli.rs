//! `mimic play`, `mimic replay --serial` and `mimic ports` through the
//! binary, against the simulated arm: a smoke test each, and `mimic play`
//! of an arm that refuses every target (the simulator's `--drop-config`).

use std::path::Path;
use std::process::Output;
use std::time::Duration;

use crate::common::{mimic_cmd, stderr, stdout, words, Child};

use super::harness::*;
use super::link::trajectory_csv;

/// The longest one `mimic` run may take here (a replay of a 2 s clip takes
/// a few seconds); shorter than the watchdogs, so that a hang fails with
/// the command's output.
const RUN_LIMIT: Duration = Duration::from_secs(120);

fn run(cwd: &Path, args: &[&str]) -> Output {
    Child::spawn(mimic_cmd(cwd, args)).wait(RUN_LIMIT)
}

/// The counts of the "arm link" line: sent, acknowledged, refused, skipped.
fn link_counts(out: &str) -> [u64; 4] {
    let line = out
        .lines()
        .find(|l| l.starts_with("arm link"))
        .unwrap_or_else(|| panic!("no arm link line in:\n{out}"));
    let counts: Vec<u64> = line
        .split(':')
        .next_back()
        .unwrap_or_default()
        .split(',')
        .filter_map(|part| part.split_whitespace().next()?.parse().ok())
        .collect();
    counts
        .try_into()
        .unwrap_or_else(|c| panic!("cannot read the counts of {line:?}: {c:?}"))
}

/// Rows of 2 s at 30 fps, a distinct pair of pulses each.
fn two_seconds() -> Vec<(f64, [u16; 2])> {
    (0..60)
        .map(|k| {
            (
                k as f64 / 30.0,
                [1000 + 10 * k as u16, 2000 - 10 * k as u16],
            )
        })
        .collect()
}

/// Every pulse on the pins is one of `commands`, and at least 95 % of the
/// commands are on the pins.
fn assert_on_the_pins(commands: &[(f64, [u16; 2])], per: &[Period], what: &str) {
    for p in per {
        assert!(
            commands.iter().any(|(_, c)| *c == p.whole_us()),
            "{what}: pulse {:?} was never commanded",
            p.us
        );
    }
    let found = match_commands_timed(commands, per, 0.1);
    let shown = found.iter().filter(|f| f.is_some()).count();
    println!("{what}: {shown} of {} commands on the pins", commands.len());
    assert!(
        shown >= commands.len() * 95 / 100,
        "{what}: only {shown} of {} commands on the pins",
        commands.len()
    );
}

/// Writes `rows` as the trajectory file `name` into `dir`: its path.
fn write_rows(dir: &Path, name: &str, rows: &[(f64, [u16; 2])]) -> String {
    let path = dir.join(name);
    std::fs::write(&path, trajectory_csv(rows)).expect("write");
    path.to_string_lossy().into_owned()
}

/// `mimic play CSV --serial PTY`, then `extra`, in `dir`.
fn mimic_play(dir: &Path, csv: &str, pty: &str, extra: &[&str]) -> Output {
    let mut args = vec!["play", csv, "--serial", pty];
    args.extend(extra);
    run(dir, &args)
}

/// Writes a synthetic demonstration of `seconds` as `demo.mp4` into `dir`,
/// and [`fast_arm`] as `fast.toml`.
fn write_demo_and_fast_arm(dir: &Path, seconds: f64) {
    let cfg = mimic::synth::SynthConfig {
        seconds,
        ..mimic::synth::SynthConfig::default()
    };
    mimic::synth::write_demo(&cfg, &dir.join("demo.mp4")).expect("write the demonstration");
    std::fs::write(dir.join("fast.toml"), fast_arm().to_toml()).expect("write the arm file");
}

/// `mimic replay` of `demo.mp4` with the skin detector, on `fast.toml`,
/// through the arm at `pty` (see [`write_demo_and_fast_arm`]); into `run`.
fn replay_serial(pty: &str) -> [&str; 10] {
    [
        "replay",
        "demo.mp4",
        "--out",
        "run",
        "--detector",
        "skin",
        "--arm",
        "fast.toml",
        "--serial",
        pty,
    ]
}

/// The commands of the trajectory file `path`, on the default arm (`what`
/// names it if it cannot be read).
fn commands_in(path: &Path, what: &str) -> Vec<mimic::output::trajectory::Command> {
    mimic::output::trajectory::read_commands(path, &mimic::arm::Arm::default_arm()).expect(what)
}

/// Both joints' peak speeds `peak` are within `limit` °/s (and 0.1 °/s of
/// measurement); `what` begins the message.
fn assert_peaks_within(peak: [f64; 2], limit: f64, what: &str) {
    for v in peak {
        assert!(v <= limit + 0.1, "{what}{peak:?} °/s");
    }
}

#[test]
fn mimic_play_moves_the_simulated_arm() {
    if skip_without_firmware("mimic_play_moves_the_simulated_arm") {
        return;
    }
    with_watchdog("mimic play", Duration::from_secs(180), || {
        let sim = Sim::start();
        let pty = sim.pty.clone();
        let rows = two_seconds();
        let path = write_rows(sim.dir.path(), "trajectory.csv", &rows);
        let o = mimic_play(sim.dir.path(), &path, &sim.pty, &[]);
        let (_, pulses) = sim.stop();
        let (out, err) = (stdout(&o), stderr(&o));
        println!("mimic play:\n{out}{err}");
        assert!(o.status.success(), "mimic play failed: {err}");
        assert!(
            err.contains(&format!("mimic: arm on {pty}, firmware 1.0.0")),
            "{err}"
        );
        let [sent, acked, refused, skipped] = link_counts(&out);
        assert_eq!(sent + skipped, 60, "{out}");
        assert_eq!((acked, refused), (sent, 0), "{out}");
        // Skipped: the host was already past the next frame's time.
        // Measured 0.
        assert!(skipped <= 3, "{out}");
        assert_on_the_pins(&rows, &periods(&pulses), "mimic play");
    });
}

#[test]
fn mimic_replay_serial_executes_the_learned_movement() {
    if skip_without_firmware("mimic_replay_serial_executes_the_learned_movement") {
        return;
    }
    with_watchdog("mimic replay --serial", Duration::from_secs(240), || {
        let sim = Sim::start();
        // The simulator's own directory goes when it stops.
        let work = tempfile::tempdir().expect("temp dir");
        let dir = work.path();
        // The demonstration's plan flips the elbow branch (issue 13), faster
        // than the default arm's joints may move, and the firmware's speed
        // limit would slew through it (`mimic_play_obeys_the_arm_files_speed_limit`
        // tests that): this test checks that the commands are executed as
        // planned, with joints that may move at any speed.
        write_demo_and_fast_arm(dir, 2.0);
        let o = run(dir, &replay_serial(&sim.pty));
        let (_, pulses) = sim.stop();
        let (out, err) = (stdout(&o), stderr(&o));
        println!("mimic replay --serial:\n{out}{err}");
        assert!(o.status.success(), "mimic replay --serial failed: {err}");
        let commands = commands_in(&dir.join("run/trajectory.csv"), "the replay's trajectory");
        assert!(commands.len() >= 55, "{} commands", commands.len());
        let [sent, acked, refused, skipped] = link_counts(&out);
        assert_eq!(sent + skipped, commands.len() as u64, "{out}");
        assert_eq!((acked, refused), (sent, 0), "{out}");
        assert!(skipped <= 3, "{out}");
        let t0 = commands[0].t_s;
        let timed: Vec<(f64, [u16; 2])> =
            commands.iter().map(|c| (c.t_s - t0, c.pulse_us)).collect();
        assert_on_the_pins(&timed, &periods(&pulses), "mimic replay --serial");
    });
}

#[test]
fn mimic_ports_lists_ports_but_not_the_simulators_pty() {
    if skip_without_firmware("mimic_ports_lists_ports_but_not_the_simulators_pty") {
        return;
    }
    with_watchdog("mimic ports", Duration::from_secs(180), || {
        let sim = Sim::start();
        let pty = sim.pty.clone();
        let o = run(sim.dir.path(), &["ports"]);
        sim.stop();
        let out = stdout(&o);
        println!("mimic ports:\n{out}");
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(!out.trim().is_empty());
        for line in out.lines() {
            assert!(
                line.starts_with("no serial ports found") || line.starts_with('/'),
                "{line:?}"
            );
        }
        // Pseudo-terminals are not listed (`mimic ports` documents it):
        // the simulator's is passed by its path.
        assert!(!out.contains(&pty), "{out}");
    });
}

/// An arm that lost its configuration after the handshake (the
/// simulator's `--drop-config`: the firmware never sees CONFIG) refuses
/// every target: `mimic play` stops at the first refusal, in the move to
/// the start pose, and fails with exit status 1 before any of the
/// movement is sent.
#[test]
fn mimic_play_fails_when_the_arm_refuses_every_target() {
    if skip_without_firmware("mimic_play_fails_when_the_arm_refuses_every_target") {
        return;
    }
    with_watchdog("mimic play refused", Duration::from_secs(180), || {
        let sim = Sim::start_with(&["--drop-config"]);
        let pty = sim.pty.clone();
        let path = write_rows(sim.dir.path(), "trajectory.csv", &two_seconds());
        let o = mimic_play(sim.dir.path(), &path, &sim.pty, &[]);
        let (stats, pulses) = sim.stop();
        let (out, err) = (stdout(&o), stderr(&o));
        println!("mimic play, refused:\n{out}{err}{}", stats.stderr);
        // The handshake's and the approach's speed limit.
        assert!(
            stats
                .stderr
                .contains("--drop-config: answered 2 CONFIG frames itself"),
            "{}",
            stats.stderr
        );
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(!out.contains("arm link"), "{out}");
        let last = err.lines().last().unwrap_or_default();
        assert!(
            last.starts_with(&format!(
                "mimic: error: {pty}: the firmware refused the move to the start pose: "
            )),
            "{err}"
        );
        assert!(
            err.contains("mimic: arm refused frame") && err.contains("NotConfigured"),
            "{err}"
        );
        assert!(pulses.is_empty(), "an unconfigured arm moved: {pulses:?}");
    });
}

/// The default arm with joints that may move at any speed (100 000 °/s:
/// the firmware's speed limit never binds).
pub fn fast_arm() -> mimic::arm::Arm {
    let mut arm = mimic::arm::Arm::default_arm();
    arm.name = "fast".into();
    for m in &mut arm.joint_motion {
        m.max_speed_deg_s = 100_000.0;
    }
    arm
}

/// The default arm named `name` and changed by `change`, written as
/// `NAME.toml` into `dir` and loaded back as mimic does: its path and the
/// arm loaded.
fn write_arm(
    dir: &Path,
    name: &str,
    change: impl FnOnce(&mut mimic::arm::Arm),
) -> (String, mimic::arm::Arm) {
    let mut arm = mimic::arm::Arm::default_arm();
    arm.name = name.into();
    change(&mut arm);
    let path = dir.join(format!("{}.toml", arm.name));
    std::fs::write(&path, arm.to_toml()).expect("write the arm file");
    let loaded = mimic::arm::Arm::load(&path).expect("the arm file loads");
    (path.to_string_lossy().into_owned(), loaded)
}

/// The periods from the first one that differs from `from` up to the first
/// one equal to `to` (inclusive): a move on the pins.
fn the_move(per: &[Period], from: [u16; 2], to: [u16; 2]) -> &[Period] {
    let start = per
        .iter()
        .position(|p| p.whole_us() != from)
        .unwrap_or_else(|| panic!("the pins never leave {from:?}"));
    let end = per[start..]
        .iter()
        .position(|p| p.whole_us() == to)
        .unwrap_or_else(|| panic!("the pins never reach {to:?} after leaving {from:?}"));
    // From the last period at `from`, so that the first step counts.
    &per[start - 1..=start + end]
}

/// Joint speed on the pins, °/s: the largest per-period change of each
/// joint through its servo's µs per degree; and the mean over the move.
fn speeds_deg_s(m: &[Period], arm: &mimic::arm::Arm) -> ([f64; 2], [f64; 2]) {
    let upd = [arm.shoulder_servo.us_per_deg, arm.elbow_servo.us_per_deg];
    let mut peak = [0.0f64; 2];
    for w in m.windows(2) {
        for j in 0..2 {
            let v =
                (w[1].us[j] - w[0].us[j]).abs() / upd[j] / ((w[1].t_us - w[0].t_us) as f64 * 1e-6);
            peak[j] = peak[j].max(v);
        }
    }
    let (a, b) = (m[0], m[m.len() - 1]);
    let span_s = (b.t_us - a.t_us) as f64 * 1e-6;
    let mean = [0, 1].map(|j| (b.us[j] - a.us[j]).abs() / upd[j] / span_s);
    (peak, mean)
}

/// The arm file's joint speeds set the firmware's speed limit: `mimic
/// play` of a movement that jumps 800 µs in one frame with joints of
/// 90 °/s (20 µs per 20 ms period) is slewed by the simulated chip, every
/// pin pulse within 20 µs of the period before, and still arrives.
#[test]
fn mimic_play_obeys_the_arm_files_speed_limit() {
    if skip_without_firmware("mimic_play_obeys_the_arm_files_speed_limit") {
        return;
    }
    with_watchdog("speed limit", Duration::from_secs(120), || {
        let sim = Sim::start();
        let dir = sim.dir.path().to_path_buf();
        let (arm_path, arm) = write_arm(&dir, "slow", |arm| {
            for m in &mut arm.joint_motion {
                m.max_speed_deg_s = 90.0;
            }
        });
        let step = mimic::arm::playback::playing_step_us(&arm);
        assert_eq!(step, 20);
        // 0.5 s at one pose, a jump, 1.5 s at the other.
        let (a, b) = ([1000u16, 2000u16], [1800u16, 1200u16]);
        let rows: Vec<(f64, [u16; 2])> = (0..60)
            .map(|k| (k as f64 / 30.0, if k < 15 { a } else { b }))
            .collect();
        let path = write_rows(&dir, "jump.csv", &rows);
        // `mimic play` refuses the file: the jump is above the arm's speed.
        let o = mimic_play(&dir, &path, &sim.pty, &["--arm", &arm_path]);
        crate::common::assert_clear_failure(
            &o,
            "jump.csv:17: column pulse1_us: the shoulder would move at",
        );
        // The firmware's limit is the layer below: commands that jump anyway
        // (played from memory, past the file check) are slewed on the pins at
        // the limit the host set from the arm file.
        let commands: Vec<mimic::output::trajectory::Command> = rows
            .iter()
            .enumerate()
            .map(|(k, (t, p))| mimic::output::trajectory::Command {
                frame: k as u64,
                t_s: *t,
                pulse_us: *p,
            })
            .collect();
        let played = mimic::arm::playback::play(
            "jump",
            &commands,
            &arm,
            &sim.pty,
            &mimic::arm::playback::PlayOptions::for_arm(&arm),
            None,
            None,
        )
        .expect("play from memory");
        let (_, pulses) = sim.stop();
        let (out, err) = (format!("{:?}", played.report), String::new());
        println!("speed limit:\n{out}{err}");
        let per = periods(&pulses);
        let slewing = commanded_or_slewing(&[a, b], &per, step, "speed limit");
        let m = the_move(&per, a, b);
        let largest = largest_step_us(&per);
        let (peak, mean) = speeds_deg_s(m, &arm);
        println!(
            "speed limit: {step} µs per period set; on the pins the largest change {largest} µs per period; \
             the 800 µs jump took {} periods ({slewing} slewing); peak {:.1} / {:.1} °/s, mean {:.1} / {:.1} °/s \
             (shoulder / elbow, limit 90 °/s)",
            m.len() - 1,
            peak[0],
            peak[1],
            mean[0],
            mean[1]
        );
        assert_eq!(largest, step, "the limit was not obeyed, or never bound");
        // 800 µs at 20 µs per period: 40 periods.
        assert_eq!(m.len() - 1, 40, "{m:?}");
        assert_peaks_within(peak, 90.0, "");
    });
}

/// The gentle start and the rest pose, with an arm file that gives
/// `rest_deg = [90, 0]` and an approach speed of 45 °/s (10 µs per 20 ms
/// period). On a freshly started chip (it has output nothing, so where the
/// arm is is unknown) `mimic play` takes the arm to be at rest: the pins
/// start at the rest pose, ramp to the movement's first pose at ≤ 45 °/s
/// ("moving to start pose" on stderr), play the movement and ramp back to
/// rest at the same speed.
#[test]
fn mimic_play_starts_gently_and_returns_to_rest() {
    if skip_without_firmware("mimic_play_starts_gently_and_returns_to_rest") {
        return;
    }
    with_watchdog("gentle start", Duration::from_secs(120), || {
        let sim = Sim::start();
        let dir = sim.dir.path().to_path_buf();
        let (arm_path, arm) = write_arm(&dir, "resting", |arm| {
            arm.motion.approach_speed_deg_s = 45.0;
            arm.motion.rest = Some(mimic::arm::kinematics::Joints::from_deg(90.0, 0.0));
        });
        let step = mimic::arm::playback::approach_step_us(&arm);
        assert_eq!(step, 10);
        let rest = [1500u16, 1500u16];
        let rows = two_seconds();
        let first = rows[0].1;
        let last = rows[rows.len() - 1].1;
        let path = write_rows(&dir, "trajectory.csv", &rows);
        let o = mimic_play(&dir, &path, &sim.pty, &["--arm", &arm_path]);
        let (_, pulses) = sim.stop();
        let (out, err) = (stdout(&o), stderr(&o));
        println!("gentle start:\n{out}{err}");
        assert!(o.status.success(), "{err}");
        assert!(
            err.contains("mimic: moving to start pose [1000, 2000] µs"),
            "{err}"
        );
        assert!(err.contains("taken to be at rest [1500, 1500] µs"), "{err}");
        assert!(
            err.contains("mimic: moving to rest pose [1500, 1500] µs from"),
            "{err}"
        );
        let [sent, acked, refused, skipped] = link_counts(&out);
        assert_eq!((sent + skipped, acked, refused), (60, sent, 0), "{out}");
        let per = periods(&pulses);
        assert_eq!(
            per[0].whole_us(),
            rest,
            "the first pulses are not the rest pose"
        );
        let to_start = the_move(&per, rest, first);
        let (peak, mean) = speeds_deg_s(to_start, &arm);
        let largest = largest_step_us(to_start);
        println!(
            "gentle start: rest → first pose in {} periods, largest change {largest} µs per period; \
             peak {:.1} / {:.1} °/s, mean {:.1} / {:.1} °/s (shoulder / elbow; approach speed 45 °/s)",
            to_start.len() - 1,
            peak[0],
            peak[1],
            mean[0],
            mean[1]
        );
        assert!(largest <= step, "{largest} µs per period");
        // 500 µs at 10 µs per period.
        assert_eq!(to_start.len() - 1, 50);
        assert_peaks_within(peak, 45.0, "approach at ");
        let i_last = per
            .iter()
            .rposition(|p| p.whole_us() == last)
            .expect("the last pose on the pins");
        let to_rest = the_move(&per[i_last..], last, rest);
        let (peak, _) = speeds_deg_s(to_rest, &arm);
        println!(
            "gentle start: back to rest in {} periods, peak {:.1} / {:.1} °/s",
            to_rest.len() - 1,
            peak[0],
            peak[1]
        );
        assert!(largest_step_us(to_rest) <= step);
        assert_eq!(
            per[per.len() - 1].whole_us(),
            rest,
            "the arm did not end at rest"
        );
    });
}

/// `mimic jog` against the simulated chip with an arm file whose servos
/// are not the default's (600 µs at 0°, 10 µs/°; a reversed elbow, 1450 µs
/// at 0°, 10.5 µs/°): the first jog outputs the pose at once (the chip has
/// output nothing, the file gives no rest); the second moves from there at
/// the approach speed (30 °/s: 6 µs per period for the 10.5 µs/° elbow,
/// the smaller); the pins end at the requested angles through the file's
/// calibration within 1 µs. An angle outside the joint limits is refused
/// before anything moves.
#[test]
fn mimic_jog_moves_to_the_requested_angles() {
    if skip_without_firmware("mimic_jog_moves_to_the_requested_angles") {
        return;
    }
    with_watchdog("jog", Duration::from_secs(120), || {
        let sim = Sim::start();
        let dir = sim.dir.path().to_path_buf();
        let (arm_path, arm) = write_arm(&dir, "jogged", |arm| {
            arm.shoulder_servo.offset_us = 600.0;
            arm.shoulder_servo.us_per_deg = 10.0;
            arm.elbow_servo.offset_us = 1450.0;
            arm.elbow_servo.direction = -1;
            arm.elbow_servo.us_per_deg = 10.5;
        });
        let step = mimic::arm::playback::approach_step_us(&arm);
        assert_eq!(step, 6);
        let exact = |t1: f64, t2: f64| {
            [
                arm.shoulder_servo.pulse_exact_us(t1),
                arm.elbow_servo.pulse_exact_us(t2),
            ]
        };
        let jog = |t1: &str, t2: &str| {
            run(
                &dir,
                &[
                    "jog", "--serial", &sim.pty, "--theta1", t1, "--theta2", t2, "--arm", &arm_path,
                ],
            )
        };
        let bad = jog("130", "0");
        let e = stderr(&bad);
        println!("jog, out of limits: {e}");
        assert_eq!(bad.status.code(), Some(1), "{e}");
        assert_eq!(
            e.trim_end(),
            "mimic: error: θ1 = 130° is outside the shoulder's limits 0°..125° (arm \"jogged\")"
        );
        let a = jog("20", "40");
        let ea = stderr(&a);
        println!("jog 1: {}{ea}", stdout(&a));
        assert!(a.status.success(), "{ea}");
        assert!(ea.contains("output at once"), "{ea}");
        let b = jog("37.3", "-21.7");
        let eb = stderr(&b);
        println!("jog 2: {}{eb}", stdout(&b));
        assert!(b.status.success(), "{eb}");
        assert!(
            eb.contains("mimic: moving to pose [973, 1678] µs from [800, 1030] µs"),
            "{eb}"
        );
        // Not a serial port: one clear line.
        let o = run(
            &dir,
            &words("jog --serial /dev/null --theta1 10 --theta2 0"),
        );
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{e}");
        assert_eq!(e.lines().count(), 1, "{e}");
        assert!(
            e.starts_with("mimic: error: serial port /dev/null cannot be opened"),
            "{e}"
        );
        let (_, pulses) = sim.stop();
        let per = periods(&pulses);
        let want_a = exact(20.0, 40.0);
        let want_b = exact(37.3, -21.7);
        assert!(
            (0..2).all(|j| (per[0].us[j] - want_a[j]).abs() <= 1.0),
            "first jog: {:?} on the pins, {want_a:?} wanted",
            per[0].us
        );
        let end = per[per.len() - 1];
        println!(
            "jog: pins at {:?} µs for θ = (37.3°, −21.7°), exact {:?} µs",
            end.us, want_b
        );
        for (j, (got, want)) in end.us.iter().zip(want_b).enumerate() {
            assert!(
                (got - want).abs() <= 1.0,
                "joint {}: {got} µs on the pins, {want} µs wanted",
                j + 1
            );
        }
        let m = the_move(&per, per[0].whole_us(), end.whole_us());
        let (peak, mean) = speeds_deg_s(m, &arm);
        println!(
            "jog: the move took {} periods, largest change {} µs per period; peak {:.1} / {:.1} °/s, \
             mean {:.1} / {:.1} °/s (approach speed 30 °/s)",
            m.len() - 1,
            largest_step_us(m),
            peak[0],
            peak[1],
            mean[0],
            mean[1]
        );
        assert!(largest_step_us(m) <= step);
        assert_peaks_within(peak, 30.0, "");
    });
}

/// Ctrl-C during `mimic replay --serial` (the learned plan sent from
/// memory through the one playback): SIGINT about 1 s after the arm starts
/// moving; the pins stop changing within 0.5 s of it (measured: the last
/// change of the pulses, against the first pulse, in simulated time; the
/// simulator runs in real time), the arm holds there (the pins keep
/// pulsing that pose), and mimic exits with status 130.
#[test]
fn ctrl_c_during_replay_serial_stops_the_arm() {
    if skip_without_firmware("ctrl_c_during_replay_serial_stops_the_arm") {
        return;
    }
    with_watchdog("ctrl-c", Duration::from_secs(240), || {
        let sim = Sim::start();
        let work = tempfile::tempdir().expect("temp dir");
        let dir = work.path();
        write_demo_and_fast_arm(dir, 4.0);
        let child = Child::spawn(mimic_cmd(dir, &replay_serial(&sim.pty)));
        // The first pulse on the pins: the arm starts moving.
        let give_up = std::time::Instant::now() + Duration::from_secs(120);
        while sim.pulses().is_empty() {
            assert!(std::time::Instant::now() < give_up, "the arm never moved");
            std::thread::sleep(Duration::from_millis(2));
        }
        let first_wall = std::time::Instant::now();
        std::thread::sleep(Duration::from_millis(1000));
        child.signal(libc::SIGINT);
        let signalled_s = first_wall.elapsed().as_secs_f64();
        let o = child.wait(RUN_LIMIT);
        // Time for the pins to show the hold.
        std::thread::sleep(Duration::from_millis(600));
        let (stats, pulses) = sim.stop();
        let (out, err) = (stdout(&o), stderr(&o));
        println!("ctrl-c:\n{out}{err}{}", stats.line);
        assert_eq!(o.status.code(), Some(130), "{err}");
        assert!(
            err.lines().last() == Some("mimic: interrupted: the arm holds where it is"),
            "{err}"
        );
        assert!(!err.contains("panicked"), "{err}");
        let per = periods(&pulses);
        let changes: Vec<usize> = (1..per.len())
            .filter(|&k| per[k].whole_us() != per[k - 1].whole_us())
            .collect();
        let last = *changes.last().expect("the arm moved");
        let last_change_s = (per[last].t_us - per[0].t_us) as f64 * 1e-6;
        let held_s = (per[per.len() - 1].t_us - per[last].t_us) as f64 * 1e-6;
        let latency_s = last_change_s - signalled_s;
        let [sent, _, _, skipped] = link_counts(&out);
        println!(
            "ctrl-c: SIGINT {signalled_s:.3} s after the first pulse; the pins last changed {last_change_s:.3} s \
             after it ({:.0} ms after the signal, which includes the firmware's 20–40 ms to output a target), \
             then held {held_s:.2} s; {} of the plan's frames sent",
            latency_s * 1e3,
            sent + skipped
        );
        assert!(
            latency_s <= 0.5,
            "the arm moved {latency_s:.3} s after SIGINT"
        );
        assert!(
            held_s >= 0.4,
            "the arm did not hold after SIGINT (held {held_s:.2} s)"
        );
        // Interrupted, not finished: the 4 s plan was not sent to its end.
        let commands = commands_in(&dir.join("run/trajectory.csv"), "the replay's trajectory");
        assert!(
            (sent + skipped) < commands.len() as u64 * 3 / 4,
            "{} of {} frames sent",
            sent + skipped,
            commands.len()
        );
    });
}

/// Ctrl-C while the arm is on its way (a `mimic jog` across 110° at the
/// approach speed, the firmware's speed limit slewing it): mimic sends the
/// pulses being output as the target, so the arm stops there instead of
/// finishing the move (or slewing on until the watchdog trips); measured
/// on the pins, against the first change of the move, in simulated time.
#[test]
fn ctrl_c_during_a_move_holds_at_once() {
    if skip_without_firmware("ctrl_c_during_a_move_holds_at_once") {
        return;
    }
    with_watchdog("ctrl-c hold", Duration::from_secs(120), || {
        let sim = Sim::start();
        let dir = sim.dir.path().to_path_buf();
        let jog = |t1: &str| {
            mimic_cmd(
                &dir,
                &["jog", "--serial", &sim.pty, "--theta1", t1, "--theta2", "0"],
            )
        };
        let o = Child::spawn(jog("10")).wait(RUN_LIMIT);
        assert!(o.status.success(), "{}", stderr(&o));
        let a = periods(&sim.pulses())[0].whole_us();
        let child = Child::spawn(jog("120"));
        let give_up = std::time::Instant::now() + Duration::from_secs(30);
        let moving = || periods(&sim.pulses()).iter().any(|p| p.whole_us() != a);
        while !moving() {
            assert!(std::time::Instant::now() < give_up, "the arm never moved");
            std::thread::sleep(Duration::from_millis(2));
        }
        let first_wall = std::time::Instant::now();
        std::thread::sleep(Duration::from_millis(700));
        child.signal(libc::SIGINT);
        let signalled_s = first_wall.elapsed().as_secs_f64();
        let o = child.wait(RUN_LIMIT);
        std::thread::sleep(Duration::from_millis(600));
        let (_, pulses) = sim.stop();
        let err = stderr(&o);
        println!("ctrl-c hold:\n{}{err}", stdout(&o));
        assert_eq!(o.status.code(), Some(130), "{err}");
        assert!(
            err.ends_with("mimic: interrupted: the arm holds where it is\n"),
            "{err}"
        );
        let per = periods(&pulses);
        let start = per.iter().position(|p| p.whole_us() != a).expect("moved");
        let last = (1..per.len())
            .rev()
            .find(|&k| per[k].whole_us() != per[k - 1].whole_us())
            .expect("moved");
        let moved_s = (per[last].t_us - per[start].t_us) as f64 * 1e-6;
        let held_s = (per[per.len() - 1].t_us - per[last].t_us) as f64 * 1e-6;
        let latency_s = moved_s - signalled_s;
        println!(
            "ctrl-c hold: SIGINT {signalled_s:.3} s into the move, the pins last changed {moved_s:.3} s into it \
             ({:.0} ms after the signal, with the firmware's 20–40 ms to output the hold), at {:?} µs, \
             then held {held_s:.2} s; the move's end was [1833, 1500] µs",
            latency_s * 1e3,
            per[last].us
        );
        assert!(per[last].whole_us()[0] < 1700, "the move was finished");
        assert!(held_s >= 0.4, "no hold: {held_s:.2} s");
        // The issue asks for 0.1 s; the measurement adds up to 25 ms
        // (a pulse is in the file once it ended, polled every 2 ms).
        assert!(
            latency_s <= 0.1,
            "the arm moved on {latency_s:.3} s after SIGINT"
        );
    });
}

/// A pseudo-terminal: the master end for the test, the slave for mimic.
struct Pty {
    master: std::fs::File,
    slave: std::os::fd::OwnedFd,
    output: std::sync::Arc<std::sync::Mutex<Vec<u8>>>,
}

impl Pty {
    fn open() -> Pty {
        use std::os::fd::FromRawFd;
        let (mut m, mut s) = (-1, -1);
        // SAFETY: openpty writes two new file descriptors into m and s; the
        // name, termios and winsize arguments may be null.
        let r = unsafe {
            libc::openpty(
                &mut m,
                &mut s,
                std::ptr::null_mut(),
                std::ptr::null(),
                std::ptr::null(),
            )
        };
        assert_eq!(r, 0, "openpty: {}", std::io::Error::last_os_error());
        // SAFETY: both descriptors were just opened by openpty and are
        // owned by nothing else.
        let (master, slave) = unsafe {
            (
                std::fs::File::from_raw_fd(m),
                std::os::fd::OwnedFd::from_raw_fd(s),
            )
        };
        let output = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let mut reader = master.try_clone().expect("clone the pty master");
        let out = output.clone();
        std::thread::spawn(move || {
            use std::io::Read;
            let mut buf = [0u8; 4096];
            // Ends with EIO once mimic has exited and the slave is closed.
            while let Ok(n) = reader.read(&mut buf) {
                if n == 0 {
                    break;
                }
                out.lock().unwrap().extend_from_slice(&buf[..n]);
            }
        });
        Pty {
            master,
            slave,
            output,
        }
    }

    fn text(&self) -> String {
        String::from_utf8_lossy(&self.output.lock().unwrap()).into_owned()
    }

    fn type_keys(&mut self, keys: &[u8]) {
        use std::io::Write;
        // In small pieces, as a user would type them.
        for chunk in keys.chunks(8) {
            self.master.write_all(chunk).expect("type");
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// `mimic ARGS` with the terminal as its stdin, stdout and stderr.
    fn spawn(&self, cwd: &Path, args: &[&str]) -> std::process::Child {
        use std::os::unix::process::CommandExt;
        let fd = || std::process::Stdio::from(self.slave.try_clone().expect("dup"));
        let mut cmd = mimic_cmd(cwd, args);
        cmd.process_group(0).stdin(fd()).stdout(fd()).stderr(fd());
        cmd.spawn().expect("start mimic")
    }

    fn wait_for(&self, what: &str, limit: Duration) {
        let until = std::time::Instant::now() + limit;
        while !self.text().contains(what) {
            assert!(
                std::time::Instant::now() < until,
                "no {what:?} on the terminal:\n{}",
                self.text()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

fn wait_child(c: &mut std::process::Child, limit: Duration) -> std::process::ExitStatus {
    let until = std::time::Instant::now() + limit;
    loop {
        if let Some(s) = c.try_wait().expect("wait") {
            return s;
        }
        if std::time::Instant::now() > until {
            let _ = c.kill();
            let _ = c.wait();
            panic!("mimic did not exit within {} s", limit.as_secs());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The keys that take a joint from `from` to `to` µs: ↑/↓ 50, →/← 10,
/// +/- 1.
fn keys_from_to(from: u16, to: u16) -> Vec<u8> {
    let mut d = i32::from(to) - i32::from(from);
    let mut out = Vec::new();
    for (size, up, down) in [
        (50, &b"\x1b[A"[..], &b"\x1b[B"[..]),
        (10, b"\x1b[C", b"\x1b[D"),
        (1, b"+", b"-"),
    ] {
        while d.abs() >= size {
            out.extend_from_slice(if d > 0 { up } else { down });
            d -= size * d.signum();
        }
    }
    out
}

/// `mimic calibrate` driven through a pseudo-terminal against the simulated
/// chip, by a user who watches servos that are not the default arm file's
/// (`TRUE_SHOULDER`, `TRUE_ELBOW` of `tests/firmware.rs`: 600 µs at 0°,
/// 10 µs/°; a reversed elbow, 1450 µs at 0°, 10.5 µs/°) and
/// starts from the default arm file, which is wrong for them: they step
/// each joint to its 0°, 90° and limits and mark them. The written arm file
/// has the servos' calibration, and `mimic jog` with it puts the requested
/// angles on the pins within 1 µs of the true servos' pulses. Without a
/// terminal, and with an existing --out, calibrate refuses in one line;
/// a cable pulled during the step-through ends it with one line and
/// nothing written.
#[test]
fn mimic_calibrate_through_a_terminal_writes_a_calibration_that_jogs_true() {
    if skip_without_firmware(
        "mimic_calibrate_through_a_terminal_writes_a_calibration_that_jogs_true",
    ) {
        return;
    }
    with_watchdog("calibrate", Duration::from_secs(180), || {
        let mut sim = Sim::start();
        let work = tempfile::tempdir().expect("temp dir");
        let dir = work.path();
        let new = dir.join("new.toml");
        let new_s = new.to_string_lossy().into_owned();

        let o = run(dir, &["calibrate", "--serial", &sim.pty, "--out", &new_s]);
        assert_eq!(o.status.code(), Some(1));
        assert_eq!(
            stderr(&o),
            "mimic: error: mimic calibrate reads keys from a terminal, and stdin is not one\n"
        );

        let mut pty = Pty::open();
        let mut child = pty.spawn(dir, &["calibrate", "--serial", &sim.pty, "--out", &new_s]);
        pty.wait_for("Enter: write the arm file", Duration::from_secs(30));
        // The default arm's middle of each range: 62.5° → 1194 µs, 0° → 1500 µs.
        pty.wait_for("shoulder pulse 1194 µs", Duration::from_secs(5));
        let mut keys = Vec::new();
        keys.extend(keys_from_to(1194, 600));
        keys.extend_from_slice(b"0[");
        keys.extend(keys_from_to(600, 1500));
        keys.extend_from_slice(b"9");
        keys.extend(keys_from_to(1500, 1850));
        keys.extend_from_slice(b"]n");
        keys.extend(keys_from_to(1500, 1450));
        keys.extend_from_slice(b"0");
        keys.extend(keys_from_to(1450, 505));
        keys.extend_from_slice(b"9]");
        keys.extend(keys_from_to(505, 2395));
        keys.extend_from_slice(b"[\r");
        println!("calibrate: {} bytes of keys", keys.len());
        pty.type_keys(&keys);
        let status = wait_child(&mut child, Duration::from_secs(60));
        std::thread::sleep(Duration::from_millis(100));
        let screen = pty.text();
        println!("calibrate, the terminal:\n{screen}");
        assert!(status.success(), "{status}: {screen}");
        assert!(
            screen.contains("elbow pulse 2395 µs | 0°: 1450 90°: 505 limits: 2395 505"),
            "{screen}"
        );
        assert!(
            screen.contains("+offset_us = 600.0") && screen.contains("+us_per_deg = 10.5"),
            "{screen}"
        );
        let arm = mimic::arm::Arm::load(&new).expect("the written arm file");
        let (s, e) = (arm.shoulder_servo, arm.elbow_servo);
        assert_eq!((s.offset_us, s.direction, s.us_per_deg), (600.0, 1, 10.0));
        assert_eq!((e.offset_us, e.direction, e.us_per_deg), (1450.0, -1, 10.5));
        assert_eq!(
            (arm.kin.shoulder.min_deg, arm.kin.shoulder.max_deg),
            (0.0, 125.0)
        );
        assert_eq!(
            (arm.kin.elbow.min_deg, arm.kin.elbow.max_deg),
            (-90.0, 90.0)
        );

        let o = run(dir, &["calibrate", "--serial", &sim.pty, "--out", &new_s]);
        assert_eq!(o.status.code(), Some(1));
        assert!(
            stderr(&o).contains("exists: give --out a new file"),
            "{}",
            stderr(&o)
        );

        let o = run(
            dir,
            &[
                "jog", "--serial", &sim.pty, "--arm", &new_s, "--theta1", "37.3", "--theta2",
                "-21.7",
            ],
        );
        assert!(o.status.success(), "{}", stderr(&o));
        let per = periods(&sim.pulses());
        let end = per[per.len() - 1];
        // The true servos' pulses for 37.3° and −21.7°.
        let truth = [600.0 + 10.0 * 37.3, 1450.0 - 10.5 * -21.7];
        println!(
            "calibrate: jog with the written file: {:?} µs on the pins, true servos {truth:?}",
            end.us
        );
        for (got, want) in end.us.iter().zip(truth) {
            assert!((got - want).abs() <= 1.0, "{:?} against {truth:?}", end.us);
        }

        // The cable pulled in the middle of a calibration.
        let other = dir.join("other.toml");
        let mut pty = Pty::open();
        let mut child = pty.spawn(
            dir,
            &[
                "calibrate",
                "--serial",
                &sim.pty,
                "--out",
                &other.to_string_lossy(),
            ],
        );
        pty.wait_for("Enter: write the arm file", Duration::from_secs(30));
        sim.signal(libc::SIGUSR1);
        std::thread::sleep(Duration::from_millis(300));
        pty.type_keys(b"+");
        let status = wait_child(&mut child, Duration::from_secs(30));
        std::thread::sleep(Duration::from_millis(100));
        let screen = pty.text();
        println!("calibrate, unplugged:\n{screen}");
        assert_eq!(status.code(), Some(1), "{screen}");
        let last = screen.lines().last().unwrap_or_default();
        assert!(
            last.starts_with("mimic: error: ") && last.contains("link lost"),
            "{last:?}"
        );
        assert!(!other.exists());
        sim.signal(libc::SIGUSR2);
        let _ = sim.next_pty(Duration::from_secs(5));
        sim.stop();
    });
}

/// Movements by name: `replay --name` saves one, `play NAME` plays it
/// (twice with `--loop 2`), on the arm it was planned for only; a minimal
/// CSV from a notebook plays, and a bad value in one is refused by line and
/// column before anything moves.
#[test]
fn saved_movements_and_minimal_csvs_play_through_the_binary() {
    if skip_without_firmware("saved_movements_and_minimal_csvs_play_through_the_binary") {
        return;
    }
    with_watchdog("movements by name", Duration::from_secs(240), || {
        let sim = Sim::start();
        let dir = sim.dir.path();
        let ok = |o: &Output, what: &str| {
            assert!(o.status.success(), "{what}: {}{}", stdout(o), stderr(o));
            stdout(o)
        };
        ok(
            &run(
                dir,
                &words("synth --seconds 1 --size 320x240 --out clip.mp4"),
            ),
            "synth",
        );
        let out = ok(
            &run(
                dir,
                &words("replay clip.mp4 --out r --detector skin --name wave --library lib"),
            ),
            "replay --name",
        );
        assert!(out.contains("saved as         wave"), "{out}");
        // The name is taken now: refused, and the first is kept.
        let o = run(
            dir,
            &words("replay clip.mp4 --out r2 --detector skin --name wave --library lib"),
        );
        crate::common::assert_clear_failure(&o, "exists already");
        assert!(
            !dir.join("r2").exists(),
            "nothing written for a refused name"
        );
        let out = ok(&run(dir, &["list", "--library", "lib"]), "list");
        assert!(out.contains("wave") && out.contains("clip.mp4"), "{out}");

        let commands = commands_in(&dir.join("lib/wave/trajectory.csv"), "the saved trajectory");
        let out = ok(
            &run(
                dir,
                &[
                    "play",
                    "wave",
                    "--library",
                    "lib",
                    "--serial",
                    &sim.pty,
                    "--loop",
                    "2",
                    "--no-rest",
                ],
            ),
            "play wave --loop 2",
        );
        let [sent, acked, refused, skipped] = link_counts(&out);
        assert_eq!((acked, refused), (sent, 0), "{out}");
        // Both laps' commands, plus the approaches' targets.
        assert!(sent + skipped >= 2 * commands.len() as u64, "{out}");

        // Another arm: refused, never sent as it is.
        let other = mimic::arm::Arm {
            name: "other".into(),
            ..mimic::arm::Arm::default_arm()
        };
        std::fs::write(dir.join("other.toml"), other.to_toml()).unwrap();
        let o = run(
            dir,
            &[
                "play",
                "wave",
                "--library",
                "lib",
                "--arm",
                "other.toml",
                "--serial",
                &sim.pty,
            ],
        );
        crate::common::assert_clear_failure(&o, "planned for the arm \"paper-2link\"");

        // A notebook's CSV: three columns.
        let mut csv = String::from("t_s,theta1_deg,theta2_deg\n");
        for k in 0..15 {
            csv += &format!("{},{},{}\n", k as f64 / 15.0, 40.0 + k as f64, -20.0);
        }
        std::fs::write(dir.join("mini.csv"), &csv).unwrap();
        let out = ok(
            &run(
                dir,
                &["play", "mini.csv", "--serial", &sim.pty, "--no-rest"],
            ),
            "play mini.csv",
        );
        let [sent, _, refused, skipped] = link_counts(&out);
        assert!(sent + skipped >= 15 && refused == 0, "{out}");
        std::fs::write(
            dir.join("bad.csv"),
            csv.replace("0.2,43,-20", "0.2,nan,-20"),
        )
        .unwrap();
        let o = run(dir, &["play", "bad.csv", "--serial", &sim.pty]);
        crate::common::assert_clear_failure(
            &o,
            "bad.csv:5: column theta1_deg: not a finite number",
        );
        sim.stop();
    });
}
