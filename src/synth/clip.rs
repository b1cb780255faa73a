//! Writing a clip: the video (MP4, MPEG-4 part 2) and its truth CSV beside it,
//! both under temporary names renamed at the end; reading the CSV back.

use std::fs;
use std::io::{self, BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use opencv::core::Mat;

use super::render::SynthRenderer;
use super::{io_err, SynthConfig, SynthError, TruthRow};

/// Header line of the truth CSV written next to every demo video.
pub const TRUTH_CSV_HEADER: &str = "frame,t_s,x_px,y_px";

/// Codec of the written videos: MPEG-4 part 2 (in the container the name's
/// extension asks for, MP4 by default).
///
/// FFmpeg's own encoder, in every build (libx264 is optional and GPL), and
/// read back with the exact frame count, size and frame rate. Its settings
/// are those of OpenCV's `mp4v` writer, which wrote these clips before, so
/// the built-in demo's figures still hold.
const VIDEO_CODEC: crate::video::Codec = crate::video::Codec::Mpeg4;

/// `dir/F.mp4` → `dir/F.truth.csv`.
pub fn truth_csv_path(video_path: &Path) -> PathBuf {
    let stem = video_path
        .file_stem()
        .map(|s| s.to_os_string())
        .unwrap_or_default();
    let mut name = stem;
    name.push(".truth.csv");
    video_path.with_file_name(name)
}

/// Removes the temporary files on drop unless the write completed.
struct TempFiles {
    paths: Vec<PathBuf>,
}

impl Drop for TempFiles {
    fn drop(&mut self) {
        for p in &self.paths {
            // Best effort: the file may never have been created.
            let _ = fs::remove_file(p);
        }
    }
}

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes the clip to `video_path` (MPEG-4 part 2, MP4 by default) and its ground truth
/// to [`truth_csv_path`]`(video_path)`, returning the truth rows.
///
/// Both files are written under temporary names in the target directory and
/// renamed at the end, so a failure never leaves half-written files (the
/// truth file is renamed first: a video never appears without its truth).
pub fn write_demo(cfg: &SynthConfig, video_path: &Path) -> Result<Vec<TruthRow>, SynthError> {
    let renderer = SynthRenderer::new(cfg.clone())?;
    let file_name = video_path.file_name().ok_or_else(|| SynthError::BadPath {
        path: video_path.to_path_buf(),
        reason: "has no file name",
    })?;
    let dir = match video_path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    // FFmpeg picks the container from the extension, so the temporary name
    // keeps it (MP4 when there is none).
    let ext = video_path
        .extension()
        .map(|e| e.to_string_lossy().into_owned())
        .unwrap_or_else(|| "mp4".into());
    let unique = format!(
        "{}-{}",
        std::process::id(),
        TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    );
    let base = file_name.to_string_lossy();
    // The directory the user named is made, as every output directory is.
    std::fs::create_dir_all(&dir).map_err(|source| SynthError::Io {
        path: video_path.to_path_buf(),
        source,
    })?;
    let tmp_video = dir.join(format!(".{base}.{unique}.partial.{ext}"));
    let tmp_truth = dir.join(format!(".{base}.{unique}.partial.truth.csv"));
    let truth_path = truth_csv_path(video_path);
    let mut temps = TempFiles {
        paths: vec![tmp_truth.clone(), tmp_video.clone()],
    };

    // The truth first: it is cheap, and an unwritable directory then shows
    // up as a clear I/O error rather than an opaque video-writer failure.
    let rows: Vec<TruthRow> = (0..renderer.frame_count())
        .map(|k| renderer.truth(k))
        .collect();
    write_truth_csv(&tmp_truth, &rows)?;

    let writer_err = |e: crate::video::VideoError| SynthError::VideoWriter {
        path: video_path.to_path_buf(),
        reason: match e {
            crate::video::VideoError::Open { reason, .. } => {
                format!("{reason} (is .{ext} a video container?)")
            }
            other => other.reason().to_string(),
        },
    };
    let mut writer =
        crate::video::Encoder::create(&tmp_video, cfg.width, cfg.height, cfg.fps, VIDEO_CODEC)
            .map_err(writer_err)?;
    let mut frame = Mat::default();
    for k in 0..renderer.frame_count() {
        renderer.render(k, &mut frame)?;
        writer.write(&frame).map_err(writer_err)?;
    }
    writer.finish().map_err(writer_err)?;
    crate::stages::source::file::check_written(&tmp_video, renderer.frame_count()).map_err(
        |reason| SynthError::VideoWriter {
            path: video_path.to_path_buf(),
            reason,
        },
    )?;

    fs::rename(&tmp_truth, &truth_path).map_err(io_err(&truth_path))?;
    if let Err(e) = fs::rename(&tmp_video, video_path) {
        // Do not leave a truth file that describes no video.
        let _ = fs::remove_file(&truth_path);
        return Err(io_err(video_path)(e));
    }
    temps.paths.clear();
    Ok(rows)
}

fn write_truth_csv(path: &Path, rows: &[TruthRow]) -> Result<(), SynthError> {
    let file = fs::File::create(path).map_err(io_err(path))?;
    let mut out = BufWriter::new(file);
    // `{}` prints the shortest decimal that parses back to the same f64, so
    // the CSV round-trips exactly.
    let mut write_all = || -> io::Result<()> {
        writeln!(out, "{TRUTH_CSV_HEADER}")?;
        for r in rows {
            writeln!(out, "{},{},{},{}", r.frame, r.t_s, r.x_px, r.y_px)?;
        }
        out.flush()
    };
    write_all().map_err(io_err(path))
}

/// Reads a truth CSV written by [`write_demo`]. Strict: the exact header,
/// four fields per line, finite numbers, frames numbered 0, 1, 2, … and at
/// least one row; errors name the line.
pub fn read_truth_csv(path: &Path) -> Result<Vec<TruthRow>, SynthError> {
    let file = fs::File::open(path).map_err(io_err(path))?;
    let err = |line: usize, reason: String| SynthError::TruthCsv {
        path: path.to_path_buf(),
        line,
        reason,
    };
    let mut rows = Vec::new();
    let mut saw_header = false;
    let mut blank_at: Option<usize> = None;
    for (i, line) in BufReader::new(file).lines().enumerate() {
        let n = i + 1;
        let line = line.map_err(io_err(path))?;
        let line = line.strip_suffix('\r').unwrap_or(&line);
        if let Some(b) = blank_at {
            return Err(err(b, "empty line before the end of the file".into()));
        }
        if !saw_header {
            if line != TRUTH_CSV_HEADER {
                return Err(err(
                    n,
                    format!("expected header {TRUTH_CSV_HEADER:?}, found {line:?}"),
                ));
            }
            saw_header = true;
            continue;
        }
        if line.is_empty() {
            blank_at = Some(n);
            continue;
        }
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != 4 {
            return Err(err(n, format!("expected 4 fields, found {}", fields.len())));
        }
        let frame: u64 = fields[0].parse().map_err(|_| {
            err(
                n,
                format!("frame {:?} is not a non-negative integer", fields[0]),
            )
        })?;
        let expected = rows.len() as u64;
        if frame != expected {
            return Err(err(
                n,
                format!("frame {frame} out of sequence, expected {expected}"),
            ));
        }
        let num = |idx: usize, name: &str| -> Result<f64, SynthError> {
            match fields[idx].parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(err(
                    n,
                    format!("{name} {:?} is not a finite number", fields[idx]),
                )),
            }
        };
        rows.push(TruthRow {
            frame,
            t_s: num(1, "t_s")?,
            x_px: num(2, "x_px")?,
            y_px: num(3, "y_px")?,
        });
    }
    if !saw_header {
        return Err(err(1, "empty file, expected the header".into()));
    }
    if rows.is_empty() {
        return Err(err(2, "no data rows".into()));
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use opencv::core::{self, CV_8UC3};
    use opencv::prelude::*;

    use super::*;
    use crate::synth::testing::*;
    use crate::synth::Motion;

    /// A self-cleaning directory for file tests (no tempfile crate here).
    struct TestDir(PathBuf);

    impl TestDir {
        fn new(name: &str) -> TestDir {
            let p = std::env::temp_dir().join(format!("mimic-synth-{name}-{}", std::process::id()));
            let _ = fs::remove_dir_all(&p);
            fs::create_dir_all(&p).unwrap();
            TestDir(p)
        }

        fn entries(&self) -> Vec<String> {
            let mut v: Vec<String> = fs::read_dir(&self.0)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            v.sort();
            v
        }
    }

    impl Drop for TestDir {
        fn drop(&mut self) {
            let _ = fs::remove_dir_all(&self.0);
        }
    }

    #[test]
    fn truth_csv_path_sits_next_to_the_video() {
        assert_eq!(
            truth_csv_path(Path::new("dir/F.mp4")),
            PathBuf::from("dir/F.truth.csv")
        );
        assert_eq!(truth_csv_path(Path::new("F")), PathBuf::from("F.truth.csv"));
        assert_eq!(
            truth_csv_path(Path::new("/a/b.c.mp4")),
            PathBuf::from("/a/b.c.truth.csv")
        );
    }

    #[test]
    fn write_demo_round_trips_video_and_truth() {
        let dir = TestDir::new("roundtrip");
        let video = dir.0.join("clip.mp4");
        let c = SynthConfig {
            motion: Motion::Figure8,
            seconds: 1.0,
            seed: 4,
            ..SynthConfig::default()
        };
        let rows = write_demo(&c, &video).unwrap();
        assert_eq!(
            dir.entries(),
            vec!["clip.mp4", "clip.truth.csv"],
            "no temporary files left"
        );
        assert_eq!(rows.len(), 30);
        assert_eq!(read_truth_csv(&dir.0.join("clip.truth.csv")).unwrap(), rows);
        let r = SynthRenderer::new(c).unwrap();
        for (k, row) in rows.iter().enumerate() {
            assert_eq!(*row, r.truth(k as u64));
        }

        let mut cap = crate::video::Decoder::open(&video).unwrap();
        let p = cap.probe();
        assert_eq!((p.width, p.height), (640, 480));
        assert!((p.fps - 30.0).abs() < 1e-6);
        assert_eq!(p.frame_count, 30);
        let mut m = Mat::default();
        let mut n = 0u64;
        while cap.read(&mut m).unwrap() {
            assert_eq!((m.cols(), m.rows(), m.typ()), (640, 480, CV_8UC3));
            // Lossy, but the same picture (and not, say, channel-swapped).
            let psnr = core::psnr(&m, &rendered(&r, n), 255.0).unwrap();
            assert!(psnr > 30.0, "frame {n}: PSNR {psnr}");
            n += 1;
        }
        assert_eq!(n, 30);
    }

    #[test]
    fn write_demo_failures_leave_nothing_behind() {
        let c = SynthConfig {
            seconds: 0.2,
            ..SynthConfig::default()
        };
        let dir = TestDir::new("failures");

        // A directory that does not exist is made (as every output's is).
        let missing = dir.0.join("no/such/dir/clip.mp4");
        write_demo(&c, &missing).unwrap();
        assert!(missing.is_file());
        fs::remove_dir_all(dir.0.join("no")).unwrap();
        // A "directory" that is a file (unwritable even for root).
        fs::write(dir.0.join("plain"), b"x").unwrap();
        let e = write_demo(&c, &dir.0.join("plain/clip.mp4")).unwrap_err();
        assert!(matches!(e, SynthError::Io { .. }), "{e}");
        // A container FFmpeg does not know: fails after the truth file was
        // started, which must be cleaned up.
        let e = write_demo(&c, &dir.0.join("clip.notavideo")).unwrap_err();
        assert!(matches!(e, SynthError::VideoWriter { .. }), "{e}");
        // No file name at all.
        let e = write_demo(&c, Path::new("/")).unwrap_err();
        assert!(matches!(e, SynthError::BadPath { .. }), "{e}");
        // A bad config is refused before touching the disk.
        let bad = SynthConfig {
            fps: 0.0,
            ..c.clone()
        };
        assert!(matches!(
            write_demo(&bad, &dir.0.join("x.mp4")),
            Err(SynthError::InvalidConfig { .. })
        ));

        assert_eq!(dir.entries(), vec!["plain"]);
    }

    #[test]
    fn read_truth_csv_is_strict_and_names_the_line() {
        let dir = TestDir::new("csv");
        let good = "frame,t_s,x_px,y_px\n0,0,1.5,2.5\n1,0.1,3,4\n";
        let p = dir.0.join("ok.truth.csv");
        fs::write(&p, good).unwrap();
        let rows = read_truth_csv(&p).unwrap();
        assert_eq!(
            rows[1],
            TruthRow {
                frame: 1,
                t_s: 0.1,
                x_px: 3.0,
                y_px: 4.0
            }
        );
        fs::write(&p, good.replace('\n', "\r\n")).unwrap();
        assert_eq!(read_truth_csv(&p).unwrap(), rows);

        let cases = [
            ("", 1),
            ("frame,t,x,y\n0,0,1,2\n", 1),
            ("frame,t_s,x_px,y_px\n", 2),
            ("frame,t_s,x_px,y_px\n0,0,1\n", 2),
            ("frame,t_s,x_px,y_px\n0,0,1,2,3\n", 2),
            ("frame,t_s,x_px,y_px\n0,0,1,2\n2,0.1,1,2\n", 3),
            ("frame,t_s,x_px,y_px\n0,0,1,2\n-1,0.1,1,2\n", 3),
            ("frame,t_s,x_px,y_px\n0,0,abc,2\n", 2),
            ("frame,t_s,x_px,y_px\n0,0,NaN,2\n", 2),
            ("frame,t_s,x_px,y_px\n0,0,1,inf\n", 2),
            ("frame,t_s,x_px,y_px\n0,0,1,2\n\n1,0.1,1,2\n", 3),
        ];
        for (text, line) in cases {
            fs::write(&p, text).unwrap();
            match read_truth_csv(&p) {
                Err(SynthError::TruthCsv { line: l, .. }) => assert_eq!(l, line, "{text:?}"),
                other => panic!("{text:?}: expected a line-{line} error, got {other:?}"),
            }
        }
        let e = read_truth_csv(&dir.0.join("missing.csv")).unwrap_err();
        assert!(matches!(e, SynthError::Io { .. }));
    }
}
