//! BGR frames to a video file.
//!
//! Two codecs: H.264 through libx264 at a chosen preset and constant rate
//! factor (what the overlay video is written with; browsers play it), and
//! MPEG-4 part 2, FFmpeg's own encoder, which every FFmpeg build has. The
//! MPEG-4 settings are the ones OpenCV 4.6's writer used for the `mp4v`
//! fourcc that mimic wrote its recordings and synthetic clips with before
//! (two bits per pixel per frame, a keyframe every 12 frames, quantiser at
//! least 3, one thread), and the built-in demo's clip comes out
//! byte-identical. The container is the one the file's extension names
//! (`.mp4`, `.mkv`, `.avi`, …).
//!
//! Every FFmpeg call's result is checked, the trailer's too, so a full disk
//! is an error with FFmpeg's reason, not a file without its index.

use std::path::{Path, PathBuf};
use std::ptr;

use ffmpeg_next::ffi;
use opencv::core::{Mat, CV_8UC3};
use opencv::prelude::*;

use super::{av_error, file_url, CodecContext, Frame, Packet, Scaler, VideoError, EAGAIN, EOF};

/// How frames are compressed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Codec {
    /// libx264 at `preset` (`ultrafast` … `veryslow`) and constant rate
    /// factor `crf` (0 lossless … 51; 23 is x264's default).
    H264 { preset: &'static str, crf: u8 },
    /// FFmpeg's MPEG-4 part 2 encoder, OpenCV's `mp4v` settings.
    Mpeg4,
}

impl Codec {
    /// Whether this FFmpeg build has the encoder.
    pub fn available(self) -> bool {
        super::init();
        !self.find().is_null()
    }

    fn find(self) -> *const ffi::AVCodec {
        // SAFETY: look-ups in FFmpeg's static codec tables.
        unsafe {
            match self {
                Codec::H264 { .. } => ffi::avcodec_find_encoder_by_name(c"libx264".as_ptr()),
                Codec::Mpeg4 => ffi::avcodec_find_encoder(ffi::AVCodecID::AV_CODEC_ID_MPEG4),
            }
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Codec::H264 { .. } => "H.264 (libx264)",
            Codec::Mpeg4 => "MPEG-4 part 2",
        }
    }
}

struct Output(*mut ffi::AVFormatContext);

unsafe impl Send for Output {}

impl Drop for Output {
    fn drop(&mut self) {
        // SAFETY: closes the file (if open) and frees the muxer once.
        unsafe {
            if !self.0.is_null() {
                if !(*self.0).pb.is_null() {
                    ffi::avio_closep(&mut (*self.0).pb);
                }
                ffi::avformat_free_context(self.0);
                self.0 = ptr::null_mut();
            }
        }
    }
}

/// A video file being written.
pub struct Encoder {
    out: Output,
    codec: CodecContext,
    stream: *mut ffi::AVStream,
    frame: Frame,
    packet: Packet,
    scaler: Scaler,
    /// The input's rows on their way to the frame ([`super::bgr_to_frame`]).
    staging: Vec<u8>,
    width: i32,
    height: i32,
    written: u64,
    path: PathBuf,
}

unsafe impl Send for Encoder {}

/// OpenCV's rational for a frame rate: whole, else tenths, hundredths, …
fn rate_rational(fps: f64) -> ffi::AVRational {
    let mut base = 1i64;
    let mut rate = (fps + 0.5) as i64;
    while ((rate as f64 / base as f64) - fps).abs() > 0.001 && base < 1_000_000 {
        base *= 10;
        rate = (fps * base as f64 + 0.5) as i64;
    }
    ffi::AVRational {
        num: base as i32,
        den: rate.max(1) as i32,
    }
}

