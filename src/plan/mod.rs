//! The batch job: the paper's seven stages over a recorded video.
//!
//! Stages 1–2 (decode, detect) run in the streaming engine
//! (`pipelines/replay.toml`: the file source and the detector on their own
//! threads, so decoding and detection overlap on two cores); its batch sink
//! collects the detections and calls [`plan`], which runs stages 3–7
//! (outliers, spline, workspace, IK, servo commands) as a pure function of
//! them — tested without any video — and `output::replay::write_outputs`
//! writes the files.

pub mod branch;
pub mod sink;
pub mod timing;

use std::path::PathBuf;

use crate::arm::kinematics::{Joints, KinematicsError};
use crate::arm::{Arm, JointMotion};
use crate::output::trajectory::Row;
use crate::plan::timing::{TimeScaling, TimingError};
use crate::stages::detect::{DetectError, Detection, Source};
use crate::stages::outlier::reacquire::{Reacquire, Seen};
use crate::stages::outlier::{LinkDistanceFilter, OutlierError, Statistic};
use crate::stages::smooth::spline::{Lambda, PathSpline, SplineError};
use crate::stages::source::file::{FrameMeta, SourceError, VideoInfo};
use crate::stages::workspace::{scale_path, PathScaling, Workspace, WorkspaceError};

