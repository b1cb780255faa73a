//! Planar two-link arm kinematics (paper stage 6).
//!
//! The paper turns every point of the scaled path into joint angles with the
//! closed-form inverse kinematics of a planar arm with two revolute joints.
//! This module is that step, made safe to call once per video frame:
//!
//! * forward kinematics ([`TwoLink::fk`]) and the closed-form inverse for
//!   either elbow branch ([`TwoLink::ik_branch`]), using `atan2` so every
//!   quadrant is handled (the paper's `atan(y / x)` loses the sign of `x`);
//! * joint-limit checks ([`TwoLink::within_limits`]) and the branch choice the
//!   paper leaves to the implementer, frame by frame ([`TwoLink::ik`], used
//!   live): the branch inside the limits, and when both are, the one nearest
//!   the previous frame's joints. That can still flip the elbow when the
//!   branch in use leaves the limits for a while; a whole recorded movement
//!   is planned with `plan::branch::choose` instead, from every frame's
//!   in-limit solutions ([`TwoLink::solutions`]);
//! * failures (out of reach, on the shoulder axis, outside the joint limits)
//!   are error values carrying the numbers, never panics, and nothing here
//!   allocates.
//!
//! Conventions: arm frame with x to the right and y up, in metres, origin at
//! the shoulder axis. `theta1` is the angle of link 1 from the +x axis,
//! `theta2` the angle of link 2 relative to link 1 (0 = fully stretched),
//! both counter-clockwise positive, in radians. Joint limits are stored in
//! degrees because that is how people write them in arm files.

use std::f64::consts::{PI, TAU};
use std::fmt;

use thiserror::Error;

/// Relative tolerance on the reach boundary: a target up to
/// `REACH_TOL · (l1 + l2)` beyond the reach annulus still counts as
/// reachable and is solved at the boundary. It absorbs the rounding of
/// points that were computed to lie exactly on the boundary (e.g. by FK of
/// a fully stretched arm) without admitting anything a servo could notice.
pub const REACH_TOL: f64 = 1e-9;

/// Angular tolerance (radians) of the joint-limit checks, for the same
/// reason: an angle computed to be exactly at a limit must pass.
pub const ANGLE_TOL_RAD: f64 = 1e-9;

/// Range of one joint, in degrees, inclusive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    pub min_deg: f64,
    pub max_deg: f64,
}

impl JointLimits {
    /// The paper's shoulder range, 0° ≤ θ1 ≤ 125°.
    pub const PAPER_SHOULDER: JointLimits = JointLimits {
        min_deg: 0.0,
        max_deg: 125.0,
    };
    /// The paper's elbow range, −90° ≤ θ2 ≤ 90°.
    pub const PAPER_ELBOW: JointLimits = JointLimits {
        min_deg: -90.0,
        max_deg: 90.0,
    };

    pub const fn new(min_deg: f64, max_deg: f64) -> Self {
        JointLimits { min_deg, max_deg }
    }

    /// `(min, max)` in radians.
    pub fn rad(&self) -> (f64, f64) {
        (self.min_deg.to_radians(), self.max_deg.to_radians())
    }

    /// Width of the range in radians.
    pub fn width_rad(&self) -> f64 {
        (self.max_deg - self.min_deg).to_radians()
    }

    /// Whether `a` (radians) or one of its 2π-equivalents lies in the range,
    /// within [`ANGLE_TOL_RAD`].
    pub fn contains_rad(&self, a: f64) -> bool {
        self.fit_rad(a).is_some()
    }

    /// The representative of `a` (radians, any turn) that lies in the range,
    /// preferring `a` itself. Needed because a range that touches ±180°
    /// contains π but not −π (or the reverse), and the servo must be sent the
    /// representative the range was written for.
    pub fn fit_rad(&self, a: f64) -> Option<f64> {
        let (lo, hi) = self.rad();
        let (lo, hi) = (lo - ANGLE_TOL_RAD, hi + ANGLE_TOL_RAD);
        [a, a - TAU, a + TAU]
            .into_iter()
            .find(|c| (lo..=hi).contains(c))
    }

