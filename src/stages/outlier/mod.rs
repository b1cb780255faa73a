//! Stage 3: rejecting far-off detections by link distance.
//!
//! The hand detector makes two kinds of mistakes. *Near misses* (a box a few
//! pixels off centre) are left to the smoothing spline of stage 4. *Far-off*
//! detections (the detector briefly locks onto a face, a lamp, a door frame)
//! would drag the spline towards them, so they are removed first.
//!
//! Following the paper, the detections are treated as a piecewise-linear path
//! in time order; each segment between consecutive points is a *link* and its
//! length the *link distance*. A far-off detection makes unusually long links,
//! and the paper discards "the detection points associated with a link
//! distance greater than twice the standard deviation". This module makes that
//! precise:
//!
//! * **Which statistic.** A link is *long* when its distance exceeds a
//!   threshold τ computed over all current links:
//!   - [`Statistic::MeanStd`] (the literal reading): τ = mean(d) + k·std(d),
//!     population standard deviation. The deviation is taken about the mean
//!     because a bare "d > 2σ" would flag most links of any steadily moving
//!     hand, whose links are long but alike.
//!   - [`Statistic::MedianMad`] (robust): τ = median(d) + k·1.4826·MAD(d),
//!     MAD the median absolute deviation from the median (1.4826 makes it
//!     estimate σ for Gaussian data). Unlike the mean and std it is not
//!     inflated by the very outliers it is meant to find. When more than half
//!     the links are identical (MAD = 0, e.g. a still hand at integer pixels)
//!     the mean absolute deviation from the median, × √(π/2), is used instead.
//!
//!   k defaults to 2. Degenerate statistics reject nothing: with fewer than
//!   three links, or when all links are (numerically) equal, there is no
//!   meaningful spread to exceed. An optional floor
//!   [`min_distance`](LinkDistanceFilter::min_distance) (default 0) keeps
//!   links no longer than it from ever counting as long.
//! * **Gaps.** With [`per_frame`](LinkDistanceFilter::per_frame) (default)
//!   a link's length is divided by its frame gap, i.e. it is a speed in
//!   pixels per frame: a detection after ten missed frames may legitimately
//!   be ten links' worth away. (The paper had no gaps to consider.)
//! * **Which points a long link condemns.** Links join consecutive *kept*
//!   detections. Several tests below ask whether a point is *off course*:
//!   how far it lies from where the hand would be at its frame if it went
//!   straight between two other detections; a displacement, compared with τ
//!   as one link's (with `per_frame`, one frame's) worth. A point is
//!   rejected when
//!   1. **spike:** it is interior, *both* its links are long, and the link
//!      that skips it would not be. One wrong detection makes a long link in
//!      and a long link out; the skip test spares a point whose long links
//!      are just the hand moving fast, and the neighbour of a spike;
//!   2. **end point:** it is the first or last point, its single link is
//!      long, its neighbour's other link is not (else the neighbour may be
//!      the spike, and a later pass decides), and it does not continue the
//!      motion: it lies farther than τ (per frame of its gap, with
//!      `per_frame`) from the straight-line extrapolation of its two
//!      neighbours. A hand moving fast at the start or end makes long end
//!      links too, but in line with the links next to them;
//!   3. **spike beside a gap:** as 1, except that a link across missed
//!      frames may look ordinary (per frame, a far-off detection's distance
//!      is diluted by the gap): such a link counts as long when the point is
//!      off course from its neighbours by more than τ. At least one link
//!      must be long, and of two adjacent candidates only the farther off
//!      course is taken (its neighbour is off the line that ends at it);
//!   4. **run:** a long link out of point `a` is followed, within at most
//!      [`max_run`](LinkDistanceFilter::max_run) points (default 5), by a
//!      long link into a point `b` back in `a`'s neighbourhood (the link
//!      `a`→`b` would not be long, and `b`'s next link is not long: `b` is no
//!      spike itself), and every point in between is off course from `a`→`b`
//!      by more than τ. Then those points, the shorter side of the jump and
//!      return, are rejected. This catches several consecutive wrong
//!      detections (the detector locked onto a face for a few frames), whose
//!      inner links are short and escape rule 1; the off-course test keeps
//!      two chance long links in noise from taking the points between them.
//! * **Iteration.** Rejections change the links (a removed spike's two long
//!   links become one ordinary link) and the statistic, so the rules are
//!   re-applied, the statistic recomputed over the remaining links each
//!   pass. Rules 3 and 4 are only tried in a pass where the ones before
//!   them found nothing, so that plain spikes are gone first and neither inflate
//!   the statistic nor pose as a run's jump or a gap spike's line. Passes
//!   stop when one changes nothing, or after
//!   [`max_iterations`](LinkDistanceFilter::max_iterations) (default 10).
//!
//! What link distances cannot see: a run of wrong detections at the very
//! start or end of a recording, which never returns, looks exactly like the
//! hand really moving there; only a single wrong end point is caught (with
//! the landmark network, [`reacquire`] catches a model-free run its hand
//! contradicts, which is how such runs arise there). And
//! where the hand moves faster than τ, ordinary links are long themselves,
//! so a run there can hide in the motion (with `MedianMad`, whose τ is
//! tighter, this missed about 1 % of simulated face-lock runs on a fast
//! waving path; with `MeanStd` none).
//!
//! On clean data (no far-off detections) the rules still fire on the noise
//! tail. For a still hand with Gaussian jitter (k = 2) a point whose own
//! noise is large makes both its links long, and each pass's statistic,
//! computed without the previous pass's extremes, is a little tighter: in
//! simulation about 1 % of the points are dropped on average, at worst about
//! 6 % of a 300-point recording, with either statistic. A moving hand loses
//! almost none, because jitter along the motion lengthens one link and
//! shortens the other. Such losses cost the spline nothing (it has plenty of
//! neighbours).
//!
//! [`OnlineLinkFilter`] is the causal counterpart for the live pipeline: it
//! decides each detection as it arrives, from its link to the last accepted
//! detection, against the statistic of a sliding window of recent accepted
//! links.

