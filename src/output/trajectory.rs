//! The learned primitive movement as a table: one row per frame.
//!
//! `trajectory.csv` is the replay's main product and the interface to later
//! tools (`mimic play`, scripts). Its leading columns are fixed; more may be
//! appended. Cells are empty where a value does not exist (no detection in
//! that frame, say). The reader is strict about the leading columns and
//! reports line numbers, so a hand-edited file fails with a clear message.
//!
//! The last columns ([`TIMING`]) are the plan's timing: `t_arm_s`, when the
//! arm executes the row (`t_s` stretched by the plan's time scaling, equal
//! to `t_s` for a plan within the joint limits), and each joint's speed and
//! acceleration on that time axis ([`crate::plan::timing`]). A player sends the
//! commands at `t_arm_s` where the column is there and filled, else at
//! `t_s` ([`read_commands`]).

use std::fmt::Write as _;
use std::path::Path;

/// The fixed leading columns, in order.
pub const HEADER: &str = "frame,t_s,detected,raw_x_px,raw_y_px,kept,smooth_x_px,smooth_y_px,arm_x_m,arm_y_m,theta1_deg,theta2_deg,pulse1_us,pulse2_us";
/// Columns that follow the fixed ones.
pub const EXTRA: &str = "confidence,detector,fk_x_m,fk_y_m,error_m";
/// Landmarks per hand, as columns `lm{i}_x_px,lm{i}_y_px,lm{i}_z_px` after [`EXTRA`].
pub const LANDMARKS: usize = 21;
/// The timing columns, after the landmarks.
pub const TIMING: &str = "t_arm_s,speed1_deg_s,speed2_deg_s,accel1_deg_s2,accel2_deg_s2";

/// The whole header line (without its line break).
pub fn header() -> String {
    let mut s = format!("{HEADER},{EXTRA}");
    for i in 0..LANDMARKS {
        let _ = write!(s, ",lm{i}_x_px,lm{i}_y_px,lm{i}_z_px");
    }
    s.push(',');
    s.push_str(TIMING);
    s
}

/// One frame of the trajectory.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Row {
    pub frame: u64,
    pub t_s: f64,
    /// Raw fused detection (image pixels), if any.
    pub raw: Option<[f64; 2]>,
    /// Whether the detection survived outlier rejection.
    pub kept: bool,
    pub smooth: Option<[f64; 2]>,
    pub arm: Option<[f64; 2]>,
    pub theta_deg: Option<[f64; 2]>,
    pub pulse_us: Option<[u16; 2]>,
    pub confidence: Option<f64>,
    pub detector: Option<&'static str>,
    /// Forward kinematics of the angles the quantised pulses command.
    pub fk: Option<[f64; 2]>,
    pub error_m: Option<f64>,
    /// The landmark network's 21 landmarks (x, y, z pixels), if it saw the hand.
    pub landmarks: Option<[[f32; 3]; LANDMARKS]>,
    /// When the arm executes this row: `t_s` stretched by the plan's time
    /// scaling (`None`: at `t_s`).
    pub t_arm_s: Option<f64>,
    /// Joint speeds `[θ1, θ2]` from the previous row, °/s, on the arm's time.
    pub speed_deg_s: Option<[f64; 2]>,
    /// Joint accelerations `[θ1, θ2]` at this row, °/s², on the arm's time.
    pub accel_deg_s2: Option<[f64; 2]>,
}

#[derive(Debug, thiserror::Error)]
pub enum TrajectoryError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: no column {needed} (a movement needs t_s and theta1_deg,theta2_deg or pulse1_us,pulse2_us)")]
    MissingColumn { path: String, needed: &'static str },
    #[error("{path}: {reason}")]
    Csv { path: String, reason: String },
    #[error("{path}:{line}: column {column}: {reason}")]
    Cell {
        path: String,
        line: usize,
        column: String,
        reason: String,
    },
    #[error("{path}: no rows")]
    Empty { path: String },
    #[error("trajectory {0}")]
    File(crate::files::FileError),
}

fn opt(out: &mut String, v: Option<f64>, digits: usize) {
    if let Some(v) = v {
        let _ = write!(out, "{v:.digits$}");
    }
}

