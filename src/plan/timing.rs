//! Joint limits in time: a planned movement's joint speeds and
//! accelerations, and the time scaling that brings them within the arm
//! file's `max_speed_deg_s` / `max_accel_deg_s2`.
//!
//! The plan has one pose per video frame. Between consecutive frames `i − 1`
//! and `i` a joint moves at the finite-difference speed
//! `v_i = (θ_i − θ_{i−1}) / (t_i − t_{i−1})` (reported at frame `i`; frame 0
//! has none), and at frame `i` it accelerates at
//! `a_i = (v_{i+1} − v_i) / ((t_{i+1} − t_{i−1}) / 2)` (frames 1..n−2). The
//! arm is at rest before the first pose (the approach move brings it there
//! and stops) and after the last (it holds), as if through an interval of no
//! length: `a_0 = v_1 / ((t_1 − t_0) / 2)` and
//! `a_{n−1} = −v_{n−1} / ((t_{n−1} − t_{n−2}) / 2)`. All are measured on the
//! planned angles, before the pulses are rounded to whole microseconds (a
//! 1 µs step of a 11.1 µs/° servo is 0.09°).
//!
//! A movement the hand made faster than the servos can follow is not cut
//! short or made to jump: its time axis is stretched uniformly by the
//! smallest factor `k ≥ 1` that brings every joint within its limits, so
//! the arm draws the same path, `k` times slower. Speeds scale by `1/k` and
//! accelerations by `1/k²`, so
//! `k = max(1, max_j v_peak,j / v_max,j, max_j sqrt(a_peak,j / a_max,j))`,
//! with the peak accelerations of frames 1..n−2.
//!
//! A demonstration usually starts and ends with the hand moving, so the
//! start from rest and the stop at the end may still ask for more than the
//! joint's acceleration. Rather than slowing the whole movement for them,
//! only the first and last few intervals are lengthened ([`ramp_ends`]): the
//! arm eases into the movement and out of it, along the same poses.

use thiserror::Error;

use crate::arm::JointMotion;

/// Why a movement's timing could not be measured.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum TimingError {
    #[error("point {index}: time {t_s} s is not finite")]
    NonFiniteTime { index: usize, t_s: f64 },
    #[error("point {index}: time {t_s} s does not come after the previous point's {prev_s} s")]
    NotIncreasing { index: usize, t_s: f64, prev_s: f64 },
    #[error("point {index}: angle {value_deg}° is not finite")]
    NonFiniteAngle { index: usize, value_deg: f64 },
    #[error("{times} times for {angles} poses")]
    Length { times: usize, angles: usize },
}

/// Speeds and accelerations of a movement, per frame and joint.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct JointRates {
    /// Per frame, `[shoulder, elbow]` °/s; `None` at frame 0.
    pub speed_deg_s: Vec<Option<[f64; 2]>>,
    /// Per frame, `[shoulder, elbow]` °/s²; at the first and last frame the
    /// start from rest and the stop (`None` for fewer than 2 frames).
    pub accel_deg_s2: Vec<Option<[f64; 2]>>,
    /// The largest |speed| of each joint (0 for fewer than 2 frames).
    pub peak_speed_deg_s: [f64; 2],
    /// The largest |acceleration| of each joint, start and stop included (0
    /// for fewer than 2 frames).
    pub peak_accel_deg_s2: [f64; 2],
    /// The largest |acceleration| of frames 1..n−2: the movement without its
    /// start and stop (0 for fewer than 3 frames).
    pub peak_accel_interior_deg_s2: [f64; 2],
}