pub mod node;
pub mod reacquire;

use thiserror::Error;

/// Which centre and spread define the long-link threshold τ = centre + k·spread
/// (`mean_std` in pipeline files, `mean-std` on the command line).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Statistic {
    /// τ = mean(d) + k·std(d) with the population standard deviation: the
    /// paper's literal reading.
    #[default]
    #[value(help = "mean + k·σ of the link distances (the paper's literal rule)")]
    MeanStd,
    /// τ = median(d) + k·1.4826·MAD(d): robust to the outliers themselves.
    #[value(help = "median + k·1.4826·MAD (robust)")]
    MedianMad,
}

/// Why detections could not be filtered.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum OutlierError {
    /// `frames` and `points` differ in length.
    #[error("{frames} frame indices but {points} points")]
    LengthMismatch {
        /// Length of `frames`.
        frames: usize,
        /// Length of `points`.
        points: usize,
    },
    /// Frame indices must be strictly increasing.
    #[error(
        "frame indices must be strictly increasing: frames[{index}] = {current} follows {previous}"
    )]
    FramesNotIncreasing {
        /// Index of the first frame not after its predecessor.
        index: usize,
        /// `frames[index − 1]`.
        previous: u64,
        /// `frames[index]`.
        current: u64,
    },
    /// A detection has a NaN or infinite coordinate.
    #[error("point {index} is not finite: {point:?}")]
    NonFinitePoint {
        /// Index of the point.
        index: usize,
        /// The point.
        point: [f64; 2],
    },
    /// k must be positive and finite.
    #[error("threshold multiplier k must be positive and finite, got {0}")]
    InvalidK(f64),
    /// The link floor must be non-negative and finite.
    #[error("min_distance must be non-negative and finite, got {0}")]
    InvalidMinDistance(f64),
    /// The size floor must be non-negative and finite.
    #[error("min_radii must be non-negative and finite, got {0}")]
    InvalidMinRadii(f64),
    /// The re-acquisition distance must be non-negative and finite.
    #[error("reacquire_radii must be non-negative and finite (0 disables it), got {0}")]
    InvalidReacquireRadii(f64),
}

/// 1 / Φ⁻¹(3/4): scales the MAD to estimate σ of Gaussian data.
const MAD_TO_SIGMA: f64 = 1.4826;
/// √(π/2): scales the mean absolute deviation to estimate σ of Gaussian data.
const MEAN_ABS_TO_SIGMA: f64 = 1.253_314_137_315_500_3;
/// A spread at or below this fraction of the centre counts as "all links equal"
/// (exactly equal links can differ in the last bits after the square root).
const DEGENERATE_SPREAD: f64 = 1e-9;

fn validate_params(k: f64, min_distance: f64) -> Result<(), OutlierError> {
    if !(k > 0.0 && k.is_finite()) {
        return Err(OutlierError::InvalidK(k));
    }
    if !(min_distance >= 0.0 && min_distance.is_finite()) {
        return Err(OutlierError::InvalidMinDistance(min_distance));
    }
    Ok(())
}

/// The median of `v`, reordering it. `v` must not be empty.
fn median_in_place(v: &mut [f64]) -> f64 {
    let (mid, odd) = (v.len() / 2, v.len() % 2 == 1);
    let (left, &mut upper, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    if odd {
        upper
    } else {
        // The other middle value is the largest of the lower half.
        let lower = left.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lower + upper)
    }
}

/// The long-link threshold over `d`, or `None` when the statistic is
/// degenerate (fewer than three links, or no spread). `scratch` is reused
/// storage for the robust statistic.
fn threshold(statistic: Statistic, k: f64, d: &[f64], scratch: &mut Vec<f64>) -> Option<f64> {
    if d.len() < 3 {
        return None;
    }
    let n = d.len() as f64;
    let (centre, spread) = match statistic {
        Statistic::MeanStd => {
            let mean = d.iter().sum::<f64>() / n;
            let var = d.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
            (mean, var.sqrt())
        }
        Statistic::MedianMad => {
            scratch.clear();
            scratch.extend_from_slice(d);
            let median = median_in_place(scratch);
            scratch.iter_mut().for_each(|x| *x = (*x - median).abs());
            let mad = median_in_place(scratch);
            let spread = if mad > DEGENERATE_SPREAD * median {
                MAD_TO_SIGMA * mad
            } else {
                MEAN_ABS_TO_SIGMA * scratch.iter().sum::<f64>() / n
            };
            (median, spread)
        }
    };
    (spread > DEGENERATE_SPREAD * centre).then_some(centre + k * spread)
}

/// Length of the link from `a` to `b`, per frame of gap when `per_frame`.
#[inline]
fn link(per_frame: bool, fa: u64, a: [f64; 2], fb: u64, b: [f64; 2]) -> f64 {
    let d = (b[0] - a[0]).hypot(b[1] - a[1]);
    if per_frame {
        // Frames are strictly increasing, so the gap is at least 1.
        d / fb.abs_diff(fa) as f64
    } else {
        d
    }
}

/// Batch link-distance outlier rejection over a whole recording (offline).
#[derive(Debug, Clone, PartialEq)]
pub struct LinkDistanceFilter {
    /// Threshold multiplier (default 2, the paper's "twice").
    pub k: f64,
    /// Centre and spread of the threshold (default [`Statistic::MeanStd`]).
    pub statistic: Statistic,
    /// Divide each link by its frame gap (default true).
    pub per_frame: bool,
    /// Longest run of consecutive wrong detections rule 4 removes (default 5;
    /// 0 or 1 disables the rule, 1 being the spike rules' job).
    pub max_run: usize,
    /// Passes before giving up on a fixed point (default 10).
    pub max_iterations: usize,
    /// Links no longer than this never count as long (default 0), in pixels
    /// (per frame with `per_frame`). Guards quantised, nearly still data
    /// where the spread is tiny.
    pub min_distance: f64,
}

