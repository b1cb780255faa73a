//! Accuracy of a learned path against a per-frame reference hand position.
//!
//! ```text
//! let reference = Reference::read(Path::new("clip.hand.csv"))?;
//! let track = Track::read(Path::new("runs/clip/trajectory.csv"), Points::Smooth)?;
//! let report = evaluate(&track, &reference, diagonal_px, At::Auto);
//! println!("{}", report.text());
//! ```
//!
//! The reference is `frame,t_s,cx,cy,found` (the format of
//! `../shared/data/dev/*.hand.csv`): pixels of the decoded frame with the
//! centre of pixel column c at c + 0.5, so 0.5 px is taken off to reach
//! mimic's convention (centre of column c is x = c). The trajectory is any
//! `trajectory.csv` mimic wrote; columns are read by name. A live trajectory
//! (`mirror --out`) has an `emit_frame` column: its command was sent when
//! that frame arrived, so by default its point is compared with where the
//! hand was *then* — the error that counts when mirroring.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Why an evaluation could not be made.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("{path}: {source}")]
    Csv { path: PathBuf, source: csv::Error },
    #[error("{path}: no column {column:?}")]
    Column { path: PathBuf, column: &'static str },
    #[error("{path}:{line}: column {column}: {reason}")]
    Cell {
        path: PathBuf,
        line: u64,
        column: &'static str,
        reason: String,
    },
    #[error("{path}: no rows")]
    Empty { path: PathBuf },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {reason}")]
    Summary { path: PathBuf, reason: String },
    #[error(transparent)]
    File(#[from] crate::files::FileError),
}

/// Per-frame reference positions (mimic's pixel convention).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Reference {
    /// `frame → Some(point)` where the reference has a hand, `None` where not.
    pub frames: BTreeMap<u64, Option<[f64; 2]>>,
}

/// Which points of a trajectory are evaluated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Points {
    /// The smooth path (`smooth_x_px`, `smooth_y_px`): what the arm follows.
    Smooth,
    /// The raw fused detections (`raw_x_px`, `raw_y_px`).
    Raw,
}

/// Which reference frame a point is compared with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum At {
    /// `emit_frame` when the trajectory has it (live), else `frame`.
    Auto,
    /// The frame the point is for (`frame`).
    Point,
    /// The frame whose arrival produced the command (`emit_frame`).
    Emit,
}

/// One evaluated point of a trajectory.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackPoint {
    pub frame: u64,
    pub emit_frame: Option<u64>,
    pub detected: bool,
    pub point: Option<[f64; 2]>,
}

/// The points of a trajectory file.
#[derive(Clone, Debug, PartialEq)]
pub struct Track {
    pub points: Vec<TrackPoint>,
    pub has_emit_frame: bool,
}

fn open_csv(path: &Path) -> Result<csv::Reader<std::fs::File>, EvalError> {
    crate::files::check_regular(path, crate::files::TABLE)?;
    csv::ReaderBuilder::new()
        .flexible(false)
        .from_path(path)
        .map_err(|source| EvalError::Csv {
            path: path.to_path_buf(),
            source,
        })
}

/// Column indexes by name.
struct Columns<'a> {
    path: &'a Path,
    header: csv::StringRecord,
}

impl Columns<'_> {
    fn find(&self, name: &'static str) -> Option<usize> {
        self.header.iter().position(|h| h.trim() == name)
    }
    fn need(&self, name: &'static str) -> Result<usize, EvalError> {
        self.find(name).ok_or_else(|| EvalError::Column {
            path: self.path.to_path_buf(),
            column: name,
        })
    }
}

/// Reads one cell: empty is `None`, anything else must parse and be finite.
fn cell<T: std::str::FromStr>(
    path: &Path,
    rec: &csv::StringRecord,
    idx: usize,
    column: &'static str,
) -> Result<Option<T>, EvalError> {
    let line = rec.position().map(|p| p.line()).unwrap_or(0);
    let text = rec.get(idx).unwrap_or("").trim();
    if text.is_empty() {
        return Ok(None);
    }
    let finite = text.parse::<f64>().map(f64::is_finite).unwrap_or(true);
    match text.parse::<T>() {
        Ok(v) if finite => Ok(Some(v)),
        _ => Err(EvalError::Cell {
            path: path.to_path_buf(),
            line,
            column,
            reason: format!("not a valid number: {text:?}"),
        }),
    }
}

