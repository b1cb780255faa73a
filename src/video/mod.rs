//! Video files and JPEG, through FFmpeg's own libraries (libavformat,
//! libavcodec, libswscale), with frames as OpenCV `Mat`s in BGR order.
//!
//! mimic used OpenCV's `videoio` and `imgcodecs` for this. Those two modules
//! bring GDAL, GStreamer and about 220 other shared libraries into every
//! process, and loading them was most of a command's start (0.12 s of a
//! `mimic --version`, and again in every `mimic node` child of processes
//! mode). FFmpeg's libraries are what OpenCV decoded and encoded with
//! anyway; called directly they load in a few milliseconds, and they let
//! mimic set what OpenCV 4.6 could not: the x264 preset, the decoder's
//! threads, the seek.
//!
//! - [`Decoder`]: a video file frame by frame, with the container's frame
//!   rate, frame count, rotation flag and each frame's presentation time.
//!   Frames are converted as OpenCV's FFmpeg back end converted them
//!   (bicubic swscale to BGR over the coded size, the stream's colour
//!   space), so every figure measured before the change still holds.
//! - [`Encoder`]: BGR frames to a video file (H.264 through libx264, or
//!   MPEG-4 part 2).
//! - [`jpeg`]: MJPEG camera frames in, the live view's JPEGs out.

mod decode;
mod encode;
pub mod jpeg;

pub use decode::{Decoder, Probe};
pub use encode::{Codec, Encoder};

use std::path::{Path, PathBuf};
use std::ptr;
use std::sync::Once;

use ff::ffi;
use ffmpeg_next as ff;

/// Why a video (or a JPEG) could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    #[error("{path}: {reason}")]
    Open { path: PathBuf, reason: String },
    #[error("{path}: decoding failed: {reason}")]
    Decode { path: PathBuf, reason: String },
    #[error("{path}: encoding failed: {reason}")]
    Encode { path: PathBuf, reason: String },
    #[error("{0}")]
    Image(String),
}

impl VideoError {
    /// What went wrong, without the file's name (for callers that name it).
    pub fn reason(&self) -> &str {
        match self {
            VideoError::Open { reason, .. }
            | VideoError::Decode { reason, .. }
            | VideoError::Encode { reason, .. }
            | VideoError::Image(reason) => reason,
        }
    }
}

/// FFmpeg's registration and log level, once per process. FFmpeg logs on
/// stderr by itself ("moov atom not found" and the like); mimic's errors
/// say what went wrong, so it stays quiet unless `MIMIC_FFMPEG_LOG` names a
/// level (`error`, `warning`, `info`, `debug`).
pub(crate) fn init() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let _ = ff::init();
        let level = match std::env::var("MIMIC_FFMPEG_LOG").as_deref() {
            Ok("error") => ff::util::log::Level::Error,
            Ok("warning") => ff::util::log::Level::Warning,
            Ok("info") => ff::util::log::Level::Info,
            Ok("debug") => ff::util::log::Level::Debug,
            _ => ff::util::log::Level::Quiet,
        };
        ff::util::log::set_level(level);
    });
}

/// FFmpeg's text for an error code.
pub(crate) fn av_error(code: i32) -> String {
    ff::Error::from(code).to_string()
}

/// A path as FFmpeg's `file:` protocol URL, so that a name with a colon
/// (`a:b/clip.mp4`) is not read as another protocol.
pub(crate) fn file_url(path: &Path) -> std::ffi::CString {
    use std::os::unix::ffi::OsStrExt;
    let mut bytes = b"file:".to_vec();
    bytes.extend_from_slice(path.as_os_str().as_bytes());
    // A path cannot hold a NUL byte on Unix; an empty URL fails to open.
    std::ffi::CString::new(bytes).unwrap_or_default()
}

/// Decoder and encoder threads as OpenCV set them: one per CPU, at most 16.
pub(crate) fn codec_threads() -> i32 {
    std::thread::available_parallelism()
        .map(|n| n.get().min(16) as i32)
        .unwrap_or(1)
}

/// A swscale context that converts frames of one size and format to
/// another, made once and kept while the input stays the same.
pub(crate) struct Scaler {
    ctx: *mut ffi::SwsContext,
    key: (i32, i32, i32, i32, i32, i32),
}

// The context is only used by the thread that owns the decoder or encoder.
unsafe impl Send for Scaler {}

impl Scaler {
    pub(crate) fn new() -> Self {
        Self {
            ctx: std::ptr::null_mut(),
            key: (0, 0, -1, 0, 0, -1),
        }
    }

