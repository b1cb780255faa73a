//! Playing a movement on the arm: the one playback behind `mimic play`,
//! `mimic replay --serial` and `mimic jog`.
//!
//! ```text
//! let commands = playback::load(path, &arm)?;        // or commands_of(&plan.rows)
//! let played = playback::play(&commands, &arm, port, &PlayOptions::for_arm(&arm), Some(&cancel), None)?;
//! if played.interrupted { /* the arm holds where it was */ }
//! ```
//!
//! [`play`] checks every command against the arm before the port is opened,
//! raises the firmware's watchdog for slow playback, sets the firmware's
//! speed limit from the arm file's joint speeds ([`playing_step_us`]), moves
//! the arm gently from wherever it is to the first pose at the arm file's
//! approach speed ([`approach_step_us`]), sends the commands at their
//! absolute deadlines and, at the end, returns to the arm file's rest pose
//! if it has one. A cancel flag (Ctrl-C, see [`crate::engine::signals::watch`])
//! stops the sending within one 10 ms nap; the arm then holds where it is
//! and does not go to rest.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use thiserror::Error;

use crate::arm::kinematics::Joints;
use crate::arm::serial::{
    arm_limits, Approach, LinkReport, Observer, SerialArm, SerialArmError, SerialConfig, JOINTS,
    JOINT_NAMES,
};
use crate::arm::servo::ServoError;
use crate::arm::Arm;
use crate::output::trajectory::{read_commands, Command, Row, TrajectoryError};

/// The firmware's PWM period, s: its speed limit is per period.
pub const PERIOD_S: f64 = 0.020;

/// Why a playback refused or failed.
#[derive(Debug, Error)]
pub enum PlayError {
    #[error(transparent)]
    Trajectory(#[from] TrajectoryError),
    #[error(
        "{origin}: frame {frame}: {joint} pulse {pulse_us} µs is outside the arm's range \
         {min_us}..{max_us} µs (nothing was sent)"
    )]
    OutOfLimits {
        origin: String,
        frame: u64,
        joint: &'static str,
        pulse_us: u16,
        min_us: u16,
        max_us: u16,
    },
    #[error("{origin}: frame {frame}: t_s = {t_s} is not after the previous row's {prev_s} (nothing was sent)")]
    Time {
        origin: String,
        frame: u64,
        t_s: f64,
        prev_s: f64,
    },
    #[error("{origin}: no servo commands to play")]
    Empty { origin: String },
    #[error("--speed {speed} must be a positive, finite number")]
    Speed { speed: f64 },
    #[error(
        "θ{joint_no} = {value_deg}° is outside the {joint}'s limits {min_deg}°..{max_deg}° \
         (arm {arm:?})"
    )]
    PoseOutOfLimits {
        arm: String,
        joint_no: u8,
        joint: &'static str,
        value_deg: f64,
        min_deg: f64,
        max_deg: f64,
    },
    #[error("the {what} cannot be commanded: {source}")]
    Pose {
        what: &'static str,
        #[source]
        source: ServoError,
    },
    #[error(transparent)]
    Serial(#[from] SerialArmError),
}

/// Options of [`play`].
#[derive(Clone, Debug, PartialEq)]
pub struct PlayOptions {
    /// The link; its `max_step_us` is the firmware's speed limit during the
    /// movement ([`PlayOptions::for_arm`] sets it from the arm file).
    pub serial: SerialConfig,
    /// Playback speed: 1 = the recorded frame rate, 0.5 = half speed.
    pub speed: f64,
    /// Move to the first pose at the approach speed before the movement
    /// (otherwise the first command is sent as it is).
    pub approach: bool,
    /// At the end (not after a cancel), go to the arm file's rest pose, if
    /// it gives one.
    pub rest: bool,
    /// Play the movement this many times (at least 1); between two plays
    /// the arm goes back to the first pose at the approach speed.
    pub loops: u32,
}

impl Default for PlayOptions {
    /// No speed limit in the firmware (every command is output as sent),
    /// the gentle start and the rest pose on.
    fn default() -> Self {
        PlayOptions {
            serial: SerialConfig::default(),
            speed: 1.0,
            approach: true,
            rest: true,
            loops: 1,
        }
    }
}

impl PlayOptions {
    /// The defaults, with the firmware's speed limit from the arm file's
    /// joint speeds ([`playing_step_us`]): what the command line uses.
    pub fn for_arm(arm: &Arm) -> Self {
        PlayOptions {
            serial: SerialConfig {
                max_step_us: playing_step_us(arm),
                ..SerialConfig::default()
            },
            ..PlayOptions::default()
        }
    }
}

