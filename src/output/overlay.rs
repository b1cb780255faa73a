//! The overlay video (`--render`): what the method saw and what the arm does.
//!
//! Left: the demonstration with the raw detection of each frame (o when
//! kept, × when rejected as an outlier, in the colours of `detections.png`),
//! the landmark skeleton, and the smooth path of the last
//! [`TRAIL_S`] seconds, coloured by time and fading with age. Right: the
//! 2-link arm in its workspace following the commanded angles, the planned
//! path and the fading trace of the executed end effector, a readout of
//! time, θ1/θ2, pulses and detection confidence, and a legend. Colours are
//! [`crate::output::style`]'s, shared with the figures.
//!
//! The video is H.264 (what browsers, notebooks and code-hosting previews
//! play) through libx264 at its `veryfast` preset, else MPEG-4 part 2 with
//! a warning where FFmpeg has no libx264 ([`Encoder`]). It is decoded a
//! second time rather than kept in memory: a minute of 720p is gigabytes of
//! pixels.

use std::path::Path;

use opencv::core::{self, Mat, Point, Rect, Scalar, Size};
use opencv::imgproc;
use opencv::prelude::*;

use crate::arm::kinematics::Joints;
use crate::arm::Arm;
use crate::output::style::{self, Rgb};
use crate::output::trajectory::Row;
use crate::stages::source::file::{SourceError, Trim, VideoSource};
use crate::stages::workspace::Workspace;

/// Seconds of path history drawn; older points have faded out.
pub const TRAIL_S: f64 = 2.0;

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

fn sc(c: Rgb) -> Scalar {
    let [b, g, r, a] = c.bgr();
    Scalar::new(b, g, r, a)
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
    lm: &[[f32; 3]; crate::output::trajectory::LANDMARKS],
    thick: i32,
) -> opencv::Result<()> {
    let colour = sc(style::HAND);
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
    for i in 0..crate::output::trajectory::LANDMARKS {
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

/// An equal-scale window of the arm's plane (metres) mapped into a pixel
/// rectangle, y up.
struct View {
    area: Rect,
    x: (f64, f64),
    y: (f64, f64),
}

impl View {
    fn new(area: Rect, x: (f64, f64), y: (f64, f64)) -> Self {
        let pad = |(a, b): (f64, f64)| {
            let s = (b - a).abs().max(1e-9);
            (a - 0.05 * s, b + 0.05 * s)
        };
        let (x, y) = (pad(x), pad(y));
        let s = ((x.1 - x.0) / area.width as f64).max((y.1 - y.0) / area.height as f64);
        let (cx, cy) = ((x.0 + x.1) / 2.0, (y.0 + y.1) / 2.0);
        let (hw, hh) = (s * area.width as f64 / 2.0, s * area.height as f64 / 2.0);
        Self {
            area,
            x: (cx - hw, cx + hw),
            y: (cy - hh, cy + hh),
        }
    }

    /// Pixel position of a point, with 4 fractional bits (`shift` 4).
    fn px(&self, q: [f64; 2]) -> Point {
        let fx = (q[0] - self.x.0) / (self.x.1 - self.x.0);
        let fy = 1.0 - (q[1] - self.y.0) / (self.y.1 - self.y.0);
        p(
            self.area.x as f64 + fx * self.area.width as f64,
            self.area.y as f64 + fy * self.area.height as f64,
        )
    }
}

/// How `overlay.mp4` is encoded, in the order they are tried
/// ([`Encoder::PREFERENCE`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoder {
    /// H.264 by libx264 at its `veryfast` preset and its default quality
    /// (CRF 23). On two cores encoding is much of a render; `veryfast`
    /// takes about half the time of x264's default `medium` preset, which
    /// OpenCV 4.6's writer was fixed to (PSNR 46.5 dB between the two).
    H264,
    /// MPEG-4 part 2, where FFmpeg has no libx264 (browsers do not play it).
    Mpeg4,
}

impl Encoder {
    /// The order in which a render tries them.
    pub const PREFERENCE: [Encoder; 2] = [Encoder::H264, Encoder::Mpeg4];

    pub fn name(self) -> &'static str {
        self.codec().name()
    }

    fn codec(self) -> crate::video::Codec {
        match self {
            Encoder::H264 => crate::video::Codec::H264 {
                preset: "veryfast",
                crf: 23,
            },
            Encoder::Mpeg4 => crate::video::Codec::Mpeg4,
        }
    }
}

