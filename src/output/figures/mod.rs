//! mimic's figures, drawn with `plotters`, each written three ways.
//!
//! ```text
//! let fig = figures::Joints { plan: &plan, arm: &arm };
//! figures::write(&fig, Path::new("runs/wave/joints.png"))?;
//! // runs/wave/joints.png, joints.svg and joints.csv (the series drawn)
//! ```
//!
//! A figure is a [`Figure`]: its size, one `draw` generic over the plotters
//! back end (so the PNG and the SVG are the same drawing) and the series it
//! shows as CSV. [`write()`] renders the PNG in memory, the SVG as a string,
//! writes all three and reads each back, so a full disk is an error here
//! and never a truncated file. Colours come from [`crate::output::style`], shared
//! with the overlay video. The figures of a replay are in [`replay`], the
//! bench figure in [`bench`](mod@bench).

pub mod bench;
pub mod replay;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::chart::MeshStyle;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::output::style::{self, Rgb};

pub use replay::{ArmPath, Detections, Joints, WorkspaceFig};

/// Why a figure could not be written.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    #[error("no font for the figures: {reason} (Debian: apt-get install fonts-dejavu-core, which ./setup.sh does)")]
    Font { reason: String },
    #[error("drawing {file}: {reason}")]
    Draw { file: String, reason: String },
    #[error("writing {file}: {reason}")]
    Write { file: String, reason: String },
}

/// What drawing returns: plotters' errors carry the back end's type, so
/// they are reduced to their text here.
pub type DrawResult = Result<(), String>;

/// One figure.
pub trait Figure {
    /// Width and height, pixels in the PNG and user units in the SVG.
    fn size(&self) -> (u32, u32);
    /// Draws the whole figure on `root` (any back end).
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult;
    /// The series the figure shows, as CSV with a header.
    fn series(&self) -> Result<Vec<u8>, String>;
}

/// The fonts are DejaVu Sans from Debian's `fonts-dejavu-core`, read from
/// disk at run time and rasterised by plotters' pure-Rust `ab_glyph` back
/// end. Chosen over plotters' `ttf` feature (font-kit), which needs
/// fontconfig and FreeType headers at build time and picks whatever font
/// fontconfig resolves "sans-serif" to on each machine: here the one font
/// file is named, the figures look the same on every machine, the build
/// needs no C library, and nothing is downloaded. Other distributions keep
/// the same file elsewhere; the first that exists is used.
const FONT_DIRS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu",
    "/usr/share/fonts/dejavu-sans-fonts",
    "/usr/share/fonts/TTF",
];

/// The family name every figure's text uses.
pub const FONT: &str = "sans-serif";

/// Registers the fonts with plotters, once per process.
pub fn fonts() -> Result<(), FigureError> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        let dir = FONT_DIRS
            .iter()
            .map(PathBuf::from)
            .find(|d| d.join("DejaVuSans.ttf").is_file())
            .ok_or_else(|| format!("DejaVuSans.ttf is in none of {}", FONT_DIRS.join(", ")))?;
        for (file, style) in [
            ("DejaVuSans.ttf", FontStyle::Normal),
            ("DejaVuSans-Bold.ttf", FontStyle::Bold),
        ] {
            let path = dir.join(file);
            // A missing bold face falls back to the regular one.
            let path = if path.is_file() {
                path
            } else {
                dir.join("DejaVuSans.ttf")
            };
            let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            // plotters keeps registered fonts for the life of the process.
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            plotters::style::register_font(FONT, style, bytes)
                .map_err(|_| format!("{}: not a TrueType font", path.display()))?;
        }
        Ok(())
    })
    .clone()
    .map_err(|reason| FigureError::Font { reason })
}

/// Writes `png`, and beside it the same figure as `.svg` and its series as
/// `.csv`; each file is read back after writing.
pub fn write(fig: &impl Figure, png: &Path) -> Result<(), FigureError> {
    fonts()?;
    let file = |p: &Path| p.display().to_string();
    let draw_err = |reason: String| FigureError::Draw {
        file: file(png),
        reason,
    };
    let (w, h) = fig.size();
    let mut rgb = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(e.to_string()))?;
        fig.draw(&root).map_err(draw_err)?;
        root.present().map_err(|e| draw_err(e.to_string()))?;
    }
    let mut encoded = Vec::new();
    {
        use image::codecs::png::{CompressionType, FilterType, PngEncoder};
        use image::ImageEncoder;
        // zlib's default level: within 1 % of `Best`'s size on the replay
        // figures, at half its time (0.33 → 0.18 s for the four figures of a
        // 378-frame replay).
        PngEncoder::new_with_quality(&mut encoded, CompressionType::Default, FilterType::Adaptive)
            .write_image(&rgb, w, h, image::ColorType::Rgb8)
            .map_err(|e| draw_err(format!("PNG encoding: {e}")))?;
    }
    write_checked(png, &encoded)?;

    let svg_path = png.with_extension("svg");
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(e.to_string()))?;
        fig.draw(&root).map_err(draw_err)?;
        root.present().map_err(|e| draw_err(e.to_string()))?;
    }
    write_checked(&svg_path, svg.as_bytes())?;

    let csv_path = png.with_extension("csv");
    let series = fig.series().map_err(|reason| FigureError::Draw {
        file: file(&csv_path),
        reason,
    })?;
    write_checked(&csv_path, &series)
}

