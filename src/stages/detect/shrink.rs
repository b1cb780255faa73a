//! The working image: the frame shrunk by an area average.
//!
//! Every frame of a replay is shrunk to the detectors' working size
//! ([`super::DetectConfig::work_size`]). OpenCV's `INTER_AREA` does it, but
//! for a whole-number factor other than 2 (a 1280×720 webcam frame to
//! 320×180 is 4) its fast path is a scalar loop: 1.2 ms a frame here, on a
//! thread pool that competes with the landmark network, against 0.25 ms for
//! the same job on a 640×480 frame. [`area_shrink`] computes exactly the
//! same pixels (the block's sum times the reciprocal of its area, in single
//! precision, rounded to the nearest even integer, as OpenCV's
//! `saturate_cast` does) as row sums the compiler vectorises; other factors
//! go to OpenCV.

use opencv::core::{self, Mat, Size};
use opencv::imgproc;
use opencv::prelude::*;

use super::{cv, DetectError};

/// Shrinks the 8-bit BGR `frame` to `w` × `h` into `out` by an area average
/// (the pixels of OpenCV's `resize` with `INTER_AREA`).
pub fn area_shrink(frame: &Mat, out: &mut Mat, w: i32, h: i32) -> Result<(), DetectError> {
    let (fw, fh) = (frame.cols(), frame.rows());
    let k = if w > 0 && h > 0 { fw / w } else { 0 };
    let whole = (3..=16).contains(&k) && fw == k * w && fh == k * h;
    if !whole || !frame.is_continuous() || frame.typ() != core::CV_8UC3 {
        return cv(
            imgproc::resize(frame, out, Size::new(w, h), 0.0, 0.0, imgproc::INTER_AREA),
            "resize",
        );
    }
    if out.rows() != h || out.cols() != w || out.typ() != core::CV_8UC3 {
        *out = cv(
            Mat::new_rows_cols_with_default(h, w, core::CV_8UC3, core::Scalar::all(0.0)),
            "resize",
        )?;
    }
    let src = cv(frame.data_bytes(), "resize")?;
    let dst = cv(out.data_bytes_mut(), "resize")?;
    shrink_bgr(src, fw as usize, k as usize, dst);
    Ok(())
}

/// The block average of a continuous `width`-pixel BGR image by the whole
/// factor `k` (at most 16) into `dst` (`width / k` pixels a row, `src` rows
/// / `k` rows).
fn shrink_bgr(src: &[u8], width: usize, k: usize, dst: &mut [u8]) {
    let row = width * 3;
    let out_row = (width / k) * 3;
    let inv = 1.0f32 / (k * k) as f32;
    // Column sums of k source rows: k·255 fits a u16 for any k up to 257.
    let mut sums = vec![0u16; row];
    for (band, out) in src.chunks_exact(row * k).zip(dst.chunks_exact_mut(out_row)) {
        let (first, rest) = band.split_at(row);
        for (s, &v) in sums.iter_mut().zip(first) {
            *s = v as u16;
        }
        for line in rest.chunks_exact(row) {
            for (s, &v) in sums.iter_mut().zip(line) {
                *s += v as u16;
            }
        }
        for (px, block) in out.chunks_exact_mut(3).zip(sums.chunks_exact(3 * k)) {
            let mut bgr = [0u32; 3];
            for p in block.chunks_exact(3) {
                bgr[0] += p[0] as u32;
                bgr[1] += p[1] as u32;
                bgr[2] += p[2] as u32;
            }
            for (o, sum) in px.iter_mut().zip(bgr) {
                *o = round_even(sum as f32 * inv);
            }
        }
    }
}

/// `v` (0 ≤ v ≤ 255) rounded to the nearest integer, halves to even: what
/// OpenCV's `cvRound` gives under the default rounding mode. Adding and
/// taking away 2²³ leaves no fraction bits, so the hardware's own
/// round-to-nearest-even does it (no call into libm).
fn round_even(v: f32) -> u8 {
    const MAGIC: f32 = 8_388_608.0;
    ((v + MAGIC) - MAGIC).min(255.0) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A BGR image of pseudo-random pixels (with runs of one value, which
    /// make the exact halves where rounding differs).
    fn noise(w: i32, h: i32, seed: u32) -> Mat {
        let mut m =
            Mat::new_rows_cols_with_default(h, w, core::CV_8UC3, core::Scalar::all(0.0)).unwrap();
        let mut s = seed;
        for (i, v) in m.data_bytes_mut().unwrap().iter_mut().enumerate() {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            *v = if (i / 7) % 5 == 0 {
                128
            } else {
                (s >> 24) as u8
            };
        }
        m
    }

    #[test]
    fn whole_factors_give_opencvs_pixels() {
        let sizes = [
            (1280, 720, 4),
            (960, 540, 3),
            (1600, 900, 5),
            (1920, 1080, 6),
            (1120, 640, 16),
        ];
        for (w, h, k) in sizes {
            let frame = noise(w, h, w as u32 + k as u32);
            let (ow, oh) = (w / k, h / k);
            let mut ours = Mat::default();
            area_shrink(&frame, &mut ours, ow, oh).unwrap();
            let mut theirs = Mat::default();
            imgproc::resize(
                &frame,
                &mut theirs,
                Size::new(ow, oh),
                0.0,
                0.0,
                imgproc::INTER_AREA,
            )
            .unwrap();
            assert_eq!((ours.cols(), ours.rows()), (ow, oh));
            let (a, b) = (ours.data_bytes().unwrap(), theirs.data_bytes().unwrap());
            let differ = a.iter().zip(b).filter(|(x, y)| x != y).count();
            assert_eq!(differ, 0, "{w}x{h} by {k}: {differ} values differ");
        }
    }

    #[test]
    fn rounding_is_to_the_nearest_even() {
        assert_eq!(round_even(2.5), 2);
        assert_eq!(round_even(3.5), 4);
        assert_eq!(round_even(3.49), 3);
        assert_eq!(round_even(254.5), 254);
        assert_eq!(round_even(255.0), 255);
        assert_eq!(round_even(0.0), 0);
    }

    #[test]
    fn other_sizes_go_to_opencv_and_reuse_the_output() {
        let frame = noise(720, 720, 3);
        let mut out = Mat::default();
        area_shrink(&frame, &mut out, 320, 320).unwrap();
        assert_eq!((out.cols(), out.rows()), (320, 320));
        let frame = noise(1280, 720, 4);
        area_shrink(&frame, &mut out, 320, 180).unwrap();
        assert_eq!((out.cols(), out.rows()), (320, 180));
    }
}
