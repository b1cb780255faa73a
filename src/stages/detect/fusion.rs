//! Fusion of the two detectors into the most probable hand location.
//!
//! The paper combines a static detector (few false accepts, many misses) with
//! the derivative detector (reliable when only the instructor moves). Here
//! each static candidate — a skin blob's palm or a cascade hit — is scored as
//! the product of independent pieces of evidence:
//!
//! * **appearance**: how hand-like the candidate is on its own (a skin blob
//!   with an arm entering from a frame border is more hand-like than an
//!   isolated one, which is often a face);
//! * **motion**: recent frame-to-frame change around it, from the derivative
//!   detector (a floor keeps a hand that pauses detectable);
//! * **continuity**: closeness to the last fused location, with a spread
//!   that grows with the time since, and a size close to the last one (a
//!   hand's apparent size changes slowly; a cabinet the hand brushes past is
//!   three times wider). Floors keep the tracker from locking onto a wrong
//!   object forever.
//!
//! The best-scoring static candidate wins. Without any static candidate, the
//! derivative detector's own moving region is used with a lower confidence.
//! The confidence is the winner's score normalised to 0..1; a frame whose best
//! score is below `min_confidence` has no hand, which is normal.

/// Which detector produced a candidate.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    Skin,
    Cascade,
    Motion,
    /// The hand-landmark network.
    Landmarks,
}

impl Source {
    pub fn as_str(self) -> &'static str {
        match self {
            Source::Skin => "skin",
            Source::Cascade => "cascade",
            Source::Motion => "motion",
            Source::Landmarks => "landmarks",
        }
    }
}

/// A candidate hand location in full-frame pixels, with its evidence.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    pub source: Source,
    pub x: f64,
    pub y: f64,
    pub radius: f64,
    /// Appearance evidence, 0..1.
    pub appearance: f64,
    /// Recent motion around the candidate, 0..1.
    pub motion: f64,
}

/// The fused result for one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    pub x: f64,
    pub y: f64,
    pub radius: f64,
    pub confidence: f64,
    pub source: Source,
}

/// Fusion parameters and the tracker state (last fused location).
#[derive(Clone, Debug)]
pub struct Fusion {
    /// Image diagonal in pixels; spreads are relative to it.
    pub diagonal: f64,
    /// Motion evidence never counts for less than this (a pausing hand).
    pub motion_floor: f64,
    /// Continuity never counts for less than this (re-acquisition).
    pub continuity_floor: f64,
    /// Spread of the continuity term for a one-frame gap, as a fraction of the diagonal.
    pub continuity_sigma: f64,
    /// Spread of the size term, in natural-log units of the radius ratio.
    pub size_sigma: f64,
    /// Size continuity never counts for less than this.
    pub size_floor: f64,
    /// Weight of a derivative-only detection relative to a static one.
    pub motion_only_weight: f64,
    pub min_confidence: f64,
    /// Motion evidence a candidate needs before anything is tracked.
    pub acquire_motion: f64,
    /// Frames without a fused hand after which the track is forgotten (its
    /// last place and size no longer count against a hand found elsewhere).
    pub track_timeout: u64,
    last: Option<(u64, f64, f64)>,
    last_radius: f64,
}

impl Fusion {
    pub fn new(width: f64, height: f64) -> Self {
        Self {
            diagonal: (width * width + height * height).sqrt(),
            motion_floor: 0.15,
            continuity_floor: 0.35,
            continuity_sigma: 0.05,
            size_sigma: 0.4,
            size_floor: 0.25,
            motion_only_weight: 0.35,
            min_confidence: 0.05,
            acquire_motion: 0.05,
            // A third of a second at 30 fps. On huytung_volctl the track
            // ends on a second hand passing through the frame's corner;
            // without a timeout the real hand, small and faint in skin
            // colour, stays below the confidence floor for the clip's last
            // 15 frames (coverage 0.899 -> 0.907; 15 frames changed nothing,
            // the other dev and synthetic clips are unchanged either way).
            track_timeout: 10,
            last: None,
            last_radius: 0.0,
        }
    }

