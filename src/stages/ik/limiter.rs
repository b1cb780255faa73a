//! Stage 6 live: each joint's speed and acceleration bounded to the arm
//! file's limits, so a late re-acquisition or a jump in the path becomes a
//! fast but physically possible motion rather than a servo slamming across
//! its range.

use crate::arm::kinematics::Joints;
use crate::arm::JointMotion;

/// Why a limiter could not be built.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LimitError {
    #[error("maximum joint speed must be positive and finite, got {0} deg/s")]
    Speed(f64),
    #[error("maximum joint acceleration must be positive and finite, got {0} deg/s2")]
    Accel(f64),
}

/// Limits each joint's speed and acceleration, per joint, to the arm file's
/// `max_speed_deg_s` and `max_accel_deg_s2`.
///
/// Each command moves a joint from where the last one left it toward the
/// target at a speed `v` chosen, in this order, to be
///
/// * the speed that reaches the target in this step, but no faster than the
///   joint's maximum speed, and no faster than the speed from which it can
///   still stop on the target decelerating at its maximum, step by step
///   (`braking_speed`), so a joint moving toward a still target ends on it
///   without overshoot;
/// * within `±a·dt` of the previous step's speed (the acceleration limit).
///
/// So between consecutive commands no joint moves faster than its limit or
/// changes speed faster than its limit, and a still target is reached and
/// held. The first command goes to its target directly (the arm's approach
/// move brings it there); a command whose time does not advance holds.
#[derive(Clone, Debug)]
pub struct JointLimiter {
    /// Per joint: (max speed rad/s, max acceleration rad/s²).
    limits: [(f64, f64); 2],
    /// Time, position and per-joint speed (rad/s) of the last command.
    last: Option<(f64, Joints, [f64; 2])>,
    limited: u64,
}

impl JointLimiter {
    /// A limiter for joints `[shoulder, elbow]`.
    pub fn new(limits: [JointMotion; 2]) -> Result<Self, LimitError> {
        for m in limits {
            if !(m.max_speed_deg_s.is_finite() && m.max_speed_deg_s > 0.0) {
                return Err(LimitError::Speed(m.max_speed_deg_s));
            }
            if !(m.max_accel_deg_s2.is_finite() && m.max_accel_deg_s2 > 0.0) {
                return Err(LimitError::Accel(m.max_accel_deg_s2));
            }
        }
        Ok(Self {
            limits: limits.map(|m| {
                (
                    m.max_speed_deg_s.to_radians(),
                    m.max_accel_deg_s2.to_radians(),
                )
            }),
            last: None,
            limited: 0,
        })
    }

    /// How many commands were slowed down so far.
    pub fn limited(&self) -> u64 {
        self.limited
    }

    /// Forgets the last command (the next one goes straight to its target).
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// The command to send at `t_s` toward `target`.
    pub fn apply(&mut self, t_s: f64, target: Joints) -> Joints {
        let Some((t0, prev, v_prev)) = self.last else {
            self.last = Some((t_s, target, [0.0; 2]));
            return target;
        };
        let dt = t_s - t0;
        if !(dt > 0.0 && dt.is_finite()) {
            if prev != target {
                self.limited += 1;
            }
            return prev;
        }
        let from = [prev.theta1, prev.theta2];
        let to = [target.theta1, target.theta2];
        let mut pos = [0.0; 2];
        let mut vel = [0.0; 2];
        for j in 0..2 {
            let (vmax, amax) = self.limits[j];
            let e = to[j] - from[j];
            let cap = vmax.min(braking_speed(e.abs(), dt, amax * dt));
            let want = (e / dt).clamp(-cap, cap);
            let v = want.clamp(v_prev[j] - amax * dt, v_prev[j] + amax * dt);
            // Reaching the target exactly when the step allows it, so a held
            // target is held without rounding drift.
            pos[j] = if v == e / dt { to[j] } else { from[j] + v * dt };
            vel[j] = v;
        }
        let out = Joints::new(pos[0], pos[1]);
        if out != target {
            self.limited += 1;
        }
        self.last = Some((t_s, out, vel));
        out
    }
}

