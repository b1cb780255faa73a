//! A model-free run that the landmark network contradicts.
//!
//! Link distances cannot tell a run of wrong detections at the start or end
//! of a recording from the hand really being there (see [`super`]): it
//! never returns. The detectors can. While the landmark network has no hand
//! (it is entering the frame, blurred, half cut off), the model-free
//! candidates carry the track, and they may follow something else: on
//! temuge_cam0_test the skin detector follows the forearm for the 8 frames
//! before the network finds the hand at the frame's edge, 5 palm radii away.
//! The same at the end, when the hand leaves: the network loses it and the
//! skin detector goes back to the forearm.
//!
//! A network hand and a model-free detection next to it in time (within
//! [`Reacquire::max_gap`] frames) contradict each other when the later one
//! lies more than [`Reacquire::radii`] of the network's palm radius from
//! where the track through the two detections before it was heading (the
//! forecast spares a fast hand the network loses for one frame). The
//! detection that forecast starts from is one this rule kept, and none
//! after a restart: a rejected run was something else, and a forecast from
//! it to the network's hand (temuge_cam0_test at three times the speed:
//! from the forearm to the hand entering, 90 px a frame) would take the
//! hand's next model-free detection for a departure. Then:
//!
//! * batch ([`Reacquire::reject`]): a run the network's next hand
//!   contradicts is rejected whole, back to the network's previous hand or
//!   the start, and a run that contradicts the network's last hand is
//!   rejected for up to [`Reacquire::max_frames`] frames (the network may
//!   not come back; after that the model-free detectors carry the track).
//!   The spline starts, resumes or ends at the network's hand instead of
//!   gliding to the forearm (temuge_cam0_test: 6.9 % of the diagonal off at
//!   the first hand frame, 5.4 % at the last);
//! * live ([`OnlineReacquire::judge`]): a run that sets off from the
//!   network's hand is rejected as in batch (the arm holds); a run already
//!   sent as commands cannot be taken back, so the network's hand that
//!   contradicts it restarts the track: the link filter and the smoother
//!   forget their windows and the command goes to the hand at once (at the
//!   joint limiter's speed).
//!
//! A network hand whose palm centre lies outside the frame is leaving it:
//! the network reports the centre from the landmarks it still sees, and a
//! model-free detector can only find what remains inside. A model-free run
//! that follows such a hand (within [`Reacquire::max_gap`] frames) is
//! therefore treated as one that sets off from it, whatever the distance (huytung_1hand: the fist
//! leaves at the left edge, the network puts its centre 50 px outside, and
//! the skin detector's blob at the edge, 80 px away inside, was 8 % of the
//! diagonal off the reference for the clip's last four frames). Only while
//! the rule is on ([`Reacquire::radii`] > 0).
//!
//! The skin detector's palm point lies up to about 1.4 palm radii from the
//! network's palm centre on the dev clips, so the default of 3 radii leaves
//! an ordinary hand-over from one detector to the other alone.

/// When the network's hand and a model-free detection next to it in time
/// cannot be the same hand.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reacquire {
    /// Farther apart than this many of the network's palm radius per frame
    /// between them (0 disables the rule).
    pub radii: f64,
    /// At most this many frames apart (detections further apart in time
    /// are not judged: the hand moves meanwhile).
    pub max_gap: u64,
    /// A model-free run that sets off from the network's last hand is
    /// rejected for at most this many frames; after that the model-free
    /// detectors carry the track again (the network may not come back).
    pub max_frames: u64,
}

impl Default for Reacquire {
    fn default() -> Self {
        Self {
            radii: 3.0,
            max_gap: 3,
            max_frames: 15,
        }
    }
}

/// One detection as the rule sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Seen {
    pub frame: u64,
    pub point: [f64; 2],
    /// Palm radius, same unit as `point`.
    pub radius: f64,
    /// Whether the landmark network found it (else a model-free detector).
    pub network: bool,
    /// Whether `point` lies outside the frame (a network hand leaving it;
    /// see [`Seen::new`]).
    pub off_frame: bool,
}

impl Seen {
    /// A detection at `point` of a frame of `size` (width, height) pixels;
    /// a size that is not positive (unknown) puts no point off the frame.
    pub fn new(frame: u64, point: [f64; 2], radius: f64, network: bool, size: [f64; 2]) -> Self {
        let known = size.iter().all(|&n| n > 0.0 && n.is_finite());
        let inside = |v: f64, n: f64| (0.0..n).contains(&v);
        Self {
            frame,
            point,
            radius,
            network,
            off_frame: known && !(inside(point[0], size[0]) && inside(point[1], size[1])),
        }
    }
}

