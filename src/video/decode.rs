//! A video file decoded frame by frame into BGR `Mat`s.
//!
//! The choices follow OpenCV's FFmpeg back end, which mimic used before
//! (its figures were measured on frames decoded that way): the first video
//! stream (not a cover picture); one decoder thread per CPU (at most 16); a frame's time is its
//! `pts` (its `pkt_dts` where that is missing or 0) less the stream's start;
//! the frame rate is the stream's average rate, else FFmpeg's guess, else
//! its time base; the frame count is the container's, else duration × rate;
//! the rotation is the display matrix's angle, 0–359. Pixels go to BGR
//! through swscale, bicubic, over the coded width and the frame's rows
//! (OpenCV's coded height lost rows of padded 10-bit frames), with swscale's default
//! (BT.601) matrix whatever the stream names: OpenCV 4.6 did not pass the
//! colour space on, and with it the phone clips' pixels would change. On
//! the five dev clips every frame is byte-identical to OpenCV 4.6's.
//! A packet the decoder refuses is skipped, as players do, up to 64 in a
//! row; OpenCV ended the clip at the first.

use std::path::{Path, PathBuf};
use std::ptr;

use ffmpeg_next::ffi;
use opencv::core::{Mat, CV_8UC3};
use opencv::prelude::*;

use super::{av_error, file_url, CodecContext, Frame, Packet, Scaler, VideoError, EAGAIN, EOF};

/// What a file's container says about its first video stream.
#[derive(Clone, Debug, PartialEq)]
pub struct Probe {
    pub width: i32,
    pub height: i32,
    /// Frames per second (see the module's notes).
    pub fps: f64,
    /// The container's frame count; 0 when it gives none.
    pub frame_count: u64,
    /// Degrees counter-clockwise the stored frame is to be turned to show
    /// upright (the display matrix's angle), 0–359; OpenCV 4.6's
    /// `CAP_PROP_ORIENTATION_META` gave the same number.
    pub rotation_deg: i32,
}

struct Input(*mut ffi::AVFormatContext);

unsafe impl Send for Input {}

impl Drop for Input {
    fn drop(&mut self) {
        // SAFETY: closes the demuxer once (null is allowed).
        unsafe { ffi::avformat_close_input(&mut self.0) };
    }
}

/// A video file read frame by frame.
pub struct Decoder {
    input: Input,
    codec: CodecContext,
    stream: i32,
    time_base: f64,
    start: i64,
    probe: Probe,
    packet: Packet,
    frame: Frame,
    /// BGR rows on their way to the Mat (see [`super::scale_to_bgr`]).
    coded: Vec<u8>,
    scaler: Scaler,
    /// The last frame's presentation time, stream ticks from the start.
    pts: Option<i64>,
    eof_sent: bool,
    path: PathBuf,
}

const MAX_REFUSED_PACKETS: usize = 64;
const EPS_ZERO: f64 = 0.000025;

fn q2d(r: ffi::AVRational) -> f64 {
    if r.num == 0 || r.den == 0 {
        0.0
    } else {
        r.num as f64 / r.den as f64
    }
}

