//! The arm firmware, end to end: the real `firmware/build/mimic_arm.elf` on a
//! simulated ATmega328P (`firmware/build/mimic-arm-sim`, simavr), driven by
//! mimic's serial sink over a pseudo-terminal, with every servo pulse the
//! chip puts on pins 9 and 10 recorded and checked.
//!
//! `make -C firmware` is run once, from the first test that needs it. A test
//! skips (and says why) only when a tool the build needs is absent from the
//! machine, and under `CI=true` not even then; a build that fails fails
//! every test with the compiler's message (`firmware/build.rs`; `setup.sh`
//! installs gcc-avr, avr-libc, simavr and libsimavr-dev). Tests that could
//! hang run under a watchdog that shows the simulator's output.
//!
//! * this file: the firmware in the loop (a synthetic demonstration planned
//!   by mimic and played through the simulated firmware), the same with a
//!   servo calibration the host gets wrong, and a broken C build;
//! * `firmware/link.rs`: pacing, watchdog, corruption, cable pull (also
//!   under the live pipeline's sink), busy port, and fake devices (silent,
//!   noisy, wrong version);
//! * `firmware/cli.rs`: `mimic play`, `replay --serial` and `ports` through
//!   the binary;
//! * `firmware/harness.rs`, `firmware/build.rs`: building, running the
//!   simulator, reading pulses.

mod common;

#[path = "firmware/build.rs"]
mod build;
#[path = "firmware/cli.rs"]
mod cli;
#[path = "firmware/harness.rs"]
mod harness;
#[path = "firmware/link.rs"]
mod link;

use std::time::Duration;

use harness::*;
use mimic::arm::kinematics::{Joints, TwoLink};
use mimic::arm::playback::{load, play, PlayOptions};
use mimic::arm::serial::LinkReport;
use mimic::arm::servo::ServoCalibration;
use mimic::arm::Arm;
use mimic::plan::{plan, Observation, Plan, PlanConfig};
use mimic::stages::detect::{Detection, Source};
use mimic::stages::source::file::FrameMeta;
use mimic::synth::{Motion, SynthConfig, SynthRenderer};

/// The joint angle a measured (fractional) pulse width commands, by the
/// calibration `s` (the host's own, in the quantisation check).
fn angle_deg(s: &ServoCalibration, us: f64) -> f64 {
    (us - s.offset_us) / (f64::from(s.direction) * s.us_per_deg)
}

/// The detections of a synthetic waving demonstration of `seconds`: its
/// ground-truth palm positions.
fn wave(seconds: f64) -> Vec<Observation> {
    let cfg = SynthConfig {
        motion: Motion::Wave,
        seconds,
        ..SynthConfig::default()
    };
    let synth = SynthRenderer::new(cfg).expect("synthetic demonstration");
    let radius = synth.palm_length_px() / 2.0;
    (0..synth.frame_count())
        .map(|k| {
            let t = synth.truth(k);
            Observation {
                meta: FrameMeta {
                    index: t.frame,
                    t_s: t.t_s,
                },
                hand: Some(Detection {
                    x: t.x_px,
                    y: t.y_px,
                    radius,
                    confidence: 1.0,
                    source: Source::Skin,
                }),
                landmarks: None,
            }
        })
        .collect()
}

/// A demonstration planned for an arm and played with `mimic play`'s code
/// into the simulated firmware.
struct InTheLoop {
    planned: Plan,
    /// Per commanded frame: time from the first (s), pulses, planned point.
    rows: Vec<(f64, [u16; 2], [f64; 2])>,
    per: Vec<Period>,
    /// Per row, the period showing its pulses.
    found: Vec<Option<usize>>,
    report: LinkReport,
    stats: SimStats,
}

