//! The arm's workspace and the scaling of a path into it (paper stage 5).
//!
//! The camera gives no scale reference, so the paper maps the smoothed image
//! path into the arm's reach in two steps: scale it into a *rectangular
//! approximation* of the workspace, then shrink it iteratively until every
//! point is reachable. This module provides both, plus the exact workspace
//! outline for plots (the paper's Figure 6).
//!
//! # The reachable set and its outline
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
//! # Rectangles and scaling
//!
//! [`Workspace::inscribed_rect`] finds the largest axis-aligned rectangle of
//! a given aspect ratio inside the workspace: a raster of reachability (rows
//! cut exactly against the boundary arcs, cells ≈ reach/400, 0.5 mm for the
//! default arm) is scanned for the largest square in cell units, with cells
//! shaped `aspect : 1` so a square of cells is a rectangle of the requested
//! aspect. The best candidates are then grown or shrunk about their centres
//! by bisection against the exact arcs and finally verified with the inverse
//! kinematics on dense boundary and interior samples.
//!
//! [`scale_path`] is the paper's stage 5 for a recorded path, [`frame_map`]
//! the fixed mapping of a whole camera frame used for live mirroring.

pub mod node;

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use thiserror::Error;

use crate::arm::kinematics::{JointLimits, KinematicsError, TwoLink};

/// Rectangles thinner than `1 : MAX_ASPECT` are not searched for (the
/// raster would need far more cells); [`scale_path`] clamps a path's aspect
/// into this range and fits the path into the clamped rectangle.
pub const MAX_ASPECT: f64 = 20.0;

/// An inscribed rectangle smaller than this fraction of the reach square
/// `(l1 + l2)²` makes the workspace "too small": the path would be squeezed
/// into less than a tenth of the arm's reach on each side, where servo
/// resolution and backlash dominate the movement. 1 % is 4 cm² for the
/// default 0.1 m + 0.1 m arm, whose 4:3 rectangle is about 40 cm².
pub const MIN_RECT_FRACTION: f64 = 0.01;

/// Absolute floor of the "too small" test (1 cm²), for arms so small (or
/// lengths in the wrong unit) that even a relatively large rectangle cannot
/// hold a recognisable movement.
pub const MIN_RECT_AREA_M2: f64 = 1e-4;

/// Per-step factor of the iterative shrink in [`scale_path`].
pub const SHRINK_STEP: f64 = 0.98;

/// At most this many shrink steps (0.98¹⁵⁰ ≈ 0.048) before [`scale_path`]
/// gives up.
pub const MAX_SHRINK_STEPS: usize = 150;

// Tolerances relative to the reach l1 + l2, in a deliberate hierarchy:
// circle identity (rounding noise only) < IK tolerance (1e-9, see
// kinematics) < side-test offset < shortest piece < chaining. A side test
// is then never fooled by the IK tolerance or by a snapped circle, and the
// pieces too short to side-test are bridged by the chaining.
const SNAP: f64 = 1e-10;
const SIDE_OFFSET: f64 = 1e-8;
const MIN_PIECE: f64 = 1e-7;
const CHAIN_TOL: f64 = 1e-6;
/// Elbow limits this close to 0° or ±180° are moved onto them for the
/// outline (only). Near those angles the elbow-limit circle and the circle
/// it touches differ by a sliver whose thickness grows with the square of
/// the distance (under 0.1 µm for the default arm at 0.1°), too thin for the
/// side tests; the inscribed rectangle is still verified with the real arm.
const ELBOW_SNAP_DEG: f64 = 0.1;
/// Inward margin of a verified rectangle.
const RECT_MARGIN: f64 = 1e-9;
/// Sampling step of the polygon along an arc.
const POLY_STEP_RAD: f64 = 0.25 * PI / 180.0;
/// Raster cells per reach along the finer axis (at least).
const RASTER_DIV: f64 = 400.0;
/// Largest-square candidates refined exactly (spread over all maxima).
const MAX_CANDIDATES: usize = 16;

/// Axis-aligned rectangle in the arm frame (metres), `x0 ≤ x1`, `y0 ≤ y1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    pub x0: f64,
    pub y0: f64,
    pub x1: f64,
    pub y1: f64,
}

impl Rect {
    pub fn from_center(c: [f64; 2], width: f64, height: f64) -> Self {
        Rect {
            x0: c[0] - 0.5 * width,
            y0: c[1] - 0.5 * height,
            x1: c[0] + 0.5 * width,
            y1: c[1] + 0.5 * height,
        }
    }

    pub fn width(&self) -> f64 {
        self.x1 - self.x0
    }

    pub fn height(&self) -> f64 {
        self.y1 - self.y0
    }

    pub fn center(&self) -> [f64; 2] {
        [0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1)]
    }

    pub fn area(&self) -> f64 {
        self.width() * self.height()
    }

    /// Width / height.
    pub fn aspect(&self) -> f64 {
        self.width() / self.height()
    }

    /// Closed containment.
    pub fn contains(&self, p: [f64; 2]) -> bool {
        (self.x0..=self.x1).contains(&p[0]) && (self.y0..=self.y1).contains(&p[1])
    }

    /// The rectangle scaled by `f` about its centre.
    pub fn scaled(&self, f: f64) -> Rect {
        Rect::from_center(self.center(), self.width() * f, self.height() * f)
    }

    /// The four corners, counter-clockwise from (x0, y0).
    pub fn corners(&self) -> [[f64; 2]; 4] {
        [
            [self.x0, self.y0],
            [self.x1, self.y0],
            [self.x1, self.y1],
            [self.x0, self.y1],
        ]
    }
}

