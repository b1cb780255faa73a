//! The reachable set of a two-link arm ([`Workspace`]): its exact outline,
//! holes, area and containment.
//!
//! The workspace is the image of the joint-limit rectangle
//! `[θ1min, θ1max] × [θ2min, θ2max]` under forward kinematics. Its boundary
//! can only consist of images of the rectangle's four edges and of the
//! singular curve θ2 = 0 (where the Jacobian loses rank), and every one of
//! those is a circular arc: θ1 fixed traces a circle of radius l2 about the
//! elbow, θ2 fixed a circle about the shoulder. [`Workspace::new`] therefore
//! works with exact arcs: it intersects the candidate arcs, splits them at
//! the crossings, keeps the pieces that have reachable points on exactly one
//! side (tested with the inverse kinematics just off each piece's midpoint)
//! and chains those, oriented with the workspace on their left, into closed
//! loops. The counter-clockwise loop is the outer boundary, clockwise loops
//! are holes; the area follows exactly from Green's theorem on the arcs.
//!
//! [`Workspace::polygon`] is the outer loop sampled every 0.25° of arc, a
//! simple polygon within 0.5 µm of the exact boundary for a 0.2 m arm. It
//! errs towards the unreachable side of every arc, so that two arcs touching
//! at a cusp (e.g. an elbow limit of exactly 0° meeting the stretched-arm
//! circle) cannot make it self-intersect. Where several boundary pieces meet
//! in one point the loop turns furthest clockwise, so touching lobes stay in
//! one outer loop and a pocket touching the boundary becomes a hole.
//!
//! When the reachable set is not simply connected — e.g. a shoulder range of
//! nearly 360° makes an annulus, or the two elbow branches close around an
//! unreachable pocket — the polygon is only the *outer* boundary and the
//! pockets are in [`Workspace::holes`]; [`Workspace::area_m2`] excludes them
//! and [`Workspace::contains`] is always exact. Two more documented gaps:
//! with `l1 == l2` the folded arm reaches the shoulder axis, but the shoulder
//! angle is undefined there, so the single point (0, 0) counts as unreachable
//! (see [`crate::arm::kinematics::KinematicsError::Singular`]); and for the
//! outline only, elbow limits within 0.1° of 0° or ±180° are moved onto
//! those angles (the difference is a sliver thinner than 0.1 µm).
//!
//! The largest inscribed rectangle of an aspect ratio is in [`super::rect`].

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use crate::arm::kinematics::{JointLimits, TwoLink};
use crate::stages::workspace::{Rect, WorkspaceError};

// Tolerances relative to the reach l1 + l2, in a deliberate hierarchy:
// circle identity (rounding noise only) < IK tolerance (1e-9, see
// kinematics) < side-test offset < shortest piece < chaining. A side test
// is then never fooled by the IK tolerance or by a snapped circle, and the
// pieces too short to side-test are bridged by the chaining.
pub(super) const SNAP: f64 = 1e-10;
pub(super) const SIDE_OFFSET: f64 = 1e-8;
pub(super) const MIN_PIECE: f64 = 1e-7;
pub(super) const CHAIN_TOL: f64 = 1e-6;
/// Elbow limits this close to 0° or ±180° are moved onto them for the
/// outline (only). Near those angles the elbow-limit circle and the circle
/// it touches differ by a sliver whose thickness grows with the square of
/// the distance (under 0.1 µm for the default arm at 0.1°), too thin for the
/// side tests; the inscribed rectangle is still verified with the real arm.
pub(super) const ELBOW_SNAP_DEG: f64 = 0.1;
/// Sampling step of the polygon along an arc.
pub(super) const POLY_STEP_RAD: f64 = 0.25 * PI / 180.0;

/// A circular arc traversed from parameter `t0` to `t1` (clockwise when
/// `t1 < t0`); point(t) = c + rho·(cos t, sin t).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Arc {
    pub(super) c: [f64; 2],
    pub(super) rho: f64,
    pub(super) t0: f64,
    pub(super) t1: f64,
}

impl Arc {
    pub(super) fn point(&self, t: f64) -> [f64; 2] {
        let (s, c) = t.sin_cos();
        [self.c[0] + self.rho * c, self.c[1] + self.rho * s]
    }