/// The firmware's speed limit for joint speeds `deg_s` (shoulder, elbow):
/// µs per 20 ms period = speed × µs per degree × 0.02, rounded down (after
/// adding a millionth of a µs, for µs per degree written as a rounded
/// decimal such as 11.111111111111), the smaller of the two joints (the
/// protocol has one limit for both), at least 1.
pub fn step_us_for(arm: &Arm, deg_s: [f64; JOINTS]) -> u16 {
    let servos = [&arm.shoulder_servo, &arm.elbow_servo];
    let step = servos
        .iter()
        .zip(deg_s)
        .map(|(s, v)| v * s.us_per_deg.abs() * PERIOD_S)
        .fold(f64::INFINITY, f64::min);
    if step.is_nan() {
        1
    } else {
        (step + 1e-6).floor().clamp(1.0, f64::from(u16::MAX)) as u16
    }
}

/// The speed limit during a movement, from the arm file's
/// `max_speed_deg_s` per joint.
pub fn playing_step_us(arm: &Arm) -> u16 {
    step_us_for(
        arm,
        [
            arm.joint_motion[0].max_speed_deg_s,
            arm.joint_motion[1].max_speed_deg_s,
        ],
    )
}

/// The speed limit while approaching a pose, from the arm file's
/// `approach_speed_deg_s`.
pub fn approach_step_us(arm: &Arm) -> u16 {
    let v = arm.motion.approach_speed_deg_s;
    step_us_for(arm, [v, v])
}

/// What a playback did.
#[derive(Clone, Debug, PartialEq)]
pub struct Played {
    /// The link's account of the movement's commands.
    pub report: LinkReport,
    /// Stopped by the cancel flag: the arm holds where it was.
    pub interrupted: bool,
    /// The move to the first pose, if there was one.
    pub start: Option<Approach>,
    /// The move to the rest pose at the end, if there was one.
    pub rest: Option<Approach>,
}

/// The commanded rows of a learned path (rows without pulses are left out).
pub fn commands_of(rows: &[Row]) -> Vec<Command> {
    rows.iter()
        .filter_map(|r| {
            Some(Command {
                frame: r.frame,
                // A time-scaled plan plays at the arm's pace.
                t_s: r.t_arm_s.unwrap_or(r.t_s),
                pulse_us: r.pulse_us?,
            })
        })
        .collect()
}

/// Reads a trajectory file's commands and checks them against the arm.
pub fn load(path: &Path, arm: &Arm) -> Result<Vec<Command>, PlayError> {
    let commands = read_commands(path, arm)?;
    check_commands(&path.display().to_string(), &commands, arm)?;
    Ok(commands)
}

/// Checks commands against the arm before anything moves: at least one,
/// every pulse inside its servo's range, times finite and increasing.
/// `origin` names them in the error (a file, "the replay").
pub fn check_commands(origin: &str, commands: &[Command], arm: &Arm) -> Result<(), PlayError> {
    let limits = arm_limits(arm);
    if commands.is_empty() {
        return Err(PlayError::Empty {
            origin: origin.into(),
        });
    }
    let mut prev: Option<f64> = None;
    for c in commands {
        for ((joint, r), &us) in JOINT_NAMES.iter().zip(&limits).zip(&c.pulse_us) {
            if us < r.min_us || us > r.max_us {
                return Err(PlayError::OutOfLimits {
                    origin: origin.into(),
                    frame: c.frame,
                    joint,
                    pulse_us: us,
                    min_us: r.min_us,
                    max_us: r.max_us,
                });
            }
        }
        if !c.t_s.is_finite() || prev.is_some_and(|t| c.t_s <= t) {
            return Err(PlayError::Time {
                origin: origin.into(),
                frame: c.frame,
                t_s: c.t_s,
                prev_s: prev.unwrap_or(f64::NAN),
            });
        }
        prev = Some(c.t_s);
    }
    Ok(())
}

/// The pulses of a pose, after checking it against the arm's joint limits.
pub fn pose_pulses(arm: &Arm, theta_deg: [f64; JOINTS]) -> Result<[u16; JOINTS], PlayError> {
    let limits = [arm.kin.shoulder, arm.kin.elbow];
    for (k, ((&v, lim), joint)) in theta_deg.iter().zip(&limits).zip(JOINT_NAMES).enumerate() {
        if !(v.is_finite() && v >= lim.min_deg && v <= lim.max_deg) {
            return Err(PlayError::PoseOutOfLimits {
                arm: arm.name.clone(),
                joint_no: k as u8 + 1,
                joint,
                value_deg: v,
                min_deg: lim.min_deg,
                max_deg: lim.max_deg,
            });
        }
    }
    arm.pulses_us(Joints::from_deg(theta_deg[0], theta_deg[1]))
        .map_err(|source| PlayError::Pose {
            what: "pose",
            source,
        })
}

