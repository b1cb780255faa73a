//! The arm description: link lengths, joint limits and servo calibration,
//! read from a TOML arm file, with a built-in default.
//!
//! Stages 5–7 all depend on the physical arm: the workspace the path is
//! scaled into, the inverse kinematics and the pulse widths sent to the
//! servos. This module gathers those numbers in one [`Arm`] and checks them
//! together when the file is loaded, so a mistake (a typo'd key, a joint
//! limit the servo cannot reach, an arm that can reach almost nothing) is a
//! one-line message naming the file and the field instead of a surprise
//! halfway through a replay.
//!
//! The layout is documented, with every field, in `arms/default.toml`, which
//! is also the built-in default ([`Arm::default_arm`]):
//!
//! ```toml
//! name = "paper-2link"
//! [links]
//! l1_m = 0.10
//! l2_m = 0.10
//! [shoulder]            # joint 1; omitted limits default to 0..125°
//! min_deg = 0.0
//! max_deg = 125.0
//! [shoulder.servo]
//! offset_us = 500.0     # pulse at 0°
//! direction = 1         # or -1
//! us_per_deg = 11.111111111111
//! min_us = 500
//! max_us = 2500
//! [elbow]               # joint 2; omitted limits default to -90..90°
//! # ... and [elbow.servo] like [shoulder.servo]
//! ```

pub mod calibrate;
pub mod kinematics;
pub mod playback;
pub mod protocol;
pub mod serial;
pub mod servo;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use thiserror::Error;

use crate::arm::kinematics::{Joint, JointLimits, Joints, KinematicsError, TwoLink};
use crate::arm::servo::{ServoCalibration, ServoError};
use crate::stages::workspace::{Workspace, WorkspaceError};

/// The text of `arms/default.toml`, compiled in.
pub const DEFAULT_ARM_TOML: &str = include_str!("../../arms/default.toml");

/// Aspect ratio of the rectangle used for the "workspace too small" check
/// (a square: neutral between portrait and landscape paths).
pub const CHECK_ASPECT: f64 = 1.0;

/// A complete, validated arm.
#[derive(Debug, Clone, PartialEq)]
pub struct Arm {
    pub name: String,
    pub kin: TwoLink,
    pub shoulder_servo: ServoCalibration,
    pub elbow_servo: ServoCalibration,
    /// How fast each joint may move: `[shoulder, elbow]`.
    pub joint_motion: [JointMotion; 2],
    /// How the arm approaches its first pose and where it rests.
    pub motion: MotionSettings,
}

/// A joint's limits in time (the arm file's `max_speed_deg_s`,
/// `max_accel_deg_s2`). Nothing mimic sends may move a joint faster.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointMotion {
    pub max_speed_deg_s: f64,
    pub max_accel_deg_s2: f64,
}

impl JointMotion {
    /// Defaults for a standard hobby servo: an SG90 or MG996R turns 60° in
    /// 0.10–0.20 s unloaded (300–600 °/s); 300 °/s leaves margin for the
    /// load of a link, and 3000 °/s² reaches it in 0.1 s.
    pub const HOBBY_SERVO: JointMotion = JointMotion {
        max_speed_deg_s: 300.0,
        max_accel_deg_s2: 3000.0,
    };
}

/// The arm file's `[motion]` table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionSettings {
    /// Joint speed while moving from wherever the arm is to the first pose
    /// of a movement, °/s.
    pub approach_speed_deg_s: f64,
    /// Where the arm may return at the end (`rest_deg = [θ1, θ2]`); `None`:
    /// it holds its last pose.
    pub rest: Option<Joints>,
}

impl MotionSettings {
    pub const DEFAULT_APPROACH_SPEED_DEG_S: f64 = 30.0;
}

impl Default for MotionSettings {
    fn default() -> Self {
        MotionSettings {
            approach_speed_deg_s: Self::DEFAULT_APPROACH_SPEED_DEG_S,
            rest: None,
        }
    }
}