impl Reacquire {
    /// Whether `a` and the later `b`, one the network's hand and the other
    /// a model-free detection, contradict each other: `b` lies farther than
    /// [`radii`](Self::radii) of the network's palm radius from where the
    /// track through `before` and `a` (the two detections the stream used
    /// last) would be at `b`'s frame. The forecast keeps a fast hand that
    /// the network loses for a frame from contradicting the model-free
    /// detection that carries it (the synthetic wave moves two palm radii a
    /// frame).
    pub fn contradicts(&self, before: Option<&Seen>, a: &Seen, b: &Seen) -> bool {
        if !self.judges(a, b) {
            return false;
        }
        let gap = b.frame - a.frame;
        let velocity = before
            .filter(|p| p.frame < a.frame && a.frame - p.frame <= self.max_gap)
            .map_or([0.0, 0.0], |p| {
                let dt = (a.frame - p.frame) as f64;
                [
                    (a.point[0] - p.point[0]) / dt,
                    (a.point[1] - p.point[1]) / dt,
                ]
            });
        let at = [
            a.point[0] + velocity[0] * gap as f64,
            a.point[1] + velocity[1] * gap as f64,
        ];
        let radius = if a.network { a.radius } else { b.radius };
        (b.point[0] - at[0]).hypot(b.point[1] - at[1]) > self.radii * radius
    }

    /// Whether the rule has anything to say of `a` and the later `b`: it is
    /// on, one of them is the network's hand and the other not, and they are
    /// at most [`max_gap`](Self::max_gap) frames apart.
    fn judges(&self, a: &Seen, b: &Seen) -> bool {
        self.radii > 0.0
            && a.network != b.network
            && b.frame > a.frame
            && b.frame - a.frame <= self.max_gap
    }

    /// Whether the model-free `b` sets off from the network's hand `a` (the
    /// detection before it): it contradicts `a`, or `a` had left the frame
    /// ([`Seen::off_frame`]).
    fn departs(&self, before: Option<&Seen>, a: &Seen, b: &Seen) -> bool {
        a.network && ((a.off_frame && self.judges(a, b)) || self.contradicts(before, a, b))
    }

    /// Keep flags for `seen` (in frame order): false for every model-free
    /// detection of a run that the network's next hand contradicts, and for
    /// the first [`max_frames`](Self::max_frames) frames of a run that sets
    /// off from the network's last hand (contradicts it, or follows it out
    /// of the frame).
    pub fn reject(&self, seen: &[Seen]) -> Vec<bool> {
        let mut keep = vec![true; seen.len()];
        // The detection the forecast through `seen[i]` starts from: the
        // last one kept before it, within `max_gap` frames (a rejected one
        // was something else; live never uses it), and none when `seen[i]`
        // is a network hand that just rejected the run it ended (live, that
        // restart forgets the run).
        let before = |i: usize, keep: &[bool], restarted: Option<usize>| {
            let a = &seen[i];
            (restarted != Some(i))
                .then(|| {
                    seen[..i]
                        .iter()
                        .zip(&keep[..i])
                        .rev()
                        .take_while(|(p, _)| a.frame - p.frame <= self.max_gap)
                        .find(|(_, &k)| k)
                        .map(|(p, _)| p)
                })
                .flatten()
        };
        // Index of the first detection after the network's last hand.
        let mut run_start = 0;
        // Frame before which a run that set off from the network is rejected.
        let mut departed_until = None;
        // The network hand that last rejected a run still in use before it.
        let mut restarted = None;
        for i in 0..seen.len() {
            let s = &seen[i];
            if s.network {
                if i > 0 && self.contradicts(before(i - 1, &keep, restarted), &seen[i - 1], s) {
                    if keep[i - 1] {
                        restarted = Some(i);
                    }
                    keep[run_start..i].iter_mut().for_each(|k| *k = false);
                }
                run_start = i + 1;
                departed_until = None;
                continue;
            }
            if i > 0 && self.departs(before(i - 1, &keep, restarted), &seen[i - 1], s) {
                departed_until = Some(s.frame + self.max_frames);
            }
            if departed_until.is_some_and(|until| s.frame < until) {
                keep[i] = false;
            }
        }
        keep
    }
}