/// The arm file's rest pose as pulses, if it gives one.
pub fn rest_pulses(arm: &Arm) -> Result<Option<[u16; JOINTS]>, PlayError> {
    arm.motion
        .rest
        .map(|r| arm.pulses_us(r))
        .transpose()
        .map_err(|source| PlayError::Pose {
            what: "rest pose",
            source,
        })
}

/// The watchdog a playback needs: the configured one, or more if frames
/// are further apart than it allows (with margin for one PWM period and
/// scheduling), capped at what the firmware accepts.
fn watchdog_for(commands: &[Command], speed: f64, configured_ms: u16) -> u16 {
    let gap_s = commands
        .windows(2)
        .map(|w| (w[1].t_s - w[0].t_s) / speed)
        .fold(0.0f64, f64::max);
    let needed_ms = (gap_s * 1000.0 * 1.5 + 40.0).ceil();
    if needed_ms > f64::from(configured_ms) {
        needed_ms.min(10_000.0) as u16
    } else {
        configured_ms
    }
}

/// Plays `commands` (checked with [`check_commands`] first, as `origin`)
/// on the arm at `port`, at their times divided by `opts.speed`; see the
/// [module documentation](self). `cancel` stops it early (the arm holds);
/// [`Played::interrupted`] says so.
pub fn play(
    origin: &str,
    commands: &[Command],
    arm: &Arm,
    port: &str,
    opts: &PlayOptions,
    cancel: Option<&AtomicBool>,
    observer: Option<Observer>,
) -> Result<Played, PlayError> {
    if !(opts.speed.is_finite() && opts.speed > 0.0) {
        return Err(PlayError::Speed { speed: opts.speed });
    }
    check_commands(origin, commands, arm)?;
    let rest = rest_pulses(arm)?;
    let mut cfg = opts.serial.clone();
    cfg.watchdog_ms = watchdog_for(commands, opts.speed, cfg.watchdog_ms);
    let mut link = SerialArm::open_for_arm(port, arm, &cfg)?;
    if let Some(f) = observer {
        link.set_observer(f);
    }
    let cancelled = || cancel.is_some_and(|c| c.load(Ordering::Acquire));
    let step = approach_step_us(arm);
    let mut start = None;
    for lap in 0..opts.loops.max(1) {
        if cancelled() {
            break;
        }
        if opts.approach || lap > 0 {
            // From wherever the arm is (after a lap: the movement's end).
            let from = if lap == 0 { rest } else { None };
            let moved = link.approach("start pose", commands[0].pulse_us, step, from, cancel)?;
            start.get_or_insert(moved);
        }
        if !cancelled() {
            let t0 = commands[0].t_s;
            let speed = opts.speed;
            link.send_paced(
                commands.iter().map(|c| ((c.t_s - t0) / speed, c.pulse_us)),
                cancel,
            )?;
        }
    }
    let mut rest_move = None;
    if cancelled() {
        link.hold()?;
    } else if let (true, Some(r)) = (opts.rest, rest) {
        rest_move = Some(link.approach("rest pose", r, step, None, cancel)?);
    }
    let interrupted = cancelled();
    Ok(Played {
        report: link.finish()?,
        interrupted,
        start,
        rest: rest_move,
    })
}

