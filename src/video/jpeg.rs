//! JPEG through libavcodec's MJPEG codec: the frames of an MJPEG camera in,
//! the live view's pictures out.
//!
//! A JPEG quality of 1–100 (libjpeg's scale, which OpenCV's `imencode`
//! took) maps to FFmpeg's quantiser scale as libjpeg scales its tables:
//! quality 50 is the standard tables (FFmpeg's scale 8), 75 half of them
//! (4), 90 and above the finest FFmpeg allows (2); below 50 the tables grow
//! as 50 / quality, up to FFmpeg's coarsest (31).

use std::ptr;

use ffmpeg_next::ffi;
use opencv::core::{Mat, CV_8UC3};
use opencv::prelude::*;

use super::{av_error, CodecContext, Frame, Packet, Scaler, VideoError, EAGAIN};

fn err(reason: String) -> VideoError {
    VideoError::Image(reason)
}

/// FFmpeg's quantiser scale for a libjpeg quality (see the module).
pub fn qscale(quality: i32) -> i32 {
    let q = quality.clamp(1, 100) as f64;
    let percent = if q < 50.0 {
        5000.0 / q
    } else {
        200.0 - 2.0 * q
    };
    ((percent / 100.0 * 8.0).round() as i32).clamp(2, 31)
}

/// Decodes JPEG frames (all of one size, as a camera sends them).
pub struct JpegDecoder {
    codec: CodecContext,
    frame: Frame,
    packet: Packet,
    scaler: Scaler,
    staging: Vec<u8>,
}

impl JpegDecoder {
    pub fn new() -> Result<Self, VideoError> {
        super::init();
        // SAFETY: a look-up in FFmpeg's codec table, then a context for it.
        let codec = unsafe { ffi::avcodec_find_decoder(ffi::AVCodecID::AV_CODEC_ID_MJPEG) };
        if codec.is_null() {
            return Err(err("this FFmpeg has no JPEG decoder".into()));
        }
        let ctx = CodecContext::alloc(codec).map_err(err)?;
        let r = unsafe { ffi::avcodec_open2(ctx.ptr(), codec, ptr::null_mut()) };
        if r < 0 {
            return Err(err(format!(
                "cannot open the JPEG decoder ({})",
                av_error(r)
            )));
        }
        Ok(Self {
            codec: ctx,
            frame: Frame::new(),
            packet: Packet::new(),
            scaler: Scaler::new(),
            staging: Vec::new(),
        })
    }

    /// Decodes `jpeg` into `bgr` (reallocated only when its size or type
    /// differs from the picture's). `Ok(false)`: not a picture this decoder
    /// can read.
    pub fn decode(&mut self, jpeg: &[u8], bgr: &mut Mat) -> Result<bool, VideoError> {
        let (c, f, p) = (self.codec.ptr(), self.frame.ptr(), self.packet.ptr());
        if f.is_null() || p.is_null() || jpeg.is_empty() || jpeg.len() > i32::MAX as usize / 2 {
            return Ok(false);
        }
        // SAFETY: a packet of our own with the JPEG's bytes and the zeroed
        // padding FFmpeg's readers may touch; the decoder gives a frame
        // back for every picture (MJPEG has no delay).
        unsafe {
            let r = ffi::av_new_packet(p, jpeg.len() as i32);
            if r < 0 {
                return Err(err(av_error(r)));
            }
            ptr::copy_nonoverlapping(jpeg.as_ptr(), (*p).data, jpeg.len());
            let sent = ffi::avcodec_send_packet(c, p);
            ffi::av_packet_unref(p);
            if sent < 0 {
                return Ok(false);
            }
            let r = ffi::avcodec_receive_frame(c, f);
            if r == EAGAIN || r < 0 {
                return Ok(false);
            }
            let (w, h, fmt) = ((*f).width, (*f).height, (*f).format);
            if bgr.rows() != h || bgr.cols() != w || bgr.typ() != CV_8UC3 || !bgr.is_continuous() {
                *bgr =
                    Mat::new_rows_cols_with_default(h, w, CV_8UC3, opencv::core::Scalar::all(0.0))
                        .map_err(|e| err(e.message))?;
            }
            let bgr24 = ffi::AVPixelFormat::AV_PIX_FMT_BGR24 as i32;
            let sws = self.scaler.get((w, h, fmt), (w, h, bgr24)).map_err(err)?;
            let r = super::scale_to_bgr(sws, f, h, w, bgr, &mut self.staging);
            ffi::av_frame_unref(f);
            r.map_err(err)?;
        }
        Ok(true)
    }
}