/// The longest link an arm file may give, metres.
pub const MAX_LINK_M: f64 = 10.0;

/// Why an arm file was rejected. Every message names the file (`origin`)
/// and, where there is one, the field.
#[derive(Debug, Error)]
pub enum ArmError {
    #[error("{}: cannot read arm file: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("arm file {0}")]
    File(crate::files::FileError),
    #[error("{origin}:{line}:{column}: {message}")]
    Parse {
        origin: String,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{origin}: name must not be empty")]
    EmptyName { origin: String },
    #[error("{origin}: {field} = {value_m} must be a positive, finite length in metres, at most {MAX_LINK_M}")]
    InvalidLength {
        origin: String,
        field: &'static str,
        value_m: f64,
    },
    #[error("{origin}: {field} = {value} must be a positive, finite rate")]
    InvalidRate {
        origin: String,
        field: String,
        value: f64,
    },
    #[error("{origin}: motion.rest_deg puts the {joint} at {value_deg}°, outside its limits {min_deg}°..{max_deg}°")]
    RestOutOfLimits {
        origin: String,
        joint: Joint,
        value_deg: f64,
        min_deg: f64,
        max_deg: f64,
    },
    #[error(
        "{origin}: {joint}.min_deg = {min_deg} must be finite and below {joint}.max_deg = {max_deg}"
    )]
    InvertedLimits {
        origin: String,
        joint: Joint,
        min_deg: f64,
        max_deg: f64,
    },
    #[error("{origin}: {joint} limits {min_deg}°..{max_deg}° must lie within -180°..180°")]
    LimitsOutOfRange {
        origin: String,
        joint: Joint,
        min_deg: f64,
        max_deg: f64,
    },
    /// The servo's own message starts with the field name.
    #[error("{origin}: {joint}.servo.{source}")]
    Servo {
        origin: String,
        joint: Joint,
        #[source]
        source: ServoError,
    },
    #[error(
        "{origin}: {joint}.{limit_field} = {angle_deg}° needs a {pulse_us:.1} µs pulse, \
         outside {joint}.servo's range {min_us}..{max_us} µs"
    )]
    PulseOutOfRange {
        origin: String,
        joint: Joint,
        limit_field: &'static str,
        angle_deg: f64,
        pulse_us: f64,
        min_us: u16,
        max_us: u16,
    },
    #[error("{origin}: {source}")]
    Kinematics {
        origin: String,
        #[source]
        source: KinematicsError,
    },
    #[error("{origin}: {source}")]
    Workspace {
        origin: String,
        #[source]
        source: WorkspaceError,
    },
}

