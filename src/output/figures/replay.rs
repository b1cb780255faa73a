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

use plotters::coord::Shift;
use plotters::prelude::*;

use super::{
    c, cell, csv_bytes, e, extent, legend, mesh, padded, text, tick, DrawResult, Figure, Key,
};
use crate::arm::kinematics::{Branch, Joints as JointAngles};
use crate::arm::Arm;
use crate::output::style::{self, Rgb};
use crate::output::trajectory::Row;
use crate::plan::Plan;
use crate::stages::workspace::Workspace;
use crate::synth::TruthRow;

/// A video frame as RGB pixels, for a figure's background.
#[derive(Clone, Debug)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    /// `width * height * 3` bytes, row by row.
    pub rgb: Vec<u8>,
}

impl Frame {
    /// The first frame of `video` (after `trim`), if it has one.
    pub fn first_of(
        video: &std::path::Path,
        trim: crate::stages::source::file::Trim,
    ) -> Result<Option<Frame>, crate::stages::source::file::SourceError> {
        let mut src = crate::stages::source::file::VideoSource::open(video, trim)?;
        let mut mat = opencv::core::Mat::default();
        if src.read(&mut mat)?.is_none() {
            return Ok(None);
        }
        Ok(Self::from_bgr(&mat))
    }

    /// An 8-bit BGR OpenCV image as a frame (`None` for any other kind).
    pub fn from_bgr(mat: &opencv::core::Mat) -> Option<Frame> {
        use opencv::prelude::*;
        if mat.typ() != opencv::core::CV_8UC3 || mat.empty() {
            return None;
        }
        let (w, h) = (mat.cols() as usize, mat.rows() as usize);
        let mut rgb = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            for x in 0..w {
                let p = mat.at_2d::<opencv::core::Vec3b>(y as i32, x as i32).ok()?;
                rgb.extend_from_slice(&[p[2], p[1], p[0]]);
            }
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
fn span_s(rows: &[Row]) -> (f64, f64) {
    let t0 = rows.first().map(|r| r.t_s).unwrap_or(0.0);
    let t1 = rows.last().map(|r| r.t_s).unwrap_or(1.0);
    (t0, if t1 > t0 { t1 } else { t0 + 1.0 })
}

/// Draws a polyline in segments coloured by time.
fn time_path<DB: DrawingBackend, X, Y>(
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

/// Paper Fig. 5: the image plane on the left, x(t) and y(t) on the right.
pub struct Detections<'a> {
    pub plan: &'a Plan,
    /// The video's size, pixels.
    pub width: u32,
    pub height: u32,
    /// The first frame, drawn faintly behind the image plane.
    pub background: Option<&'a Frame>,
    /// The demonstration's ground truth (the demo's), drawn where given.
    pub truth: &'a [TruthRow],
    /// The video's name, for the title.
    pub title: String,
}

impl Detections<'_> {
    const HEIGHT: u32 = 720;
    const TITLE: u32 = 40;
    const LEGEND: u32 = 56;
    const RIGHT: u32 = 660;
    /// The image plane's plotting area, sized to the image's aspect.
    fn plane(&self) -> (u32, u32) {
        let aspect = self.width.max(1) as f64 / self.height.max(1) as f64;
        let ph_max = (Self::HEIGHT - Self::TITLE - Self::LEGEND - 50) as f64;
        let ph = ph_max.min(900.0 / aspect);
        ((ph * aspect).round() as u32, ph.round() as u32)
    }
}

impl Figure for Detections<'_> {
    fn size(&self) -> (u32, u32) {
        (self.plane().0 + 90 + Self::RIGHT, Self::HEIGHT)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let rows = &self.plan.rows;
        let (w, h) = (self.width as f64, self.height as f64);
        let (title, rest) = root.split_vertically(Self::TITLE);
        let (body, strip) = rest.split_vertically(Self::HEIGHT - Self::TITLE - Self::LEGEND);
        let (pw, ph) = self.plane();
        let (left, right) = body.split_horizontally(pw + 90);
        let rejected = rows.iter().filter(|r| r.raw.is_some() && !r.kept).count();
        title
            .draw(&Text::new(
                format!(
                    "{}: detections in the image and over time ({} of {} frames, {} rejected as outliers)",
                    self.title,
                    self.plan.detected,
                    rows.len(),
                    rejected
                ),
                (12, 12),
                text(17),
            ))
            .map_err(e)?;
        let span = span_s(rows);
        let smooth: Vec<(f64, [f64; 2])> = rows
            .iter()
            .filter_map(|r| Some((r.t_s, r.smooth?)))
            .collect();
        let kept = |k: bool| {
            rows.iter()
                .filter(move |r| r.kept == k)
                .filter_map(|r| Some((r.t_s, r.raw?)))
        };
        // Image pixels: the centre of column c is x = c, so the image spans
        // -0.5 .. w-0.5; y is drawn downwards, as in the image (negated).
        let (xr, yr) = ((-0.5)..(w - 0.5), (-(h - 0.5))..0.5);
        let down = |v: &f64| tick(-v, 0);
        let across = |v: &f64| tick(*v, 0);
        let mut plane = ChartBuilder::on(&left)
            .margin_top(10)
            .margin_left(10)
            .margin_right(20)
            .margin_bottom(body.dim_in_pixel().1.saturating_sub(ph + 50))
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(xr.clone(), yr.clone())
            .map_err(e)?;
        mesh(&mut plane.configure_mesh())
            .disable_mesh()
            .x_desc("x (px)")
            .y_desc("y (px, down)")
            .x_label_formatter(&across)
            .y_label_formatter(&down)
            .draw()
            .map_err(e)?;
        if let Some(bg) = self.background {
            let (aw, ah) = plane.plotting_area().dim_in_pixel();
            if let Some(el) =
                BitMapElement::with_owned_buffer((xr.start, yr.end), (aw, ah), bg.faint(aw, ah))
            {
                plane.plotting_area().draw(&el).map_err(e)?;
            }
        }
        // The frame's outline.
        plane
            .draw_series(std::iter::once(Rectangle::new(
                [(xr.start, yr.start), (xr.end, yr.end)],
                c(style::INK).stroke_width(1),
            )))
            .map_err(e)?;
        let flip = |p: [f64; 2]| [p[0], -p[1]];
        let img_pts: Vec<(f64, [f64; 2])> = smooth.iter().map(|(t, p)| (*t, flip(*p))).collect();
        plane
            .draw_series(
                kept(true).map(|(_, p)| {
                    Circle::new((p[0], -p[1]), 3, c(style::DETECTION).stroke_width(1))
                }),
            )
            .map_err(e)?;
        // The truth under the path, wider and lighter: where they agree the
        // path runs inside it, where not the truth shows beside it.
        if !self.truth.is_empty() {
            plane
                .draw_series(LineSeries::new(
                    self.truth.iter().map(|t| (t.x_px, -t.y_px)),
                    c(style::TRUTH.lighten(0.3)).stroke_width(5),
                ))
                .map_err(e)?;
        }
        time_path(&mut plane, &img_pts, span, 2)?;
        plane
            .draw_series(
                kept(false)
                    .map(|(_, p)| Cross::new((p[0], -p[1]), 5, c(style::OUTLIER).stroke_width(2))),
            )
            .map_err(e)?;

        // x(t) with x up, y(t) with y down as in the image.
        let panels = right.margin(10, 0, 0, 20).split_evenly((2, 1));
        for (k, panel) in panels.iter().enumerate() {
            let extent_px = if k == 0 { w } else { h };
            let sign = if k == 0 { 1.0 } else { -1.0 };
            let yr = if k == 0 {
                (-0.5)..(w - 0.5)
            } else {
                (-(h - 0.5))..0.5
            };
            let mut chart = ChartBuilder::on(panel)
                .margin(8)
                .x_label_area_size(36)
                .y_label_area_size(56)
                .build_cartesian_2d(span.0..span.1, yr)
                .map_err(e)?;
            let label = |v: &f64| tick(sign * v, 0);
            mesh(&mut chart.configure_mesh())
                .x_desc("t (s)")
                .y_desc(if k == 0 { "x (px)" } else { "y (px, down)" })
                .y_label_formatter(&label)
                .draw()
                .map_err(e)?;
            let _ = extent_px;
            let pick = |p: [f64; 2]| [0.0, sign * p[k]];
            chart
                .draw_series(kept(true).map(|(t, p)| {
                    Circle::new((t, pick(p)[1]), 2, c(style::DETECTION).stroke_width(1))
                }))
                .map_err(e)?;
            let series: Vec<(f64, [f64; 2])> = smooth
                .iter()
                .map(|(t, p)| (*t, [*t, pick(*p)[1]]))
                .collect();
            if !self.truth.is_empty() {
                chart
                    .draw_series(LineSeries::new(
                        self.truth
                            .iter()
                            .map(|t| (t.t_s, sign * if k == 0 { t.x_px } else { t.y_px })),
                        c(style::TRUTH.lighten(0.3)).stroke_width(5),
                    ))
                    .map_err(e)?;
            }
            time_path(&mut chart, &series, span, 2)?;
            chart
                .draw_series(kept(false).map(|(t, p)| {
                    Cross::new((t, pick(p)[1]), 4, c(style::OUTLIER).stroke_width(2))
                }))
                .map_err(e)?;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [
                        (span.0, chart.y_range().start),
                        (span.1, chart.y_range().end),
                    ],
                    c(style::INK).stroke_width(1),
                )))
                .map_err(e)?;
        }
        let mut keys = vec![
            (Key::Circle(style::DETECTION), "detection, kept".to_string()),
            (Key::Cross(style::OUTLIER), "rejected outlier".to_string()),
            (
                Key::Time,
                format!(
                    "smooth path, coloured by time ({:.1} s dark → {:.1} s yellow)",
                    span.0, span.1
                ),
            ),
        ];
        if !self.truth.is_empty() {
            keys.push((
                Key::Line(style::TRUTH.lighten(0.3), 5),
                "ground truth (under the path)".into(),
            ));
        }
        legend(&strip, &keys)
    }

    fn series(&self) -> Result<Vec<u8>, String> {
        let truth = |frame: u64| self.truth.iter().find(|t| t.frame == frame);
        csv_bytes(
            &[
                "frame",
                "t_s",
                "raw_x_px",
                "raw_y_px",
                "kept",
                "smooth_x_px",
                "smooth_y_px",
                "truth_x_px",
                "truth_y_px",
            ],
            self.plan.rows.iter().map(|r| {
                let t = truth(r.frame);
                vec![
                    r.frame.to_string(),
                    format!("{}", r.t_s),
                    cell(r.raw.map(|p| p[0])),
                    cell(r.raw.map(|p| p[1])),
                    if r.raw.is_some() {
                        u8::from(r.kept).to_string()
                    } else {
                        String::new()
                    },
                    cell(r.smooth.map(|p| p[0])),
                    cell(r.smooth.map(|p| p[1])),
                    cell(t.map(|t| t.x_px)),
                    cell(t.map(|t| t.y_px)),
                ]
            }),
        )
    }
}