impl Decoder {
    /// Opens `path` and its first video stream's decoder.
    pub fn open(path: &Path) -> Result<Self, VideoError> {
        super::init();
        let err = |reason: String| VideoError::Open {
            path: path.to_path_buf(),
            reason,
        };
        let url = file_url(path);
        let mut ic: *mut ffi::AVFormatContext = ptr::null_mut();
        // SAFETY: FFmpeg allocates `ic` on success and leaves it null on
        // failure; `Input` owns it from here on.
        let r = unsafe {
            ffi::avformat_open_input(&mut ic, url.as_ptr(), ptr::null(), ptr::null_mut())
        };
        if r < 0 {
            return Err(err(av_error(r)));
        }
        let input = Input(ic);
        // SAFETY: `ic` is an open demuxer.
        let r = unsafe { ffi::avformat_find_stream_info(ic, ptr::null_mut()) };
        if r < 0 {
            return Err(err(format!("cannot read its streams ({})", av_error(r))));
        }
        // SAFETY: `streams` holds `nb_streams` valid pointers.
        let streams =
            unsafe { std::slice::from_raw_parts((*ic).streams, (*ic).nb_streams as usize) };
        let Some((index, st)) = streams.iter().enumerate().find(|(_, s)| unsafe {
            (*(***s).codecpar).codec_type == ffi::AVMediaType::AVMEDIA_TYPE_VIDEO
                && (***s).disposition & ffi::AV_DISPOSITION_ATTACHED_PIC == 0
        }) else {
            return Err(err("it has no video stream".into()));
        };
        let st = *st;
        // SAFETY: `st` is a stream of the open demuxer, `par` its parameters.
        let (par, time_base, start) = unsafe {
            let start = (*st).start_time;
            (
                (*st).codecpar,
                (*st).time_base,
                if start == ffi::AV_NOPTS_VALUE {
                    0
                } else {
                    start
                },
            )
        };
        let codec = unsafe { ffi::avcodec_find_decoder((*par).codec_id) };
        if codec.is_null() {
            return Err(err("no decoder for its video codec".into()));
        }
        let ctx = CodecContext::alloc(codec).map_err(err)?;
        // SAFETY: a fresh context filled from the stream's parameters, then
        // opened with the decoder found for them.
        unsafe {
            (*ctx.ptr()).thread_count = super::codec_threads();
            let r = ffi::avcodec_parameters_to_context(ctx.ptr(), par);
            if r < 0 {
                return Err(err(av_error(r)));
            }
            let r = ffi::avcodec_open2(ctx.ptr(), codec, ptr::null_mut());
            if r < 0 {
                return Err(err(format!("cannot open its decoder ({})", av_error(r))));
            }
        }
        let (width, height) = unsafe { ((*par).width, (*par).height) };
        if width <= 0 || height <= 0 {
            return Err(err("its video stream has no size".into()));
        }
        // SAFETY: reads fields of the open stream and demuxer.
        let fps = unsafe {
            let mut fps = q2d((*st).avg_frame_rate);
            if fps < EPS_ZERO {
                fps = q2d(ffi::av_guess_frame_rate(ic, st, ptr::null_mut()));
            }
            if fps < EPS_ZERO {
                let tb = q2d(time_base);
                fps = if tb > 0.0 { 1.0 / tb } else { 0.0 };
            }
            fps
        };
        let frame_count = unsafe {
            let n = (*st).nb_frames;
            if n > 0 {
                n as u64
            } else {
                let mut sec = (*ic).duration as f64 / ffi::AV_TIME_BASE as f64;
                if sec.is_nan() || sec < EPS_ZERO {
                    sec = (*st).duration as f64 * q2d(time_base);
                }
                let n = (sec * fps + 0.5).floor();
                if n.is_finite() && n > 0.0 {
                    n as u64
                } else {
                    0
                }
            }
        };
        let rotation_deg = unsafe { rotation(st) };
        Ok(Self {
            input,
            codec: ctx,
            stream: index as i32,
            time_base: q2d(time_base),
            start,
            probe: Probe {
                width,
                height,
                fps,
                frame_count,
                rotation_deg,
            },
            packet: Packet::new(),
            frame: Frame::new(),
            coded: Vec::new(),
            scaler: Scaler::new(),
            pts: None,
            eof_sent: false,
            path: path.to_path_buf(),
        })
    }

    pub fn probe(&self) -> &Probe {
        &self.probe
    }

    /// The last frame's presentation time in seconds from the stream's
    /// start, if it had one.
    pub fn position_s(&self) -> Option<f64> {
        self.pts.map(|p| (p - self.start) as f64 * self.time_base)
    }

    fn decode_err(&self, reason: String) -> VideoError {
        VideoError::Decode {
            path: self.path.clone(),
            reason,
        }
    }