/// Why a workspace could not be built or a path could not be scaled.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum WorkspaceError {
    #[error("invalid arm: {0}")]
    Arm(#[from] KinematicsError),
    #[error("could not trace the workspace outline: {detail}")]
    Outline { detail: &'static str },
    #[error("aspect ratio {aspect} must be finite and within 1/{max}..{max}")]
    InvalidAspect { aspect: f64, max: f64 },
    #[error(
        "workspace too small: the largest {aspect:.3}:1 rectangle in reach has {area_cm2:.2} cm², \
         below the minimum of {min_cm2:.2} cm² (1 % of the reach square, at least 1 cm²)",
        area_cm2 = .area_m2 * 1e4,
        min_cm2 = .min_area_m2 * 1e4
    )]
    TooSmall {
        aspect: f64,
        area_m2: f64,
        min_area_m2: f64,
    },
    #[error("the path has no points")]
    EmptyPath,
    #[error("path point {index} ({x_px}, {y_px}) px is not finite")]
    NonFinitePoint { index: usize, x_px: f64, y_px: f64 },
    #[error(
        "no reachable scaling after {steps} shrink steps (factor {shrink:.4}): \
         point {index} still lands at ({x_m:.4}, {y_m:.4}) m, out of reach"
    )]
    NoReachableScaling {
        steps: usize,
        shrink: f64,
        index: usize,
        x_m: f64,
        y_m: f64,
    },
    #[error("frame size {width}×{height} px must be non-zero")]
    InvalidFrame { width: u32, height: u32 },
}

/// A circular arc traversed from parameter `t0` to `t1` (clockwise when
/// `t1 < t0`); point(t) = c + rho·(cos t, sin t).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Arc {
    c: [f64; 2],
    rho: f64,
    t0: f64,
    t1: f64,
}

impl Arc {
    fn point(&self, t: f64) -> [f64; 2] {
        let (s, c) = t.sin_cos();
        [self.c[0] + self.rho * c, self.c[1] + self.rho * s]
    }

    fn start(&self) -> [f64; 2] {
        self.point(self.t0)
    }

    fn end(&self) -> [f64; 2] {
        self.point(self.t1)
    }

    fn lo(&self) -> f64 {
        self.t0.min(self.t1)
    }

    fn hi(&self) -> f64 {
        self.t0.max(self.t1)
    }