/// An equal-scale window around some points (metres), for a panel of `w`×`h` px.
fn equal_window(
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
fn clip(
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

/// Paper Figs. 6–7: workspace polygon, inscribed rectangle, scaled path.
pub struct WorkspaceFig<'a> {
    pub plan: &'a Plan,
    pub workspace: &'a Workspace,
}

impl WorkspaceFig<'_> {
    const PLOT: (u32, u32) = (760, 600);
}

impl Figure for WorkspaceFig<'_> {
    fn size(&self) -> (u32, u32) {
        (Self::PLOT.0 + 110, Self::PLOT.1 + 40 + 50 + 56)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let (title, rest) = root.split_vertically(40);
        let (body, strip) = rest.split_vertically(Self::PLOT.1 + 50);
        title
            .draw(&Text::new(
                "workspace (shaded), its inscribed rectangle and the path scaled into it",
                (12, 12),
                text(17),
            ))
            .map_err(e)?;
        let ws = self.workspace;
        let bb = ws.bounding_box();
        let (xr, yr) = equal_window(
            [
                [bb.x0.min(0.0), bb.y0.min(0.0)],
                [bb.x1.max(0.0), bb.y1.max(0.0)],
            ],
            Self::PLOT,
            0.04,
        );
        let mut chart = ChartBuilder::on(&body)
            .margin_top(10)
            .margin_left(10)
            .margin_right(30)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(xr, yr)
            .map_err(e)?;
        mesh(&mut chart.configure_mesh())
            .x_desc("x (m)")
            .y_desc("y (m)")
            .x_label_formatter(&|v| tick(*v, 2))
            .y_label_formatter(&|v| tick(*v, 2))
            .draw()
            .map_err(e)?;
        let poly = |pts: &[[f64; 2]]| pts.iter().map(|p| (p[0], p[1])).collect::<Vec<_>>();
        chart
            .draw_series(std::iter::once(Polygon::new(
                poly(ws.polygon()),
                c(style::WORKSPACE).filled(),
            )))
            .map_err(e)?;
        for hole in ws.holes() {
            chart
                .draw_series(std::iter::once(Polygon::new(poly(hole), WHITE.filled())))
                .map_err(e)?;
        }
        let r = self.plan.scaling.rect;
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(r.x0, r.y0), (r.x1, r.y1)],
                c(style::RECTANGLE).stroke_width(2),
            )))
            .map_err(e)?;
        let rows = &self.plan.rows;
        let path: Vec<(f64, [f64; 2])> =
            rows.iter().filter_map(|r| Some((r.t_s, r.arm?))).collect();
        time_path(&mut chart, &path, span_s(rows), 2)?;
        chart
            .draw_series(std::iter::once(Circle::new(
                (0.0, 0.0),
                5,
                c(style::ARM).filled(),
            )))
            .map_err(e)?;
        legend(
            &strip,
            &[
                (
                    Key::Area(style::WORKSPACE),
                    "reachable within the joint limits".into(),
                ),
                (Key::Line(style::RECTANGLE, 2), "inscribed rectangle".into()),
                (Key::Time, "scaled path, coloured by time".into()),
                (Key::Dot(style::ARM), "shoulder".into()),
            ],
        )
    }

    fn series(&self) -> Result<Vec<u8>, String> {
        let mut rows: Vec<Vec<String>> = Vec::new();
        let mut put = |what: &str, pts: &[[f64; 2]]| {
            for p in pts {
                rows.push(vec![
                    what.to_string(),
                    format!("{}", p[0]),
                    format!("{}", p[1]),
                ]);
            }
        };
        put("workspace", self.workspace.polygon());
        for (i, h) in self.workspace.holes().iter().enumerate() {
            put(&format!("hole{i}"), h);
        }
        let r = self.plan.scaling.rect;
        put(
            "rectangle",
            &[[r.x0, r.y0], [r.x1, r.y0], [r.x1, r.y1], [r.x0, r.y1]],
        );
        let path: Vec<[f64; 2]> = self.plan.rows.iter().filter_map(|r| r.arm).collect();
        put("path", &path);
        csv_bytes(&["series", "x_m", "y_m"], rows)
    }
}

