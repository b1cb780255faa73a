//! The source stages' node: a camera, a video file or the synthetic
//! renderer, writing each frame straight into the buffer the engine lends.

use serde::Deserialize;
use std::path::PathBuf;
use std::time::Duration;

use opencv::core::Mat;
use opencv::prelude::*;

use crate::engine::stage::{Processed, Produced, Source, StageError};
use crate::stages::source::file::Trim;
use crate::stages::source::paced::{self, FrameSource, SourceInfo, SourceSpec};

/// A source node's configuration: one of the three source kinds.
#[derive(Clone, Copy, Debug)]
pub enum SourceConfig<'a> {
    Camera(&'a CameraConfig),
    File(&'a FileConfig),
    Synthetic(&'a SyntheticConfig),
}

impl SourceConfig<'_> {
    /// The rate its frames come at: a camera's asked rate, a file's own
    /// (or the rate it is released at), a synthetic clip's.
    pub fn fps(self) -> Result<f64, String> {
        match self {
            SourceConfig::Camera(c) => Ok(c.fps as f64),
            SourceConfig::Synthetic(s) => Ok(s.fps),
            SourceConfig::File(f) => match f.fps {
                Some(r) => Ok(r),
                None => crate::stages::source::file::VideoSource::open(
                    f.path.as_deref().ok_or("the file source has no path")?,
                    Trim {
                        from_s: f.from_s,
                        to_s: f.to_s,
                    },
                )
                .map(|v| v.info().fps)
                .map_err(|e| e.to_string()),
            },
        }
    }
}

/// The live source a source node's config describes.
pub fn source_spec(cfg: SourceConfig) -> Result<SourceSpec, String> {
    Ok(match cfg {
        SourceConfig::Camera(c) => {
            SourceSpec::Camera(crate::stages::source::camera::CameraRequest {
                device: c.device.clone().into(),
                width: c.width,
                height: c.height,
                fps: c.fps,
                format: c.format.clone(),
            })
        }
        SourceConfig::File(f) => {
            let Some(path) = &f.path else {
                return Err("file source: `path` is not set; use --set source.path=VIDEO".into());
            };
            SourceSpec::File {
                path: path.clone(),
                realtime: f.realtime,
                trim: Trim {
                    from_s: f.from_s,
                    to_s: f.to_s,
                },
                fps: f.fps,
            }
        }
        SourceConfig::Synthetic(s) => SourceSpec::Synthetic {
            cfg: paced::SyntheticSource::config(
                &s.motion, s.seconds, s.fps, s.width, s.height, s.seed,
            )
            .map_err(|e| e.to_string())?,
            realtime: s.realtime,
        },
    })
}

/// Stage 1 as a pipeline node.
pub struct SourceNode {
    src: Box<dyn FrameSource>,
    info: SourceInfo,
    limit: Option<Duration>,
}

impl SourceNode {
    pub fn new(cfg: SourceConfig) -> Result<Self, StageError> {
        let spec = source_spec(cfg)?;
        let src = paced::open(&spec)?;
        // A camera runs until stopped, or for `seconds` when set.
        let limit = match cfg {
            SourceConfig::Camera(c) if c.seconds > 0.0 => Some(Duration::from_secs_f64(c.seconds)),
            _ => None,
        };
        Ok(Self {
            info: src.info(),
            src,
            limit,
        })
    }

    /// The frames' size and nominal rate.
    pub fn info(&self) -> SourceInfo {
        self.info
    }
}

impl Source for SourceNode {
    fn frame_len(&self) -> usize {
        (self.info.width * self.info.height * 3) as usize
    }

    fn fps(&self) -> f64 {
        self.info.fps
    }

    fn describe(&self) -> Option<String> {
        self.src.describe()
    }

    fn limit(&self) -> Option<Duration> {
        self.limit
    }

    fn next(&mut self, seq: u64, pixels: &mut [u8]) -> Processed<Produced> {
        let info = self.info;
        if pixels.len() < self.frame_len() {
            return Err(format!(
                "a frame buffer of {} bytes for {}x{}",
                pixels.len(),
                info.width,
                info.height
            )
            .into());
        }
        // SAFETY: `pixels` is a live, exclusively borrowed buffer of at least
        // `width * height * 3` bytes (checked above) for the duration of this
        // call, and `m` does not outlive it. OpenCV writes into it in place
        // because size and type match (it would reallocate, not overflow,
        // otherwise — which is checked below).
        let mut m = unsafe {
            Mat::new_rows_cols_with_data_unsafe(
                info.height,
                info.width,
                opencv::core::CV_8UC3,
                pixels.as_mut_ptr() as *mut std::ffi::c_void,
                (info.width * 3) as usize,
            )
        }
        .map_err(|e| e.message)?;
        let ptr = m.data();
        let Some(c) = self.src.next(&mut m)? else {
            return Ok(None);
        };
        if m.data() != ptr || m.cols() != info.width || m.rows() != info.height {
            return Err(
                format!("the source changed frame size to {}x{}", m.cols(), m.rows()).into(),
            );
        }
        Ok(Some(Produced {
            header: c.header(seq, &info),
            work_ns: c.work_ns,
        }))
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    pub device: String,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
    /// "auto", "yuyv" or "mjpeg".
    pub format: String,
    /// Stop after this many seconds (0 = run until stopped).
    pub seconds: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            device: "/dev/video0".into(),
            width: 640,
            height: 480,
            fps: 30,
            format: "auto".into(),
            seconds: 0.0,
        }
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct FileConfig {
    #[serde(deserialize_with = "crate::files::path_or_none")]
    pub path: Option<PathBuf>,
    /// Play at the clip's frame rate (as if it were the camera) or as fast as possible.
    pub realtime: bool,
    pub from_s: Option<f64>,
    pub to_s: Option<f64>,
    /// Release frames at this rate instead of the clip's own (with `realtime`).
    pub fps: Option<f64>,
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SyntheticConfig {
    pub motion: String,
    pub seconds: f64,
    pub fps: f64,
    pub width: i32,
    pub height: i32,
    pub seed: u64,
    pub realtime: bool,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        Self {
            motion: "wave".into(),
            seconds: 10.0,
            fps: 30.0,
            width: 640,
            height: 480,
            seed: 1,
            realtime: true,
        }
    }
}