    /// The parameter in `[lo, hi]` equivalent to angle `t` (mod 2π), if any,
    /// allowing `tol` radians past either end.
    fn param_of(&self, t: f64, tol: f64) -> Option<f64> {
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

    fn length(&self) -> f64 {
        self.rho * (self.t1 - self.t0).abs()
    }

    /// Unit tangent at parameter `t` in the direction of travel.
    fn direction(&self, t: f64) -> [f64; 2] {
        let (s, c) = t.sin_cos();
        let sign = if self.t1 >= self.t0 { 1.0 } else { -1.0 };
        [-sign * s, sign * c]
    }

    /// Whether `other` is the same oriented piece, up to whole turns of the
    /// parameter (overlapping candidate arcs can be parametrised 2π apart).
    fn same_as(&self, other: &Arc, tol: f64) -> bool {
        let turn = (other.t0 - self.t0) / TAU;
        self.c == other.c
            && self.rho == other.rho
            && (turn - turn.round()).abs() * TAU * self.rho <= tol
            && ((other.t1 - other.t0) - (self.t1 - self.t0)).abs() * self.rho <= tol
    }

    /// ½∮(x dy − y dx) along the arc in its direction of travel.
    fn green(&self) -> f64 {
        let (t0, t1) = (self.t0, self.t1);
        let [cx, cy] = self.c;
        0.5 * (self.rho * self.rho * (t1 - t0)
            + self.rho * (cx * (t1.sin() - t0.sin()) - cy * (t1.cos() - t0.cos())))
    }
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

fn cross(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

/// The reachable set of a [`TwoLink`] arm (see the module docs).
#[derive(Debug, Clone)]
pub struct Workspace {
    arm: TwoLink,
    outline: Vec<[f64; 2]>,
    holes: Vec<Vec<[f64; 2]>>,
    /// Oriented boundary pieces of all loops (workspace on the left).
    boundary: Vec<Arc>,
    bbox: Rect,
    area: f64,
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

    /// The largest axis-aligned rectangle of aspect `aspect` (width/height)
    /// all of whose points are reachable (see the module docs for the
    /// method). Errors: an aspect outside `1/MAX_ASPECT..MAX_ASPECT`, or a
    /// rectangle below [`MIN_RECT_FRACTION`] of the reach square or below
    /// [`MIN_RECT_AREA_M2`].
    pub fn inscribed_rect(&self, aspect: f64) -> Result<Rect, WorkspaceError> {
        if !(aspect.is_finite() && (1.0 / MAX_ASPECT..=MAX_ASPECT).contains(&aspect)) {
            return Err(WorkspaceError::InvalidAspect {
                aspect,
                max: MAX_ASPECT,
            });
        }
        let reach = self.arm.reach_max();
        let min_area_m2 = (MIN_RECT_FRACTION * reach * reach).max(MIN_RECT_AREA_M2);
        let too_small = |area_m2| WorkspaceError::TooSmall {
            aspect,
            area_m2,
            min_area_m2,
        };
        let (candidates, cell_h) = self.raster_squares(aspect);
        let mut grown: Vec<Rect> = candidates
            .into_iter()
            .filter_map(|(c, h)| self.grow(c, h, aspect, cell_h))
            .collect();
        grown.sort_by(|a, b| b.area().total_cmp(&a.area()));
        if let Some(first) = grown.first_mut() {
            *first = self.polish(*first, aspect, cell_h);
        }
        // The best that also passes the IK samples.
        match grown.iter().find_map(|r| self.verified(*r)) {
            Some(r) if r.area() >= min_area_m2 => Ok(r),
            Some(r) => Err(too_small(r.area())),
            None => Err(too_small(0.0)),
        }
    }

    /// Largest squares (in cell units) of an `aspect : 1` cell raster:
    /// `(centre, height)` of up to [`MAX_CANDIDATES`] of them, and the cell
    /// height.
    fn raster_squares(&self, aspect: f64) -> (Vec<([f64; 2], f64)>, f64) {
        let reach = self.arm.reach_max();
        // Finer cells for extreme aspects so the coarse axis still has
        // about 50 cells per reach.
        let n_fine = RASTER_DIV.max(50.0 * aspect.max(1.0 / aspect));
        let (dx, dy) = if aspect >= 1.0 {
            let dy = reach / n_fine;
            (aspect * dy, dy)
        } else {
            let dx = reach / n_fine;
            (dx, dx / aspect)
        };
        let b = self.bbox;
        let nx = ((b.width() / dx).ceil() as usize).max(1);
        let ny = ((b.height() / dy).ceil() as usize).max(1);
        let mono = monotone_pieces(&self.boundary);

        // ok_row[i]: the segment [x_i, x_{i+1}] of a grid row lies inside.
        let row_ok = |j: usize, out: &mut Vec<bool>, xs: &mut Vec<f64>| {
            out.clear();
            out.resize(nx, false);
            let y = b.y0 + j as f64 * dy;
            row_crossings(&mono, y, xs);
            if !xs.len().is_multiple_of(2) {
                // A row through a chaining gap: treat it as all outside,
                // which is conservative.
                return;
            }
            for pair in xs.chunks_exact(2) {
                let i0 = ((pair[0] - b.x0) / dx).ceil().max(0.0) as usize;
                let i1 = (((pair[1] - b.x0) / dx).floor().max(0.0) as usize).min(nx);
                for ok in out.iter_mut().take(i1).skip(i0) {
                    *ok = true;
                }
            }
        };

        let mut xs = Vec::new();
        let mut lower = Vec::new();
        let mut upper = Vec::new();
        row_ok(0, &mut lower, &mut xs);
        let mut prev = vec![0u32; nx];
        let mut cur = vec![0u32; nx];
        let mut best_k = 0u32;
        let mut maxima: Vec<(usize, usize)> = Vec::new();
        for j in 0..ny {
            row_ok(j + 1, &mut upper, &mut xs);
            for i in 0..nx {
                cur[i] = if lower[i] && upper[i] {
                    let left = if i > 0 { cur[i - 1] } else { 0 };
                    let diag = if i > 0 { prev[i - 1] } else { 0 };
                    1 + left.min(prev[i]).min(diag)
                } else {
                    0
                };
                if cur[i] > best_k {
                    best_k = cur[i];
                    maxima.clear();
                }
                if cur[i] == best_k && best_k > 0 {
                    maxima.push((i, j));
                }
            }
            std::mem::swap(&mut prev, &mut cur);
            std::mem::swap(&mut lower, &mut upper);
        }
        let k = best_k as f64;
        let stride = maxima.len().div_ceil(MAX_CANDIDATES).max(1);
        let candidates = maxima
            .iter()
            .step_by(stride)
            .map(|&(i, j)| {
                // (i, j) is the top-right cell of a k×k block.
                let cx = b.x0 + (i as f64 + 1.0 - 0.5 * k) * dx;
                let cy = b.y0 + (j as f64 + 1.0 - 0.5 * k) * dy;
                ([cx, cy], k * dy)
            })
            .collect();
        (candidates, dy)
    }

    /// Grows or shrinks a raster candidate about its centre to the largest
    /// height that is exactly clear of the boundary (to 40 bisection steps).
    fn grow(&self, c: [f64; 2], h0: f64, aspect: f64, cell_h: f64) -> Option<Rect> {
        let rect = |h: f64| Rect::from_center(c, aspect * h, h);
        let mut lo = h0;
        let mut steps = 0;
        while !self.rect_clear(&rect(lo)) {
            lo *= 0.98;
            steps += 1;
            if steps > 100 {
                return None;
            }
        }
        let mut hi = h0 + 2.0 * cell_h;
        let mut doublings = 0;
        while self.rect_clear(&rect(hi)) {
            lo = hi;
            hi *= 2.0;
            doublings += 1;
            if doublings > 10 {
                break;
            }
        }
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if self.rect_clear(&rect(mid)) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Some(rect(lo))
    }

    /// Pattern search on the centre: the raster places it only to within a
    /// cell, and the rectangle grown about a slightly wrong centre is
    /// limited by one side while the other has room. The optimum often sits
    /// on a sharp ridge (two sides touching the boundary) that eight
    /// directions cannot follow all the way, so the result can still be a
    /// few tenths of a percent below the true optimum: about half a raster
    /// cell in height.
    fn polish(&self, mut best: Rect, aspect: f64, cell_h: f64) -> Rect {
        let mut step = cell_h.max(0.05 * best.height());
        for _ in 0..16 {
            let c = best.center();
            // Diagonals too: the optimum usually has two sides touching the
            // boundary, so it lies on a ridge the axis moves cannot climb.
            let improved = [-1.0, 0.0, 1.0]
                .iter()
                .flat_map(|&dx| [-1.0, 0.0, 1.0].map(|dy| [dx, dy]))
                .filter(|d| *d != [0.0, 0.0])
                .filter_map(|d: [f64; 2]| {
                    let c = [c[0] + d[0] * step * aspect, c[1] + d[1] * step];
                    self.grow(c, best.height(), aspect, cell_h)
                })
                .filter(|r| r.area() > best.area() * (1.0 + 1e-9))
                .max_by(|a, b| a.area().total_cmp(&b.area()));
            match improved {
                Some(r) => best = r,
                None => step *= 0.5,
            }
        }
        best
    }

    /// Final check with IK samples, shrinking slightly if one fails (it
    /// should not: [`rect_clear`](Self::rect_clear) is exact).
    fn verified(&self, r: Rect) -> Option<Rect> {
        let mut r = r.scaled(1.0 - 1e-7);
        for _ in 0..50 {
            if self.rect_sampled_ok(&r) {
                return Some(r);
            }
            r = r.scaled(0.999);
        }
        None
    }

    /// Exact test: the rectangle (shrunk by a hair, so touching is allowed)
    /// is crossed by no boundary arc and its corners and centre are
    /// reachable. With no boundary inside, one reachable point means all are.
    fn rect_clear(&self, r: &Rect) -> bool {
        let m = RECT_MARGIN * self.arm.reach_max();
        if !(r.width() > 2.0 * m && r.height() > 2.0 * m) {
            return false;
        }
        let s = Rect {
            x0: r.x0 + m,
            y0: r.y0 + m,
            x1: r.x1 - m,
            y1: r.y1 - m,
        };
        s.corners()
            .iter()
            .chain(std::iter::once(&s.center()))
            .all(|&p| self.arm.reachable(p))
            && self.boundary.iter().all(|a| !arc_hits_rect(a, &s))
    }

    /// IK check on dense samples of the boundary and a grid of the interior.
    fn rect_sampled_ok(&self, r: &Rect) -> bool {
        let step = self.arm.reach_max() / 1000.0;
        let corners = r.corners();
        for k in 0..4 {
            let (a, b) = (corners[k], corners[(k + 1) % 4]);
            let n = ((dist(a, b) / step).ceil() as usize).max(8);
            for i in 0..n {
                let t = i as f64 / n as f64;
                let p = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
                if !self.arm.reachable(p) {
                    return false;
                }
            }
        }
        let n = 16;
        (0..n).all(|i| {
            (0..n).all(|j| {
                let p = [
                    r.x0 + (i as f64 + 0.5) / n as f64 * r.width(),
                    r.y0 + (j as f64 + 0.5) / n as f64 * r.height(),
                ];
                self.arm.reachable(p)
            })
        })
    }
}

/// The candidate arcs of the boundary (see the module docs), unoriented
/// (`t0 < t1`), with the parameters where they must be split.
fn candidate_arcs(arm: &TwoLink) -> Vec<(Arc, Vec<f64>)> {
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
fn circle_intersections(a: &Arc, b: &Arc, tol: f64) -> Vec<[f64; 2]> {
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
fn boundary_pieces(arm: &TwoLink) -> Vec<Arc> {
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
fn chain(pieces: &[Arc], tol: f64) -> Vec<Vec<Arc>> {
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
fn loop_area(lp: &[Arc]) -> f64 {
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
fn sample_loop(lp: &[Arc]) -> Vec<[f64; 2]> {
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

fn arcs_bbox(arcs: &[Arc]) -> Rect {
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

/// Boundary pieces split at their y-extremes (parameters π/2 + kπ), so each
/// piece is monotone in y and lies in one half of its circle. Returned as
/// `(arc with t0 < t1, sign of x − cx)`.
fn monotone_pieces(arcs: &[Arc]) -> Vec<(Arc, f64)> {
    let mut out = Vec::new();
    for a in arcs {
        let (lo, hi) = (a.lo(), a.hi());
        let mut cuts = vec![lo];
        let k0 = ((lo - FRAC_PI_2) / PI).floor() as i64 + 1;
        let mut k = k0;
        loop {
            let t = FRAC_PI_2 + k as f64 * PI;
            if t >= hi {
                break;
            }
            if t > lo {
                cuts.push(t);
            }
            k += 1;
        }
        cuts.push(hi);
        for w in cuts.windows(2) {
            let piece = Arc {
                t0: w[0],
                t1: w[1],
                ..*a
            };
            let sign = (0.5 * (w[0] + w[1])).cos().signum();
            out.push((piece, sign));
        }
    }
    out
}

/// Sorted x coordinates where the horizontal line at `y` crosses the
/// boundary. Half-open in y (a piece counts when `ymin ≤ y < ymax`) so a
/// line through a shared vertex or a tangent extreme keeps the parity right.
fn row_crossings(mono: &[(Arc, f64)], y: f64, xs: &mut Vec<f64>) {
    xs.clear();
    for (a, sign) in mono {
        let ya = a.c[1] + a.rho * a.t0.sin();
        let yb = a.c[1] + a.rho * a.t1.sin();
        if ya.min(yb) <= y && y < ya.max(yb) {
            let dy = y - a.c[1];
            let dx = (a.rho * a.rho - dy * dy).max(0.0).sqrt();
            xs.push(a.c[0] + sign * dx);
        }
    }
    xs.sort_by(f64::total_cmp);
}

/// Whether arc `a` has a point inside or on the boundary of rectangle `r`.
fn arc_hits_rect(a: &Arc, r: &Rect) -> bool {
    if r.contains(a.start()) || r.contains(a.end()) {
        return true;
    }
    let on_arc = |p: [f64; 2]| {
        a.param_of((p[1] - a.c[1]).atan2(p[0] - a.c[0]), 0.0)
            .is_some()
    };
    let rr = a.rho * a.rho;
    // Vertical edges.
    for x in [r.x0, r.x1] {
        let dx = x - a.c[0];
        let d = rr - dx * dx;
        if d >= 0.0 {
            let s = d.sqrt();
            for y in [a.c[1] - s, a.c[1] + s] {
                if (r.y0..=r.y1).contains(&y) && on_arc([x, y]) {
                    return true;
                }
            }
        }
    }
    // Horizontal edges.
    for y in [r.y0, r.y1] {
        let dy = y - a.c[1];
        let d = rr - dy * dy;
        if d >= 0.0 {
            let s = d.sqrt();
            for x in [a.c[0] - s, a.c[0] + s] {
                if (r.x0..=r.x1).contains(&x) && on_arc([x, y]) {
                    return true;
                }
            }
        }
    }
    false
}

/// Image → arm mapping: uniform scale, image y (down) flipped to arm y (up),
/// `img_center` mapped to `arm_center`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageToArm {
    pub scale_m_per_px: f64,
    pub img_center: [f64; 2],
    pub arm_center: [f64; 2],
}

impl ImageToArm {
    pub fn apply(&self, p_px: [f64; 2]) -> [f64; 2] {
        let s = self.scale_m_per_px;
        [
            self.arm_center[0] + s * (p_px[0] - self.img_center[0]),
            self.arm_center[1] - s * (p_px[1] - self.img_center[1]),
        ]
    }

    /// Inverse of [`apply`](Self::apply) (for a non-zero scale).
    pub fn invert(&self, p_m: [f64; 2]) -> [f64; 2] {
        let s = self.scale_m_per_px;
        [
            self.img_center[0] + (p_m[0] - self.arm_center[0]) / s,
            self.img_center[1] - (p_m[1] - self.arm_center[1]) / s,
        ]
    }
}

/// The result of [`scale_path`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathScaling {
    /// The final mapping; every path point maps into reach.
    pub map: ImageToArm,
    /// The inscribed rectangle the path's bounding box was fitted into.
    pub rect: Rect,
    /// Shrink steps applied after the fit (0 when the fit was reachable).
    pub iterations: usize,
    /// Total factor of the shrink, `SHRINK_STEP^iterations`.
    pub shrink: f64,
}

/// Paper stage 5: fits the path's bounding box, aspect kept and centred,
/// into the workspace's inscribed rectangle of (about) the same aspect, then
/// shrinks the scale about the rectangle centre by [`SHRINK_STEP`] until
/// every point is reachable by `arm` (at most [`MAX_SHRINK_STEPS`] steps).
///
/// The inscribed rectangle is already fully reachable, so the shrink only
/// acts when `arm` is not the workspace's own arm or at boundary rounding.
/// Degenerate extents count as one pixel (a detection is at least a pixel):
/// a single point lands at the rectangle centre, a straight line is scaled
/// by its length. Aspects beyond [`MAX_ASPECT`] use the clamped rectangle.
pub fn scale_path(
    path_px: &[[f64; 2]],
    ws: &Workspace,
    arm: &TwoLink,
) -> Result<PathScaling, WorkspaceError> {
    let first = path_px.first().ok_or(WorkspaceError::EmptyPath)?;
    let (mut lo, mut hi) = (*first, *first);
    for (index, p) in path_px.iter().enumerate() {
        if !(p[0].is_finite() && p[1].is_finite()) {
            return Err(WorkspaceError::NonFinitePoint {
                index,
                x_px: p[0],
                y_px: p[1],
            });
        }
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let w = (hi[0] - lo[0]).max(1.0);
    let h = (hi[1] - lo[1]).max(1.0);
    let aspect = (w / h).clamp(1.0 / MAX_ASPECT, MAX_ASPECT);
    let rect = ws.inscribed_rect(aspect)?;
    let scale0 = (rect.width() / w).min(rect.height() / h);
    let img_center = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
    let arm_center = rect.center();
    let mut failing = (0, [0.0, 0.0]);
    for iterations in 0..=MAX_SHRINK_STEPS {
        let shrink = SHRINK_STEP.powi(iterations as i32);
        let map = ImageToArm {
            scale_m_per_px: scale0 * shrink,
            img_center,
            arm_center,
        };
        let bad = path_px
            .iter()
            .map(|&p| map.apply(p))
            .enumerate()
            .find(|&(_, q)| !arm.reachable(q));
        match bad {
            None => {
                return Ok(PathScaling {
                    map,
                    rect,
                    iterations,
                    shrink,
                })
            }
            Some(b) => failing = b,
        }
    }
    Err(WorkspaceError::NoReachableScaling {
        steps: MAX_SHRINK_STEPS,
        shrink: SHRINK_STEP.powi(MAX_SHRINK_STEPS as i32),
        index: failing.0,
        x_m: failing.1[0],
        y_m: failing.1[1],
    })
}

/// For live mirroring: maps the whole `width × height` frame (pixel
/// coordinates 0..width, 0..height) onto the largest frame-shaped rectangle
/// in the workspace, so every pixel lands in reach.
pub fn frame_map(width: u32, height: u32, ws: &Workspace) -> Result<ImageToArm, WorkspaceError> {
    if width == 0 || height == 0 {
        return Err(WorkspaceError::InvalidFrame { width, height });
    }
    let (w, h) = (f64::from(width), f64::from(height));
    let rect = ws.inscribed_rect(w / h)?;
    Ok(ImageToArm {
        scale_m_per_px: (rect.width() / w).min(rect.height() / h),
        img_center: [0.5 * w, 0.5 * h],
        arm_center: rect.center(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn paper() -> TwoLink {
        TwoLink::with_paper_limits(0.10, 0.10).unwrap()
    }

    fn arm(l1: f64, l2: f64, s: (f64, f64), e: (f64, f64)) -> TwoLink {
        TwoLink::new(
            l1,
            l2,
            JointLimits::new(s.0, s.1),
            JointLimits::new(e.0, e.1),
        )
        .unwrap()
    }

    /// A spread of limit sets: the paper's, asymmetric, one-branch, small
    /// shoulder range (two horns), l2 > l1, annulus, nearly full circle.
    fn variety() -> Vec<TwoLink> {
        vec![
            paper(),
            arm(0.12, 0.08, (-30.0, 150.0), (-120.0, 45.0)),
            arm(0.1, 0.1, (0.0, 125.0), (20.0, 150.0)),
            arm(0.1, 0.1, (30.0, 60.0), (-150.0, 150.0)),
            arm(0.06, 0.12, (-90.0, 90.0), (-170.0, 170.0)),
            arm(0.1, 0.1, (-180.0, 180.0), (-90.0, 90.0)),
            arm(0.1, 0.07, (-180.0, 170.0), (-100.0, 60.0)),
            arm(0.1, 0.08, (10.0, 40.0), (-180.0, 180.0)),
            // Degenerate limit positions: elbow range ending at 0, or just
            // past it; full circles on both joints (the disk, with the
            // singular shoulder axis); a quarter-turn shoulder.
            arm(0.1, 0.1, (0.0, 125.0), (0.0, 90.0)),
            arm(0.1, 0.1, (0.0, 125.0), (-90.0, 0.0)),
            arm(0.1, 0.1, (0.0, 125.0), (-0.001, 90.0)),
            arm(0.1, 0.1, (-180.0, 180.0), (-180.0, 180.0)),
            arm(0.09, 0.1, (-180.0, 180.0), (-180.0, 180.0)),
            arm(0.1, 0.1, (0.0, 90.0), (-180.0, 180.0)),
            // Found by prop_random_arms: an elbow limit 0.05° below zero.
            arm(0.05, 0.05, (0.0, 20.0), (-0.0503, 19.95)),
            arm(0.29, 0.16, (21.47, 180.0), (-0.0503, 178.2)),
        ]
    }

    /// Sorted x where the horizontal line at `y` crosses the polygon
    /// (even–odd rule: inside between pairs).
    fn polygon_row(poly: &[[f64; 2]], y: f64) -> Vec<f64> {
        let n = poly.len();
        let mut xs: Vec<f64> = (0..n)
            .filter_map(|i| {
                let (a, b) = (poly[i], poly[(i + 1) % n]);
                ((a[1] > y) != (b[1] > y))
                    .then(|| a[0] + (y - a[1]) / (b[1] - a[1]) * (b[0] - a[0]))
            })
            .collect();
        xs.sort_by(f64::total_cmp);
        xs
    }

    fn inside_row(xs: &[f64], x: f64) -> bool {
        xs.partition_point(|&c| c <= x) % 2 == 1
    }

    fn shoelace(poly: &[[f64; 2]]) -> f64 {
        let n = poly.len();
        0.5 * (0..n)
            .map(|i| cross(poly[i], poly[(i + 1) % n]))
            .sum::<f64>()
    }

    fn segments_cross(a: [f64; 2], b: [f64; 2], c: [f64; 2], d: [f64; 2]) -> bool {
        let o = |p: [f64; 2], q: [f64; 2], r: [f64; 2]| {
            cross([q[0] - p[0], q[1] - p[1]], [r[0] - p[0], r[1] - p[1]])
        };
        let (d1, d2) = (o(a, b, c), o(a, b, d));
        let (d3, d4) = (o(c, d, a), o(c, d, b));
        d1 * d2 < 0.0 && d3 * d4 < 0.0
    }

    /// No two non-adjacent edges cross (touching is allowed). Edges are
    /// bucketed on a grid so the check stays fast for thousands of edges.
    fn assert_simple(poly: &[[f64; 2]]) {
        let n = poly.len();
        let edge = |i: usize| (poly[i], poly[(i + 1) % n]);
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in poly {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let g = 64usize;
        let cell = |v: f64, k: usize| {
            (((v - lo[k]) / (hi[k] - lo[k]).max(1e-300) * g as f64) as usize).min(g - 1)
        };
        let mut buckets = vec![Vec::new(); g * g];
        for i in 0..n {
            let (a, b) = edge(i);
            for cx in cell(a[0].min(b[0]), 0)..=cell(a[0].max(b[0]), 0) {
                for cy in cell(a[1].min(b[1]), 1)..=cell(a[1].max(b[1]), 1) {
                    buckets[cx * g + cy].push(i);
                }
            }
        }
        for bucket in &buckets {
            for (x, &i) in bucket.iter().enumerate() {
                for &j in &bucket[x + 1..] {
                    let adjacent = (i + 1) % n == j || (j + 1) % n == i;
                    if !adjacent {
                        let ((a, b), (c, d)) = (edge(i), edge(j));
                        assert!(!segments_cross(a, b, c, d), "edges {i} and {j} cross");
                    }
                }
            }
        }
    }

    /// Distance from `p` to the exact boundary arcs.
    fn dist_to_boundary(ws: &Workspace, p: [f64; 2]) -> f64 {
        ws.boundary
            .iter()
            .map(|a| {
                let t = (p[1] - a.c[1]).atan2(p[0] - a.c[0]);
                if a.param_of(t, 0.0).is_some() {
                    (dist(p, a.c) - a.rho).abs()
                } else {
                    dist(p, a.start()).min(dist(p, a.end()))
                }
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// Grid check of the outline against IK: points more than `margin` from
    /// the boundary are reachable iff inside the outer polygon and outside
    /// all holes (the polygon is within a micrometre of the exact arcs, which
    /// the test also checks).
    fn check_against_ik(a: &TwoLink, step: f64, margin: f64) {
        let ws = Workspace::new(a).unwrap();
        let poly = ws.polygon();
        for p in poly.iter().chain(ws.holes().iter().flatten()) {
            assert!(dist_to_boundary(&ws, *p) < 1e-5 * a.reach_max(), "{p:?}");
        }
        let r = a.reach_max() * 1.05;
        let n = (2.0 * r / step) as usize;
        let mut checked = 0;
        for k in 0..=n {
            let y = -r + k as f64 * step;
            let outer = polygon_row(poly, y);
            let holes: Vec<_> = ws.holes().iter().map(|h| polygon_row(h, y)).collect();
            for i in 0..=n {
                let p = [-r + i as f64 * step, y];
                if dist_to_boundary(&ws, p) < margin || p[0].hypot(p[1]) < margin {
                    continue;
                }
                let inside = inside_row(&outer, p[0]) && !holes.iter().any(|h| inside_row(h, p[0]));
                assert_eq!(inside, a.reachable(p), "{a:?} at {p:?}");
                checked += 1;
            }
        }
        assert!(checked > 100);
    }

    #[test]
    fn paper_polygon_agrees_with_ik_and_is_simple() {
        let a = paper();
        check_against_ik(&a, 0.001, 0.0005);
        let ws = Workspace::new(&a).unwrap();
        assert!(ws.holes().is_empty());
        assert_simple(ws.polygon());
        assert!(shoelace(ws.polygon()) > 0.0);
    }

    #[test]
    fn variety_polygons_agree_with_ik() {
        for a in variety() {
            check_against_ik(&a, 0.005, 0.001);
            let ws = Workspace::new(&a).unwrap();
            assert_simple(ws.polygon());
            for h in ws.holes() {
                assert_simple(h);
                assert!(shoelace(h) < 0.0);
            }
        }
    }

    #[test]
    fn annulus_has_a_hole() {
        let a = arm(0.1, 0.1, (-180.0, 180.0), (-90.0, 90.0));
        let ws = Workspace::new(&a).unwrap();
        assert_eq!(ws.holes().len(), 1);
        let rin = 0.2 * (45f64).to_radians().cos();
        let exact = PI * (0.04 - rin * rin);
        assert!((ws.area_m2() - exact).abs() < 1e-12, "{}", ws.area_m2());
        let b = ws.bounding_box();
        assert!((b.x0 + 0.2).abs() < 1e-12 && (b.y1 - 0.2).abs() < 1e-12);
    }

    #[test]
    fn paper_area_matches_integral_and_polygon() {
        // For l1 = l2 = 0.1 and the paper's limits the workspace is, in
        // polar coordinates, r ∈ [0.2·cos 45°, 0.2] and
        // φ ∈ [−acos(r/0.2), 125° + acos(r/0.2)].
        let ws = Workspace::new(&paper()).unwrap();
        let (r0, r1) = (0.2 * (45f64).to_radians().cos(), 0.2);
        let f = |r: f64| r * ((125f64).to_radians() + 2.0 * (r / 0.2).acos());
        let n = 20_000;
        let h = (r1 - r0) / n as f64;
        let simpson: f64 = (0..=n)
            .map(|i| {
                let w = if i == 0 || i == n {
                    1.0
                } else if i % 2 == 1 {
                    4.0
                } else {
                    2.0
                };
                w * f(r0 + i as f64 * h)
            })
            .sum::<f64>()
            * h
            / 3.0;
        assert!(
            (ws.area_m2() - simpson).abs() < 1e-9,
            "{} vs {simpson}",
            ws.area_m2()
        );
        // The polygon's chords and tangents are off by ~ρ²Δ³/12 per 0.25°
        // step: a few 1e-6 relative.
        assert!((shoelace(ws.polygon()) - ws.area_m2()).abs() < 1e-5 * ws.area_m2());
        let b = ws.bounding_box();
        assert!((b.x1 - 0.2).abs() < 1e-12 && (b.y1 - 0.2).abs() < 1e-12);
        assert!((b.y0 + 0.1).abs() < 1e-9, "{b:?}"); // θ1 = 0, θ2 = −90°
    }

    #[test]
    fn variety_areas_match_raster_count() {
        for a in variety() {
            let ws = Workspace::new(&a).unwrap();
            let b = ws.bounding_box();
            let n = 400;
            let (dx, dy) = (b.width() / n as f64, b.height() / n as f64);
            let count = (0..n)
                .flat_map(|i| (0..n).map(move |k| (i, k)))
                .filter(|&(i, k)| {
                    a.reachable([b.x0 + (i as f64 + 0.5) * dx, b.y0 + (k as f64 + 0.5) * dy])
                })
                .count();
            let raster = count as f64 * dx * dy;
            let rel = (raster - ws.area_m2()).abs() / ws.area_m2();
            assert!(rel < 0.01, "{a:?}: {raster} vs {}", ws.area_m2());
        }
    }

    fn assert_rect_reachable(a: &TwoLink, r: &Rect) {
        let n = 60;
        for i in 0..=n {
            for k in 0..=n {
                let p = [
                    r.x0 + r.width() * i as f64 / n as f64,
                    r.y0 + r.height() * k as f64 / n as f64,
                ];
                assert!(a.reachable(p), "{p:?} of {r:?}");
            }
        }
        for i in 0..=2000 {
            let t = i as f64 / 2000.0;
            for p in [
                [r.x0 + t * r.width(), r.y0],
                [r.x0 + t * r.width(), r.y1],
                [r.x0, r.y0 + t * r.height()],
                [r.x1, r.y0 + t * r.height()],
            ] {
                assert!(a.reachable(p), "{p:?} of {r:?}");
            }
        }
    }

    #[test]
    fn paper_inscribed_rects() {
        let a = paper();
        let ws = Workspace::new(&a).unwrap();
        for aspect in [4.0 / 3.0, 16.0 / 9.0, 1.0, 0.5, 3.0] {
            let r = ws.inscribed_rect(aspect).unwrap();
            assert!((r.aspect() - aspect).abs() < 1e-9);
            assert_rect_reachable(&a, &r);
            // Tight: 0.5 mm bigger is no longer reachable everywhere.
            let bigger = Rect::from_center(r.center(), r.width() + 0.001, r.height() + 0.001);
            assert!(!ws.rect_sampled_ok(&bigger) || !ws.rect_clear(&bigger));
        }
        // The analytic optimum for wide rectangles sits at the top of the
        // ring: inner edge on the inner circle, outer corners on the outer
        // one: (rin + h)² + (a·h/2)² = 0.2². Our result is within 2 %.
        for aspect in [4.0 / 3.0, 16.0 / 9.0] {
            let rin = 0.2 * (45f64).to_radians().cos();
            let (mut lo, mut hi) = (0.0, 0.1);
            for _ in 0..60 {
                let h = 0.5 * (lo + hi);
                if (rin + h).powi(2) + (aspect * h / 2.0).powi(2) < 0.04 {
                    lo = h;
                } else {
                    hi = h;
                }
            }
            let r = ws.inscribed_rect(aspect).unwrap();
            assert!(r.height() > 0.98 * lo, "{aspect}: {} vs {lo}", r.height());
            assert!(r.height() < lo * (1.0 + 1e-6));
        }
    }

    #[test]
    fn inscribed_rect_errors() {
        let ws = Workspace::new(&paper()).unwrap();
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY, 1.0 / 25.0, 25.0] {
            assert!(matches!(
                ws.inscribed_rect(bad),
                Err(WorkspaceError::InvalidAspect { .. })
            ));
        }
        // A 2° elbow range leaves a sliver far below 1 % of the reach square.
        let thin = arm(0.1, 0.1, (0.0, 125.0), (-1.0, 1.0));
        let ws = Workspace::new(&thin).unwrap();
        match ws.inscribed_rect(1.0) {
            Err(
                e @ WorkspaceError::TooSmall {
                    area_m2,
                    min_area_m2,
                    ..
                },
            ) => {
                assert!(area_m2 < min_area_m2);
                assert!((min_area_m2 - 4e-4).abs() < 1e-12);
                assert!(e.to_string().contains("4.00 cm²"), "{e}");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn variety_inscribed_rects_are_reachable() {
        for a in variety() {
            let ws = Workspace::new(&a).unwrap();
            for aspect in [1.0, 4.0 / 3.0, 0.3, 10.0] {
                match ws.inscribed_rect(aspect) {
                    Ok(r) => assert_rect_reachable(&a, &r),
                    Err(WorkspaceError::TooSmall { .. }) => {}
                    Err(e) => panic!("{a:?}: {e}"),
                }
            }
        }
    }

    #[test]
    fn invalid_arm_is_rejected() {
        let mut a = paper();
        a.l1 = -1.0;
        assert!(matches!(
            Workspace::new(&a),
            Err(WorkspaceError::Arm(KinematicsError::InvalidLength { .. }))
        ));
    }

    #[test]
    fn mapping_is_uniform_and_flips_y() {
        let m = ImageToArm {
            scale_m_per_px: 0.001,
            img_center: [320.0, 240.0],
            arm_center: [0.0, 0.15],
        };
        assert_eq!(m.apply([320.0, 240.0]), [0.0, 0.15]);
        let a = m.apply([100.0, 50.0]);
        let b = m.apply([101.0, 50.0]);
        let c = m.apply([100.0, 51.0]);
        assert!((b[0] - a[0] - 0.001).abs() < 1e-15 && (b[1] - a[1]).abs() < 1e-15);
        assert!((c[1] - a[1] + 0.001).abs() < 1e-15 && (c[0] - a[0]).abs() < 1e-15);
        let back = m.invert(a);
        assert!(dist(back, [100.0, 50.0]) < 1e-9);
    }

    #[test]
    fn degenerate_paths() {
        let a = paper();
        let ws = Workspace::new(&a).unwrap();
        // A single point and all-equal points land at the rectangle centre.
        for path in [vec![[10.0, 20.0]], vec![[5.0, 5.0]; 7]] {
            let s = scale_path(&path, &ws, &a).unwrap();
            let q = s.map.apply(path[0]);
            assert!(dist(q, s.rect.center()) < 1e-12);
            assert!(s.map.scale_m_per_px.is_finite() && s.map.scale_m_per_px > 0.0);
        }
        // Horizontal and vertical lines: scaled by their length.
        let h: Vec<_> = (0..50).map(|i| [i as f64 * 10.0, 100.0]).collect();
        let s = scale_path(&h, &ws, &a).unwrap();
        let ends = [s.map.apply(h[0]), s.map.apply(h[49])];
        assert!((ends[0][1] - ends[1][1]).abs() < 1e-15);
        assert!((ends[1][0] - ends[0][0]) > 0.9 * s.rect.width());
        let v: Vec<_> = (0..50).map(|i| [7.0, i as f64 * 10.0]).collect();
        let s = scale_path(&v, &ws, &a).unwrap();
        let ends = [s.map.apply(v[0]), s.map.apply(v[49])];
        assert!((ends[0][1] - ends[1][1]) > 0.9 * s.rect.height()); // y flipped
    }

    #[test]
    fn path_errors() {
        let a = paper();
        let ws = Workspace::new(&a).unwrap();
        assert_eq!(scale_path(&[], &ws, &a), Err(WorkspaceError::EmptyPath));
        assert!(matches!(
            scale_path(&[[0.0, 0.0], [f64::NAN, 1.0]], &ws, &a),
            Err(WorkspaceError::NonFinitePoint { index: 1, .. })
        ));
        // An arm whose workspace is elsewhere: no shrink about the paper
        // rectangle's centre helps.
        let other = arm(0.1, 0.1, (-120.0, -100.0), (-10.0, 10.0));
        let path = [[0.0, 0.0], [100.0, 80.0]];
        assert!(matches!(
            scale_path(&path, &ws, &other),
            Err(WorkspaceError::NoReachableScaling { .. })
        ));
    }

    #[test]
    fn shrink_kicks_in_for_a_smaller_arm() {
        // Workspace of the paper arm, but executed by an arm with a shorter
        // forearm: the fit overshoots the outer reach and the shrink about
        // the rectangle centre pulls the path in.
        let a = paper();
        let ws = Workspace::new(&a).unwrap();
        let narrow = arm(0.1, 0.095, (0.0, 125.0), (-90.0, 90.0));
        let path: Vec<_> = (0..40)
            .map(|i| {
                let t = i as f64 / 40.0 * TAU;
                [320.0 + 300.0 * t.cos(), 240.0 + 225.0 * t.sin()]
            })
            .collect();
        let s = scale_path(&path, &ws, &narrow).unwrap();
        assert!(s.iterations > 0);
        assert!((s.shrink - SHRINK_STEP.powi(s.iterations as i32)).abs() < 1e-15);
        assert!(path.iter().all(|&p| narrow.reachable(s.map.apply(p))));
    }

    #[test]
    fn frame_maps_land_in_reach() {
        let a = paper();
        let ws = Workspace::new(&a).unwrap();
        for (w, h) in [(640u32, 480u32), (1920, 1080), (760, 1080)] {
            let m = frame_map(w, h, &ws).unwrap();
            let (wf, hf) = (f64::from(w), f64::from(h));
            for i in 0..=32 {
                for k in 0..=32 {
                    let p = [wf * i as f64 / 32.0, hf * k as f64 / 32.0];
                    assert!(a.reachable(m.apply(p)), "{w}x{h} {p:?}");
                }
            }
        }
        assert!(matches!(
            frame_map(0, 480, &ws),
            Err(WorkspaceError::InvalidFrame { .. })
        ));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        #[test]
        fn prop_scaled_paths_are_reachable(
            pts in prop::collection::vec((0.0f64..1.0, 0.0f64..1.0), 1..40),
            sx in 0.0f64..2000.0,
            sy in 0.0f64..2000.0,
            ox in -500.0f64..500.0,
        ) {
            let a = paper();
            let ws = Workspace::new(&a).unwrap();
            let path: Vec<[f64; 2]> = pts.iter().map(|&(x, y)| [ox + x * sx, y * sy]).collect();
            let s = scale_path(&path, &ws, &a).unwrap();
            prop_assert_eq!(s.iterations, 0);
            for p in &path {
                let q = s.map.apply(*p);
                prop_assert!(a.ik(q, None).is_ok(), "{:?} -> {:?}", p, q);
                prop_assert!(s.rect.scaled(1.0 + 1e-9).contains(q));
                prop_assert!(dist(s.map.invert(q), *p) < 1e-6);
            }
        }

        #[test]
        fn prop_random_arms(
            l1 in 0.05f64..0.3,
            l2 in 0.05f64..0.3,
            s0 in -180.0f64..100.0,
            sw in 20.0f64..360.0,
            e0 in -180.0f64..60.0,
            ew in 20.0f64..360.0,
            aspect in 0.2f64..5.0,
            equal_links in prop::bool::weighted(0.2),
            round in prop::bool::weighted(0.3),
        ) {
            // Ranges often end exactly at ±180°, equal links put the singular
            // shoulder axis inside some workspaces, and limits rounded to 15°
            // hit the tangencies at θ2 = 0 and coincident circles.
            let l2 = if equal_links { l1 } else { l2 };
            let r = |x: f64| if round { (x / 15.0).round() * 15.0 } else { x };
            let (s0, e0) = (r(s0), r(e0));
            let s1 = r(s0 + sw).min(180.0);
            let e1 = r(e0 + ew).min(180.0);
            let a = arm(l1, l2, (s0, s1), (e0, e1));
            check_against_ik(&a, (l1 + l2) / 30.0, (l1 + l2) / 200.0);
            let ws = Workspace::new(&a).unwrap();
            assert_simple(ws.polygon());
            match ws.inscribed_rect(aspect) {
                Ok(r) => {
                    prop_assert!((r.aspect() - aspect).abs() < 1e-9);
                    assert_rect_reachable(&a, &r);
                }
                Err(WorkspaceError::TooSmall { .. }) => {}
                Err(e) => prop_assert!(false, "{}", e),
            }
        }
    }
}