impl Default for LinkDistanceFilter {
    fn default() -> Self {
        Self {
            k: 2.0,
            statistic: Statistic::MeanStd,
            per_frame: true,
            max_run: 5,
            max_iterations: 10,
            min_distance: 0.0,
        }
    }
}

impl LinkDistanceFilter {
    /// A filter with the defaults and this statistic.
    pub fn new(statistic: Statistic) -> Self {
        Self {
            statistic,
            ..Self::default()
        }
    }

    /// Decides which detections to keep.
    ///
    /// `frames` are frame indices (strictly increasing), `points` the
    /// detections at those frames; returns kept flags, same length.
    pub fn reject(&self, frames: &[u64], points: &[[f64; 2]]) -> Result<Vec<bool>, OutlierError> {
        validate_params(self.k, self.min_distance)?;
        if frames.len() != points.len() {
            return Err(OutlierError::LengthMismatch {
                frames: frames.len(),
                points: points.len(),
            });
        }
        if let Some(i) = frames.windows(2).position(|f| f[1] <= f[0]) {
            return Err(OutlierError::FramesNotIncreasing {
                index: i + 1,
                previous: frames[i],
                current: frames[i + 1],
            });
        }
        if let Some((index, &point)) = points
            .iter()
            .enumerate()
            .find(|(_, p)| !(p[0].is_finite() && p[1].is_finite()))
        {
            return Err(OutlierError::NonFinitePoint { index, point });
        }

        let n = points.len();
        let mut kept = vec![true; n];
        let mut idx: Vec<usize> = Vec::with_capacity(n);
        let mut d: Vec<f64> = Vec::with_capacity(n);
        let mut long: Vec<bool> = Vec::with_capacity(n);
        let mut scratch = Vec::with_capacity(n);
        let mut dev: Vec<f64> = Vec::with_capacity(n);
        let link_of =
            |i: usize, j: usize| link(self.per_frame, frames[i], points[i], frames[j], points[j]);
        // How far detection s lies from where the hand would be at its frame
        // going straight from a to b: a displacement, compared with τ as
        // one link's worth (one frame's with per_frame).
        let off_course = |a: usize, s: usize, b: usize| {
            let u = (frames[s] - frames[a]) as f64 / (frames[b] - frames[a]) as f64;
            let (pa, pb, ps) = (points[a], points[b], points[s]);
            (ps[0] - (pa[0] + u * (pb[0] - pa[0]))).hypot(ps[1] - (pa[1] + u * (pb[1] - pa[1])))
        };
        // How far end point e lies from the straight-line extrapolation of
        // its neighbours n2 → n1 to its frame, per frame of its gap to n1
        // with per_frame (the error of a constant-velocity guess grows with it).
        let off_trend = |e: usize, n1: usize, n2: usize| {
            let (fe, f1, f2) = (frames[e] as f64, frames[n1] as f64, frames[n2] as f64);
            let u = (fe - f1) / (f1 - f2);
            let (pe, p1, p2) = (points[e], points[n1], points[n2]);
            let dev = (pe[0] - (p1[0] + u * (p1[0] - p2[0])))
                .hypot(pe[1] - (p1[1] + u * (p1[1] - p2[1])));
            if self.per_frame {
                dev / (fe - f1).abs()
            } else {
                dev
            }
        };

        for _ in 0..self.max_iterations {
            idx.clear();
            idx.extend((0..n).filter(|&i| kept[i]));
            d.clear();
            d.extend(idx.windows(2).map(|p| link_of(p[0], p[1])));
            let Some(tau) = threshold(self.statistic, self.k, &d, &mut scratch) else {
                break;
            };
            let tau = tau.max(self.min_distance);
            long.clear();
            long.extend(d.iter().map(|&x| x > tau));
            let m = idx.len(); // ≥ 4, since there are ≥ 3 links

            // All rules read this pass's links; `kept` is only written.
            let mut changed = false;
            // Clears a kept flag, telling whether it was set.
            let discard = |i: usize, kept: &mut [bool]| std::mem::replace(&mut kept[i], false);
            // Rule 1: spikes, i.e. detours: skipping the point must give an
            // ordinary link, or the long links may be real fast motion.
            for j in 1..m - 1 {
                if long[j - 1] && long[j] && link_of(idx[j - 1], idx[j + 1]) <= tau {
                    changed |= discard(idx[j], &mut kept);
                }
            }
            // Rule 2: end points, unless the neighbour may be the spike or the
            // end point just continues the motion of the two before it.
            if long[0] && !long[1] && off_trend(idx[0], idx[1], idx[2]) > tau {
                changed |= discard(idx[0], &mut kept);
            }
            if long[m - 2] && !long[m - 3] && off_trend(idx[m - 1], idx[m - 2], idx[m - 3]) > tau {
                changed |= discard(idx[m - 1], &mut kept);
            }
            // Rule 3: spikes beside gaps. Per frame, a far-off detection just
            // after (or before) missed frames has a diluted, ordinary-looking
            // link there; its distance from the path between its neighbours
            // stands in for that link. Only once plain spikes are gone (a
            // neighbour of one is far from a line that ends at it), and of two
            // adjacent candidates only the farther off course is taken.
            if !changed {
                dev.clear();
                dev.push(f64::NEG_INFINITY);
                dev.extend((1..m - 1).map(|j| {
                    let (p, i, q) = (idx[j - 1], idx[j], idx[j + 1]);
                    let (gap_in, gap_out) = (frames[i] - frames[p] > 1, frames[q] - frames[i] > 1);
                    // Each side long, or across a gap (where the off-course
                    // test decides), and at least one side really long.
                    let (side_in, side_out) = (long[j - 1] || gap_in, long[j] || gap_out);
                    let shape = side_in && side_out && (long[j - 1] || long[j]);
                    let off = if shape && link_of(p, q) <= tau {
                        off_course(p, i, q)
                    } else {
                        0.0
                    };
                    if off > tau {
                        off
                    } else {
                        f64::NEG_INFINITY
                    }
                }));
                dev.push(f64::NEG_INFINITY);
                for j in 1..m - 1 {
                    if dev[j] > dev[j - 1] && dev[j] >= dev[j + 1] {
                        changed |= discard(idx[j], &mut kept);
                    }
                }
            }
            // Rule 4: short runs that jump away and come back. Only once no
            // spikes are left, so that their long links neither inflate τ nor
            // pose as the jump out of or back into a run.
            let runs = if changed { 0..0 } else { 0..m - 1 };
            for j in runs.filter(|&j| long[j]) {
                let a = idx[j];
                for r in 2..=self.max_run {
                    let Some(&b) = idx.get(j + r + 1) else { break };
                    // b must be back on course: reachable from a, and not
                    // itself leaving again (then b is a spike, and the next
                    // pass, without it, judges this run afresh).
                    let settled = long.get(j + r + 1).is_none_or(|&l| !l);
                    if !long[j + r] || !settled || link_of(a, b) > tau {
                        continue;
                    }
                    let run = &idx[j + 1..=j + r];
                    if run.iter().all(|&s| off_course(a, s, b) > tau) {
                        for &s in run {
                            changed |= discard(s, &mut kept);
                        }
                        break;
                    }
                }
            }
            if !changed {
                break;
            }
        }
        Ok(kept)
    }
}

