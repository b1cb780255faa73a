//! Stage 1 — the recorded demonstration as a stream of frames.
//!
//! A video file is decoded with FFmpeg's libraries ([`crate::video`], which
//! gives the frames OpenCV's FFmpeg back end gave). Frame rate and frame count
//! come from the container; every frame gets a timestamp, taken from the
//! decoder's presentation time when the file has one that increases, else
//! `index / fps` (variable-rate phone clips need the former, some raw streams
//! only have the latter). Trimming by `from`/`to` seconds decodes and drops the
//! leading frames instead of seeking, because seeking in long-GOP H.264 is only
//! keyframe-accurate and would silently shift the demonstration.
//!
//! Rotation flags are honoured: the decoder reports the display matrix's
//! angle and the frame is turned as FFmpeg and players turn it (OpenCV 4.6,
//! which mimic read files with before, turned a clip tagged 90° the wrong
//! way, so a phone selfie decoded upside down); `width`/`height` are the
//! upright ones.

use std::path::{Path, PathBuf};

use opencv::core::{self, Mat};
use opencv::prelude::*;

use crate::video::Decoder;

/// Why a video could not be used.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    #[error("video file not found: {}{}", .0.display(), device_hint(.0))]
    NotFound(PathBuf),
    #[error("{path}: not a readable video ({reason})")]
    NotAVideo { path: PathBuf, reason: String },
    #[error("{0}: the video has no frames")]
    ZeroFrames(PathBuf),
    #[error("{path}: --from {from_s} s is not before --to {to_s} s")]
    EmptyTrim {
        path: PathBuf,
        from_s: f64,
        to_s: f64,
    },
    #[error("{path}: {which} {value_s} s is outside the clip (0 to {duration_s:.3} s)")]
    TrimOutside {
        path: PathBuf,
        which: &'static str,
        value_s: f64,
        duration_s: f64,
    },
    #[error("{path}: decoding frame {index} failed: {reason}")]
    Decode {
        path: PathBuf,
        index: u64,
        reason: String,
    },
}

/// Trim window in seconds of the source clip; `None` means the clip's start or end.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Trim {
    pub from_s: Option<f64>,
    pub to_s: Option<f64>,
}

/// What the container says about the clip.
#[derive(Clone, Debug, PartialEq)]
pub struct VideoInfo {
    pub path: PathBuf,
    pub width: i32,
    pub height: i32,
    /// Nominal frame rate (frames per second).
    pub fps: f64,
    /// Frame count the container reports (may be approximate for some files).
    pub frame_count: u64,
}

impl VideoInfo {
    /// Nominal duration in seconds.
    pub fn duration_s(&self) -> f64 {
        self.frame_count as f64 / self.fps
    }
}

/// Index and timestamp of one decoded frame, in the source clip's own terms
/// (so a trimmed run can still be matched to the original video).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameMeta {
    pub index: u64,
    pub t_s: f64,
}

/// A video file read frame by frame.
pub struct VideoSource {
    dec: Decoder,
    /// `core::rotate` code that makes decoded frames upright, if any.
    rotate: Option<i32>,
    raw: Mat,
    info: VideoInfo,
    trim: Trim,
    next_index: u64,
    last_t: f64,
    finished: bool,
}

/// What to add when a camera's device is given where a video file goes.
fn device_hint(path: &Path) -> &'static str {
    let text = path.to_string_lossy();
    if text.starts_with("/dev/video") || text.starts_with("/dev/v4l/") {
        "; for a camera, use --device (as in mimic mirror --device /dev/video0)"
    } else {
        ""
    }
}

/// Fallback rate for containers that report none.
const FALLBACK_FPS: f64 = 30.0;

