//! The hand and arm: skin tones, the shaded palm with four fingers and a
//! thumb, the forearm and upper arm, and the hand point the truth reports.
//!
//! The ground truth is the **palm centre**, defined as the dev clips'
//! references define it (MediaPipe's landmarks): the mean of the wrist and
//! the four knuckles where the fingers join the palm — about a fifth of a
//! palm length from the centre of the drawn palm shape toward the fingers.

use super::draw::{lerp, Bgr, Canvas, Shape, V2};
use super::scene::{Pose, Scene};
use super::SynthError;
use crate::rng::SplitMix64;

/// Fingers, index to little: root (across in palm half-widths, along in palm
/// half-lengths from the palm shape's centre), length (palm lengths), radius
/// (palm widths), splay angle towards the thumb (rad).
const FINGERS: [[f64; 5]; 4] = [
    [0.64, 0.78, 0.78, 0.107, 0.11],
    [0.21, 0.84, 0.88, 0.112, 0.02],
    [-0.22, 0.79, 0.81, 0.106, -0.07],
    [-0.63, 0.64, 0.63, 0.092, -0.18],
];

/// Realistic human skin under indoor light, light to dark (BGR). All of them
/// fall inside the usual YCrCb skin box (Cr 135..175, Cb 85..130).
pub(super) const SKIN_ANCHORS: [Bgr; 4] = [
    Bgr::new(170.0, 196.0, 236.0),
    Bgr::new(120.0, 156.0, 205.0),
    Bgr::new(88.0, 122.0, 170.0),
    Bgr::new(54.0, 78.0, 118.0),
];

pub(super) fn skin_tone(rng: &mut SplitMix64) -> Bgr {
    let t = rng.unit() * (SKIN_ANCHORS.len() - 1) as f64;
    let i = (t as usize).min(SKIN_ANCHORS.len() - 2);
    SKIN_ANCHORS[i]
        .mix(SKIN_ANCHORS[i + 1], t - i as f64)
        .jitter(rng, 4.0)
}

impl Scene {
    pub(super) fn draw_arm(&self, cv: &mut Canvas<'_>, pose: &Pose) -> Result<(), SynthError> {
        let wp = self.palm_wid;
        let upper = Shape::Capsule {
            a: pose.shoulder,
            ra: 0.66 * wp,
            b: pose.elbow,
            rb: 0.50 * wp,
        };
        cv.shaded(&upper, self.arm_skin.scaled(0.97), 0.78, 1.06)?;
        let fore = Shape::Capsule {
            a: pose.elbow,
            ra: 0.47 * wp,
            b: pose.wrist,
            rb: 0.33 * wp,
        };
        cv.shaded(&fore, self.arm_skin, 0.78, 1.08)
    }

    /// The hand point of a pose: the mean of the wrist and the four finger
    /// roots (knuckles), as the references of real clips define it.
    pub(super) fn hand_point(&self, pose: &Pose) -> V2 {
        let (a, b) = (0.5 * self.palm_len, 0.5 * self.palm_wid);
        let across = pose.axis.perp() * -self.arm_side;
        let mut sum = pose.wrist;
        for [root_x, root_y, ..] in FINGERS {
            sum = sum + pose.palm + across * (root_x * b) + pose.axis * (root_y * a);
        }
        sum * (1.0 / (1 + FINGERS.len()) as f64)
    }

