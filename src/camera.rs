//! The live source: a V4L2 webcam (`/dev/video0` by default).
//!
//! The camera is asked for the configured size, rate and pixel format; what
//! the driver grants is reported (drivers round to what the sensor supports).
//! YUYV frames are converted to BGR with one OpenCV call; MJPEG frames are
//! decoded with OpenCV's JPEG decoder. Frames are memory-mapped from the
//! driver (no copy before the conversion) and stamped with CLOCK_MONOTONIC
//! when dequeued, the clock every stage and process agrees on.
//!
//! Everything after capture — detection, filtering, smoothing, IK, commands —
//! is shared with the file and synthetic sources, so the paced file source
//! exercises the same code a camera does.

use std::io;
use std::path::{Path, PathBuf};

use opencv::core::{Mat, Vector};
use opencv::imgproc;
use opencv::prelude::*;
use v4l::buffer::Type;
use v4l::io::mmap::Stream as MmapStream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Device, FourCC};

/// Why the camera could not be used.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    #[error("camera {0}: no such device (is a webcam connected? `ls /dev/video*` lists them)")]
    NotFound(PathBuf),
    #[error("camera {0}: device is busy (another program is using it)")]
    Busy(PathBuf),
    #[error("camera {0}: permission denied (add yourself to the 'video' group)")]
    Permission(PathBuf),
    #[error("camera {path}: not a video capture device")]
    NotCapture { path: PathBuf },
    #[error("camera {path}: offers neither YUYV nor MJPEG (it offers {offered})")]
    NoFormat { path: PathBuf, offered: String },
    #[error("camera {path}: unknown format {format:?} (auto, yuyv or mjpeg)")]
    BadFormat { path: PathBuf, format: String },
    #[error("camera {path}: {what}: {source}")]
    Io {
        path: PathBuf,
        what: &'static str,
        source: io::Error,
    },
    #[error("camera {path}: converting a frame failed: {source}")]
    Convert {
        path: PathBuf,
        source: opencv::Error,
    },
}

/// What was asked of the camera.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraRequest {
    pub device: PathBuf,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
    /// "auto", "yuyv" or "mjpeg".
    pub format: String,
}

/// What the driver granted.
#[derive(Clone, Debug, PartialEq)]
pub struct Negotiated {
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub fourcc: String,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Pixels {
    Yuyv { stride: u32 },
    Mjpeg,
}

/// An open, streaming camera.
pub struct Camera {
    path: PathBuf,
    stream: MmapStream<'static>,
    pixels: Pixels,
    negotiated: Negotiated,
    // The device must outlive the stream's mapped buffers.
    _device: Device,
    sequence: u64,
}

fn classify(path: &Path, what: &'static str, e: io::Error) -> CameraError {
    match e.raw_os_error() {
        Some(libc::ENOENT) | Some(libc::ENODEV) | Some(libc::ENXIO) => {
            CameraError::NotFound(path.to_path_buf())
        }
        Some(libc::EBUSY) => CameraError::Busy(path.to_path_buf()),
        Some(libc::EACCES) | Some(libc::EPERM) => CameraError::Permission(path.to_path_buf()),
        Some(libc::ENOTTY) | Some(libc::EINVAL) if what == "query" => CameraError::NotCapture {
            path: path.to_path_buf(),
        },
        _ => CameraError::Io {
            path: path.to_path_buf(),
            what,
            source: e,
        },
    }
}

impl Camera {
    /// Opens and starts the camera, negotiating size, rate and format.
    pub fn open(req: &CameraRequest) -> Result<Self, CameraError> {
        let path = req.device.clone();
        if !path.exists() {
            return Err(CameraError::NotFound(path));
        }
        let want = match req.format.as_str() {
            "auto" => None,
            "yuyv" => Some(FourCC::new(b"YUYV")),
            "mjpeg" => Some(FourCC::new(b"MJPG")),
            other => {
                return Err(CameraError::BadFormat {
                    path,
                    format: other.to_string(),
                })
            }
        };
        let device = Device::with_path(&path).map_err(|e| classify(&path, "open", e))?;
        let caps = device
            .query_caps()
            .map_err(|e| classify(&path, "query", e))?;
        if !caps
            .capabilities
            .contains(v4l::capability::Flags::VIDEO_CAPTURE)
        {
            return Err(CameraError::NotCapture { path });
        }
        let offered: Vec<FourCC> = device
            .enum_formats()
            .map_err(|e| classify(&path, "list formats", e))?
            .into_iter()
            .map(|f| f.fourcc)
            .collect();
        let yuyv = FourCC::new(b"YUYV");
        let mjpg = FourCC::new(b"MJPG");
        // Uncompressed first: no decode cost and no compression artefacts;
        // MJPEG when the camera only reaches the rate that way.
        let fourcc = match want {
            Some(f) => f,
            None if offered.contains(&yuyv) => yuyv,
            None if offered.contains(&mjpg) => mjpg,
            None => {
                let names: Vec<String> = offered.iter().map(|f| f.to_string()).collect();
                return Err(CameraError::NoFormat {
                    path,
                    offered: names.join(", "),
                });
            }
        };
        let mut fmt = device
            .format()
            .map_err(|e| classify(&path, "get format", e))?;
        fmt.width = req.width;
        fmt.height = req.height;
        fmt.fourcc = fourcc;
        let fmt = device
            .set_format(&fmt)
            .map_err(|e| classify(&path, "set format", e))?;
        let params = device
            .set_params(&v4l::video::capture::Parameters::with_fps(req.fps.max(1)))
            .map_err(|e| classify(&path, "set frame rate", e))?;
        let fps = if params.interval.numerator > 0 {
            params.interval.denominator as f64 / params.interval.numerator as f64
        } else {
            req.fps as f64
        };
        let pixels = if fmt.fourcc == yuyv {
            Pixels::Yuyv { stride: fmt.stride }
        } else if fmt.fourcc == mjpg {
            Pixels::Mjpeg
        } else {
            return Err(CameraError::NoFormat {
                path,
                offered: fmt.fourcc.to_string(),
            });
        };
        let mut stream = MmapStream::with_buffers(&device, Type::VideoCapture, 4)
            .map_err(|e| classify(&path, "map buffers", e))?;
        stream.set_timeout(std::time::Duration::from_secs(2));
        // Starts streaming; a busy device fails here.
        CaptureStream::next(&mut stream).map_err(|e| classify(&path, "start streaming", e))?;
        let negotiated = Negotiated {
            width: fmt.width,
            height: fmt.height,
            fps,
            fourcc: fmt.fourcc.to_string(),
        };
        tracing::info!(device = %path.display(), width = fmt.width, height = fmt.height, fps, fourcc = %negotiated.fourcc, "camera negotiated");
        Ok(Self {
            path,
            stream,
            pixels,
            negotiated,
            _device: device,
            sequence: 0,
        })
    }