/// What [`OnlineLinkFilter::push`] decided about a detection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Use the detection.
    Accept,
    /// Treat the frame as having no detection.
    Reject,
}

/// Causal link-distance filter for the live pipeline.
///
/// Each detection is judged by its link to the last accepted detection (per
/// frame of gap, unless disabled) against the threshold of the same
/// [`Statistic`] over a sliding window of the last `window` links (default
/// [`DEFAULT_WINDOW`](Self::DEFAULT_WINDOW) = 30).
///
/// * The window holds the links of accepted detections, and for each
///   rejected one the threshold it exceeded (the link *winsorised* to τ).
///   Recording accepted links only would truncate the distribution at τ, so
///   every window would have a smaller spread than the last and the
///   threshold would ratchet down: on a still, noisy hand that rejected about
///   17 % of clean detections in simulation, against about 6 % with the
///   clipped values. Clipping keeps the tail's weight without letting a spike
///   inflate the statistic.
/// * Warm-up: until the window holds [`warmup`](Self::with_warmup) links
///   (default 5) every detection is accepted: there is no statistic yet. A
///   spike during warm-up is therefore let through.
/// * Recovery: a real jump (or a sudden fast move) looks like an outlier to a
///   window of slow links. After [`max_rejections`](Self::with_max_rejections)
///   consecutive rejections (default 5) the next detection is accepted
///   regardless and becomes the new anchor, so the filter follows the hand
///   to its new place instead of rejecting forever.
/// * Hand size: with [`push_sized`](Self::push_sized), a link no longer than
///   [`min_radii`](Self::with_min_radii) of the detection's own palm radius
///   (per frame of gap, like the link) is never long. After the hand has
///   rested, the window's spread is a few pixels and the first frames of a
///   fast move would look like a run of outliers: on akstheme_gesture (15
///   fps) the filter held the arm still through three onsets of 5 frames
///   each, 5.2 % of the diagonal behind the hand, then let it jump. A far-off
///   detection (a face, a lamp) lies several palm radii away.
/// * Invalid input (a non-finite point, or a frame not after the previous
///   push) is rejected without changing any state; call
///   [`reset`](Self::reset) when the frame counter restarts.
///
/// Unlike the batch filter it cannot see a detection's outgoing link, so one
/// long link is enough to reject: on clean data expect a few per cent of
/// detections rejected (in simulation with k = 2, about 3.5 % for a moving
/// hand and 6.5 % for a still one), which the live smoother absorbs as
/// missed frames.
///
/// The window is a fixed-capacity ring buffer allocated in `new`; `push`
/// does not allocate.
#[derive(Debug, Clone)]
pub struct OnlineLinkFilter {
    k: f64,
    statistic: Statistic,
    per_frame: bool,
    warmup: usize,
    max_rejections: usize,
    min_distance: f64,
    min_radii: f64,
    /// Ring buffer of link lengths (τ for rejections); `ring.len()` is the capacity.
    ring: Vec<f64>,
    head: usize,
    len: usize,
    /// Scratch for the robust statistic, same capacity as the ring.
    scratch: Vec<f64>,
    /// Last accepted detection.
    anchor: Option<(u64, [f64; 2])>,
    /// Frame of the last valid push, accepted or not.
    last_frame: Option<u64>,
    rejections: usize,
}

impl OnlineLinkFilter {
    /// Default sliding-window length, in links.
    pub const DEFAULT_WINDOW: usize = 30;

    /// A filter with threshold multiplier `k` over the last `window` links
    /// (at least 3 are kept, the minimum for a statistic). Fails only for a
    /// `k` that is not positive and finite.
    pub fn new(k: f64, statistic: Statistic, window: usize) -> Result<Self, OutlierError> {
        validate_params(k, 0.0)?;
        let window = window.max(3);
        Ok(Self {
            k,
            statistic,
            per_frame: true,
            warmup: 5.min(window),
            max_rejections: 5,
            min_distance: 0.0,
            min_radii: 0.0,
            ring: vec![0.0; window],
            head: 0,
            len: 0,
            scratch: Vec::with_capacity(window),
            anchor: None,
            last_frame: None,
            rejections: 0,
        })
    }

    /// Links needed in the window before anything is rejected (clamped to
    /// 3..=window).
    pub fn with_warmup(mut self, links: usize) -> Self {
        self.warmup = links.clamp(3, self.ring.len());
        self
    }

    /// Consecutive rejections after which the next detection is accepted
    /// and becomes the new anchor.
    pub fn with_max_rejections(mut self, count: usize) -> Self {
        self.max_rejections = count;
        self
    }

    /// Whether links are divided by their frame gap (default true).
    pub fn with_per_frame(mut self, per_frame: bool) -> Self {
        self.per_frame = per_frame;
        self
    }

