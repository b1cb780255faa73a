//! `arm_path.png` (paper Fig. 13): the planned path against the forward
//! kinematics of the quantised commands, and the error over time.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::{clip, equal_window, t_arm};
use crate::output::figures::{
    c, cell, csv_bytes, e, extent, legend, mesh, padded, text, tick, DrawResult, Figure, Key,
};
use crate::output::style;
use crate::plan::Plan;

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