    /// Decodes the next frame into `out` (BGR, the stored size; its buffer
    /// is reused). `false` at the end of the stream.
    pub fn read(&mut self, out: &mut Mat) -> Result<bool, VideoError> {
        if !self.next_frame()? {
            self.pts = None;
            return Ok(false);
        }
        self.convert(out).map_err(|e| self.decode_err(e))?;
        Ok(true)
    }

    /// Decodes frames into the decoder's own frame until one comes out.
    fn next_frame(&mut self) -> Result<bool, VideoError> {
        let (c, f, p) = (self.codec.ptr(), self.frame.ptr(), self.packet.ptr());
        if f.is_null() || p.is_null() {
            return Err(self.decode_err("out of memory".into()));
        }
        let mut refused = 0;
        loop {
            // SAFETY: `c` is an open decoder, `f` a frame it may fill.
            let r = unsafe { ffi::avcodec_receive_frame(c, f) };
            if r >= 0 {
                // SAFETY: `f` holds the frame just received.
                self.pts = unsafe {
                    let pts = (*f).pts;
                    Some(if pts != ffi::AV_NOPTS_VALUE && pts != 0 {
                        pts
                    } else {
                        (*f).pkt_dts
                    })
                    .filter(|t| *t != ffi::AV_NOPTS_VALUE)
                };
                return Ok(true);
            }
            if r == EOF {
                return Ok(false);
            }
            if r != EAGAIN {
                return Err(self.decode_err(av_error(r)));
            }
            if self.eof_sent {
                return Ok(false);
            }
            // The decoder wants input: the next packet of our stream.
            // SAFETY: `p` is ours; av_read_frame fills it, we unref it.
            let r = unsafe { ffi::av_read_frame(self.input.0, p) };
            if r == EAGAIN {
                continue;
            }
            if r < 0 {
                if r != EOF {
                    // An unreadable tail: what was read is kept, as a
                    // player keeps it, and the reason is said.
                    let reason = av_error(r);
                    tracing::warn!(file = %self.path.display(), %reason, "video: the file cannot be read further; the clip ends here");
                }
                // Drain the decoder.
                unsafe { ffi::avcodec_send_packet(c, ptr::null()) };
                self.eof_sent = true;
                continue;
            }
            let ours = unsafe { (*p).stream_index } == self.stream;
            let sent = if ours {
                unsafe { ffi::avcodec_send_packet(c, p) }
            } else {
                0
            };
            unsafe { ffi::av_packet_unref(p) };
            if sent < 0 && sent != EAGAIN {
                refused += 1;
                if refused > MAX_REFUSED_PACKETS {
                    return Err(self.decode_err(format!(
                        "{refused} packets in a row refused by the decoder ({})",
                        av_error(sent)
                    )));
                }
                tracing::debug!(code = sent, "video: a packet the decoder refused, skipped");
            } else if ours {
                refused = 0;
            }
        }
    }

    /// The decoder's frame, converted to BGR into `out`.
    fn convert(&mut self, out: &mut Mat) -> Result<(), String> {
        let f = self.frame.ptr();
        let c = self.codec.ptr();
        let (w, h) = (self.probe.width, self.probe.height);
        // SAFETY: `f` holds a decoded frame; `c` the decoder that made it.
        let (fmt, fw, fh, cw, ch) = unsafe {
            (
                (*f).format,
                (*f).width,
                (*f).height,
                (*c).coded_width,
                (*c).coded_height,
            )
        };
        if unsafe { (*f).data[0].is_null() } {
            return Err("the decoder gave an empty frame".into());
        }
        if (fw, fh) != (w, h) {
            return Err(format!(
                "the frame size changed in the stream, from {w}x{h} to {fw}x{fh}"
            ));
        }
        // The decoder's buffers hold its coded width (OpenCV converted over
        // it); a decoder that reports none has buffers of the frame's.
        let coded_w = if cw >= fw && ch >= fh { cw } else { fw };
        if out.rows() != h || out.cols() != w || out.typ() != CV_8UC3 || !out.is_continuous() {
            *out = Mat::new_rows_cols_with_default(h, w, CV_8UC3, opencv::core::Scalar::all(0.0))
                .map_err(|e| e.message)?;
        }
        // Over the frame's own rows: OpenCV made the converter for the coded
        // height and gave it the frame's rows, and where swscale filters
        // across rows it keeps the last ones back for a slice that never
        // comes (10-bit HEVC whose 270 rows are coded as 272 lost its last 3
        // to black). Where the two heights agree, as on every dev clip, the
        // frames are OpenCV's.
        let bgr = ffi::AVPixelFormat::AV_PIX_FMT_BGR24 as i32;
        let sws = self.scaler.get((coded_w, h, fmt), (coded_w, h, bgr))?;
        // SAFETY: `f` is a frame of the format `sws` was made for, with `h`
        // rows (checked above) and buffers of the coded width.
        unsafe { super::scale_to_bgr(sws, f, h, coded_w, out, &mut self.coded) }
    }

