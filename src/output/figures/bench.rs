//! The figure of `mimic bench`: can this machine mirror live?
//!
//! Left, end-to-end latency (capture → command) by percentile; middle, the
//! p99 of each second of every run; right, each stage's service time (p50
//! bar, p99 whisker). Latency is on log axes, so the median and a tail 30×
//! longer both show. Every panel draws the frame budget of each rate
//! (1000/fps ms: a stage slower than that drops frames) and the middle and
//! left ones the live target, p99 ≤ [`TARGET_P99_MS`]. The legend sits in
//! its own strip under the panels and hides nothing.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::{c, csv_bytes, e, extent, legend, mesh, text, DrawResult, Figure, Key};
use crate::app::bench::{BenchError, BenchReport, RunResult};
use crate::output::style::{self, Rgb};

/// The live target for end-to-end p99 (README, *Latency*), ms.
pub const TARGET_P99_MS: f64 = 5.0;

/// The bench figure of a report.
pub struct BenchFig<'a> {
    pub report: &'a BenchReport,
}

/// Writes the figure of `report` (latency by percentile, each second's p99
/// and each stage's service time, against the frame budget and the live
/// target) as PNG at `path`, with the same figure as `.svg` and its series
/// as `.csv` beside it.
pub fn write_plot(report: &BenchReport, path: &Path) -> Result<(), BenchError> {
    super::write(&BenchFig { report }, path).map_err(|e| BenchError::Write {
        path: path.display().to_string(),
        reason: e.to_string(),
    })
}

/// One curve: a run or one of its baselines.
struct Curve<'a> {
    label: String,
    colour: Rgb,
    main: bool,
    run: &'a RunResult,
}

impl BenchFig<'_> {
    fn curves(&self) -> Vec<Curve<'_>> {
        let mut next = style::SERIES.iter().copied().cycle();
        let mut out = Vec::new();
        for r in &self.report.runs {
            out.push(Curve {
                label: format!("{} fps {} {}", r.fps, r.detector, r.mode),
                colour: next.next().unwrap_or(style::INK),
                main: true,
                run: r,
            });
            for b in &r.baselines {
                let name = if b.mode == "floor" {
                    "floor (one thread)"
                } else {
                    b.transport.as_str()
                };
                out.push(Curve {
                    label: format!("{} fps {} {name}", r.fps, r.detector),
                    colour: next.next().unwrap_or(style::INK),
                    main: false,
                    run: b,
                });
            }
        }
        out
    }

    /// The distinct frame rates, ascending.
    fn rates(&self) -> Vec<f64> {
        let mut r: Vec<f64> = self.report.runs.iter().map(|r| r.fps).collect();
        r.sort_by(f64::total_cmp);
        r.dedup();
        r
    }
}

/// -log10(1 - q): 1 at the 90th percentile, 2 at the 99th, ...
fn nines(q: f64) -> f64 {
    -(1.0 - q.min(0.99999)).log10()
}