    /// Links no longer than this never count as long (default 0).
    pub fn with_min_distance(mut self, min_distance: f64) -> Result<Self, OutlierError> {
        validate_params(self.k, min_distance)?;
        self.min_distance = min_distance;
        Ok(self)
    }

    /// Links no longer than this many of the detection's palm radius (see
    /// [`push_sized`](Self::push_sized)) never count as long (default 0).
    pub fn with_min_radii(mut self, radii: f64) -> Result<Self, OutlierError> {
        if !(radii >= 0.0 && radii.is_finite()) {
            return Err(OutlierError::InvalidMinRadii(radii));
        }
        self.min_radii = radii;
        Ok(self)
    }

    /// Forgets everything: the next detection is accepted as a fresh start.
    pub fn reset(&mut self) {
        self.head = 0;
        self.len = 0;
        self.anchor = None;
        self.last_frame = None;
        self.rejections = 0;
    }

    /// Decides the detection `p` at `frame`.
    pub fn push(&mut self, frame: u64, p: [f64; 2]) -> Decision {
        self.push_sized(frame, p, 0.0)
    }

    /// Decides the detection `p` at `frame` of a hand whose palm radius is
    /// `radius` (same unit as `p`; 0 if unknown).
    pub fn push_sized(&mut self, frame: u64, p: [f64; 2], radius: f64) -> Decision {
        if !(p[0].is_finite() && p[1].is_finite()) || self.last_frame.is_some_and(|f| frame <= f) {
            return Decision::Reject;
        }
        self.last_frame = Some(frame);
        let Some((af, ap)) = self.anchor else {
            self.anchor = Some((frame, p));
            return Decision::Accept;
        };
        let d = link(self.per_frame, af, ap, frame, p);
        let tau = if self.len < self.warmup {
            None
        } else {
            // Order does not matter to these statistics, and the live part is
            // always a prefix: the ring fills from 0 and, once full, is whole.
            threshold(
                self.statistic,
                self.k,
                &self.ring[..self.len],
                &mut self.scratch,
            )
            .map(|t| {
                let size = if radius.is_finite() {
                    self.min_radii * radius.max(0.0)
                } else {
                    0.0
                };
                t.max(self.min_distance).max(size)
            })
        };
        match tau {
            Some(tau) if d > tau => {
                if self.rejections < self.max_rejections {
                    self.rejections += 1;
                    // Winsorise rather than skip: see the type's docs.
                    self.record(tau);
                    return Decision::Reject;
                }
                // Recovery: accept and re-anchor. The jump itself is not a
                // typical link, so it stays out of the window.
            }
            _ => self.record(d),
        }
        self.anchor = Some((frame, p));
        self.rejections = 0;
        Decision::Accept
    }