/// The fastest step (rad/s) from which a joint `distance` (rad) from a still
/// target can still stop on it, slowing by at most `dv` (rad/s) per step of
/// `dt`: the steps `v, v − dv, …, v − m·dv` then 0 cover
/// `dt·((m+1)·v − dv·m(m+1)/2)`, `m = ⌊v / dv⌋`; solved for `v`.
fn braking_speed(distance: f64, dt: f64, dv: f64) -> f64 {
    let x = distance / (dt * dv);
    let m = ((-1.0 + (1.0 + 8.0 * x).sqrt()) / 2.0).floor().max(0.0);
    distance / (dt * (m + 1.0)) + dv * m / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;

    const SERVO: [JointMotion; 2] = [JointMotion::HOBBY_SERVO; 2];

    /// Runs the limiter over `targets` at `dt` and checks every step's speed
    /// and acceleration against `limits`; returns the commands.
    fn run_checked(
        limits: [JointMotion; 2],
        dt: f64,
        targets: impl IntoIterator<Item = Joints>,
    ) -> (Vec<Joints>, JointLimiter) {
        let mut l = JointLimiter::new(limits).unwrap();
        let mut out: Vec<Joints> = Vec::new();
        let mut v_prev = [0.0f64; 2];
        for (k, target) in targets.into_iter().enumerate() {
            let j = l.apply(k as f64 * dt, target);
            if let Some(p) = out.last() {
                let v = [
                    (j.theta1 - p.theta1).to_degrees() / dt,
                    (j.theta2 - p.theta2).to_degrees() / dt,
                ];
                for i in 0..2 {
                    let m = limits[i];
                    assert!(
                        v[i].abs() <= m.max_speed_deg_s * (1.0 + 1e-9),
                        "step {k}: speed {v:?}"
                    );
                    // The first move starts from rest.
                    let a = (v[i] - v_prev[i]) / dt;
                    assert!(
                        a.abs() <= m.max_accel_deg_s2 * (1.0 + 1e-6),
                        "step {k}: accel {a} of joint {i}"
                    );
                }
                v_prev = v;
            }
            out.push(j);
        }
        (out, l)
    }

    #[test]
    fn limiter_bounds_speed_and_acceleration_and_settles_on_a_still_target() {
        let dt = 1.0 / 30.0;
        let start = Joints::from_deg(0.0, 0.0);
        let target = Joints::from_deg(90.0, -45.0);
        let targets = std::iter::once(start).chain(std::iter::repeat_n(target, 60));
        let (out, l) = run_checked(SERVO, dt, targets);
        let last = out.last().unwrap().to_deg();
        assert!(
            (last[0] - 90.0).abs() < 1e-12 && (last[1] + 45.0).abs() < 1e-12,
            "{last:?}"
        );
        // Never past the target: the braking speed stops it there.
        for j in &out {
            let d = j.to_deg();
            assert!(d[0] <= 90.0 + 1e-9 && d[1] >= -45.0 - 1e-9, "{d:?}");
        }
        // 90° at 300 °/s with a 0.1 s ramp at each end: about 0.4 s.
        let reached = out
            .iter()
            .position(|j| j.to_deg()[0] >= 90.0 - 1e-9)
            .unwrap();
        assert!(
            (11..=16).contains(&reached),
            "reached after {reached} frames"
        );
        assert!(l.limited() > 0);
    }

    #[test]
    fn limiter_follows_a_movement_within_the_limits_exactly() {
        let dt = 1.0 / 30.0;
        // 30° amplitude at 0.5 Hz: 94 °/s, 296 °/s² peak.
        let targets = (0..90).map(|k| {
            let a = std::f64::consts::PI * k as f64 * dt;
            Joints::from_deg(60.0 + 30.0 * a.cos(), -20.0 * a.cos())
        });
        let targets: Vec<Joints> = targets.collect();
        let (out, l) = run_checked(SERVO, dt, targets.clone());
        assert_eq!(l.limited(), 0);
        assert_eq!(out, targets);
    }

    #[test]
    fn per_joint_limits_and_time_that_does_not_advance() {
        let slow_elbow = [
            JointMotion::HOBBY_SERVO,
            JointMotion {
                max_speed_deg_s: 60.0,
                max_accel_deg_s2: 600.0,
            },
        ];
        let dt = 0.01;
        let targets = std::iter::once(Joints::from_deg(0.0, 0.0))
            .chain(std::iter::repeat_n(Joints::from_deg(30.0, 30.0), 200));
        let (out, _) = run_checked(slow_elbow, dt, targets);
        let at = |k: usize| out[k].to_deg();
        // After 0.15 s the shoulder is further along than the elbow.
        assert!(at(15)[0] > at(15)[1] + 5.0, "{:?}", at(15));
        assert!((at(200)[1] - 30.0).abs() < 1e-9);

        let mut l = JointLimiter::new(SERVO).unwrap();
        let a = l.apply(1.0, Joints::from_deg(10.0, 10.0));
        assert_eq!(l.apply(1.0, Joints::from_deg(50.0, 50.0)), a);
        assert_eq!(l.apply(0.5, Joints::from_deg(50.0, 50.0)), a);
        assert_eq!(l.apply(f64::NAN, Joints::from_deg(50.0, 50.0)), a);
        l.reset();
        let b = Joints::from_deg(50.0, 50.0);
        assert_eq!(l.apply(2.0, b), b);
    }

    #[test]
    fn limiter_settings_are_checked() {
        let bad = |v: f64, a: f64| {
            JointLimiter::new([
                JointMotion::HOBBY_SERVO,
                JointMotion {
                    max_speed_deg_s: v,
                    max_accel_deg_s2: a,
                },
            ])
            .err()
        };
        assert_eq!(bad(0.0, 1.0), Some(LimitError::Speed(0.0)));
        assert!(matches!(bad(f64::NAN, 1.0), Some(LimitError::Speed(_))));
        assert_eq!(bad(1.0, -1.0), Some(LimitError::Accel(-1.0)));
        assert!(matches!(
            bad(1.0, f64::INFINITY),
            Some(LimitError::Accel(_))
        ));
        assert!(bad(1.0, 1.0).is_none());
    }

    proptest::proptest! {
        /// Whatever the targets (jumps across the range, noise), every step
        /// is within the limits, and a target then held is reached.
        #[test]
        fn prop_limits_hold_and_a_held_target_is_reached(
            pts in proptest::collection::vec((-120.0f64..120.0, -90.0f64..90.0), 1..40),
            v in 20.0f64..600.0,
            a in 100.0f64..6000.0,
        ) {
            let limits = [JointMotion { max_speed_deg_s: v, max_accel_deg_s2: a }; 2];
            let dt = 1.0 / 30.0;
            let last = *pts.last().unwrap();
            // Long enough to cross 240° at v with ramps at both ends.
            let settle = (30.0 * (240.0 / v + 2.0 * v / a) + 10.0) as usize;
            let targets: Vec<Joints> = pts
                .iter()
                .map(|p| Joints::from_deg(p.0, p.1))
                .chain(std::iter::repeat_n(Joints::from_deg(last.0, last.1), settle))
                .collect();
            let (out, _) = run_checked(limits, dt, targets);
            let end = out.last().unwrap().to_deg();
            proptest::prop_assert!((end[0] - last.0).abs() < 1e-9 && (end[1] - last.1).abs() < 1e-9, "{:?} vs {:?}", end, last);
        }
    }
}
