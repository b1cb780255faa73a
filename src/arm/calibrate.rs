//! `mimic calibrate`: finding each servo's calibration by moving the joint
//! and marking where it is.
//!
//! ```text
//! let mut c = Calibration::new(&old_arm);
//! c.key(Key::Plus);              // the joint one µs further; the caller sends c.pulses()
//! c.key(Key::Mark(Mark::Zero));  // "this is 0°"
//! ...
//! let new_arm = c.finish()?;     // offset_us, direction, us_per_deg, limits
//! ```
//!
//! Per joint (shoulder, then elbow) the user moves the servo in small steps
//! and marks where the joint is at 0° and at 90°, and, optionally, its two
//! mechanical limits. From the 0° and 90° marks: `offset_us` = the 0° pulse,
//! `direction` = the sign of (90° pulse − 0° pulse), `us_per_deg` = their
//! distance / 90. From the limit marks (in either order): the joint's
//! `min_deg`/`max_deg` and the servo's `min_us`/`max_us`. A joint without
//! marks keeps the old file's values. This module is the pure state
//! machine; the terminal and the arm link are `src/cli/calibrate.rs`.

use thiserror::Error;

use crate::arm::kinematics::JointLimits;
use crate::arm::servo::ServoCalibration;
use crate::arm::{Arm, ArmError};

/// The joints, in the order they are calibrated.
pub const JOINT_NAMES: [&str; 2] = ["shoulder", "elbow"];

/// What a key marks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mark {
    /// "The joint is at 0° now."
    Zero,
    /// "The joint is at +90° now."
    Ninety,
    /// "This is one of the joint's mechanical limits" (either one).
    LimitA,
    /// The other limit.
    LimitB,
}

/// A key of the step-through.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Key {
    /// One µs more / less (`+`, `-`).
    Plus,
    Minus,
    /// Ten µs more / less (right and left arrows).
    Right,
    Left,
    /// Fifty µs more / less (up and down arrows).
    Up,
    Down,
    Mark(Mark),
    /// On to the next joint (`n`, Tab).
    Next,
    /// Done: write the new arm file (Enter).
    Done,
    /// Leave without writing (`q`, Ctrl-C).
    Quit,
}

impl Key {
    /// The key for the bytes a terminal sends, if it is one.
    pub fn parse(bytes: &[u8]) -> Option<Key> {
        Some(match bytes {
            b"+" | b"=" => Key::Plus,
            b"-" | b"_" => Key::Minus,
            b"\x1b[C" | b"\x1bOC" => Key::Right,
            b"\x1b[D" | b"\x1bOD" => Key::Left,
            b"\x1b[A" | b"\x1bOA" => Key::Up,
            b"\x1b[B" | b"\x1bOB" => Key::Down,
            b"0" => Key::Mark(Mark::Zero),
            b"9" => Key::Mark(Mark::Ninety),
            b"[" => Key::Mark(Mark::LimitA),
            b"]" => Key::Mark(Mark::LimitB),
            b"n" | b"\t" => Key::Next,
            b"\r" | b"\n" => Key::Done,
            b"q" | b"\x03" => Key::Quit,
            _ => return None,
        })
    }
}

/// The help line shown on the terminal.
pub const HELP: &str = "+/- 1 µs, ←/→ 10 µs, ↑/↓ 50 µs; 0: this is 0°, 9: this is +90°, \
[ and ]: the two mechanical limits; n: next joint, Enter: write the arm file, q: quit";

/// What the caller does after a key.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Step {
    /// Send [`Calibration::pulses`] to the arm.
    Move,
    /// A mark was recorded, or nothing to do.
    Stay,
    /// The joint changed: move to [`Calibration::pulses`] (gently).
    NextJoint,
    /// Write the result of [`Calibration::finish`].
    Done,
    Quit,
}