    /// Forgets the tracked location (e.g. after a cut).
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// Takes `c` as the hand of `frame` without scoring it (a detector that
    /// is trusted on its own, the landmark network), so continuity and size
    /// expectations follow it for the frames where it is missing.
    pub fn accept(&mut self, frame: u64, c: &Candidate, confidence: f64) -> Detection {
        self.last = Some((frame, c.x, c.y));
        self.last_radius = c.radius;
        Detection {
            x: c.x,
            y: c.y,
            radius: c.radius,
            confidence: confidence.clamp(0.0, 1.0),
            source: c.source,
        }
    }

    /// The last fused location (frame, x, y), if a hand is being tracked.
    pub fn tracked(&self) -> Option<(u64, f64, f64)> {
        self.last
    }

    fn continuity(&self, frame: u64, x: f64, y: f64) -> f64 {
        let Some((f, lx, ly)) = self.last else {
            return 1.0;
        };
        let gap = frame.saturating_sub(f).max(1) as f64;
        let sigma = self.continuity_sigma * self.diagonal * gap.sqrt();
        let d2 = (x - lx).powi(2) + (y - ly).powi(2);
        let c = (-d2 / (2.0 * sigma * sigma)).exp();
        self.continuity_floor + (1.0 - self.continuity_floor) * c
    }

    fn size_continuity(&self, c: &Candidate) -> f64 {
        if self.last.is_none()
            || self.last_radius <= 0.0
            || c.radius <= 0.0
            || c.source == Source::Motion
        {
            return 1.0;
        }
        let l = (c.radius / self.last_radius).ln() / self.size_sigma;
        self.size_floor + (1.0 - self.size_floor) * (-0.5 * l * l).exp()
    }

    fn score(&self, frame: u64, c: &Candidate) -> f64 {
        let motion = self.motion_floor + (1.0 - self.motion_floor) * c.motion.clamp(0.0, 1.0);
        let weight = if c.source == Source::Motion {
            self.motion_only_weight
        } else {
            1.0
        };
        weight
            * c.appearance.clamp(0.0, 1.0)
            * motion
            * self.continuity(frame, c.x, c.y)
            * self.size_continuity(c)
    }