fn records(path: &Path) -> Result<(Columns<'_>, Vec<csv::StringRecord>), EvalError> {
    let mut rd = open_csv(path)?;
    let header = rd
        .headers()
        .map_err(|source| EvalError::Csv {
            path: path.to_path_buf(),
            source,
        })?
        .clone();
    let mut rows = Vec::new();
    for rec in rd.records() {
        rows.push(rec.map_err(|source| EvalError::Csv {
            path: path.to_path_buf(),
            source,
        })?);
    }
    if rows.is_empty() {
        return Err(EvalError::Empty {
            path: path.to_path_buf(),
        });
    }
    Ok((Columns { path, header }, rows))
}

impl Reference {
    /// Reads a `frame,t_s,cx,cy,found` file.
    pub fn read(path: &Path) -> Result<Self, EvalError> {
        let (cols, rows) = records(path)?;
        let (f, cx, cy, found) = (
            cols.need("frame")?,
            cols.need("cx")?,
            cols.need("cy")?,
            cols.need("found")?,
        );
        let mut frames = BTreeMap::new();
        for rec in &rows {
            let Some(frame) = cell::<u64>(path, rec, f, "frame")? else {
                continue;
            };
            let hand = cell::<u8>(path, rec, found, "found")?.unwrap_or(0) != 0;
            let point = if hand {
                match (
                    cell::<f64>(path, rec, cx, "cx")?,
                    cell::<f64>(path, rec, cy, "cy")?,
                ) {
                    (Some(x), Some(y)) => Some([x - 0.5, y - 0.5]),
                    _ => None,
                }
            } else {
                None
            };
            frames.insert(frame, point);
        }
        Ok(Self { frames })
    }

    /// Frames where the reference has a hand.
    pub fn with_hand(&self) -> usize {
        self.frames.values().filter(|p| p.is_some()).count()
    }
}

impl Track {
    /// Reads the chosen points of a `trajectory.csv`.
    pub fn read(path: &Path, which: Points) -> Result<Self, EvalError> {
        let (cols, rows) = records(path)?;
        let (xn, yn) = match which {
            Points::Smooth => ("smooth_x_px", "smooth_y_px"),
            Points::Raw => ("raw_x_px", "raw_y_px"),
        };
        let (f, x, y) = (cols.need("frame")?, cols.need(xn)?, cols.need(yn)?);
        let det = cols.find("detected");
        let emit = cols.find("emit_frame");
        let mut points = Vec::with_capacity(rows.len());
        for rec in &rows {
            let Some(frame) = cell::<u64>(path, rec, f, "frame")? else {
                continue;
            };
            let point = match (
                cell::<f64>(path, rec, x, xn)?,
                cell::<f64>(path, rec, y, yn)?,
            ) {
                (Some(x), Some(y)) => Some([x, y]),
                _ => None,
            };
            let detected = match det {
                Some(d) => cell::<u8>(path, rec, d, "detected")?.unwrap_or(0) != 0,
                None => point.is_some(),
            };
            let emit_frame = match emit {
                Some(e) => cell::<u64>(path, rec, e, "emit_frame")?,
                None => None,
            };
            points.push(TrackPoint {
                frame,
                emit_frame,
                detected,
                point,
            });
        }
        Ok(Self {
            points,
            has_emit_frame: emit.is_some(),
        })
    }
}

/// Error statistics of one comparison.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ErrorStats {
    /// Points compared.
    pub n: usize,
    pub median_px: f64,
    pub p90_px: f64,
    pub max_px: f64,
    /// Fraction of compared points off by more than 5 % of the diagonal.
    pub over_5pct: f64,
}

/// The accuracy of a trajectory against a reference.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Report {
    pub diagonal_px: f64,
    /// Frames where the reference has a hand.
    pub reference_frames: usize,
    /// Of those, the fraction where the trajectory has a detection.
    pub coverage: f64,
    /// Whether points were compared at `emit_frame`.
    pub at_emit: bool,
    pub error: ErrorStats,
    /// The shift (frames) at which the trajectory best matches the
    /// reference: the point for frame f matches the reference at f − lag,
    /// so a positive lag means the trajectory is late.
    pub best_lag: i64,
    pub best_lag_median_px: f64,
}

impl Report {
    pub fn pct(&self, px: f64) -> f64 {
        100.0 * px / self.diagonal_px
    }