/// A video error while writing `path`, as a render error naming it once.
fn written(path: &Path) -> impl Fn(crate::video::VideoError) -> RenderError + '_ {
    move |e| RenderError::Written(path.display().to_string(), e.reason().to_string())
}

/// The video writer: the first of [`Encoder::PREFERENCE`] this FFmpeg has.
struct Out {
    video: crate::video::Encoder,
    encoder: Encoder,
}

impl Out {
    /// A writer that cannot open (libx264 present but refusing) gives way
    /// to the next; when none opens, the last one's reason is the error.
    fn open(path: &Path, fps: f64, size: Size) -> Result<Self, RenderError> {
        let mut failed = None;
        for encoder in Encoder::PREFERENCE {
            match Self::open_as(encoder, path, fps, size) {
                Ok(Some(out)) => {
                    if encoder == Encoder::Mpeg4 {
                        let why = failed.as_ref().map_or_else(
                            || "this FFmpeg has no H.264 encoder (libx264)".to_string(),
                            |e: &RenderError| e.to_string(),
                        );
                        tracing::warn!(
                            file = %path.display(),
                            reason = %why,
                            "overlay: writing MPEG-4 part 2, which browsers do not play"
                        );
                    }
                    return Ok(out);
                }
                Ok(None) => {}
                Err(e) => {
                    let _ = std::fs::remove_file(path);
                    failed = Some(e);
                }
            }
        }
        Err(failed.unwrap_or_else(|| RenderError::Writer(path.display().to_string())))
    }

    /// A writer by `encoder`, or `None` where this FFmpeg has no such codec.
    fn open_as(
        encoder: Encoder,
        path: &Path,
        fps: f64,
        size: Size,
    ) -> Result<Option<Self>, RenderError> {
        if !encoder.codec().available() {
            return Ok(None);
        }
        let video =
            crate::video::Encoder::create(path, size.width, size.height, fps, encoder.codec())
                .map_err(written(path))?;
        Ok(Some(Out { video, encoder }))
    }

    fn write(&mut self, frame: &Mat, path: &Path) -> Result<(), RenderError> {
        self.video.write(frame).map_err(written(path))
    }

    fn finish(self, path: &Path) -> Result<Encoder, RenderError> {
        self.video.finish().map_err(written(path))?;
        Ok(self.encoder)
    }
}

/// Text with a light box behind it, so it reads over any frame.
fn label(canvas: &mut Mat, s: &str, at: Point, scale: f64, colour: Scalar) -> opencv::Result<()> {
    let mut base = 0;
    let sz = imgproc::get_text_size(s, imgproc::FONT_HERSHEY_SIMPLEX, scale, 1, &mut base)?;
    let r = Rect::new(
        at.x - 3,
        at.y - sz.height - 4,
        sz.width + 6,
        sz.height + base + 6,
    );
    let r = r & Rect::new(0, 0, canvas.cols(), canvas.rows());
    if r.width > 0 && r.height > 0 {
        let mut roi = Mat::roi_mut(canvas, r)?;
        let mut lighter = Mat::default();
        core::add_weighted(&roi, 0.3, &roi, 0.0, 178.0, &mut lighter, -1)?;
        lighter.copy_to(&mut roi)?;
    }
    imgproc::put_text(
        canvas,
        s,
        at,
        imgproc::FONT_HERSHEY_SIMPLEX,
        scale,
        colour,
        1,
        imgproc::LINE_AA,
        false,
    )
}

