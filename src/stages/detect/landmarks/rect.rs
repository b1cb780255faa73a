//! Rotated rectangles in image pixels: the crops the networks see.
//!
//! MediaPipe's hand tracker never feeds a network the whole frame at its
//! resolution. The palm detector sees the frame letterboxed into a square;
//! the landmark network sees a square crop around the hand, *rotated* so the
//! hand points up (wrist at the bottom, fingers at the top), which is the
//! pose it was trained on. A crop is a [`RotRect`]: centre, size and
//! rotation in image pixels. Its corners map to the corners of the network's
//! input tensor (top-left → (0, 0), bottom-right → (S, S), S the tensor
//! side), and a point the network reports in tensor pixels maps back through
//! the same transform ([`RotRect::to_image`]).
//!
//! Rotation follows MediaPipe's convention: a crop with rotation `r` has its
//! x axis along (cos r, sin r) in the image (y down), so `r` is the angle by
//! which the hand must be turned clockwise to point up.

use nalgebra::{Matrix2, Point2, Vector2};

/// A rotated rectangle in image pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RotRect {
    pub center: Point2<f64>,
    pub width: f64,
    pub height: f64,
    /// Radians, see the module documentation.
    pub rotation: f64,
}

/// `angle` brought into [−π, π).
pub fn normalize_radians(angle: f64) -> f64 {
    use std::f64::consts::PI;
    angle - 2.0 * PI * ((angle + PI) / (2.0 * PI)).floor()
}

/// The rotation that turns the direction `from → to` (image pixels, y down)
/// into "up".
pub fn rotation_up(from: Point2<f64>, to: Point2<f64>) -> f64 {
    let d = to - from;
    normalize_radians(std::f64::consts::FRAC_PI_2 - (-d.y).atan2(d.x))
}

impl RotRect {
    /// The axis-aligned rectangle around the whole image, made square on its
    /// long side (the palm detector's letterbox: the short side is padded).
    pub fn letterbox(width: f64, height: f64) -> Self {
        let side = width.max(height);
        Self {
            center: Point2::new(width / 2.0, height / 2.0),
            width: side,
            height: side,
            rotation: 0.0,
        }
    }

    fn axes(&self) -> Matrix2<f64> {
        let (s, c) = self.rotation.sin_cos();
        Matrix2::new(c, -s, s, c)
    }

    /// A tensor point (pixels of an `side`-sized square tensor) in the image.
    pub fn to_image(&self, tensor: Point2<f64>, side: f64) -> Point2<f64> {
        let local = Vector2::new(
            (tensor.x / side - 0.5) * self.width,
            (tensor.y / side - 0.5) * self.height,
        );
        self.center + self.axes() * local
    }

    /// The 2×3 affine map from tensor pixels to image pixels (row-major),
    /// for `warpAffine` with `WARP_INVERSE_MAP`.
    pub fn tensor_to_image(&self, side: f64) -> [[f64; 3]; 2] {
        let a = self.axes();
        let (sx, sy) = (self.width / side, self.height / side);
        let o = self.center - a * Vector2::new(0.5 * self.width, 0.5 * self.height);
        [
            [a[(0, 0)] * sx, a[(0, 1)] * sy, o.x],
            [a[(1, 0)] * sx, a[(1, 1)] * sy, o.y],
        ]
    }

    /// MediaPipe's rectangle transformation: shift the centre by
    /// (`shift_x`·width, `shift_y`·height) along the rectangle's own axes,
    /// make it square on its long side if asked, then scale both sides.
    pub fn transformed(&self, scale: f64, shift_x: f64, shift_y: f64, square_long: bool) -> Self {
        let shift = self.axes() * Vector2::new(shift_x * self.width, shift_y * self.height);
        let (mut w, mut h) = (self.width, self.height);
        if square_long {
            let long = w.max(h);
            w = long;
            h = long;
        }
        Self {
            center: self.center + shift,
            width: w * scale,
            height: h * scale,
            rotation: self.rotation,
        }
    }