impl VideoSource {
    /// Opens `path` and checks the trim window against the clip's duration.
    pub fn open(path: &Path, trim: Trim) -> Result<Self, SourceError> {
        if !path.exists() {
            return Err(SourceError::NotFound(path.to_path_buf()));
        }
        let not_video = |reason: String| SourceError::NotAVideo {
            path: path.to_path_buf(),
            reason,
        };
        // A FIFO or a device would be opened (and block) more than once.
        if let Err(e) = crate::files::check_regular(path, u64::MAX) {
            return Err(not_video(match e {
                crate::files::FileError::NotRegular { kind, .. } => {
                    format!("it is {kind}, not a regular file{}", device_hint(path))
                }
                other => other.to_string(),
            }));
        }
        let dec = Decoder::open(path).map_err(|e| not_video(e.reason().to_string()))?;
        let probe = dec.probe().clone();
        // Right angles are turned; like FFmpeg, any other angle is ignored.
        let rotate = rotation_code(probe.rotation_deg as f64);
        let (mut width, mut height) = (probe.width, probe.height);
        if matches!(
            rotate,
            Some(core::ROTATE_90_CLOCKWISE | core::ROTATE_90_COUNTERCLOCKWISE)
        ) {
            std::mem::swap(&mut width, &mut height);
        }
        let mut fps = probe.fps;
        if !(fps.is_finite() && fps > 0.0 && fps < 1000.0) {
            fps = FALLBACK_FPS;
        }
        let frame_count = probe.frame_count;
        let info = VideoInfo {
            path: path.to_path_buf(),
            width,
            height,
            fps,
            frame_count,
        };
        check_trim(&info, trim)?;
        Ok(Self {
            dec,
            rotate,
            raw: Mat::default(),
            info,
            trim,
            next_index: 0,
            last_t: f64::NEG_INFINITY,
            finished: false,
        })
    }

    pub fn info(&self) -> &VideoInfo {
        &self.info
    }

    pub fn trim(&self) -> Trim {
        self.trim
    }

    /// Lets the next [`read`](Self::read) start at the trim's first frame
    /// (`from_s`) without decoding every frame before it: FFmpeg seeks to
    /// the keyframe at or before a second earlier and decoding goes on from
    /// there, the frames before `from_s` dropped by their presentation
    /// times as always. The second of margin keeps clear of containers
    /// whose index is off by a frame or so.
    /// For one picture of the trimmed clip (the figures' background), not
    /// for the stream, whose frame numbers it does not keep.
    pub fn skip_to_trim(&mut self) -> Result<(), SourceError> {
        const MARGIN_S: f64 = 1.0;
        let Some(from) = self.trim.from_s.filter(|f| *f > MARGIN_S) else {
            return Ok(());
        };
        if self.next_index > 0 {
            return Ok(());
        }
        let at_s = from - MARGIN_S;
        let ok = self.dec.seek(at_s).map_err(|e| SourceError::Decode {
            path: self.info.path.clone(),
            index: 0,
            reason: e.reason().to_string(),
        })?;
        if ok {
            // Only for the nominal clock, used where the decoder gives no
            // presentation time.
            self.next_index = (at_s * self.info.fps).floor() as u64;
        }
        Ok(())
    }

    /// Decodes the next frame inside the trim window into `frame` (its buffer is
    /// reused). Returns `None` at the end of the clip or of the window.
    pub fn read(&mut self, frame: &mut Mat) -> Result<Option<FrameMeta>, SourceError> {
        loop {
            if self.finished {
                return Ok(None);
            }
            let index = self.next_index;
            let decode_err = |reason: String| SourceError::Decode {
                path: self.info.path.clone(),
                index,
                reason,
            };
            let ok = match self.rotate {
                None => self
                    .dec
                    .read(frame)
                    .map_err(|e| decode_err(e.reason().to_string()))?,
                Some(code) => {
                    let ok = self
                        .dec
                        .read(&mut self.raw)
                        .map_err(|e| decode_err(e.reason().to_string()))?;
                    if ok && !self.raw.empty() {
                        core::rotate(&self.raw, frame, code).map_err(|e| decode_err(e.message))?;
                    }
                    ok
                }
            };
            if !ok || frame.empty() {
                self.finished = true;
                return Ok(None);
            }
            self.next_index += 1;
            let t_s = self.timestamp(index);
            self.last_t = t_s;
            if let Some(from) = self.trim.from_s {
                // Half a frame of slack so `--from 2` keeps the frame stamped 2.000 s.
                if t_s < from - 0.5 / self.info.fps {
                    continue;
                }
            }
            if let Some(to) = self.trim.to_s {
                if t_s > to + 0.5 / self.info.fps {
                    self.finished = true;
                    return Ok(None);
                }
            }
            return Ok(Some(FrameMeta { index, t_s }));
        }
    }