/// Draws the points of a trail in four age bands, each blended more
/// faintly the older it is: a fading trail rather than a growing scribble.
///
/// Each band is drawn on a copy of the part of the canvas its strokes can
/// touch and blended back there: outside the strokes the copy equals the
/// canvas, and `alpha·c + (1 − alpha)·c` is `c` exactly for these alphas, so
/// blending only that box gives the pixels a whole-canvas blend gives (a
/// unit test holds it to that) at a fraction of the cost.
fn trail(
    canvas: &mut Mat,
    pts: &[(f64, Point)],
    now: f64,
    span: (f64, f64),
    thick: i32,
    fixed: Option<Scalar>,
) -> opencv::Result<()> {
    const BANDS: usize = 4;
    let bounds = Rect::new(0, 0, canvas.cols(), canvas.rows());
    let mut layer = Mat::default();
    let mut mixed = Mat::default();
    for band in 0..BANDS {
        // Oldest band first: [TRAIL_S·(1 - (band+1)/BANDS), ...] seconds ago.
        let (age_hi, age_lo) = (
            TRAIL_S * (1.0 - band as f64 / BANDS as f64),
            TRAIL_S * (1.0 - (band + 1) as f64 / BANDS as f64),
        );
        let seg: Vec<&[(f64, Point)]> = pts
            .windows(2)
            .filter(|w| {
                let age = now - w[1].0;
                age <= age_hi && age >= age_lo
            })
            .collect();
        let Some(area) = stroke_box(&seg, thick, bounds) else {
            continue;
        };
        // The strokes in the box's coordinates (points carry 4 fraction
        // bits; a whole-pixel shift leaves their rasterisation unchanged).
        let origin = Point::new(area.x * 16, area.y * 16);
        let mut roi = Mat::roi_mut(canvas, area)?;
        roi.copy_to(&mut layer)?;
        for w in seg {
            let f = ((w[0].0 + w[1].0) / 2.0 - span.0) / (span.1 - span.0).max(1e-9);
            let colour = fixed.unwrap_or_else(|| sc(style::time_colour(f)));
            imgproc::line(
                &mut layer,
                w[0].1 - origin,
                w[1].1 - origin,
                colour,
                thick,
                imgproc::LINE_AA,
                4,
            )?;
        }
        let alpha = (band + 1) as f64 / BANDS as f64;
        core::add_weighted(&layer, alpha, &roi, 1.0 - alpha, 0.0, &mut mixed, -1)?;
        mixed.copy_to(&mut roi)?;
    }
    Ok(())
}

/// The pixels the segments can touch, drawn `thick` wide with anti-aliased
/// ends, clipped to `bounds`; `None` for no segment or none inside.
fn stroke_box(seg: &[&[(f64, Point)]], thick: i32, bounds: Rect) -> Option<Rect> {
    let mut ends = seg.iter().flat_map(|w| [w[0].1, w[1].1]);
    let first = ends.next()?;
    let (lo, hi) = ends.fold((first, first), |(lo, hi), q| {
        (
            Point::new(lo.x.min(q.x), lo.y.min(q.y)),
            Point::new(hi.x.max(q.x), hi.y.max(q.y)),
        )
    });
    // Half the width, the anti-aliasing fringe and the rounding of the
    // fixed-point ends (about 3 px together), and 2 px to spare.
    let pad = (thick + 1) / 2 + 4;
    let (x0, y0) = (lo.x.div_euclid(16) - pad, lo.y.div_euclid(16) - pad);
    let (x1, y1) = (hi.x.div_euclid(16) + pad + 1, hi.y.div_euclid(16) + pad + 1);
    let area = Rect::new(x0, y0, x1 - x0, y1 - y0) & bounds;
    (area.width > 0 && area.height > 0).then_some(area)
}

/// A kept detection's o or a rejected one's ×.
fn mark(canvas: &mut Mat, at: Point, kept: bool, size: i32, thick: i32) -> opencv::Result<()> {
    if kept {
        imgproc::circle(
            canvas,
            at,
            16 * size,
            sc(style::DETECTION),
            thick,
            imgproc::LINE_AA,
            4,
        )
    } else {
        let s = 16 * size;
        for (a, b) in [((-s, -s), (s, s)), ((-s, s), (s, -s))] {
            imgproc::line(
                canvas,
                Point::new(at.x + a.0, at.y + a.1),
                Point::new(at.x + b.0, at.y + b.1),
                sc(style::OUTLIER),
                thick,
                imgproc::LINE_AA,
                4,
            )?;
        }
        Ok(())
    }
}

/// What the overlay shows on one camera frame: the overlay video's left
/// half, and the live view's image (the `view` stage), drawn by
/// [`draw_frame_overlay`].
pub struct FrameOverlay<'a> {
    /// The smooth path of the last [`TRAIL_S`] seconds, `(t_s, pixel)`,
    /// oldest first: a trail coloured by time and fading with age.
    pub trail: &'a [(f64, Point)],
    /// The time of this frame (the trail's age is counted from it).
    pub now: f64,
    /// The times that map to the two ends of the time colour scale.
    pub span: (f64, f64),
    /// Recent detections the outlier filter rejected (×).
    pub rejected: &'a [[f64; 2]],
    /// This frame's raw detection and whether it was kept (o) or not (×).
    pub raw: Option<([f64; 2], bool)>,
    pub landmarks: Option<&'a [[f32; 3]; crate::output::trajectory::LANDMARKS]>,
    /// The current smooth point: a dot in the colour of its time.
    pub smooth: Option<[f64; 2]>,
}

