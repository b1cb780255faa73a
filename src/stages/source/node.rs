//! The source stages' node: a camera, a video file or the synthetic
//! renderer, writing each frame straight into the buffer the engine lends.

use std::time::Duration;

use opencv::core::Mat;
use opencv::prelude::*;

use crate::engine::stage::{Produced, Source, StageError};
use crate::stages::registry::StageConfig;
use crate::stages::source::file::Trim;
use crate::stages::source::paced::{self, FrameSource, SourceInfo, SourceSpec};

/// The live source a source node's config describes.
pub fn source_spec(cfg: &StageConfig) -> Result<SourceSpec, String> {
    Ok(match cfg {
        StageConfig::Camera(c) => {
            SourceSpec::Camera(crate::stages::source::camera::CameraRequest {
                device: c.device.clone().into(),
                width: c.width,
                height: c.height,
                fps: c.fps,
                format: c.format.clone(),
            })
        }
        StageConfig::File(f) => {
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
        StageConfig::Synthetic(s) => SourceSpec::Synthetic {
            cfg: paced::SyntheticSource::config(
                &s.motion, s.seconds, s.fps, s.width, s.height, s.seed,
            )
            .map_err(|e| e.to_string())?,
            realtime: s.realtime,
        },
        _ => return Err("not a source stage".into()),
    })
}

/// Stage 1 as a pipeline node.
pub struct SourceNode {
    src: Box<dyn FrameSource>,
    info: SourceInfo,
    limit: Option<Duration>,
}

impl SourceNode {
    pub fn new(cfg: &StageConfig) -> Result<Self, StageError> {
        let spec = source_spec(cfg)?;
        let src = paced::open(&spec)?;
        // A camera runs until stopped, or for `seconds` when set.
        let limit = match cfg {
            StageConfig::Camera(c) if c.seconds > 0.0 => Some(Duration::from_secs_f64(c.seconds)),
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

    fn next(&mut self, seq: u64, pixels: &mut [u8]) -> Result<Option<Produced>, StageError> {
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