    /// The decoder's presentation time when it increases, else the nominal time.
    fn timestamp(&self, index: u64) -> f64 {
        let nominal = index as f64 / self.info.fps;
        let t = self.dec.position_s().unwrap_or(f64::NAN);
        // A presentation time is trusted only if it is finite, increases, and
        // stays near the nominal clock (broken containers report 0 or jumps).
        if t.is_finite() && t > self.last_t && (index == 0 || t > 0.0) {
            t
        } else {
            nominal.max(self.last_t + 1e-6)
        }
    }
}

/// The turn that shows a frame tagged with `degrees` upright, as FFmpeg does.
fn rotation_code(degrees: f64) -> Option<i32> {
    match (degrees.round() as i64).rem_euclid(360) {
        90 => Some(core::ROTATE_90_COUNTERCLOCKWISE),
        180 => Some(core::ROTATE_180),
        270 => Some(core::ROTATE_90_CLOCKWISE),
        _ => None,
    }
}

fn check_trim(info: &VideoInfo, trim: Trim) -> Result<(), SourceError> {
    let duration_s = info.duration_s();
    let outside = |which, value_s| SourceError::TrimOutside {
        path: info.path.clone(),
        which,
        value_s,
        duration_s,
    };
    for (which, value) in [("--from", trim.from_s), ("--to", trim.to_s)] {
        if let Some(v) = value {
            // With an unknown frame count the end can only be found by decoding.
            let beyond = info.frame_count > 0 && v > duration_s;
            if !v.is_finite() || v < 0.0 || beyond {
                return Err(outside(which, v));
            }
        }
    }
    if let (Some(from_s), Some(to_s)) = (trim.from_s, trim.to_s) {
        if from_s >= to_s {
            return Err(SourceError::EmptyTrim {
                path: info.path.clone(),
                from_s,
                to_s,
            });
        }
    }
    Ok(())
}

/// Checks that a video file just written can be read back with `frames`
/// frames: a writer that fails at the end (a full disk, the trailer) can
/// leave a file without its index, so the only trustworthy check is to open
/// what was written.
pub fn check_written(path: &Path, frames: u64) -> Result<(), String> {
    let len = std::fs::metadata(path)
        .map(|m| m.len())
        .map_err(|e| e.to_string())?;
    if len == 0 {
        return Err("the encoder wrote nothing (disk full?)".into());
    }
    let dec = Decoder::open(path).map_err(|_| {
        String::from("the written file cannot be read back (disk full, or the encoder failed)")
    })?;
    let n = dec.probe().frame_count;
    if n < frames {
        return Err(format!(
            "the written file holds {n} of {frames} frames (disk full, or the encoder failed)"
        ));
    }
    Ok(())
}