    /// Appends a link length to the ring, overwriting the oldest when full.
    fn record(&mut self, d: f64) {
        let cap = self.ring.len();
        self.ring[self.head] = d;
        self.head = (self.head + 1) % cap;
        self.len = (self.len + 1).min(cap);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    use crate::rng::SplitMix64 as Rng;

    const BOTH: [Statistic; 2] = [Statistic::MeanStd, Statistic::MedianMad];

    /// A waving hand in pixels at 30 fps with Gaussian jitter `noise`.
    fn wave(rng: &mut Rng, frames: &[u64], noise: f64) -> Vec<[f64; 2]> {
        frames
            .iter()
            .map(|&f| {
                let t = f as f64 / 30.0;
                [
                    320.0 + 200.0 * (2.0 * t).sin() + noise * rng.normal(),
                    240.0 + 80.0 * (5.0 * t).sin() + noise * rng.normal(),
                ]
            })
            .collect()
    }

    /// A still hand with Gaussian jitter.
    fn still(rng: &mut Rng, n: usize, noise: f64) -> Vec<[f64; 2]> {
        (0..n)
            .map(|_| [100.0 + noise * rng.normal(), 100.0 + noise * rng.normal()])
            .collect()
    }

    /// Moves point `i` 100–200 px away in a random direction.
    fn kick(rng: &mut Rng, p: &mut [f64; 2]) {
        let (r, a) = (
            rng.range(100.0, 200.0),
            rng.range(0.0, std::f64::consts::TAU),
        );
        p[0] += r * a.cos();
        p[1] += r * a.sin();
    }

    /// What the filter with statistic `stat` and default settings keeps.
    fn kept_by(stat: Statistic, frames: &[u64], points: &[[f64; 2]]) -> Vec<bool> {
        LinkDistanceFilter::new(stat)
            .reject(frames, points)
            .unwrap()
    }

    fn rejected(kept: &[bool]) -> Vec<usize> {
        kept.iter()
            .enumerate()
            .filter(|(_, k)| !**k)
            .map(|(i, _)| i)
            .collect()
    }

    #[test]
    fn injected_spikes_are_exactly_the_rejected_points() {
        let frames: Vec<u64> = (0..300).collect();
        // Includes an end and the neighbour of an end: an end point must not
        // be blamed for its neighbour's spike.
        let spikes = [1usize, 57, 60, 140, 146, 230, 299];
        for stat in BOTH {
            for seed in 0..20 {
                let mut rng = Rng::new(seed);
                let mut points = wave(&mut rng, &frames, 1.5);
                for &s in &spikes {
                    kick(&mut rng, &mut points[s]);
                }
                let kept = kept_by(stat, &frames, &points);
                assert_eq!(rejected(&kept), spikes, "{stat:?} seed {seed}");
            }
        }
    }

    #[test]
    fn a_run_of_far_off_detections_is_rejected() {
        let frames: Vec<u64> = (0..200).collect();
        for stat in BOTH {
            for run in [2usize, 3, 5] {
                let mut rng = Rng::new(run as u64);
                let mut points = wave(&mut rng, &frames, 1.5);
                // The detector locks onto a face for `run` frames.
                for p in &mut points[90..90 + run] {
                    *p = [600.0 + rng.normal(), 80.0 + rng.normal()];
                }
                let kept = kept_by(stat, &frames, &points);
                assert_eq!(
                    rejected(&kept),
                    (90..90 + run).collect::<Vec<_>>(),
                    "{stat:?} run {run}"
                );
            }
            // Longer than max_run: it could as well be where the hand really
            // went, so the rule leaves it alone (its inner points are fine).
            let mut rng = Rng::new(9);
            let mut points = wave(&mut rng, &frames, 1.5);
            for p in &mut points[90..96] {
                *p = [600.0 + rng.normal(), 80.0 + rng.normal()];
            }
            let kept = kept_by(stat, &frames, &points);
            assert!(kept[91..95].iter().all(|&k| k), "{stat:?}");
            let no_runs = LinkDistanceFilter {
                max_run: 0,
                ..LinkDistanceFilter::new(stat)
            };
            let mut points = wave(&mut rng, &frames, 1.5);
            for p in &mut points[90..93] {
                *p = [600.0, 80.0];
            }
            assert!(
                rejected(&no_runs.reject(&frames, &points).unwrap()).is_empty(),
                "rule 3 off"
            );
        }
    }

    #[test]
    fn a_clean_moving_path_keeps_practically_everything() {
        let frames: Vec<u64> = (0..300).collect();
        for stat in BOTH {
            let mut total = 0;
            for seed in 0..20 {
                let points = wave(&mut Rng::new(100 + seed), &frames, 2.0);
                total += rejected(&kept_by(stat, &frames, &points)).len();
            }
            assert!(
                total <= 12,
                "{stat:?}: {total} of 6000 clean points rejected"
            );
        }
    }

    #[test]
    fn a_clean_still_path_loses_only_the_noise_tail() {
        // Jitter around a fixed point: links are |e_i+1 − e_i|, Rayleigh
        // distributed, so a few per cent exceed the threshold by chance. A
        // point goes only when both its links do and skipping it does not,
        // i.e. when its own jitter is extreme; the passes that follow peel a
        // little more off the shrinking statistic.
        let frames: Vec<u64> = (0..300).collect();
        for stat in BOTH {
            let mut total = 0;
            for seed in 0..50 {
                let points = still(&mut Rng::new(200 + seed), 300, 2.0);
                let kept = kept_by(stat, &frames, &points);
                let n = rejected(&kept).len();
                // Simulated over 1000 recordings: at most 16 (MedianMad), 10 (MeanStd).
                assert!(n <= 18, "{stat:?} seed {seed}: {n} of 300 rejected");
                total += n;
            }
            // Simulated: 0.8 % (MeanStd), 0.95 % (MedianMad) on average.
            assert!(
                total <= 225,
                "{stat:?}: {total} of 15000 rejected (about 1 % expected)"
            );
        }
        // One pass of MeanStd, checked against the rule computed by hand.
        let points = still(&mut Rng::new(7), 300, 2.0);
        let one_pass = LinkDistanceFilter {
            max_iterations: 1,
            ..Default::default()
        };
        let kept = one_pass.reject(&frames, &points).unwrap();
        let d: Vec<f64> = points
            .windows(2)
            .map(|p| (p[1][0] - p[0][0]).hypot(p[1][1] - p[0][1]))
            .collect();
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        let std = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / d.len() as f64).sqrt();
        let long: Vec<bool> = d.iter().map(|&x| x > mean + 2.0 * std).collect();
        assert!(
            long.iter().filter(|&&l| l).count() > rejected(&kept).len(),
            "single long links are tolerated"
        );
        let tau = mean + 2.0 * std;
        for i in rejected(&kept) {
            let skip = |a: usize, b: usize| {
                (points[b][0] - points[a][0]).hypot(points[b][1] - points[a][1]) / (b - a) as f64
            };
            let both = i > 0 && i < 299 && long[i - 1] && long[i] && skip(i - 1, i + 1) <= tau;
            let end = (i == 0 && long[0]) || (i == 299 && long[298]);
            assert!(both || end, "point {i} rejected without both links long");
        }
    }

    #[test]
    fn a_single_real_jump_is_kept() {
        let frames: Vec<u64> = (0..100).collect();
        let mut points = still(&mut Rng::new(3), 100, 1.0);
        for p in &mut points[50..] {
            p[0] += 300.0;
        }
        for stat in BOTH {
            assert!(rejected(&kept_by(stat, &frames, &points)).is_empty());
        }
    }

    #[test]
    fn gaps_are_judged_per_frame() {
        // The detector misses 30 % of frames; five far-off detections.
        let (mut exact, mut raw_wrong) = (0, 0);
        for stat in BOTH {
            for seed in 0..10 {
                let mut rng = Rng::new(400 + seed);
                let frames: Vec<u64> = (0..400).filter(|_| rng.range(0.0, 1.0) > 0.3).collect();
                let mut points = wave(&mut rng, &frames, 1.5);
                let spikes: Vec<usize> = (1..6).map(|i| i * frames.len() / 6).collect();
                for &s in &spikes {
                    kick(&mut rng, &mut points[s]);
                }
                let per_frame = LinkDistanceFilter::new(stat);
                assert_eq!(
                    rejected(&per_frame.reject(&frames, &points).unwrap()),
                    spikes,
                    "{stat:?} seed {seed}"
                );
                exact += 1;
                // Raw pixel links mix one-frame steps with multi-frame jumps.
                let raw = LinkDistanceFilter {
                    per_frame: false,
                    ..per_frame
                };
                raw_wrong +=
                    usize::from(rejected(&raw.reject(&frames, &points).unwrap()) != spikes);
            }
        }
        assert_eq!(exact, 20);
        assert!(
            raw_wrong >= 5,
            "raw links should do visibly worse ({raw_wrong} of 20 wrong)"
        );

        // The last detection after ten missed frames, where the motion
        // (3 px/frame) has taken it: an ordinary speed, kept.
        let frames: Vec<u64> = (0..100).chain([110]).collect();
        let mut rng = Rng::new(4);
        let points: Vec<[f64; 2]> = frames
            .iter()
            .map(|&f| {
                [
                    3.0 * f as f64 + 0.5 * rng.normal(),
                    50.0 + 0.5 * rng.normal(),
                ]
            })
            .collect();
        for stat in BOTH {
            assert!(rejected(&kept_by(stat, &frames, &points)).is_empty());
        }
    }

