//! `detections.png` (paper Fig. 5): the detections on the first frame,
//! rejected ones crossed out, the smooth path coloured by time, and x(t), y(t).

use plotters::coord::Shift;
use plotters::prelude::*;

use super::{span_s, time_path, Frame};
use crate::output::figures::{
    c, cell, csv_bytes, e, legend, mesh, text, tick, DrawResult, Figure, Key,
};
use crate::output::style;
use crate::plan::Plan;
use crate::synth::TruthRow;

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