    /// How far (radians) `a` lies outside the range, taking the nearest
    /// 2π-equivalent; 0 inside. Used to report the least-bad branch.
    fn excess_rad(&self, a: f64) -> f64 {
        let (lo, hi) = self.rad();
        [a, a - TAU, a + TAU]
            .into_iter()
            .map(|c| (lo - c).max(c - hi).max(0.0))
            .fold(f64::INFINITY, f64::min)
    }
}

/// Which joint a message is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Joint {
    /// Joint 1, angle `theta1`.
    Shoulder,
    /// Joint 2, angle `theta2`.
    Elbow,
}

impl fmt::Display for Joint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Joint::Shoulder => "shoulder",
            Joint::Elbow => "elbow",
        })
    }
}

/// Joint angles in radians.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Joints {
    pub theta1: f64,
    pub theta2: f64,
}

impl Joints {
    pub fn new(theta1: f64, theta2: f64) -> Self {
        Joints { theta1, theta2 }
    }

    pub fn from_deg(theta1_deg: f64, theta2_deg: f64) -> Self {
        Joints::new(theta1_deg.to_radians(), theta2_deg.to_radians())
    }

    /// `[theta1, theta2]` in degrees.
    pub fn to_deg(self) -> [f64; 2] {
        [self.theta1.to_degrees(), self.theta2.to_degrees()]
    }

    /// The branch these angles are on; a stretched arm (`theta2 == 0`)
    /// belongs to both and is reported as [`Branch::ElbowUp`].
    pub fn branch(self) -> Branch {
        if wrap_pi(self.theta2) <= 0.0 {
            Branch::ElbowUp
        } else {
            Branch::ElbowDown
        }
    }

    /// Euclidean distance in joint space, each difference taken the short
    /// way round the circle (so π and −π are 0 apart).
    pub fn distance(self, other: Joints) -> f64 {
        wrap_pi(self.theta1 - other.theta1).hypot(wrap_pi(self.theta2 - other.theta2))
    }
}

/// The two inverse-kinematics solutions of a reachable target.
///
/// * `ElbowUp`: `theta2 ∈ [−π, 0]`, `theta1 = φ + α` (φ the target's bearing,
///   α ≥ 0 the angle between link 1 and the shoulder–target line). The elbow
///   sits on the counter-clockwise side of the shoulder→target line, i.e.
///   above it for a target to the right of the shoulder. This is the branch of
///   the paper's formula (`θ2 = acos(…) − π ≤ 0`).
/// * `ElbowDown`: `theta2 ∈ [0, π]`, `theta1 = φ − α`, the mirror image.
///
/// At full extension (`theta2 = 0`) both coincide.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Branch {
    ElbowUp,
    ElbowDown,
}

/// Why a [`TwoLink`] could not be built or a target could not be solved.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum KinematicsError {
    #[error("link length l{link} = {value_m} m must be positive and finite")]
    InvalidLength { link: u8, value_m: f64 },
    #[error("{joint} limits [{min_deg}°, {max_deg}°] must be finite with min < max")]
    InvalidLimits {
        joint: Joint,
        min_deg: f64,
        max_deg: f64,
    },
    #[error("{joint} limits [{min_deg}°, {max_deg}°] must lie within −180°..180°")]
    LimitsOutOfRange {
        joint: Joint,
        min_deg: f64,
        max_deg: f64,
    },
    #[error("target ({x_m}, {y_m}) m is not a finite point")]
    NonFiniteTarget { x_m: f64, y_m: f64 },
    #[error(
        "target ({x_m:.4}, {y_m:.4}) m is {distance_m:.4} m from the shoulder, \
         outside the reach {reach_min_m:.4}..{reach_max_m:.4} m"
    )]
    Unreachable {
        x_m: f64,
        y_m: f64,
        distance_m: f64,
        reach_min_m: f64,
        reach_max_m: f64,
    },
    #[error(
        "target ({x_m:.4}, {y_m:.4}) m is on the shoulder axis, where the shoulder angle is undefined"
    )]
    Singular { x_m: f64, y_m: f64 },
    #[error(
        "target ({x_m:.4}, {y_m:.4}) m needs the {joint} at {angle_deg:.2}°, \
         outside its limits {min_deg}°..{max_deg}° (on the elbow branch nearest the limits)"
    )]
    OutOfLimits {
        x_m: f64,
        y_m: f64,
        joint: Joint,
        angle_deg: f64,
        min_deg: f64,
        max_deg: f64,
    },
}