    /// Moves to the keyframe at or before `t_s` seconds; the next
    /// [`read`](Self::read) decodes on from there. `false` where the file
    /// cannot seek (the position is then unchanged).
    pub fn seek(&mut self, t_s: f64) -> Result<bool, VideoError> {
        if !(t_s.is_finite() && t_s >= 0.0 && self.time_base > 0.0) {
            return Ok(false);
        }
        let ts = self.start + (t_s / self.time_base).floor() as i64;
        // SAFETY: an open demuxer and decoder; the decoder's frames are
        // dropped after the seek so nothing from before it comes out.
        let r =
            unsafe { ffi::av_seek_frame(self.input.0, self.stream, ts, ffi::AVSEEK_FLAG_BACKWARD) };
        if r < 0 {
            return Ok(false);
        }
        unsafe { ffi::avcodec_flush_buffers(self.codec.ptr()) };
        self.eof_sent = false;
        self.pts = None;
        Ok(true)
    }
}

/// The display matrix's rotation, counter-clockwise degrees in 0–359.
unsafe fn rotation(st: *mut ffi::AVStream) -> i32 {
    let mut size = 0;
    let data = ffi::av_stream_get_side_data(
        st,
        ffi::AVPacketSideDataType::AV_PKT_DATA_DISPLAYMATRIX,
        &mut size,
    );
    if data.is_null() || size < 36 {
        return 0;
    }
    let angle = ffi::av_display_rotation_get(data as *const i32);
    if angle.is_finite() {
        (angle.round() as i32).rem_euclid(360)
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `tests/data/hevc10_64x38.mp4`: two flat frames of BGR (64, 128, 192)
    /// in 10-bit HEVC, 38 rows coded as 40 (made with `ffmpeg -f lavfi -i
    /// color=c=0xC08040:s=64x38:d=0.1:r=30 -pix_fmt yuv420p10le -c:v libx265
    /// -frames:v 2`). swscale made for the coded height left its last 3 rows
    /// black.
    #[test]
    fn every_row_of_a_padded_10_bit_frame_is_converted() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/hevc10_64x38.mp4");
        let mut d = Decoder::open(&path).unwrap();
        assert_eq!((d.probe().width, d.probe().height), (64, 38));
        let mut m = Mat::default();
        let mut frames = 0;
        while d.read(&mut m).unwrap() {
            frames += 1;
            assert_eq!((m.cols(), m.rows()), (64, 38));
            let b = m.data_bytes().unwrap();
            for (i, px) in b.chunks_exact(3).enumerate() {
                let (x, y) = (i % 64, i / 64);
                for (k, want) in [64, 128, 192].into_iter().enumerate() {
                    let got = px[k] as i32;
                    assert!(
                        (got - want).abs() <= 4,
                        "frame {frames}, pixel ({x}, {y}), channel {k}: {got}, not ~{want}"
                    );
                }
            }
        }
        assert_eq!(frames, 2);
    }
}