/// Measures the speeds and accelerations of poses `theta_deg` (degrees) at
/// times `t_s` (strictly increasing).
pub fn rates(t_s: &[f64], theta_deg: &[[f64; 2]]) -> Result<JointRates, TimingError> {
    check(t_s, theta_deg)?;
    let n = t_s.len();
    let mut speed: Vec<Option<[f64; 2]>> = vec![None; n];
    for i in 1..n {
        let dt = t_s[i] - t_s[i - 1];
        speed[i] = Some([0, 1].map(|j| (theta_deg[i][j] - theta_deg[i - 1][j]) / dt));
    }
    let mut accel: Vec<Option<[f64; 2]>> = vec![None; n];
    for i in 1..n.saturating_sub(1) {
        if let (Some(v0), Some(v1)) = (speed[i], speed[i + 1]) {
            let dt = 0.5 * (t_s[i + 1] - t_s[i - 1]);
            accel[i] = Some([0, 1].map(|j| (v1[j] - v0[j]) / dt));
        }
    }
    let peak = |v: &[Option<[f64; 2]>]| {
        v.iter().flatten().fold([0.0f64; 2], |m, x| {
            [m[0].max(x[0].abs()), m[1].max(x[1].abs())]
        })
    };
    let peak_accel_interior_deg_s2 = peak(&accel);
    if n >= 2 {
        let (v1, vn) = (
            speed[1].unwrap_or_default(),
            speed[n - 1].unwrap_or_default(),
        );
        let (d1, dn) = (t_s[1] - t_s[0], t_s[n - 1] - t_s[n - 2]);
        accel[0] = Some([0, 1].map(|j| v1[j] / (0.5 * d1)));
        accel[n - 1] = Some([0, 1].map(|j| -vn[j] / (0.5 * dn)));
    }
    Ok(JointRates {
        peak_speed_deg_s: peak(&speed),
        peak_accel_deg_s2: peak(&accel),
        peak_accel_interior_deg_s2,
        speed_deg_s: speed,
        accel_deg_s2: accel,
    })
}

fn check(t_s: &[f64], theta_deg: &[[f64; 2]]) -> Result<(), TimingError> {
    if t_s.len() != theta_deg.len() {
        return Err(TimingError::Length {
            times: t_s.len(),
            angles: theta_deg.len(),
        });
    }
    for (index, (&t, th)) in t_s.iter().zip(theta_deg).enumerate() {
        if !t.is_finite() {
            return Err(TimingError::NonFiniteTime { index, t_s: t });
        }
        if let Some(&value_deg) = th.iter().find(|v| !v.is_finite()) {
            return Err(TimingError::NonFiniteAngle { index, value_deg });
        }
        if index > 0 && t <= t_s[index - 1] {
            return Err(TimingError::NotIncreasing {
                index,
                t_s: t,
                prev_s: t_s[index - 1],
            });
        }
    }
    Ok(())
}

/// What the planner did to keep the joints within their limits in time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TimeScaling {
    /// The movement as demonstrated is within the limits.
    WithinLimits,
    /// The time axis was stretched by `factor` (> 1).
    Scaled { factor: f64 },
}

impl TimeScaling {
    /// The factor applied to the time axis (1 when within limits).
    pub fn factor(self) -> f64 {
        match self {
            TimeScaling::WithinLimits => 1.0,
            TimeScaling::Scaled { factor } => factor,
        }
    }
}

impl std::fmt::Display for TimeScaling {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TimeScaling::WithinLimits => f.write_str("within limits"),
            TimeScaling::Scaled { factor } => write!(f, "time-scaled x{factor:.3}"),
        }
    }
}

/// A movement fitted to the arm's limits in time.
#[derive(Debug, Clone, PartialEq)]
pub struct Timed {
    /// The arm's time of every pose: `t0 + k (t − t0)`, `t0` the first time,
    /// with the first and last [`Timed::ramp_intervals`] lengthened.
    pub t_arm_s: Vec<f64>,
    pub scaling: TimeScaling,
    /// How many intervals at the start and at the end [`ramp_ends`]
    /// lengthened so that the arm starts from rest and stops within its
    /// accelerations.
    pub ramp_intervals: [usize; 2],
    /// Rates as demonstrated (on the video's time axis).
    pub demonstrated: JointRates,
    /// Rates as planned (on the arm's time axis): within the limits.
    pub planned: JointRates,
}