/// Writes `bytes` and reads them back: a short write (a full disk, a file
/// system that lies) is an error, not a truncated figure.
fn write_checked(path: &Path, bytes: &[u8]) -> Result<(), FigureError> {
    let err = |reason: String| FigureError::Write {
        file: path.display().to_string(),
        reason,
    };
    std::fs::write(path, bytes).map_err(|e| err(e.to_string()))?;
    let back = std::fs::read(path).map_err(|e| err(format!("reading it back: {e}")))?;
    if back != bytes {
        return Err(err(format!(
            "read back {} of {} bytes",
            back.len(),
            bytes.len()
        )));
    }
    Ok(())
}

/// A plotters colour of the scheme.
pub fn c(rgb: Rgb) -> RGBColor {
    RGBColor(rgb.0, rgb.1, rgb.2)
}

/// Text of the figures at `size` px.
pub fn text(size: u32) -> TextStyle<'static> {
    (FONT, size as f64).into_font().color(&c(style::INK))
}

/// The figures' mesh: faint minor grid lines, pale major ones, labels at
/// 13 px and axis titles at 14 px. Axis titles, label formats and counts are
/// each chart's own, set on what this returns.
pub fn mesh<'m, 'a, 'b, X: Ranged, Y: Ranged, DB: DrawingBackend>(
    m: &'m mut MeshStyle<'a, 'b, X, Y, DB>,
) -> &'m mut MeshStyle<'a, 'b, X, Y, DB> {
    m.light_line_style(c(style::GRID).mix(0.25))
        .max_light_lines(1)
        .bold_line_style(c(style::GRID).mix(0.6))
        .label_style(text(13))
        .axis_desc_style(text(14))
}

/// A plotters error as text.
pub fn e<E: std::fmt::Display>(err: E) -> String {
    err.to_string()
}

/// How a legend entry is drawn: the mark the series itself uses.
#[derive(Clone, Copy, Debug)]
pub enum Key {
    /// Hollow circle, as scattered points.
    Circle(Rgb),
    /// A filled dot, as a single marked point.
    Dot(Rgb),
    /// A cross ×, as rejected points.
    Cross(Rgb),
    /// A line of the given width.
    Line(Rgb, u32),
    /// A line with dots, as a per-second series.
    LineDots(Rgb),
    /// A short run through the time colours.
    Time,
    /// A filled swatch, as an area.
    Area(Rgb),
}

/// A legend in a strip of its own (never over the data): entries in rows,
/// left to right, each with the mark its series uses.
pub fn legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(Key, String)],
) -> DrawResult {
    let font = text(14);
    let (w, _) = area.dim_in_pixel();
    let (mut x, mut y) = (10i32, 12i32);
    for (key, label) in entries {
        let (tw, _) = area.estimate_text_size(label, &font).map_err(e)?;
        let width = 34 + tw as i32 + 22;
        if x > 10 && x + width > w as i32 {
            x = 10;
            y += 22;
        }
        draw_key(area, *key, (x, y))?;
        area.draw(&Text::new(label.clone(), (x + 34, y - 8), font.clone()))
            .map_err(e)?;
        x += width;
    }
    Ok(())
}

