//! The live source: a V4L2 webcam (`/dev/video0` by default).
//!
//! The camera is asked for the configured size, rate and pixel format; what
//! the driver grants is what is used and reported (drivers round to what the
//! sensor supports, and some change the size they were asked for). YUYV
//! frames are converted to BGR with one OpenCV call, honouring the driver's
//! line length; MJPEG frames are decoded with libavcodec's JPEG decoder
//! ([`crate::video::jpeg`]) into the caller's buffer. Frames are memory-mapped from the driver.
//!
//! Each frame keeps the driver's identity: its sequence number (a gap is a
//! frame the driver lost) and its timestamp, taken by the driver on
//! CLOCK_MONOTONIC — the clock every stage and process agrees on — so the
//! end-to-end latency starts when the frame was captured, not when it was
//! dequeued. A driver without monotonic timestamps is stamped at dequeue.
//!
//! A frame the driver marks as broken (`V4L2_BUF_FLAG_ERROR`), a short or
//! undecodable frame and a frame older than one already delivered are
//! skipped and counted; only a run of [`MAX_BAD_IN_A_ROW`] of them is an
//! error. An unplugged camera is [`CameraError::Disconnected`].
//!
//! Everything after capture — detection, filtering, smoothing, IK, commands —
//! is shared with the file and synthetic sources, so the paced file source
//! exercises the same code a camera does. `tools/fakecam` plays a camera
//! without one (tests/camera.rs).

use std::io;
use std::path::{Path, PathBuf};
use std::time::Duration;

use opencv::core::Mat;
use opencv::imgproc;
use opencv::prelude::*;
use v4l::buffer::{Flags, Metadata, Type};
use v4l::io::mmap::Stream as MmapStream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Device, FourCC};

/// Consecutive frames skipped as broken before reading fails (a second at 30 fps).
pub const MAX_BAD_IN_A_ROW: u32 = 30;

/// How long to wait for one frame before the device counts as not answering.
pub const FRAME_TIMEOUT: Duration = Duration::from_secs(2);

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
    #[error("camera {path}: does not offer {format} (it offers {offered})")]
    NotOffered {
        path: PathBuf,
        format: String,
        offered: String,
    },
    #[error("camera {path}: unknown format {format:?} (auto, yuyv or mjpeg)")]
    BadFormat { path: PathBuf, format: String },
    #[error("camera {path}: disconnected after {frames} frames")]
    Disconnected { path: PathBuf, frames: u64 },
    #[error("camera {path}: no frame for {} s (the device does not answer)", .waited.as_secs_f64())]
    Timeout { path: PathBuf, waited: Duration },
    #[error("camera {path}: {count} broken frames in a row (last: {reason})")]
    BadFrames {
        path: PathBuf,
        count: u32,
        reason: String,
    },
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
    /// Bytes per line of an uncompressed format (0 for MJPEG).
    pub stride: u32,
}

impl std::fmt::Display for Negotiated {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} {}x{} at {} fps",
            self.fourcc,
            self.width,
            self.height,
            (self.fps * 100.0).round() / 100.0
        )
    }
}

/// One frame's identity, as the driver gave it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameInfo {
    /// The driver's sequence number (counts from 0 at stream start; a gap is
    /// a frame the driver lost).
    pub sequence: u64,
    /// Capture time on CLOCK_MONOTONIC, ns: the driver's timestamp, or the
    /// dequeue time when the driver has no monotonic timestamps.
    pub capture_ns: u64,
    /// When the frame was dequeued (CLOCK_MONOTONIC, ns).
    pub dequeued_ns: u64,
    /// Time spent converting the frame to BGR, ns.
    pub work_ns: u64,
    /// Whether `capture_ns` is the driver's timestamp.
    pub driver_timestamp: bool,
}