/// Why a replay failed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Source(#[from] SourceError),
    #[error(transparent)]
    Detect(#[from] DetectError),
    #[error("no hand detected in any of {frames} frames")]
    NoHand { frames: usize },
    #[error("no frames between --from and --to")]
    EmptyWindow,
    #[error("outlier rejection: {0}")]
    Outlier(#[from] OutlierError),
    #[error("smoothing: {0}")]
    Spline(#[from] SplineError),
    #[error("workspace scaling: {0}")]
    Workspace(#[from] WorkspaceError),
    #[error("frame {frame}: inverse kinematics: {source}")]
    Ik { frame: u64, source: KinematicsError },
    #[error("frame {frame}: servo command: {reason}")]
    Servo { frame: u64, reason: String },
    #[error("joint timing: {0}")]
    Timing(#[from] TimingError),
}

/// One frame's observation from stages 1–2.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    pub meta: FrameMeta,
    pub hand: Option<Detection>,
    /// The landmark network's landmarks of this frame, if it saw the hand.
    pub landmarks: Option<[[f32; 3]; crate::output::trajectory::LANDMARKS]>,
}

/// Settings of stages 3–4.
#[derive(Clone, Debug)]
pub struct PlanConfig {
    pub statistic: Statistic,
    /// Threshold multiplier of the link-distance rule.
    pub k: f64,
    pub lambda: Lambda,
    /// Palm radii beyond which the network's hand and a model-free
    /// detection next to it contradict each other ([`Reacquire::radii`]; 0
    /// disables the rule).
    pub reacquire_radii: f64,
}

impl Default for PlanConfig {
    fn default() -> Self {
        Self {
            statistic: Statistic::MeanStd,
            k: 2.0,
            lambda: Lambda::Gcv,
            reacquire_radii: Reacquire::default().radii,
        }
    }
}

/// Stages 3–7 applied to a clip's observations.
#[derive(Clone, Debug)]
pub struct Plan {
    pub rows: Vec<Row>,
    pub detected: usize,
    pub rejected: usize,
    /// Of `rejected`, the model-free detections of a run the landmark
    /// network contradicted (`stages::outlier::reacquire`).
    pub contradicted: usize,
    pub lambda: f64,
    pub scaling: PathScaling,
    /// Diagonal of the planned arm path's bounding box (m).
    pub extent_m: f64,
    pub quantisation_max_m: f64,
    pub quantisation_mean_m: f64,
    /// The joints' limits in time and how the plan keeps them.
    pub timing: PlanTiming,
}

/// How a plan keeps the arm file's joint limits in time (see
/// [`crate::plan::timing`] and [`crate::plan::branch`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanTiming {
    /// The arm file's limits, `[shoulder, elbow]`.
    pub limits: [JointMotion; 2],
    /// Within limits as demonstrated, or time-scaled by a factor.
    pub scaling: TimeScaling,
    /// Intervals lengthened at the start and at the end so that the arm
    /// starts from rest and stops within its accelerations
    /// ([`crate::plan::timing::ramp_ends`]).
    pub ramp_intervals: [usize; 2],
    /// Elbow branch changes inside the movement (only where the path forces
    /// one).
    pub branch_changes: usize,
    /// Peak |speed| per joint as demonstrated (video time), °/s.
    pub demonstrated_peak_speed_deg_s: [f64; 2],
    /// Peak |acceleration| per joint as demonstrated (between the first and
    /// the last frame), °/s².
    pub demonstrated_peak_accel_deg_s2: [f64; 2],
    /// Peak |speed| per joint as planned (arm time), °/s.
    pub peak_speed_deg_s: [f64; 2],
    /// Peak |acceleration| per joint as planned, the start from rest and the
    /// stop included, °/s².
    pub peak_accel_deg_s2: [f64; 2],
    /// Length of the movement on the arm, s.
    pub duration_s: f64,
}

impl PlanTiming {
    /// The time scaling beyond which `replay --serial` refuses to send the
    /// plan without `--force`: more than 4× slower than demonstrated, the
    /// movement is no longer the one shown (a half-second wave takes over
    /// two seconds), and usually the path asked for something the arm cannot
    /// do at all (a forced branch change is a jump across the elbow's range).
    pub const MAX_SEND_FACTOR: f64 = 4.0;

    /// Whether the plan may be sent without `--force`.
    pub fn sendable(&self) -> bool {
        self.scaling.factor() <= Self::MAX_SEND_FACTOR
    }

    /// The numbers as `summary.json` records them.
    pub fn info(&self) -> crate::eval::JointTimingInfo {
        crate::eval::JointTimingInfo {
            timing: self.scaling.to_string(),
            time_scale: self.scaling.factor(),
            ramp_intervals: self.ramp_intervals,
            branch_changes: self.branch_changes,
            peak_speed_deg_s: self.peak_speed_deg_s,
            peak_accel_deg_s2: self.peak_accel_deg_s2,
            demonstrated_peak_speed_deg_s: self.demonstrated_peak_speed_deg_s,
            demonstrated_peak_accel_deg_s2: self.demonstrated_peak_accel_deg_s2,
            max_speed_deg_s: self.limits.map(|m| m.max_speed_deg_s),
            max_accel_deg_s2: self.limits.map(|m| m.max_accel_deg_s2),
            duration_s: self.duration_s,
        }
    }
}

impl Plan {
    pub fn quantisation_max_pct(&self) -> f64 {
        pct(self.quantisation_max_m, self.extent_m)
    }
    pub fn quantisation_mean_pct(&self) -> f64 {
        pct(self.quantisation_mean_m, self.extent_m)
    }
}

fn pct(e: f64, extent: f64) -> f64 {
    if extent > 0.0 {
        100.0 * e / extent
    } else {
        0.0
    }
}

/// Stages 3–7: outlier rejection, smoothing, workspace scaling, inverse
/// kinematics and servo commands, for every frame of the clip, whose frames
/// are `size` (width, height) pixels.
pub fn plan(
    obs: &[Observation],
    size: [f64; 2],
    arm: &Arm,
    cfg: &PlanConfig,
) -> Result<Plan, ReplayError> {
    let found: Vec<(usize, Detection)> = obs
        .iter()
        .enumerate()
        .filter_map(|(i, o)| o.hand.map(|h| (i, h)))
        .collect();
    if found.is_empty() {
        return Err(ReplayError::NoHand { frames: obs.len() });
    }
    // Stage 3: a model-free run the network contradicts, then the paper's
    // link-distance rule over the rest (so that run inflates no statistic).
    let seen: Vec<Seen> = found
        .iter()
        .map(|(i, h)| {
            let network = h.source == Source::Landmarks;
            Seen::new(obs[*i].meta.index, [h.x, h.y], h.radius, network, size)
        })
        .collect();
    let rule = Reacquire {
        radii: cfg.reacquire_radii,
        ..Reacquire::default()
    };
    let mut kept = rule.reject(&seen);
    let contradicted = kept.iter().filter(|k| !**k).count();
    let survivors: Vec<&Seen> = seen
        .iter()
        .zip(&kept)
        .filter(|(_, &k)| k)
        .map(|(s, _)| s)
        .collect();
    let frames: Vec<u64> = survivors.iter().map(|s| s.frame).collect();
    let points: Vec<[f64; 2]> = survivors.iter().map(|s| s.point).collect();
    let filter = LinkDistanceFilter {
        k: cfg.k,
        statistic: cfg.statistic,
        ..LinkDistanceFilter::default()
    };
    // One verdict per survivor, in order (the filter's contract).
    let linked = filter.reject(&frames, &points)?;
    debug_assert_eq!(linked.len(), survivors.len());
    for (k, l) in kept.iter_mut().filter(|k| **k).zip(linked) {
        *k = l;
    }
    let rejected = kept.iter().filter(|k| !**k).count();

    // Stage 4: smoothing splines x(t), y(t) through the kept detections,
    // evaluated at every frame time.
    let (mut t, mut x, mut y) = (Vec::new(), Vec::new(), Vec::new());
    for ((i, h), &k) in found.iter().zip(&kept) {
        if k {
            t.push(obs[*i].meta.t_s);
            x.push(h.x);
            y.push(h.y);
        }
    }
    let spline = PathSpline::fit(&t, &x, &y, cfg.lambda)?;
    let smooth: Vec<[f64; 2]> = obs
        .iter()
        .map(|o| {
            let (sx, sy) = spline.eval(o.meta.t_s);
            [sx, sy]
        })
        .collect();

    // Stage 5: scale into the workspace until every point is reachable.
    let workspace = Workspace::new(&arm.kin)?;
    let scaling = scale_path(&smooth, &workspace, &arm.kin)?;
    let arm_pts: Vec<[f64; 2]> = smooth.iter().map(|&p| scaling.map.apply(p)).collect();

    // Stage 6: IK on one elbow branch for the whole movement (changing only
    // where the path forces it), then the joint limits in time: a movement
    // faster than the servos is stretched in time, never cut short.
    let branches =
        crate::plan::branch::choose(&arm.kin, &arm_pts).map_err(|e| ReplayError::Ik {
            frame: obs.get(e.index).map_or(0, |o| o.meta.index),
            source: e.source,
        })?;
    let degs: Vec<[f64; 2]> = branches.joints.iter().map(|j| j.to_deg()).collect();
    let times: Vec<f64> = obs.iter().map(|o| o.meta.t_s).collect();
    let timed = crate::plan::timing::fit_to_limits(&times, &degs, arm.joint_motion)?;
    if let TimeScaling::Scaled { factor } = timed.scaling {
        tracing::info!(
            factor,
            peak_speed_deg_s = ?timed.demonstrated.peak_speed_deg_s,
            peak_accel_deg_s2 = ?timed.demonstrated.peak_accel_deg_s2,
            "movement faster than the arm's limits: time-scaled"
        );
    }

    // Stage 7: pulses; the executed path is the forward kinematics of what
    // the integer pulses actually command.
    let mut rows = Vec::with_capacity(obs.len());
    let (mut err_max, mut err_sum) = (0.0f64, 0.0f64);
    let mut kept_iter = found.iter().zip(&kept).peekable();
    for (k, o) in obs.iter().enumerate() {
        let frame = o.meta.index;
        let target = arm_pts[k];
        let deg = degs[k];
        let servo_err = |e: crate::arm::servo::ServoError| ReplayError::Servo {
            frame,
            reason: e.to_string(),
        };
        let p1 = arm.shoulder_servo.pulse_us(deg[0]).map_err(servo_err)?;
        let p2 = arm.elbow_servo.pulse_us(deg[1]).map_err(servo_err)?;
        let executed = Joints::from_deg(
            arm.shoulder_servo.angle_deg(p1),
            arm.elbow_servo.angle_deg(p2),
        );
        let fk = arm.kin.fk(executed);
        let e = ((fk[0] - target[0]).powi(2) + (fk[1] - target[1]).powi(2)).sqrt();
        err_max = err_max.max(e);
        err_sum += e;

        let mut kept_here = false;
        if let Some(((i, _), &kk)) = kept_iter.peek() {
            if *i == k {
                kept_here = kk;
                kept_iter.next();
            }
        }
        rows.push(Row {
            frame,
            t_s: o.meta.t_s,
            raw: o.hand.map(|h| [h.x, h.y]),
            kept: kept_here,
            smooth: Some(smooth[k]),
            arm: Some(target),
            theta_deg: Some(deg),
            pulse_us: Some([p1, p2]),
            confidence: o.hand.map(|h| h.confidence),
            detector: o.hand.map(|h| h.source.as_str()),
            fk: Some(fk),
            error_m: Some(e),
            landmarks: o.landmarks,
            t_arm_s: Some(timed.t_arm_s[k]),
            speed_deg_s: timed.planned.speed_deg_s[k],
            accel_deg_s2: timed.planned.accel_deg_s2[k],
        });
    }
    let extent_m = bbox_diagonal(&arm_pts);
    let timing = PlanTiming {
        limits: arm.joint_motion,
        scaling: timed.scaling,
        ramp_intervals: timed.ramp_intervals,
        branch_changes: branches.changes,
        demonstrated_peak_speed_deg_s: timed.demonstrated.peak_speed_deg_s,
        demonstrated_peak_accel_deg_s2: timed.demonstrated.peak_accel_interior_deg_s2,
        peak_speed_deg_s: timed.planned.peak_speed_deg_s,
        peak_accel_deg_s2: timed.planned.peak_accel_deg_s2,
        duration_s: match (timed.t_arm_s.first(), timed.t_arm_s.last()) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        },
    };
    Ok(Plan {
        rows,
        detected: found.len(),
        rejected,
        contradicted,
        lambda: spline.lambda(),
        scaling,
        extent_m,
        quantisation_max_m: err_max,
        quantisation_mean_m: err_sum / obs.len() as f64,
        timing,
    })
}

/// Diagonal of the bounding box of a point set.
pub fn bbox_diagonal(pts: &[[f64; 2]]) -> f64 {
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in pts {
        x0 = x0.min(p[0]);
        x1 = x1.max(p[0]);
        y0 = y0.min(p[1]);
        y1 = y1.max(p[1]);
    }
    if pts.is_empty() {
        0.0
    } else {
        ((x1 - x0).powi(2) + (y1 - y0).powi(2)).sqrt()
    }
}

/// What a replay produced, for the summary.
#[derive(Clone, Debug)]
pub struct Summary {
    pub video: VideoInfo,
    pub frames: usize,
    pub plan: Plan,
    /// From the first frame to the committed output, render included.
    pub wall_s: f64,
    /// Decoding and detecting (until the last frame was in).
    pub detect_s: f64,
    /// The part of `detect_s` until the first frame was decoded: the stages
    /// starting (the detector loading its networks) and, with `--from`,
    /// decoding the frames before the trim.
    pub start_s: f64,
    /// From the first frame decoded to the last detection in: the stream's
    /// throughput is `frames / stream_s`.
    pub stream_s: f64,
    /// The batch stages and the figures.
    pub plan_s: f64,
    /// The overlay video, when one was rendered.
    pub render_s: Option<f64>,
    pub out_dir: PathBuf,
}

/// The replay summary, one fact a line.
pub fn summary_text(s: &Summary) -> String {
    use std::fmt::Write as _;
    let p = &s.plan;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "video            {} ({}x{}, {:.2} fps)",
        s.video.path.display(),
        s.video.width,
        s.video.height,
        s.video.fps
    );
    let _ = writeln!(t, "frames           {}", s.frames);
    let _ = writeln!(
        t,
        "with detection   {} ({:.1} %)",
        p.detected,
        100.0 * p.detected as f64 / s.frames.max(1) as f64
    );
    let _ = if p.contradicted > 0 {
        writeln!(
            t,
            "outliers         {} rejected ({} of them model-free detections the landmark network contradicted)",
            p.rejected, p.contradicted
        )
    } else {
        writeln!(t, "outliers         {} rejected", p.rejected)
    };
    let _ = writeln!(t, "lambda           {:.3e}", p.lambda);
    let _ = writeln!(
        t,
        "scale            {:.3} mm/px (shrink x{:.3} after {} steps)",
        1000.0 * p.scaling.map.scale_m_per_px,
        p.scaling.shrink,
        p.scaling.iterations
    );
    let _ = writeln!(
        t,
        "quantisation     max {:.3} %, mean {:.3} % of path extent ({:.1} mm; commands rounded to whole µs)",
        p.quantisation_max_pct(),
        p.quantisation_mean_pct(),
        1000.0 * p.extent_m
    );
    let j = &p.timing;
    let _ = writeln!(
        t,
        "branch changes   {}{}",
        j.branch_changes,
        if j.branch_changes == 0 {
            " (one elbow branch throughout)"
        } else {
            " (forced: part of the path is reachable on one branch only)"
        }
    );
    let _ = writeln!(
        t,
        "joint speed      peak {:.0} / {:.0} deg/s (shoulder / elbow; limits {:.0} / {:.0})",
        j.peak_speed_deg_s[0],
        j.peak_speed_deg_s[1],
        j.limits[0].max_speed_deg_s,
        j.limits[1].max_speed_deg_s
    );
    let _ = writeln!(
        t,
        "joint accel      peak {:.0} / {:.0} deg/s2 (limits {:.0} / {:.0})",
        j.peak_accel_deg_s2[0],
        j.peak_accel_deg_s2[1],
        j.limits[0].max_accel_deg_s2,
        j.limits[1].max_accel_deg_s2
    );
    let eased = match j.ramp_intervals {
        [0, 0] => String::new(),
        [a, b] => {
            let frames = |n: usize| {
                if n == 1 {
                    "1 frame".to_string()
                } else {
                    format!("{n} frames")
                }
            };
            format!("; eased in over {} and out over {}", frames(a), frames(b))
        }
    };
    let _ = match j.scaling {
        TimeScaling::WithinLimits => writeln!(
            t,
            "joint timing     within limits ({:.2} s on the arm{eased})",
            j.duration_s
        ),
        TimeScaling::Scaled { factor } => writeln!(
            t,
            "joint timing     time-scaled x{factor:.3}: demonstrated peaks {:.0} / {:.0} deg/s, {:.0} / {:.0} deg/s2; {:.2} s on the arm{eased}{}",
            j.demonstrated_peak_speed_deg_s[0],
            j.demonstrated_peak_speed_deg_s[1],
            j.demonstrated_peak_accel_deg_s2[0],
            j.demonstrated_peak_accel_deg_s2[1],
            j.duration_s,
            if j.sendable() {
                String::new()
            } else {
                format!(
                    " (over x{:.0}: replay --serial needs --force)",
                    PlanTiming::MAX_SEND_FACTOR
                )
            }
        ),
    };
    let render = match s.render_s {
        Some(r) => format!(", render {r:.2} s"),
        None => String::new(),
    };
    // Throughput is the stream's: frames over the time from the first frame
    // read to the last detection in, the stages' start-up apart.
    let _ = writeln!(
        t,
        "wall time        {:.2} s: start {:.2} s, frames {:.2} s ({:.0} frames/s, {:.1}x real time), plan {:.2} s{render}",
        s.wall_s,
        s.start_s,
        s.stream_s,
        s.frames as f64 / s.stream_s.max(1e-9),
        s.frames as f64 / s.video.fps / s.stream_s.max(1e-9),
        s.plan_s,
    );
    let _ = writeln!(t, "output           {}", s.out_dir.display());
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stages::detect::Source;

    /// The frame the circle of [`obs_on_circle`] is drawn in.
    const SIZE: [f64; 2] = [640.0, 480.0];

    fn obs_on_circle(n: usize, outliers: &[usize], gaps: &[usize]) -> Vec<Observation> {
        (0..n)
            .map(|i| {
                let t = i as f64 / 30.0;
                let a = std::f64::consts::TAU * t / 2.0;
                let mut p = [320.0 + 100.0 * a.cos(), 240.0 + 80.0 * a.sin()];
                if outliers.contains(&i) {
                    p = [600.0, 20.0];
                }
                let hand = (!gaps.contains(&i)).then_some(Detection {
                    x: p[0],
                    y: p[1],
                    radius: 10.0,
                    confidence: 0.9,
                    source: Source::Skin,
                });
                Observation {
                    meta: FrameMeta {
                        index: i as u64,
                        t_s: t,
                    },
                    hand,
                    landmarks: None,
                }
            })
            .collect()
    }

    #[test]
    fn a_model_free_run_the_network_contradicts_is_rejected_unless_the_rule_is_off() {
        // The network tracks the circle; frames 40..46 are a skin run 60 px
        // off it (six palm radii: a forearm), which the network's hand at
        // frame 46 contradicts.
        let mut obs = obs_on_circle(120, &[], &[]);
        for (i, o) in obs.iter_mut().enumerate() {
            let h = o.hand.as_mut().unwrap();
            if (40..46).contains(&i) {
                h.y += 60.0;
            } else {
                h.source = Source::Landmarks;
            }
        }
        let arm = Arm::default_arm();
        let on = plan(&obs, SIZE, &arm, &PlanConfig::default()).unwrap();
        assert_eq!(on.contradicted, 6);
        assert!((40..46).all(|i| !on.rows[i].kept));
        let off = PlanConfig {
            reacquire_radii: 0.0,
            ..PlanConfig::default()
        };
        assert_eq!(plan(&obs, SIZE, &arm, &off).unwrap().contradicted, 0);
    }

    #[test]
    fn plan_rejects_spikes_fills_gaps_and_keeps_the_arm_error_tiny() {
        let obs = obs_on_circle(120, &[30, 71], &[10, 11, 12, 90]);
        let arm = Arm::default_arm();
        let p = plan(&obs, SIZE, &arm, &PlanConfig::default()).unwrap();
        assert_eq!(p.rows.len(), 120);
        assert_eq!(p.detected, 116);
        assert!(!p.rows[30].kept && !p.rows[71].kept, "spikes kept");
        assert_eq!(p.rejected, 2);
        // Gap frames still get a smooth position and a command.
        assert!(p.rows[11].smooth.is_some() && p.rows[11].pulse_us.is_some());
        assert!(p.rows[11].raw.is_none());
        // The smooth path follows the circle, not the spikes.
        let s = p.rows[30].smooth.unwrap();
        assert!(
            (s[0] - (320.0 + 100.0 * (std::f64::consts::TAU * 0.5).cos())).abs() < 3.0,
            "{s:?}"
        );
        // Quantisation to whole microseconds costs far less than 1 % of the path.
        assert!(
            p.quantisation_max_pct() < 1.0,
            "{}",
            p.quantisation_max_pct()
        );
        for r in &p.rows {
            assert!(arm.kin.reachable(r.arm.unwrap()));
        }
    }

    #[test]
    fn plan_keeps_one_branch_and_the_joint_rates_within_the_arm_file() {
        let obs = obs_on_circle(120, &[], &[]);
        let arm = Arm::default_arm();
        let p = plan(&obs, SIZE, &arm, &PlanConfig::default()).unwrap();
        let j = p.timing;
        assert_eq!(j.branch_changes, 0);
        for k in 0..2 {
            assert!(j.peak_speed_deg_s[k] <= arm.joint_motion[k].max_speed_deg_s);
            assert!(j.peak_accel_deg_s2[k] <= arm.joint_motion[k].max_accel_deg_s2);
        }
        // The same circle on an arm a tenth as fast: stretched, the same path.
        let mut slow = arm.clone();
        for m in &mut slow.joint_motion {
            m.max_speed_deg_s =
                j.demonstrated_peak_speed_deg_s[0].max(j.demonstrated_peak_speed_deg_s[1]) / 10.0;
        }
        let q = plan(&obs, SIZE, &slow, &PlanConfig::default()).unwrap();
        let k = q.timing.scaling.factor();
        assert!(k > 9.0 && !q.timing.sendable(), "{k}");
        assert!(matches!(q.timing.scaling, TimeScaling::Scaled { .. }));
        for (a, b) in p.rows.iter().zip(&q.rows) {
            assert_eq!(a.theta_deg, b.theta_deg);
            assert_eq!(a.t_s, b.t_s);
            let t = b.t_arm_s.unwrap();
            assert!((t - k * a.t_s).abs() < 1e-9, "{t} vs {}", a.t_s);
            if let Some(v) = b.speed_deg_s {
                assert!(v[0].abs().max(v[1].abs()) <= slow.joint_motion[0].max_speed_deg_s);
            }
        }
        assert!((q.timing.duration_s - k * 119.0 / 30.0).abs() < 1e-9);
        let text = summary_text(&Summary {
            video: VideoInfo {
                path: PathBuf::from("v.mp4"),
                width: 640,
                height: 480,
                fps: 30.0,
                frame_count: 120,
            },
            frames: 120,
            plan: q,
            wall_s: 1.5,
            detect_s: 1.5,
            start_s: 0.5,
            stream_s: 1.0,
            plan_s: 0.0,
            render_s: None,
            out_dir: PathBuf::from("out"),
        });
        assert!(
            text.contains("branch changes   0 (one elbow branch throughout)"),
            "{text}"
        );
        assert!(
            text.contains(&format!("joint timing     time-scaled x{k:.3}")),
            "{text}"
        );
        assert!(text.contains("replay --serial needs --force"), "{text}");
        // Throughput over the stream (120 frames in 1 s), not the start-up.
        assert!(
            text.contains("wall time        1.50 s: start 0.50 s, frames 1.00 s (120 frames/s, 4.0x real time)"),
            "{text}"
        );
    }

    #[test]
    fn no_detection_at_all_is_a_clear_error() {
        let obs = obs_on_circle(20, &[], &(0..20).collect::<Vec<_>>());
        let e = plan(&obs, SIZE, &Arm::default_arm(), &PlanConfig::default()).unwrap_err();
        assert_eq!(e.to_string(), "no hand detected in any of 20 frames");
    }
}
