//! Stage 1 of the paper: record a demonstration.
//!
//! Frames come from a live source (the camera, or a file played as if it were
//! the camera) and are written as MPEG-4 part 2 ([`crate::video::Encoder`])
//! at the source's rate, ready for `mimic replay` (trim with `--from/--to`). A frame the
//! camera lost (a gap in its sequence numbers) is filled with the one before,
//! so the video keeps the camera's timing. The video is written under a
//! temporary name and renamed when complete, so a failed recording never
//! leaves a truncated file under the real name; a camera that is unplugged
//! mid-way ends the recording with what it gave until then, and so does a
//! stop asked for by the observer (Ctrl-C): the file is finished and playable.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use opencv::core::Mat;

use crate::video::{Codec, Encoder};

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

/// A video being written: under a temporary name until [`Recorder::finish`]
/// renames it; dropped unfinished, the temporary file is removed. Frames
/// the source lost (a gap in its frame numbers) are written again as the
/// frame before, up to the limit. Shared by [`record`] and the `record`
/// pipeline stage (`record --view`).
pub struct Recorder {
    /// `None` once finished.
    writer: Option<Encoder>,
    tmp: PathBuf,
    out: PathBuf,
    prev: Mat,
    spare: Mat,
    last: Option<u64>,
    written: u64,
    repeated: u64,
    limit: u64,
    finished: bool,
}

impl Recorder {
    /// Opens a writer for `seconds` of `width`×`height` frames at `fps` into
    /// `out` (its directory is made).
    pub fn create(
        out: &Path,
        seconds: f64,
        fps: f64,
        width: i32,
        height: i32,
    ) -> Result<Self, RecordError> {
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
        let ext = out.extension().and_then(|e| e.to_str()).unwrap_or("mp4");
        let tmp = out.with_extension(format!("partial-{}.{ext}", std::process::id()));
        let writer = Encoder::create(&tmp, width, height, fps, Codec::Mpeg4).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            write_err(e.reason().to_string())
        })?;
        Ok(Self {
            writer: Some(writer),
            tmp,
            out: out.to_path_buf(),
            prev: Mat::default(),
            spare: Mat::default(),
            last: None,
            written: 0,
            repeated: 0,
            limit: (seconds * fps).round().max(1.0) as u64,
            finished: false,
        })
    }

    fn write_err(&self, reason: String) -> RecordError {
        RecordError::Write {
            path: self.out.clone(),
            reason,
        }
    }

    /// Frames the recording will have at most.
    pub fn limit(&self) -> u64 {
        self.limit
    }

    /// Frames written so far, and of those the repeated ones.
    pub fn written(&self) -> (u64, u64) {
        (self.written, self.repeated)
    }

    /// Whether the limit is reached.
    pub fn full(&self) -> bool {
        self.written >= self.limit
    }

    /// Writes source frame number `index` (after the frame before it again
    /// for each frame lost in between); `on_write` sees the count after
    /// every frame written and may ask to stop (the rest of this call still
    /// writes the frame itself). Returns whether a stop was asked.
    pub fn push(
        &mut self,
        frame: Mat,
        index: u64,
        on_write: &mut dyn FnMut(u64, u64) -> bool,
    ) -> Result<bool, RecordError> {
        if self.full() {
            return Ok(false);
        }
        let lost = self.last.map_or(0, |l| index.saturating_sub(l + 1));
        let mut stop = false;
        for _ in 0..lost.min(self.limit - self.written - 1) {
            let prev = std::mem::take(&mut self.prev);
            let r = self.write(&prev);
            self.prev = prev;
            r?;
            self.written += 1;
            self.repeated += 1;
            stop |= on_write(self.written, self.repeated);
        }
        self.write(&frame)?;
        self.written += 1;
        stop |= on_write(self.written, self.repeated);
        self.last = Some(index);
        self.spare = std::mem::replace(&mut self.prev, frame);
        Ok(stop)
    }

    fn write(&mut self, frame: &Mat) -> Result<(), RecordError> {
        let r = match self.writer.as_mut() {
            Some(w) => w.write(frame).map_err(|e| e.reason().to_string()),
            None => Err("the recording is already finished".into()),
        };
        r.map_err(|e| self.write_err(e))
    }

    /// A frame buffer no longer needed (the one before the last written),
    /// to read the next frame into.
    pub fn spare(&mut self) -> Mat {
        std::mem::take(&mut self.spare)
    }

    /// Closes the video, checks it can be read back with every frame, and
    /// renames it to its real name.
    pub fn finish(mut self) -> Result<(u64, u64), RecordError> {
        self.finished = true;
        let r = (|| {
            if let Some(w) = self.writer.take() {
                w.finish()
                    .map_err(|e| self.write_err(e.reason().to_string()))?;
            }
            if self.written == 0 {
                return Err(RecordError::NoFrames);
            }
            crate::stages::source::file::check_written(&self.tmp, self.written)
                .map_err(|e| self.write_err(e))?;
            std::fs::rename(&self.tmp, &self.out).map_err(|e| self.write_err(e.to_string()))
        })();
        if r.is_err() {
            let _ = std::fs::remove_file(&self.tmp);
        }
        r.map(|()| (self.written, self.repeated))
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if !self.finished {
            self.writer = None;
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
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
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| RecordError::Write {
            path: out.to_path_buf(),
            reason: e.to_string(),
        })?;
    }
    let mut src = paced::open(spec)?;
    let info = src.info();
    let mut rec = Recorder::create(out, seconds, info.fps, info.width, info.height)?;
    let limit = rec.limit();
    let mut on_write = |frames, repeated| {
        on_frame(&Progress {
            frames,
            repeated,
            limit,
            fps: info.fps,
        })
        .is_break()
    };
    let mut frame = Mat::default();
    let mut broke_off = None;
    while !rec.full() {
        let c = match src.next(&mut frame) {
            Ok(Some(c)) => c,
            Ok(None) => break,
            // An unplugged camera: keep what it gave.
            Err(e) if rec.written().0 > 0 => {
                broke_off = Some(e);
                break;
            }
            Err(e) => return Err(e.into()),
        };
        let stop = rec.push(std::mem::take(&mut frame), c.frame, &mut on_write)?;
        frame = rec.spare();
        if stop {
            break;
        }
    }
    let (n, repeated) = rec.finish()?;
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