/// What the live rule says of one detection.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Nothing to say: the link filter decides.
    Pass,
    /// The network's hand restarts the track: the model-free run before it
    /// was something else.
    Restart,
    /// A model-free detection of a run that set off from the network's
    /// last hand: not this hand.
    Reject,
}

/// The rule on a live stream. It cannot take back the commands of a run
/// the network contradicts later, so that run's end restarts the track
/// instead; a run that sets off from the network's hand is rejected as in
/// batch.
#[derive(Clone, Debug, Default)]
pub struct OnlineReacquire {
    pub rule: Reacquire,
    /// The last detection the stream used (kept, or the network's), and
    /// the one before it, both since the last restart.
    last: Option<Seen>,
    before: Option<Seen>,
    departed_until: Option<u64>,
}

impl OnlineReacquire {
    /// The rule on a stream. Fails for a `radii` that is negative or not
    /// finite (0 disables the rule).
    pub fn new(rule: Reacquire) -> Result<Self, super::OutlierError> {
        if !(rule.radii >= 0.0 && rule.radii.is_finite()) {
            return Err(super::OutlierError::InvalidReacquireRadii(rule.radii));
        }
        Ok(Self {
            rule,
            ..Self::default()
        })
    }

    /// Judges a detection before the link filter does.
    pub fn judge(&mut self, seen: &Seen) -> Verdict {
        let last = self.last.filter(|l| l.frame < seen.frame);
        let contradicts = |l: &Seen| self.rule.contradicts(self.before.as_ref(), l, seen);
        if seen.network {
            self.departed_until = None;
            return if last.as_ref().is_some_and(contradicts) {
                // That run was something else: the track restarts here, and
                // no forecast runs through it.
                self.last = None;
                self.before = None;
                Verdict::Restart
            } else {
                Verdict::Pass
            };
        }
        // Rejected detections are not used, so the rest of the run is
        // compared with the network's hand too: only its first starts it.
        if self.departed_until.is_none()
            && last
                .as_ref()
                .is_some_and(|l| self.rule.departs(self.before.as_ref(), l, seen))
        {
            self.departed_until = Some(seen.frame + self.rule.max_frames);
        }
        match self.departed_until {
            Some(until) if seen.frame < until => Verdict::Reject,
            _ => Verdict::Pass,
        }
    }

    /// Records a detection the stream used (the network's hand, or a
    /// model-free one the link filter kept): the next judgement is made
    /// against it and the one before (since the last restart).
    pub fn used(&mut self, seen: Seen) {
        self.before = self.last.replace(seen);
    }