/// Relative margin on the factor, so the rates recomputed from the scaled
/// times (rounded differently) still come out within the limits.
const FACTOR_MARGIN: f64 = 1e-9;

/// The smallest uniform time scaling of poses `theta_deg` at times `t_s`
/// that keeps every joint's speed and acceleration within `limits`
/// (`[shoulder, elbow]`).
pub fn fit_to_limits(
    t_s: &[f64],
    theta_deg: &[[f64; 2]],
    limits: [JointMotion; 2],
) -> Result<Timed, TimingError> {
    let demonstrated = rates(t_s, theta_deg)?;
    let mut k = 1.0f64;
    for (j, m) in limits.iter().enumerate() {
        k = k.max(demonstrated.peak_speed_deg_s[j] / m.max_speed_deg_s);
        k = k.max((demonstrated.peak_accel_interior_deg_s2[j] / m.max_accel_deg_s2).sqrt());
    }
    let scaling = if k > 1.0 {
        k *= 1.0 + FACTOR_MARGIN;
        TimeScaling::Scaled { factor: k }
    } else {
        TimeScaling::WithinLimits
    };
    let t0 = t_s.first().copied().unwrap_or(0.0);
    let mut t_arm_s: Vec<f64> = match scaling {
        TimeScaling::WithinLimits => t_s.to_vec(),
        TimeScaling::Scaled { factor } => t_s.iter().map(|t| t0 + factor * (t - t0)).collect(),
    };
    let mut durations: Vec<f64> = t_arm_s.windows(2).map(|w| w[1] - w[0]).collect();
    let ramp_intervals = ramp_ends(&mut durations, theta_deg, limits);
    if ramp_intervals != [0, 0] {
        for (i, d) in durations.iter().enumerate() {
            t_arm_s[i + 1] = t_arm_s[i] + d;
        }
    }
    let planned = rates(&t_arm_s, theta_deg)?;
    Ok(Timed {
        t_arm_s,
        scaling,
        ramp_intervals,
        demonstrated,
        planned,
    })
}

/// Relative margin of [`ramp_ends`]'s acceleration check.
const RAMP_MARGIN: f64 = 1e-9;
/// Growth of an interval per step of [`ramp_ends`]'s search.
const RAMP_GROWTH: f64 = 1.05;
/// Most sweeps of [`ramp_ends`]: one from each end settles all but the
/// movements so short that the two ramps meet, which take a few more.
const RAMP_SWEEPS: usize = 64;