/// Plans `obs` for `arm` (stages 3–7), writes the trajectory file and
/// plays it into a fresh simulator. Runs on the calling thread, which must
/// be the watchdog's.
fn in_the_loop(obs: &[Observation], arm: &Arm) -> InTheLoop {
    // The frames the synthetic wave is drawn in (its detections are
    // model-free, so the size only bounds them).
    let d = SynthConfig::default();
    let size = [d.width as f64, d.height as f64];
    let planned = plan(obs, size, arm, &PlanConfig::default()).expect("plan");
    let sim = Sim::start();
    let path = sim.dir.path().join("trajectory.csv");
    std::fs::write(&path, mimic::output::trajectory::to_csv(&planned.rows))
        .expect("write trajectory");
    let commands = load(&path, arm).expect("the trajectory file");
    // No speed limit in the firmware (`PlayOptions::default()`): every
    // command is output as sent, which is what this test checks.
    let report = play(
        "trajectory.csv",
        &commands,
        arm,
        &sim.pty,
        &PlayOptions::default(),
        None,
        None,
    )
    .expect("play into the simulated arm")
    .report;
    let (stats, pulses) = sim.stop();
    let per = periods(&pulses);
    let rows: Vec<(f64, [u16; 2], [f64; 2])> = planned
        .rows
        .iter()
        .filter_map(|r| Some((r.t_arm_s.unwrap_or(r.t_s), r.pulse_us?, r.arm?)))
        .collect();
    assert!(!rows.is_empty(), "nothing planned");
    let t0 = rows[0].0;
    let timed: Vec<(f64, [u16; 2])> = rows.iter().map(|(t, p, _)| (t - t0, *p)).collect();
    let found = match_commands_timed(&timed, &per, 0.1);
    InTheLoop {
        planned,
        rows,
        per,
        found,
        report,
        stats,
    }
}

impl InTheLoop {
    fn missing(&self) -> u64 {
        self.found.iter().filter(|f| f.is_none()).count() as u64
    }

    /// The executed-path error of every frame found on the pins: its two
    /// pulses turned into joint angles by `angles`, through the forward
    /// kinematics of `kin`, against the planned point (m).
    fn errors(&self, kin: &TwoLink, angles: impl Fn([f64; 2]) -> Joints) -> Vec<f64> {
        self.rows
            .iter()
            .zip(&self.found)
            .filter_map(|((_, _, target), f)| {
                let p = kin.fk(angles(self.per[(*f)?].us));
                Some(((p[0] - target[0]).powi(2) + (p[1] - target[1]).powi(2)).sqrt())
            })
            .collect()
    }

    /// `e` as % of the planned path's extent.
    fn pct(&self, e: f64) -> f64 {
        100.0 * e / self.planned.extent_m
    }

    /// What every run must show for its error figures to mean anything:
    /// every pulse on the pins was commanded, the firmware counted no bad,
    /// clamped or refused frame, and (nearly) every frame was sent and is
    /// on the pins, so that an error statistic is over most of the frames.
    fn assert_complete(&self, what: &str) {
        let n = self.rows.len() as u64;
        for p in &self.per {
            assert!(
                self.rows.iter().any(|(_, c, _)| *c == p.whole_us()),
                "{what}: pulse {:?} at {} µs was never commanded",
                p.us,
                p.t_us
            );
        }
        assert_eq!(self.report.sent + self.report.skipped, n, "{what}");
        // Skipped: the host was already past the next frame's deadline.
        // Measured: 0 (`cargo test --release --test firmware in_the_loop
        // -- --nocapture`, the "host skipped" figure).
        assert!(
            self.report.skipped <= n / 50,
            "{what}: {} of {n} frames skipped",
            self.report.skipped
        );
        // A frame whose command reached the simulator within the same 20 ms
        // PWM period as the next one yields no pulse of its own. Host-side
        // lateness explains most of those; a pause of the virtual machine
        // that stalls the simulator while the host keeps its deadlines can
        // bunch a few more, hence 2 % more, and never more than 5 % in all.
        // Measured: 0 missing.
        let missing = self.missing();
        assert!(
            missing <= self.report.skipped + 2 * self.report.late_sends + n / 50
                && missing <= n / 20,
            "{what}: {missing} of {n} commanded frames produced no pulse"
        );
        let dev = self.report.device.expect("device status");
        assert_eq!(
            (dev.bad_frames, dev.clamped, dev.rejected),
            (0, 0, 0),
            "{what}: {dev:?}"
        );
    }