    #[test]
    fn degenerate_statistics_reject_nothing() {
        let frames: Vec<u64> = (0..20).collect();
        // All links equal.
        let line: Vec<[f64; 2]> = frames.iter().map(|&f| [2.0 * f as f64, 0.0]).collect();
        // Fewer than three links, one of them huge.
        let short = [[0.0, 0.0], [1.0, 0.0], [500.0, 500.0]];
        for stat in BOTH {
            let f = LinkDistanceFilter::new(stat);
            assert!(f.reject(&frames, &line).unwrap().iter().all(|&k| k));
            assert_eq!(f.reject(&[0, 1, 2], &short).unwrap(), vec![true; 3]);
            assert_eq!(f.reject(&[], &[]).unwrap(), Vec::<bool>::new());
            assert_eq!(f.reject(&[7], &[[1.0, 1.0]]).unwrap(), vec![true]);
        }
    }

    #[test]
    fn median_mad_copes_with_a_perfectly_still_hand() {
        // Most links are exactly 0 (MAD = 0): the mean-absolute-deviation
        // fallback still finds the spike, and nothing else.
        let frames: Vec<u64> = (0..50).collect();
        let mut points = vec![[10.0, 10.0]; 50];
        points[20] = [11.0, 10.0];
        points[30] = [200.0, 10.0];
        let kept = LinkDistanceFilter::new(Statistic::MedianMad)
            .reject(&frames, &points)
            .unwrap();
        assert_eq!(rejected(&kept), vec![20, 30]);
        // With a 2-pixel floor the 1-pixel wobble is tolerated.
        let floor = LinkDistanceFilter {
            min_distance: 2.0,
            ..LinkDistanceFilter::new(Statistic::MedianMad)
        };
        assert_eq!(rejected(&floor.reject(&frames, &points).unwrap()), vec![30]);
    }

    #[test]
    fn bad_input_is_an_error() {
        let f = LinkDistanceFilter::default();
        let p = [[0.0, 0.0]; 3];
        assert_eq!(
            f.reject(&[0, 1], &p),
            Err(OutlierError::LengthMismatch {
                frames: 2,
                points: 3
            })
        );
        assert_eq!(
            f.reject(&[0, 5, 5], &p),
            Err(OutlierError::FramesNotIncreasing {
                index: 2,
                previous: 5,
                current: 5
            })
        );
        let nan = [[0.0, 0.0], [f64::NAN, 1.0], [0.0, 0.0]];
        assert!(matches!(
            f.reject(&[0, 1, 2], &nan),
            Err(OutlierError::NonFinitePoint { index: 1, .. })
        ));
        for k in [0.0, -1.0, f64::INFINITY] {
            assert_eq!(
                LinkDistanceFilter { k, ..f.clone() }.reject(&[0, 1, 2], &p),
                Err(OutlierError::InvalidK(k))
            );
        }
        assert_eq!(
            LinkDistanceFilter {
                min_distance: -1.0,
                ..f.clone()
            }
            .reject(&[0, 1, 2], &p),
            Err(OutlierError::InvalidMinDistance(-1.0))
        );
        assert!(OnlineLinkFilter::new(f64::NAN, Statistic::MeanStd, 30).is_err());
        assert!(f
            .reject(&[3, 2, 9], &p)
            .unwrap_err()
            .to_string()
            .contains("frames[1]"));
    }

    fn run_online(f: &mut OnlineLinkFilter, frames: &[u64], points: &[[f64; 2]]) -> Vec<Decision> {
        frames
            .iter()
            .zip(points)
            .map(|(&fr, &p)| f.push(fr, p))
            .collect()
    }

    fn rejected_online(d: &[Decision]) -> Vec<usize> {
        d.iter()
            .enumerate()
            .filter(|(_, d)| **d == Decision::Reject)
            .map(|(i, _)| i)
            .collect()
    }

    #[test]
    fn online_rejects_spikes_with_few_false_alarms() {
        let frames: Vec<u64> = (0..300).collect();
        let spikes = [40usize, 90, 91, 180, 250];
        for stat in BOTH {
            let mut false_alarms = 0;
            for seed in 0..20 {
                let mut rng = Rng::new(300 + seed);
                let mut points = wave(&mut rng, &frames, 2.0);
                for &s in &spikes {
                    kick(&mut rng, &mut points[s]);
                }
                let mut f =
                    OnlineLinkFilter::new(2.0, stat, OnlineLinkFilter::DEFAULT_WINDOW).unwrap();
                let rej = rejected_online(&run_online(&mut f, &frames, &points));
                assert!(
                    spikes.iter().all(|s| rej.contains(s)),
                    "{stat:?} seed {seed}: {rej:?}"
                );
                false_alarms += rej.len() - spikes.len();
            }
            // One link decides, so about one clean detection in 30 goes.
            assert!(
                false_alarms <= 6000 * 6 / 100,
                "{stat:?}: {false_alarms} of 6000"
            );
        }
    }

