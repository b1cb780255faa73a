//! Helpers shared by the synth tests.

use opencv::core::{self, Mat, Scalar};
use opencv::imgproc;
use opencv::prelude::*;

use super::{Motion, SynthConfig, SynthRenderer};

pub(super) fn cfg(motion: Motion, seed: u64, seconds: f64) -> SynthConfig {
    SynthConfig {
        motion,
        seed,
        seconds,
        ..SynthConfig::default()
    }
}

pub(super) fn rendered(r: &SynthRenderer, k: u64) -> Mat {
    let mut m = Mat::default();
    r.render(k, &mut m).unwrap();
    m
}

pub(super) fn bytes(m: &Mat) -> Vec<u8> {
    m.data_bytes().unwrap().to_vec()
}

/// Classic YCrCb skin box, the kind of rule a naive detector uses.
pub(super) fn skin_mask(frame: &Mat) -> Mat {
    let mut ycc = Mat::default();
    imgproc::cvt_color(frame, &mut ycc, imgproc::COLOR_BGR2YCrCb, 0).unwrap();
    let mut mask = Mat::default();
    core::in_range(
        &ycc,
        &Scalar::new(40.0, 135.0, 80.0, 0.0),
        &Scalar::new(255.0, 180.0, 135.0, 0.0),
        &mut mask,
    )
    .unwrap();
    mask
}