    pub(super) fn draw_hand(&self, cv: &mut Canvas<'_>, pose: &Pose) -> Result<(), SynthError> {
        let (lp, wp) = (self.palm_len, self.palm_wid);
        let (a, b) = (0.5 * lp, 0.5 * wp);
        let up = pose.axis;
        // Thumb side: towards the body centre, i.e. away from the arm side.
        let across = up.perp() * -self.arm_side;
        let local = |x: f64, y: f64| pose.palm + across * x + up * y;
        let dir = |ang: f64| (up * ang.cos() + across * ang.sin()).unit_or(up);

        // Thumb: two segments, abducted ~48° then bending back up.
        let t0 = local(0.45 * b, -0.35 * a);
        let t1 = t0 + dir(0.84) * (0.50 * lp);
        let t2 = t1 + dir(0.36 + 0.05 * (pose.spread - 1.0)) * (0.40 * lp);
        let thumb_r = 0.13 * wp;
        cv.shaded(
            &Shape::Capsule {
                a: t0,
                ra: thumb_r * 1.25,
                b: t1,
                rb: thumb_r,
            },
            self.skin,
            0.8,
            1.08,
        )?;
        cv.shaded(
            &Shape::Capsule {
                a: t1,
                ra: thumb_r,
                b: t2,
                rb: thumb_r * 0.88,
            },
            self.skin,
            0.8,
            1.08,
        )?;

        for [root_x, root_y, len, rad, splay] in FINGERS {
            let base = local(root_x * b, root_y * a);
            let d = dir(splay * pose.spread);
            let tip = base + d * (len * lp);
            let r = rad * wp;
            cv.shaded(
                &Shape::Capsule {
                    a: base,
                    ra: r,
                    b: tip,
                    rb: r * 0.86,
                },
                self.skin,
                0.8,
                1.08,
            )?;
            // Joint creases at the two finger joints.
            let crease = self.skin.scaled(0.8);
            let side = d.perp();
            for f in [0.42, 0.72] {
                let c = base + (tip - base) * f;
                let rr = r * lerp(1.0, 0.86, f) * 0.75;
                cv.line(c - side * rr, c + side * rr, crease, 1)?;
            }
        }

        // The palm, drawn last so it covers the finger and thumb roots.
        let palm = Shape::Blob {
            c: pose.palm,
            axis: up,
            sx: b,
            sy: a,
            n: 2.6,
        };
        cv.shaded(&palm, self.palm_skin, 0.82, 1.08)?;

        // Palm lines, faint: heart, head and life line.
        let line_col = self.palm_skin.scaled(0.84);
        let pts = |spec: &[(f64, f64)]| -> Vec<V2> {
            spec.iter().map(|&(x, y)| local(x * b, y * a)).collect()
        };
        cv.polyline(
            &pts(&[(-0.92, 0.50), (-0.45, 0.40), (0.05, 0.44), (0.50, 0.64)]),
            line_col,
            1,
        )?;
        cv.polyline(
            &pts(&[(0.82, 0.32), (0.30, 0.12), (-0.30, 0.02), (-0.72, -0.06)]),
            line_col,
            1,
        )?;
        cv.polyline(
            &pts(&[(0.80, 0.34), (0.45, 0.06), (0.30, -0.35), (0.34, -0.86)]),
            line_col,
            1,
        )
    }
}

#[cfg(test)]
mod tests {
    use opencv::core::{self, Mat, Scalar, Vec3b, CV_8UC3};
    use opencv::imgproc;
    use opencv::prelude::*;

    use super::*;
    use crate::synth::draw::v2;
    use crate::synth::testing::*;
    use crate::synth::{Motion, SynthRenderer};

    #[test]
    fn skin_tones_span_light_to_dark_and_stay_in_the_skin_box() {
        let mut tones = SKIN_ANCHORS.to_vec();
        let mut rng = SplitMix64::new(99);
        tones.extend((0..200).map(|_| skin_tone(&mut rng)));
        // Shadow and highlight extremes of the shading, too.
        let shaded: Vec<Bgr> = tones
            .iter()
            .flat_map(|t| [t.scaled(0.78), *t, t.scaled(1.1)])
            .collect();
        let mut img =
            Mat::new_rows_cols_with_default(1, shaded.len() as i32, CV_8UC3, Scalar::all(0.0))
                .unwrap();
        for (i, t) in shaded.iter().enumerate() {
            *img.at_2d_mut::<Vec3b>(0, i as i32).unwrap() =
                Vec3b::from(t.0.map(|c| c.round() as u8));
        }
        let mask = skin_mask(&img);
        assert_eq!(core::count_non_zero(&mask).unwrap(), shaded.len() as i32);
        let luma = |b: &Bgr| 0.114 * b.0[0] + 0.587 * b.0[1] + 0.299 * b.0[2];
        let (lo, hi) = tones
            .iter()
            .map(luma)
            .fold((f64::MAX, f64::MIN), |(lo, hi), y| (lo.min(y), hi.max(y)));
        assert!(lo < 90.0 && hi > 190.0, "luma range {lo}..{hi}");
    }