/// Wraps an angle into (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    // Angles already in range are returned untouched, so wrapping never
    // costs precision in the common case.
    if a > -PI && a <= PI {
        return a;
    }
    // rem_euclid can round up to exactly TAU for tiny negative inputs; the
    // subtraction below then maps that to 0.
    let r = a.rem_euclid(TAU);
    if r > PI {
        r - TAU
    } else {
        r
    }
}

/// A planar arm with two revolute joints: link lengths in metres, joint
/// limits in degrees.
///
/// The fields are public for reading; build it with [`TwoLink::new`], which
/// validates them (the other methods assume a validated arm but never panic).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoLink {
    pub l1: f64,
    pub l2: f64,
    pub shoulder: JointLimits,
    pub elbow: JointLimits,
}

impl TwoLink {
    /// Validates lengths (finite, > 0) and limits (finite, min < max, within
    /// ±180° so that angles wrapped into (−π, π] compare correctly).
    pub fn new(
        l1: f64,
        l2: f64,
        shoulder: JointLimits,
        elbow: JointLimits,
    ) -> Result<Self, KinematicsError> {
        for (link, value_m) in [(1, l1), (2, l2)] {
            if !(value_m.is_finite() && value_m > 0.0) {
                return Err(KinematicsError::InvalidLength { link, value_m });
            }
        }
        for (joint, lim) in [(Joint::Shoulder, shoulder), (Joint::Elbow, elbow)] {
            let JointLimits { min_deg, max_deg } = lim;
            if !(min_deg.is_finite() && max_deg.is_finite() && min_deg < max_deg) {
                return Err(KinematicsError::InvalidLimits {
                    joint,
                    min_deg,
                    max_deg,
                });
            }
            if min_deg < -180.0 || max_deg > 180.0 {
                return Err(KinematicsError::LimitsOutOfRange {
                    joint,
                    min_deg,
                    max_deg,
                });
            }
        }
        Ok(TwoLink {
            l1,
            l2,
            shoulder,
            elbow,
        })
    }

    /// The paper's joint limits with the given link lengths.
    pub fn with_paper_limits(l1: f64, l2: f64) -> Result<Self, KinematicsError> {
        TwoLink::new(
            l1,
            l2,
            JointLimits::PAPER_SHOULDER,
            JointLimits::PAPER_ELBOW,
        )
    }

    /// Limits of one joint.
    pub fn limits(&self, joint: Joint) -> JointLimits {
        match joint {
            Joint::Shoulder => self.shoulder,
            Joint::Elbow => self.elbow,
        }
    }

    /// Outer reach `l1 + l2` (metres).
    pub fn reach_max(&self) -> f64 {
        self.l1 + self.l2
    }

    /// Inner reach `|l1 − l2|` (metres), ignoring joint limits.
    pub fn reach_min(&self) -> f64 {
        (self.l1 - self.l2).abs()
    }

    /// End-effector position of the given joints (limits are not checked).
    pub fn fk(&self, j: Joints) -> [f64; 2] {
        let a = j.theta1 + j.theta2;
        [
            self.l1 * j.theta1.cos() + self.l2 * a.cos(),
            self.l1 * j.theta1.sin() + self.l2 * a.sin(),
        ]
    }

    /// Position of the elbow joint.
    pub fn elbow_position(&self, theta1: f64) -> [f64; 2] {
        [self.l1 * theta1.cos(), self.l1 * theta1.sin()]
    }

