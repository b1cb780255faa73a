//! The overlay video (`--render`): what the method saw and what the arm does.
//!
//! Left: the demonstration with the raw detection of each frame (green when
//! kept, a red cross when rejected as an outlier), the smooth path so far and
//! the current smooth point. Right: the 2-link arm drawn in its workspace,
//! following the commanded angles, with its planned path and the trace of the
//! executed (quantised-command) end effector. The video is decoded a second
//! time rather than kept in memory: a minute of 720p is gigabytes of pixels.

use std::path::Path;

use opencv::core::{self, Mat, Point, Rect, Scalar, Size};
use opencv::imgproc;
use opencv::prelude::*;
use opencv::videoio::{VideoWriter, VideoWriterTrait};

use crate::arm::Arm;
use crate::kinematics::Joints;
use crate::plot::{colour, Chart};
use crate::source::{SourceError, Trim, VideoSource};
use crate::trajectory::Row;
use crate::workspace::Workspace;

#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error(transparent)]
    Source(#[from] SourceError),
    #[error("overlay: OpenCV failed: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error("overlay: cannot open a video writer for {0}")]
    Writer(String),
    #[error("overlay: writing {0}: {1}")]
    Written(String, String),
    #[error("overlay: the video changed between passes (frame {0} has no trajectory row)")]
    Mismatch(u64),
}

fn p(x: f64, y: f64) -> Point {
    Point::new((x * 16.0).round() as i32, (y * 16.0).round() as i32)
}

/// The bones of the 21-landmark hand: the thumb and four fingers from the
/// wrist, and the palm's edge across the knuckles.
const BONES: [(usize, usize); 21] = [
    (0, 1),
    (1, 2),
    (2, 3),
    (3, 4),
    (0, 5),
    (5, 6),
    (6, 7),
    (7, 8),
    (9, 10),
    (10, 11),
    (11, 12),
    (13, 14),
    (14, 15),
    (15, 16),
    (0, 17),
    (17, 18),
    (18, 19),
    (19, 20),
    (5, 9),
    (9, 13),
    (13, 17),
];

/// The landmark network's hand skeleton, thin and pale so the detection and
/// path stay readable over it.
fn draw_hand(
    canvas: &mut Mat,
    lm: &[[f32; 3]; crate::trajectory::LANDMARKS],
    thick: i32,
) -> opencv::Result<()> {
    let colour = Scalar::new(230.0, 230.0, 160.0, 0.0);
    let at = |i: usize| p(lm[i][0] as f64, lm[i][1] as f64);
    for (a, b) in BONES {
        imgproc::line(
            canvas,
            at(a),
            at(b),
            colour,
            thick.max(1),
            imgproc::LINE_AA,
            4,
        )?;
    }
    for i in 0..crate::trajectory::LANDMARKS {
        imgproc::circle(
            canvas,
            at(i),
            16 * 2 * thick,
            colour,
            -1,
            imgproc::LINE_AA,
            4,
        )?;
    }
    Ok(())
}

/// What the overlay shows on one camera frame (the overlay video's left
/// half, and the live view's image).
pub struct FrameOverlay<'a> {
    /// The smooth path so far, oldest first, pixels.
    pub trail: &'a [[f64; 2]],
    /// Draw the trail fading out towards its oldest point (the live view's
    /// last seconds) rather than as one line (the whole path).
    pub fade: bool,
    /// Recent detections the outlier filter rejected: red crosses.
    pub rejected: &'a [[f64; 2]],
    /// This frame's raw detection and whether it was kept (a green ring)
    /// or rejected (a red cross).
    pub raw: Option<([f64; 2], bool)>,
    pub landmarks: Option<&'a [[f32; 3]; crate::trajectory::LANDMARKS]>,
    /// The current smooth point: a blue dot.
    pub smooth: Option<[f64; 2]>,
}

fn cross(canvas: &mut Mat, c: Point, thick: i32) -> opencv::Result<()> {
    let s = 16 * 4 * thick;
    for (a, b) in [((-s, -s), (s, s)), ((-s, s), (s, -s))] {
        imgproc::line(
            canvas,
            Point::new(c.x + a.0, c.y + a.1),
            Point::new(c.x + b.0, c.y + b.1),
            colour::red(),
            thick,
            imgproc::LINE_AA,
            4,
        )?;
    }
    Ok(())
}

/// Draws `o` onto a camera frame; `thick` is the line width in pixels.
pub fn draw_frame_overlay(canvas: &mut Mat, o: &FrameOverlay, thick: i32) -> opencv::Result<()> {
    if o.trail.len() >= 2 {
        if o.fade {
            // Thin and pale at the oldest point, full width and colour at the newest.
            let n = o.trail.len() as f64;
            let blue = colour::blue();
            for (i, w) in o.trail.windows(2).enumerate() {
                let t = (i + 1) as f64 / n;
                let c = Scalar::new(
                    blue[0] * t + 255.0 * (1.0 - t),
                    blue[1] * t + 255.0 * (1.0 - t),
                    blue[2] * t + 255.0 * (1.0 - t),
                    0.0,
                );
                let width = ((thick as f64) * t).round().max(1.0) as i32;
                imgproc::line(
                    canvas,
                    p(w[0][0], w[0][1]),
                    p(w[1][0], w[1][1]),
                    c,
                    width,
                    imgproc::LINE_AA,
                    4,
                )?;
            }
        } else {
            let mut all = core::Vector::<core::Vector<Point>>::new();
            all.push(o.trail.iter().map(|s| p(s[0], s[1])).collect());
            imgproc::polylines(
                canvas,
                &all,
                false,
                colour::blue(),
                thick,
                imgproc::LINE_AA,
                4,
            )?;
        }
    }
    if let Some(lm) = o.landmarks {
        draw_hand(canvas, lm, thick)?;
    }
    for r in o.rejected {
        cross(canvas, p(r[0], r[1]), (thick / 2).max(1))?;
    }
    if let Some((raw, kept)) = o.raw {
        let c = p(raw[0], raw[1]);
        if kept {
            imgproc::circle(
                canvas,
                c,
                16 * 3 * thick,
                Scalar::new(60.0, 200.0, 60.0, 0.0),
                thick,
                imgproc::LINE_AA,
                4,
            )?;
        } else {
            cross(canvas, c, thick)?;
        }
    }
    if let Some(s) = o.smooth {
        imgproc::circle(
            canvas,
            p(s[0], s[1]),
            16 * 2 * thick,
            colour::blue(),
            -1,
            imgproc::LINE_AA,
            4,
        )?;
    }
    Ok(())
}