/// Why the marks do not give a calibration.
#[derive(Debug, Error)]
pub enum CalibrateError {
    #[error("{joint}: the 0° and 90° marks are at the same pulse ({pulse_us} µs)")]
    SameMarks { joint: &'static str, pulse_us: u16 },
    #[error("{joint}: the two limits are at the same pulse ({pulse_us} µs)")]
    SameLimits { joint: &'static str, pulse_us: u16 },
    #[error("{joint}: {what} marked without {missing}")]
    Incomplete {
        joint: &'static str,
        what: &'static str,
        missing: &'static str,
    },
    #[error("the calibrated arm is not valid: {0}")]
    Arm(#[from] ArmError),
}

/// The marks of one joint.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Marks {
    pub zero_us: Option<u16>,
    pub ninety_us: Option<u16>,
    pub limit_a_us: Option<u16>,
    pub limit_b_us: Option<u16>,
}

/// The step-through: which joint, where each joint is, the marks.
#[derive(Clone, Debug)]
pub struct Calibration {
    old: Arm,
    joint: usize,
    pulses: [u16; 2],
    marks: [Marks; 2],
    /// The pulse range the keys may reach.
    range: (u16, u16),
}

impl Calibration {
    /// Starts at the middle of each joint's range by the old calibration.
    /// The keys reach `range_us` (the firmware's, e.g. 500..2500).
    pub fn new(old: &Arm, range_us: (u16, u16)) -> Self {
        let mid = |lim: JointLimits, s: &ServoCalibration| {
            let p = s.pulse_exact_us(0.5 * (lim.min_deg + lim.max_deg)).round();
            p.clamp(f64::from(range_us.0), f64::from(range_us.1)) as u16
        };
        Calibration {
            pulses: [
                mid(old.kin.shoulder, &old.shoulder_servo),
                mid(old.kin.elbow, &old.elbow_servo),
            ],
            old: old.clone(),
            joint: 0,
            marks: [Marks::default(); 2],
            range: range_us,
        }
    }

    /// The joint being calibrated (0 shoulder, 1 elbow).
    pub fn joint(&self) -> usize {
        self.joint
    }

    /// The pulses to send now.
    pub fn pulses(&self) -> [u16; 2] {
        self.pulses
    }

    pub fn marks(&self) -> &[Marks; 2] {
        &self.marks
    }

    /// One line for the terminal: joint, pulse and marks.
    pub fn status_line(&self) -> String {
        let m = self.marks[self.joint];
        let show = |v: Option<u16>| v.map_or("-".to_string(), |p| p.to_string());
        format!(
            "{} pulse {} µs | 0°: {} 90°: {} limits: {} {}",
            JOINT_NAMES[self.joint],
            self.pulses[self.joint],
            show(m.zero_us),
            show(m.ninety_us),
            show(m.limit_a_us),
            show(m.limit_b_us)
        )
    }

    fn nudge(&mut self, d: i32) -> Step {
        let p = &mut self.pulses[self.joint];
        let v = (i32::from(*p) + d).clamp(i32::from(self.range.0), i32::from(self.range.1));
        *p = v as u16;
        Step::Move
    }

    /// Applies one key.
    pub fn key(&mut self, k: Key) -> Step {
        let here = self.pulses[self.joint];
        let m = &mut self.marks[self.joint];
        match k {
            Key::Plus => self.nudge(1),
            Key::Minus => self.nudge(-1),
            Key::Right => self.nudge(10),
            Key::Left => self.nudge(-10),
            Key::Up => self.nudge(50),
            Key::Down => self.nudge(-50),
            Key::Mark(Mark::Zero) => {
                m.zero_us = Some(here);
                Step::Stay
            }
            Key::Mark(Mark::Ninety) => {
                m.ninety_us = Some(here);
                Step::Stay
            }
            Key::Mark(Mark::LimitA) => {
                m.limit_a_us = Some(here);
                Step::Stay
            }
            Key::Mark(Mark::LimitB) => {
                m.limit_b_us = Some(here);
                Step::Stay
            }
            Key::Next if self.joint == 0 => {
                self.joint = 1;
                Step::NextJoint
            }
            Key::Next => Step::Stay,
            Key::Done => Step::Done,
            Key::Quit => Step::Quit,
        }
    }

    /// The old arm with the marked joints' servo calibration and limits.
    pub fn finish(&self) -> Result<Arm, CalibrateError> {
        let mut arm = self.old.clone();
        for (j, joint) in JOINT_NAMES.iter().enumerate() {
            let m = self.marks[j];
            let (servo, lim) = if j == 0 {
                (&mut arm.shoulder_servo, &mut arm.kin.shoulder)
            } else {
                (&mut arm.elbow_servo, &mut arm.kin.elbow)
            };
            match (m.zero_us, m.ninety_us) {
                (Some(z), Some(n)) => {
                    if z == n {
                        return Err(CalibrateError::SameMarks { joint, pulse_us: z });
                    }
                    servo.offset_us = f64::from(z);
                    servo.direction = if n > z { 1 } else { -1 };
                    servo.us_per_deg = f64::from(z.abs_diff(n)) / 90.0;
                }
                (None, None) => {}
                (Some(_), None) => {
                    return Err(CalibrateError::Incomplete {
                        joint,
                        what: "0°",
                        missing: "90°",
                    })
                }
                (None, Some(_)) => {
                    return Err(CalibrateError::Incomplete {
                        joint,
                        what: "90°",
                        missing: "0°",
                    })
                }
            }
            match (m.limit_a_us, m.limit_b_us) {
                (Some(a), Some(b)) => {
                    if a == b {
                        return Err(CalibrateError::SameLimits { joint, pulse_us: a });
                    }
                    let deg = |p: u16| servo.angle_deg(p);
                    let (da, db) = (deg(a), deg(b));
                    *lim = JointLimits::new(da.min(db), da.max(db));
                    servo.min_us = a.min(b);
                    servo.max_us = a.max(b);
                }
                (None, None) => {}
                (Some(_), None) | (None, Some(_)) => {
                    return Err(CalibrateError::Incomplete {
                        joint,
                        what: "one limit",
                        missing: "the other",
                    })
                }
            }
        }
        // Through the arm file's own checks (limits inside the pulse range,
        // a workspace), as the written file will be read.
        Ok(Arm::from_toml_str(&arm.to_toml(), "the calibrated arm")?)
    }
}

/// The lines of `new` that differ from `old` (two arm files as
/// [`Arm::to_toml`] writes them), as `-old` / `+new` pairs.
pub fn diff(old: &str, new: &str) -> Vec<String> {
    let (a, b): (Vec<&str>, Vec<&str>) = (old.lines().collect(), new.lines().collect());
    let mut out = Vec::new();
    let (mut table, mut shown) = ("", "");
    for k in 0..a.len().max(b.len()) {
        let (x, y) = (a.get(k).copied(), b.get(k).copied());
        if let Some(t) = y.filter(|l| l.starts_with('[')) {
            table = t;
        }
        if x != y {
            if !table.is_empty() && shown != table {
                out.push(table.to_string());
                shown = table;
            }
            if let Some(x) = x {
                out.push(format!("-{x}"));
            }
            if let Some(y) = y {
                out.push(format!("+{y}"));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn press(c: &mut Calibration, k: Key, n: usize) {
        for _ in 0..n {
            c.key(k);
        }
    }

    /// Moves the current joint to `to` µs with the fewest keys.
    fn go(c: &mut Calibration, to: u16) {
        let j = c.joint();
        while c.pulses()[j] != to {
            let d = i32::from(to) - i32::from(c.pulses()[j]);
            let k = match d {
                d if d >= 50 => Key::Up,
                d if d <= -50 => Key::Down,
                d if d >= 10 => Key::Right,
                d if d <= -10 => Key::Left,
                d if d > 0 => Key::Plus,
                _ => Key::Minus,
            };
            assert_eq!(c.key(k), Step::Move);
        }
    }

    #[test]
    fn marks_give_offset_direction_scale_and_limits() {
        let old = Arm::default_arm();
        let mut c = Calibration::new(&old, (500, 2500));
        // The default arm's mid-range: 62.5° → 1194 µs, 0° → 1500 µs.
        assert_eq!(c.pulses(), [1194, 1500]);
        go(&mut c, 600);
        c.key(Key::Mark(Mark::Zero));
        c.key(Key::Mark(Mark::LimitA));
        go(&mut c, 1500);
        c.key(Key::Mark(Mark::Ninety));
        go(&mut c, 1850);
        c.key(Key::Mark(Mark::LimitB));
        assert!(c
            .status_line()
            .starts_with("shoulder pulse 1850 µs | 0°: 600 90°: 1500"));
        assert_eq!(c.key(Key::Next), Step::NextJoint);
        // A reversed elbow, 10.5 µs/°.
        go(&mut c, 1450);
        c.key(Key::Mark(Mark::Zero));
        go(&mut c, 505);
        c.key(Key::Mark(Mark::Ninety));
        c.key(Key::Mark(Mark::LimitB));
        go(&mut c, 2395);
        c.key(Key::Mark(Mark::LimitA));
        assert_eq!(c.key(Key::Done), Step::Done);
        let arm = c.finish().unwrap();
        let (s, e) = (arm.shoulder_servo, arm.elbow_servo);
        assert_eq!((s.offset_us, s.direction, s.us_per_deg), (600.0, 1, 10.0));
        assert_eq!((s.min_us, s.max_us), (600, 1850));
        assert_eq!(arm.kin.shoulder, JointLimits::new(0.0, 125.0));
        assert_eq!((e.offset_us, e.direction, e.us_per_deg), (1450.0, -1, 10.5));
        assert_eq!((e.min_us, e.max_us), (505, 2395));
        assert_eq!(arm.kin.elbow, JointLimits::new(-90.0, 90.0));
        let d = diff(&old.to_toml(), &arm.to_toml());
        assert!(d.contains(&"[shoulder.servo]".to_string()), "{d:?}");
        assert!(d.contains(&"-offset_us = 500.0".to_string()), "{d:?}");
        assert!(d.contains(&"+offset_us = 600.0".to_string()), "{d:?}");
        assert!(d.contains(&"+direction = -1".to_string()), "{d:?}");
        assert_eq!(d.iter().filter(|l| l.starts_with('[')).count(), 2, "{d:?}");
    }

    #[test]
    fn unmarked_joints_keep_the_old_calibration_and_bad_marks_are_errors() {
        let old = Arm::default_arm();
        let mut c = Calibration::new(&old, (500, 2500));
        assert_eq!(c.finish().unwrap(), old);
        assert!(diff(&old.to_toml(), &old.to_toml()).is_empty());
        c.key(Key::Mark(Mark::Zero));
        let e = c.finish().unwrap_err();
        assert_eq!(e.to_string(), "shoulder: 0° marked without 90°");
        c.key(Key::Mark(Mark::Ninety));
        assert!(matches!(
            c.finish().unwrap_err(),
            CalibrateError::SameMarks { .. }
        ));
        // Keys stop at the range.
        press(&mut c, Key::Down, 100);
        assert_eq!(c.pulses()[0], 500);
        assert_eq!(c.key(Key::Quit), Step::Quit);
    }

    #[test]
    fn terminal_bytes_are_keys() {
        assert_eq!(Key::parse(b"\x1b[A"), Some(Key::Up));
        assert_eq!(Key::parse(b"\x1bOD"), Some(Key::Left));
        assert_eq!(Key::parse(b"\r"), Some(Key::Done));
        assert_eq!(Key::parse(b"\x03"), Some(Key::Quit));
        assert_eq!(Key::parse(b"\x1b"), None);
        assert_eq!(Key::parse(b"]"), Some(Key::Mark(Mark::LimitB)));
        assert_eq!(Key::parse(b"x"), None);
    }
}