    /// Closed-form IK on one branch, ignoring joint limits. `theta1` is
    /// wrapped into (−π, π]; `theta2` is in [−π, 0] for
    /// [`Branch::ElbowUp`] and [0, π] for [`Branch::ElbowDown`].
    pub fn ik_branch(&self, p: [f64; 2], b: Branch) -> Result<Joints, KinematicsError> {
        let c2 = self.cos_theta2(p)?;
        let t2 = match b {
            Branch::ElbowUp => -c2.acos(),
            Branch::ElbowDown => c2.acos(),
        };
        Ok(self.finish(p, t2))
    }

    /// Both IK solutions, `[ElbowUp, ElbowDown]`, ignoring joint limits.
    pub fn ik_both(&self, p: [f64; 2]) -> Result<[Joints; 2], KinematicsError> {
        let t2 = self.cos_theta2(p)?.acos();
        Ok([self.finish(p, -t2), self.finish(p, t2)])
    }

    /// Whether both angles (or their 2π-equivalents) are inside the limits,
    /// within [`ANGLE_TOL_RAD`].
    pub fn within_limits(&self, j: Joints) -> bool {
        self.shoulder.contains_rad(j.theta1) && self.elbow.contains_rad(j.theta2)
    }

    /// The joints that reach `p` within the limits.
    ///
    /// If only one branch is inside the limits it is returned. If both are,
    /// the one nearer `prev` in joint space ([`Joints::distance`]) wins, so a
    /// movement keeps its elbow on one side; without `prev`, or on an exact
    /// tie, [`Branch::ElbowUp`] (the paper's branch) is the stable default.
    ///
    /// The angles returned are the representatives inside the limits: in
    /// (−π, π] except that a range ending at −180° gets −π rather than π.
    pub fn ik(&self, p: [f64; 2], prev: Option<Joints>) -> Result<Joints, KinematicsError> {
        let [up, down] = self.ik_both(p)?;
        match (self.fit(up), self.fit(down)) {
            (Some(u), Some(d)) => Ok(match prev {
                Some(q) if d.distance(q) < u.distance(q) => d,
                _ => u,
            }),
            (Some(u), None) => Ok(u),
            (None, Some(d)) => Ok(d),
            (None, None) => Err(self.limits_error(p, [up, down])),
        }
    }

    /// Every way to reach `p` within the limits, `[ElbowUp, ElbowDown]`:
    /// `None` for a branch outside the limits, and at least one `Some` (else
    /// the error [`ik`](Self::ik) would give). The angles are the in-limit
    /// representatives, as from [`ik`](Self::ik). This is what a planner that
    /// chooses the branch for a whole path (`plan::branch`) starts from.
    pub fn solutions(&self, p: [f64; 2]) -> Result<[Option<Joints>; 2], KinematicsError> {
        let [up, down] = self.ik_both(p)?;
        match (self.fit(up), self.fit(down)) {
            (None, None) => Err(self.limits_error(p, [up, down])),
            both => Ok([both.0, both.1]),
        }
    }

    /// Whether `p` can be reached within the joint limits.
    pub fn reachable(&self, p: [f64; 2]) -> bool {
        self.ik(p, None).is_ok()
    }

    /// cos θ2 for target `p`, after the reach checks; clamped into [−1, 1]
    /// because targets within the tolerance of the boundary round slightly
    /// past it.
    fn cos_theta2(&self, p: [f64; 2]) -> Result<f64, KinematicsError> {
        let [x_m, y_m] = p;
        if !(x_m.is_finite() && y_m.is_finite()) {
            return Err(KinematicsError::NonFiniteTarget { x_m, y_m });
        }
        let r = x_m.hypot(y_m);
        let (rmin, rmax) = (self.reach_min(), self.reach_max());
        let tol = REACH_TOL * rmax;
        if r > rmax + tol || r < rmin - tol {
            return Err(KinematicsError::Unreachable {
                x_m,
                y_m,
                distance_m: r,
                reach_min_m: rmin,
                reach_max_m: rmax,
            });
        }
        // With l1 == l2 the folded arm reaches the shoulder axis, but then
        // the target's bearing (and so θ1) is undefined.
        if r <= tol {
            return Err(KinematicsError::Singular { x_m, y_m });
        }
        let c2 = (r * r - self.l1 * self.l1 - self.l2 * self.l2) / (2.0 * self.l1 * self.l2);
        Ok(c2.clamp(-1.0, 1.0))
    }

