//! `workspace.png` (paper Figs. 6–7): the reachable set, its inscribed
//! rectangle and the path scaled into it.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::{equal_window, span_s, time_path};
use crate::output::figures::{c, csv_bytes, e, legend, mesh, text, tick, DrawResult, Figure, Key};
use crate::output::style;
use crate::plan::Plan;
use crate::stages::workspace::Workspace;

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