/// A trail point in the overlay's pixel convention (4 fractional bits).
pub fn trail_point(x: f64, y: f64) -> Point {
    p(x, y)
}

/// Draws `o` onto a camera frame; `thick` is the line width in pixels.
pub fn draw_frame_overlay(canvas: &mut Mat, o: &FrameOverlay, thick: i32) -> opencv::Result<()> {
    if let Some(lm) = o.landmarks {
        draw_hand(canvas, lm, thick)?;
    }
    trail(canvas, o.trail, o.now, o.span, thick, None)?;
    for r in o.rejected {
        mark(canvas, p(r[0], r[1]), false, 2 * thick, (thick / 2).max(1))?;
    }
    if let Some((raw, kept)) = o.raw {
        mark(canvas, p(raw[0], raw[1]), kept, 3 * thick, thick)?;
    }
    if let Some(s) = o.smooth {
        let f = (o.now - o.span.0) / (o.span.1 - o.span.0).max(1e-9);
        imgproc::circle(
            canvas,
            p(s[0], s[1]),
            16 * 2 * thick,
            sc(style::time_colour(f)),
            -1,
            imgproc::LINE_AA,
            4,
        )?;
    }
    Ok(())
}

/// The legend of both panels, drawn once into the background.
fn legend(canvas: &mut Mat, x: i32, y: i32, scale: f64) -> opencv::Result<()> {
    let step = (22.0 * scale / 0.5) as i32;
    let entries: [(&str, u8); 6] = [
        ("detection, kept", 0),
        ("rejected outlier", 1),
        ("smooth path, last 2 s (colour: time)", 2),
        ("planned arm path", 3),
        ("executed (FK of pulses), last 2 s", 4),
        ("hand landmarks", 5),
    ];
    for (i, (text, kind)) in entries.iter().enumerate() {
        let cy = y + i as i32 * step;
        let a = Point::new(16 * x, 16 * (cy - 4));
        match kind {
            0 => mark(canvas, Point::new(16 * (x + 12), 16 * (cy - 4)), true, 6, 2)?,
            1 => mark(
                canvas,
                Point::new(16 * (x + 12), 16 * (cy - 4)),
                false,
                6,
                2,
            )?,
            2 => {
                for k in 0..6 {
                    let c = sc(style::time_colour(k as f64 / 5.0));
                    imgproc::line(
                        canvas,
                        Point::new(a.x + 16 * 4 * k, a.y),
                        Point::new(a.x + 16 * 4 * (k + 1), a.y),
                        c,
                        3,
                        imgproc::LINE_AA,
                        4,
                    )?;
                }
            }
            _ => {
                let (c, t) = match kind {
                    3 => (style::PLANNED.lighten(0.35), 3),
                    4 => (style::EXECUTED, 2),
                    _ => (style::HAND, 2),
                };
                imgproc::line(
                    canvas,
                    a,
                    Point::new(a.x + 16 * 24, a.y),
                    sc(c),
                    t,
                    imgproc::LINE_AA,
                    4,
                )?;
            }
        }
        imgproc::put_text(
            canvas,
            text,
            Point::new(x + 32, cy),
            imgproc::FONT_HERSHEY_SIMPLEX,
            scale,
            sc(style::INK),
            1,
            imgproc::LINE_AA,
            false,
        )?;
    }
    Ok(())
}

