//! Stage 2 — find the hand in every frame.
//!
//! Two detectors, as in the paper, fused to the most probable location:
//! a static one on the image and the [`motion`] detector on the
//! frame-to-frame derivative. The static detector is the learned
//! [`landmarks`] network when it is installed (MediaPipe's palm and
//! hand-landmark models, run with onnxruntime), else [`skin`] colour, or a
//! Viola-Jones [`cascade`] from a user-given XML. [`fusion`] scores the
//! candidates; [`palm`] places a skin candidate on the palm centre rather
//! than on the forearm. With the landmark network, its hand wins whenever it
//! sees one; where it loses the hand (blur, a glove, a drawn hand) the
//! model-free candidates carry the track.
//!
//! All work happens on a small copy of the frame (longer side
//! [`DetectConfig::work_size`] pixels): the hand of a demonstration stays
//! tens of pixels across there, and every per-pixel step costs a fraction of
//! a millisecond, which is what lets a 720p replay run many times faster than
//! real time. Results are reported in full-frame pixels.

pub mod cascade;
pub mod face;
pub mod fusion;
pub mod landmarks;
pub mod motion;
pub mod node;
pub mod palm;
pub mod shrink;
pub mod skin;

use std::path::PathBuf;

use serde::Deserialize;

use opencv::core::Mat;
use opencv::imgproc;
use opencv::prelude::*;

pub use fusion::{Candidate, Detection, Source};

/// Why detection failed (not "no hand": that is a normal `None`).
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    #[error("OpenCV failed in {0}: {1}")]
    OpenCv(&'static str, opencv::Error),
    #[error("cascade {path}: {reason}")]
    Cascade { path: PathBuf, reason: String },
    #[error("frame {index} is empty or not 8-bit BGR")]
    BadFrame { index: u64 },
    /// A frame message the detect node cannot read (format, size, stride).
    #[error("frame {frame}: {reason}")]
    Frame { frame: u64, reason: String },
    #[error(transparent)]
    Landmarks(#[from] landmarks::LandmarkError),
    #[error("starting the model-free detector thread: {0}")]
    Thread(String),
}

/// The static detector of stage 2.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Detector {
    /// MediaPipe's hand-landmark network (needs the models `setup.sh` installs).
    Landmarks,
    /// Skin colour, adapted to the video (no model needed).
    #[default]
    Skin,
    /// A Viola-Jones cascade XML (`cascade = FILE`).
    Cascade,
}

impl Detector {
    pub fn name(self) -> &'static str {
        match self {
            Detector::Landmarks => "landmarks",
            Detector::Skin => "skin",
            Detector::Cascade => "cascade",
        }
    }

    /// The default: the landmark network when it is installed, else skin
    /// colour (with the warning to print, naming the set-up command).
    pub fn default_choice() -> (Detector, Option<String>) {
        if landmarks::Install::present() {
            (Detector::Landmarks, None)
        } else {
            (
                Detector::Skin,
                Some(format!(
                    "the hand-landmark models are not installed ({}); detecting by skin colour: {}",
                    landmarks::models::models_dir().display(),
                    landmarks::models::INSTALL_HINT
                )),
            )
        }
    }
}

pub(crate) fn cv<T>(r: opencv::Result<T>, what: &'static str) -> Result<T, DetectError> {
    r.map_err(|e| DetectError::OpenCv(what, e))
}

/// Makes `mask` an 8-bit one-channel `w` x `h` image: left as it is when it
/// has that size already, else a new one of zeros.
pub(crate) fn mask_of_size(
    mask: &mut opencv::core::Mat,
    w: i32,
    h: i32,
    what: &'static str,
) -> Result<(), DetectError> {
    use opencv::core;
    use opencv::prelude::*;
    if mask.rows() != h || mask.cols() != w {
        *mask = cv(
            core::Mat::new_rows_cols_with_default(h, w, core::CV_8UC1, core::Scalar::all(0.0)),
            what,
        )?;
    }
    Ok(())
}

