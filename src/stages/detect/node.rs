//! Stage 2 as a pipeline node: the hand detector on frames read in place.

use serde::Deserialize;
use std::path::PathBuf;
use std::time::Duration;

use opencv::core::Mat;

use crate::engine::stage::{FrameView, Frames, Processed, RunCtx, Stage};
use crate::msg::{DetectionMsg, FrameHeader, PixelFormat};
use crate::stages::detect::landmarks::LandmarkConfig;
use crate::stages::detect::Source as DetSource;
use crate::stages::detect::{DetectConfig as DetectorConfig, DetectError, Detector, HandDetector};

/// Stage 2 on frame messages.
pub struct DetectNode {
    detector: HandDetector,
    delay: Duration,
    code: u8,
}

impl DetectNode {
    pub fn new(cfg: &DetectConfig) -> Result<Self, DetectError> {
        let kind = match (cfg.detector, &cfg.cascade) {
            (Some(d), _) => d,
            (None, Some(_)) => Detector::Cascade,
            (None, None) => {
                let (d, warning) = Detector::default_choice();
                if let Some(w) = warning {
                    tracing::warn!(reason = %w, "detector");
                }
                d
            }
        };
        let detector = HandDetector::new(DetectorConfig {
            work_size: cfg.work_size,
            cascade: cfg.cascade.as_ref().map(Into::into),
            detector: kind,
            landmarks: LandmarkConfig {
                variant: cfg.model,
                backend: cfg.backend,
                threads: cfg.threads,
                ..LandmarkConfig::default()
            },
            ..DetectorConfig::default()
        })?;
        Ok(Self {
            detector,
            delay: Duration::from_secs_f64((cfg.extra_delay_ms / 1000.0).max(0.0)),
            code: match kind {
                _ if cfg.cascade.is_some() => DetectionMsg::DETECTOR_CASCADE,
                Detector::Landmarks => DetectionMsg::DETECTOR_LANDMARKS,
                Detector::Skin => DetectionMsg::DETECTOR_SKIN,
                Detector::Cascade => DetectionMsg::DETECTOR_CASCADE,
            },
        })
    }

    /// Detects the hand in a frame whose pixels are `pixels` (read in place).
    pub fn process(&mut self, h: &FrameHeader, pixels: &[u8]) -> Result<DetectionMsg, DetectError> {
        let bad = |reason: String| DetectError::Frame {
            frame: h.frame,
            reason,
        };
        if h.format != PixelFormat::BGR8 {
            return Err(bad(format!("pixel format {:?} is not BGR8", h.format)));
        }
        let need = h.stride as usize * h.height as usize;
        if pixels.len() < need
            || (h.stride as usize) < 3 * h.width as usize
            || h.width == 0
            || h.height == 0
        {
            return Err(bad(h.buffer_mismatch(pixels.len())));
        }
        // SAFETY: `pixels` holds `stride * height` bytes (checked above) and outlives
        // `frame`, which only lives for this call. The detector reads the frame and
        // never writes to it, so handing OpenCV a mutable pointer to shared,
        // read-only memory is sound.
        let frame = unsafe {
            Mat::new_rows_cols_with_data_unsafe(
                h.height as i32,
                h.width as i32,
                opencv::core::CV_8UC3,
                pixels.as_ptr() as *mut std::ffi::c_void,
                h.stride as usize,
            )
        }
        .map_err(|e| bad(e.message))?;
        let found = self.detector.detect(&frame, h.frame)?;
        if !self.delay.is_zero() {
            std::thread::sleep(self.delay);
        }
        let mut m = DetectionMsg {
            seq: h.seq,
            capture_ns: h.capture_ns,
            frame: h.frame,
            t_ns: h.t_ns,
            width: h.width,
            height: h.height,
            detector: self.code,
            ..DetectionMsg::default()
        };
        if let Some(d) = found.hand {
            m.detected = 1;
            m.kept = 1;
            m.x_px = d.x;
            m.y_px = d.y;
            m.radius_px = d.radius;
            m.confidence = d.confidence as f32;
            m.source = match d.source {
                DetSource::Skin => DetectionMsg::SOURCE_SKIN,
                DetSource::Cascade => DetectionMsg::SOURCE_CASCADE,
                DetSource::Motion => DetectionMsg::SOURCE_MOTION,
                DetSource::Landmarks => DetectionMsg::SOURCE_LANDMARKS,
            };
        }
        if let Some(hand) = found.landmarks {
            m.has_landmarks = 1;
            m.landmarks = hand.landmarks;
        }
        Ok(m)
    }
}

impl Stage for DetectNode {
    type In = Frames;
    type Out = DetectionMsg;
    fn process(&mut self, f: &dyn FrameView, ctx: &RunCtx) -> Processed<DetectionMsg> {
        let d = DetectNode::process(self, f.header(), f.pixels())?;
        if let Some(st) = ctx.status {
            use std::sync::atomic::Ordering::Relaxed;
            let found = d.detected != 0;
            st.hand.store(found, Relaxed);
            if found {
                st.found.fetch_add(1, Relaxed);
                st.confidence_milli
                    .store((d.confidence.clamp(0.0, 1.0) * 1000.0) as u64, Relaxed);
            }
        }
        Ok(Some(d))
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct DetectConfig {
    pub work_size: i32,
    #[serde(deserialize_with = "crate::files::path_or_none")]
    pub cascade: Option<PathBuf>,
    /// "landmarks", "skin" or "cascade"; absent: landmarks when installed, else skin.
    pub detector: Option<crate::stages::detect::Detector>,
    /// Size of the landmark networks: "full" or "lite".
    pub model: crate::stages::detect::landmarks::Variant,
    /// What runs the landmark networks: "openvino" or "cpu"; absent:
    /// OpenVINO where installed.
    pub backend: Option<crate::stages::detect::landmarks::Backend>,
    /// Threads per landmark network.
    pub threads: usize,
    /// Extra time per frame, for tests of a slow stage (ms).
    pub extra_delay_ms: f64,
}

impl Default for DetectConfig {
    fn default() -> Self {
        Self {
            work_size: 320,
            cascade: None,
            detector: None,
            model: crate::stages::detect::landmarks::Variant::Full,
            backend: None,
            threads: 1,
            extra_delay_ms: 0.0,
        }
    }
}