impl Encoder {
    /// Creates `path` for `width`×`height` BGR frames at `fps` (an odd
    /// width or height loses its last column or row: the codecs need even
    /// sizes).
    pub fn create(
        path: &Path,
        width: i32,
        height: i32,
        fps: f64,
        codec: Codec,
    ) -> Result<Self, VideoError> {
        super::init();
        let err = |reason: String| VideoError::Open {
            path: path.to_path_buf(),
            reason,
        };
        if width < 2 || height < 2 || !(fps.is_finite() && fps > 0.0) {
            return Err(err(format!(
                "cannot write a video of {width}x{height} at {fps} fps (at least 2x2, a positive rate)"
            )));
        }
        let (width, height) = (width & !1, height & !1);
        let encoder = codec.find();
        if encoder.is_null() {
            return Err(err(format!("this FFmpeg has no {} encoder", codec.name())));
        }
        let url = file_url(path);
        let mut oc: *mut ffi::AVFormatContext = ptr::null_mut();
        // SAFETY: the muxer is chosen by the file name's extension; `Output`
        // owns what is allocated.
        let r = unsafe {
            ffi::avformat_alloc_output_context2(&mut oc, ptr::null(), ptr::null(), url.as_ptr())
        };
        if r < 0 || oc.is_null() {
            return Err(err(format!(
                "no container for this file name ({})",
                av_error(r)
            )));
        }
        let out = Output(oc);
        let stream = unsafe { ffi::avformat_new_stream(oc, ptr::null()) };
        if stream.is_null() {
            return Err(err("out of memory".into()));
        }
        let ctx = CodecContext::alloc(encoder).map_err(err)?;
        let c = ctx.ptr();
        let tb = rate_rational(fps);
        let mut opts: *mut ffi::AVDictionary = ptr::null_mut();
        // SAFETY: the fields of a fresh encoder context, set before it opens.
        unsafe {
            (*c).codec_type = ffi::AVMediaType::AVMEDIA_TYPE_VIDEO;
            (*c).width = width;
            (*c).height = height;
            (*c).time_base = tb;
            (*c).pix_fmt = ffi::AVPixelFormat::AV_PIX_FMT_YUV420P;
            match codec {
                Codec::H264 { preset, crf } => {
                    (*c).framerate = ffi::AVRational {
                        num: tb.den,
                        den: tb.num,
                    };
                    // x264 picks its own (1.5 per core, as ffmpeg's command line leaves it):
                    // on two cores a render took 6.25 s against 7.03 s with 2.
                    (*c).thread_count = 0;
                    let preset = std::ffi::CString::new(preset).unwrap_or_default();
                    let crf = std::ffi::CString::new(crf.to_string()).unwrap_or_default();
                    ffi::av_dict_set(&mut opts, c"preset".as_ptr(), preset.as_ptr(), 0);
                    ffi::av_dict_set(&mut opts, c"crf".as_ptr(), crf.as_ptr(), 0);
                }
                Codec::Mpeg4 => {
                    // OpenCV's: twice a bit per pixel per frame (it added
                    // half of it twice), the same tolerance, one thread
                    // (its writer set none), the `mp4v` tag.
                    let bits = (2.0 * fps * width as f64 * height as f64).min(i32::MAX as f64);
                    (*c).bit_rate = bits as i64;
                    (*c).bit_rate_tolerance = bits as i32;
                    (*c).qmin = 3;
                    (*c).gop_size = 12;
                    (*c).codec_tag = u32::from_le_bytes(*b"mp4v");
                    (*oc).max_delay = (0.7 * ffi::AV_TIME_BASE as f64) as i32;
                }
            }
            if (*(*oc).oformat).flags & ffi::AVFMT_GLOBALHEADER != 0 {
                (*c).flags |= ffi::AV_CODEC_FLAG_GLOBAL_HEADER as i32;
            }
            let r = ffi::avcodec_open2(c, encoder, &mut opts);
            ffi::av_dict_free(&mut opts);
            if r < 0 {
                return Err(err(format!(
                    "cannot open the {} encoder ({})",
                    codec.name(),
                    av_error(r)
                )));
            }
            let r = ffi::avcodec_parameters_from_context((*stream).codecpar, c);
            if r < 0 {
                return Err(err(av_error(r)));
            }
            (*stream).time_base = tb;
            (*stream).avg_frame_rate = ffi::AVRational {
                num: tb.den,
                den: tb.num,
            };
            let r = ffi::avio_open(&mut (*oc).pb, url.as_ptr(), ffi::AVIO_FLAG_WRITE);
            if r < 0 {
                return Err(err(av_error(r)));
            }
            let mut mux: *mut ffi::AVDictionary = ptr::null_mut();
            if matches!(codec, Codec::H264 { .. }) {
                // Where the container has it, the index goes first, so a
                // browser plays the file before it has all of it.
                ffi::av_dict_set(&mut mux, c"movflags".as_ptr(), c"+faststart".as_ptr(), 0);
            }
            let r = ffi::avformat_write_header(oc, &mut mux);
            ffi::av_dict_free(&mut mux);
            if r < 0 {
                return Err(err(format!("cannot write the header ({})", av_error(r))));
            }
        }
        let frame =
            Frame::picture(ffi::AVPixelFormat::AV_PIX_FMT_YUV420P, width, height).map_err(err)?;
        Ok(Self {
            out,
            codec: ctx,
            stream,
            frame,
            packet: Packet::new(),
            scaler: Scaler::new(),
            staging: Vec::new(),
            width,
            height,
            written: 0,
            path: path.to_path_buf(),
        })
    }

