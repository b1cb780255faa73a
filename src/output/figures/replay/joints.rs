//! `joints.png`: θ1, θ2, the servo pulses, joint speed and acceleration on
//! the arm's time against the arm file's limits, elbow branch changes marked.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::t_arm;
use crate::arm::kinematics::{Branch, Joints as JointAngles};
use crate::arm::Arm;
use crate::output::figures::{
    c, cell, csv_bytes, e, extent, legend, mesh, padded, text, tick, DrawResult, Figure, Key,
};
use crate::output::style::{self, Rgb};
use crate::output::trajectory::Row;
use crate::plan::Plan;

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
}