/// Renders `out` (mp4) from the video and its trajectory rows; returns how
/// it was encoded. `progress` is told after each frame how many have been
/// written so far.
pub fn render_overlay(
    video: &Path,
    trim: Trim,
    rows: &[Row],
    arm: &Arm,
    workspace: &Workspace,
    out: &Path,
    progress: &mut dyn FnMut(u64),
) -> Result<Encoder, RenderError> {
    let mut src = VideoSource::open(video, trim)?;
    let info = src.info().clone();
    let (w, h) = (info.width, info.height);
    // H.264 in 4:2:0 needs even sizes: the canvas is rounded up.
    let panel = h.max(360);
    let (cw, ch) = ((w + panel + 1) / 2 * 2, (h.max(360) + 1) / 2 * 2);
    let mut writer = Out::open(out, info.fps, Size::new(cw, ch))?;
    tracing::info!(file = %out.display(), encoder = writer.encoder.name(), "overlay");
    let bb = workspace.bounding_box();
    let scale = (ch as f64 / 720.0 * 0.55).clamp(0.4, 0.9);
    let legend_h = (6.0 * 22.0 * scale / 0.5) as i32 + 10;
    let view = View::new(
        Rect::new(w + 20, 100, panel - 40, (ch - 100 - legend_h - 10).max(50)),
        (bb.x0.min(0.0), bb.x1.max(0.0)),
        (bb.y0.min(0.0), bb.y1.max(0.0)),
    );
    // The static part: the workspace, the planned path, the legend.
    let mut background =
        Mat::new_rows_cols_with_default(ch, cw, core::CV_8UC3, Scalar::all(255.0))?;
    let poly = |pts: &[[f64; 2]]| -> core::Vector<core::Vector<Point>> {
        let mut all = core::Vector::new();
        all.push(pts.iter().map(|&q| view.px(q)).collect());
        all
    };
    imgproc::fill_poly(
        &mut background,
        &poly(workspace.polygon()),
        sc(style::WORKSPACE),
        imgproc::LINE_AA,
        4,
        Point::new(0, 0),
    )?;
    for hole in workspace.holes() {
        imgproc::fill_poly(
            &mut background,
            &poly(hole),
            Scalar::all(255.0),
            imgproc::LINE_AA,
            4,
            Point::new(0, 0),
        )?;
    }
    let planned: Vec<[f64; 2]> = rows.iter().filter_map(|r| r.arm).collect();
    if planned.len() >= 2 {
        imgproc::polylines(
            &mut background,
            &poly(&planned),
            false,
            sc(style::PLANNED.lighten(0.35)),
            3,
            imgproc::LINE_AA,
            4,
        )?;
    }
    legend(&mut background, w + 20, ch - legend_h + 10, scale)?;

    let span = (
        rows.first().map(|r| r.t_s).unwrap_or(0.0),
        rows.last().map(|r| r.t_s).unwrap_or(1.0),
    );
    let mut frame = Mat::default();
    let mut canvas = Mat::default();
    let mut row_i = 0usize;
    let mut smooth_px: Vec<(f64, Point)> = Vec::with_capacity(rows.len());
    let mut executed: Vec<(f64, Point)> = Vec::with_capacity(rows.len());
    let thick = (h / 240).max(2);
    let mut written = 0u64;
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
            smooth_px.push((row.t_s, p(s[0], s[1])));
        }
        let old = smooth_px.partition_point(|q| q.0 < meta.t_s - TRAIL_S);
        if old > 0 {
            smooth_px.drain(..old.saturating_sub(1));
        }
        draw_frame_overlay(
            &mut canvas,
            &FrameOverlay {
                trail: &smooth_px,
                now: meta.t_s,
                span,
                rejected: &[],
                raw: row.raw.map(|r| (r, row.kept)),
                landmarks: row.landmarks.as_ref(),
                smooth: row.smooth,
            },
            thick,
        )?;
        if let (Some(deg), Some(fk)) = (row.theta_deg, row.fk) {
            executed.push((row.t_s, view.px(fk)));
            let old = executed.partition_point(|q| q.0 < meta.t_s - TRAIL_S);
            if old > 0 {
                executed.drain(..old.saturating_sub(1));
            }
            trail(
                &mut canvas,
                &executed,
                meta.t_s,
                span,
                2,
                Some(sc(style::EXECUTED)),
            )?;
            let j = Joints::from_deg(deg[0], deg[1]);
            let elbow = arm.kin.elbow_position(j.theta1);
            let tip = arm.kin.fk(j);
            let (b, e, t) = (view.px([0.0, 0.0]), view.px(elbow), view.px(tip));
            imgproc::line(&mut canvas, b, e, sc(style::ARM), 6, imgproc::LINE_AA, 4)?;
            imgproc::line(&mut canvas, e, t, sc(style::ARM), 5, imgproc::LINE_AA, 4)?;
            for q in [b, e] {
                imgproc::circle(
                    &mut canvas,
                    q,
                    16 * 6,
                    sc(style::GRID),
                    -1,
                    imgproc::LINE_AA,
                    4,
                )?;
            }
            imgproc::circle(
                &mut canvas,
                t,
                16 * 4,
                sc(style::LIMIT),
                -1,
                imgproc::LINE_AA,
                4,
            )?;
        }
        // The readout, top of the arm panel.
        let line_h = (26.0 * scale / 0.55) as i32;
        let x0 = w + 20;
        let readout = [
            format!("t {:.2} s   frame {}", meta.t_s, meta.index),
            match row.theta_deg {
                Some(d) => format!("theta1 {:6.1} deg   theta2 {:6.1} deg", d[0], d[1]),
                None => "theta: no command".into(),
            },
            match (row.pulse_us, row.confidence) {
                (Some(pl), Some(c)) => format!(
                    "pulses {} / {} us   hand {:.2} ({})",
                    pl[0],
                    pl[1],
                    c,
                    row.detector.unwrap_or("?")
                ),
                (Some(pl), None) => {
                    format!("pulses {} / {} us   no hand in this frame", pl[0], pl[1])
                }
                (None, Some(c)) => format!("hand {c:.2}"),
                (None, None) => "no hand in this frame".into(),
            },
        ];
        for (i, s) in readout.iter().enumerate() {
            label(
                &mut canvas,
                s,
                Point::new(x0, 10 + line_h * (i as i32 + 1)),
                scale,
                sc(style::INK),
            )?;
        }
        writer.write(&canvas, out)?;
        written += 1;
        progress(written);
    }
    let encoder = writer.finish(out)?;
    crate::stages::source::file::check_written(out, rows.len() as u64)
        .map_err(|reason| RenderError::Written(out.display().to_string(), reason))?;
    Ok(encoder)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_arm_view_keeps_equal_scale_and_y_up() {
        let v = View::new(Rect::new(100, 50, 400, 200), (0.0, 1.0), (0.0, 1.0));
        assert!(v.px([0.5, 1.0]).y < v.px([0.5, 0.0]).y);
        let dx = (v.px([1.0, 0.0]).x - v.px([0.0, 0.0]).x).abs();
        let dy = (v.px([0.0, 1.0]).y - v.px([0.0, 0.0]).y).abs();
        assert!((dx - dy).abs() <= 16, "{dx} vs {dy}");
    }

    /// 12 frames of a moving square, written by `encoder`; `None` where this
    /// machine has no such encoder.
    fn write_square(encoder: Encoder, path: &Path) -> Option<Result<Encoder, RenderError>> {
        let size = Size::new(96, 64);
        let mut out = Out::open_as(encoder, path, 30.0, size).unwrap()?;
        Some((|| {
            for k in 0..12 {
                let mut f =
                    Mat::new_rows_cols_with_default(64, 96, core::CV_8UC3, Scalar::all(40.0))?;
                imgproc::rectangle(
                    &mut f,
                    Rect::new(4 * k, 20, 16, 16),
                    Scalar::new(30.0, 200.0, 90.0, 0.0),
                    -1,
                    imgproc::LINE_8,
                    0,
                )?;
                out.write(&f, path)?;
            }
            out.finish(path)
        })())
    }

    #[test]
    fn each_encoder_writes_a_video_that_reads_back_whole() {
        let d = tempfile::tempdir().unwrap();
        for encoder in Encoder::PREFERENCE {
            let path = d.path().join(format!("{encoder:?}.mp4"));
            match write_square(encoder, &path) {
                Some(written) => {
                    written.unwrap_or_else(|e| panic!("{}: {e}", encoder.name()));
                    crate::stages::source::file::check_written(&path, 12)
                        .unwrap_or_else(|e| panic!("{}: {e}", encoder.name()));
                    let mut dec = crate::video::Decoder::open(&path).unwrap();
                    let mut f = Mat::default();
                    let mut n = 0;
                    while dec.read(&mut f).unwrap() {
                        // The square is where it was drawn, in its colour.
                        let px = *f.at_2d::<core::Vec3b>(28, 4 * n + 8).unwrap();
                        assert!(
                            (px[1] as i32 - 200).abs() < 25 && (px[0] as i32 - 30).abs() < 25,
                            "{}: frame {n}: {px:?}",
                            encoder.name()
                        );
                        n += 1;
                    }
                    assert_eq!(n, 12, "{}", encoder.name());
                }
                // Debian's FFmpeg has both; other builds may lack libx264.
                None if encoder == Encoder::H264 => {
                    eprintln!("skipped {}: this FFmpeg has no libx264", encoder.name())
                }
                None => panic!("{} does not open here", encoder.name()),
            }
        }
    }

    #[test]
    fn a_video_that_cannot_be_written_says_why() {
        let d = tempfile::tempdir().unwrap();
        let path = d.path().join("no/such/dir/o.mp4");
        let e = Out::open(&path, 30.0, Size::new(96, 64))
            .err()
            .map(|e| e.to_string());
        let e = e.unwrap_or_default();
        assert!(e.contains("No such file or directory"), "{e}");
    }

    /// The trail as first written: every band drawn on a copy of the whole
    /// canvas and blended over all of it.
    fn whole_canvas_trail(
        canvas: &mut Mat,
        pts: &[(f64, Point)],
        now: f64,
        span: (f64, f64),
        thick: i32,
    ) -> opencv::Result<()> {
        for band in 0..4 {
            let (age_hi, age_lo) = (
                TRAIL_S * (1.0 - band as f64 / 4.0),
                TRAIL_S * (1.0 - (band + 1) as f64 / 4.0),
            );
            let mut layer = Mat::default();
            canvas.copy_to(&mut layer)?;
            let mut any = false;
            for w in pts.windows(2) {
                let age = now - w[1].0;
                if age <= age_hi && age >= age_lo {
                    any = true;
                    let f = ((w[0].0 + w[1].0) / 2.0 - span.0) / (span.1 - span.0);
                    let colour = sc(style::time_colour(f));
                    imgproc::line(
                        &mut layer,
                        w[0].1,
                        w[1].1,
                        colour,
                        thick,
                        imgproc::LINE_AA,
                        4,
                    )?;
                }
            }
            if any {
                let alpha = (band + 1) as f64 / 4.0;
                let mut mixed = Mat::default();
                core::add_weighted(&layer, alpha, &*canvas, 1.0 - alpha, 0.0, &mut mixed, -1)?;
                mixed.copy_to(canvas)?;
            }
        }
        Ok(())
    }

    #[test]
    fn the_trail_blended_in_its_box_is_the_whole_canvas_blend() {
        // A textured frame, and a path that wanders off two edges and back,
        // at fractional positions, over more than the trail's 2 s.
        let (w, h) = (160, 120);
        let mut frame =
            Mat::new_rows_cols_with_default(h, w, core::CV_8UC3, Scalar::all(0.0)).unwrap();
        for (i, b) in frame.data_bytes_mut().unwrap().iter_mut().enumerate() {
            *b = (i * 7 % 251) as u8;
        }
        // Then 45° zig-zags whose ends sit 15/16 of a pixel past a whole one.
        let mut pts: Vec<(f64, Point)> = (0..90)
            .map(|k| {
                let t = k as f64 / 30.0;
                let x = 80.0 + 95.0 * (1.3 * t).sin() + 0.37 * k as f64;
                let y = 60.0 + 70.0 * (2.1 * t).cos();
                (t, p(x, y))
            })
            .collect();
        pts.extend((0..30).map(|k| {
            let t = 3.0 + k as f64 / 30.0;
            let (x, y) = (20.9375 + 4.0 * k as f64, 30.9375 + 4.0 * (k % 2) as f64);
            (t, p(x, y))
        }));
        for thick in [1, 2, 3, 4, 5, 6, 9] {
            for now in [0.5, 1.4, 2.9, 4.0] {
                let upto: Vec<_> = pts.iter().copied().filter(|q| q.0 <= now).collect();
                let mut a = frame.clone();
                let mut b = frame.clone();
                trail(&mut a, &upto, now, (0.0, 4.0), thick, None).unwrap();
                whole_canvas_trail(&mut b, &upto, now, (0.0, 4.0), thick).unwrap();
                let (a, b) = (a.data_bytes().unwrap(), b.data_bytes().unwrap());
                let differ = a.iter().zip(b).filter(|(x, y)| x != y).count();
                assert_eq!(differ, 0, "thick {thick}, now {now}: {differ} bytes differ");
                assert_ne!(a, frame.data_bytes().unwrap(), "nothing was drawn");
            }
        }
    }
}