/// Detector settings.
#[derive(Clone, Debug)]
pub struct DetectConfig {
    /// Longer side of the working image in pixels.
    pub work_size: i32,
    /// A Viola-Jones cascade XML replacing the skin detector as static detector.
    pub cascade: Option<PathBuf>,
    /// The static detector (a cascade is used when `cascade` is set).
    pub detector: Detector,
    /// Settings of the landmark network, when it is the detector.
    pub landmarks: landmarks::LandmarkConfig,
    /// A frontal-face cascade XML; faces in view are removed from the skin
    /// mask ([`face`]). `None`, or a file that cannot be loaded (one
    /// warning), leaves faces in the mask.
    pub face_cascade: Option<PathBuf>,
}

impl Default for DetectConfig {
    fn default() -> Self {
        Self {
            work_size: 320,
            cascade: None,
            detector: Detector::Skin,
            landmarks: landmarks::LandmarkConfig::default(),
            face_cascade: Some(PathBuf::from(face::DEFAULT_FACE_CASCADE)),
        }
    }
}

/// What the detectors saw in one frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameDetections {
    /// The fused hand location, if any.
    pub hand: Option<Detection>,
    /// Every candidate considered (for overlays and diagnosis).
    pub candidates: Vec<Candidate>,
    /// The landmark network's hand, when it is the detector and saw one.
    pub landmarks: Option<landmarks::Hand>,
}

/// Skin-blob appearance: an arm entering from a border is the usual sight of
/// a hand; an isolated skin blob is as often a face.
const APPEARANCE_WITH_ARM: f64 = 1.0;
const APPEARANCE_ISOLATED: f64 = 0.55;
/// A palm inside a face's ellipse is what is left of the face after masking
/// (its moving edges) or fingers reaching in front of it, more often than
/// the palm itself. Measured on huytung_volctl (pinching fingers in front of
/// the face against a still palm beside it): median error 12.7 % at 1.0,
/// 9.3 % at 0.5, 8–10 % at 0.3, 6.3 % at 0.15 but with coverage down to 0.88
/// (the fist over akstheme's face falls below the confidence floor).
const APPEARANCE_IN_FACE: f64 = 0.3;
/// While the landmark network tracks a hand, the model-free detectors run
/// beside it on one frame in this many (and on every frame it loses the
/// hand). Running them on every frame cost a sixth of the CPU of a 1280×720
/// landmark replay on two cores (task-clock 6.6 s → 5.6 s for 378 frames
/// with one frame in 8), all of it competing with the network; one in 8
/// keeps the skin model learning from the network's palm and the face
/// tracker current.
const MODEL_FREE_EVERY: u32 = 8;
/// While the network tracks, the working image and the derivative detector
/// are updated on one frame in this many (always on a frame the model-free
/// detectors run): the motion they keep for the fallback then spans a
/// two-frame difference, which its noise-relative threshold takes as it
/// comes. Shrinking every 720p frame read all of it again, cold, on the core
/// the network shares: updating one frame in 2 took a 1280×720 landmark
/// replay from 3.34 s to 3.06 s (median of 7 alternated rounds).
const PREPARE_EVERY: u32 = 2;
/// Confidence from which a skin detection teaches the colour model.
const ADAPT_CONFIDENCE: f64 = 0.35;

/// Appearance evidence of a skin blob's palm: an arm and a size of at least
/// `area_ref` pixels make it hand-like, lying in a face makes it less so.
fn skin_appearance(p: &palm::Palm, area: i32, area_ref: f64, faces: &[face::Face]) -> f64 {
    let size = (area as f64 / area_ref).min(1.0);
    let shape = if p.has_entry {
        APPEARANCE_WITH_ARM
    } else {
        APPEARANCE_ISOLATED
    };
    let shape = if faces.iter().any(|f| f.contains(p.x, p.y)) {
        shape * APPEARANCE_IN_FACE
    } else {
        shape
    };
    shape * (0.4 + 0.6 * size)
}

/// The model-free half of stage 2: the working image, the derivative
/// detector and the model-free static candidates (skin blobs or cascade
/// hits), with their memories.
struct ModelFree {
    skin: skin::SkinDetector,
    motion: motion::MotionDetector,
    cascade: Option<cascade::CascadeDetector>,
    faces: face::FaceTracker,
    small: Mat,
    grey: Mat,
    statics: Vec<Candidate>,
}

