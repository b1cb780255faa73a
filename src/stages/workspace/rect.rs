//! Rectangles in the arm frame: [`Rect`], and the largest one of an
//! aspect ratio inside a workspace ([`Workspace::inscribed_rect`]).
//!
//! [`Workspace::inscribed_rect`] finds the largest axis-aligned rectangle of
//! a given aspect ratio inside the workspace: a raster of reachability (rows
//! cut exactly against the boundary arcs, cells ≈ reach/400, 0.5 mm for the
//! default arm) is scanned for the largest square in cell units, with cells
//! shaped `aspect : 1` so a square of cells is a rectangle of the requested
//! aspect. The best candidates are then grown or shrunk about their centres
//! by bisection against the exact arcs and finally verified with the inverse
//! kinematics on dense boundary and interior samples.

use std::f64::consts::{FRAC_PI_2, PI};

use crate::stages::workspace::region::{dist, Arc, Workspace};
use crate::stages::workspace::{WorkspaceError, MAX_ASPECT, MIN_RECT_AREA_M2, MIN_RECT_FRACTION};

/// Inward margin of a verified rectangle.
const RECT_MARGIN: f64 = 1e-9;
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

impl Workspace {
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
    pub(super) fn rect_clear(&self, r: &Rect) -> bool {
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
    pub(super) fn rect_sampled_ok(&self, r: &Rect) -> bool {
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

/// Boundary pieces split at their y-extremes (parameters π/2 + kπ), so each
/// piece is monotone in y and lies in one half of its circle. Returned as
/// `(arc with t0 < t1, sign of x − cx)`.
pub(super) fn monotone_pieces(arcs: &[Arc]) -> Vec<(Arc, f64)> {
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
pub(super) fn row_crossings(mono: &[(Arc, f64)], y: f64, xs: &mut Vec<f64>) {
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
pub(super) fn arc_hits_rect(a: &Arc, r: &Rect) -> bool {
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