    fn print(&self, what: &str) {
        println!(
            "{what}: {} frames planned, {} on the pins ({} missing; host skipped {}, {} sent >10 ms late); \
             path extent {:.1} mm; lateness mean {:.3} ms, max {:.3} ms; {}",
            self.rows.len(),
            self.rows.len() as u64 - self.missing(),
            self.missing(),
            self.report.skipped,
            self.report.late_sends,
            self.planned.extent_m * 1e3,
            self.report.lateness.mean_s() * 1e3,
            self.report.lateness.max_s() * 1e3,
            self.stats.line
        );
    }
}

/// A synthetic waving demonstration (ground-truth palm positions as the
/// detections), planned by mimic's stages 3–7, written as a trajectory file
/// and played with `mimic play`'s code into the simulated firmware: every
/// commanded frame produced its pulse, and the pulses measured on the pins,
/// read back with the host's own servo calibration and put through the
/// forward kinematics, are the planned path up to the command quantisation
/// (the rounding to whole µs): the firmware adds nothing. With the host's
/// calibration on both sides this cannot see a wrong calibration; that is
/// the next test.
#[test]
fn firmware_in_the_loop_follows_the_planned_path() {
    if skip_without_firmware("firmware_in_the_loop_follows_the_planned_path") {
        return;
    }
    with_watchdog("firmware-in-the-loop", Duration::from_secs(120), || {
        let arm = Arm::default_arm();
        let run = in_the_loop(&wave(6.0), &arm);
        run.print("firmware in the loop");
        run.assert_complete("firmware in the loop");
        let errors = run.errors(&arm.kin, |us| {
            Joints::from_deg(
                angle_deg(&arm.shoulder_servo, us[0]),
                angle_deg(&arm.elbow_servo, us[1]),
            )
        });
        let (mean_m, max_m) = mean_max(&errors);
        let own = run.planned.quantisation_max_pct();
        println!(
            "firmware in the loop: command quantisation through the firmware max {:.3} % ({:.3} mm), \
             mean {:.3} % of the path extent, over {} frames; the plan's own command quantisation max {:.3} %",
            run.pct(max_m),
            max_m * 1e3,
            run.pct(mean_m),
            errors.len(),
            own
        );
        assert!(
            errors.len() as u64 >= run.rows.len() as u64 * 95 / 100,
            "{} of {} frames measured",
            errors.len(),
            run.rows.len()
        );
        // The pins carry exactly the commanded whole µs: through the
        // firmware the figure is the plan's own, never more.
        assert!(
            run.pct(max_m) <= own + 1e-9,
            "the firmware added error: {:.4} % against the plan's {:.4} %",
            run.pct(max_m),
            own
        );
        // Measured: 0.081 % (`cargo test --release --test firmware
        // in_the_loop_follows -- --nocapture`, the "command quantisation
        // through the firmware" line; deterministic: the same plan, exact
        // pulses). Twice that.
        assert!(
            run.pct(max_m) <= 0.16,
            "command quantisation {:.3} % of the path extent",
            run.pct(max_m)
        );
    });
}

/// A servo as it is on the arm: its own pulse → horn-angle law, which a
/// bench measurement of the servo would give. Known to this test only:
/// the pins are read with it, never with the host's arm file.
#[derive(Clone, Copy, Debug)]
struct TrueServo {
    offset_us: f64,
    direction: f64,
    us_per_deg: f64,
}

impl TrueServo {
    /// The joint angle the servo goes to for a pulse of `us`.
    fn angle_deg(&self, us: f64) -> f64 {
        (us - self.offset_us) / (self.direction * self.us_per_deg)
    }

    /// What an arm file that describes this servo correctly says.
    fn calibration(&self) -> ServoCalibration {
        ServoCalibration {
            offset_us: self.offset_us,
            direction: if self.direction < 0.0 { -1 } else { 1 },
            us_per_deg: self.us_per_deg,
            min_us: 500,
            max_us: 2500,
        }
    }
}