/// Encodes BGR pictures as JPEG at one quality.
pub struct JpegEncoder {
    quality: i32,
    codec: Option<(CodecContext, i32, i32)>,
    frame: Frame,
    packet: Packet,
    scaler: Scaler,
    staging: Vec<u8>,
    /// Pictures encoded with the current context.
    pictures: i64,
}

impl JpegEncoder {
    /// An encoder at libjpeg `quality` 1–100.
    pub fn new(quality: i32) -> Self {
        super::init();
        Self {
            quality,
            codec: None,
            frame: Frame::new(),
            packet: Packet::new(),
            scaler: Scaler::new(),
            staging: Vec::new(),
            pictures: 0,
        }
    }

    /// The encoder for pictures of `w`×`h`, opened anew when the size
    /// changes.
    fn context(&mut self, w: i32, h: i32) -> Result<*mut ffi::AVCodecContext, VideoError> {
        if let Some((c, cw, ch)) = &self.codec {
            if (*cw, *ch) == (w, h) {
                return Ok(c.ptr());
            }
        }
        self.codec = None;
        // SAFETY: FFmpeg's MJPEG encoder, set up and opened for one size.
        unsafe {
            let codec = ffi::avcodec_find_encoder(ffi::AVCodecID::AV_CODEC_ID_MJPEG);
            if codec.is_null() {
                return Err(err("this FFmpeg has no JPEG encoder".into()));
            }
            let ctx = CodecContext::alloc(codec).map_err(err)?;
            let c = ctx.ptr();
            (*c).width = w;
            (*c).height = h;
            (*c).pix_fmt = ffi::AVPixelFormat::AV_PIX_FMT_YUVJ420P;
            (*c).time_base = ffi::AVRational { num: 1, den: 25 };
            (*c).flags |= ffi::AV_CODEC_FLAG_QSCALE as i32;
            (*c).global_quality = qscale(self.quality) * ffi::FF_QP2LAMBDA;
            let r = ffi::avcodec_open2(c, codec, ptr::null_mut());
            if r < 0 {
                return Err(err(format!(
                    "cannot open the JPEG encoder ({})",
                    av_error(r)
                )));
            }
            self.frame =
                Frame::picture(ffi::AVPixelFormat::AV_PIX_FMT_YUVJ420P, w, h).map_err(err)?;
            self.codec = Some((ctx, w, h));
            self.pictures = 0;
            Ok(c)
        }
    }