    /// The context for `src` → `dst` (sizes and `AVPixelFormat`s), bicubic
    /// as OpenCV asked for, made anew only when one of them changes.
    pub(crate) fn get(
        &mut self,
        (sw, sh, sf): (i32, i32, i32),
        (dw, dh, df): (i32, i32, i32),
    ) -> Result<*mut ffi::SwsContext, String> {
        let key = (sw, sh, sf, dw, dh, df);
        let known = 0..ffi::AVPixelFormat::AV_PIX_FMT_NB as i32;
        if !known.contains(&sf) || !known.contains(&df) {
            return Err(format!(
                "pixel format {sf} or {df} is unknown to this FFmpeg"
            ));
        }
        if self.ctx.is_null() || key != self.key {
            // SAFETY: both formats are values of the enum (checked above);
            // sws_getCachedContext frees or reuses the old context and
            // returns a new one (or null, then nothing is kept).
            self.ctx = unsafe {
                ffi::sws_getCachedContext(
                    self.ctx,
                    sw,
                    sh,
                    std::mem::transmute::<i32, ffi::AVPixelFormat>(sf),
                    dw,
                    dh,
                    std::mem::transmute::<i32, ffi::AVPixelFormat>(df),
                    ffi::SWS_BICUBIC,
                    std::ptr::null_mut(),
                    std::ptr::null_mut(),
                    std::ptr::null(),
                )
            };
            if self.ctx.is_null() {
                return Err(format!(
                    "no pixel conversion from format {sf} at {sw}x{sh} to format {df} at {dw}x{dh}"
                ));
            }
            self.key = key;
        }
        Ok(self.ctx)
    }
}

impl Drop for Scaler {
    fn drop(&mut self) {
        if !self.ctx.is_null() {
            // SAFETY: the context was made by swscale and is freed once.
            unsafe { ffi::sws_freeContext(self.ctx) };
        }
    }
}

/// Converts `rows` rows of the decoded frame `f` with `sws` (made for
/// frames `sws_w` pixels wide, to BGR24) into `out`, an allocated
/// continuous `CV_8UC3` Mat of at least `rows` rows. swscale's vector code
/// works in blocks of 8 pixels: it writes past a row's end when the row is
/// not a whole number of them, and where the stride cannot hold the block
/// it leaves the row's last pixels unwritten. So the conversion goes
/// straight into the Mat only when its rows are `sws_w` pixels and a
/// multiple of 32 of them, else through `staging` (rows of whole 8-pixel
/// blocks padded to 64 bytes, 4 KiB to spare at the end), copied from there.
/// Fewer rows written than given is an error (swscale holds the last rows
/// back for a next slice when its converter is made for more rows than it
/// gets, as a padded 10-bit HEVC frame showed).
///
/// # Safety
/// `f` is a frame of the format and size `sws` was made for.
pub(crate) unsafe fn scale_to_bgr(
    sws: *mut ffi::SwsContext,
    f: *const ffi::AVFrame,
    rows: i32,
    sws_w: i32,
    out: &mut opencv::core::Mat,
    staging: &mut Vec<u8>,
) -> Result<(), String> {
    use opencv::prelude::*;
    let (w, h) = (out.cols(), out.rows());
    let rows = rows.min(h).max(0);
    let row = (w * 3) as usize;
    let direct = sws_w == w && w % 32 == 0;
    let stride = if direct {
        row
    } else {
        let blocks = (sws_w.max(w) as usize).div_ceil(8) * 8;
        (blocks * 3 + 63) & !63
    };
    if !direct {
        staging.resize(stride * rows as usize + 4096, 0);
    }
    let dst = if direct {
        out.data_mut()
    } else {
        staging.as_mut_ptr()
    };
    let planes = [dst, ptr::null_mut(), ptr::null_mut(), ptr::null_mut()];
    let strides = [stride as i32, 0, 0, 0];
    let r = ffi::sws_scale(
        sws,
        (*f).data.as_ptr() as *const *const u8,
        (*f).linesize.as_ptr(),
        0,
        rows,
        planes.as_ptr(),
        strides.as_ptr(),
    );
    if r < 0 {
        return Err(av_error(r));
    }
    if r < rows {
        return Err(format!("only {r} of the picture's {rows} rows converted"));
    }
    if !direct {
        let bytes = out.data_bytes_mut().map_err(|e| e.message)?;
        for (y, dst) in bytes.chunks_exact_mut(row).take(rows as usize).enumerate() {
            dst.copy_from_slice(&staging[y * stride..y * stride + row]);
        }
    }
    Ok(())
}