/// Lengthens the first and last `durations` (interval `i` runs from pose `i`
/// to pose `i + 1` of `theta_deg`) until every pose's acceleration, the
/// start from rest and the stop at the end included, is within `limits`.
/// Lengthening an interval only lowers its speeds, so the speed limits that
/// held still hold. Works inward from each end, one interval at a time, and
/// stops where the poses already agree with the limits; returns how many
/// intervals were lengthened at the start and at the end.
pub fn ramp_ends(
    durations: &mut [f64],
    theta_deg: &[[f64; 2]],
    limits: [JointMotion; 2],
) -> [usize; 2] {
    let m = durations.len();
    if m == 0 || theta_deg.len() != m + 1 {
        return [0, 0];
    }
    let delta: Vec<[f64; 2]> = theta_deg
        .windows(2)
        .map(|w| [w[1][0] - w[0][0], w[1][1] - w[0][1]])
        .collect();
    // Whether pose p (0..=m) accelerates within the limits, the interval
    // before pose 0 and after pose m being of no length and at rest.
    let ok = |d: &[f64], p: usize| -> bool {
        let v = |i: usize| [0, 1].map(|j| delta[i][j] / d[i]);
        let (before, d0) = if p == 0 {
            ([0.0; 2], 0.0)
        } else {
            (v(p - 1), d[p - 1])
        };
        let (after, d1) = if p == m {
            ([0.0; 2], 0.0)
        } else {
            (v(p), d[p])
        };
        let tau = 0.5 * (d0 + d1);
        // The margin keeps the rates recomputed from the summed times within.
        (0..2).all(|j| {
            (after[j] - before[j]).abs() <= limits[j].max_accel_deg_s2 * tau * (1.0 - RAMP_MARGIN)
        })
    };
    let mut ramped = [0usize; 2];
    let mut lengthened = vec![false; m];
    for _ in 0..RAMP_SWEEPS {
        let mut changed = false;
        // From the start inward: pose p is fixed by growing interval p.
        for p in 0..m {
            if ok(durations, p) {
                if !lengthened[p] {
                    break;
                }
                continue;
            }
            while !ok(durations, p) {
                durations[p] *= RAMP_GROWTH;
            }
            lengthened[p] = true;
            changed = true;
        }
        // From the end inward: pose p is fixed by growing interval p − 1.
        for p in (1..=m).rev() {
            if ok(durations, p) {
                if !lengthened[p - 1] {
                    break;
                }
                continue;
            }
            while !ok(durations, p) {
                durations[p - 1] *= RAMP_GROWTH;
            }
            lengthened[p - 1] = true;
            changed = true;
        }
        if !changed {
            break;
        }
    }
    let start = lengthened.iter().take_while(|&&l| l).count();
    let end = lengthened.iter().rev().take_while(|&&l| l).count();
    ramped[0] = start;
    ramped[1] = if start == m { 0 } else { end };
    ramped
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const SERVO: [JointMotion; 2] = [JointMotion::HOBBY_SERVO; 2];

    fn frames(n: usize, fps: f64) -> Vec<f64> {
        (0..n).map(|i| i as f64 / fps).collect()
    }

    #[test]
    fn rates_of_a_known_motion() {
        // θ1 = 100 t² (accel 200 °/s²), θ2 = −30 t (speed −30 °/s).
        let t = frames(31, 30.0);
        let th: Vec<[f64; 2]> = t.iter().map(|t| [100.0 * t * t, -30.0 * t]).collect();
        let r = rates(&t, &th).unwrap();
        assert_eq!(r.speed_deg_s[0], None);
        // From rest to the first interval's speed (0.1 °/30 = 3.33 °/s for
        // θ1, −30 °/s for θ2) in half an interval; the stop at the end.
        let a0 = r.accel_deg_s2[0].unwrap();
        assert!((a0[0] - 100.0 / 900.0 * 30.0 * 60.0).abs() < 1e-6, "{a0:?}");
        assert!((a0[1] + 30.0 * 60.0).abs() < 1e-6, "{a0:?}");
        let a30 = r.accel_deg_s2[30].unwrap();
        assert!((a30[1] - 30.0 * 60.0).abs() < 1e-6, "{a30:?}");
        assert!((r.peak_accel_interior_deg_s2[0] - 200.0).abs() < 1e-6);
        assert!(r.peak_accel_deg_s2[0] > 200.0);
        for i in 1..30 {
            let a = r.accel_deg_s2[i].unwrap();
            assert!((a[0] - 200.0).abs() < 1e-6 && a[1].abs() < 1e-6, "{a:?}");
            let v = r.speed_deg_s[i].unwrap();
            assert!((v[1] + 30.0).abs() < 1e-9);
        }
        // The last interval's mean speed: 100 (t30² − t29²)/dt = 100 (t29 + t30).
        assert!((r.peak_speed_deg_s[0] - 100.0 * (29.0 + 30.0) / 30.0).abs() < 1e-6);
        assert!((r.peak_speed_deg_s[1] - 30.0).abs() < 1e-9);
    }

    #[test]
    fn a_slow_movement_is_left_alone() {
        let t = frames(90, 30.0);
        // Three seconds from rest to rest: 1 − cos has no speed at the ends.
        let th: Vec<[f64; 2]> = t
            .iter()
            .map(|t| {
                let s = 1.0 - (2.0 * std::f64::consts::PI * t / 3.0).cos();
                [60.0 + 30.0 * s, 20.0 * s]
            })
            .collect();
        let fit = fit_to_limits(&t, &th, SERVO).unwrap();
        assert_eq!(fit.scaling, TimeScaling::WithinLimits);
        assert_eq!(fit.ramp_intervals, [0, 0]);
        assert_eq!(fit.t_arm_s, t);
        assert_eq!(fit.planned, fit.demonstrated);
        assert_eq!(fit.scaling.to_string(), "within limits");
    }

    #[test]
    fn a_fast_movement_is_stretched_just_enough() {
        // Speed-bound: a 600 °/s ramp needs exactly ×2.
        let t = frames(10, 30.0);
        let th: Vec<[f64; 2]> = t.iter().map(|t| [600.0 * t, 0.0]).collect();
        let fit = fit_to_limits(&t, &th, SERVO).unwrap();
        let k = fit.scaling.factor();
        assert!((k - 2.0).abs() < 1e-6, "{k}");
        assert!((fit.planned.peak_speed_deg_s[0] - 300.0).abs() < 1e-3);
        assert!(fit.planned.peak_speed_deg_s[0] <= 300.0);
        // Uniformly ×2 between the eased ends.
        let [start, end] = fit.ramp_intervals;
        assert!(start + end < 9, "{:?}", fit.ramp_intervals);
        for i in start..9 - end {
            let dt = fit.t_arm_s[i + 1] - fit.t_arm_s[i];
            assert!((dt - 2.0 / 30.0).abs() < 1e-9, "interval {i}: {dt}");
        }
        assert!(fit.scaling.to_string().starts_with("time-scaled x2.000"));
        // Acceleration-bound: a 2° wiggle every frame is slow (60 °/s) but
        // jerky: the speed turns from +60 to −60 °/s in 1/30 s, 3600 °/s².
        let th: Vec<[f64; 2]> = (0..10)
            .map(|i| [0.0, if i % 2 == 0 { 0.0 } else { 2.0 }])
            .collect();
        let fit = fit_to_limits(&t, &th, SERVO).unwrap();
        let a = fit.demonstrated.peak_accel_deg_s2[1];
        assert!((a - 3600.0).abs() < 1e-6, "{a}");
        let k = fit.scaling.factor();
        assert!((k - (3600.0f64 / 3000.0).sqrt()).abs() < 1e-6, "{k}");
        assert!(fit.planned.peak_accel_deg_s2[1] <= 3000.0);
    }

    #[test]
    fn a_movement_that_starts_and_ends_moving_is_eased_in_and_out() {
        // 200 °/s from the first frame to the last: within the speed limit,
        // no acceleration inside, but from rest to 200 °/s in one frame is
        // 12 000 °/s².
        let t = frames(61, 30.0);
        let th: Vec<[f64; 2]> = t.iter().map(|t| [10.0 + 200.0 * t, -50.0 * t]).collect();
        let fit = fit_to_limits(&t, &th, SERVO).unwrap();
        assert_eq!(fit.scaling, TimeScaling::WithinLimits);
        let [start, end] = fit.ramp_intervals;
        assert!(start >= 1 && end >= 1, "{:?}", fit.ramp_intervals);
        // A ramp from 0 to 200 °/s at 3000 °/s² takes 1/15 s, a few frames;
        // the middle of the movement keeps its speed and timing.
        assert!(start < 15 && end < 15, "{:?}", fit.ramp_intervals);
        for i in start + 1..60 - end {
            let dt = fit.t_arm_s[i + 1] - fit.t_arm_s[i];
            assert!((dt - 1.0 / 30.0).abs() < 1e-9, "interval {i}: {dt}");
        }
        for j in 0..2 {
            assert!(
                fit.planned.peak_accel_deg_s2[j] <= 3000.0,
                "{:?}",
                fit.planned
            );
            assert!(fit.planned.peak_speed_deg_s[j] <= fit.demonstrated.peak_speed_deg_s[j] + 1e-9);
        }
        assert!(fit.t_arm_s.windows(2).all(|w| w[1] > w[0]));
        // Each ramp costs about v / (2 a) = 1/30 s more than the move took.
        let extra = fit.t_arm_s[60] - t[60];
        assert!(extra > 0.03 && extra < 0.2, "{extra}");
    }

    #[test]
    fn bad_times_and_angles_are_errors_not_panics() {
        let th = [[0.0, 0.0]; 3];
        assert_eq!(
            rates(&[0.0, 0.1, 0.1], &th),
            Err(TimingError::NotIncreasing {
                index: 2,
                t_s: 0.1,
                prev_s: 0.1
            })
        );
        assert!(matches!(
            rates(&[0.0, f64::NAN, 0.2], &th),
            Err(TimingError::NonFiniteTime { index: 1, .. })
        ));
        assert!(matches!(
            rates(
                &[0.0, 0.1, 0.2],
                &[[0.0, 0.0], [f64::INFINITY, 0.0], [0.0, 0.0]]
            ),
            Err(TimingError::NonFiniteAngle { index: 1, .. })
        ));
        assert!(matches!(
            rates(&[0.0, 0.1], &th),
            Err(TimingError::Length { .. })
        ));
        let r = rates(&[], &[]).unwrap();
        assert_eq!(r.peak_speed_deg_s, [0.0, 0.0]);
        let r = rates(&[1.0], &[[5.0, 5.0]]).unwrap();
        assert_eq!(r.speed_deg_s, vec![None]);
    }

    proptest! {
        /// Whatever the movement, the planned rates are within the limits,
        /// the path is the same, and the stretch is the least that does it.
        #[test]
        fn prop_planned_rates_are_within_limits(
            steps in prop::collection::vec((-40.0f64..40.0, -40.0f64..40.0, 0.005f64..0.1), 2..60),
            v1 in 10.0f64..1000.0, a1 in 100.0f64..10_000.0,
            v2 in 10.0f64..1000.0, a2 in 100.0f64..10_000.0,
        ) {
            let (mut t, mut th) = (vec![0.0], vec![[0.0, 0.0]]);
            for (d1, d2, dt) in steps {
                let last = th[th.len() - 1];
                th.push([last[0] + d1, last[1] + d2]);
                t.push(t[t.len() - 1] + dt);
            }
            let limits = [
                JointMotion { max_speed_deg_s: v1, max_accel_deg_s2: a1 },
                JointMotion { max_speed_deg_s: v2, max_accel_deg_s2: a2 },
            ];
            let fit = fit_to_limits(&t, &th, limits).unwrap();
            for (j, m) in limits.iter().enumerate() {
                prop_assert!(fit.planned.peak_speed_deg_s[j] <= m.max_speed_deg_s);
                prop_assert!(fit.planned.peak_accel_deg_s2[j] <= m.max_accel_deg_s2);
            }
            let k = fit.scaling.factor();
            prop_assert!(k >= 1.0);
            if k > 1.0 {
                // Tight: before the ends are eased, one joint is at a limit
                // (within the margin).
                let uniform: Vec<f64> = t.iter().map(|t| k * t).collect();
                let r = rates(&uniform, &th).unwrap();
                let tight = (0..2).any(|j| {
                    r.peak_speed_deg_s[j] >= limits[j].max_speed_deg_s * (1.0 - 1e-6)
                        || r.peak_accel_interior_deg_s2[j] >= limits[j].max_accel_deg_s2 * (1.0 - 1e-6)
                });
                prop_assert!(tight);
            }
            // Easing only ever lengthens intervals.
            for (i, w) in fit.t_arm_s.windows(2).enumerate() {
                prop_assert!(w[1] - w[0] >= k * (t[i + 1] - t[i]) * (1.0 - 1e-9));
            }
            prop_assert!(fit.t_arm_s.windows(2).all(|w| w[1] > w[0]));
        }
    }
}
