//! Geometry and drawing primitives: 2-D vectors, BGR colours, convex shapes
//! (tapered capsules and superellipses) and a canvas that fills them.
//!
//! Coordinates follow OpenCV: the centre of the pixel in column `c`, row `r`
//! is `(c, r)`. Everything is drawn anti-aliased with fixed-point sub-pixel
//! coordinates, so a drawn shape is where the floating-point geometry says.

use std::f64::consts::TAU;
use std::ops::{Add, Mul, Neg, Sub};

use opencv::core::{Mat, Point, Scalar};
use opencv::imgproc;

use super::{CvContext, SynthError};
use crate::rng::SplitMix64;

/// Fractional bits used for sub-pixel drawing (1/16 pixel).
const SHIFT: i32 = 4;
const FIXED_ONE: f64 = (1 << SHIFT) as f64;

/// Number of nested layers used to fake smooth shading on skin and objects.
const SHADE_LAYERS: usize = 6;

#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct V2 {
    pub(super) x: f64,
    pub(super) y: f64,
}

pub(super) const fn v2(x: f64, y: f64) -> V2 {
    V2 { x, y }
}

impl Add for V2 {
    type Output = V2;
    fn add(self, o: V2) -> V2 {
        v2(self.x + o.x, self.y + o.y)
    }
}

impl Sub for V2 {
    type Output = V2;
    fn sub(self, o: V2) -> V2 {
        v2(self.x - o.x, self.y - o.y)
    }
}

impl Mul<f64> for V2 {
    type Output = V2;
    fn mul(self, k: f64) -> V2 {
        v2(self.x * k, self.y * k)
    }
}

impl Neg for V2 {
    type Output = V2;
    fn neg(self) -> V2 {
        v2(-self.x, -self.y)
    }
}

impl V2 {
    fn dot(self, o: V2) -> f64 {
        self.x * o.x + self.y * o.y
    }

    pub(super) fn len(self) -> f64 {
        self.dot(self).sqrt()
    }

    /// Unit vector, or `fallback` for (near) zero vectors.
    pub(super) fn unit_or(self, fallback: V2) -> V2 {
        let l = self.len();
        if l > 1e-9 {
            self * (1.0 / l)
        } else {
            fallback
        }
    }

    /// Rotated by +90° (in image coordinates: from "up" to "right").
    pub(super) fn perp(self) -> V2 {
        v2(-self.y, self.x)
    }

    pub(super) fn rotate(self, a: f64) -> V2 {
        let (s, c) = a.sin_cos();
        v2(self.x * c - self.y * s, self.x * s + self.y * c)
    }
}

pub(super) const UP: V2 = v2(0.0, -1.0);

pub(super) fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

/// A BGR colour with components in 0..=255 (as f64 for shading arithmetic).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Bgr(pub(super) [f64; 3]);

impl Bgr {
    pub(super) const fn new(b: f64, g: f64, r: f64) -> Self {
        Bgr([b, g, r])
    }

    pub(super) fn scaled(self, k: f64) -> Bgr {
        Bgr(self.0.map(|c| (c * k).clamp(0.0, 255.0)))
    }

    pub(super) fn mix(self, o: Bgr, t: f64) -> Bgr {
        Bgr([
            lerp(self.0[0], o.0[0], t),
            lerp(self.0[1], o.0[1], t),
            lerp(self.0[2], o.0[2], t),
        ])
    }

    pub(super) fn jitter(self, rng: &mut SplitMix64, amount: f64) -> Bgr {
        Bgr(self
            .0
            .map(|c| (c + rng.range(-amount, amount)).clamp(0.0, 255.0)))
    }

    fn scalar(self) -> Scalar {
        Scalar::new(self.0[0], self.0[1], self.0[2], 0.0)
    }
}

pub(super) fn fixed(p: V2) -> Point {
    // Coordinates are bounded by a few frame sizes, far from i32 limits.
    Point::new(
        (p.x * FIXED_ONE).round() as i32,
        (p.y * FIXED_ONE).round() as i32,
    )
}