fn ms_label(v: f64) -> String {
    if v >= 10.0 {
        format!("{v:.0}")
    } else if v >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// A log range covering `values` and the marks, out to whole decades.
fn log_span(values: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (lo, hi) = extent(values.filter(|v| *v > 0.0)).unwrap_or((0.1, 10.0));
    let lo = 10f64.powf(lo.log10().floor());
    let hi = 10f64.powf(hi.log10().ceil()).max(lo * 10.0);
    lo..hi
}

impl Figure for BenchFig<'_> {
    fn size(&self) -> (u32, u32) {
        (1600, 700)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let rep = self.report;
        let curves = self.curves();
        let rates = self.rates();
        let budgets: Vec<f64> = rates.iter().map(|f| 1000.0 / f.max(1e-9)).collect();
        let (title, rest) = root.split_vertically(40);
        let (body, strip) = rest.split_vertically(700 - 40 - 110);
        title
            .draw(&Text::new(
                format!(
                    "end-to-end latency, capture → command: {} | {} | warm-up {:.1} s excluded",
                    rep.source, rep.machine.cpu, rep.warmup_s
                ),
                (12, 12),
                text(16),
            ))
            .map_err(e)?;
        let cols = body.split_evenly((1, 3));
        let marks = budgets.iter().copied().chain([TARGET_P99_MS]);
        let budget_lines = |x0: f64, x1: f64| {
            budgets
                .iter()
                .zip(&rates)
                .map(move |(b, f)| (format!("budget {f} fps"), *b, x0, x1))
        };

        // Left: latency by percentile.
        let spectra: Vec<(&Curve, Vec<(f64, f64)>)> = curves
            .iter()
            .map(|cv| {
                let pts = cv
                    .run
                    .e2e_spectrum
                    .iter()
                    .filter(|p| p[0] < 1.0)
                    .map(|p| (nines(p[0]).min(4.0), p[1].max(1.0) / 1000.0))
                    .collect();
                (cv, pts)
            })
            .collect();
        let yr = log_span(
            spectra
                .iter()
                .flat_map(|(_, p)| p.iter().map(|q| q.1))
                .chain(marks.clone()),
        );
        let mut left = ChartBuilder::on(&cols[0])
            .margin(10)
            .margin_right(20)
            .caption("by percentile", text(15))
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..4.0, yr.clone().log_scale())
            .map_err(e)?;
        let pct = |x: &f64| {
            let q = 100.0 * (1.0 - 10f64.powf(-x));
            if q < 99.0 {
                format!("{q:.0}%")
            } else {
                format!("{}%", (q * 100.0).round() / 100.0)
            }
        };
        mesh(&mut left.configure_mesh())
            .x_labels(5)
            .x_label_formatter(&pct)
            .y_label_formatter(&|v| ms_label(*v))
            .x_desc("percentile")
            .y_desc("latency (ms, log)")
            .draw()
            .map_err(e)?;
        for (label, b, x0, x1) in budget_lines(0.0, 4.0) {
            limit_line(&mut left, x0, x1, b, &label, 2)?;
        }
        limit_line(&mut left, 0.0, 4.0, TARGET_P99_MS, "target p99", 1)?;
        for (cv, pts) in &spectra {
            left.draw_series(LineSeries::new(
                pts.iter().copied(),
                c(cv.colour).stroke_width(if cv.main { 2 } else { 1 }),
            ))
            .map_err(e)?;
        }

        // Middle: each second's p99.
        let secs = rep
            .runs
            .iter()
            .map(|r| r.e2e_per_second_us.len())
            .max()
            .unwrap_or(0)
            .max(2) as f64;
        let per_s: Vec<(&Curve, Vec<(f64, f64)>)> = curves
            .iter()
            .filter(|cv| cv.main)
            .map(|cv| {
                let pts = cv
                    .run
                    .e2e_per_second_us
                    .iter()
                    .enumerate()
                    .map(|(i, p)| ((i + 1) as f64, p[1].max(1) as f64 / 1000.0))
                    .collect();
                (cv, pts)
            })
            .collect();
        let yr2 = log_span(
            per_s
                .iter()
                .flat_map(|(_, p)| p.iter().map(|q| q.1))
                .chain(marks.clone()),
        );
        let mut mid = ChartBuilder::on(&cols[1])
            .margin(10)
            .margin_right(20)
            .caption("p99 of each second of the run", text(15))
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.5..secs + 0.5, yr2.log_scale())
            .map_err(e)?;
        mesh(&mut mid.configure_mesh())
            .x_labels((secs as usize).min(12))
            .x_label_formatter(&|v| {
                if (v - v.round()).abs() < 1e-6 {
                    format!("{v:.0}")
                } else {
                    String::new()
                }
            })
            .y_label_formatter(&|v| ms_label(*v))
            .x_desc("second of the run")
            .y_desc("p99 (ms, log)")
            .draw()
            .map_err(e)?;
        for (label, b, x0, x1) in budget_lines(0.5, secs + 0.5) {
            limit_line(&mut mid, x0, x1, b, &label, 2)?;
        }
        limit_line(&mut mid, 0.5, secs + 0.5, TARGET_P99_MS, "target p99", 1)?;
        for (cv, pts) in &per_s {
            mid.draw_series(LineSeries::new(
                pts.iter().copied(),
                c(cv.colour).stroke_width(2),
            ))
            .map_err(e)?;
            mid.draw_series(
                pts.iter()
                    .map(|p| Circle::new(*p, 3, c(cv.colour).filled())),
            )
            .map_err(e)?;
        }

        // Right: per-stage service time of the main runs.
        let mains: Vec<&Curve> = curves.iter().filter(|cv| cv.main).collect();
        let mut stages: Vec<String> = Vec::new();
        for cv in &mains {
            for s in &cv.run.stages {
                if !stages.contains(&s.name) {
                    stages.push(s.name.clone());
                }
            }
        }
        let xr = log_span(
            mains
                .iter()
                .flat_map(|cv| cv.run.stages.iter())
                .flat_map(|s| [s.p50_us as f64 / 1000.0, s.p99_us as f64 / 1000.0])
                .map(|v| v.max(0.001))
                .chain(budgets.iter().copied()),
        );
        let n = stages.len().max(1) as f64;
        let mut right = ChartBuilder::on(&cols[2])
            .margin(10)
            .margin_right(20)
            .caption("service time per stage (bar p50, line to p99)", text(15))
            .x_label_area_size(40)
            .y_label_area_size(80)
            .build_cartesian_2d(xr.clone().log_scale(), -0.5..n - 0.5)
            .map_err(e)?;
        let stage_label = |v: &f64| {
            let i = v.round();
            if (v - i).abs() < 0.01 && i >= 0.0 {
                stages
                    .get((n - 1.0 - i) as usize)
                    .cloned()
                    .unwrap_or_default()
            } else {
                String::new()
            }
        };
        mesh(&mut right.configure_mesh())
            .disable_y_mesh()
            .y_labels(stages.len().max(1) * 4 + 1)
            .y_label_formatter(&stage_label)
            .x_label_formatter(&|v| ms_label(*v))
            .x_desc("ms per message (log)")
            .draw()
            .map_err(e)?;
        let band = 0.8 / mains.len().max(1) as f64;
        for (k, cv) in mains.iter().enumerate() {
            for s in &cv.run.stages {
                let Some(i) = stages.iter().position(|n| *n == s.name) else {
                    continue;
                };
                let y = (n - 1.0 - i as f64) + 0.4 - band * (k as f64 + 0.5);
                let (p50, p99) = (
                    (s.p50_us as f64 / 1000.0).max(xr.start),
                    (s.p99_us as f64 / 1000.0).max(xr.start),
                );
                right
                    .draw_series(std::iter::once(Rectangle::new(
                        [(xr.start, y - band * 0.4), (p50, y + band * 0.4)],
                        c(cv.colour).filled(),
                    )))
                    .map_err(e)?;
                right
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(p50, y), (p99, y)],
                        c(cv.colour).stroke_width(2),
                    )))
                    .map_err(e)?;
                right
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(p99, y - band * 0.3), (p99, y + band * 0.3)],
                        c(cv.colour).stroke_width(2),
                    )))
                    .map_err(e)?;
            }
        }
        for (k, (b, f)) in budgets.iter().zip(&rates).enumerate() {
            right
                .draw_series(DashedLineSeries::new(
                    [(*b, -0.5), (*b, n - 0.5)],
                    6,
                    4,
                    c(style::LIMIT).stroke_width(2),
                ))
                .map_err(e)?;
            right
                .draw_series(std::iter::once(
                    EmptyElement::at((*b, n - 0.5))
                        + Text::new(
                            format!("{f} fps"),
                            (4, 2 + 14 * k as i32),
                            text(12).color(&c(style::LIMIT)),
                        ),
                ))
                .map_err(e)?;
        }

        let mut keys: Vec<(Key, String)> = curves
            .iter()
            .map(|cv| {
                let key = if cv.main {
                    Key::LineDots(cv.colour)
                } else {
                    Key::Line(cv.colour, 1)
                };
                let extra = if cv.main {
                    ""
                } else {
                    " (baseline, left only)"
                };
                (key, format!("{}{extra}", cv.label))
            })
            .collect();
        keys.push((
            Key::Line(style::LIMIT, 2),
            "frame budget 1000/fps (dashed)".into(),
        ));
        keys.push((
            Key::Line(style::LIMIT, 1),
            format!("target p99 ≤ {TARGET_P99_MS} ms (dashed)"),
        ));
        legend(&strip, &keys)
    }

    fn series(&self) -> Result<Vec<u8>, String> {
        let mut rows = Vec::new();
        for cv in self.curves() {
            for p in &cv.run.e2e_spectrum {
                rows.push(vec![
                    "e2e_by_quantile".into(),
                    cv.label.clone(),
                    format!("{}", p[0]),
                    format!("{}", p[1] / 1000.0),
                ]);
            }
            if cv.main {
                for (i, p) in cv.run.e2e_per_second_us.iter().enumerate() {
                    rows.push(vec![
                        "p99_per_second".into(),
                        cv.label.clone(),
                        (i + 1).to_string(),
                        format!("{}", p[1] as f64 / 1000.0),
                    ]);
                }
                for s in &cv.run.stages {
                    for (what, v) in [("stage_p50", s.p50_us), ("stage_p99", s.p99_us)] {
                        rows.push(vec![
                            what.into(),
                            cv.label.clone(),
                            s.name.clone(),
                            format!("{}", v as f64 / 1000.0),
                        ]);
                    }
                }
            }
        }
        csv_bytes(&["panel", "run", "x", "ms"], rows)
    }
}