fn draw_key<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    key: Key,
    (x, y): (i32, i32),
) -> DrawResult {
    let mid = (x + 13, y);
    match key {
        Key::Circle(col) => area
            .draw(&Circle::new(mid, 4, c(col).stroke_width(2)))
            .map_err(e),
        Key::Dot(col) => area.draw(&Circle::new(mid, 5, c(col).filled())).map_err(e),
        Key::Cross(col) => area
            .draw(&Cross::new(mid, 5, c(col).stroke_width(2)))
            .map_err(e),
        Key::Line(col, wd) => area
            .draw(&PathElement::new(
                vec![(x, y), (x + 26, y)],
                c(col).stroke_width(wd),
            ))
            .map_err(e),
        Key::LineDots(col) => {
            area.draw(&PathElement::new(
                vec![(x, y), (x + 26, y)],
                c(col).stroke_width(2),
            ))
            .map_err(e)?;
            for px in [x + 4, x + 22] {
                area.draw(&Circle::new((px, y), 3, c(col).filled()))
                    .map_err(e)?;
            }
            Ok(())
        }
        Key::Time => {
            for k in 0..6 {
                let col = style::time_colour(k as f64 / 5.0);
                area.draw(&PathElement::new(
                    vec![(x + 5 * k, y), (x + 5 * k + 5, y)],
                    c(col).stroke_width(3),
                ))
                .map_err(e)?;
            }
            Ok(())
        }
        Key::Area(col) => area
            .draw(&Rectangle::new(
                [(x, y - 6), (x + 26, y + 6)],
                c(col).filled(),
            ))
            .map_err(e),
    }
}

/// `lo..hi` widened by `pad` of its span on both sides (and never empty).
pub fn padded(lo: f64, hi: f64, pad: f64) -> std::ops::Range<f64> {
    let (lo, hi) = if lo.is_finite() && hi.is_finite() && hi >= lo {
        (lo, hi)
    } else {
        (0.0, 1.0)
    };
    let span = (hi - lo).max(1e-9);
    (lo - pad * span)..(hi + pad * span)
}

/// The smallest and largest of some values (`None` if there are none).
pub fn extent(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((a, b)) => Some((a.min(v), b.max(v))),
        })
}

/// A CSV document built with the `csv` crate, as bytes.
pub fn csv_bytes(
    header: &[&str],
    rows: impl IntoIterator<Item = Vec<String>>,
) -> Result<Vec<u8>, String> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(header).map_err(e)?;
    for r in rows {
        w.write_record(&r).map_err(e)?;
    }
    w.into_inner().map_err(e)
}

/// A tick label with `decimals` digits, never "-0.00".
pub fn tick(v: f64, decimals: usize) -> String {
    let scale = 10f64.powi(decimals as i32);
    let r = (v * scale).round() / scale + 0.0;
    format!("{r:.decimals$}")
}

/// A cell: the value, or empty where there is none.
pub fn cell(v: Option<f64>) -> String {
    v.map(|v| format!("{v}")).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Square;
    impl Figure for Square {
        fn size(&self) -> (u32, u32) {
            (200, 120)
        }
        fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
            let (top, bottom) = root.split_vertically(80);
            top.draw(&Rectangle::new(
                [(10, 10), (60, 60)],
                c(style::LIMIT).filled(),
            ))
            .map_err(e)?;
            legend(
                &bottom,
                &[
                    (Key::Circle(style::DETECTION), "kept".into()),
                    (Key::Cross(style::OUTLIER), "rejected".into()),
                ],
            )
        }
        fn series(&self) -> Result<Vec<u8>, String> {
            csv_bytes(&["a", "b"], [vec!["1".into(), cell(None)]])
        }
    }

    #[test]
    fn writes_png_svg_and_csv_that_read_back() {
        let d = tempfile::tempdir().unwrap();
        let png = d.path().join("sq.png");
        write(&Square, &png).unwrap();
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        let img = image::load_from_memory(&bytes).unwrap();
        assert_eq!((img.width(), img.height()), (200, 120));
        let svg = std::fs::read_to_string(d.path().join("sq.svg")).unwrap();
        assert!(svg.contains("<svg") && svg.contains("rejected"), "{svg}");
        assert_eq!(
            std::fs::read_to_string(d.path().join("sq.csv")).unwrap(),
            "a,b\n1,\n"
        );
    }

    #[test]
    fn an_unwritable_place_is_an_error_naming_the_file() {
        let d = tempfile::tempdir().unwrap();
        let png = d.path().join("missing-dir").join("sq.png");
        let err = write(&Square, &png).unwrap_err();
        assert!(matches!(err, FigureError::Write { .. }), "{err}");
        assert!(err.to_string().contains("sq.png"), "{err}");
    }

    #[test]
    fn ranges_are_padded_and_never_empty() {
        assert_eq!(padded(0.0, 10.0, 0.1), -1.0..11.0);
        let r = padded(5.0, 5.0, 0.1);
        assert!(r.end > r.start);
        assert_eq!(padded(f64::NAN, 1.0, 0.0), 0.0..1.0);
        assert_eq!(extent([3.0, f64::NAN, -1.0]), Some((-1.0, 3.0)));
        assert_eq!(extent([]), None);
        assert_eq!(tick(-0.0004, 3), "0.000");
        assert_eq!(tick(0.1234, 2), "0.12");
    }
}