/// A convex outline that can be drawn filled and shrunk for shading layers.
#[derive(Clone, Copy, Debug)]
pub(super) enum Shape {
    /// Convex hull of two circles (a possibly tapered capsule).
    Capsule { a: V2, ra: f64, b: V2, rb: f64 },
    /// Superellipse `|x/sx|^n + |y/sy|^n = 1` in the frame (`axis` = +y).
    Blob {
        c: V2,
        axis: V2,
        sx: f64,
        sy: f64,
        n: f64,
    },
}

impl Shape {
    pub(super) fn circle(c: V2, r: f64) -> Shape {
        Shape::Blob {
            c,
            axis: UP,
            sx: r,
            sy: r,
            n: 2.0,
        }
    }

    fn min_radius(&self) -> f64 {
        match *self {
            Shape::Capsule { ra, rb, .. } => ra.min(rb),
            Shape::Blob { sx, sy, .. } => sx.min(sy),
        }
    }

    /// The shape scaled about its own skeleton by `s` and moved by `off`.
    fn shrunk(&self, s: f64, off: V2) -> Shape {
        match *self {
            Shape::Capsule { a, ra, b, rb } => Shape::Capsule {
                a: a + off,
                ra: ra * s,
                b: b + off,
                rb: rb * s,
            },
            Shape::Blob { c, axis, sx, sy, n } => Shape::Blob {
                c: c + off,
                axis,
                sx: sx * s,
                sy: sy * s,
                n,
            },
        }
    }

    /// Appends the outline in fixed-point coordinates.
    fn outline(&self, pts: &mut Vec<Point>) {
        fn arc(pts: &mut Vec<Point>, c: V2, r: f64, from: f64, to: f64) {
            let steps = ((r * 0.6) as usize).clamp(4, 28);
            for i in 0..=steps {
                let a = lerp(from, to, i as f64 / steps as f64);
                pts.push(fixed(c + v2(a.cos(), a.sin()) * r));
            }
        }
        match *self {
            Shape::Capsule { a, ra, b, rb } => {
                let d = b - a;
                let l = d.len();
                if l <= (ra - rb).abs() + 1e-6 {
                    // One end circle contains the other.
                    let (c, r) = if ra >= rb { (a, ra) } else { (b, rb) };
                    arc(pts, c, r, 0.0, TAU);
                } else {
                    // Outer tangents touch both circles where the normal makes
                    // angle g with the axis: cos g = (ra - rb) / l.
                    let th = d.y.atan2(d.x);
                    let g = ((ra - rb) / l).clamp(-1.0, 1.0).acos();
                    arc(pts, b, rb, th - g, th + g);
                    arc(pts, a, ra, th + g, th + TAU - g);
                }
            }
            Shape::Blob { c, axis, sx, sy, n } => {
                // Evenly spaced parameters with an even count make the polygon
                // point-symmetric, so its centroid is exactly `c`.
                const N: usize = 48;
                let across = axis.perp();
                let e = 2.0 / n;
                for i in 0..N {
                    let t = TAU * i as f64 / N as f64;
                    let (s, co) = t.sin_cos();
                    let x = sx * co.signum() * co.abs().powf(e);
                    let y = sy * s.signum() * s.abs().powf(e);
                    pts.push(fixed(c + across * x + axis * y));
                }
            }
        }
    }
}

/// Draws onto one image, reusing a point buffer between polygons.
pub(super) struct Canvas<'a> {
    pub(super) img: &'a mut Mat,
    pub(super) pts: &'a mut Vec<Point>,
    /// Direction towards the light, for highlight placement.
    pub(super) light: V2,
}

