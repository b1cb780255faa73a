//! The arm's workspace and the scaling of a path into it (paper stage 5).
//!
//! The camera gives no scale reference, so the paper maps the smoothed image
//! path into the arm's reach in two steps: scale it into a *rectangular
//! approximation* of the workspace, then shrink it iteratively until every
//! point is reachable. This module provides both, plus the exact workspace
//! outline for plots (the paper's Figure 6).
//!
//! ```
//! # use mimic::arm::kinematics::TwoLink;
//! use mimic::stages::workspace::{frame_map, Workspace};
//! let arm = TwoLink::with_paper_limits(0.10, 0.10)?;
//! let ws = Workspace::new(&arm)?;               // the exact reachable set
//! let rect = ws.inscribed_rect(4.0 / 3.0)?;     // the largest 4:3 rectangle in it
//! let map = frame_map(640, 480, &ws)?;          // a whole camera frame into reach
//! assert!(ws.contains(map.apply([0.0, 0.0])) && rect.area() > 0.0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! - [`region`]: the reachable set ([`Workspace`]): outline, holes, area,
//!   containment;
//! - [`rect`]: the axis-aligned rectangle ([`Rect`]) and the largest one of
//!   an aspect ratio in the workspace ([`Workspace::inscribed_rect`]);
//! - [`map`]: image → arm ([`ImageToArm`]), the paper's stage 5 for a
//!   recorded path ([`scale_path`]) and the fixed map of a whole camera
//!   frame for live mirroring ([`frame_map`]);
//! - [`node`]: the live `workspace_map` node.

pub mod map;
pub mod node;
pub mod rect;
pub mod region;

pub use map::{frame_map, scale_path, ImageToArm, PathScaling};
pub use rect::Rect;
pub use region::Workspace;

use thiserror::Error;

use crate::arm::kinematics::KinematicsError;
#[cfg(test)]
use crate::arm::kinematics::{JointLimits, TwoLink};
#[cfg(test)]
use region::*;
#[cfg(test)]
use std::f64::consts::{PI, TAU};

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