    /// The report as a few lines of text.
    pub fn text(&self) -> String {
        let e = &self.error;
        let mut s = String::new();
        use std::fmt::Write as _;
        let _ = writeln!(
            s,
            "compared         {} points at {} (reference has a hand in {} frames)",
            e.n,
            if self.at_emit { "emit_frame" } else { "frame" },
            self.reference_frames
        );
        let _ = writeln!(
            s,
            "coverage         {:.3} of the reference's hand frames have a detection",
            self.coverage
        );
        for (name, v) in [
            ("median", e.median_px),
            ("p90", e.p90_px),
            ("max", e.max_px),
        ] {
            let _ = writeln!(
                s,
                "error {name:<10} {:.2} px = {:.3} % of the diagonal ({:.0} px)",
                v,
                self.pct(v),
                self.diagonal_px
            );
        }
        let _ = writeln!(
            s,
            "off by > 5 %     {:.1} % of the compared points",
            100.0 * e.over_5pct
        );
        let _ = writeln!(
            s,
            "best lag         {} frames (median {:.2} px = {:.3} %)",
            self.best_lag,
            self.best_lag_median_px,
            self.pct(self.best_lag_median_px)
        );
        s
    }
}

/// The `q`-quantile (0..1) of sorted values, linearly interpolated.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

fn errors(track: &Track, reference: &Reference, at_emit: bool, shift: i64) -> Vec<f64> {
    let mut out = Vec::with_capacity(track.points.len());
    for p in &track.points {
        let Some(pt) = p.point else { continue };
        let base = if at_emit {
            match p.emit_frame {
                Some(e) => e,
                None => continue,
            }
        } else {
            p.frame
        };
        let Some(f) = base.checked_add_signed(-shift) else {
            continue;
        };
        if let Some(Some(r)) = reference.frames.get(&f) {
            out.push(((pt[0] - r[0]).powi(2) + (pt[1] - r[1]).powi(2)).sqrt());
        }
    }
    out
}

/// The largest shift searched for the best lag, in frames.
pub const MAX_LAG: i64 = 15;

/// Compares a trajectory's points with the reference; `diagonal_px` is the
/// frame's diagonal (errors are also given as a percentage of it).
pub fn evaluate(track: &Track, reference: &Reference, diagonal_px: f64, at: At) -> Report {
    let at_emit = match at {
        At::Auto => track.has_emit_frame,
        At::Point => false,
        At::Emit => true,
    };
    let mut e = errors(track, reference, at_emit, 0);
    e.sort_by(f64::total_cmp);
    let over = e.iter().filter(|&&v| v > 0.05 * diagonal_px).count();
    let error = ErrorStats {
        n: e.len(),
        median_px: quantile(&e, 0.5),
        p90_px: quantile(&e, 0.9),
        max_px: e.last().copied().unwrap_or(f64::NAN),
        over_5pct: if e.is_empty() {
            0.0
        } else {
            over as f64 / e.len() as f64
        },
    };
    let (mut best_lag, mut best) = (0i64, f64::INFINITY);
    for shift in -MAX_LAG..=MAX_LAG {
        let mut e = errors(track, reference, at_emit, shift);
        // A shift that leaves most of the clip uncompared is not a match.
        if e.len() * 2 < error.n.max(1) {
            continue;
        }
        e.sort_by(f64::total_cmp);
        let m = quantile(&e, 0.5);
        if m < best {
            best = m;
            best_lag = shift;
        }
    }
    let reference_frames = reference.with_hand();
    let covered = track
        .points
        .iter()
        .filter(|p| p.detected && matches!(reference.frames.get(&p.frame), Some(Some(_))))
        .count();
    Report {
        diagonal_px,
        reference_frames,
        coverage: if reference_frames == 0 {
            0.0
        } else {
            covered as f64 / reference_frames as f64
        },
        at_emit,
        error,
        best_lag,
        best_lag_median_px: best,
    }
}

/// What a run wrote about its video beside `trajectory.csv` (`summary.json`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunInfo {
    pub video: String,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub frames: u64,
    pub detector: String,
    /// The batch plan's joint timing (absent for live runs and older files).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joints: Option<JointTimingInfo>,
}

impl RunInfo {
    pub const FILE: &'static str = "summary.json";

    pub fn diagonal_px(&self) -> f64 {
        (self.width as f64).hypot(self.height as f64)
    }