/// Two cells, `x,y`, both empty for `None`.
fn opt_pair(out: &mut String, v: Option<[f64; 2]>, digits: usize) {
    opt(out, v.map(|p| p[0]), digits);
    out.push(',');
    opt(out, v.map(|p| p[1]), digits);
}

/// Renders rows as CSV text with the full header.
pub fn to_csv(rows: &[Row]) -> String {
    let mut s = String::with_capacity(1024 + rows.len() * 260);
    s.push_str(&header());
    s.push('\n');
    for r in rows {
        write_row(&mut s, r);
        s.push('\n');
    }
    s
}

/// Appends one row's cells (no line break) in [`header`]'s order.
pub fn write_row(s: &mut String, r: &Row) {
    {
        let _ = write!(s, "{},{:.6},{},", r.frame, r.t_s, r.raw.is_some() as u8);
        opt_pair(s, r.raw, 2);
        let _ = write!(s, ",{},", r.kept as u8);
        opt_pair(s, r.smooth, 3);
        s.push(',');
        opt_pair(s, r.arm, 6);
        s.push(',');
        opt_pair(s, r.theta_deg, 4);
        s.push(',');
        if let Some(p) = r.pulse_us {
            let _ = write!(s, "{},{}", p[0], p[1]);
        } else {
            s.push(',');
        }
        s.push(',');
        opt(s, r.confidence, 3);
        s.push(',');
        s.push_str(r.detector.unwrap_or(""));
        s.push(',');
        opt_pair(s, r.fk, 6);
        s.push(',');
        opt(s, r.error_m, 7);
        match &r.landmarks {
            Some(lm) => {
                for p in lm {
                    let _ = write!(s, ",{:.2},{:.2},{:.2}", p[0], p[1], p[2]);
                }
            }
            None => {
                for _ in 0..3 * LANDMARKS {
                    s.push(',');
                }
            }
        }
        s.push(',');
        opt(s, r.t_arm_s, 6);
        for v in [r.speed_deg_s, r.accel_deg_s2] {
            for j in 0..2 {
                s.push(',');
                opt(s, v.map(|p| p[j]), 4);
            }
        }
    }
}

/// The commanded part of a trajectory file: what `mimic play` needs.
#[derive(Clone, Debug, PartialEq)]
pub struct Command {
    pub frame: u64,
    pub t_s: f64,
    pub pulse_us: [u16; 2],
}

/// Slack on the joint-speed check for commands given as whole-µs pulses:
/// the rounding of two consecutive pulses can add up to this many µs.
const PULSE_ROUNDING_US: f64 = 1.0;