/// The arm's time of a row (the video's where the plan has none).
fn t_arm(r: &Row) -> f64 {
    r.t_arm_s.unwrap_or(r.t_s)
}

/// Paper Fig. 13: planned path vs the path the quantised commands produce,
/// and the error between them over time.
pub struct ArmPath<'a> {
    pub plan: &'a Plan,
}

impl Figure for ArmPath<'_> {
    fn size(&self) -> (u32, u32) {
        (1600, 680)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let plan = self.plan;
        let (title, rest) = root.split_vertically(40);
        let (body, strip) = rest.split_vertically(680 - 40 - 56);
        title
            .draw(&Text::new(
                format!(
                    "planned path vs what the whole-µs servo commands execute: error max {:.3} %, mean {:.3} % of the path's extent ({:.0} mm)",
                    plan.quantisation_max_pct(),
                    plan.quantisation_mean_pct(),
                    1000.0 * plan.extent_m
                ),
                (12, 12),
                text(17),
            ))
            .map_err(e)?;
        let (left, rest) = body.split_horizontally(560);
        let (zoom, right) = rest.split_horizontally(440);
        let planned: Vec<[f64; 2]> = plan.rows.iter().filter_map(|r| r.arm).collect();
        let executed: Vec<[f64; 2]> = plan.rows.iter().filter_map(|r| r.fk).collect();
        let worst = plan
            .rows
            .iter()
            .filter(|r| r.error_m.is_some() && r.fk.is_some() && r.arm.is_some())
            .max_by(|a, b| {
                a.error_m
                    .partial_cmp(&b.error_m)
                    .unwrap_or(std::cmp::Ordering::Equal)
            });
        // Whole path (left), and the neighbourhood of the largest error
        // magnified (middle): at a fraction of a millimetre over a path of
        // decimetres, the two paths differ only under a magnifier.
        let (lw, lh) = left.dim_in_pixel();
        let plot = (lw.saturating_sub(100), lh.saturating_sub(50));
        let (xr, yr) = equal_window(planned.iter().chain(&executed).copied(), plot, 0.06);
        let half = worst
            .and_then(|r| r.error_m)
            .map(|m| (6.0 * m).max(2e-4))
            .unwrap_or(1e-3);
        let centre = worst.and_then(|r| r.fk).unwrap_or([0.0, 0.0]);
        let (zw, zh) = zoom.dim_in_pixel();
        let zplot = (zw.saturating_sub(100), zh.saturating_sub(80));
        let (zx, zy) = equal_window(
            [
                [centre[0] - half, centre[1] - half],
                [centre[0] + half, centre[1] + half],
            ],
            zplot,
            0.0,
        );
        let magnified = (xr.end - xr.start) / (zx.end - zx.start);
        let mm = |v: &f64| tick(1000.0 * *v, 0);
        let mm_fine = |v: &f64| tick(1000.0 * *v, 2);
        for (panel, (xr, yr), fine) in [(&left, (xr, yr), false), (&zoom, (zx, zy), true)] {
            let mut chart = ChartBuilder::on(panel)
                .margin_top(10)
                .margin_left(10)
                .margin_right(20)
                .caption(
                    if fine {
                        format!("around the largest error, x{magnified:.0}")
                    } else {
                        "the whole path".to_string()
                    },
                    text(15),
                )
                .x_label_area_size(40)
                .y_label_area_size(70)
                .build_cartesian_2d(xr.clone(), yr.clone())
                .map_err(e)?;
            mesh(&mut chart.configure_mesh())
                .x_desc("x (mm)")
                .y_desc("y (mm)")
                .x_labels(if fine { 4 } else { 8 })
                .x_label_formatter(if fine { &mm_fine } else { &mm })
                .y_label_formatter(if fine { &mm_fine } else { &mm })
                .draw()
                .map_err(e)?;
            // The planned path wide and pale, the executed one thin and dark
            // on it: where they differ, the dark line leaves the pale band.
            let inside = |p: &[f64; 2]| !fine || (xr.contains(&p[0]) && yr.contains(&p[1]));
            let band = if fine { 3 } else { 5 };
            // Segments are clipped to the window here: plotters would pull
            // an end outside the axes onto the frame, bending the line.
            let window = (xr.clone(), yr.clone());
            for (pts, col, wd) in [
                (&planned, style::PLANNED.lighten(0.45), band),
                (&executed, style::EXECUTED, 1),
            ] {
                chart
                    .draw_series(pts.windows(2).filter_map(|s| {
                        let (a, b) = clip(s[0], s[1], &window)?;
                        Some(PathElement::new(
                            vec![(a[0], a[1]), (b[0], b[1])],
                            c(col).stroke_width(wd),
                        ))
                    }))
                    .map_err(e)?;
            }
            if fine {
                // Each frame's planned point and where its commands land.
                for r in &plan.rows {
                    let (Some(a), Some(f)) = (r.arm, r.fk) else {
                        continue;
                    };
                    if !inside(&a) && !inside(&f) {
                        continue;
                    }
                    chart
                        .draw_series([
                            Circle::new((a[0], a[1]), 4, c(style::PLANNED).stroke_width(2)),
                            Circle::new((f[0], f[1]), 3, c(style::EXECUTED).filled()),
                        ])
                        .map_err(e)?;
                }
            }
            if let Some(p) = worst.and_then(|r| r.fk) {
                chart
                    .draw_series(std::iter::once(Circle::new(
                        (p[0], p[1]),
                        if fine { 12 } else { 9 },
                        c(style::LIMIT).stroke_width(2),
                    )))
                    .map_err(e)?;
            }
        }

        // error(t), mm, on the arm's time.
        let err: Vec<(f64, f64)> = plan
            .rows
            .iter()
            .filter_map(|r| Some((t_arm(r), 1000.0 * r.error_m?)))
            .collect();
        let (t0, t1) = extent(err.iter().map(|p| p.0)).unwrap_or((0.0, 1.0));
        let emax = extent(err.iter().map(|p| p.1)).map(|x| x.1).unwrap_or(0.0);
        let mut ec = ChartBuilder::on(&right)
            .margin_top(10)
            .margin_right(30)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(padded(t0, t1, 0.0), 0.0..(emax * 1.15).max(1e-3))
            .map_err(e)?;
        mesh(&mut ec.configure_mesh())
            .x_desc("t on the arm (s)")
            .y_desc("error (mm)")
            .y_label_formatter(&|v| format!("{v:.2}"))
            .draw()
            .map_err(e)?;
        ec.draw_series(LineSeries::new(
            err.iter().copied(),
            c(style::EXECUTED).stroke_width(1),
        ))
        .map_err(e)?;
        let mean = 1000.0 * plan.quantisation_mean_m;
        ec.draw_series(DashedLineSeries::new(
            [(t0, mean), (t1, mean)],
            6,
            4,
            c(style::PLANNED).stroke_width(2),
        ))
        .map_err(e)?;
        if let Some(r) = worst {
            if let Some(err) = r.error_m {
                ec.draw_series(std::iter::once(Circle::new(
                    (t_arm(r), 1000.0 * err),
                    6,
                    c(style::LIMIT).stroke_width(2),
                )))
                .map_err(e)?;
            }
        }
        legend(
            &strip,
            &[
                (
                    Key::Line(style::PLANNED.lighten(0.45), 5),
                    "planned path".into(),
                ),
                (
                    Key::Circle(style::PLANNED),
                    "planned point of a frame".into(),
                ),
                (
                    Key::Dot(style::EXECUTED),
                    "where its commands put the hand".into(),
                ),
                (
                    Key::Line(style::EXECUTED, 1),
                    "executed: FK of the quantised pulses; right: its distance from the plan"
                        .into(),
                ),
                (
                    Key::Line(style::PLANNED, 2),
                    format!("mean error {mean:.3} mm (dashed)"),
                ),
                (Key::Circle(style::LIMIT), "largest error".into()),
            ],
        )
    }

    fn series(&self) -> Result<Vec<u8>, String> {
        csv_bytes(
            &[
                "frame",
                "t_s",
                "t_arm_s",
                "planned_x_m",
                "planned_y_m",
                "executed_x_m",
                "executed_y_m",
                "error_mm",
            ],
            self.plan.rows.iter().map(|r| {
                vec![
                    r.frame.to_string(),
                    format!("{}", r.t_s),
                    cell(r.t_arm_s),
                    cell(r.arm.map(|p| p[0])),
                    cell(r.arm.map(|p| p[1])),
                    cell(r.fk.map(|p| p[0])),
                    cell(r.fk.map(|p| p[1])),
                    cell(r.error_m.map(|m| 1000.0 * m)),
                ]
            }),
        )
    }
}

