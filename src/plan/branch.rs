//! One elbow branch for a whole movement (batch stage 6).
//!
//! A target inside the workspace can usually be reached two ways, elbow up
//! or elbow down ([`Branch`]). Choosing per frame — even "the branch nearest
//! the previous frame" — can flip the elbow in the middle of a movement: when
//! the branch in use leaves the joint limits for one frame and comes back,
//! the arm swings its elbow through a wide arc in 1/30 s and back again.
//!
//! [`choose`] looks at the whole path at once. It is a shortest path
//! (Viterbi) over the frames: the states of a frame are its in-limit IK
//! solutions (one or two), and the cost of a path is, compared
//! lexicographically,
//!
//! 1. the number of branch changes, then
//! 2. the total joint-space distance travelled ([`Joints::distance`]).
//!
//! So the plan changes branch only where the path forces it — at a point
//! reachable on one branch only that lies between points reachable on the
//! other branch only — exactly as often as it must (the fewest changes any
//! choice of solutions has; tested against brute force), and where it must,
//! at the frames where the jump is smallest. Among the plans with that many
//! changes it takes the shortest joint path, so a movement that both
//! branches can follow all the way stays on the one that moves the joints
//! least. It runs in O(frames) time and memory.

use thiserror::Error;

use crate::arm::kinematics::{Branch, Joints, KinematicsError, TwoLink};

/// A frame the arm cannot reach at all.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
#[error("point {index}: {source}")]
pub struct BranchError {
    /// Index of the point in the path.
    pub index: usize,
    #[source]
    pub source: KinematicsError,
}

/// The joints chosen for every point of a path.
#[derive(Debug, Clone, PartialEq)]
pub struct BranchPlan {
    pub joints: Vec<Joints>,
    pub branches: Vec<Branch>,
    /// How many times consecutive points are on different branches.
    pub changes: usize,
}

/// The cost of a path so far: (branch changes, joint distance), ordered
/// lexicographically.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Cost {
    changes: usize,
    distance: f64,
}

impl Cost {
    fn better_than(self, other: Cost) -> bool {
        self.changes < other.changes
            || (self.changes == other.changes && self.distance < other.distance)
    }
}

const BRANCHES: [Branch; 2] = [Branch::ElbowUp, Branch::ElbowDown];

/// Chooses the joints of every point of `path` (arm frame, metres) within
/// the limits of `kin`: the fewest branch changes, then the shortest path in
/// joint space (see the module documentation). On an exact tie the paper's
/// [`Branch::ElbowUp`] wins. An unreachable point is an error naming it.
pub fn choose(kin: &TwoLink, path: &[[f64; 2]]) -> Result<BranchPlan, BranchError> {
    let mut states: Vec<[Option<Joints>; 2]> = Vec::with_capacity(path.len());
    for (index, &p) in path.iter().enumerate() {
        states.push(
            kin.solutions(p)
                .map_err(|source| BranchError { index, source })?,
        );
    }
    // `solutions` gives every point a candidate, so `choose_among` cannot
    // fail here; its error is mapped for completeness, not expected.
    choose_among(&states).map_err(|index| BranchError {
        index,
        source: KinematicsError::NonFiniteTarget {
            x_m: path[index][0],
            y_m: path[index][1],
        },
    })
}

