//! The figures of a replay, after the paper's.
//!
//! * [`Detections`] (`detections.png`, paper Fig. 5): the detections on the
//!   first frame of the video, rejected ones crossed out, the smooth path
//!   coloured by time, and x(t), y(t); the demo adds its ground truth;
//! * [`WorkspaceFig`] (`workspace.png`, Figs. 6–7): the reachable set, its
//!   inscribed rectangle and the path scaled into it;
//! * [`ArmPath`] (`arm_path.png`, Fig. 13): the planned path against the
//!   forward kinematics of the quantised commands, and the error over time;
//! * [`Joints`] (`joints.png`): θ1, θ2, the servo pulses, joint speed and
//!   acceleration on the arm's time, against the arm file's limits, with
//!   every elbow branch change marked.

mod arm_path;
mod detections;
mod joints;
mod workspace;

pub use arm_path::ArmPath;
pub use detections::Detections;
pub use joints::{branch_changes, Joints};
pub use workspace::WorkspaceFig;

use plotters::prelude::*;

use super::{c, e, extent, padded, DrawResult};
use crate::output::style;
use crate::output::trajectory::Row;

/// A video frame as RGB pixels, for a figure's background.
#[derive(Clone, Debug)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    /// `width * height * 3` bytes, row by row.
    pub rgb: Vec<u8>,
}

impl Frame {
    /// An 8-bit BGR OpenCV image as a frame (`None` for any other kind).
    pub fn from_bgr(mat: &impl opencv::core::MatTraitConst) -> Option<Frame> {
        use opencv::prelude::*;
        if mat.typ() != opencv::core::CV_8UC3 || mat.empty() {
            return None;
        }
        let (w, h) = (mat.cols() as usize, mat.rows() as usize);
        let mut rgb = Vec::with_capacity(w * h * 3);
        // Row by row (a frame's rows may be padded): one call per row, not
        // per pixel, which cost 45 ms for a 720p frame.
        for y in 0..h {
            let row = mat.at_row::<opencv::core::Vec3b>(y as i32).ok()?;
            rgb.extend(row.iter().flat_map(|p| [p[2], p[1], p[0]]));
        }
        Some(Frame {
            width: w as u32,
            height: h as u32,
            rgb,
        })
    }

    /// The frame resampled (bilinear) to `w`×`h`, in grey, faded towards
    /// white so that the marks drawn over it stay readable.
    fn faint(&self, w: u32, h: u32) -> Vec<u8> {
        let (sw, sh) = (self.width as usize, self.height as usize);
        let mut out = Vec::with_capacity(w as usize * h as usize * 3);
        let grey = |x: usize, y: usize| {
            let i = (y * sw + x) * 3;
            0.299 * self.rgb[i] as f64
                + 0.587 * self.rgb[i + 1] as f64
                + 0.114 * self.rgb[i + 2] as f64
        };
        for oy in 0..h as usize {
            let fy = ((oy as f64 + 0.5) * sh as f64 / h as f64 - 0.5).clamp(0.0, (sh - 1) as f64);
            let (y0, v) = (fy.floor() as usize, fy - fy.floor());
            let y1 = (y0 + 1).min(sh - 1);
            for ox in 0..w as usize {
                let fx =
                    ((ox as f64 + 0.5) * sw as f64 / w as f64 - 0.5).clamp(0.0, (sw - 1) as f64);
                let (x0, u) = (fx.floor() as usize, fx - fx.floor());
                let x1 = (x0 + 1).min(sw - 1);
                let g = (1.0 - v) * ((1.0 - u) * grey(x0, y0) + u * grey(x1, y0))
                    + v * ((1.0 - u) * grey(x0, y1) + u * grey(x1, y1));
                let faded = (255.0 - (255.0 - g) * 0.4).round() as u8;
                out.extend_from_slice(&[faded, faded, faded]);
            }
        }
        out
    }
}

/// The time span of a plan's rows, video time.
pub(super) fn span_s(rows: &[Row]) -> (f64, f64) {
    let t0 = rows.first().map(|r| r.t_s).unwrap_or(0.0);
    let t1 = rows.last().map(|r| r.t_s).unwrap_or(1.0);
    (t0, if t1 > t0 { t1 } else { t0 + 1.0 })
}

/// Draws a polyline in segments coloured by time.
pub(super) fn time_path<DB: DrawingBackend, X, Y>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<X, Y>>,
    pts: &[(f64, [f64; 2])],
    (t0, t1): (f64, f64),
    width: u32,
) -> DrawResult
where
    X: plotters::coord::ranged1d::Ranged<ValueType = f64>,
    Y: plotters::coord::ranged1d::Ranged<ValueType = f64>,
{
    chart
        .draw_series(pts.windows(2).map(|w| {
            let f = ((w[0].0 + w[1].0) / 2.0 - t0) / (t1 - t0);
            PathElement::new(
                vec![(w[0].1[0], w[0].1[1]), (w[1].1[0], w[1].1[1])],
                c(style::time_colour(f)).stroke_width(width),
            )
        }))
        .map_err(e)?;
    Ok(())
}