/// The arm's servos. Not the default arm file's, so that a host left with
/// the default file would be wrong too: a 200° shoulder servo with 600 µs
/// at 0°, and an elbow servo mounted reversed, 10.5 µs/°.
const TRUE_SHOULDER: TrueServo = TrueServo {
    offset_us: 600.0,
    direction: 1.0,
    us_per_deg: 10.0,
};
const TRUE_ELBOW: TrueServo = TrueServo {
    offset_us: 1450.0,
    direction: -1.0,
    us_per_deg: 10.5,
};

/// An arm file with these servo calibrations (the default arm's links and
/// limits), written to `dir` and loaded as `mimic` loads one.
fn arm_file(
    dir: &std::path::Path,
    name: &str,
    shoulder: ServoCalibration,
    elbow: ServoCalibration,
) -> Arm {
    let arm = Arm {
        name: name.to_string(),
        shoulder_servo: shoulder,
        elbow_servo: elbow,
        ..Arm::default_arm()
    };
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, arm.to_toml()).expect("write the arm file");
    Arm::load(&path).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// The honest arm-path check: the pins are read with the servos' own
/// calibration ([`TrueServo`]), while the host plans with an arm file. With
/// the right file the executed path is the planned one up to the command
/// quantisation; with a file whose calibration is off (offset by 5°,
/// direction reversed, µs per degree 10 % high) the check sees the error,
/// far above the quantisation.
#[test]
fn a_wrong_servo_calibration_shows_in_the_executed_path() {
    if skip_without_firmware("a_wrong_servo_calibration_shows_in_the_executed_path") {
        return;
    }
    with_watchdog("true servo", Duration::from_secs(180), || {
        let dir = tempfile::tempdir().expect("temp dir");
        let right_s = TRUE_SHOULDER.calibration();
        let right_e = TRUE_ELBOW.calibration();
        // Each wrong file with the smallest mean error (% of the path
        // extent) the check must show: half of what it measures (the
        // "true servo, …" lines of `cargo test --release --test firmware
        // wrong_servo -- --nocapture`; deterministic: the same plan, exact
        // pulses).
        let cases = [
            ("right", right_s, right_e, 0.0),
            (
                // Measured: mean 6.15 %, max 6.76 %.
                "shoulder-offset-5deg",
                ServoCalibration {
                    offset_us: right_s.offset_us + 5.0 * right_s.us_per_deg,
                    ..right_s
                },
                right_e,
                3.0,
            ),
            (
                // Measured: mean 69.1 %, max 80.1 %.
                "elbow-direction-reversed",
                right_s,
                ServoCalibration {
                    direction: -right_e.direction,
                    ..right_e
                },
                35.0,
            ),
            (
                // Measured: mean 8.04 %, max 14.8 %.
                "shoulder-us-per-deg-10pct-high",
                ServoCalibration {
                    us_per_deg: right_s.us_per_deg * 1.1,
                    ..right_s
                },
                right_e,
                4.0,
            ),
        ];
        let obs = wave(3.0);
        let mut figures = Vec::new();
        for (name, shoulder, elbow, least_mean) in cases {
            let host = arm_file(dir.path(), name, shoulder, elbow);
            let run = in_the_loop(&obs, &host);
            run.print(name);
            run.assert_complete(name);
            // The arm's true kinematics: the file's links are right, only
            // the servo calibration may not be.
            let errors = run.errors(&Arm::default_arm().kin, |us| {
                Joints::from_deg(TRUE_SHOULDER.angle_deg(us[0]), TRUE_ELBOW.angle_deg(us[1]))
            });
            assert!(
                errors.len() as u64 >= run.rows.len() as u64 * 95 / 100,
                "{name}: {} of {} frames measured",
                errors.len(),
                run.rows.len()
            );
            let (mean_m, max_m) = mean_max(&errors);
            let quantisation = run.planned.quantisation_max_pct();
            println!(
                "true servo, {name} arm file: executed path vs planned max {:.3} % ({:.2} mm), mean {:.3} % \
                 of the path extent over {} frames; the plan's command quantisation max {:.3} %",
                run.pct(max_m),
                max_m * 1e3,
                run.pct(mean_m),
                errors.len(),
                quantisation
            );
            figures.push((
                name,
                run.pct(max_m),
                run.pct(mean_m),
                quantisation,
                least_mean,
            ));
        }
        let (_, right_max, _, right_q, _) = figures[0];
        // With the right file the pins read back through the true servos
        // give the plan's own quantisation: the rounding is all there is.
        assert!(
            right_max <= right_q + 1e-9,
            "right calibration: {right_max:.4} % against the quantisation {right_q:.4} %"
        );
        // Measured: 0.085 % (the "true servo, right" line). Twice that.
        assert!(right_max <= 0.17, "right calibration: {right_max:.3} %");
        for &(name, max, mean, q, least_mean) in &figures[1..] {
            assert!(
                max >= 10.0 * q.max(right_max) && mean >= least_mean,
                "{name}: the check missed a wrong calibration: max {max:.3} %, mean {mean:.3} % \
                 (quantisation {q:.3} %)"
            );
        }
    });
}