/// The joints over the arm's time against the arm file's limits.
pub struct Joints<'a> {
    pub plan: &'a Plan,
    pub arm: &'a Arm,
}

/// Arm times at which the elbow changes branch (between two rows).
pub fn branch_changes(rows: &[Row]) -> Vec<f64> {
    let mut out = Vec::new();
    let mut last: Option<(f64, Branch)> = None;
    for r in rows {
        let Some(d) = r.theta_deg else { continue };
        let b = JointAngles::from_deg(d[0], d[1]).branch();
        if let Some((t, lb)) = last {
            if lb != b {
                out.push((t + t_arm(r)) / 2.0);
            }
        }
        last = Some((t_arm(r), b));
    }
    out
}

impl Figure for Joints<'_> {
    fn size(&self) -> (u32, u32) {
        (1200, 1100)
    }

    // Joints and limits are indexed together: [shoulder, elbow].
    #[allow(clippy::needless_range_loop)]
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let plan = self.plan;
        let arm = self.arm;
        let timing = &plan.timing;
        let (title, rest) = root.split_vertically(40);
        let (body, strip) = rest.split_vertically(1100 - 40 - 56);
        let scaled = match timing.scaling {
            crate::plan::timing::TimeScaling::WithinLimits => {
                "within the limits as demonstrated".into()
            }
            crate::plan::timing::TimeScaling::Scaled { factor } => {
                format!("time-scaled x{factor:.3} to keep them")
            }
        };
        let flips = branch_changes(&plan.rows);
        title
            .draw(&Text::new(
                format!(
                    "joints on the arm's time against {}'s limits: {scaled}; {} elbow branch change{}",
                    arm.name,
                    flips.len(),
                    if flips.len() == 1 { "" } else { "s" }
                ),
                (12, 12),
                text(17),
            ))
            .map_err(e)?;
        let rows: Vec<&Row> = plan.rows.iter().filter(|r| r.theta_deg.is_some()).collect();
        let (t0, t1) = extent(rows.iter().map(|r| t_arm(r))).unwrap_or((0.0, 1.0));
        let t1 = if t1 > t0 { t1 } else { t0 + 1.0 };
        let panels = body.split_evenly((4, 1));
        let lim = [arm.kin.shoulder, arm.kin.elbow];
        let servo = [&arm.shoulder_servo, &arm.elbow_servo];
        let joint_col = [style::SHOULDER, style::ELBOW];
        type Pick = dyn Fn(&Row) -> Option<[f64; 2]>;
        let angle: &Pick = &|r| r.theta_deg;
        let pulse: &Pick = &|r| r.pulse_us.map(|p| [p[0] as f64, p[1] as f64]);
        let speed: &Pick = &|r| r.speed_deg_s;
        let accel: &Pick = &|r| r.accel_deg_s2;
        let lines = |k: usize| -> [[f64; 2]; 2] {
            match k {
                0 => [
                    [lim[0].min_deg, lim[0].max_deg],
                    [lim[1].min_deg, lim[1].max_deg],
                ],
                1 => [
                    [servo[0].min_us as f64, servo[0].max_us as f64],
                    [servo[1].min_us as f64, servo[1].max_us as f64],
                ],
                2 => [0, 1].map(|j| {
                    let m = timing.limits[j].max_speed_deg_s;
                    [-m, m]
                }),
                _ => [0, 1].map(|j| {
                    let m = timing.limits[j].max_accel_deg_s2;
                    [-m, m]
                }),
            }
        };
        let desc = ["angle (°)", "pulse (µs)", "speed (°/s)", "accel (°/s²)"];
        for (k, (panel, pick)) in panels.iter().zip([angle, pulse, speed, accel]).enumerate() {
            let limits = lines(k);
            let vals = rows
                .iter()
                .filter_map(|r| pick(r))
                .flat_map(|v| v.into_iter())
                .chain(limits.iter().flatten().copied());
            let (lo, hi) = extent(vals).unwrap_or((0.0, 1.0));
            let mut chart = ChartBuilder::on(panel)
                .margin(8)
                .margin_right(150)
                .x_label_area_size(if k == 3 { 36 } else { 24 })
                .y_label_area_size(70)
                .build_cartesian_2d(t0..t1, padded(lo, hi, 0.05))
                .map_err(e)?;
            mesh(&mut chart.configure_mesh())
                .x_desc(if k == 3 { "t on the arm (s)" } else { "" })
                .y_desc(desc[k])
                .x_label_formatter(&|v| tick(*v, 1))
                .y_label_formatter(&|v| tick(*v, 0))
                .draw()
                .map_err(e)?;
            let yr = chart.y_range();
            for t in &flips {
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(*t, yr.start), (*t, yr.end)],
                        c(style::LIMIT).mix(0.5).stroke_width(6),
                    )))
                    .map_err(e)?;
            }
            // One line per limit value: a limit both joints share is
            // drawn once, in ink, and labelled for both.
            for m in 0..2 {
                let shared = limits[0][m] == limits[1][m];
                let which = if m == 0 { "min" } else { "max" };
                let lines: Vec<(String, f64, Rgb)> = if shared {
                    vec![(format!("θ1, θ2 {which}"), limits[0][m], style::INK)]
                } else {
                    (0..2)
                        .map(|j| (format!("θ{} {which}", j + 1), limits[j][m], joint_col[j]))
                        .collect()
                };
                for (name, v, col) in lines {
                    chart
                        .draw_series(DashedLineSeries::new(
                            [(t0, v), (t1, v)],
                            8,
                            5,
                            c(col).stroke_width(1),
                        ))
                        .map_err(e)?;
                    chart
                        .draw_series(std::iter::once(
                            EmptyElement::at((t1, v))
                                + Text::new(
                                    format!("{name} {}", tick(v, 0)),
                                    (6, -7),
                                    text(12).color(&c(col)),
                                ),
                        ))
                        .map_err(e)?;
                }
            }
            for j in 0..2 {
                chart
                    .draw_series(LineSeries::new(
                        rows.iter().filter_map(|r| Some((t_arm(r), pick(r)?[j]))),
                        c(joint_col[j]).stroke_width(2),
                    ))
                    .map_err(e)?;
            }
        }
        let mut keys =
            vec![
            (Key::Line(style::SHOULDER, 2), "shoulder (θ1, servo 1)".to_string()),
            (Key::Line(style::ELBOW, 2), "elbow (θ2, servo 2)".to_string()),
            (
                Key::Line(style::INK, 1),
                "dashed: the arm file's limits (joint range, servo pulses, max_speed, max_accel)"
                    .to_string(),
            ),
        ];
        if !flips.is_empty() {
            keys.push((
                Key::Area(style::LIMIT.lighten(0.5)),
                "elbow branch change".to_string(),
            ));
        }
        legend(&strip, &keys)
    }

    fn series(&self) -> Result<Vec<u8>, String> {
        let pair = |v: Option<[f64; 2]>| [cell(v.map(|v| v[0])), cell(v.map(|v| v[1]))];
        csv_bytes(
            &[
                "frame",
                "t_s",
                "t_arm_s",
                "theta1_deg",
                "theta2_deg",
                "pulse1_us",
                "pulse2_us",
                "speed1_deg_s",
                "speed2_deg_s",
                "accel1_deg_s2",
                "accel2_deg_s2",
                "elbow_branch",
            ],
            self.plan.rows.iter().map(|r| {
                let mut v = vec![r.frame.to_string(), format!("{}", r.t_s), cell(r.t_arm_s)];
                v.extend(pair(r.theta_deg));
                v.extend(pair(r.pulse_us.map(|p| [p[0] as f64, p[1] as f64])));
                v.extend(pair(r.speed_deg_s));
                v.extend(pair(r.accel_deg_s2));
                v.push(
                    r.theta_deg
                        .map(|d| match JointAngles::from_deg(d[0], d[1]).branch() {
                            Branch::ElbowUp => "up".to_string(),
                            Branch::ElbowDown => "down".to_string(),
                        })
                        .unwrap_or_default(),
                );
                v
            }),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(frame: u64, t: f64, theta2: f64) -> Row {
        Row {
            frame,
            t_s: t,
            theta_deg: Some([30.0, theta2]),
            ..Row::default()
        }
    }

    #[test]
    fn branch_changes_are_found_between_rows() {
        let rows = [
            row(0, 0.0, 20.0),
            row(1, 1.0, 10.0),
            row(2, 2.0, -10.0),
            row(3, 3.0, -5.0),
        ];
        assert_eq!(branch_changes(&rows), [1.5]);
        assert!(branch_changes(&rows[..2]).is_empty());
    }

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
}