/// Frames skipped since the camera was opened, by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Skipped {
    /// Marked broken by the driver (`V4L2_BUF_FLAG_ERROR`).
    pub flagged: u64,
    /// Shorter than the format says, or undecodable, or of another size.
    pub broken: u64,
    /// Older than a frame already delivered (dequeued out of order).
    pub stale: u64,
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
    /// The first frame, read while opening (to know the device streams).
    first: Option<(FrameInfo, Mat)>,
    delivered: u64,
    last_sequence: Option<u64>,
    skipped: Skipped,
    /// MJPEG's decoder, made at the first JPEG frame.
    jpeg: Option<crate::video::jpeg::JpegDecoder>,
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
        _ if e.kind() == io::ErrorKind::TimedOut => CameraError::Timeout {
            path: path.to_path_buf(),
            waited: FRAME_TIMEOUT,
        },
        _ => CameraError::Io {
            path: path.to_path_buf(),
            what,
            source: e,
        },
    }
}

/// The capture time of a frame: the driver's timestamp when it is on
/// CLOCK_MONOTONIC and not in the future, else the dequeue time.
fn capture_time(meta: &Metadata, dequeued_ns: u64) -> (u64, bool) {
    let monotonic = meta.flags & Flags::TIMESTAMP_MASK == Flags::TIMESTAMP_MONOTONIC;
    let (sec, usec) = (meta.timestamp.sec, meta.timestamp.usec);
    if monotonic && sec >= 0 && (0..1_000_000).contains(&usec) && (sec, usec) != (0, 0) {
        let ns = sec as u64 * 1_000_000_000 + usec as u64 * 1000;
        if ns <= dequeued_ns {
            return (ns, true);
        }
    }
    (dequeued_ns, false)
}

/// What is wrong with a frame, if it cannot be used.
enum Bad {
    Flagged,
    Stale,
    Broken(String),
}

fn offered_names(offered: &[FourCC]) -> String {
    let names: Vec<String> = offered.iter().map(|f| f.to_string()).collect();
    if names.is_empty() {
        "no formats at all".into()
    } else {
        names.join(", ")
    }
}