/// The "done when": a copy of `firmware/` broken on purpose (an
/// unused variable, an error under `-Werror`) makes the build report a
/// failure with the compiler's message, which fails the tests: not a skip,
/// with or without CI. Both builds the tests use: the AVR firmware with
/// the simulator, and the host-side C tests.
#[test]
fn a_broken_firmware_build_fails_the_tests_with_the_compilers_message() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let copy = tmp.path().join("firmware");
    build::copy_sources(&build::firmware_dir(), &copy).expect("copy firmware/");
    let source = copy.join("mimic_arm/src/mimic_protocol.c");
    let mut text = std::fs::read_to_string(&source).expect("read mimic_protocol.c");
    text.push_str("\nstatic int mimic_broken_on_purpose;\n");
    std::fs::write(&source, text).expect("break mimic_protocol.c");
    for target in [build::Target::HostBuild, build::Target::All] {
        let test = format!("broken build ({target:?})");
        let result = build::make(&copy, target);
        if let Err(build::BuildError::Missing(_)) = &result {
            // Skips (or, under CI, fails) like every other test without
            // the tools.
            if !build::decide(&result, &test, build::in_ci()).unwrap_or_else(|m| panic!("{m}")) {
                continue;
            }
        }
        let verdict = build::decide(&result, &test, false);
        let message = verdict.expect_err("a failed build must fail the test, not skip it or pass");
        println!("{message}");
        assert!(
            message.contains("mimic_broken_on_purpose")
                && message.contains("defined but not used")
                && message.contains("mimic_protocol.c"),
            "the compiler's message is missing: {message}"
        );
        assert!(message.contains("does not build"), "{message}");
    }
}

/// A skip is a decision: only a tool absent from the machine skips, and
/// under `CI=true` not even that; a failed build never skips.
#[test]
fn only_an_absent_tool_skips_and_never_under_ci() {
    // A PATH with nothing on it: every program is absent.
    let empty = tempfile::tempdir().expect("temp dir");
    let missing = build::missing_tools_on(build::Target::All, Some(empty.path().into()));
    println!("with an empty PATH: {missing:?}");
    for tool in ["make", "cc", "avr-gcc", "avr-objcopy"] {
        assert!(
            missing.iter().any(|m| m.starts_with(&format!("{tool} "))),
            "{tool} not reported missing: {missing:?}"
        );
    }
    let host = build::missing_tools_on(build::Target::HostBuild, Some(empty.path().into()));
    assert_eq!(host.len(), 2, "make and cc only: {host:?}");
    let absent = Err(build::BuildError::Missing(missing));
    assert_eq!(build::decide(&absent, "t", false), Ok(false));
    let e = build::decide(&absent, "t", true).expect_err("CI=true: a failure");
    assert!(e.contains("CI=true") && e.contains("avr-gcc"), "{e}");
    let failed = Err(build::BuildError::Failed {
        command: "make -C firmware all".into(),
        status: "exit status: 2".into(),
        output: "x.c:1:1: error: something".into(),
    });
    for ci in [false, true] {
        let e = build::decide(&failed, "t", ci).expect_err("a failed build fails");
        assert!(e.contains("x.c:1:1: error: something"), "{e}");
    }
    assert_eq!(build::decide(&Ok(()), "t", true), Ok(true));
}