impl Canvas<'_> {
    /// Fills the convex polygon currently in `pts` (fixed point, anti-aliased).
    pub(super) fn fill_pts(&mut self, color: Bgr) -> Result<(), SynthError> {
        // A header over our buffer, not a copy of the points.
        let poly = Mat::from_slice(self.pts.as_slice()).ctx("wrapping a polygon")?;
        imgproc::fill_convex_poly(self.img, &poly, color.scalar(), imgproc::LINE_AA, SHIFT)
            .ctx("filling a polygon")
    }

    pub(super) fn fill(&mut self, shape: &Shape, color: Bgr) -> Result<(), SynthError> {
        self.pts.clear();
        shape.outline(self.pts);
        self.fill_pts(color)
    }

    /// Fake 3-D shading: nested, shrinking copies of the shape moving towards
    /// the light and getting brighter. With sensor noise on top the steps of
    /// a few grey levels are invisible.
    pub(super) fn shaded(
        &mut self,
        shape: &Shape,
        base: Bgr,
        dark: f64,
        bright: f64,
    ) -> Result<(), SynthError> {
        self.shaded_group(std::slice::from_ref(shape), base, dark, bright)
    }

    /// Shades overlapping shapes layer by layer, so they read as one body.
    fn shaded_group(
        &mut self,
        shapes: &[Shape],
        base: Bgr,
        dark: f64,
        bright: f64,
    ) -> Result<(), SynthError> {
        for i in 0..SHADE_LAYERS {
            let f = i as f64 / (SHADE_LAYERS - 1) as f64;
            let s = lerp(1.0, 0.38, f);
            let colour = base.scaled(lerp(dark, bright, f.sqrt()));
            for shape in shapes {
                let off = self.light * ((1.0 - s) * shape.min_radius() * 0.55);
                self.fill(&shape.shrunk(s, off), colour)?;
            }
        }
        Ok(())
    }

    pub(super) fn line(
        &mut self,
        a: V2,
        b: V2,
        color: Bgr,
        thickness: i32,
    ) -> Result<(), SynthError> {
        imgproc::line(
            self.img,
            fixed(a),
            fixed(b),
            color.scalar(),
            thickness,
            imgproc::LINE_AA,
            SHIFT,
        )
        .ctx("drawing a line")
    }

    pub(super) fn polyline(
        &mut self,
        pts: &[V2],
        color: Bgr,
        thickness: i32,
    ) -> Result<(), SynthError> {
        for w in pts.windows(2) {
            self.line(w[0], w[1], color, thickness)?;
        }
        Ok(())
    }

    pub(super) fn rect(
        &mut self,
        x0: f64,
        y0: f64,
        x1: f64,
        y1: f64,
        color: Bgr,
    ) -> Result<(), SynthError> {
        self.pts.clear();
        self.pts
            .extend([v2(x0, y0), v2(x1, y0), v2(x1, y1), v2(x0, y1)].map(fixed));
        self.fill_pts(color)
    }
}

#[cfg(test)]
mod tests {
    use opencv::core::{self, Scalar};
    use opencv::prelude::*;

    use super::*;
    use crate::synth::testing::*;
    use crate::synth::{Motion, SynthRenderer, TruthRow};

    #[test]
    fn palm_shape_is_drawn_exactly_where_the_pose_says() {
        let r = SynthRenderer::new(cfg(Motion::Circle, 11, 2.0)).unwrap();
        let mut pts = Vec::new();
        for k in 0..40 {
            let t = k as f64 / 30.0;
            let pose = r.scene.pose(t);
            let mut img =
                Mat::new_rows_cols_with_default(480, 640, core::CV_8UC1, Scalar::all(0.0)).unwrap();
            let mut cv = Canvas {
                img: &mut img,
                pts: &mut pts,
                light: UP,
            };
            let palm = Shape::Blob {
                c: pose.palm,
                axis: pose.axis,
                sx: r.scene.palm_wid * 0.5,
                sy: r.scene.palm_len * 0.5,
                n: 2.6,
            };
            cv.fill(&palm, Bgr::new(255.0, 255.0, 255.0)).unwrap();
            let mo = imgproc::moments(&img, false).unwrap();
            let truth = v2(pose.palm.x, pose.palm.y);
            let truth = TruthRow {
                frame: k,
                t_s: t,
                x_px: truth.x,
                y_px: truth.y,
            };
            let (cx, cy) = (mo.m10 / mo.m00, mo.m01 / mo.m00);
            // Anti-aliased fixed-point rasterisation: unbiased, ~0.03 px.
            assert!(
                (cx - truth.x_px).abs() < 0.05,
                "frame {k}: x {cx} vs {}",
                truth.x_px
            );
            assert!(
                (cy - truth.y_px).abs() < 0.05,
                "frame {k}: y {cy} vs {}",
                truth.y_px
            );
        }
    }
}