    /// `bgr` (`CV_8UC3`) as a JPEG, into `out` (cleared first).
    pub fn encode(&mut self, bgr: &Mat, out: &mut Vec<u8>) -> Result<(), VideoError> {
        out.clear();
        let (w, h) = (bgr.cols(), bgr.rows());
        if bgr.typ() != CV_8UC3 || w < 2 || h < 2 {
            return Err(err(format!(
                "cannot encode a {w}x{h} picture of type {} as JPEG",
                bgr.typ()
            )));
        }
        let c = self.context(w, h)?;
        let f = self.frame.ptr();
        let p = self.packet.ptr();
        if f.is_null() || p.is_null() {
            return Err(err("out of memory".into()));
        }
        let bgr24 = ffi::AVPixelFormat::AV_PIX_FMT_BGR24 as i32;
        let yuvj = ffi::AVPixelFormat::AV_PIX_FMT_YUVJ420P as i32;
        let sws = self.scaler.get((w, h, bgr24), (w, h, yuvj)).map_err(err)?;
        // SAFETY: the frame holds the context's size in YUVJ 4:2:0, which
        // `sws` writes; then one picture through the encoder.
        unsafe {
            super::bgr_to_frame(sws, bgr, (w, h), &mut self.staging, f).map_err(err)?;
            (*f).quality = (*c).global_quality;
            // Increasing, as every encoder wants its frames' times.
            (*f).pts = self.pictures;
            self.pictures += 1;
            let r = ffi::avcodec_send_frame(c, f);
            if r < 0 {
                return Err(err(av_error(r)));
            }
            let r = ffi::avcodec_receive_packet(c, p);
            if r < 0 {
                return Err(err(av_error(r)));
            }
            out.extend_from_slice(std::slice::from_raw_parts((*p).data, (*p).size as usize));
            ffi::av_packet_unref(p);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::Scalar;

    #[test]
    fn quality_maps_as_libjpeg_scales_its_tables() {
        assert_eq!(qscale(50), 8);
        assert_eq!(qscale(75), 4);
        assert_eq!(qscale(90), 2);
        assert_eq!(qscale(100), 2);
        assert_eq!(qscale(25), 16);
        assert_eq!(qscale(1), 31);
    }

    /// A picture survives the round trip within JPEG's error, at every
    /// size parity (4:2:0 chroma on odd sizes).
    #[test]
    fn jpeg_round_trip_keeps_the_picture() {
        let mut enc = JpegEncoder::new(90);
        let mut dec = JpegDecoder::new().unwrap();
        // 106 and 170: rows whose last pixels swscale would leave unwritten
        // in a stride without room for its last 8-pixel block.
        for (w, h) in [(64, 48), (65, 49), (320, 240), (106, 80), (170, 120)] {
            let mut img = Mat::new_rows_cols_with_default(
                h,
                w,
                CV_8UC3,
                Scalar::new(40.0, 120.0, 200.0, 0.0),
            )
            .unwrap();
            opencv::imgproc::rectangle(
                &mut img,
                opencv::core::Rect::new(w / 4, h / 4, w / 2, h / 2),
                Scalar::new(230.0, 230.0, 230.0, 0.0),
                -1,
                opencv::imgproc::LINE_8,
                0,
            )
            .unwrap();
            let mut bytes = Vec::new();
            // Twice: one encoder serves picture after picture.
            enc.encode(&img, &mut bytes).unwrap();
            enc.encode(&img, &mut bytes).unwrap();
            assert_eq!(&bytes[..2], &[0xff, 0xd8], "a JPEG starts with SOI");
            let mut back = Mat::default();
            assert!(dec.decode(&bytes, &mut back).unwrap());
            assert_eq!((back.cols(), back.rows()), (w, h));
            let mut diff = Mat::default();
            opencv::core::absdiff(&img, &back, &mut diff).unwrap();
            let mean = opencv::core::mean(&diff, &opencv::core::no_array()).unwrap();
            assert!(
                mean[0] < 4.0 && mean[1] < 4.0 && mean[2] < 4.0,
                "{w}x{h}: {mean:?}"
            );
            // The right edge too (an odd width once lost its last chroma).
            let edge = Mat::roi(&diff, opencv::core::Rect::new(w - 2, 0, 2, h)).unwrap();
            let edge = opencv::core::mean(&edge, &opencv::core::no_array()).unwrap();
            assert!(
                edge[0] < 6.0 && edge[1] < 6.0 && edge[2] < 6.0,
                "{w}x{h} right edge: {edge:?}"
            );
        }
    }

    /// Every pixel of a flat picture comes back, the last columns too.
    #[test]
    fn a_flat_picture_comes_back_to_its_last_column() {
        let mut enc = JpegEncoder::new(90);
        let mut dec = JpegDecoder::new().unwrap();
        for w in [21, 42, 106, 107] {
            let img = Mat::new_rows_cols_with_default(
                30,
                w,
                CV_8UC3,
                Scalar::new(40.0, 120.0, 200.0, 0.0),
            )
            .unwrap();
            let mut bytes = Vec::new();
            enc.encode(&img, &mut bytes).unwrap();
            let mut back = Mat::default();
            assert!(dec.decode(&bytes, &mut back).unwrap());
            for x in [0, w / 2, w - 2, w - 1] {
                let p = *back.at_2d::<opencv::core::Vec3b>(15, x).unwrap();
                let d = (p[0] as i32 - 40).abs()
                    + (p[1] as i32 - 120).abs()
                    + (p[2] as i32 - 200).abs();
                assert!(d <= 6, "{w}: column {x} is {p:?}");
            }
        }
    }

    #[test]
    fn garbage_is_not_a_picture() {
        let mut dec = JpegDecoder::new().unwrap();
        let mut m = Mat::default();
        assert!(!dec.decode(b"YUYVYUYV not a jpeg", &mut m).unwrap());
        assert!(!dec.decode(&[], &mut m).unwrap());
    }
}