/// Where a frame's working image is: its size and the scale back to the
/// frame.
#[derive(Clone, Copy)]
struct Work {
    w: i32,
    h: i32,
    sx: f64,
    sy: f64,
}

impl Work {
    /// A working-image point in frame pixels. Working coordinates count
    /// pixel edges from 0 (a pixel's centre is at +0.5); results use
    /// OpenCV's convention (the centre of pixel c is c).
    fn to_full(self, x: f64, y: f64) -> (f64, f64) {
        (x * self.sx - 0.5, y * self.sy - 0.5)
    }

    /// A frame point in working-image pixels (the inverse of `to_full`).
    fn to_work(self, x: f64, y: f64) -> (f64, f64) {
        ((x + 0.5) / self.sx, (y + 0.5) / self.sy)
    }
}

impl ModelFree {
    /// The working image of `frame` and the derivative detector's update.
    fn prepare(&mut self, frame: &Mat, work: Work) -> Result<(), DetectError> {
        shrink::area_shrink(frame, &mut self.small, work.w, work.h)?;
        cv(
            imgproc::cvt_color(&self.small, &mut self.grey, imgproc::COLOR_BGR2GRAY, 0),
            "grey",
        )?;
        self.motion.update(&self.grey)?;
        self.statics.clear();
        Ok(())
    }

    /// The model-free static candidates of the current working image: the
    /// cascade's hits, or skin blobs with faces masked out. `protect` is the
    /// tracked hand's disc (working pixels), which the skin memory keeps.
    fn candidates(
        &mut self,
        work: Work,
        protect: Option<(f64, f64, f64)>,
    ) -> Result<(), DetectError> {
        let Work { w, h, sx, .. } = work;
        let wu = w as usize;
        if let Some(c) = self.cascade.as_mut() {
            for hit in c.detect(&self.grey)? {
                let (x, y) = work.to_full(hit.x, hit.y);
                self.statics.push(Candidate {
                    source: Source::Cascade,
                    x,
                    y,
                    radius: hit.radius * sx,
                    appearance: 1.0,
                    motion: self.motion.motion_near(wu, hit.x, hit.y, 1.5 * hit.radius),
                });
            }
        } else {
            let area_ref = 0.01 * (w * h) as f64;
            let faces = self.faces.update(&self.grey)?;
            self.skin
                .detect(&self.small, self.motion.history(), protect, faces)?;
            let faces = self.skin.faces();
            for blob in self.skin.blobs() {
                let p = blob.palm;
                let (x, y) = work.to_full(p.x, p.y);
                self.statics.push(Candidate {
                    source: Source::Skin,
                    x,
                    y,
                    radius: p.radius * sx,
                    appearance: skin_appearance(&p, blob.area, area_ref, faces),
                    motion: self.motion.motion_near(wu, p.x, p.y, 1.2 * p.radius),
                });
            }
        }
        Ok(())
    }
}

/// The stage-2 detector: static + derivative detectors and their fusion.
pub struct HandDetector {
    cfg: DetectConfig,
    free: ModelFree,
    tracker: Option<landmarks::LandmarkTracker>,
    fusion: Option<fusion::Fusion>,
    /// Radius of the last fused detection (full-frame pixels).
    last_radius: f64,
    /// Frames since the model-free detectors last ran.
    since_model_free: u32,
}