    #[test]
    fn online_follows_a_fast_start_from_rest_within_the_hands_size() {
        // A hand at rest (0.3 px of noise), then a move that speeds up to
        // 15 px a frame, with a palm radius of 40 px; then a detection 5 palm
        // radii off its path.
        let mut rng = Rng::new(17);
        let mut points: Vec<[f64; 2]> = (0..40)
            .map(|_| [200.0 + 0.3 * rng.normal(), 100.0 + 0.3 * rng.normal()])
            .collect();
        let mut y = 100.0;
        for step in [1.0, 3.0, 6.0, 10.0, 15.0, 15.0, 15.0, 15.0, 15.0, 15.0] {
            y += step;
            points.push([200.0, y]);
        }
        let spike = points.len();
        points.push([200.0 + 200.0, y + 15.0]);
        points.push([200.0, y + 30.0]);
        let frames: Vec<u64> = (0..points.len() as u64).collect();
        for stat in BOTH {
            let decide = |min_radii: f64| {
                let mut f = OnlineLinkFilter::new(3.0, stat, 30)
                    .unwrap()
                    .with_min_radii(min_radii)
                    .unwrap();
                let d: Vec<Decision> = frames
                    .iter()
                    .zip(&points)
                    .map(|(&fr, &p)| f.push_sized(fr, p, 40.0))
                    .collect();
                rejected_online(&d)
            };
            let plain = decide(0.0);
            assert!(
                plain.iter().any(|&i| (40..spike).contains(&i)),
                "{stat:?}: {plain:?}"
            );
            let sized = decide(0.5);
            assert_eq!(sized, vec![spike], "{stat:?}");
        }
        let bad = OnlineLinkFilter::new(3.0, Statistic::MeanStd, 30)
            .unwrap()
            .with_min_radii(-1.0);
        assert!(matches!(bad, Err(OutlierError::InvalidMinRadii(_))));
    }

    #[test]
    fn online_follows_a_real_jump_after_max_rejections() {
        let frames: Vec<u64> = (0..200).collect();
        for stat in BOTH {
            let mut rng = Rng::new(5);
            let mut points = wave(&mut rng, &frames, 1.0);
            for p in &mut points[100..] {
                p[0] += 300.0;
            }
            let mut f = OnlineLinkFilter::new(2.0, stat, 30).unwrap();
            let d = run_online(&mut f, &frames, &points);
            assert_eq!(
                &d[100..106],
                &[
                    Decision::Reject,
                    Decision::Reject,
                    Decision::Reject,
                    Decision::Reject,
                    Decision::Reject,
                    Decision::Accept
                ]
            );
            let late = rejected_online(&d[106..]).len();
            assert!(
                late <= 6,
                "{stat:?}: {late} of 94 rejected after re-anchoring"
            );
        }
    }

    #[test]
    fn online_judges_gaps_per_frame_and_ignores_invalid_input() {
        let mut f = OnlineLinkFilter::new(2.0, Statistic::MedianMad, 30).unwrap();
        let mut rng = Rng::new(6);
        // 3 px/frame with jitter.
        for fr in 0..50u64 {
            f.push(
                fr,
                [3.0 * fr as f64 + 0.3 * rng.normal(), 0.3 * rng.normal()],
            );
        }
        // Ten frames missed: 30 px further is the usual speed.
        assert_eq!(f.push(60, [180.0, 0.0]), Decision::Accept);
        assert_eq!(f.push(61, [f64::NAN, 0.0]), Decision::Reject);
        assert_eq!(
            f.push(60, [183.0, 0.0]),
            Decision::Reject,
            "frame not after the last push"
        );
        // The invalid pushes changed nothing: 61 is judged against frame 60.
        assert_eq!(f.push(61, [183.0, 0.0]), Decision::Accept);
        assert_eq!(f.push(62, [400.0, 0.0]), Decision::Reject);
        // Without per-frame links the same gap looks like a spike.
        let mut g = OnlineLinkFilter::new(2.0, Statistic::MedianMad, 30)
            .unwrap()
            .with_per_frame(false);
        let mut rng = Rng::new(6);
        for fr in 0..50u64 {
            g.push(
                fr,
                [3.0 * fr as f64 + 0.3 * rng.normal(), 0.3 * rng.normal()],
            );
        }
        assert_eq!(g.push(60, [180.0, 0.0]), Decision::Reject);
        g.reset();
        assert_eq!(
            g.push(0, [1e4, 1e4]),
            Decision::Accept,
            "fresh start after reset"
        );
    }

    #[test]
    fn online_push_does_not_allocate() {
        let mut f = OnlineLinkFilter::new(2.0, Statistic::MedianMad, 30).unwrap();
        let (ring, scratch) = (f.ring.as_ptr(), f.scratch.capacity());
        let mut rng = Rng::new(8);
        for fr in 0..10_000u64 {
            f.push(fr, [rng.range(0.0, 640.0), rng.range(0.0, 480.0)]);
        }
        assert_eq!(f.ring.as_ptr(), ring);
        assert_eq!(f.ring.len(), 30);
        assert_eq!(f.scratch.capacity(), scratch);
    }

    proptest! {
        #[test]
        fn exact_symmetries_do_not_change_decisions(
            steps in prop::collection::vec((-5.0..5.0f64, -5.0..5.0f64, 1u64..4), 5..80),
            spikes in prop::collection::vec((0usize..80, 50.0..300.0f64), 0..6),
            offset in 0u64..1_000_000,
            robust in any::<bool>(),
        ) {
            // A random walk with random spikes.
            let (mut frames, mut points) = (vec![0u64], vec![[0.0f64, 0.0]]);
            for (dx, dy, gap) in steps {
                let (f, p) = (frames[frames.len() - 1], points[points.len() - 1]);
                frames.push(f + gap);
                points.push([p[0] + dx, p[1] + dy]);
            }
            for (i, r) in spikes {
                if let Some(p) = points.get_mut(i) {
                    p[0] += r;
                }
            }
            let f = LinkDistanceFilter::new(if robust { Statistic::MedianMad } else { Statistic::MeanStd });
            let kept = f.reject(&frames, &points).unwrap();
            prop_assert_eq!(kept.len(), points.len());
            // Shifting frames, mirroring and doubling are exact in floating point.
            let shifted: Vec<u64> = frames.iter().map(|f| f + offset).collect();
            let mirrored: Vec<[f64; 2]> = points.iter().map(|p| [-2.0 * p[0], 2.0 * p[1]]).collect();
            prop_assert_eq!(f.reject(&shifted, &mirrored).unwrap(), kept);
        }
    }
}