    fn finish(&self, p: [f64; 2], theta2: f64) -> Joints {
        let (s2, c2) = theta2.sin_cos();
        let theta1 = p[1].atan2(p[0]) - (self.l2 * s2).atan2(self.l1 + self.l2 * c2);
        Joints {
            theta1: wrap_pi(theta1),
            theta2,
        }
    }

    fn fit(&self, j: Joints) -> Option<Joints> {
        Some(Joints {
            theta1: self.shoulder.fit_rad(j.theta1)?,
            theta2: self.elbow.fit_rad(j.theta2)?,
        })
    }

    /// The error for a target whose both branches violate a limit: reports
    /// the branch with the smaller total violation and, on it, the joint
    /// that is further out.
    fn limits_error(&self, p: [f64; 2], branches: [Joints; 2]) -> KinematicsError {
        let excess = |j: Joints| {
            (
                self.shoulder.excess_rad(j.theta1),
                self.elbow.excess_rad(j.theta2),
            )
        };
        let [a, b] = branches;
        let (ea, eb) = (excess(a), excess(b));
        let (j, (e1, e2)) = if eb.0 + eb.1 < ea.0 + ea.1 {
            (b, eb)
        } else {
            (a, ea)
        };
        let (joint, angle) = if e1 >= e2 {
            (Joint::Shoulder, j.theta1)
        } else {
            (Joint::Elbow, j.theta2)
        };
        let lim = self.limits(joint);
        KinematicsError::OutOfLimits {
            x_m: p[0],
            y_m: p[1],
            joint,
            angle_deg: angle.to_degrees(),
            min_deg: lim.min_deg,
            max_deg: lim.max_deg,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn paper() -> TwoLink {
        TwoLink::with_paper_limits(0.10, 0.10).unwrap()
    }

    fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
        (a[0] - b[0]).hypot(a[1] - b[1])
    }

    fn free(l1: f64, l2: f64) -> TwoLink {
        TwoLink::new(
            l1,
            l2,
            JointLimits::new(-180.0, 180.0),
            JointLimits::new(-180.0, 180.0),
        )
        .unwrap()
    }

    #[test]
    fn new_validates() {
        let s = JointLimits::PAPER_SHOULDER;
        let e = JointLimits::PAPER_ELBOW;
        assert!(matches!(
            TwoLink::new(0.0, 0.1, s, e),
            Err(KinematicsError::InvalidLength { link: 1, .. })
        ));
        assert!(matches!(
            TwoLink::new(0.1, f64::NAN, s, e),
            Err(KinematicsError::InvalidLength { link: 2, .. })
        ));
        assert!(matches!(
            TwoLink::new(0.1, -1.0, s, e),
            Err(KinematicsError::InvalidLength { link: 2, .. })
        ));
        assert!(matches!(
            TwoLink::new(0.1, 0.1, JointLimits::new(10.0, 10.0), e),
            Err(KinematicsError::InvalidLimits {
                joint: Joint::Shoulder,
                ..
            })
        ));
        assert!(matches!(
            TwoLink::new(0.1, 0.1, s, JointLimits::new(f64::NAN, 10.0)),
            Err(KinematicsError::InvalidLimits {
                joint: Joint::Elbow,
                ..
            })
        ));
        assert!(matches!(
            TwoLink::new(0.1, 0.1, s, JointLimits::new(-190.0, 10.0)),
            Err(KinematicsError::LimitsOutOfRange {
                joint: Joint::Elbow,
                ..
            })
        ));
    }

    #[test]
    fn wrap_pi_range() {
        for k in -20..=20 {
            let a = k as f64 * 0.7;
            let w = wrap_pi(a);
            assert!(w > -PI && w <= PI, "{a} -> {w}");
            assert!(((a - w) / TAU - ((a - w) / TAU).round()).abs() < 1e-12);
        }
        assert_eq!(wrap_pi(PI), PI);
        assert_eq!(wrap_pi(-PI), PI);
        assert_eq!(wrap_pi(-1e-300), -1e-300);
    }

    #[test]
    fn fk_known_poses() {
        let arm = paper();
        let close = |a: [f64; 2], b: [f64; 2]| dist(a, b) < 1e-15;
        assert!(close(arm.fk(Joints::new(0.0, 0.0)), [0.2, 0.0]));
        assert!(close(arm.fk(Joints::from_deg(90.0, 0.0)), [0.0, 0.2]));
        assert!(close(arm.fk(Joints::from_deg(0.0, 90.0)), [0.1, 0.1]));
        assert!(close(arm.fk(Joints::from_deg(90.0, -90.0)), [0.1, 0.1]));
    }

    #[test]
    fn ik_fk_round_trip_dense_workspace_grid() {
        // Every reachable grid point (free limits, unequal links so the
        // annulus has a hole) on both branches.
        for arm in [free(0.10, 0.10), free(0.12, 0.07), free(0.05, 0.11)] {
            let r = arm.reach_max();
            let n = 200;
            let mut solved = 0;
            for i in 0..=n {
                for k in 0..=n {
                    let p = [
                        -r + 2.0 * r * i as f64 / n as f64,
                        -r + 2.0 * r * k as f64 / n as f64,
                    ];
                    let d = p[0].hypot(p[1]);
                    match arm.ik_both(p) {
                        Ok(both) => {
                            for j in both {
                                assert!(dist(arm.fk(j), p) <= 1e-9, "{p:?} {j:?}");
                                assert!(j.theta1 > -PI && j.theta1 <= PI);
                            }
                            solved += 1;
                        }
                        Err(_) => {
                            let tol = REACH_TOL * r;
                            assert!(
                                d > r + tol || d < arm.reach_min() - tol || d <= tol,
                                "{p:?} should be reachable"
                            );
                        }
                    }
                }
            }
            assert!(solved > 1000);
        }
    }

    #[test]
    fn fk_ik_fk_round_trip_joint_grid() {
        // Grid over the paper's joint rectangle: IK must return joints with
        // the same end point, and (with prev = the true joints) the very same
        // joints, except at full extension where θ2 is ill-conditioned.
        let arm = paper();
        let n = 120;
        for i in 0..=n {
            for k in 0..=n {
                let t1 = (125.0 * i as f64 / n as f64).to_radians();
                let t2 = (-90.0 + 180.0 * k as f64 / n as f64).to_radians();
                let j = Joints::new(t1, t2);
                let p = arm.fk(j);
                let back = arm.ik(p, Some(j)).unwrap_or_else(|e| panic!("{j:?}: {e}"));
                assert!(dist(arm.fk(back), p) <= 1e-9);
                assert!(arm.within_limits(back));
                if t2.abs() > 1e-3 {
                    assert!(back.distance(j) < 1e-9, "{j:?} -> {back:?}");
                }
            }
        }
    }

    #[test]
    fn both_branches_same_end_point_and_signs() {
        let arm = free(0.1, 0.08);
        for p in [[0.15, 0.03], [-0.1, 0.05], [0.02, -0.12], [-0.05, -0.1]] {
            let up = arm.ik_branch(p, Branch::ElbowUp).unwrap();
            let down = arm.ik_branch(p, Branch::ElbowDown).unwrap();
            assert!(up.theta2 <= 0.0 && down.theta2 >= 0.0);
            assert_eq!(up.branch(), Branch::ElbowUp);
            assert_eq!(down.branch(), Branch::ElbowDown);
            assert!(dist(arm.fk(up), arm.fk(down)) < 1e-12);
            assert_eq!(arm.ik_both(p).unwrap(), [up, down]);
        }
        // Target to the right of the shoulder: ElbowUp has the elbow above.
        let up = arm.ik_branch([0.15, 0.0], Branch::ElbowUp).unwrap();
        assert!(arm.elbow_position(up.theta1)[1] > 0.0);
    }

    #[test]
    fn matches_paper_formula() {
        // θ1 = atan(y/x) + acos((r²+l1²−l2²)/(2 l1 r)), θ2 = acos((l1²+l2²−r²)/(2 l1 l2)) − π
        let arm = TwoLink::new(
            0.1,
            0.08,
            JointLimits::new(-180.0, 180.0),
            JointLimits::new(-180.0, 180.0),
        )
        .unwrap();
        let (x, y) = (0.12f64, 0.05f64);
        let (l1, l2) = (0.1f64, 0.08f64);
        let r2 = x * x + y * y;
        let t1 = (y / x).atan() + ((r2 + l1 * l1 - l2 * l2) / (2.0 * l1 * r2.sqrt())).acos();
        let t2 = ((l1 * l1 + l2 * l2 - r2) / (2.0 * l1 * l2)).acos() - PI;
        let j = arm.ik_branch([x, y], Branch::ElbowUp).unwrap();
        assert!((j.theta1 - t1).abs() < 1e-12 && (j.theta2 - t2).abs() < 1e-12);
    }

    #[test]
    fn unreachable_points_are_errors() {
        let arm = TwoLink::with_paper_limits(0.12, 0.07).unwrap();
        match arm.ik([0.3, 0.0], None) {
            Err(KinematicsError::Unreachable {
                distance_m,
                reach_min_m,
                reach_max_m,
                ..
            }) => {
                assert!((distance_m - 0.3).abs() < 1e-15);
                assert!((reach_min_m - 0.05).abs() < 1e-15);
                assert!((reach_max_m - 0.19).abs() < 1e-15);
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            arm.ik([0.01, 0.01], None),
            Err(KinematicsError::Unreachable { .. })
        ));
        assert!(matches!(
            arm.ik([0.0, 0.0], None),
            Err(KinematicsError::Unreachable { .. })
        ));
        assert!(matches!(
            paper().ik([0.0, 0.0], None),
            Err(KinematicsError::Singular { .. })
        ));
        assert!(matches!(
            free(0.1, 0.1).ik_both([0.0, 0.0]),
            Err(KinematicsError::Singular { .. })
        ));
        assert!(matches!(
            paper().ik([f64::NAN, 0.1], None),
            Err(KinematicsError::NonFiniteTarget { .. })
        ));
        assert!(matches!(
            paper().ik([f64::INFINITY, 0.1], None),
            Err(KinematicsError::NonFiniteTarget { .. })
        ));
        // Just beyond the boundary by more than the tolerance.
        assert!(!arm.reachable([0.19 * (1.0 + 1e-7), 0.0]));
        // On the boundary within the tolerance: solved, stretched.
        let j = arm.ik([0.19 * (1.0 + 1e-10), 0.0], None).unwrap();
        assert!(j.theta2.abs() < 1e-4);
    }

    #[test]
    fn out_of_limits_is_an_error_with_data() {
        let arm = paper();
        // Straight down: needs θ1 = −90° on the stretched arm.
        match arm.ik([0.0, -0.2], None) {
            Err(KinematicsError::OutOfLimits {
                joint: Joint::Shoulder,
                angle_deg,
                min_deg,
                max_deg,
                ..
            }) => {
                assert!((angle_deg + 90.0).abs() < 1e-6);
                assert_eq!((min_deg, max_deg), (0.0, 125.0));
            }
            other => panic!("{other:?}"),
        }
        // Close to the shoulder: |θ2| > 90° on both branches.
        match arm.ik([0.05, 0.05], None) {
            Err(KinematicsError::OutOfLimits {
                joint: Joint::Elbow,
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
        let msg = arm.ik([0.0, -0.2], None).unwrap_err().to_string();
        assert!(msg.contains("shoulder") && msg.contains("-90.00°"), "{msg}");
    }

    #[test]
    fn limit_checks_below_x_axis_and_at_pi() {
        // A shoulder range below the x axis: targets there need negative θ1,
        // which the wrapping into (−π, π] must compare correctly.
        let arm = TwoLink::new(
            0.1,
            0.1,
            JointLimits::new(-170.0, -10.0),
            JointLimits::new(-90.0, 90.0),
        )
        .unwrap();
        let j = arm.ik([0.0, -0.18], None).unwrap();
        assert!(j.theta1 < 0.0 && arm.within_limits(j));
        assert!(!arm.reachable([0.0, 0.18]));

        // A range that ends at −180°: θ1 = π must come back as −π.
        let arm = TwoLink::new(
            0.1,
            0.1,
            JointLimits::new(-180.0, -150.0),
            JointLimits::new(-90.0, 90.0),
        )
        .unwrap();
        let j = arm.ik([-0.2, 0.0], None).unwrap();
        assert!((j.theta1 + PI).abs() < 1e-9, "{j:?}");
        assert!(arm.within_limits(Joints::new(PI, 0.0)));
        assert!(!arm.within_limits(Joints::new(PI - 0.01, 0.0)));
    }

    #[test]
    fn branch_continuity_picks_nearest_to_prev() {
        let arm = paper();
        let p = [0.12, 0.1]; // both branches within the paper limits
        let [up, down] = arm.ik_both(p).unwrap();
        assert!(arm.within_limits(up) && arm.within_limits(down));
        assert_eq!(arm.ik(p, None).unwrap(), up);
        assert_eq!(arm.ik(p, Some(down)).unwrap(), down);
        assert_eq!(arm.ik(p, Some(up)).unwrap(), up);
        let near_down = Joints::new(down.theta1 + 0.05, down.theta2 - 0.05);
        assert_eq!(arm.ik(p, Some(near_down)).unwrap(), down);

        // Follow a path: the branch never flips while both stay valid.
        let start = [0.05, 0.15];
        let [_, down] = arm.ik_both(start).unwrap();
        let mut prev = arm.ik(start, Some(down)).unwrap();
        assert_eq!(prev.branch(), Branch::ElbowDown);
        for i in 0..=50 {
            let t = i as f64 / 50.0;
            let p = [0.05 + 0.07 * t, 0.15 - 0.03 * t];
            let j = arm.ik(p, Some(prev)).unwrap();
            assert_eq!(j.branch(), Branch::ElbowDown, "{p:?}");
            assert!(j.distance(prev) < 0.2);
            prev = j;
        }
    }

    #[test]
    fn only_valid_branch_is_chosen() {
        let arm = paper();
        // Near the θ1 = 0 edge below the x axis only ElbowUp keeps θ1 ≥ 0.
        let p = [0.15, -0.02];
        let j = arm.ik(p, Some(Joints::new(0.0, 1.0))).unwrap();
        assert_eq!(j.branch(), Branch::ElbowUp);
        assert!(j.theta1 >= 0.0);
    }

    proptest! {
        #[test]
        fn prop_round_trip(
            l1 in 0.02f64..0.5,
            l2 in 0.02f64..0.5,
            t1 in -PI..PI,
            t2 in -PI..PI,
        ) {
            let arm = free(l1, l2);
            let p = arm.fk(Joints::new(t1, t2));
            prop_assume!(p[0].hypot(p[1]) > 1e-6);
            let both = arm.ik_both(p).unwrap();
            for j in both {
                prop_assert!(dist(arm.fk(j), p) <= 1e-9);
            }
            let j = arm.ik(p, Some(Joints::new(t1, t2))).unwrap();
            prop_assert!(dist(arm.fk(j), p) <= 1e-9);
        }

        #[test]
        fn prop_ik_never_panics(x in -1.0f64..1.0, y in -1.0f64..1.0) {
            let arm = paper();
            if let Ok(j) = arm.ik([x, y], None) {
                prop_assert!(arm.within_limits(j));
                prop_assert!(dist(arm.fk(j), [x, y]) <= 1e-9);
            }
        }
    }
}