    /// Picks the most probable hand among `statics`, falling back to `motion`.
    pub fn fuse(
        &mut self,
        frame: u64,
        statics: &[Candidate],
        motion: Option<Candidate>,
    ) -> Option<Detection> {
        if self
            .last
            .is_some_and(|(f, _, _)| frame.saturating_sub(f) > self.track_timeout)
        {
            self.last = None;
        }
        // Acquisition needs motion: before anything is tracked, a static
        // candidate that has never moved is background (a wooden cabinet, a
        // portrait), however hand-coloured. Once tracking, a pausing hand stays.
        let acquiring = self.last.is_none();
        let best = statics
            .iter()
            .filter(|c| !acquiring || c.motion >= self.acquire_motion)
            .map(|c| (self.score(frame, c), *c))
            .max_by(|a, b| a.0.total_cmp(&b.0));
        // The derivative detector alone only locates a moving region coarsely:
        // it may carry a track over static-detector misses, not start one.
        let pick = match (best, motion) {
            (Some(b), _) => Some(b),
            (None, Some(m)) if !acquiring => Some((self.score(frame, &m), m)),
            _ => None,
        };
        let (score, c) = pick?;
        if score.is_nan() || score < self.min_confidence {
            return None;
        }
        self.last = Some((frame, c.x, c.y));
        if c.source != Source::Motion {
            // Smoothed, so one odd blob shape does not reset the expectation.
            self.last_radius = if self.last_radius > 0.0 {
                0.7 * self.last_radius + 0.3 * c.radius
            } else {
                c.radius
            };
        }
        Some(Detection {
            x: c.x,
            y: c.y,
            radius: c.radius,
            confidence: score.min(1.0),
            source: c.source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(source: Source, x: f64, y: f64, appearance: f64, motion: f64) -> Candidate {
        Candidate {
            source,
            x,
            y,
            radius: 10.0,
            appearance,
            motion,
        }
    }

    #[test]
    fn moving_skin_beats_static_skin() {
        let mut f = Fusion::new(640.0, 480.0);
        let hand = cand(Source::Skin, 100.0, 200.0, 0.8, 0.9);
        let face = cand(Source::Skin, 400.0, 100.0, 0.8, 0.0);
        let d = f.fuse(0, &[face, hand], None).unwrap();
        assert_eq!((d.x, d.y), (100.0, 200.0));
    }

    #[test]
    fn static_skin_is_not_acquired_but_a_pausing_hand_is_kept() {
        let mut f = Fusion::new(640.0, 480.0);
        let cabinet = cand(Source::Skin, 500.0, 300.0, 1.0, 0.0);
        assert!(f.fuse(0, &[cabinet], None).is_none());
        let hand = cand(Source::Skin, 100.0, 200.0, 0.8, 0.6);
        assert_eq!(f.fuse(1, &[cabinet, hand], None).unwrap().x, 100.0);
        let paused = cand(Source::Skin, 101.0, 200.0, 0.8, 0.0);
        assert_eq!(f.fuse(2, &[paused], None).unwrap().x, 101.0);
    }

    #[test]
    fn a_much_larger_blob_nearby_does_not_take_over() {
        let mut f = Fusion::new(640.0, 480.0);
        f.fuse(0, &[cand(Source::Skin, 300.0, 300.0, 1.0, 0.8)], None)
            .unwrap();
        let hand = cand(Source::Skin, 310.0, 300.0, 0.9, 0.5);
        let cabinet = Candidate {
            radius: 40.0,
            ..cand(Source::Skin, 340.0, 330.0, 1.0, 0.6)
        };
        assert_eq!(f.fuse(1, &[cabinet, hand], None).unwrap().x, 310.0);
    }

    #[test]
    fn continuity_keeps_a_pausing_hand() {
        let mut f = Fusion::new(640.0, 480.0);
        f.fuse(0, &[cand(Source::Skin, 100.0, 200.0, 0.8, 0.9)], None);
        // Both still now; the one near the last location wins.
        let near = cand(Source::Skin, 105.0, 203.0, 0.6, 0.0);
        let far = cand(Source::Skin, 500.0, 50.0, 0.8, 0.0);
        let d = f.fuse(1, &[far, near], None).unwrap();
        assert_eq!(d.x, 105.0);
    }

    #[test]
    fn motion_only_fallback_has_lower_confidence() {
        let mut f = Fusion::new(640.0, 480.0);
        let m = cand(Source::Motion, 300.0, 300.0, 1.0, 1.0);
        // Motion alone does not start a track...
        assert!(f.fuse(0, &[], Some(m)).is_none());
        f.fuse(0, &[cand(Source::Skin, 290.0, 300.0, 1.0, 1.0)], None)
            .unwrap();
        // ...but carries one over a static miss.
        let d = f.fuse(1, &[], Some(m)).unwrap();
        assert_eq!(d.source, Source::Motion);
        let s = f
            .fuse(2, &[cand(Source::Skin, 300.0, 300.0, 1.0, 1.0)], None)
            .unwrap();
        assert!(d.confidence < s.confidence);
    }

    #[test]
    fn a_lost_track_is_forgotten() {
        let mut f = Fusion::new(640.0, 480.0);
        let big = Candidate {
            radius: 60.0,
            ..cand(Source::Skin, 600.0, 450.0, 1.0, 1.0)
        };
        f.fuse(0, &[big], None).unwrap();
        // A small, faint hand far from the lost track.
        let hand = cand(Source::Skin, 60.0, 60.0, 0.35, 0.4);
        assert!(f.fuse(2, &[hand], None).is_none(), "the track still counts");
        let d = f.fuse(2 + f.track_timeout, &[hand], None).unwrap();
        assert_eq!((d.x, d.y), (60.0, 60.0));
    }

    #[test]
    fn nothing_gives_none_and_nan_is_not_a_hand() {
        let mut f = Fusion::new(640.0, 480.0);
        assert!(f.fuse(0, &[], None).is_none());
        assert!(f
            .fuse(0, &[cand(Source::Skin, 1.0, 1.0, f64::NAN, 0.5)], None)
            .is_none());
    }
}