/// Converts the top-left `w`×`h` of the BGR Mat `bgr` with `sws` (made for
/// BGR24 at `w`×`h` to the frame's format) into the planes of `f`, made
/// writable first (an encoder may still hold the last picture's buffers).
/// The rows go through `staging`: aligned to 32 bytes, each followed by a
/// copy of its last pixel (swscale reads one past an odd width for the last
/// chroma sample; a zero there darkened the right edge), 4 KiB to spare at
/// the end (its vector code reads past what it is given).
///
/// # Safety
/// `f` has buffers of the size and format `sws` writes; `bgr` is a
/// `CV_8UC3` Mat of at least `w`×`h`.
pub(crate) unsafe fn bgr_to_frame(
    sws: *mut ffi::SwsContext,
    bgr: &opencv::core::Mat,
    (w, h): (i32, i32),
    staging: &mut Vec<u8>,
    f: *mut ffi::AVFrame,
) -> Result<(), String> {
    use opencv::prelude::*;
    let row = (w * 3) as usize;
    let step = (row + 3 + 31) & !31;
    staging.resize(step * h as usize + 4096, 0);
    let src_step = bgr.mat_step().first().copied().unwrap_or(row);
    let base = bgr.data();
    for y in 0..h as usize {
        let dst = staging.as_mut_ptr().add(y * step);
        ptr::copy_nonoverlapping(base.add(y * src_step), dst, row);
        ptr::copy_nonoverlapping(dst.add(row - 3), dst.add(row), 3);
    }
    let r = ffi::av_frame_make_writable(f);
    if r < 0 {
        return Err(av_error(r));
    }
    let src = [staging.as_ptr(), ptr::null(), ptr::null(), ptr::null()];
    let stride = [step as i32, 0, 0, 0];
    let r = ffi::sws_scale(
        sws,
        src.as_ptr(),
        stride.as_ptr(),
        0,
        h,
        (*f).data.as_ptr(),
        (*f).linesize.as_ptr(),
    );
    if r < 0 {
        return Err(av_error(r));
    }
    Ok(())
}

/// An `AVFrame` owned here.
pub(crate) struct Frame(*mut ffi::AVFrame);

unsafe impl Send for Frame {}

impl Frame {
    pub(crate) fn new() -> Self {
        // SAFETY: av_frame_alloc returns a blank frame (or null on OOM,
        // which every use checks through `ptr`).
        Self(unsafe { ffi::av_frame_alloc() })
    }

    /// A frame with buffers for one `w`×`h` picture in `format`, as the
    /// encoders take them.
    pub(crate) fn picture(format: ffi::AVPixelFormat, w: i32, h: i32) -> Result<Self, String> {
        let frame = Self::new();
        let f = frame.ptr();
        if f.is_null() {
            return Err("out of memory".into());
        }
        // SAFETY: a blank frame of ours, given its size, format and buffers.
        unsafe {
            (*f).format = format as i32;
            (*f).width = w;
            (*f).height = h;
            let r = ffi::av_frame_get_buffer(f, 32);
            if r < 0 {
                return Err(av_error(r));
            }
        }
        Ok(frame)
    }

    pub(crate) fn ptr(&self) -> *mut ffi::AVFrame {
        self.0
    }
}

impl Drop for Frame {
    fn drop(&mut self) {
        // SAFETY: frees the frame and its buffers once.
        unsafe { ffi::av_frame_free(&mut self.0) };
    }
}

/// An `AVPacket` owned here.
pub(crate) struct Packet(*mut ffi::AVPacket);

unsafe impl Send for Packet {}

impl Packet {
    pub(crate) fn new() -> Self {
        // SAFETY: as for frames.
        Self(unsafe { ffi::av_packet_alloc() })
    }

    pub(crate) fn ptr(&self) -> *mut ffi::AVPacket {
        self.0
    }
}

impl Drop for Packet {
    fn drop(&mut self) {
        // SAFETY: frees the packet and its data once.
        unsafe { ffi::av_packet_free(&mut self.0) };
    }
}

/// An opened `AVCodecContext` owned here.
pub(crate) struct CodecContext(*mut ffi::AVCodecContext);

unsafe impl Send for CodecContext {}

impl CodecContext {
    pub(crate) fn alloc(codec: *const ffi::AVCodec) -> Result<Self, String> {
        // SAFETY: a context for `codec` (non-null, checked by callers).
        let c = unsafe { ffi::avcodec_alloc_context3(codec) };
        if c.is_null() {
            Err("out of memory".into())
        } else {
            Ok(Self(c))
        }
    }

    pub(crate) fn ptr(&self) -> *mut ffi::AVCodecContext {
        self.0
    }
}

impl Drop for CodecContext {
    fn drop(&mut self) {
        // SAFETY: closes and frees the context once.
        unsafe { ffi::avcodec_free_context(&mut self.0) };
    }
}

/// `AVERROR(EAGAIN)`.
pub(crate) const EAGAIN: i32 = -(libc::EAGAIN);
/// `AVERROR_EOF`.
pub(crate) const EOF: i32 = ffi::AVERROR_EOF;