/// A dashed horizontal limit across `x0..x1` at `y`, labelled at its right end.
fn limit_line<DB: DrawingBackend, X>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<X, plotters::coord::combinators::LogCoord<f64>>>,
    x0: f64,
    x1: f64,
    y: f64,
    label: &str,
    width: u32,
) -> DrawResult
where
    X: plotters::coord::ranged1d::Ranged<ValueType = f64>,
{
    chart
        .draw_series(DashedLineSeries::new(
            [(x0, y), (x1, y)],
            6,
            4,
            c(style::LIMIT).stroke_width(width),
        ))
        .map_err(e)?;
    chart
        .draw_series(std::iter::once(
            EmptyElement::at((x1, y))
                + Text::new(
                    format!("{label} {} ms", ms_label(y)),
                    (-130, -15),
                    text(12).color(&c(style::LIMIT)),
                ),
        ))
        .map_err(e)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nines_and_log_spans() {
        assert!((nines(0.99) - 2.0).abs() < 1e-9);
        assert_eq!(log_span([1.6, 44.0].into_iter()), 1.0..100.0);
        assert_eq!(log_span([0.3, 0.9].into_iter()), 0.1..1.0);
        assert_eq!(log_span(std::iter::empty()), 0.1..10.0);
        assert_eq!(ms_label(33.33), "33");
        assert_eq!(ms_label(5.0), "5.0");
    }
}