    fn fail(&self, reason: String) -> VideoError {
        VideoError::Encode {
            path: self.path.clone(),
            reason,
        }
    }

    /// Frames written so far.
    pub fn written(&self) -> u64 {
        self.written
    }

    /// Encodes one BGR frame (`CV_8UC3`, at least the encoder's size).
    pub fn write(&mut self, bgr: &Mat) -> Result<(), VideoError> {
        if bgr.typ() != CV_8UC3 || bgr.cols() < self.width || bgr.rows() < self.height {
            return Err(self.fail(format!(
                "a frame of {}x{} (type {}) given to a {}x{} BGR video",
                bgr.cols(),
                bgr.rows(),
                bgr.typ(),
                self.width,
                self.height
            )));
        }
        let (w, h) = (self.width, self.height);
        let bgr24 = ffi::AVPixelFormat::AV_PIX_FMT_BGR24 as i32;
        let yuv = ffi::AVPixelFormat::AV_PIX_FMT_YUV420P as i32;
        let sws = self
            .scaler
            .get((w, h, bgr24), (w, h, yuv))
            .map_err(|e| self.fail(e))?;
        let f = self.frame.ptr();
        // SAFETY: the frame holds the encoder's size in YUV 4:2:0, which
        // `sws` writes; the Mat was checked to be BGR and large enough.
        unsafe {
            super::bgr_to_frame(sws, bgr, (w, h), &mut self.staging, f)
                .map_err(|e| self.fail(e))?;
            (*f).pts = self.written as i64;
        }
        self.send(f)?;
        self.written += 1;
        Ok(())
    }

    /// Sends a frame (null: the end) and writes every packet that comes out.
    fn send(&mut self, f: *mut ffi::AVFrame) -> Result<(), VideoError> {
        let c = self.codec.ptr();
        let p = self.packet.ptr();
        // SAFETY: an open encoder, our packet, the open muxer.
        unsafe {
            let r = ffi::avcodec_send_frame(c, f);
            if r < 0 {
                return Err(self.fail(av_error(r)));
            }
            loop {
                let r = ffi::avcodec_receive_packet(c, p);
                if r == EAGAIN || r == EOF {
                    return Ok(());
                }
                if r < 0 {
                    return Err(self.fail(av_error(r)));
                }
                (*p).stream_index = (*self.stream).index;
                ffi::av_packet_rescale_ts(p, (*c).time_base, (*self.stream).time_base);
                let r = ffi::av_interleaved_write_frame(self.out.0, p);
                if r < 0 {
                    return Err(self.fail(av_error(r)));
                }
            }
        }
    }

    /// Flushes the encoder, writes the trailer and closes the file.
    pub fn finish(mut self) -> Result<u64, VideoError> {
        self.send(ptr::null_mut())?;
        let oc = self.out.0;
        // SAFETY: the open muxer; its file is closed once, here.
        unsafe {
            let r = ffi::av_write_trailer(oc);
            if r < 0 {
                return Err(self.fail(format!("cannot finish the file ({})", av_error(r))));
            }
            let pb = (*oc).pb;
            let r = if pb.is_null() { 0 } else { (*pb).error };
            if r < 0 {
                return Err(self.fail(av_error(r)));
            }
            let r = ffi::avio_closep(&mut (*oc).pb);
            if r < 0 {
                return Err(self.fail(format!("cannot close the file ({})", av_error(r))));
            }
        }
        Ok(self.written)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_rates_become_opencv_rationals() {
        let r = rate_rational(30.0);
        assert_eq!((r.num, r.den), (1, 30));
        let r = rate_rational(29.97);
        assert_eq!((r.num, r.den), (100, 2997));
        let r = rate_rational(12.5);
        assert_eq!((r.num, r.den), (10, 125));
    }
}