// The file layout. Every table rejects unknown keys so that a typo is an
// error, not a silently ignored setting.

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ArmFile {
    name: String,
    links: LinksFile,
    shoulder: JointFile,
    elbow: JointFile,
    motion: Option<MotionFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MotionFile {
    approach_speed_deg_s: Option<f64>,
    rest_deg: Option<[f64; 2]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LinksFile {
    l1_m: f64,
    l2_m: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct JointFile {
    min_deg: Option<f64>,
    max_deg: Option<f64>,
    max_speed_deg_s: Option<f64>,
    max_accel_deg_s2: Option<f64>,
    servo: ServoFile,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
struct ServoFile {
    offset_us: f64,
    direction: i8,
    us_per_deg: f64,
    min_us: u16,
    max_us: u16,
}

impl From<ServoFile> for ServoCalibration {
    fn from(s: ServoFile) -> Self {
        ServoCalibration {
            offset_us: s.offset_us,
            direction: s.direction,
            us_per_deg: s.us_per_deg,
            min_us: s.min_us,
            max_us: s.max_us,
        }
    }
}

/// 1-based line and column of a byte offset.
fn line_col(s: &str, offset: usize) -> (usize, usize) {
    let before = s.get(..offset.min(s.len())).unwrap_or(s);
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

/// A float as TOML: Rust's shortest round-trip form is valid TOML except
/// for the non-finite values, which a validated arm never has anyway.
fn toml_float(x: f64) -> String {
    if x.is_nan() {
        "nan".into()
    } else if x.is_infinite() {
        if x > 0.0 { "inf" } else { "-inf" }.into()
    } else {
        format!("{x:?}")
    }
}

/// A TOML basic string.
fn toml_string(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            '\r' => out.push_str("\\r"),
            c if c.is_control() => {
                let _ = write!(out, "\\u{:04X}", c as u32);
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

impl Arm {
    /// The built-in arm of `arms/default.toml` (modelled on the paper's).
    pub fn default_arm() -> Self {
        // The embedded file is a compile-time constant, not user input, and
        // the tests parse it; failing here is a build defect.
        Arm::from_toml_str(DEFAULT_ARM_TOML, "arms/default.toml (built in)")
            .unwrap_or_else(|e| panic!("built-in arm file is invalid: {e}"))
    }

    /// Parses and validates an arm file. `origin` (usually the file name)
    /// prefixes every message.
    pub fn from_toml_str(s: &str, origin: &str) -> Result<Self, ArmError> {
        let origin = origin.to_string();
        let file: ArmFile = toml::from_str(s).map_err(|e| {
            let (line, column) = e.span().map_or((0, 0), |r| line_col(s, r.start));
            ArmError::Parse {
                origin: origin.clone(),
                line,
                column,
                message: e.message().trim().to_string(),
            }
        })?;
        Arm::from_file(file, origin)
    }

    /// Reads and validates an arm file.
    /// The arm file at `path`, or the built-in default when there is none.
    pub fn load_or_default(path: Option<&Path>) -> Result<Self, ArmError> {
        match path {
            Some(p) => Self::load(p),
            None => Ok(Self::default_arm()),
        }
    }

    pub fn load(path: &Path) -> Result<Self, ArmError> {
        let text = crate::files::read_text(path, crate::files::SMALL).map_err(|e| match e {
            crate::files::FileError::Io { path, source } => ArmError::Io { path, source },
            other => ArmError::File(other),
        })?;
        Arm::from_toml_str(&text, &path.display().to_string())
    }

    fn from_file(f: ArmFile, origin: String) -> Result<Self, ArmError> {
        if f.name.trim().is_empty() {
            return Err(ArmError::EmptyName { origin });
        }
        for (field, value_m) in [("links.l1_m", f.links.l1_m), ("links.l2_m", f.links.l2_m)] {
            // A hobby arm's links are centimetres; 10 m bounds every table
            // top robot and keeps the workspace geometry well conditioned.
            if !(value_m.is_finite() && value_m > 0.0 && value_m <= MAX_LINK_M) {
                return Err(ArmError::InvalidLength {
                    origin,
                    field,
                    value_m,
                });
            }
        }
        let limits = |j: &JointFile, default: JointLimits| JointLimits {
            min_deg: j.min_deg.unwrap_or(default.min_deg),
            max_deg: j.max_deg.unwrap_or(default.max_deg),
        };
        let shoulder = limits(&f.shoulder, JointLimits::PAPER_SHOULDER);
        let elbow = limits(&f.elbow, JointLimits::PAPER_ELBOW);
        let shoulder_servo = ServoCalibration::from(f.shoulder.servo);
        let elbow_servo = ServoCalibration::from(f.elbow.servo);

        for (joint, lim, servo) in [
            (Joint::Shoulder, shoulder, shoulder_servo),
            (Joint::Elbow, elbow, elbow_servo),
        ] {
            let JointLimits { min_deg, max_deg } = lim;
            if !(min_deg.is_finite() && max_deg.is_finite() && min_deg < max_deg) {
                return Err(ArmError::InvertedLimits {
                    origin,
                    joint,
                    min_deg,
                    max_deg,
                });
            }
            if min_deg < -180.0 || max_deg > 180.0 {
                return Err(ArmError::LimitsOutOfRange {
                    origin,
                    joint,
                    min_deg,
                    max_deg,
                });
            }
            if let Err(source) = servo.validate() {
                return Err(ArmError::Servo {
                    origin,
                    joint,
                    source,
                });
            }
            // The map is affine, so checking both limits covers the range.
            for (limit_field, angle_deg) in [("min_deg", min_deg), ("max_deg", max_deg)] {
                match servo.pulse_us(angle_deg) {
                    Ok(_) => {}
                    Err(ServoError::OutOfRange {
                        pulse_us,
                        min_us,
                        max_us,
                        ..
                    }) => {
                        return Err(ArmError::PulseOutOfRange {
                            origin,
                            joint,
                            limit_field,
                            angle_deg,
                            pulse_us,
                            min_us,
                            max_us,
                        })
                    }
                    Err(source) => {
                        return Err(ArmError::Servo {
                            origin,
                            joint,
                            source,
                        })
                    }
                }
            }
        }

        let mut joint_motion = [JointMotion::HOBBY_SERVO; 2];
        for (i, (joint, j)) in [(Joint::Shoulder, &f.shoulder), (Joint::Elbow, &f.elbow)]
            .into_iter()
            .enumerate()
        {
            let d = JointMotion::HOBBY_SERVO;
            let m = JointMotion {
                max_speed_deg_s: j.max_speed_deg_s.unwrap_or(d.max_speed_deg_s),
                max_accel_deg_s2: j.max_accel_deg_s2.unwrap_or(d.max_accel_deg_s2),
            };
            for (field, value) in [
                ("max_speed_deg_s", m.max_speed_deg_s),
                ("max_accel_deg_s2", m.max_accel_deg_s2),
            ] {
                if !(value.is_finite() && value > 0.0) {
                    return Err(ArmError::InvalidRate {
                        origin,
                        field: format!("{joint}.{field}"),
                        value,
                    });
                }
            }
            joint_motion[i] = m;
        }
        let mut motion = MotionSettings::default();
        if let Some(m) = &f.motion {
            if let Some(v) = m.approach_speed_deg_s {
                if !(v.is_finite() && v > 0.0) {
                    return Err(ArmError::InvalidRate {
                        origin,
                        field: "motion.approach_speed_deg_s".into(),
                        value: v,
                    });
                }
                motion.approach_speed_deg_s = v;
            }
            if let Some([t1, t2]) = m.rest_deg {
                for (joint, lim, v) in [(Joint::Shoulder, shoulder, t1), (Joint::Elbow, elbow, t2)]
                {
                    if !(v.is_finite() && v >= lim.min_deg && v <= lim.max_deg) {
                        return Err(ArmError::RestOutOfLimits {
                            origin,
                            joint,
                            value_deg: v,
                            min_deg: lim.min_deg,
                            max_deg: lim.max_deg,
                        });
                    }
                }
                motion.rest = Some(Joints::from_deg(t1, t2));
            }
        }

        let kin = match TwoLink::new(f.links.l1_m, f.links.l2_m, shoulder, elbow) {
            Ok(k) => k,
            Err(source) => return Err(ArmError::Kinematics { origin, source }),
        };
        if let Err(source) = Workspace::new(&kin).and_then(|ws| ws.inscribed_rect(CHECK_ASPECT)) {
            return Err(ArmError::Workspace { origin, source });
        }
        Ok(Arm {
            name: f.name,
            kin,
            shoulder_servo,
            elbow_servo,
            joint_motion,
            motion,
        })
    }

    /// The time limits of one joint.
    pub fn joint_motion(&self, joint: Joint) -> JointMotion {
        match joint {
            Joint::Shoulder => self.joint_motion[0],
            Joint::Elbow => self.joint_motion[1],
        }
    }

    /// The effective arm as an arm file (all limits written out), which
    /// [`from_toml_str`](Self::from_toml_str) parses back to the same arm.
    pub fn to_toml(&self) -> String {
        let mut s = String::new();
        // Writing to a String cannot fail.
        let _ = writeln!(s, "# mimic arm file (lengths m, angles deg, pulses us)");
        let _ = writeln!(s, "name = {}", toml_string(&self.name));
        let _ = writeln!(s, "\n[links]");
        let _ = writeln!(s, "l1_m = {}", toml_float(self.kin.l1));
        let _ = writeln!(s, "l2_m = {}", toml_float(self.kin.l2));
        for (table, lim, servo, m) in [
            (
                "shoulder",
                self.kin.shoulder,
                self.shoulder_servo,
                self.joint_motion[0],
            ),
            (
                "elbow",
                self.kin.elbow,
                self.elbow_servo,
                self.joint_motion[1],
            ),
        ] {
            let _ = writeln!(s, "\n[{table}]");
            let _ = writeln!(s, "min_deg = {}", toml_float(lim.min_deg));
            let _ = writeln!(s, "max_deg = {}", toml_float(lim.max_deg));
            let _ = writeln!(s, "max_speed_deg_s = {}", toml_float(m.max_speed_deg_s));
            let _ = writeln!(s, "max_accel_deg_s2 = {}", toml_float(m.max_accel_deg_s2));
            let _ = writeln!(s, "\n[{table}.servo]");
            let _ = writeln!(s, "offset_us = {}", toml_float(servo.offset_us));
            let _ = writeln!(s, "direction = {}", servo.direction);
            let _ = writeln!(s, "us_per_deg = {}", toml_float(servo.us_per_deg));
            let _ = writeln!(s, "min_us = {}", servo.min_us);
            let _ = writeln!(s, "max_us = {}", servo.max_us);
        }
        let _ = writeln!(s, "\n[motion]");
        let _ = writeln!(
            s,
            "approach_speed_deg_s = {}",
            toml_float(self.motion.approach_speed_deg_s)
        );
        if let Some(r) = self.motion.rest {
            let [t1, t2] = r.to_deg();
            let _ = writeln!(s, "rest_deg = [{}, {}]", toml_float(t1), toml_float(t2));
        }
        s
    }

    /// Calibration of one joint's servo.
    pub fn servo(&self, joint: Joint) -> &ServoCalibration {
        match joint {
            Joint::Shoulder => &self.shoulder_servo,
            Joint::Elbow => &self.elbow_servo,
        }
    }

    /// The pulses `[shoulder, elbow]` (µs) that command the given joints.
    pub fn pulses_us(&self, j: Joints) -> Result<[u16; 2], ServoError> {
        let [t1, t2] = j.to_deg();
        Ok([
            self.shoulder_servo.pulse_us(t1)?,
            self.elbow_servo.pulse_us(t2)?,
        ])
    }

    /// The joints the servos actually go to for the given pulses: with
    /// [`TwoLink::fk`] this gives the path the arm really draws after the
    /// pulses were rounded (the paper's Figure 13).
    pub fn joints_from_pulses(&self, pulses_us: [u16; 2]) -> Joints {
        Joints::from_deg(
            self.shoulder_servo.angle_deg(pulses_us[0]),
            self.elbow_servo.angle_deg(pulses_us[1]),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ORIGIN: &str = "test-arm.toml";

    fn err(s: &str) -> String {
        match Arm::from_toml_str(s, ORIGIN) {
            Ok(a) => panic!("accepted: {a:?}"),
            Err(e) => {
                let msg = e.to_string();
                assert!(msg.starts_with(ORIGIN), "{msg}");
                assert!(!msg.contains('\n'), "not one line: {msg}");
                msg
            }
        }
    }

    fn replaced(from: &str, to: &str) -> String {
        assert!(DEFAULT_ARM_TOML.contains(from), "{from}");
        DEFAULT_ARM_TOML.replacen(from, to, 1)
    }

    #[test]
    fn default_arm_is_the_papers() {
        let a = Arm::default_arm();
        assert_eq!(a.name, "paper-2link");
        assert_eq!((a.kin.l1, a.kin.l2), (0.10, 0.10));
        assert_eq!(a.kin.shoulder, JointLimits::PAPER_SHOULDER);
        assert_eq!(a.kin.elbow, JointLimits::PAPER_ELBOW);
        assert_eq!(a.shoulder_servo.pulse_us(0.0), Ok(500));
        assert_eq!(a.shoulder_servo.pulse_us(125.0), Ok(1889));
        assert_eq!(a.elbow_servo.pulse_us(-90.0), Ok(500));
        assert_eq!(a.elbow_servo.pulse_us(0.0), Ok(1500));
        assert_eq!(a.elbow_servo.pulse_us(90.0), Ok(2500));
    }

    #[test]
    fn to_toml_round_trips() {
        let a = Arm::default_arm();
        let text = a.to_toml();
        let b = Arm::from_toml_str(&text, "round-trip").unwrap();
        assert_eq!(a, b);
        assert_eq!(b.to_toml(), text);
        let odd = Arm {
            name: "quote \" and \\ and\ttab ü".into(),
            ..a
        };
        assert_eq!(Arm::from_toml_str(&odd.to_toml(), "odd").unwrap(), odd);
    }

    /// The default file's elbow table, limits and rates.
    const ELBOW: &str = "[elbow]\nmin_deg = -90.0\nmax_deg = 90.0\nmax_speed_deg_s = 300.0\nmax_accel_deg_s2 = 3000.0\n";

    #[test]
    fn time_limits_and_motion_settings_are_read_checked_and_round_trip() {
        let a = Arm::default_arm();
        assert_eq!(a.joint_motion, [JointMotion::HOBBY_SERVO; 2]);
        assert_eq!(a.motion, MotionSettings::default());
        let s = replaced(
            ELBOW,
            "[elbow]\nmax_speed_deg_s = 120.0\nmax_accel_deg_s2 = 900.0\n",
        )
        .replace(
            "[motion]\napproach_speed_deg_s = 30.0\n",
            "[motion]\napproach_speed_deg_s = 12.5\nrest_deg = [90.0, -45.0]\n",
        );
        let b = Arm::from_toml_str(&s, ORIGIN).unwrap();
        assert_eq!(b.joint_motion(Joint::Shoulder), JointMotion::HOBBY_SERVO);
        assert_eq!(
            b.joint_motion(Joint::Elbow),
            JointMotion {
                max_speed_deg_s: 120.0,
                max_accel_deg_s2: 900.0
            }
        );
        assert_eq!(b.motion.approach_speed_deg_s, 12.5);
        assert_eq!(b.motion.rest, Some(Joints::from_deg(90.0, -45.0)));
        assert_eq!(Arm::from_toml_str(&b.to_toml(), "round-trip").unwrap(), b);
        for (bad, field) in [
            ("max_speed_deg_s = 0.0", "elbow.max_speed_deg_s"),
            ("max_speed_deg_s = nan", "elbow.max_speed_deg_s"),
            ("max_accel_deg_s2 = -1.0", "elbow.max_accel_deg_s2"),
        ] {
            let msg = err(&replaced(ELBOW, &format!("[elbow]\n{bad}\n")));
            assert!(msg.contains(field) && msg.contains("positive"), "{msg}");
        }
        let motion = "[motion]\napproach_speed_deg_s = 30.0\n";
        let msg = err(&replaced(motion, "[motion]\nrest_deg = [0.0, 120.0]\n"));
        assert!(msg.contains("rest_deg") && msg.contains("elbow"), "{msg}");
        let msg = err(&replaced(motion, "[motion]\napproach_speed_deg_s = inf\n"));
        assert!(msg.contains("approach_speed_deg_s"), "{msg}");
    }

    #[test]
    fn omitted_limits_default_to_the_papers() {
        let s =
            replaced("min_deg = 0.0\nmax_deg = 125.0\n", "").replacen("min_deg = -90.0\n", "", 1);
        let a = Arm::from_toml_str(&s, ORIGIN).unwrap();
        assert_eq!(a.kin.shoulder, JointLimits::PAPER_SHOULDER);
        assert_eq!(a.kin.elbow, JointLimits::PAPER_ELBOW);
    }

    #[test]
    fn load_reads_a_file_and_names_it() {
        let dir = std::env::temp_dir().join(format!("mimic-arm-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("good.toml");
        std::fs::write(&good, DEFAULT_ARM_TOML).unwrap();
        assert_eq!(Arm::load(&good).unwrap(), Arm::default_arm());
        let bad = dir.join("bad.toml");
        std::fs::write(&bad, replaced("l1_m = 0.10", "l1_m = 0.0")).unwrap();
        let msg = Arm::load(&bad).unwrap_err().to_string();
        assert!(
            msg.contains("bad.toml") && msg.contains("links.l1_m"),
            "{msg}"
        );
        let missing = dir.join("missing.toml");
        let msg = Arm::load(&missing).unwrap_err().to_string();
        assert!(
            msg.contains("missing.toml") && msg.contains("cannot read"),
            "{msg}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn unknown_fields_are_rejected_with_their_name() {
        let msg = err(&replaced("l2_m = 0.10", "l2_m = 0.10\nl3_m = 0.1"));
        assert!(msg.contains("unknown field `l3_m`"), "{msg}");
        assert!(msg.starts_with(&format!("{ORIGIN}:")), "{msg}");
        let msg = err(&replaced("direction = 1", "direction = 1\ninverted = true"));
        assert!(msg.contains("`inverted`"), "{msg}");
        let msg = err(&format!("{DEFAULT_ARM_TOML}\n[wrist]\nmin_deg = 0.0\n"));
        assert!(msg.contains("`wrist`"), "{msg}");
        // Parse errors carry a line number: l3_m is on the line after l2_m.
        let line = DEFAULT_ARM_TOML
            .lines()
            .position(|l| l.starts_with("l2_m"))
            .unwrap()
            + 2;
        let msg = err(&replaced("l2_m = 0.10", "l2_m = 0.10\nl3_m = 0.1"));
        assert!(msg.starts_with(&format!("{ORIGIN}:{line}:")), "{msg}");
    }

    #[test]
    fn type_and_missing_field_errors() {
        let msg = err(&replaced("direction = 1", "direction = 1.0"));
        assert!(msg.contains(ORIGIN), "{msg}");
        let msg = err(&replaced("min_us = 500\n", ""));
        assert!(msg.contains("min_us"), "{msg}");
        let msg = err(&replaced("max_us = 2500", "max_us = 70000"));
        assert!(msg.contains(ORIGIN), "{msg}");
    }

    #[test]
    fn bad_lengths() {
        for (from, to, field) in [
            ("l1_m = 0.10", "l1_m = 0.0", "links.l1_m"),
            ("l1_m = 0.10", "l1_m = -0.1", "links.l1_m"),
            ("l2_m = 0.10", "l2_m = nan", "links.l2_m"),
            ("l2_m = 0.10", "l2_m = inf", "links.l2_m"),
        ] {
            let msg = err(&replaced(from, to));
            assert!(msg.contains(field) && msg.contains("positive"), "{msg}");
        }
    }

    #[test]
    fn bad_limits() {
        let msg = err(&replaced("max_deg = 125.0", "max_deg = -10.0"));
        assert!(
            msg.contains("shoulder.min_deg = 0") && msg.contains("shoulder.max_deg = -10"),
            "{msg}"
        );
        let msg = err(&replaced("min_deg = -90.0", "min_deg = 90.0"));
        assert!(msg.contains("elbow.min_deg = 90"), "{msg}");
        let msg = err(&replaced("min_deg = -90.0", "min_deg = -200.0"));
        assert!(
            msg.contains("elbow limits -200°..90°") && msg.contains("180"),
            "{msg}"
        );
        let msg = err(&replaced("max_deg = 125.0", "max_deg = nan"));
        assert!(
            msg.contains("shoulder.min_deg") && msg.contains("finite"),
            "{msg}"
        );
    }

    #[test]
    fn bad_servos() {
        let msg = err(&replaced("direction = 1", "direction = 2"));
        assert!(
            msg.contains("shoulder.servo.direction must be 1 or -1, got 2"),
            "{msg}"
        );
        let elbow_servo = "offset_us = 1500.0\ndirection = 1\nus_per_deg = 11.111111111111";
        let msg = err(&replaced(
            elbow_servo,
            "offset_us = 1500.0\ndirection = 1\nus_per_deg = 0.0",
        ));
        assert!(
            msg.contains("elbow.servo.us_per_deg must be positive"),
            "{msg}"
        );
        let msg = err(&replaced(
            elbow_servo,
            "offset_us = 1500.0\ndirection = 1\nus_per_deg = -11.0",
        ));
        assert!(msg.contains("elbow.servo.us_per_deg"), "{msg}");
        let msg = err(&replaced(
            "min_us = 500\nmax_us = 2500",
            "min_us = 2500\nmax_us = 500",
        ));
        assert!(
            msg.contains("shoulder.servo.min_us (2500) must be below max_us (500)"),
            "{msg}"
        );
        let msg = err(&replaced("direction = 1", "direction = 0"));
        assert!(msg.contains("shoulder.servo.direction"), "{msg}");
    }

    #[test]
    fn joint_limits_must_fit_the_pulse_range() {
        // 150° on the shoulder needs 500 + 1666.7 = 2166.7 µs: still fine;
        // with max_us = 2000 it is not.
        let s = replaced("max_deg = 125.0", "max_deg = 150.0");
        assert!(Arm::from_toml_str(&s, ORIGIN).is_ok());
        let msg = err(&s.replacen("max_us = 2500", "max_us = 2000", 1));
        assert!(
            msg.contains("shoulder.max_deg = 150°")
                && msg.contains("2166.7 µs")
                && msg.contains("shoulder.servo's range 500..2000 µs"),
            "{msg}"
        );
        // A negative shoulder angle is below the 500 µs end stop.
        let msg = err(&replaced("min_deg = 0.0", "min_deg = -10.0"));
        assert!(
            msg.contains("shoulder.min_deg = -10°") && msg.contains("388.9"),
            "{msg}"
        );
        // A reversed elbow servo is fine as long as the range is covered.
        let s = replaced(
            "offset_us = 1500.0\ndirection = 1",
            "offset_us = 1500.0\ndirection = -1",
        );
        let a = Arm::from_toml_str(&s, ORIGIN).unwrap();
        assert_eq!(a.elbow_servo.pulse_us(90.0), Ok(500));
    }

    #[test]
    fn workspace_too_small() {
        let s = replaced(
            "min_deg = -90.0\nmax_deg = 90.0",
            "min_deg = -1.0\nmax_deg = 1.0",
        );
        let msg = err(&s);
        assert!(msg.contains("workspace too small"), "{msg}");
        let msg = err(&replaced("l1_m = 0.10", "l1_m = 0.001").replacen(
            "l2_m = 0.10",
            "l2_m = 0.001",
            1,
        ));
        assert!(msg.contains("cm²"), "{msg}");
    }

    #[test]
    fn empty_name() {
        let msg = err(&replaced("name = \"paper-2link\"", "name = \"  \""));
        assert!(msg.contains("name must not be empty"), "{msg}");
    }

    #[test]
    fn pulses_and_back() {
        let a = Arm::default_arm();
        let j = Joints::from_deg(60.0, -30.0);
        let p = a.pulses_us(j).unwrap();
        assert_eq!(p, [1167, 1167]);
        let back = a.joints_from_pulses(p);
        let [t1, t2] = back.to_deg();
        assert!((t1 - 60.0).abs() <= 0.5 / 11.1 && (t2 + 30.0).abs() <= 0.5 / 11.1);
        assert!(a.pulses_us(Joints::from_deg(-20.0, 0.0)).is_err());
        assert_eq!(a.servo(Joint::Elbow), &a.elbow_servo);
    }
}
