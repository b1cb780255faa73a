//! Frame sources for live operation: the camera, a file played as if it were
//! the camera, and the synthetic renderer — one interface, so every stage
//! after capture is the same whichever is used.
//!
//! Paced sources release frame `k` at the absolute deadline `start + t_k`
//! (never "sleep one frame period", which drifts) and stamp it with the
//! monotonic time of release, as a camera driver stamps a frame when it is
//! captured (the camera source passes the driver's timestamp and sequence
//! number on). Unpaced sources run as fast as the consumer takes frames.

use std::path::PathBuf;

use opencv::core::Mat;

use crate::engine::clock::{monotonic_ns, sleep_until_ns};
use crate::stages::source::camera::{Camera, CameraError, CameraRequest};
use crate::stages::source::file::{SourceError, Trim, VideoSource};
use crate::synth::{Motion, SynthConfig, SynthError, SynthRenderer};

/// Why a live source failed.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error(transparent)]
    Camera(#[from] CameraError),
    #[error(transparent)]
    File(#[from] SourceError),
    #[error(transparent)]
    Synth(#[from] SynthError),
    #[error("{0}")]
    Config(String),
}

/// Size and nominal rate of a source.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SourceInfo {
    pub width: i32,
    pub height: i32,
    pub fps: f64,
}

/// One captured frame's identity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Captured {
    /// Frame index in the source.
    pub frame: u64,
    /// Source time of the frame (ns from the source's start).
    pub t_ns: u64,
    /// CLOCK_MONOTONIC time of capture (release, for paced files).
    pub capture_ns: u64,
    /// Time spent making the frame (decoding, rendering, converting), ns:
    /// the source's service time, without waiting for the frame to be due.
    pub work_ns: u64,
}

impl Captured {
    /// The header of this frame as frame number `seq` of a source of `info`'s
    /// size, packed BGR.
    pub fn header(&self, seq: u64, info: &SourceInfo) -> crate::msg::FrameHeader {
        crate::msg::FrameHeader {
            seq,
            capture_ns: self.capture_ns,
            frame: self.frame,
            t_ns: self.t_ns,
            width: info.width as u32,
            height: info.height as u32,
            stride: (info.width * 3) as u32,
            format: crate::msg::PixelFormat::BGR8,
        }
    }
}

/// A source of BGR frames.
pub trait FrameSource {
    fn info(&self) -> SourceInfo;
    /// The next frame into `bgr`, or `None` at the end.
    fn next(&mut self, bgr: &mut Mat) -> Result<Option<Captured>, LiveError>;
    /// What the source is, as it will be reported (a camera: what it granted).
    fn describe(&self) -> Option<String> {
        None
    }
}

/// What to open.
#[derive(Clone, Debug, PartialEq)]
pub enum SourceSpec {
    Camera(CameraRequest),
    File {
        path: PathBuf,
        realtime: bool,
        trim: Trim,
        /// Release frames at this rate instead of the clip's own (paced only).
        fps: Option<f64>,
    },
    Synthetic {
        cfg: SynthConfig,
        realtime: bool,
    },
}

/// Opens a source.
pub fn open(spec: &SourceSpec) -> Result<Box<dyn FrameSource>, LiveError> {
    Ok(match spec {
        SourceSpec::Camera(req) => Box::new(CameraSource::open(req)?),
        SourceSpec::File {
            path,
            realtime,
            trim,
            fps,
        } => Box::new(FileSource::open(path, *realtime, *trim)?.with_rate(*fps)?),
        SourceSpec::Synthetic { cfg, realtime } => {
            Box::new(SyntheticSource::new(cfg.clone(), *realtime)?)
        }
    })
}

struct CameraSource {
    cam: Camera,
    asked: CameraRequest,
    /// Capture time of the first frame: source time 0.
    start_ns: Option<u64>,
}

impl CameraSource {
    fn open(req: &CameraRequest) -> Result<Self, LiveError> {
        Ok(Self {
            cam: Camera::open(req)?,
            asked: req.clone(),
            start_ns: None,
        })
    }
}

impl FrameSource for CameraSource {
    fn info(&self) -> SourceInfo {
        let n = self.cam.negotiated();
        SourceInfo {
            width: n.width as i32,
            height: n.height as i32,
            fps: n.fps,
        }
    }

    fn next(&mut self, bgr: &mut Mat) -> Result<Option<Captured>, LiveError> {
        let f = self.cam.read_frame(bgr)?;
        let start = *self.start_ns.get_or_insert(f.capture_ns);
        Ok(Some(Captured {
            // The driver's numbering: a frame it lost leaves a gap.
            frame: f.sequence,
            t_ns: f.capture_ns.saturating_sub(start),
            capture_ns: f.capture_ns,
            // Converting to BGR; not the wait for the frame.
            work_ns: f.work_ns,
        }))
    }

    fn describe(&self) -> Option<String> {
        let a = &self.asked;
        Some(format!(
            "camera {}: {} (asked {} {}x{} at {} fps)",
            a.device.display(),
            self.cam.negotiated(),
            a.format,
            a.width,
            a.height,
            a.fps
        ))
    }
}

/// A video file, optionally paced at its own frame times.
pub struct FileSource {
    src: VideoSource,
    realtime: bool,
    /// Release rate when not the clip's own.
    rate: Option<f64>,
    released: u64,
    /// Monotonic time at which the first frame was released, and its source time.
    origin: Option<(u64, f64)>,
}