/// The same choice over given candidate solutions per point,
/// `[ElbowUp, ElbowDown]`. A point without any candidate is an error
/// carrying its index.
fn choose_among(states: &[[Option<Joints>; 2]]) -> Result<BranchPlan, usize> {
    if let Some(i) = states.iter().position(|s| s[0].is_none() && s[1].is_none()) {
        return Err(i);
    }
    let n = states.len();
    if n == 0 {
        return Ok(BranchPlan {
            joints: Vec::new(),
            branches: Vec::new(),
            changes: 0,
        });
    }
    // cost[b]: the best cost of a path over points 0..=i ending on branch b
    // at point i; from[i][b]: the branch at point i − 1 on that path.
    let none = None::<Cost>;
    let mut cost: [Option<Cost>; 2] = [none; 2];
    for b in 0..2 {
        if states[0][b].is_some() {
            cost[b] = Some(Cost {
                changes: 0,
                distance: 0.0,
            });
        }
    }
    let mut from: Vec<[usize; 2]> = vec![[0, 0]; n];
    for i in 1..n {
        let mut next: [Option<Cost>; 2] = [none; 2];
        for b in 0..2 {
            let Some(here) = states[i][b] else { continue };
            for a in 0..2 {
                let (Some(c), Some(prev)) = (cost[a], states[i - 1][a]) else {
                    continue;
                };
                let cand = Cost {
                    changes: c.changes + usize::from(a != b),
                    distance: c.distance + here.distance(prev),
                };
                // Candidates are tried ElbowUp first, so on a tie it stays.
                if next[b].is_none_or(|best| cand.better_than(best)) {
                    next[b] = Some(cand);
                    from[i][b] = a;
                }
            }
        }
        cost = next;
    }
    // Every point has a solution and every pair of solutions is connected,
    // so some branch ends with a cost.
    let mut end = match (cost[0], cost[1]) {
        (Some(u), Some(d)) => usize::from(d.better_than(u)),
        (Some(_), None) => 0,
        (None, _) => 1,
    };
    let mut joints = vec![Joints::default(); n];
    let mut branches = vec![Branch::ElbowUp; n];
    let mut changes = 0;
    for i in (0..n).rev() {
        // The state exists: it was reached by the recursion above.
        joints[i] = states[i][end].unwrap_or_default();
        branches[i] = BRANCHES[end];
        if i > 0 {
            let a = from[i][end];
            changes += usize::from(a != end);
            end = a;
        }
    }
    Ok(BranchPlan {
        joints,
        branches,
        changes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::kinematics::JointLimits;
    use proptest::prelude::*;

    fn paper() -> TwoLink {
        TwoLink::with_paper_limits(0.10, 0.10).unwrap()
    }

    /// The fewest branch changes of any choice of solutions, by trying all.
    fn brute_force_min_changes(states: &[[Option<Joints>; 2]]) -> usize {
        let n = states.len();
        (0..1usize << n)
            .filter(|mask| (0..n).all(|i| states[i][(mask >> i) & 1].is_some()))
            .map(|mask| {
                (1..n)
                    .filter(|&i| (mask >> i) & 1 != (mask >> (i - 1)) & 1)
                    .count()
            })
            .min()
            .unwrap_or(0)
    }

    #[test]
    fn a_path_both_branches_reach_never_changes_branch() {
        let arm = paper();
        // A sweep across the middle of the workspace.
        let path: Vec<[f64; 2]> = (0..=60)
            .map(|i| {
                let t = i as f64 / 60.0;
                [0.14 - 0.08 * t, 0.06 + 0.08 * t]
            })
            .collect();
        let plan = choose(&arm, &path).unwrap();
        assert_eq!(plan.changes, 0);
        assert!(plan.branches.iter().all(|b| *b == plan.branches[0]));
        for (j, p) in plan.joints.iter().zip(&path) {
            let f = arm.fk(*j);
            assert!((f[0] - p[0]).hypot(f[1] - p[1]) < 1e-9);
            assert!(arm.within_limits(*j));
        }
    }

    #[test]
    fn a_dip_outside_the_current_branch_does_not_flip_the_elbow() {
        // The frame-by-frame rule ("nearest the previous frame") flips: it
        // starts on ElbowUp, meets a point only ElbowDown reaches, and then
        // stays down. The whole-path choice takes ElbowDown from the start.
        let arm = paper();
        let mut path: Vec<[f64; 2]> = (0..20).map(|i| [0.12, 0.10 + 0.001 * i as f64]).collect();
        let only_down = [-0.02, 0.15];
        let sol = arm.solutions(only_down).unwrap();
        assert!(sol[0].is_none() && sol[1].is_some(), "{sol:?}");
        path.push(only_down);
        let plan = choose(&arm, &path).unwrap();
        assert_eq!(plan.changes, 0);
        assert!(plan.branches.iter().all(|b| *b == Branch::ElbowDown));

        let mut prev = None;
        let mut greedy_changes = 0;
        let mut last = None;
        for &p in &path {
            let j = arm.ik(p, prev).unwrap();
            if last.is_some_and(|b| b != j.branch()) {
                greedy_changes += 1;
            }
            last = Some(j.branch());
            prev = Some(j);
        }
        assert_eq!(greedy_changes, 1);
    }

    #[test]
    fn a_forced_change_happens_once_where_the_jump_is_smallest() {
        // Points only ElbowUp reaches, then points only ElbowDown reaches:
        // one change, which no plan avoids.
        let s = [
            [Some(Joints::new(0.5, -0.3)), None],
            [Some(Joints::new(0.6, -0.2)), Some(Joints::new(0.2, 0.2))],
            [Some(Joints::new(0.7, -0.05)), Some(Joints::new(0.2, 0.4))],
            [Some(Joints::new(0.8, -0.2)), Some(Joints::new(0.6, 0.2))],
            [None, Some(Joints::new(0.6, 0.3))],
        ];
        let plan = choose_among(&s).unwrap();
        assert_eq!(plan.changes, 1);
        use Branch::*;
        assert_eq!(
            plan.branches,
            vec![ElbowUp, ElbowUp, ElbowUp, ElbowDown, ElbowDown]
        );
    }

    #[test]
    fn unreachable_points_are_errors_naming_the_point() {
        let arm = paper();
        let e = choose(&arm, &[[0.12, 0.1], [0.5, 0.0]]).unwrap_err();
        assert_eq!(e.index, 1);
        assert!(matches!(e.source, KinematicsError::Unreachable { .. }));
        assert!(e.to_string().starts_with("point 1: "), "{e}");
        assert_eq!(choose(&arm, &[]).unwrap().changes, 0);
    }

    #[test]
    fn free_limits_keep_one_branch_round_a_circle() {
        let arm = TwoLink::new(
            0.1,
            0.1,
            JointLimits::new(-180.0, 180.0),
            JointLimits::new(-180.0, 180.0),
        )
        .unwrap();
        let path: Vec<[f64; 2]> = (0..30)
            .map(|i| {
                let a = i as f64 * 0.05;
                [0.15 * a.cos(), 0.15 * a.sin()]
            })
            .collect();
        let plan = choose(&arm, &path).unwrap();
        assert_eq!(plan.changes, 0);
        // A circle about the shoulder: both branches move only θ1, equally
        // (up to rounding); either will do, but only one.
        assert!(plan.branches.iter().all(|b| *b == plan.branches[0]));
    }

    fn candidate() -> impl Strategy<Value = [Option<Joints>; 2]> {
        (
            0u8..3,
            -3.0f64..3.0,
            -3.0f64..3.0,
            -3.0f64..3.0,
            -3.0f64..3.0,
        )
            .prop_map(|(which, a, b, c, d)| match which {
                0 => [Some(Joints::new(a, b)), None],
                1 => [None, Some(Joints::new(c, d))],
                _ => [Some(Joints::new(a, b)), Some(Joints::new(c, d))],
            })
    }

    proptest! {
        /// Never more branch changes than the path forces.
        #[test]
        fn prop_changes_are_the_fewest_possible(states in prop::collection::vec(candidate(), 1..12)) {
            let plan = choose_among(&states).unwrap();
            prop_assert_eq!(plan.changes, brute_force_min_changes(&states));
            // The reported count is the plan's own, and every point is on
            // one of its candidates.
            let counted = plan.branches.windows(2).filter(|w| w[0] != w[1]).count();
            prop_assert_eq!(counted, plan.changes);
            for (i, (b, j)) in plan.branches.iter().zip(&plan.joints).enumerate() {
                let k = usize::from(*b == Branch::ElbowDown);
                prop_assert_eq!(states[i][k], Some(*j));
            }
        }

        /// On the paper's arm, any path through the workspace: every chosen
        /// pose reaches its point within the limits.
        #[test]
        fn prop_real_targets_are_reached(
            pts in prop::collection::vec((0.02f64..0.2, 0.0f64..0.2), 1..40)
        ) {
            let arm = paper();
            let path: Vec<[f64; 2]> = pts.into_iter().map(|(x, y)| [x, y]).filter(|p| arm.reachable(*p)).collect();
            let plan = choose(&arm, &path).unwrap();
            for (j, p) in plan.joints.iter().zip(&path) {
                let f = arm.fk(*j);
                prop_assert!((f[0] - p[0]).hypot(f[1] - p[1]) < 1e-9);
                prop_assert!(arm.within_limits(*j));
            }
        }
    }
}