    pub fn negotiated(&self) -> &Negotiated {
        &self.negotiated
    }

    /// Waits for the next frame and converts it into `bgr`. Returns the frame
    /// number and its CLOCK_MONOTONIC capture time in ns.
    pub fn read(&mut self, bgr: &mut Mat) -> Result<(u64, u64), CameraError> {
        let (buf, meta) = CaptureStream::next(&mut self.stream)
            .map_err(|e| classify(&self.path, "capture", e))?;
        let capture_ns = crate::clock::monotonic_ns();
        let used = (meta.bytesused as usize).min(buf.len());
        let (w, h) = (self.negotiated.width as i32, self.negotiated.height as i32);
        let convert = |e| CameraError::Convert {
            path: self.path.clone(),
            source: e,
        };
        match self.pixels {
            Pixels::Yuyv { stride } => {
                let need = stride as usize * h as usize;
                if used < need {
                    return Err(CameraError::Io {
                        path: self.path.clone(),
                        what: "capture",
                        source: io::Error::new(
                            io::ErrorKind::UnexpectedEof,
                            format!("short frame: {used} of {need} bytes"),
                        ),
                    });
                }
                // SAFETY: `buf` holds at least `stride * h` bytes (checked above) and
                // outlives `yuyv`, which only borrows it for this conversion.
                let yuyv = unsafe {
                    Mat::new_rows_cols_with_data_unsafe(
                        h,
                        w,
                        opencv::core::CV_8UC2,
                        buf.as_ptr() as *mut _,
                        stride as usize,
                    )
                }
                .map_err(convert)?;
                imgproc::cvt_color(&yuyv, bgr, imgproc::COLOR_YUV2BGR_YUYV, 0).map_err(convert)?;
            }
            Pixels::Mjpeg => {
                let data: Vector<u8> = Vector::from_slice(&buf[..used]);
                let decoded = opencv::imgcodecs::imdecode(&data, opencv::imgcodecs::IMREAD_COLOR)
                    .map_err(convert)?;
                if decoded.empty() {
                    return Err(CameraError::Io {
                        path: self.path.clone(),
                        what: "capture",
                        source: io::Error::new(
                            io::ErrorKind::InvalidData,
                            "undecodable MJPEG frame",
                        ),
                    });
                }
                decoded.copy_to(bgr).map_err(convert)?;
            }
        }
        let seq = self.sequence;
        self.sequence += 1;
        Ok((seq, capture_ns))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req(device: &str) -> CameraRequest {
        CameraRequest {
            device: device.into(),
            width: 640,
            height: 480,
            fps: 30,
            format: "auto".into(),
        }
    }

    #[test]
    fn a_missing_device_is_a_clear_error() {
        let e = Camera::open(&req("/dev/video-mimic-test-none"))
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            e.contains("/dev/video-mimic-test-none: no such device"),
            "{e}"
        );
    }

    #[test]
    fn a_file_that_is_not_a_camera_is_refused() {
        let e = Camera::open(&req("/dev/null"))
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("camera /dev/null"), "{e}");
    }

    #[test]
    fn unknown_format_is_refused_before_opening() {
        let mut r = req("/dev/null");
        r.format = "h264".into();
        let e = Camera::open(&r)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("unknown format \"h264\""), "{e}");
    }
}