    #[test]
    fn palm_is_skin_coloured_at_the_truth_and_an_arm_reaches_the_edge() {
        let mut offsets = Vec::new();
        for motion in Motion::ALL {
            for seed in 1..=5 {
                let r = SynthRenderer::new(cfg(motion, seed, 6.0)).unwrap();
                let m = r.palm_length_px();
                for k in [0, 17, 50, 101, 163] {
                    let frame = rendered(&r, k);
                    let t = r.truth(k);
                    let (x, y) = (t.x_px.round() as i32, t.y_px.round() as i32);
                    let mask = skin_mask(&frame);
                    assert_eq!(
                        *mask.at_2d::<u8>(y, x).unwrap(),
                        255,
                        "{motion} seed {seed} frame {k}: pixel {:?} at truth is not skin",
                        frame.at_2d::<Vec3b>(y, x).unwrap()
                    );
                    let (mut labels, mut stats, mut cents) =
                        (Mat::default(), Mat::default(), Mat::default());
                    imgproc::connected_components_with_stats(
                        &mask,
                        &mut labels,
                        &mut stats,
                        &mut cents,
                        8,
                        core::CV_32S,
                    )
                    .unwrap();
                    let id = *labels.at_2d::<i32>(y, x).unwrap();
                    let stat = |c: i32| *stats.at_2d::<i32>(id, c).unwrap();
                    let (left, top) = (stat(imgproc::CC_STAT_LEFT), stat(imgproc::CC_STAT_TOP));
                    let (cw, ch) = (stat(imgproc::CC_STAT_WIDTH), stat(imgproc::CC_STAT_HEIGHT));
                    let area = f64::from(stat(imgproc::CC_STAT_AREA));
                    let touches = left == 0
                        || top == 0
                        || left + cw == frame.cols()
                        || top + ch == frame.rows();
                    assert!(touches, "{motion} seed {seed} frame {k}: the hand's skin region does not reach an edge");
                    // Much more skin than the hand alone (about 1.5 m²): the
                    // forearm is there.
                    assert!(
                        area > 2.5 * m * m,
                        "{motion} seed {seed} frame {k}: area {area}"
                    );
                    let c = v2(
                        *cents.at_2d::<f64>(id, 0).unwrap(),
                        *cents.at_2d::<f64>(id, 1).unwrap(),
                    );
                    offsets.push((c - v2(t.x_px, t.y_px)).len() / m);
                }
            }
        }
        // The palm is not the centre of its skin region: a detector that
        // takes the blob centroid is off by about a palm length or more.
        offsets.sort_by(f64::total_cmp);
        let median = offsets[offsets.len() / 2];
        assert!(median > 1.0, "median centroid offset {median} palm lengths");
    }

    #[test]
    fn truth_is_the_mean_of_wrist_and_knuckles() {
        let r = SynthRenderer::new(cfg(Motion::Wave, 3, 2.0)).unwrap();
        let m = r.palm_length_px();
        for k in 0..60 {
            let t = k as f64 / 30.0;
            let pose = r.scene.pose(t);
            let truth = r.truth(k);
            let d = v2(truth.x_px, truth.y_px) - pose.palm;
            // Along the hand: (−0.52 + (0.78 + 0.84 + 0.79 + 0.64) / 2) / 5 =
            // 0.201 palm lengths; across, the knuckles balance.
            let along = d.x * pose.axis.x + d.y * pose.axis.y;
            let across = (d - pose.axis * along).len();
            assert!((along / m - 0.201).abs() < 1e-9, "frame {k}: {}", along / m);
            assert!(across / m < 0.01, "frame {k}: {}", across / m);
        }
    }
}