    /// The tightest rectangle with rotation `rotation` around `points`.
    pub fn around(points: &[Point2<f64>], rotation: f64) -> Option<Self> {
        if points.is_empty() {
            return None;
        }
        let (min, max) = bounds(points.iter().copied())?;
        let mid = Point2::from((min.coords + max.coords) / 2.0);
        // Bounds in the rectangle's own axes, around the axis-aligned centre.
        let (s, c) = (-rotation).sin_cos();
        let unrotate = Matrix2::new(c, -s, s, c);
        let (lo, hi) = bounds(points.iter().map(|p| Point2::from(unrotate * (p - mid))))?;
        let local_mid = (lo.coords + hi.coords) / 2.0;
        let (s, c) = rotation.sin_cos();
        let rotate = Matrix2::new(c, -s, s, c);
        Some(Self {
            center: mid + rotate * local_mid,
            width: hi.x - lo.x,
            height: hi.y - lo.y,
            rotation,
        })
    }

    /// The rectangle's corners, clockwise from the top-left in its own frame.
    pub fn corners(&self) -> [Point2<f64>; 4] {
        [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
            .map(|(u, v)| self.to_image(Point2::new(u, v), 1.0))
    }
}

fn bounds(points: impl Iterator<Item = Point2<f64>>) -> Option<(Point2<f64>, Point2<f64>)> {
    let mut it = points.peekable();
    let first = *it.peek()?;
    Some(it.fold((first, first), |(lo, hi), p| {
        (
            Point2::new(lo.x.min(p.x), lo.y.min(p.y)),
            Point2::new(hi.x.max(p.x), hi.y.max(p.y)),
        )
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn close(a: Point2<f64>, b: Point2<f64>) -> bool {
        (a - b).norm() < 1e-9
    }

    #[test]
    fn an_upright_hand_needs_no_rotation_and_a_sideways_one_a_quarter_turn() {
        let wrist = Point2::new(100.0, 200.0);
        assert!(rotation_up(wrist, Point2::new(100.0, 100.0)).abs() < 1e-12);
        // Fingers to the right: turn a quarter clockwise... in image terms +90°.
        assert!((rotation_up(wrist, Point2::new(200.0, 200.0)) - FRAC_PI_2).abs() < 1e-12);
        // Fingers down: half a turn.
        assert!((rotation_up(wrist, Point2::new(100.0, 300.0)).abs() - PI).abs() < 1e-12);
    }

    #[test]
    fn tensor_corners_are_the_rectangle_corners_and_the_affine_agrees() {
        let r = RotRect {
            center: Point2::new(300.0, 200.0),
            width: 100.0,
            height: 100.0,
            rotation: FRAC_PI_2,
        };
        // The crop's "up" (tensor −y) points right in the image.
        let top_mid = r.to_image(Point2::new(112.0, 0.0), 224.0);
        assert!(close(top_mid, Point2::new(350.0, 200.0)), "{top_mid}");
        let m = r.tensor_to_image(224.0);
        for (u, v) in [(0.0, 0.0), (224.0, 0.0), (13.0, 97.5), (224.0, 224.0)] {
            let p = r.to_image(Point2::new(u, v), 224.0);
            let q = Point2::new(
                m[0][0] * u + m[0][1] * v + m[0][2],
                m[1][0] * u + m[1][1] * v + m[1][2],
            );
            assert!(close(p, q), "{p} vs {q}");
        }
    }

    #[test]
    fn around_encloses_rotated_points_tightly() {
        let rot = 0.7;
        let truth = RotRect {
            center: Point2::new(50.0, 60.0),
            width: 40.0,
            height: 20.0,
            rotation: rot,
        };
        let r = RotRect::around(&truth.corners(), rot).unwrap();
        assert!(close(r.center, truth.center), "{r:?}");
        assert!((r.width - 40.0).abs() < 1e-9 && (r.height - 20.0).abs() < 1e-9);
        assert!(RotRect::around(&[], 0.0).is_none());
    }

    #[test]
    fn transformation_shifts_along_the_rectangles_own_axes() {
        let r = RotRect {
            center: Point2::new(0.0, 0.0),
            width: 10.0,
            height: 20.0,
            rotation: FRAC_PI_2,
        };
        let t = r.transformed(2.0, 0.0, -0.5, true);
        // −0.5 height along the crop's y axis, which points to image −x.
        assert!(close(t.center, Point2::new(10.0, 0.0)), "{t:?}");
        assert_eq!((t.width, t.height), (40.0, 40.0));
    }

    #[test]
    fn letterbox_is_square_on_the_long_side() {
        let r = RotRect::letterbox(1280.0, 720.0);
        assert_eq!((r.width, r.height), (1280.0, 1280.0));
        let top_left = r.to_image(Point2::new(0.0, 0.0), 192.0);
        assert!(close(top_left, Point2::new(0.0, -280.0)), "{top_left}");
    }
}