    pub(super) fn start(&self) -> [f64; 2] {
        self.point(self.t0)
    }

    pub(super) fn end(&self) -> [f64; 2] {
        self.point(self.t1)
    }

    pub(super) fn lo(&self) -> f64 {
        self.t0.min(self.t1)
    }

    pub(super) fn hi(&self) -> f64 {
        self.t0.max(self.t1)
    }

    /// The parameter in `[lo, hi]` equivalent to angle `t` (mod 2π), if any,
    /// allowing `tol` radians past either end.
    pub(super) fn param_of(&self, t: f64, tol: f64) -> Option<f64> {
        let (lo, hi) = (self.lo(), self.hi());
        let d = (t - lo).rem_euclid(TAU);
        if d <= hi - lo + tol {
            Some(lo + d.min(hi - lo))
        } else if TAU - d <= tol {
            Some(lo)
        } else {
            None
        }
    }

    pub(super) fn length(&self) -> f64 {
        self.rho * (self.t1 - self.t0).abs()
    }

    /// Unit tangent at parameter `t` in the direction of travel.
    pub(super) fn direction(&self, t: f64) -> [f64; 2] {
        let (s, c) = t.sin_cos();
        let sign = if self.t1 >= self.t0 { 1.0 } else { -1.0 };
        [-sign * s, sign * c]
    }

    /// Whether `other` is the same oriented piece, up to whole turns of the
    /// parameter (overlapping candidate arcs can be parametrised 2π apart).
    pub(super) fn same_as(&self, other: &Arc, tol: f64) -> bool {
        let turn = (other.t0 - self.t0) / TAU;
        self.c == other.c
            && self.rho == other.rho
            && (turn - turn.round()).abs() * TAU * self.rho <= tol
            && ((other.t1 - other.t0) - (self.t1 - self.t0)).abs() * self.rho <= tol
    }

    /// ½∮(x dy − y dx) along the arc in its direction of travel.
    pub(super) fn green(&self) -> f64 {
        let (t0, t1) = (self.t0, self.t1);
        let [cx, cy] = self.c;
        0.5 * (self.rho * self.rho * (t1 - t0)
            + self.rho * (cx * (t1.sin() - t0.sin()) - cy * (t1.cos() - t0.cos())))
    }
}

pub(super) fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