/// Reads a movement to play and checks every value against `arm` before
/// anything moves. Columns are found by name, in any order, among any
/// others: `t_s` (or `t_arm_s`, preferred where filled: a time-scaled plan
/// plays at the arm's pace), and either `pulse1_us,pulse2_us` or
/// `theta1_deg,theta2_deg` (turned into pulses through the arm's servo
/// calibration); `frame` is optional. So `mimic replay`'s `trajectory.csv`
/// and a three-column `t_s,theta1_deg,theta2_deg` from a notebook both play.
/// Rows whose command cells are empty (frames without a hand) are skipped.
///
/// Refused, naming the line and the column of the first bad value: a
/// missing column, a cell that is not a finite number, a time that does not
/// increase, an angle outside the joint's limits or a pulse outside the
/// servo's range, a joint speed above the arm file's `max_speed_deg_s`.
pub fn read_commands(path: &Path, arm: &crate::arm::Arm) -> Result<Vec<Command>, TrajectoryError> {
    use crate::arm::kinematics::Joint;
    let p = path.display().to_string();
    let text = crate::files::read_text(path, crate::files::TABLE).map_err(|e| match e {
        crate::files::FileError::Io { source, .. } => TrajectoryError::Io {
            path: p.clone(),
            source,
        },
        other => TrajectoryError::File(other),
    })?;
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .flexible(true)
        .from_reader(text.as_bytes());
    let headers = reader
        .headers()
        .map_err(|e| TrajectoryError::Csv {
            path: p.clone(),
            reason: e.to_string(),
        })?
        .clone();
    let col = |name: &str| headers.iter().position(|h| h == name);
    let t_col = col("t_s").ok_or_else(|| TrajectoryError::MissingColumn {
        path: p.clone(),
        needed: "t_s",
    })?;
    let t_arm_col = col("t_arm_s");
    let frame_col = col("frame");
    // Pulses when the file has them (exactly what was planned), else angles.
    let (cols, as_pulses) = match (
        col("pulse1_us"),
        col("pulse2_us"),
        col("theta1_deg"),
        col("theta2_deg"),
    ) {
        (Some(a), Some(b), _, _) => ([a, b], true),
        (_, _, Some(a), Some(b)) => ([a, b], false),
        _ => {
            return Err(TrajectoryError::MissingColumn {
                path: p,
                needed: "theta1_deg,theta2_deg or pulse1_us,pulse2_us",
            })
        }
    };
    let names: [&'static str; 2] = if as_pulses {
        ["pulse1_us", "pulse2_us"]
    } else {
        ["theta1_deg", "theta2_deg"]
    };
    let joints = [Joint::Shoulder, Joint::Elbow];
    let mut out: Vec<Command> = Vec::new();
    let mut prev: Option<(f64, [f64; 2])> = None;
    for (k, record) in reader.records().enumerate() {
        let line = record
            .as_ref()
            .ok()
            .and_then(|r| r.position())
            .map_or(k + 2, |pos| pos.line() as usize);
        let record = record.map_err(|e| TrajectoryError::Csv {
            path: p.clone(),
            reason: e.to_string(),
        })?;
        let cell_err = |column: &str, reason: String| TrajectoryError::Cell {
            path: p.clone(),
            line,
            column: column.to_string(),
            reason,
        };
        let number = |idx: usize, column: &str| -> Result<Option<f64>, TrajectoryError> {
            let v = record.get(idx).unwrap_or("");
            if v.is_empty() {
                return Ok(None);
            }
            match v.parse::<f64>() {
                Ok(x) if x.is_finite() => Ok(Some(x)),
                _ => Err(cell_err(column, format!("not a finite number: {v:?}"))),
            }
        };
        let c1 = number(cols[0], names[0])?;
        let c2 = number(cols[1], names[1])?;
        let (c1, c2) = match (c1, c2) {
            (None, None) => continue,
            (Some(a), Some(b)) => (a, b),
            (None, _) => {
                return Err(cell_err(
                    names[0],
                    "empty while the other joint is given".into(),
                ))
            }
            (_, None) => {
                return Err(cell_err(
                    names[1],
                    "empty while the other joint is given".into(),
                ))
            }
        };
        let (t, t_name) = match t_arm_col
            .map(|c| number(c, "t_arm_s"))
            .transpose()?
            .flatten()
        {
            Some(t) => (t, "t_arm_s"),
            None => match number(t_col, "t_s")? {
                Some(t) => (t, "t_s"),
                None => return Err(cell_err("t_s", "empty".into())),
            },
        };
        let frame = match frame_col {
            Some(c) => match record.get(c).unwrap_or("") {
                "" => k as u64,
                v => v
                    .parse()
                    .map_err(|_| cell_err("frame", format!("not a frame number: {v:?}")))?,
            },
            None => k as u64,
        };
        // Angles and pulses, both checked.
        let mut pulse_us = [0u16; 2];
        let mut theta_deg = [0.0; 2];
        for i in 0..2 {
            let servo = arm.servo(joints[i]);
            let lim = arm.kin.limits(joints[i]);
            let v = if i == 0 { c1 } else { c2 };
            if as_pulses {
                if v.fract() != 0.0 || v < f64::from(servo.min_us) || v > f64::from(servo.max_us) {
                    return Err(cell_err(
                        names[i],
                        format!(
                            "{v} is not a whole pulse within the {} servo's {}..{} us",
                            joints[i], servo.min_us, servo.max_us
                        ),
                    ));
                }
                pulse_us[i] = v as u16;
                theta_deg[i] = servo.angle_deg(pulse_us[i]);
                // Half a µs of rounding at a limit is the limit.
                let slack = 0.5 / servo.us_per_deg;
                if theta_deg[i] < lim.min_deg - slack || theta_deg[i] > lim.max_deg + slack {
                    return Err(cell_err(
                        names[i],
                        format!(
                            "{v} us puts the {} at {:.2} deg, outside its limits {}..{} deg",
                            joints[i], theta_deg[i], lim.min_deg, lim.max_deg
                        ),
                    ));
                }
            } else {
                if v < lim.min_deg || v > lim.max_deg {
                    return Err(cell_err(
                        names[i],
                        format!(
                            "{v} deg is outside the {}'s limits {}..{} deg",
                            joints[i], lim.min_deg, lim.max_deg
                        ),
                    ));
                }
                theta_deg[i] = v;
                pulse_us[i] = servo
                    .pulse_us(v)
                    .map_err(|e| cell_err(names[i], e.to_string()))?;
            }
        }
        if let Some((t0, th0)) = prev {
            if t <= t0 {
                return Err(cell_err(
                    t_name,
                    format!("{t} does not increase (the row before: {t0})"),
                ));
            }
            for i in 0..2 {
                let limit = arm.joint_motion(joints[i]).max_speed_deg_s;
                let slack = if as_pulses {
                    PULSE_ROUNDING_US / arm.servo(joints[i]).us_per_deg / (t - t0)
                } else {
                    1e-9 * limit
                };
                let speed = (theta_deg[i] - th0[i]).abs() / (t - t0);
                if speed > limit + slack {
                    return Err(cell_err(
                        names[i],
                        format!(
                            "the {} would move at {speed:.1} deg/s from the row before, above its max_speed_deg_s = {limit}",
                            joints[i]
                        ),
                    ));
                }
            }
        }
        prev = Some((t, theta_deg));
        out.push(Command {
            frame,
            t_s: t,
            pulse_us,
        });
    }
    if out.is_empty() {
        return Err(TrajectoryError::Empty { path: p });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_is_exactly_the_documented_one() {
        let csv = to_csv(&[]);
        assert!(csv.starts_with("frame,t_s,detected,raw_x_px,raw_y_px,kept,smooth_x_px,smooth_y_px,arm_x_m,arm_y_m,theta1_deg,theta2_deg,pulse1_us,pulse2_us"));
    }

    #[test]
    fn rows_have_a_cell_per_column_and_round_trip_commands() {
        let rows = vec![
            Row {
                frame: 0,
                t_s: 0.0,
                ..Default::default()
            },
            Row {
                frame: 1,
                t_s: 1.0 / 30.0,
                raw: Some([10.0, 20.0]),
                kept: true,
                smooth: Some([10.5, 19.5]),
                arm: Some([0.1, 0.05]),
                theta_deg: Some([40.0, -20.0]),
                pulse_us: Some([944, 1278]),
                confidence: Some(0.8),
                detector: Some("skin"),
                fk: Some([0.1, 0.05]),
                error_m: Some(1e-5),
                landmarks: Some([[1.0, 2.0, -0.5]; LANDMARKS]),
                t_arm_s: Some(2.0 / 30.0),
                speed_deg_s: Some([12.5, -3.0]),
                accel_deg_s2: Some([100.0, -0.5]),
            },
        ];
        let csv = to_csv(&rows);
        let n_cols = header().split(',').count();
        for line in csv.lines() {
            assert_eq!(line.split(',').count(), n_cols, "{line}");
        }
        let arm = crate::arm::Arm::default_arm();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.csv");
        std::fs::write(&p, &csv).unwrap();
        let cmds = read_commands(&p, &arm).unwrap();
        assert_eq!(cmds.len(), 1);
        assert_eq!(cmds[0].pulse_us, [944, 1278]);
        assert_eq!(cmds[0].frame, 1);
        // Played at the arm's time, not the video's.
        assert!((cmds[0].t_s - 2.0 / 30.0).abs() < 1e-6, "{cmds:?}");
        let header = header();
        let cols: Vec<&str> = header.split(',').collect();
        let last = csv.lines().nth(2).unwrap();
        let cells: Vec<&str> = last.split(',').collect();
        let at = |name: &str| cells[cols.iter().position(|c| *c == name).unwrap()];
        assert_eq!(at("t_arm_s"), "0.066667");
        assert_eq!(at("speed2_deg_s"), "-3.0000");
        assert_eq!(at("accel1_deg_s2"), "100.0000");
        assert_eq!(cols[cols.len() - 5..].join(","), TIMING);
        // Without the timing columns (an older file), or with them empty,
        // the commands are played at t_s.
        let old: String = csv
            .lines()
            .map(|l| l.rsplitn(6, ',').last().unwrap().to_string() + "\n")
            .collect();
        std::fs::write(&p, &old).unwrap();
        assert!((read_commands(&p, &arm).unwrap()[0].t_s - 1.0 / 30.0).abs() < 1e-6);

        std::fs::write(&p, "frame,t_s\n1,0.0\n").unwrap();
        assert!(matches!(
            read_commands(&p, &arm),
            Err(TrajectoryError::MissingColumn { .. })
        ));
        std::fs::write(&p, format!("{HEADER}\n1,0.0,1,,,1,,,,,,,abc,1500\n")).unwrap();
        let e = read_commands(&p, &arm).unwrap_err().to_string();
        assert!(e.contains(":2: column pulse1_us"), "{e}");
    }

    #[test]
    fn minimal_movements_from_a_notebook_play_and_bad_values_are_pinned() {
        let arm = crate::arm::Arm::default_arm();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.csv");
        let read = |text: &str| {
            std::fs::write(&p, text).unwrap();
            read_commands(&p, &arm)
        };
        // Angles, in any column order, with other columns around.
        let c = read("theta2_deg,note,t_s,theta1_deg\n-20,a,0.0,40\n-21,b,0.1,41\n").unwrap();
        assert_eq!(c.len(), 2);
        assert_eq!(c[0].pulse_us, [944, 1278]);
        assert_eq!((c[1].frame, c[1].t_s), (1, 0.1));
        // Pulses.
        let c = read("t_s,pulse1_us,pulse2_us\n0,944,1278\n0.5,955,1267\n").unwrap();
        assert_eq!(c[1].pulse_us, [955, 1267]);
        // Each bad value: its line and column.
        for (text, at) in [
            (
                "t_s,theta1_deg,theta2_deg\n0,40,-20\n0.1,nan,-20\n",
                ":3: column theta1_deg: not a finite number",
            ),
            (
                "t_s,theta1_deg,theta2_deg\n0,40,-20\n0.1,40,95\n",
                ":3: column theta2_deg: 95 deg is outside the elbow's limits",
            ),
            (
                "t_s,theta1_deg,theta2_deg\n0,40,-20\n0.1,80,-20\n",
                ":3: column theta1_deg: the shoulder would move at 400.0 deg/s",
            ),
            (
                "t_s,theta1_deg,theta2_deg\n0,40,-20\n0,41,-20\n",
                ":3: column t_s: 0 does not increase",
            ),
            (
                "t_s,theta1_deg,theta2_deg\n0.2,40,-20\n0.1,41,-20\n",
                ":3: column t_s: 0.1 does not increase",
            ),
            (
                "t_s,pulse1_us,pulse2_us\n0,944,1278\n0.1,3000,1278\n",
                ":3: column pulse1_us: 3000 is not a whole pulse within",
            ),
            (
                "t_s,pulse1_us,pulse2_us\n0,944.5,1278\n",
                ":2: column pulse1_us",
            ),
            (
                "t_s,theta1_deg,theta2_deg\n0,40,\n",
                ":2: column theta2_deg: empty while",
            ),
        ] {
            let e = read(text).unwrap_err().to_string();
            assert!(e.contains(at), "{text:?}: {e}");
        }
        for (text, needed) in [
            ("theta1_deg,theta2_deg\n40,-20\n", "no column t_s"),
            (
                "t_s,theta1_deg\n0,40\n",
                "no column theta1_deg,theta2_deg or pulse1_us,pulse2_us",
            ),
        ] {
            let e = read(text).unwrap_err().to_string();
            assert!(e.contains(needed), "{text:?}: {e}");
        }
        // The pulse path allows the rounding of whole µs, no more: 300 °/s
        // for 0.1 s is 30° = 333.3 µs on the shoulder.
        assert!(read("t_s,pulse1_us,pulse2_us\n0,944,1278\n0.1,1277,1278\n").is_ok());
        assert!(read("t_s,pulse1_us,pulse2_us\n0,944,1278\n0.1,1280,1278\n").is_err());
    }
}