/// Renders `out` (mp4) from the video and its trajectory rows.
pub fn render_overlay(
    video: &Path,
    trim: Trim,
    rows: &[Row],
    arm: &Arm,
    workspace: &Workspace,
    out: &Path,
    progress: &mut dyn FnMut(u64),
) -> Result<(), RenderError> {
    let mut src = VideoSource::open(video, trim)?;
    let info = src.info().clone();
    let (w, h) = (info.width, info.height);
    let panel = h;
    let fourcc = VideoWriter::fourcc('m', 'p', '4', 'v')?;
    let mut writer = VideoWriter::new(
        out.as_os_str(),
        fourcc,
        info.fps,
        Size::new(w + panel, h),
        true,
    )?;
    if !writer.is_opened()? {
        return Err(RenderError::Writer(out.display().to_string()));
    }
    let bb = workspace.bounding_box();
    let chart = Chart::new(
        Rect::new(w + 20, 20, panel - 40, h - 40),
        (bb.x0.min(0.0), bb.x1.max(0.0)),
        (bb.y0.min(0.0), bb.y1.max(0.0)),
        true,
        true,
    );
    // The static part of the arm panel is drawn once.
    let mut background =
        Mat::new_rows_cols_with_default(h, w + panel, core::CV_8UC3, colour::white())?;
    chart.fill(&mut background, workspace.polygon(), colour::shade())?;
    let planned: Vec<[f64; 2]> = rows.iter().filter_map(|r| r.arm).collect();
    chart.line(&mut background, &planned, colour::blue(), 1)?;

    let mut frame = Mat::default();
    let mut canvas = Mat::default();
    let mut row_i = 0usize;
    let mut smooth_path: Vec<[f64; 2]> = Vec::with_capacity(rows.len());
    let mut executed: Vec<[f64; 2]> = Vec::with_capacity(rows.len());
    let thick = (h / 240).max(2);
    while let Some(meta) = src.read(&mut frame)? {
        while row_i < rows.len() && rows[row_i].frame < meta.index {
            row_i += 1;
        }
        let row = rows
            .get(row_i)
            .filter(|r| r.frame == meta.index)
            .ok_or(RenderError::Mismatch(meta.index))?;
        background.copy_to(&mut canvas)?;
        {
            let mut left = Mat::roi_mut(&mut canvas, Rect::new(0, 0, w, h))?;
            frame.copy_to(&mut left)?;
        }
        if let Some(s) = row.smooth {
            smooth_path.push(s);
        }
        draw_frame_overlay(
            &mut canvas,
            &FrameOverlay {
                trail: &smooth_path,
                fade: false,
                rejected: &[],
                raw: row.raw.map(|r| (r, row.kept)),
                landmarks: row.landmarks.as_ref(),
                smooth: row.smooth,
            },
            thick,
        )?;
        if let (Some(deg), Some(fk)) = (row.theta_deg, row.fk) {
            executed.push(fk);
            chart.line(&mut canvas, &executed, colour::red(), 2)?;
            let j = Joints::from_deg(deg[0], deg[1]);
            let elbow = arm.kin.elbow_position(j.theta1);
            let tip = arm.kin.fk(j);
            let (b, e, t) = (chart.px([0.0, 0.0]), chart.px(elbow), chart.px(tip));
            imgproc::line(&mut canvas, b, e, colour::dark(), 6, imgproc::LINE_AA, 4)?;
            imgproc::line(&mut canvas, e, t, colour::dark(), 5, imgproc::LINE_AA, 4)?;
            for q in [b, e] {
                imgproc::circle(
                    &mut canvas,
                    q,
                    16 * 6,
                    colour::grey(),
                    -1,
                    imgproc::LINE_AA,
                    4,
                )?;
            }
            imgproc::circle(
                &mut canvas,
                t,
                16 * 4,
                colour::red(),
                -1,
                imgproc::LINE_AA,
                4,
            )?;
        }
        let label = format!("frame {}  t {:.2} s", meta.index, meta.t_s);
        imgproc::put_text(
            &mut canvas,
            &label,
            Point::new(w + 24, h - 12),
            imgproc::FONT_HERSHEY_SIMPLEX,
            0.5,
            colour::dark(),
            1,
            imgproc::LINE_AA,
            false,
        )?;
        writer.write(&canvas)?;
        progress(1);
    }
    writer.release()?;
    crate::source::check_written(out, rows.len() as u64)
        .map_err(|reason| RenderError::Written(out.display().to_string(), reason))?;
    Ok(())
}