pub(super) fn cross(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

/// The reachable set of a [`TwoLink`] arm (see the module docs).
#[derive(Debug, Clone)]
pub struct Workspace {
    pub(super) arm: TwoLink,
    pub(super) outline: Vec<[f64; 2]>,
    pub(super) holes: Vec<Vec<[f64; 2]>>,
    /// Oriented boundary pieces of all loops (workspace on the left).
    pub(super) boundary: Vec<Arc>,
    pub(super) bbox: Rect,
    pub(super) area: f64,
}

impl Workspace {
    pub fn new(arm: &TwoLink) -> Result<Self, WorkspaceError> {
        // The fields of TwoLink are public, so re-validate rather than trust.
        let arm = TwoLink::new(arm.l1, arm.l2, arm.shoulder, arm.elbow)?;
        let reach = arm.reach_max();
        let snap = |e: f64| {
            [-180.0, 0.0, 180.0]
                .into_iter()
                .find(|t| (e - t).abs() < ELBOW_SNAP_DEG)
                .unwrap_or(e)
        };
        let elbow = JointLimits::new(snap(arm.elbow.min_deg), snap(arm.elbow.max_deg));
        let outline_arm = TwoLink::new(arm.l1, arm.l2, arm.shoulder, elbow).map_err(|_| {
            WorkspaceError::Outline {
                detail: "the elbow range is too narrow to enclose an area",
            }
        })?;
        let pieces = boundary_pieces(&outline_arm);
        let loops = chain(&pieces, CHAIN_TOL * reach);
        if loops.is_empty() {
            return Err(WorkspaceError::Outline {
                detail: "no closed boundary loop",
            });
        }
        let areas: Vec<f64> = loops.iter().map(|l| loop_area(l)).collect();
        let outer = (0..loops.len())
            .filter(|&i| areas[i] > 0.0)
            .max_by(|&a, &b| areas[a].total_cmp(&areas[b]))
            .ok_or(WorkspaceError::Outline {
                detail: "no counter-clockwise outer loop",
            })?;
        let area: f64 = areas.iter().sum();
        if area.is_nan() || area <= 0.0 {
            return Err(WorkspaceError::Outline {
                detail: "non-positive area",
            });
        }
        let outline = sample_loop(&loops[outer]);
        let holes = (0..loops.len())
            .filter(|&i| areas[i] < 0.0)
            .map(|i| sample_loop(&loops[i]))
            .collect();
        let boundary: Vec<Arc> = loops.into_iter().flatten().collect();
        let bbox = arcs_bbox(&boundary);
        Ok(Workspace {
            arm,
            outline,
            holes,
            boundary,
            bbox,
            area,
        })
    }

    /// The arm this workspace belongs to.
    pub fn arm(&self) -> &TwoLink {
        &self.arm
    }

    /// The outer boundary as a simple counter-clockwise polygon (for plots).
    pub fn polygon(&self) -> &[[f64; 2]] {
        &self.outline
    }

    /// Unreachable pockets inside [`polygon`](Self::polygon), each a
    /// clockwise polygon; empty when the workspace is simply connected.
    pub fn holes(&self) -> &[Vec<[f64; 2]>] {
        &self.holes
    }

    /// Exact axis-aligned bounding box of the workspace.
    pub fn bounding_box(&self) -> Rect {
        self.bbox
    }

    /// Exact area (m²), holes excluded.
    pub fn area_m2(&self) -> f64 {
        self.area
    }

    /// Whether `p` is reachable within the joint limits (exact, via IK).
    pub fn contains(&self, p: [f64; 2]) -> bool {
        self.arm.reachable(p)
    }
}

/// The candidate arcs of the boundary (see the module docs), unoriented
/// (`t0 < t1`), with the parameters where they must be split.
pub(super) fn candidate_arcs(arm: &TwoLink) -> Vec<(Arc, Vec<f64>)> {
    let (s0, s1) = arm.shoulder.rad();
    let (e0, e1) = arm.elbow.rad();
    let reach = arm.reach_max();
    let stretch_inside = e0 < 0.0 && 0.0 < e1;
    let mut arcs = Vec::with_capacity(5);
    // θ1 fixed at a shoulder limit: circle of radius l2 about the elbow,
    // parameter θ1 + θ2. Split where it crosses θ2 = 0, where the piece
    // switches between elbow branches and touches the outer circle.
    for s in [s0, s1] {
        let arc = Arc {
            c: arm.elbow_position(s),
            rho: arm.l2,
            t0: s + e0,
            t1: s + e1,
        };
        let splits = if stretch_inside { vec![s] } else { vec![] };
        arcs.push((arc, splits));
    }
    // θ2 fixed at an elbow limit: circle about the shoulder of radius r(θ2),
    // parameter θ1 + β(θ2).
    for e in [e0, e1] {
        let (se, ce) = e.sin_cos();
        let (u, v) = (arm.l1 + arm.l2 * ce, arm.l2 * se);
        let rho = u.hypot(v);
        if rho > SNAP * reach {
            let beta = v.atan2(u);
            let arc = Arc {
                c: [0.0, 0.0],
                rho,
                t0: s0 + beta,
                t1: s1 + beta,
            };
            arcs.push((arc, vec![]));
        }
    }
    // The stretched arm, θ2 = 0.
    if stretch_inside {
        let arc = Arc {
            c: [0.0, 0.0],
            rho: reach,
            t0: s0,
            t1: s1,
        };
        arcs.push((arc, vec![]));
    }
    arcs
}

/// Intersections of two circles (tangency within `tol` counts as one point).
pub(super) fn circle_intersections(a: &Arc, b: &Arc, tol: f64) -> Vec<[f64; 2]> {
    let d = dist(a.c, b.c);
    if d < tol || d > a.rho + b.rho + tol || d < (a.rho - b.rho).abs() - tol {
        return Vec::new();
    }
    let u = [(b.c[0] - a.c[0]) / d, (b.c[1] - a.c[1]) / d];
    let along = (d * d + a.rho * a.rho - b.rho * b.rho) / (2.0 * d);
    let h2 = a.rho * a.rho - along * along;
    let base = [a.c[0] + along * u[0], a.c[1] + along * u[1]];
    if h2 <= 0.0 {
        return vec![base];
    }
    let h = h2.sqrt();
    vec![
        [base[0] - h * u[1], base[1] + h * u[0]],
        [base[0] + h * u[1], base[1] - h * u[0]],
    ]
}

/// Splits the candidate arcs at their mutual crossings and keeps the pieces
/// with reachable points on exactly one side, oriented with the reachable
/// side on the left.
pub(super) fn boundary_pieces(arm: &TwoLink) -> Vec<Arc> {
    let reach = arm.reach_max();
    let snap = SNAP * reach;
    let mut arcs = candidate_arcs(arm);
    // Snap nearly identical circles together so that overlapping arcs on
    // one circle are handled as such (e.g. symmetric elbow limits put both
    // elbow-limit arcs on the same circle).
    for i in 0..arcs.len() {
        for j in i + 1..arcs.len() {
            let (a, b) = (arcs[i].0, arcs[j].0);
            if dist(a.c, b.c) <= snap && (a.rho - b.rho).abs() <= snap {
                arcs[j].0.c = a.c;
                arcs[j].0.rho = a.rho;
            }
        }
    }
    let n = arcs.len();
    for i in 0..n {
        for j in i + 1..n {
            let (a, b) = (arcs[i].0, arcs[j].0);
            let (ta, tb) = (snap / a.rho, snap / b.rho);
            let same_circle = a.c == b.c && a.rho == b.rho;
            let points = if same_circle {
                // Overlap: each arc is split where the other one ends.
                vec![a.start(), a.end(), b.start(), b.end()]
            } else {
                circle_intersections(&a, &b, snap)
            };
            for p in points {
                let pa = a.param_of((p[1] - a.c[1]).atan2(p[0] - a.c[0]), ta);
                let pb = b.param_of((p[1] - b.c[1]).atan2(p[0] - b.c[0]), tb);
                if let (Some(pa), Some(pb)) = (pa, pb) {
                    arcs[i].1.push(pa);
                    arcs[j].1.push(pb);
                }
            }
        }
    }

    let delta = SIDE_OFFSET * reach;
    let mut pieces: Vec<Arc> = Vec::new();
    for (arc, mut splits) in arcs {
        splits.push(arc.t0);
        splits.push(arc.t1);
        splits.retain(|t| (arc.t0..=arc.t1).contains(t));
        splits.sort_by(f64::total_cmp);
        for w in splits.windows(2) {
            let (t0, t1) = (w[0], w[1]);
            if arc.rho * (t1 - t0) < MIN_PIECE * reach {
                continue;
            }
            let tm = 0.5 * (t0 + t1);
            let (s, c) = tm.sin_cos();
            let m = arc.point(tm);
            let inner = arm.reachable([m[0] - delta * c, m[1] - delta * s]);
            let outer = arm.reachable([m[0] + delta * c, m[1] + delta * s]);
            let piece = match (inner, outer) {
                // Counter-clockwise travel has the centre on its left.
                (true, false) => Arc { t0, t1, ..arc },
                (false, true) => Arc {
                    t0: t1,
                    t1: t0,
                    ..arc
                },
                _ => continue,
            };
            if !pieces.iter().any(|q| q.same_as(&piece, snap)) {
                pieces.push(piece);
            }
        }
    }
    pieces
}

/// Chains oriented pieces into closed loops by matching end to start.
///
/// Where several pieces start at the current end (a pinch point: a hole
/// touching the outer boundary, or two lobes touching), the one turning
/// furthest clockwise is taken. That keeps the region's sectors at the pinch
/// in one loop, so the outer loop covers every lobe and holes come out as
/// separate loops; loops may touch at such a point but never cross. Pieces
/// that close no loop are dropped.
pub(super) fn chain(pieces: &[Arc], tol: f64) -> Vec<Vec<Arc>> {
    let turn =
        |din: [f64; 2], dout: [f64; 2]| cross(din, dout).atan2(din[0] * dout[0] + din[1] * dout[1]);
    let mut used = vec![false; pieces.len()];
    let mut loops = Vec::new();
    for seed in 0..pieces.len() {
        if used[seed] {
            continue;
        }
        used[seed] = true;
        let first = pieces[seed];
        let mut lp = vec![first];
        let mut length = first.length();
        let closed = loop {
            let last = lp[lp.len() - 1];
            let cur = last.end();
            let din = last.direction(last.t1);
            // A loop shorter than a few tolerances is a piece meeting itself
            // by rounding, not a closed boundary.
            let can_close = length > 4.0 * tol && dist(cur, first.start()) <= tol;
            let next = (0..pieces.len())
                .filter(|&k| !used[k] && dist(pieces[k].start(), cur) <= tol)
                .map(|k| (k, turn(din, pieces[k].direction(pieces[k].t0))))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            let close_turn = turn(din, first.direction(first.t0));
            match next {
                Some((_, t)) if can_close && close_turn <= t => break true,
                Some((k, _)) => {
                    used[k] = true;
                    lp.push(pieces[k]);
                    length += pieces[k].length();
                }
                None => break can_close,
            }
        };
        if closed {
            loops.push(lp);
        }
    }
    loops
}

/// Signed area of a loop of arcs (positive counter-clockwise), including the
/// tiny chords that bridge chaining gaps.
pub(super) fn loop_area(lp: &[Arc]) -> f64 {
    let arcs: f64 = lp.iter().map(Arc::green).sum();
    let gaps: f64 = (0..lp.len())
        .map(|k| 0.5 * cross(lp[k].end(), lp[(k + 1) % lp.len()].start()))
        .sum();
    arcs + gaps
}

/// The loop as a polygon that stays on the unreachable side of every arc:
/// chords where the workspace is outside the circle, tangent segments where
/// it is inside. Two boundary arcs that touch tangentially (a cusp, e.g.
/// where an elbow limit of exactly 0° meets the stretched-arm circle) then
/// get polygon edges on opposite sides of the sliver between them, so the
/// polygon stays simple; it lies at most the sag of one step (under 0.5 µm
/// for a 0.2 m arm) outside the exact boundary.
pub(super) fn sample_loop(lp: &[Arc]) -> Vec<[f64; 2]> {
    let mut pts = Vec::new();
    for a in lp {
        let sweep = a.t1 - a.t0;
        let n = ((sweep.abs() / POLY_STEP_RAD).ceil() as usize).max(1);
        let step = sweep / n as f64;
        if a.t1 > a.t0 {
            // Counter-clockwise: the workspace is on the centre side, so use
            // the tangent polygon: start point, then the crossings of the
            // tangents at consecutive samples.
            let scaled = Arc {
                rho: a.rho / (0.5 * step).cos(),
                ..*a
            };
            pts.push(a.start());
            pts.extend((0..n).map(|k| scaled.point(a.t0 + (k as f64 + 0.5) * step)));
        } else {
            pts.extend((0..n).map(|k| a.point(a.t0 + k as f64 * step)));
        }
    }
    pts
}

pub(super) fn arcs_bbox(arcs: &[Arc]) -> Rect {
    let mut r = Rect {
        x0: f64::INFINITY,
        y0: f64::INFINITY,
        x1: f64::NEG_INFINITY,
        y1: f64::NEG_INFINITY,
    };
    let mut add = |p: [f64; 2]| {
        r.x0 = r.x0.min(p[0]);
        r.y0 = r.y0.min(p[1]);
        r.x1 = r.x1.max(p[0]);
        r.y1 = r.y1.max(p[1]);
    };
    for a in arcs {
        add(a.start());
        add(a.end());
        // Axis extremes at parameters kπ/2 inside the arc.
        let k0 = (a.lo() / FRAC_PI_2).ceil() as i64;
        let k1 = (a.hi() / FRAC_PI_2).floor() as i64;
        for k in k0..=k1 {
            add(a.point(k as f64 * FRAC_PI_2));
        }
    }
    r
}