impl FileSource {
    pub fn open(path: &std::path::Path, realtime: bool, trim: Trim) -> Result<Self, LiveError> {
        Ok(Self {
            src: VideoSource::open(path, trim)?,
            realtime,
            rate: None,
            released: 0,
            origin: None,
        })
    }

    /// Releases frames at `fps` instead of the clip's own rate (`None`: its own).
    pub fn with_rate(mut self, fps: Option<f64>) -> Result<Self, LiveError> {
        if let Some(f) = fps {
            if !(f.is_finite() && f > 0.0) {
                return Err(LiveError::Config(format!(
                    "file source: fps must be a positive number, not {f}"
                )));
            }
        }
        self.rate = fps;
        Ok(self)
    }
}

impl FrameSource for FileSource {
    fn info(&self) -> SourceInfo {
        let i = self.src.info();
        SourceInfo {
            width: i.width,
            height: i.height,
            fps: self.rate.unwrap_or(i.fps),
        }
    }

    fn next(&mut self, bgr: &mut Mat) -> Result<Option<Captured>, LiveError> {
        let t0_ns = monotonic_ns();
        let Some(meta) = self.src.read(bgr)? else {
            return Ok(None);
        };
        let work_ns = monotonic_ns().saturating_sub(t0_ns);
        let (start, t0) = *self.origin.get_or_insert((monotonic_ns(), meta.t_s));
        if self.realtime {
            let due_s = match self.rate {
                Some(fps) => self.released as f64 / fps,
                None => (meta.t_s - t0).max(0.0),
            };
            sleep_until_ns(start + (due_s * 1e9) as u64);
        }
        self.released += 1;
        Ok(Some(Captured {
            frame: meta.index,
            t_ns: (meta.t_s.max(0.0) * 1e9) as u64,
            capture_ns: monotonic_ns(),
            work_ns,
        }))
    }
}

/// The synthetic renderer, paced at its frame rate.
pub struct SyntheticSource {
    renderer: SynthRenderer,
    realtime: bool,
    k: u64,
    start_ns: u64,
}

impl SyntheticSource {
    pub fn new(cfg: SynthConfig, realtime: bool) -> Result<Self, LiveError> {
        Ok(Self {
            renderer: SynthRenderer::new(cfg)?,
            realtime,
            k: 0,
            start_ns: 0,
        })
    }

    /// Convenience for pipeline configs.
    pub fn config(
        motion: &str,
        seconds: f64,
        fps: f64,
        width: i32,
        height: i32,
        seed: u64,
    ) -> Result<SynthConfig, LiveError> {
        let motion: Motion = motion.parse()?;
        let cfg = SynthConfig {
            motion,
            seconds,
            fps,
            width,
            height,
            seed,
            ..SynthConfig::default()
        };
        cfg.validate()?;
        Ok(cfg)
    }
}

impl FrameSource for SyntheticSource {
    fn info(&self) -> SourceInfo {
        let c = self.renderer.config();
        SourceInfo {
            width: c.width,
            height: c.height,
            fps: c.fps,
        }
    }

    fn next(&mut self, bgr: &mut Mat) -> Result<Option<Captured>, LiveError> {
        if self.k >= self.renderer.frame_count() {
            return Ok(None);
        }
        let fps = self.renderer.config().fps;
        if self.k == 0 {
            self.start_ns = monotonic_ns();
        }
        let t_ns = (self.k as f64 / fps * 1e9) as u64;
        let t0_ns = monotonic_ns();
        self.renderer.render(self.k, bgr)?;
        let work_ns = monotonic_ns().saturating_sub(t0_ns);
        if self.realtime {
            sleep_until_ns(self.start_ns + t_ns);
        }
        let c = Captured {
            frame: self.k,
            t_ns,
            capture_ns: monotonic_ns(),
            work_ns,
        };
        self.k += 1;
        Ok(Some(c))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::prelude::*;

    #[test]
    fn paced_synthetic_source_keeps_its_deadlines() {
        let cfg = SyntheticSource::config("wave", 0.5, 30.0, 320, 240, 3).unwrap();
        let mut s = SyntheticSource::new(cfg, true).unwrap();
        let mut m = Mat::default();
        let mut caps = Vec::new();
        while let Some(c) = s.next(&mut m).unwrap() {
            caps.push(c);
        }
        assert_eq!(caps.len(), 15);
        // The clock starts when frame 0 starts rendering (a slow first render
        // must not make the later frames look early).
        let start = caps[0].capture_ns - caps[0].work_ns;
        for c in &caps {
            // Never early; lateness is reported by benchmarks, not asserted here.
            assert!(
                c.capture_ns + 1_000_000 >= start + c.t_ns,
                "frame {} released early",
                c.frame
            );
        }
        assert_eq!(
            (m.cols(), m.rows(), m.typ()),
            (320, 240, opencv::core::CV_8UC3)
        );
    }

    #[test]
    fn unpaced_file_source_reads_every_frame() {
        let dir = std::env::temp_dir().join(format!("mimic-live-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let video = dir.join("w.mp4");
        let cfg = SyntheticSource::config("circle", 0.4, 30.0, 320, 240, 1).unwrap();
        crate::synth::write_demo(&cfg, &video).unwrap();
        let mut f = open(&SourceSpec::File {
            path: video,
            realtime: false,
            trim: Trim::default(),
            fps: None,
        })
        .unwrap();
        assert_eq!(f.info().width, 320);
        let mut m = Mat::default();
        let mut n = 0;
        while f.next(&mut m).unwrap().is_some() {
            n += 1;
        }
        std::fs::remove_dir_all(&dir).ok();
        assert_eq!(n, 12);
    }
}