    /// Forgets everything (a new demonstration).
    pub fn reset(&mut self) {
        self.last = None;
        self.before = None;
        self.departed_until = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seen(frame: u64, x: f64, network: bool) -> Seen {
        Seen {
            frame,
            point: [x, 100.0],
            radius: 20.0,
            network,
            off_frame: false,
        }
    }

    /// A skin run on the forearm, then the network's hand 5 radii away.
    fn forearm_then_hand() -> Vec<Seen> {
        let mut v: Vec<Seen> = (0..8).map(|f| seen(f, 200.0 + f as f64, false)).collect();
        v.extend((8..20).map(|f| seen(f, 300.0 + f as f64, true)));
        v
    }

    #[test]
    fn a_run_the_network_contradicts_is_rejected_whole() {
        let keep = Reacquire::default().reject(&forearm_then_hand());
        assert!(keep[..8].iter().all(|k| !k), "{keep:?}");
        assert!(keep[8..].iter().all(|&k| k), "{keep:?}");
    }

    #[test]
    fn a_hand_over_near_the_run_keeps_it() {
        // The skin palm point is off the network's by about a radius.
        let mut v: Vec<Seen> = (0..8).map(|f| seen(f, 200.0 + f as f64, false)).collect();
        v.extend((8..20).map(|f| seen(f, 230.0 + f as f64, true)));
        assert!(Reacquire::default().reject(&v).iter().all(|&k| k));
    }

    #[test]
    fn only_the_run_since_the_networks_last_hand_goes() {
        // Network, lost for 4 frames (skin elsewhere), network again far
        // from the skin run but where it was.
        let mut v: Vec<Seen> = (0..5).map(|f| seen(f, 300.0, true)).collect();
        v.extend((5..9).map(|f| seen(f, 150.0, false)));
        v.extend((9..12).map(|f| seen(f, 300.0, true)));
        let keep = Reacquire::default().reject(&v);
        assert_eq!(
            keep,
            [vec![true; 5], vec![false; 4], vec![true; 3]].concat()
        );
    }

    #[test]
    fn a_run_that_ended_long_before_is_not_judged() {
        let mut v: Vec<Seen> = (0..8).map(|f| seen(f, 200.0, false)).collect();
        v.push(seen(8 + Reacquire::default().max_gap, 400.0, true));
        assert!(Reacquire::default().reject(&v).iter().all(|&k| k));
        v.last_mut().unwrap().frame -= 1;
        assert!(Reacquire::default().reject(&v)[..8].iter().all(|&k| !k));
    }

    #[test]
    fn a_negative_or_infinite_distance_is_an_error() {
        for radii in [-1.0, f64::NAN, f64::INFINITY] {
            let rule = Reacquire {
                radii,
                ..Reacquire::default()
            };
            assert!(OnlineReacquire::new(rule).is_err(), "{radii}");
        }
    }

    #[test]
    fn zero_radii_disables_the_rule() {
        let rule = Reacquire {
            radii: 0.0,
            ..Reacquire::default()
        };
        assert!(rule.reject(&forearm_then_hand()).iter().all(|&k| k));
    }

    /// The live rule over `v`, with every detection it passes used.
    fn live(v: &[Seen]) -> Vec<Verdict> {
        let mut live = OnlineReacquire::new(Reacquire::default()).unwrap();
        v.iter()
            .map(|s| {
                let verdict = live.judge(s);
                if verdict != Verdict::Reject {
                    live.used(*s);
                }
                verdict
            })
            .collect()
    }

    #[test]
    fn a_run_that_sets_off_from_the_network_is_rejected_for_a_while() {
        // The hand leaves: the network's last hand, then skin on the forearm.
        let mut v: Vec<Seen> = (0..10).map(|f| seen(f, 300.0 + f as f64, true)).collect();
        v.extend((10..40).map(|f| seen(f, 150.0, false)));
        let keep = Reacquire::default().reject(&v);
        let until = 10 + Reacquire::default().max_frames as usize;
        assert!(keep[..10].iter().all(|&k| k));
        assert!(keep[10..until].iter().all(|k| !k), "{keep:?}");
        assert!(keep[until..].iter().all(|&k| k), "{keep:?}");
        // A hand-over near the network's hand is no departure.
        let mut near = v.clone();
        near[10..].iter_mut().for_each(|s| s.point[0] = 320.0);
        assert!(Reacquire::default().reject(&near).iter().all(|&k| k));
    }

    #[test]
    fn a_run_after_the_network_saw_the_hand_leave_the_frame_is_rejected() {
        // The network's last hand lies past the left edge (x < 0) of a
        // 640-px frame; the skin run that follows sits just inside the edge,
        // near enough not to contradict it by distance alone.
        let size = [640.0, 480.0];
        let mut v: Vec<Seen> = (0..10)
            .map(|f| Seen::new(f, [40.0 - 5.0 * f as f64, 100.0], 20.0, true, size))
            .collect();
        v.extend((10..14).map(|f| Seen::new(f, [5.0, 100.0], 20.0, false, size)));
        assert!(v[9].off_frame && !v[10].off_frame);
        assert!(!Reacquire::default().contradicts(Some(&v[8]), &v[9], &v[10]));
        let keep = Reacquire::default().reject(&v);
        assert_eq!(keep, [vec![true; 10], vec![false; 4]].concat());
        assert!(live(&v)[10..].iter().all(|&x| x == Verdict::Reject));
        // The same run after a hand still inside the frame stays.
        let mut inside = v.clone();
        inside[..10].iter_mut().for_each(|s| {
            s.point[0] += 60.0;
            s.off_frame = false;
        });
        assert!(Reacquire::default().reject(&inside).iter().all(|&k| k));
        assert!(live(&inside).iter().all(|&x| x == Verdict::Pass));
        // A frame of unknown size puts nothing off it.
        let unknown = Seen::new(0, [-5.0, 100.0], 20.0, true, [0.0, 0.0]);
        assert!(!unknown.off_frame);
        // And with the rule off, nothing is rejected.
        let off = Reacquire {
            radii: 0.0,
            ..Reacquire::default()
        };
        assert!(off.reject(&v).iter().all(|&k| k));
    }

    #[test]
    fn no_forecast_runs_through_a_run_the_network_contradicted() {
        // Skin on the forearm, then the network's hand far from it (the run
        // is rejected), then the hand moving on fast: a skin detection 2
        // radii along (the network lost it for a frame) and the network
        // again. A forecast through the forearm's last point and the hand
        // would put the hand 10 radii a frame further on and take that skin
        // detection for a departure.
        let mut v: Vec<Seen> = (0..3).map(|f| seen(f, 200.0, false)).collect();
        v.extend([
            seen(3, 400.0, true),
            seen(4, 360.0, false),
            seen(5, 330.0, true),
        ]);
        assert!(Reacquire::default().contradicts(Some(&v[2]), &v[3], &v[4]));
        assert!(!Reacquire::default().contradicts(None, &v[3], &v[4]));
        let keep = Reacquire::default().reject(&v);
        assert_eq!(keep, [false, false, false, true, true, true]);
        let verdicts = live(&v);
        assert_eq!(verdicts[3], Verdict::Restart);
        assert!(
            verdicts[4..].iter().all(|&x| x == Verdict::Pass),
            "{verdicts:?}"
        );
    }

    #[test]
    fn after_a_departure_the_forecast_starts_from_the_last_kept_detection() {
        // A fast hand (40 px a frame, radius 20): the network, a stray skin
        // blob it contradicts (a departure, rejected), the network on the
        // track again, and a skin detection 30 px from the track's forecast
        // through the two network hands. Without a forecast it would lie
        // 70 px (3.5 radii) from the last hand and count as a departure.
        let v = [
            seen(0, 100.0, true),
            seen(1, 140.0, true),
            seen(2, 100.0, false),
            seen(3, 220.0, true),
            seen(4, 290.0, false),
        ];
        let keep = Reacquire::default().reject(&v);
        assert_eq!(keep, [true, true, false, true, true]);
        assert_eq!(
            live(&v),
            [
                Verdict::Pass,
                Verdict::Pass,
                Verdict::Reject,
                Verdict::Pass,
                Verdict::Pass
            ]
        );
    }

    #[test]
    fn a_fast_hand_the_network_loses_for_a_frame_is_forecast() {
        // Two radii a frame: the skin detection one frame on is 4.25 radii
        // from the network's last hand, a quarter of a radius from the
        // track's forecast.
        let v = [
            seen(0, 300.0, true),
            seen(1, 340.0, true),
            seen(2, 385.0, false),
            seen(3, 420.0, true),
        ];
        assert!(Reacquire::default().reject(&v).iter().all(|&k| k));
        assert_eq!(live(&v), vec![Verdict::Pass; 4]);
        // The same detection with a still hand is elsewhere.
        let still = [
            seen(0, 340.0, true),
            seen(1, 340.0, true),
            seen(2, 425.0, false),
        ];
        assert!(!Reacquire::default().reject(&still)[2]);
    }

    #[test]
    fn live_restarts_once_at_the_contradicting_hand() {
        let verdicts = live(&forearm_then_hand());
        let expected: Vec<Verdict> = (0..20)
            .map(|f| {
                if f == 8 {
                    Verdict::Restart
                } else {
                    Verdict::Pass
                }
            })
            .collect();
        assert_eq!(verdicts, expected);
    }

    #[test]
    fn live_and_batch_judge_the_same_detections() {
        // Skin on the forearm, the network's hand, skin elsewhere when the
        // network loses it, the network again, then skin elsewhere for good.
        let mut v = forearm_then_hand();
        v.extend((20..24).map(|f| seen(f, 100.0, false)));
        v.extend((24..30).map(|f| seen(f, 320.0, true)));
        v.extend((30..60).map(|f| seen(f, 100.0, false)));
        let keep = Reacquire::default().reject(&v);
        let rejected: Vec<u64> = v
            .iter()
            .zip(&keep)
            .filter(|(_, &k)| !k)
            .map(|(s, _)| s.frame)
            .collect();
        let expected: Vec<u64> = (0..8).chain(20..24).chain(30..45).collect();
        assert_eq!(rejected, expected);
        // Live cannot take back the forearm's commands: it restarts at the
        // network's hand instead; the rest it rejects as batch does.
        let verdicts = live(&v);
        let at = |want: Verdict| -> Vec<u64> {
            v.iter()
                .zip(&verdicts)
                .filter(|(_, &x)| x == want)
                .map(|(s, _)| s.frame)
                .collect()
        };
        assert_eq!(at(Verdict::Restart), vec![8]);
        assert_eq!(at(Verdict::Reject), expected[8..].to_vec());
    }
}