/// Moves the arm to one pose (`theta_deg`, checked against the arm's joint
/// limits first) at the approach speed, and holds it there (`mimic jog`).
pub fn jog(
    theta_deg: [f64; JOINTS],
    arm: &Arm,
    port: &str,
    serial: &SerialConfig,
    cancel: Option<&AtomicBool>,
    observer: Option<Observer>,
) -> Result<(Approach, LinkReport), PlayError> {
    let to = pose_pulses(arm, theta_deg)?;
    let rest = rest_pulses(arm)?;
    let mut link = SerialArm::open_for_arm(port, arm, serial)?;
    if let Some(f) = observer {
        link.set_observer(f);
    }
    let a = link.approach("pose", to, approach_step_us(arm), rest, cancel)?;
    Ok((a, link.finish()?))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(frame: u64, t_s: f64, a: u16, b: u16) -> Command {
        Command {
            frame,
            t_s,
            pulse_us: [a, b],
        }
    }

    #[test]
    fn watchdog_grows_for_slow_playback() {
        let c = vec![
            cmd(0, 0.0, 1500, 1500),
            cmd(1, 1.0 / 30.0, 1500, 1500),
            cmd(2, 2.0 / 30.0, 1500, 1500),
        ];
        assert_eq!(watchdog_for(&c, 1.0, 250), 250);
        // At a tenth of the speed frames are 333 ms apart.
        assert_eq!(watchdog_for(&c, 0.1, 250), 540);
        assert_eq!(watchdog_for(&c, 0.0001, 250), 10_000);
    }

    #[test]
    fn commands_are_checked_against_the_arm() {
        let arm = Arm::default_arm();
        let p = "t.csv";
        assert!(check_commands(p, &[cmd(0, 0.0, 500, 2500), cmd(1, 0.1, 1889, 500)], &arm).is_ok());
        let e = check_commands(p, &[cmd(0, 0.0, 1500, 1500), cmd(7, 0.1, 1500, 2600)], &arm)
            .unwrap_err();
        assert!(matches!(
            e,
            PlayError::OutOfLimits {
                frame: 7,
                joint: "elbow",
                pulse_us: 2600,
                ..
            }
        ));
        let msg = e.to_string();
        assert!(
            msg.starts_with("t.csv: frame 7: elbow pulse 2600 µs"),
            "{msg}"
        );
        let e = check_commands(p, &[cmd(0, 0.2, 1500, 1500), cmd(1, 0.1, 1500, 1500)], &arm)
            .unwrap_err();
        assert!(matches!(e, PlayError::Time { frame: 1, .. }), "{e}");
        assert!(check_commands(p, &[cmd(0, f64::NAN, 1500, 1500)], &arm).is_err());
        let e = check_commands("the replay", &[], &arm).unwrap_err();
        assert_eq!(e.to_string(), "the replay: no servo commands to play");
    }

    #[test]
    fn step_limits_come_from_the_arm_file() {
        let mut arm = Arm::default_arm();
        // 300 °/s × 11.11 µs/° × 0.02 s = 66.7 µs per period.
        assert_eq!(playing_step_us(&arm), 66);
        // 30 °/s: 6.67 µs.
        assert_eq!(approach_step_us(&arm), 6);
        // The slower joint sets the one limit; µs per degree of either sign.
        arm.joint_motion[1].max_speed_deg_s = 90.0;
        arm.elbow_servo.direction = -1;
        // 90 × 11.111111111111 × 0.02 = 19.99999999: the decimal's 20.
        assert_eq!(playing_step_us(&arm), 20);
        arm.elbow_servo.us_per_deg = 20.0;
        assert_eq!(step_us_for(&arm, [300.0, 90.0]), 36);
        assert_eq!(step_us_for(&arm, [300.0, 89.0]), 35);
        // Never 0 (which would mean no limit at all), never past u16.
        assert_eq!(step_us_for(&arm, [0.01, 0.01]), 1);
        assert_eq!(step_us_for(&arm, [1e9, 1e9]), u16::MAX);
        assert_eq!(step_us_for(&arm, [f64::NAN, 1.0]), 1);
    }

    #[test]
    fn poses_are_checked_against_the_joint_limits() {
        let arm = Arm::default_arm();
        assert_eq!(pose_pulses(&arm, [90.0, 0.0]).unwrap(), [1500, 1500]);
        assert_eq!(pose_pulses(&arm, [0.0, -90.0]).unwrap(), [500, 500]);
        let e = pose_pulses(&arm, [130.0, 0.0]).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("θ1 = 130° is outside the shoulder's limits 0°..125°"),
            "{e}"
        );
        let e = pose_pulses(&arm, [10.0, f64::NAN]).unwrap_err();
        assert!(matches!(e, PlayError::PoseOutOfLimits { joint_no: 2, .. }));
        assert_eq!(rest_pulses(&arm).unwrap(), None);
    }

    #[test]
    fn commands_of_a_plan_skip_rows_without_pulses() {
        let rows = vec![
            Row {
                frame: 3,
                t_s: 0.1,
                pulse_us: Some([1000, 2000]),
                ..Row::default()
            },
            Row {
                frame: 4,
                t_s: 0.2,
                ..Row::default()
            },
        ];
        assert_eq!(commands_of(&rows), vec![cmd(3, 0.1, 1000, 2000)]);
    }
}