impl Camera {
    /// Opens the camera, negotiates size, rate and format and starts
    /// streaming: when it returns, the device has delivered a frame.
    pub fn open(req: &CameraRequest) -> Result<Self, CameraError> {
        let path = req.device.clone();
        if !path.exists() {
            return Err(CameraError::NotFound(path));
        }
        let yuyv = FourCC::new(b"YUYV");
        let mjpg = FourCC::new(b"MJPG");
        let want = match req.format.as_str() {
            "auto" => None,
            "yuyv" => Some(yuyv),
            "mjpeg" => Some(mjpg),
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
        // Uncompressed first: no decode cost and no compression artefacts;
        // MJPEG when the camera only reaches the rate that way.
        let fourcc = match want {
            Some(f) if offered.contains(&f) => f,
            Some(f) => {
                return Err(CameraError::NotOffered {
                    path,
                    format: f.to_string(),
                    offered: offered_names(&offered),
                })
            }
            None if offered.contains(&yuyv) => yuyv,
            None if offered.contains(&mjpg) => mjpg,
            None => {
                return Err(CameraError::NoFormat {
                    path,
                    offered: offered_names(&offered),
                })
            }
        };
        let mut fmt = device
            .format()
            .map_err(|e| classify(&path, "get format", e))?;
        fmt.width = req.width;
        fmt.height = req.height;
        fmt.fourcc = fourcc;
        device
            .set_format(&fmt)
            .map_err(|e| classify(&path, "set format", e))?;
        let params = device
            .set_params(&v4l::video::capture::Parameters::with_fps(req.fps.max(1)))
            .map_err(|e| classify(&path, "set frame rate", e))?;
        let fps = if params.interval.numerator > 0 && params.interval.denominator > 0 {
            params.interval.denominator as f64 / params.interval.numerator as f64
        } else {
            req.fps as f64
        };
        // What the driver holds now: some change the size on S_FMT (or on
        // S_PARM), and the frames come in what it holds, not what was asked.
        let fmt = device
            .format()
            .map_err(|e| classify(&path, "get format", e))?;
        if fmt.width == 0 || fmt.height == 0 || fmt.width % 2 != 0 {
            return Err(CameraError::Io {
                path,
                what: "set format",
                source: io::Error::new(
                    io::ErrorKind::InvalidData,
                    format!("the driver granted a {}x{} frame", fmt.width, fmt.height),
                ),
            });
        }
        let pixels = if fmt.fourcc == yuyv {
            // A driver may pad lines (bytesperline > width * 2); 0 means packed.
            let stride = if fmt.stride == 0 {
                fmt.width * 2
            } else {
                fmt.stride
            };
            if stride < fmt.width * 2 {
                return Err(CameraError::Io {
                    path,
                    what: "set format",
                    source: io::Error::new(
                        io::ErrorKind::InvalidData,
                        format!(
                            "{stride} bytes per line cannot hold {} YUYV pixels",
                            fmt.width
                        ),
                    ),
                });
            }
            Pixels::Yuyv { stride }
        } else if fmt.fourcc == mjpg {
            Pixels::Mjpeg
        } else {
            return Err(CameraError::NotOffered {
                path,
                format: fourcc.to_string(),
                offered: format!("{} instead", fmt.fourcc),
            });
        };
        let mut stream = MmapStream::with_buffers(&device, Type::VideoCapture, 4)
            .map_err(|e| classify(&path, "map buffers", e))?;
        stream.set_timeout(FRAME_TIMEOUT);
        let negotiated = Negotiated {
            width: fmt.width,
            height: fmt.height,
            fps,
            fourcc: fmt.fourcc.to_string(),
            stride: match pixels {
                Pixels::Yuyv { stride } => stride,
                Pixels::Mjpeg => 0,
            },
        };
        let mut cam = Self {
            path,
            stream,
            pixels,
            negotiated,
            _device: device,
            first: None,
            delivered: 0,
            last_sequence: None,
            skipped: Skipped::default(),
            jpeg: None,
        };
        // Starts streaming and keeps the first frame for the first read: a
        // busy or mute device fails here, and no frame is lost to the check.
        let mut first = Mat::default();
        let info = cam.grab(&mut first).map_err(|e| match e {
            CameraError::Disconnected { path, .. } => CameraError::NotFound(path),
            CameraError::Io { path, source, .. } => classify(&path, "start streaming", source),
            e => e,
        })?;
        cam.first = Some((info, first));
        tracing::info!(device = %cam.path.display(), width = fmt.width, height = fmt.height, fps, fourcc = %cam.negotiated.fourcc, stride = cam.negotiated.stride, "camera negotiated");
        Ok(cam)
    }

    pub fn negotiated(&self) -> &Negotiated {
        &self.negotiated
    }

    /// Frames skipped so far.
    pub fn skipped(&self) -> Skipped {
        self.skipped
    }

    /// Waits for the next frame and converts it into `bgr`. Returns the
    /// driver's sequence number and the capture time (CLOCK_MONOTONIC, ns).
    pub fn read(&mut self, bgr: &mut Mat) -> Result<(u64, u64), CameraError> {
        let f = self.read_frame(bgr)?;
        Ok((f.sequence, f.capture_ns))
    }

    /// Waits for the next usable frame and converts it into `bgr` (in place
    /// when `bgr` already has the frame's size and type).
    pub fn read_frame(&mut self, bgr: &mut Mat) -> Result<FrameInfo, CameraError> {
        if let Some((info, first)) = self.first.take() {
            first.copy_to(bgr).map_err(|source| CameraError::Convert {
                path: self.path.clone(),
                source,
            })?;
            return Ok(info);
        }
        self.grab(bgr)
    }

    /// Dequeues frames until one is usable and converts it into `bgr`.
    fn grab(&mut self, bgr: &mut Mat) -> Result<FrameInfo, CameraError> {
        let mut bad_in_a_row = 0u32;
        loop {
            let (buf, meta) = match CaptureStream::next(&mut self.stream) {
                Ok(b) => b,
                Err(e) if e.raw_os_error() == Some(libc::ENODEV) => {
                    return Err(CameraError::Disconnected {
                        path: self.path.clone(),
                        frames: self.delivered,
                    })
                }
                Err(e) => return Err(classify(&self.path, "capture", e)),
            };
            let dequeued_ns = crate::engine::clock::monotonic_ns();
            let meta = *meta;
            let (capture_ns, driver_timestamp) = capture_time(&meta, dequeued_ns);
            let sequence = meta.sequence as u64;
            let bad = if meta.flags.contains(Flags::ERROR) {
                Some(Bad::Flagged)
            } else if self.last_sequence.is_some_and(|last| sequence <= last) {
                Some(Bad::Stale)
            } else {
                convert(
                    self.pixels,
                    &self.negotiated,
                    buf,
                    meta.bytesused,
                    bgr,
                    &mut self.jpeg,
                )
                .map_err(|source| CameraError::Convert {
                    path: self.path.clone(),
                    source,
                })?
                .map(Bad::Broken)
            };
            let Some(bad) = bad else {
                self.last_sequence = Some(sequence);
                self.delivered += 1;
                return Ok(FrameInfo {
                    sequence,
                    capture_ns,
                    dequeued_ns,
                    work_ns: crate::engine::clock::monotonic_ns().saturating_sub(dequeued_ns),
                    driver_timestamp,
                });
            };
            let reason = match bad {
                Bad::Flagged => {
                    self.skipped.flagged += 1;
                    format!("frame {sequence} marked broken by the driver")
                }
                Bad::Stale => {
                    self.skipped.stale += 1;
                    format!("frame {sequence} came after a later one")
                }
                Bad::Broken(why) => {
                    self.skipped.broken += 1;
                    format!("frame {sequence}: {why}")
                }
            };
            tracing::debug!(device = %self.path.display(), %reason, "camera frame skipped");
            bad_in_a_row += 1;
            if bad_in_a_row >= MAX_BAD_IN_A_ROW {
                return Err(CameraError::BadFrames {
                    path: self.path.clone(),
                    count: bad_in_a_row,
                    reason,
                });
            }
        }
    }
}

/// Converts one frame's `used` bytes of `buf` into `bgr`; `Ok(Some(why))`
/// for a frame that cannot be used.
fn convert(
    pixels: Pixels,
    neg: &Negotiated,
    buf: &[u8],
    used: u32,
    bgr: &mut Mat,
    jpeg: &mut Option<crate::video::jpeg::JpegDecoder>,
) -> Result<Option<String>, opencv::Error> {
    let used = (used as usize).min(buf.len());
    let (w, h) = (neg.width as i32, neg.height as i32);
    match pixels {
        Pixels::Yuyv { stride } => {
            // The last line needs only its pixels, not its padding.
            let need = stride as usize * (h as usize - 1) + w as usize * 2;
            if used < need {
                return Ok(Some(format!("short frame: {used} of {need} bytes")));
            }
            // SAFETY: `buf` holds at least `stride * (h - 1) + 2 * w` bytes
            // (checked above), which is what an `h` x `w` CV_8UC2 matrix with
            // `stride` bytes per row reads; OpenCV only reads through `yuyv`
            // (`cvt_color` takes it as input), and `yuyv` is dropped at the end
            // of this arm, while `buf` is still borrowed.
            let yuyv = unsafe {
                Mat::new_rows_cols_with_data_unsafe(
                    h,
                    w,
                    opencv::core::CV_8UC2,
                    buf.as_ptr() as *mut _,
                    stride as usize,
                )
            }?;
            imgproc::cvt_color(&yuyv, bgr, imgproc::COLOR_YUV2BGR_YUYV, 0)?;
        }
        Pixels::Mjpeg => {
            let Some(size) = jpeg_size(&buf[..used]) else {
                return Ok(Some(format!("not a JPEG frame ({used} bytes)")));
            };
            // Checked before decoding: a frame of another size would make the
            // decoder reallocate `bgr` away from the caller's buffer.
            if size != (w, h) {
                return Ok(Some(format!(
                    "MJPEG frame of {}x{}, not the negotiated {w}x{h}",
                    size.0, size.1
                )));
            }
            let decoder = match jpeg {
                Some(d) => d,
                None => match crate::video::jpeg::JpegDecoder::new() {
                    Ok(d) => jpeg.insert(d),
                    Err(e) => return Ok(Some(e.to_string())),
                },
            };
            match decoder.decode(&buf[..used], bgr) {
                // Interlaced MJPEG decodes to another height than its header says.
                Ok(true) if (bgr.cols(), bgr.rows()) != (w, h) => {
                    return Ok(Some(format!(
                        "MJPEG frame decoded to {}x{}, not the negotiated {w}x{h}",
                        bgr.cols(),
                        bgr.rows()
                    )));
                }
                Ok(true) => {}
                Ok(false) => return Ok(Some("undecodable MJPEG frame".into())),
                Err(e) => return Ok(Some(e.to_string())),
            }
        }
    }
    Ok(None)
}

/// Width and height of a baseline or progressive JPEG, from its frame header
/// (the SOFn segment), without decoding it.
fn jpeg_size(jpeg: &[u8]) -> Option<(i32, i32)> {
    if jpeg.len() < 4 || jpeg[..2] != [0xff, 0xd8] {
        return None;
    }
    let mut i = 2;
    while i + 4 <= jpeg.len() {
        if jpeg[i] != 0xff {
            return None;
        }
        let marker = jpeg[i + 1];
        if marker == 0xff {
            i += 1; // fill byte
            continue;
        }
        let len = u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]) as usize;
        let sof = matches!(marker, 0xc0..=0xcf) && !matches!(marker, 0xc4 | 0xc8 | 0xcc);
        if sof {
            let seg = jpeg.get(i + 4..i + 2 + len)?;
            if seg.len() < 5 {
                return None;
            }
            let h = u16::from_be_bytes([seg[1], seg[2]]) as i32;
            let w = u16::from_be_bytes([seg[3], seg[4]]) as i32;
            return Some((w, h));
        }
        if marker == 0xda || len < 2 {
            return None; // scan data before any frame header
        }
        i += 2 + len;
    }
    None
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
    fn jpeg_size_reads_the_frame_header() {
        let img = Mat::new_rows_cols_with_default(
            48,
            64,
            opencv::core::CV_8UC3,
            opencv::core::Scalar::all(90.0),
        )
        .unwrap();
        let mut bytes = Vec::new();
        crate::video::jpeg::JpegEncoder::new(90)
            .encode(&img, &mut bytes)
            .unwrap();
        assert_eq!(jpeg_size(&bytes), Some((64, 48)));
        bytes.push(0xa5); // trailing garbage changes nothing
        assert_eq!(jpeg_size(&bytes), Some((64, 48)));
        assert_eq!(jpeg_size(&bytes[..20]), None);
        assert_eq!(jpeg_size(b"YUYVYUYV"), None);
        assert_eq!(jpeg_size(&[]), None);
    }

    fn meta(flags: Flags, sec: i64, usec: i64) -> Metadata {
        Metadata {
            flags,
            timestamp: v4l::timestamp::Timestamp::new(sec as _, usec as _),
            ..Metadata::default()
        }
    }

    #[test]
    fn capture_time_is_the_drivers_monotonic_timestamp() {
        let now = 10_000_000_000;
        let m = meta(Flags::TIMESTAMP_MONOTONIC, 9, 500_000);
        assert_eq!(capture_time(&m, now), (9_500_000_000, true));
        // Unknown clock, a timestamp from the future, none at all: dequeue time.
        let m = meta(Flags::TIMESTAMP_UNKNOWN, 9, 500_000);
        assert_eq!(capture_time(&m, now), (now, false));
        let m = meta(Flags::TIMESTAMP_MONOTONIC, 11, 0);
        assert_eq!(capture_time(&m, now), (now, false));
        let m = meta(Flags::TIMESTAMP_MONOTONIC, 0, 0);
        assert_eq!(capture_time(&m, now), (now, false));
        let m = meta(Flags::TIMESTAMP_COPY | Flags::ERROR, 9, 0);
        assert_eq!(capture_time(&m, now), (now, false));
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