impl HandDetector {
    pub fn new(cfg: DetectConfig) -> Result<Self, DetectError> {
        let cascade = match (&cfg.cascade, cfg.detector) {
            (Some(p), _) => Some(cascade::CascadeDetector::load(p)?),
            (None, Detector::Cascade) => {
                return Err(DetectError::Cascade {
                    path: PathBuf::new(),
                    reason: "the cascade detector needs a cascade file (--cascade FILE.xml)".into(),
                })
            }
            (None, _) => None,
        };
        // Faces only matter to the skin detector. Their cascade (30–40 ms to
        // read) loads beside the landmark networks, which take longer.
        let load_faces = || match (&cfg.cascade, &cfg.face_cascade) {
            (None, Some(p)) => face::FaceTracker::new(Some(p)),
            _ => face::FaceTracker::new(None),
        };
        let (tracker, faces) = match (cfg.detector, &cascade) {
            (Detector::Landmarks, None) => std::thread::scope(|s| {
                let faces = std::thread::Builder::new()
                    .name("face-cascade".into())
                    .spawn_scoped(s, load_faces);
                let tracker = landmarks::LandmarkTracker::new(&cfg.landmarks);
                let faces = match faces {
                    // A loader that panicked is a bug: its panic goes on here.
                    Ok(h) => h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)),
                    // No thread to be had: read it here, after the networks.
                    Err(_) => load_faces(),
                };
                (tracker.map(Some), faces)
            }),
            _ => (Ok(None), load_faces()),
        };
        let tracker = tracker?;
        Ok(Self {
            cfg,
            free: ModelFree {
                skin: skin::SkinDetector::new()?,
                motion: motion::MotionDetector::new()?,
                cascade,
                faces,
                small: Mat::default(),
                grey: Mat::default(),
                statics: Vec::new(),
            },
            tracker,
            fusion: None,
            last_radius: 0.0,
            since_model_free: 0,
        })
    }

    /// The working image of the last frame (for overlays).
    pub fn working_image(&self) -> &Mat {
        &self.free.small
    }

    /// The cleaned skin mask of the last frame (working size; 255 = skin).
    pub fn skin_mask(&self) -> &Mat {
        self.free.skin.cleaned_mask()
    }

    /// The motion history of the last frame (working size; 255 = just moved).
    pub fn motion_history(&self) -> &[u8] {
        self.free.motion.history()
    }

    /// The skin blobs of the last frame (working pixels), for diagnosis.
    pub fn skin_blobs(&self) -> &[skin::SkinBlob] {
        self.free.skin.blobs()
    }

    /// The faces masked in the last frame (working pixels).
    pub fn faces(&self) -> &[face::Face] {
        self.free.skin.faces()
    }

    /// The skin model as adapted so far.
    pub fn skin_model(&self) -> &skin::SkinModel {
        &self.free.skin.model
    }

    /// The tracked hand's disc in working pixels, which the skin detector's
    /// static memory must not erase.
    fn protect(&self, work: Work) -> Option<(f64, f64, f64)> {
        self.fusion
            .as_ref()
            .and_then(|f| f.tracked())
            .map(|(_, x, y)| {
                let (x, y) = work.to_work(x, y);
                (x, y, self.last_radius * skin::PROTECT_RADII / work.sx)
            })
    }

    /// Detects the hand in one BGR frame.
    pub fn detect(&mut self, frame: &Mat, index: u64) -> Result<FrameDetections, DetectError> {
        let (fw, fh) = (frame.cols(), frame.rows());
        if fw <= 0 || fh <= 0 || frame.typ() != opencv::core::CV_8UC3 {
            return Err(DetectError::BadFrame { index });
        }
        let s = self.cfg.work_size.max(32) as f64 / fw.max(fh) as f64;
        let s = s.min(1.0);
        let (w, h) = (
            ((fw as f64 * s).round() as i32).max(1),
            ((fh as f64 * s).round() as i32).max(1),
        );
        let work = Work {
            w,
            h,
            sx: fw as f64 / w as f64,
            sy: fh as f64 / h as f64,
        };
        let sx = work.sx;
        let protect = self.protect(work);

        // With the landmark network, the crop is cut (or the palm detector
        // run) first; the network then runs on this thread while the
        // model-free detectors run on a second one. Keeping the network on
        // the thread that receives the frames leaves no hand-over between
        // one inference and the next, which is what bounds a replay.
        let found = match self.tracker.as_mut() {
            Some(t) => {
                t.start(frame)?;
                // While the network runs on a crop, the model-free detectors
                // would mostly be thrown away (its hand wins), and on two
                // cores they slow it down. So they run beside it only every
                // few frames, to keep the skin model learning from the
                // network's palm and their memories current, and after it on
                // a frame where it loses the hand.
                let deferred = t.has_crop() && self.since_model_free + 1 < MODEL_FREE_EVERY;
                let prepared =
                    !deferred || (self.since_model_free + 1).is_multiple_of(PREPARE_EVERY);
                let free = &mut self.free;
                // Nothing for the model-free side this frame: no thread.
                let (found, side) = if !prepared {
                    (t.finish(), Ok(()))
                } else {
                    std::thread::scope(|scope| {
                        let side = std::thread::Builder::new()
                            .name("model-free".into())
                            .spawn_scoped(scope, || {
                                free.prepare(frame, work)?;
                                if !deferred {
                                    free.candidates(work, protect)?;
                                }
                                Ok::<_, DetectError>(())
                            });
                        let found = t.finish();
                        let side = match side {
                            Ok(handle) => handle
                                .join()
                                .unwrap_or_else(|p| std::panic::resume_unwind(p)),
                            Err(e) => Err(DetectError::Thread(e.to_string())),
                        };
                        (found, side)
                    })
                };
                side?;
                let found = found?;
                let model_free = if deferred && found.is_none() {
                    if !prepared {
                        self.free.prepare(frame, work)?;
                    }
                    self.free.candidates(work, protect)?;
                    true
                } else {
                    !deferred
                };
                self.since_model_free = if model_free {
                    0
                } else {
                    self.since_model_free + 1
                };
                found
            }
            None => {
                self.free.prepare(frame, work)?;
                self.free.candidates(work, protect)?;
                self.since_model_free = 0;
                None
            }
        };
        let model_free = self.since_model_free == 0;
        let lm_candidate = found.map(|hand| {
            let (x, y) = work.to_work(hand.palm[0], hand.palm[1]);
            Candidate {
                source: Source::Landmarks,
                x: hand.palm[0],
                y: hand.palm[1],
                radius: hand.radius,
                appearance: hand.presence as f64,
                motion: self
                    .free
                    .motion
                    .motion_near(w as usize, x, y, 1.2 * hand.radius / sx),
            }
        });
        let fusion = self
            .fusion
            .get_or_insert_with(|| fusion::Fusion::new(fw as f64, fh as f64));
        // The derivative detector's own region is only a fallback for a track
        // the static detector lost; labelling it otherwise would be wasted.
        let moving =
            if lm_candidate.is_none() && self.free.statics.is_empty() && fusion.tracked().is_some()
            {
                self.free.motion.largest_blob()?
            } else {
                None
            };
        let motion_candidate = moving.map(|m| {
            let (x, y) = work.to_full(m.x, m.y);
            Candidate {
                source: Source::Motion,
                x,
                y,
                radius: m.radius * sx,
                appearance: 1.0,
                motion: 1.0,
            }
        });
        // The network's hand is trusted on its own; the model-free
        // candidates only carry the track where it sees none.
        let hand = match &lm_candidate {
            Some(c) => Some(fusion.accept(index, c, c.appearance)),
            None => fusion.fuse(index, &self.free.statics, motion_candidate),
        };
        if let Some(d) = hand {
            self.last_radius = d.radius;
            let teaches = match d.source {
                Source::Skin => d.confidence >= ADAPT_CONFIDENCE,
                // The network's palm is the surest sample of this person's skin.
                Source::Landmarks => true,
                Source::Cascade | Source::Motion => false,
            };
            // The skin model samples the image its detector last saw.
            if teaches && model_free {
                let (x, y) = work.to_work(d.x, d.y);
                self.free.skin.adapt_at(x, y, d.radius / sx)?;
            }
        }
        let mut candidates = self.free.statics.clone();
        candidates.extend(motion_candidate);
        candidates.extend(lm_candidate);
        Ok(FrameDetections {
            hand,
            candidates,
            landmarks: found,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_palm_in_a_face_is_less_hand_like() {
        let face = face::Face {
            x: 100.0,
            y: 40.0,
            w: 60.0,
            h: 60.0,
        };
        let palm = |x, y| palm::Palm {
            x,
            y,
            radius: 10.0,
            has_entry: false,
        };
        let inside = skin_appearance(&palm(130.0, 70.0), 800, 700.0, &[face]);
        let outside = skin_appearance(&palm(40.0, 150.0), 500, 700.0, &[face]);
        // Larger and otherwise equal, the blob in the face still loses.
        assert!(inside < 0.5 * outside, "{inside} vs {outside}");
        let no_face = skin_appearance(&palm(130.0, 70.0), 800, 700.0, &[]);
        assert_eq!(no_face, APPEARANCE_ISOLATED);
    }
}
