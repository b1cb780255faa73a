//! Stage 1 of the paper: record a demonstration.
//!
//! Frames come from a live source (the camera, or a file played as if it were
//! the camera) and are written with OpenCV's `VideoWriter` at the source's
//! rate, ready for `mimic replay` (trim with `--from/--to`). A frame the
//! camera lost (a gap in its sequence numbers) is filled with the one before,
//! so the video keeps the camera's timing. The video is written under a
//! temporary name and renamed when complete, so a failed recording never
//! leaves a truncated file under the real name; a camera that is unplugged
//! mid-way ends the recording with what it gave until then, and so does a
//! stop asked for by the observer (Ctrl-C): the file is finished and playable.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use opencv::core::{Mat, Size};
use opencv::prelude::*;
use opencv::videoio::{VideoWriter, VideoWriterTrait};

use crate::stages::source::paced::{self, LiveError, SourceSpec};

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    Source(#[from] LiveError),
    #[error("recording: --seconds must be positive, got {0}")]
    Seconds(f64),
    #[error("recording: cannot write {path}: {reason}")]
    Write { path: PathBuf, reason: String },
    #[error("recording: the source gave no frames")]
    NoFrames,
    #[error("{source}; the {frames} frames before are in {}", .path.display())]
    Interrupted {
        source: LiveError,
        frames: u64,
        path: PathBuf,
    },
}

/// What was recorded.
#[derive(Clone, Debug, PartialEq)]
pub struct Recorded {
    pub path: PathBuf,
    pub frames: u64,
    pub width: i32,
    pub height: i32,
    pub fps: f64,
    /// Frames written again in place of frames the camera lost.
    pub repeated: u64,
    /// What the source is (a camera: the format it granted).
    pub source: Option<String>,
}

/// How a recording gets on, for [`record`]'s observer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Progress {
    /// Frames written so far.
    pub frames: u64,
    /// Of those, repeated for frames the camera lost.
    pub repeated: u64,
    /// Frames the recording will have at most (`seconds` at the source's rate).
    pub limit: u64,
    /// The source's frame rate.
    pub fps: f64,
}

/// Records up to `seconds` of `spec` into `out`. `on_frame` sees every
/// frame written; when it says [`ControlFlow::Break`] (Ctrl-C) the
/// recording ends there and the file is finished as if the time were up.
pub fn record(
    spec: &SourceSpec,
    seconds: f64,
    out: &Path,
    on_frame: &mut dyn FnMut(&Progress) -> ControlFlow<()>,
) -> Result<Recorded, RecordError> {
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(RecordError::Seconds(seconds));
    }
    let write_err = |reason: String| RecordError::Write {
        path: out.to_path_buf(),
        reason,
    };
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| write_err(e.to_string()))?;
    }
    let mut src = paced::open(spec)?;
    let info = src.info();
    let ext = out.extension().and_then(|e| e.to_str()).unwrap_or("mp4");
    let tmp = out.with_extension(format!("partial-{}.{ext}", std::process::id()));
    let cv_err = |e: opencv::Error| write_err(e.message);
    let fourcc = VideoWriter::fourcc('m', 'p', '4', 'v').map_err(cv_err)?;
    let mut writer = VideoWriter::new(
        tmp.as_os_str(),
        fourcc,
        info.fps,
        Size::new(info.width, info.height),
        true,
    )
    .map_err(cv_err)?;
    if !writer.is_opened().unwrap_or(false) {
        return Err(write_err("no video writer for this file name".into()));
    }
    let limit = (seconds * info.fps).round().max(1.0) as u64;
    let progress = |frames, repeated| Progress {
        frames,
        repeated,
        limit,
        fps: info.fps,
    };
    let (mut frame, mut prev) = (Mat::default(), Mat::default());
    let mut last: Option<u64> = None;
    let (mut n, mut repeated) = (0u64, 0u64);
    let mut broke_off = None;
    let result = (|| {
        while n < limit {
            let c = match src.next(&mut frame) {
                Ok(Some(c)) => c,
                Ok(None) => break,
                // An unplugged camera: keep what it gave.
                Err(e) if n > 0 => {
                    broke_off = Some(e);
                    break;
                }
                Err(e) => return Err(e.into()),
            };
            let lost = last.map_or(0, |l| c.frame.saturating_sub(l + 1));
            let mut stop = false;
            for _ in 0..lost.min(limit - n - 1) {
                writer.write(&prev).map_err(cv_err)?;
                n += 1;
                repeated += 1;
                stop |= on_frame(&progress(n, repeated)).is_break();
            }
            writer.write(&frame).map_err(cv_err)?;
            n += 1;
            stop |= on_frame(&progress(n, repeated)).is_break();
            last = Some(c.frame);
            std::mem::swap(&mut frame, &mut prev);
            if stop {
                break;
            }
        }
        writer.release().map_err(cv_err)?;
        if n == 0 {
            return Err(RecordError::NoFrames);
        }
        crate::stages::source::file::check_written(&tmp, n).map_err(write_err)?;
        std::fs::rename(&tmp, out).map_err(|e| write_err(e.to_string()))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result?;
    if let Some(source) = broke_off {
        return Err(RecordError::Interrupted {
            source,
            frames: n,
            path: out.to_path_buf(),
        });
    }
    Ok(Recorded {
        path: out.to_path_buf(),
        frames: n,
        width: info.width,
        height: info.height,
        fps: info.fps,
        repeated,
        source: src.describe(),
    })
}