/// An equal-scale window around some points (metres), for a panel of `w`×`h` px.
pub(super) fn equal_window(
    pts: impl IntoIterator<Item = [f64; 2]>,
    (w, h): (u32, u32),
    pad: f64,
) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let pts: Vec<[f64; 2]> = pts.into_iter().collect();
    let (x0, x1) = extent(pts.iter().map(|p| p[0])).unwrap_or((0.0, 1.0));
    let (y0, y1) = extent(pts.iter().map(|p| p[1])).unwrap_or((0.0, 1.0));
    let (xr, yr) = (padded(x0, x1, pad), padded(y0, y1, pad));
    let s = ((xr.end - xr.start) / w.max(1) as f64).max((yr.end - yr.start) / h.max(1) as f64);
    let (cx, cy) = ((xr.start + xr.end) / 2.0, (yr.start + yr.end) / 2.0);
    let (hw, hh) = (s * w as f64 / 2.0, s * h as f64 / 2.0);
    ((cx - hw)..(cx + hw), (cy - hh)..(cy + hh))
}

/// The part of the segment `a`–`b` inside a window (Liang–Barsky), if any.
pub(super) fn clip(
    a: [f64; 2],
    b: [f64; 2],
    (xr, yr): &(std::ops::Range<f64>, std::ops::Range<f64>),
) -> Option<([f64; 2], [f64; 2])> {
    let d = [b[0] - a[0], b[1] - a[1]];
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-d[0], a[0] - xr.start),
        (d[0], xr.end - a[0]),
        (-d[1], a[1] - yr.start),
        (d[1], yr.end - a[1]),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    (t0 <= t1).then(|| {
        let at = |t: f64| [a[0] + t * d[0], a[1] + t * d[1]];
        (at(t0), at(t1))
    })
}

/// The arm's time of a row (the video's where the plan has none).
pub(super) fn t_arm(r: &Row) -> f64 {
    r.t_arm_s.unwrap_or(r.t_s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segments_are_clipped_to_the_window() {
        let w = (0.0..1.0, 0.0..1.0);
        assert_eq!(
            clip([0.5, 0.5], [0.6, 0.6], &w),
            Some(([0.5, 0.5], [0.6, 0.6]))
        );
        assert_eq!(
            clip([-1.0, 0.5], [2.0, 0.5], &w),
            Some(([0.0, 0.5], [1.0, 0.5]))
        );
        assert_eq!(clip([2.0, 2.0], [3.0, 3.0], &w), None);
    }

    #[test]
    fn the_faint_background_is_light_and_resized() {
        let f = Frame {
            width: 2,
            height: 2,
            rgb: vec![0; 12],
        };
        let px = f.faint(4, 3);
        assert_eq!(px.len(), 4 * 3 * 3);
        // Black becomes a light grey: 255 - 255 * 0.4.
        assert!(px.iter().all(|&v| v == 153), "{px:?}");
    }

    #[test]
    fn a_bgr_image_becomes_rgb_rows_also_from_a_padded_view() {
        use opencv::core::{Mat, Rect, Scalar, Vec3b, CV_8UC3};
        use opencv::prelude::*;
        let mut m = Mat::new_rows_cols_with_default(3, 4, CV_8UC3, Scalar::all(0.0)).unwrap();
        for y in 0..3 {
            for x in 0..4 {
                *m.at_2d_mut::<Vec3b>(y, x).unwrap() = Vec3b::from([x as u8, y as u8, 200]);
            }
        }
        let f = Frame::from_bgr(&m).unwrap();
        assert_eq!((f.width, f.height), (4, 3));
        // Pixel (x=3, y=2): B=3, G=2, R=200 becomes R, G, B.
        let i = (2 * 4 + 3) * 3;
        assert_eq!(&f.rgb[i..i + 3], &[200, 2, 3]);
        // A view whose rows are not contiguous: columns 1..3 of rows 1..3.
        let view = Mat::roi(&m, Rect::new(1, 1, 2, 2)).unwrap();
        let v = Frame::from_bgr(&view).unwrap();
        assert_eq!((v.width, v.height), (2, 2));
        assert_eq!(v.rgb, vec![200, 1, 1, 200, 1, 2, 200, 2, 1, 200, 2, 2]);
        let grey =
            Mat::new_rows_cols_with_default(2, 2, opencv::core::CV_8UC1, Scalar::all(0.0)).unwrap();
        assert!(Frame::from_bgr(&grey).is_none());
    }
}