    /// Reads `summary.json` in `dir`.
    pub fn read(dir: &Path) -> Result<Self, EvalError> {
        let path = dir.join(Self::FILE);
        let text = std::fs::read_to_string(&path).map_err(|source| EvalError::Io {
            path: path.clone(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|e| EvalError::Summary {
            path,
            reason: e.to_string(),
        })
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default() + "\n"
    }
}

/// `summary.json`'s `joints` object: `plan::PlanTiming` as plain numbers, per
/// joint `[shoulder, elbow]`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct JointTimingInfo {
    /// `"within limits"` or `"time-scaled x1.850"`.
    pub timing: String,
    /// The factor the time axis was stretched by (1 within limits).
    pub time_scale: f64,
    /// Intervals eased at the start and at the end (absent in summaries of
    /// mimic before 0.1's easing: read as none).
    #[serde(default)]
    pub ramp_intervals: [usize; 2],
    pub branch_changes: usize,
    pub peak_speed_deg_s: [f64; 2],
    pub peak_accel_deg_s2: [f64; 2],
    pub demonstrated_peak_speed_deg_s: [f64; 2],
    pub demonstrated_peak_accel_deg_s2: [f64; 2],
    pub max_speed_deg_s: [f64; 2],
    pub max_accel_deg_s2: [f64; 2],
    /// The movement's length on the arm, s.
    pub duration_s: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    fn reference_on_a_line(n: u64) -> String {
        let mut s = String::from("frame,t_s,cx,cy,found\n");
        for f in 0..n {
            if f == 3 {
                s.push_str(&format!("{f},{:.4},,,0\n", f as f64 / 30.0));
            } else {
                s.push_str(&format!(
                    "{f},{:.4},{:.1},{:.1},1\n",
                    f as f64 / 30.0,
                    10.5 + 10.0 * f as f64,
                    20.5
                ));
            }
        }
        s
    }

    #[test]
    fn exact_track_has_zero_error_and_a_shifted_one_its_lag() {
        let d = tempfile::tempdir().unwrap();
        let r = Reference::read(&write(d.path(), "r.csv", &reference_on_a_line(40))).unwrap();
        assert_eq!(r.with_hand(), 39);
        assert_eq!(r.frames[&0], Some([10.0, 20.0]));
        let mut t = String::from("frame,t_s,detected,smooth_x_px,smooth_y_px\n");
        for f in 0..40u64 {
            t.push_str(&format!("{f},0,1,{:.1},20.0\n", 10.0 + 10.0 * f as f64));
        }
        let track = Track::read(&write(d.path(), "t.csv", &t), Points::Smooth).unwrap();
        let rep = evaluate(&track, &r, 1000.0, At::Auto);
        assert_eq!(rep.error.n, 39);
        assert_eq!(rep.error.max_px, 0.0);
        assert_eq!(rep.best_lag, 0);
        assert!((rep.coverage - 1.0).abs() < 1e-12);

        // A live track two frames late: at its emit frame it is 20 px behind.
        let mut t = String::from("frame,t_s,detected,smooth_x_px,smooth_y_px,emit_frame\n");
        for f in 0..38u64 {
            t.push_str(&format!(
                "{f},0,1,{:.1},20.0,{}\n",
                10.0 + 10.0 * f as f64,
                f + 2
            ));
        }
        let track = Track::read(&write(d.path(), "l.csv", &t), Points::Smooth).unwrap();
        let rep = evaluate(&track, &r, 1000.0, At::Auto);
        assert!(rep.at_emit);
        assert!((rep.error.median_px - 20.0).abs() < 1e-9, "{rep:?}");
        assert_eq!(rep.best_lag, 2);
        let at_point = evaluate(&track, &r, 1000.0, At::Point);
        assert_eq!(at_point.error.max_px, 0.0);
    }

    #[test]
    fn bad_cells_and_missing_columns_name_the_line() {
        let d = tempfile::tempdir().unwrap();
        let p = write(d.path(), "r.csv", "frame,t_s,cx,cy,found\n0,0,abc,1,1\n");
        let e = Reference::read(&p).unwrap_err().to_string();
        assert!(e.contains(":2: column cx"), "{e}");
        let p = write(d.path(), "r2.csv", "frame,t_s,cx,cy,found\n0,0,NaN,1,1\n");
        assert!(Reference::read(&p).is_err());
        let p = write(d.path(), "t.csv", "frame,t_s\n0,0\n");
        let e = Track::read(&p, Points::Smooth).unwrap_err().to_string();
        assert!(e.contains("no column \"smooth_x_px\""), "{e}");
        let p = write(d.path(), "e.csv", "frame,t_s,cx,cy,found\n");
        assert!(matches!(Reference::read(&p), Err(EvalError::Empty { .. })));
    }

    #[test]
    fn quantiles_interpolate() {
        let v = [0.0, 1.0, 2.0, 3.0];
        assert_eq!(quantile(&v, 0.5), 1.5);
        assert_eq!(quantile(&v, 1.0), 3.0);
        assert!(quantile(&[], 0.5).is_nan());
    }
}