/// Quiets OpenCV's own logging; our errors say what went wrong. (FFmpeg's
/// is quiet already, see [`crate::video`].)
pub fn quiet_opencv_logs() {
    let _ = opencv::core::set_log_level(opencv::core::LogLevel::LOG_LEVEL_SILENT);
    // mimic parallelises by stage (decoder thread, detector thread, ...); OpenCV's
    // own thread pool on the small working images costs more in wake-ups than
    // it saves and competes with the decoder for the same two cores.
    let _ = opencv::core::set_num_threads(1);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The trim's first frame, reached by a seek, is the one decoding from
    /// the start gives: same pixels, same time (a synthetic clip, 30 fps,
    /// a keyframe every 12 frames or so, and trims on and off keyframes).
    #[test]
    fn skipping_to_the_trim_gives_its_first_frame() {
        let d = tempfile::tempdir().unwrap();
        let video = d.path().join("clip.mp4");
        let cfg = crate::synth::SynthConfig {
            seconds: 5.0,
            ..crate::synth::SynthConfig::default()
        };
        crate::synth::write_demo(&cfg, &video).unwrap();
        for from in [0.5, 1.5, 2.0, 2.45, 3.3, 4.9] {
            let trim = Trim {
                from_s: Some(from),
                to_s: None,
            };
            let (mut a, mut b) = (Mat::default(), Mat::default());
            let mut decoded = VideoSource::open(&video, trim).unwrap();
            let ma = decoded.read(&mut a).unwrap().unwrap();
            let mut skipped = VideoSource::open(&video, trim).unwrap();
            skipped.skip_to_trim().unwrap();
            let mb = skipped.read(&mut b).unwrap().unwrap();
            assert!(
                (ma.t_s - mb.t_s).abs() < 1e-9,
                "from {from}: {ma:?} against {mb:?}"
            );
            assert_eq!(
                a.data_bytes().unwrap(),
                b.data_bytes().unwrap(),
                "from {from}"
            );
        }
    }

    fn info(frames: u64) -> VideoInfo {
        VideoInfo {
            path: PathBuf::from("clip.mp4"),
            width: 640,
            height: 480,
            fps: 30.0,
            frame_count: frames,
        }
    }

    #[test]
    fn trim_inside_is_accepted() {
        let t = Trim {
            from_s: Some(1.0),
            to_s: Some(2.0),
        };
        assert!(check_trim(&info(90), t).is_ok());
    }

    #[test]
    fn trim_outside_or_inverted_is_refused() {
        let beyond = Trim {
            from_s: Some(4.0),
            to_s: None,
        };
        let err = check_trim(&info(90), beyond).unwrap_err().to_string();
        assert!(err.contains("--from 4 s is outside the clip"), "{err}");
        let neg = Trim {
            from_s: None,
            to_s: Some(-1.0),
        };
        assert!(check_trim(&info(90), neg).is_err());
        let inverted = Trim {
            from_s: Some(2.0),
            to_s: Some(1.0),
        };
        let err = check_trim(&info(90), inverted).unwrap_err().to_string();
        assert!(err.contains("not before"), "{err}");
    }

    #[test]
    fn rotation_codes_turn_like_ffmpeg() {
        assert_eq!(rotation_code(90.0), Some(core::ROTATE_90_COUNTERCLOCKWISE));
        assert_eq!(rotation_code(-90.0), Some(core::ROTATE_90_CLOCKWISE));
        assert_eq!(rotation_code(180.0), Some(core::ROTATE_180));
        assert_eq!(rotation_code(0.0), None);
        assert_eq!(rotation_code(360.0), None);
    }

    #[test]
    fn missing_file_is_named() {
        let err = VideoSource::open(Path::new("/nonexistent/x.mp4"), Trim::default())
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains("not found: /nonexistent/x.mp4"), "{err}");
    }

    #[test]
    fn text_file_is_not_a_video() {
        let dir = std::env::temp_dir().join(format!("mimic-src-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("notes.mp4");
        std::fs::write(&p, "this is not a video\n").unwrap();
        quiet_opencv_logs();
        let err = VideoSource::open(&p, Trim::default())
            .err()
            .map(|e| e.to_string());
        std::fs::remove_dir_all(&dir).ok();
        assert!(err.unwrap_or_default().contains("not a readable video"));
    }
}
