//! The static room behind the hand (wall, window, picture, bookshelf, the
//! skin-ish wooden cabinet, desk, plant and an optional face), drawn once
//! per clip, and the brief distracting movements of small objects.

use std::f64::consts::{PI, TAU};

use opencv::core::{self, Mat, Scalar, Size, CV_32FC1, CV_32FC3, CV_8UC3};
use opencv::imgproc;
use opencv::prelude::*;

use super::draw::{fixed, lerp, v2, Bgr, Canvas, Shape, UP, V2};
use super::scene::Scene;
use super::{stream, CvContext, SynthConfig, SynthError, STREAM_DISTRACTOR, STREAM_SCENE};
use crate::rng::SplitMix64;

/// Length of one distractor window: one brief distracting motion per window.
const DISTRACTOR_PERIOD_S: f64 = 2.0;

/// Non-skin colours for the distracting objects (BGR).
const DISTRACTOR_COLOURS: [Bgr; 5] = [
    Bgr::new(200.0, 95.0, 40.0),
    Bgr::new(60.0, 150.0, 50.0),
    Bgr::new(55.0, 55.0, 58.0),
    Bgr::new(40.0, 190.0, 215.0),
    Bgr::new(150.0, 150.0, 40.0),
];

/// One brief movement of a small object, placed away from the hand's path.
#[derive(Clone, Copy, Debug)]
pub(super) struct Distractor {
    from: V2,
    to: V2,
    radius: f64,
    colour: Bgr,
}

impl Distractor {
    /// The event of the window containing `t`, if one is under way at `t`.
    pub(super) fn active_at(scene: &Scene, t: f64) -> Option<(Distractor, V2)> {
        // `t` is k / fps, never negative.
        let window = (t.max(0.0) / DISTRACTOR_PERIOD_S).floor();
        let mut rng = stream(scene.seed, STREAM_DISTRACTOR, window as u64);
        let dur = rng.range(0.4, 0.9);
        let t0 = window * DISTRACTOR_PERIOD_S + rng.range(0.0, DISTRACTOR_PERIOD_S - dur);
        let (w, h) = (scene.w, scene.h);
        // Corners the hand never reaches: both top corners and the bottom
        // corner away from the arm.
        let far_x = if scene.arm_side < 0.0 { 0.89 } else { 0.11 };
        let zone = rng.pick(&[(0.10, 0.13), (0.90, 0.13), (far_x, 0.88)]);
        let centre = v2(zone.0 * w, zone.1 * h);
        let half = v2(0.055 * w, 0.06 * h);
        let from = centre + v2(half.x * rng.range(-1.0, 1.0), half.y * rng.range(-1.0, 1.0));
        // Swing through the zone centre to the mirrored point.
        let to = centre * 2.0 - from;
        let d = Distractor {
            from,
            to,
            radius: h * rng.range(0.022, 0.034),
            colour: rng.pick(&DISTRACTOR_COLOURS),
        };
        let tau = (t - t0) / dur;
        if (0.0..=1.0).contains(&tau) {
            let ease = 0.5 - 0.5 * (PI * tau).cos();
            Some((d, d.from + (d.to - d.from) * ease))
        } else {
            None
        }
    }

    pub(super) fn draw(&self, cv: &mut Canvas<'_>, at: V2) -> Result<(), SynthError> {
        cv.shaded(&Shape::circle(at, self.radius), self.colour, 0.7, 1.15)
    }
}

/// Non-skin wall colours (BGR): blue-grey, sage, lavender grey, light grey.
const WALL_COLOURS: [Bgr; 4] = [
    Bgr::new(196.0, 188.0, 176.0),
    Bgr::new(168.0, 188.0, 172.0),
    Bgr::new(200.0, 184.0, 186.0),
    Bgr::new(186.0, 186.0, 182.0),
];

const BOOK_COLOURS: [Bgr; 7] = [
    Bgr::new(110.0, 50.0, 30.0),
    Bgr::new(50.0, 90.0, 40.0),
    Bgr::new(130.0, 130.0, 128.0),
    Bgr::new(228.0, 228.0, 222.0),
    Bgr::new(38.0, 36.0, 36.0),
    Bgr::new(125.0, 120.0, 30.0),
    Bgr::new(40.0, 165.0, 195.0),
];

/// Fills `mat` (already allocated) with Gaussian values from OpenCV's RNG,
/// seeded from our own generator.
pub(super) fn fill_normal(
    mat: &mut Mat,
    seed: u64,
    mean: f64,
    sigma: f64,
) -> Result<(), SynthError> {
    let mut rng = core::RNG::new(seed | 1).ctx("creating a random generator")?;
    rng.fill(
        mat,
        core::RNG_NORMAL,
        &Scalar::all(mean),
        &Scalar::all(sigma),
        false,
    )
    .ctx("generating noise")
}

/// The static room, drawn once. Laid out for an arm on the image-left and
/// mirrored for the other side, so the window (and the light) is always on
/// the arm's side and the wooden cabinet on the other.
pub(super) fn render_background(scene: &Scene, cfg: &SynthConfig) -> Result<Mat, SynthError> {
    let (w, h) = (scene.w, scene.h);
    let size = Size::new(cfg.width, cfg.height);
    let mut rng = stream(cfg.seed, STREAM_SCENE, 1);
    let wall = rng.pick(&WALL_COLOURS).jitter(&mut rng, 6.0);

    // Lighting: a coarse grid of brightness, bright near the window (top
    // left), smoothly interpolated over the frame.
    let mut grid = Mat::new_rows_cols_with_default(3, 4, CV_32FC3, Scalar::all(0.0))
        .ctx("allocating the light grid")?;
    for r in 0..3 {
        for c in 0..4 {
            let d = (f64::from(c) / 3.0).hypot(f64::from(r) / 2.0 * 0.8);
            let k = 1.08 - 0.16 * d + rng.range(-0.025, 0.025);
            let col = wall.scaled(k).0;
            *grid
                .at_2d_mut::<core::Vec3f>(r, c)
                .ctx("writing the light grid")? = core::Vec3f::from(col.map(|v| v as f32));
        }
    }
    let mut lit = Mat::default();
    imgproc::resize(&grid, &mut lit, size, 0.0, 0.0, imgproc::INTER_CUBIC)
        .ctx("interpolating the wall light")?;

    // Plaster: low-frequency blotches of brightness.
    let small = Size::new((cfg.width / 12).max(2), (cfg.height / 12).max(2));
    let mut blotch = Mat::new_size_with_default(small, CV_32FC1, Scalar::all(0.0))
        .ctx("allocating the plaster")?;
    fill_normal(&mut blotch, rng.next_u64(), 0.0, 1.0)?;
    let mut blotch_big = Mat::default();
    imgproc::resize(
        &blotch,
        &mut blotch_big,
        size,
        0.0,
        0.0,
        imgproc::INTER_CUBIC,
    )
    .ctx("scaling the plaster")?;
    let mut blotch3 = Mat::default();
    imgproc::cvt_color(&blotch_big, &mut blotch3, imgproc::COLOR_GRAY2BGR, 0)
        .ctx("expanding the plaster")?;
    let mut textured = Mat::default();
    core::add_weighted(&lit, 1.0, &blotch3, 3.5, 0.0, &mut textured, -1)
        .ctx("texturing the wall")?;
    let mut img = Mat::default();
    textured
        .convert_to(&mut img, CV_8UC3, 1.0, 0.0)
        .ctx("converting the wall")?;

    let mut pts = Vec::new();
    let mut cv = Canvas {
        img: &mut img,
        pts: &mut pts,
        light: v2(-0.55, -0.85).unit_or(UP),
    };

    let floor_y = h * rng.range(0.84, 0.88);

    // Window, top left: frame, sky, a couple of clouds, glazing bars.
    let (wx0, wy0) = (w * rng.range(0.03, 0.07), h * rng.range(0.05, 0.08));
    let (wx1, wy1) = (
        wx0 + w * rng.range(0.2, 0.25),
        wy0 + h * rng.range(0.30, 0.36),
    );
    let frame_col = Bgr::new(232.0, 234.0, 234.0);
    cv.rect(
        wx0 - 6.0,
        wy0 - 6.0,
        wx1 + 6.0,
        wy1 + 6.0,
        frame_col.scaled(0.8),
    )?;
    cv.rect(wx0 - 4.0, wy0 - 4.0, wx1 + 4.0, wy1 + 4.0, frame_col)?;
    let sky = Bgr::new(238.0, 214.0, 186.0);
    let bands = 12;
    for i in 0..bands {
        let f = f64::from(i) / f64::from(bands);
        let y0 = lerp(wy0, wy1, f);
        let y1 = lerp(wy0, wy1, f + 1.0 / f64::from(bands));
        cv.rect(
            wx0,
            y0,
            wx1,
            y1 + 1.0,
            sky.mix(Bgr::new(245.0, 240.0, 232.0), f),
        )?;
    }
    for _ in 0..3 {
        let c = v2(
            rng.range(wx0 + 10.0, wx1 - 10.0),
            rng.range(wy0 + 10.0, wy0 + (wy1 - wy0) * 0.5),
        );
        let blob = Shape::Blob {
            c,
            axis: UP,
            sx: w * rng.range(0.025, 0.05),
            sy: h * rng.range(0.012, 0.022),
            n: 2.0,
        };
        cv.fill(&blob, Bgr::new(250.0, 249.0, 248.0))?;
    }
    let bar = (w * 0.006).max(2.0);
    let mx = 0.5 * (wx0 + wx1);
    let my = 0.5 * (wy0 + wy1);
    cv.rect(mx - bar, wy0, mx + bar, wy1, frame_col)?;
    cv.rect(wx0, my - bar, wx1, my + bar, frame_col)?;

    // Picture frame near the top centre with an abstract, non-skin print.
    let (px0, py0) = (w * rng.range(0.38, 0.44), h * rng.range(0.06, 0.10));
    let (px1, py1) = (
        px0 + w * rng.range(0.14, 0.18),
        py0 + h * rng.range(0.17, 0.21),
    );
    cv.rect(
        px0 - 3.0,
        py0 - 3.0,
        px1 + 5.0,
        py1 + 5.0,
        wall.scaled(0.75),
    )?; // shadow
    cv.rect(px0, py0, px1, py1, Bgr::new(30.0, 30.0, 32.0))?;
    let inset = (px1 - px0) * 0.08;
    cv.rect(
        px0 + inset,
        py0 + inset,
        px1 - inset,
        py1 - inset,
        Bgr::new(236.0, 238.0, 238.0),
    )?;
    let (ix0, iy0, ix1, iy1) = (
        px0 + 2.0 * inset,
        py0 + 2.0 * inset,
        px1 - 2.0 * inset,
        py1 - 2.0 * inset,
    );
    cv.rect(ix0, iy0, ix1, iy1, Bgr::new(150.0, 120.0, 60.0))?;
    cv.rect(
        ix0,
        lerp(iy0, iy1, 0.6),
        ix1,
        iy1,
        Bgr::new(70.0, 110.0, 40.0),
    )?;
    cv.fill(
        &Shape::circle(
            v2(lerp(ix0, ix1, 0.7), lerp(iy0, iy1, 0.3)),
            (ix1 - ix0) * 0.13,
        ),
        Bgr::new(70.0, 210.0, 235.0),
    )?;

    // Bookshelf, right side, above the cabinet.
    let (sx0, sx1) = (w * rng.range(0.74, 0.77), w * rng.range(0.96, 0.99));
    let shelf_y = h * rng.range(0.44, 0.48);
    let board = Bgr::new(215.0, 215.0, 212.0);
    let mut x = sx0 + 4.0;
    while x < sx1 - 8.0 {
        let bw = w * rng.range(0.012, 0.022);
        let bh = h * rng.range(0.09, 0.15);
        let col = rng.pick(&BOOK_COLOURS).jitter(&mut rng, 8.0);
        let lean = if rng.chance(0.12) { 0.25 * bh } else { 0.0 };
        let x1 = (x + bw).min(sx1 - 4.0);
        cv.fill_book(x, x1, shelf_y, bh, lean, col)?;
        x += bw + w * rng.range(0.0, 0.004);
    }
    cv.rect(sx0, shelf_y, sx1, shelf_y + h * 0.018, board)?;
    cv.rect(
        sx0,
        shelf_y + h * 0.018,
        sx1,
        shelf_y + h * 0.026,
        wall.scaled(0.72),
    )?;

    // Wooden cabinet, right side: the deliberately skin-ish object.
    let (cx0, cx1) = (w * rng.range(0.72, 0.76), w * rng.range(0.95, 0.985));
    let cy0 = h * rng.range(0.55, 0.6);
    let wood = Bgr::new(102.0, 148.0, 192.0).jitter(&mut rng, 6.0);
    cv.rect(
        cx0 + 4.0,
        cy0 + 4.0,
        cx1 + 6.0,
        floor_y + 2.0,
        wall.scaled(0.7),
    )?;
    cv.rect(cx0, cy0, cx1, floor_y, wood)?;
    cv.rect(cx0, cy0, cx1, cy0 + h * 0.02, wood.scaled(1.1))?;
    // Wood grain: wavy lines of slightly different tone.
    let grain_step = (w * 0.008).max(3.0);
    let mut gx = cx0 + grain_step * 0.5;
    while gx < cx1 {
        let phase = rng.range(0.0, TAU);
        let amp = rng.range(0.5, 2.0);
        let tone = wood.scaled(rng.range(0.86, 1.06));
        let n = 12;
        let line: Vec<V2> = (0..=n)
            .map(|i| {
                let y = lerp(cy0 + h * 0.02, floor_y, f64::from(i) / f64::from(n));
                v2(gx + amp * (y * 0.04 + phase).sin(), y)
            })
            .collect();
        cv.polyline(&line, tone, 1)?;
        gx += grain_step * rng.range(0.6, 1.4);
    }
    let mid = 0.5 * (cx0 + cx1);
    cv.line(
        v2(mid, cy0 + h * 0.03),
        v2(mid, floor_y - 2.0),
        wood.scaled(0.6),
        1,
    )?;
    for kx in [mid - w * 0.012, mid + w * 0.012] {
        cv.fill(
            &Shape::circle(v2(kx, lerp(cy0, floor_y, 0.35)), h * 0.007),
            Bgr::new(60.0, 60.0, 62.0),
        )?;
    }

    // Light switch beside the window.
    let (lx, ly) = (wx1 + w * 0.06, h * 0.5);
    cv.rect(
        lx + 2.0,
        ly + 2.0,
        lx + w * 0.028 + 2.0,
        ly + h * 0.05 + 2.0,
        wall.scaled(0.8),
    )?;
    cv.rect(
        lx,
        ly,
        lx + w * 0.028,
        ly + h * 0.05,
        Bgr::new(232.0, 234.0, 232.0),
    )?;

    if cfg.face {
        draw_face(&mut cv, scene, floor_y, &mut rng)?;
    }

    // The desk in front of everything standing on the floor.
    let desk = Bgr::new(92.0, 82.0, 74.0).jitter(&mut rng, 8.0);
    cv.rect(-1.0, floor_y, w + 1.0, h + 1.0, desk)?;
    cv.rect(
        -1.0,
        floor_y,
        w + 1.0,
        floor_y + h * 0.012,
        desk.scaled(1.45),
    )?;
    cv.rect(
        -1.0,
        floor_y + h * 0.012,
        w + 1.0,
        floor_y + h * 0.03,
        desk.scaled(0.7),
    )?;

    // Plant on the desk, left: a grey pot with green leaves.
    let pot_x = w * rng.range(0.06, 0.14);
    let pot_w = w * 0.05;
    let pot_top = floor_y - h * 0.075;
    cv.rect(
        pot_x - pot_w * 0.5,
        pot_top,
        pot_x + pot_w * 0.5,
        floor_y + h * 0.02,
        Bgr::new(120.0, 118.0, 115.0),
    )?;
    for i in 0..9 {
        let ang = lerp(-1.1, 1.1, f64::from(i) / 8.0) + rng.range(-0.12, 0.12);
        let len = h * rng.range(0.05, 0.09);
        let dir = UP.rotate(ang);
        let c = v2(pot_x, pot_top) + dir * (len * 0.55);
        let leaf = Shape::Blob {
            c,
            axis: dir,
            sx: len * 0.17,
            sy: len * 0.5,
            n: 2.0,
        };
        cv.shaded(
            &leaf,
            Bgr::new(45.0, 130.0, 55.0).jitter(&mut rng, 15.0),
            0.75,
            1.1,
        )?;
    }

    // Lens softness, then fine film grain on top (which stays sharp).
    let mut soft = Mat::default();
    imgproc::gaussian_blur(
        &img,
        &mut soft,
        Size::new(0, 0),
        0.7,
        0.7,
        core::BORDER_REFLECT,
    )
    .ctx("softening the background")?;
    let mut grain =
        Mat::new_size_with_default(size, CV_8UC3, Scalar::all(0.0)).ctx("allocating grain")?;
    fill_normal(&mut grain, rng.next_u64(), 128.0, 1.5)?;
    let mut grained = Mat::default();
    core::add_weighted(&soft, 1.0, &grain, 1.0, -128.0, &mut grained, -1).ctx("adding grain")?;

    if scene.arm_side > 0.0 {
        let mut flipped = Mat::default();
        core::flip(&grained, &mut flipped, 1).ctx("mirroring the background")?;
        Ok(flipped)
    } else {
        Ok(grained)
    }
}

impl Canvas<'_> {
    fn fill_book(
        &mut self,
        x0: f64,
        x1: f64,
        bottom: f64,
        height: f64,
        lean: f64,
        col: Bgr,
    ) -> Result<(), SynthError> {
        self.pts.clear();
        self.pts.extend(
            [
                v2(x0, bottom),
                v2(x1, bottom),
                v2(x1 + lean, bottom - height),
                v2(x0 + lean, bottom - height),
            ]
            .map(fixed),
        );
        self.fill_pts(col)?;
        // A lighter band on the spine, like a label.
        let y = bottom - height * 0.75;
        self.line(
            v2(x0 + 1.5 + lean * 0.75, y),
            v2(x1 - 1.5 + lean * 0.75, y),
            col.scaled(1.5),
            1,
        )
    }
}

/// A face-like ellipse with hair, features, neck and shoulders, opposite the
/// window (it is mirrored with the rest of the background).
fn draw_face(
    cv: &mut Canvas<'_>,
    scene: &Scene,
    floor_y: f64,
    rng: &mut SplitMix64,
) -> Result<(), SynthError> {
    let (w, h) = (scene.w, scene.h);
    let c = v2(w * 0.63, h * 0.17);
    let (fx, fy) = (h * 0.062, h * 0.085);
    let skin = scene.skin.jitter(rng, 5.0);
    let shirt = rng.pick(&[
        Bgr::new(120.0, 70.0, 40.0),
        Bgr::new(90.0, 90.0, 90.0),
        Bgr::new(60.0, 100.0, 50.0),
    ]);
    // Rounded shoulders and a torso that continues behind the desk, shaded
    // as one piece.
    let shoulder_y = c.y + fy * 1.45 + h * 0.07;
    let half_width = (w * 0.15).min(h * 0.22);
    let r = h * 0.07;
    let body = Shape::Blob {
        c: v2(c.x, floor_y),
        axis: UP,
        sx: half_width * 0.88,
        sy: floor_y - shoulder_y,
        n: 4.0,
    };
    let shoulders = Shape::Capsule {
        a: v2(c.x - half_width + r, shoulder_y),
        ra: r,
        b: v2(c.x + half_width - r, shoulder_y),
        rb: r,
    };
    // Flat fabric (layered shading would show a seam between the pieces),
    // with folds where the arms hang.
    cv.fill(&body, shirt)?;
    cv.fill(&shoulders, shirt)?;
    for side in [-1.0, 1.0] {
        let x = c.x + side * half_width * 0.62;
        cv.line(
            v2(x, shoulder_y + r),
            v2(x + side * half_width * 0.05, floor_y),
            shirt.scaled(0.75),
            2,
        )?;
    }
    let neck = Shape::Capsule {
        a: c + v2(0.0, fy * 0.6),
        ra: fx * 0.55,
        b: c + v2(0.0, fy * 1.55),
        rb: fx * 0.6,
    };
    cv.shaded(&neck, skin.scaled(0.85), 0.8, 1.0)?;
    let hair_col = Bgr::new(30.0, 38.0, 50.0).jitter(rng, 10.0);
    cv.fill(
        &Shape::Blob {
            c: c - v2(0.0, fy * 0.18),
            axis: UP,
            sx: fx * 1.12,
            sy: fy * 1.02,
            n: 2.2,
        },
        hair_col,
    )?;
    for side in [-1.0, 1.0] {
        cv.fill(
            &Shape::circle(c + v2(side * fx * 1.0, fy * 0.05), fx * 0.2),
            skin.scaled(0.88),
        )?;
    }
    let face = Shape::Blob {
        c,
        axis: UP,
        sx: fx,
        sy: fy,
        n: 2.0,
    };
    cv.shaded(&face, skin, 0.82, 1.08)?;
    // Fringe.
    cv.fill(
        &Shape::Blob {
            c: c - v2(0.0, fy * 0.78),
            axis: UP,
            sx: fx * 0.9,
            sy: fy * 0.3,
            n: 2.0,
        },
        hair_col,
    )?;
    for side in [-1.0, 1.0] {
        let e = c + v2(side * fx * 0.4, -fy * 0.12);
        cv.line(
            e + v2(-fx * 0.2, -fy * 0.16),
            e + v2(fx * 0.2, -fy * 0.18),
            hair_col,
            2,
        )?;
        cv.fill(
            &Shape::Blob {
                c: e,
                axis: UP,
                sx: fx * 0.17,
                sy: fy * 0.07,
                n: 2.0,
            },
            Bgr::new(235.0, 235.0, 235.0),
        )?;
        cv.fill(&Shape::circle(e, fy * 0.055), Bgr::new(40.0, 45.0, 50.0))?;
    }
    cv.line(
        c + v2(0.0, -fy * 0.05),
        c + v2(fx * 0.08, fy * 0.25),
        skin.scaled(0.75),
        1,
    )?;
    cv.polyline(
        &[
            c + v2(-fx * 0.3, fy * 0.48),
            c + v2(0.0, fy * 0.53),
            c + v2(fx * 0.3, fy * 0.48),
        ],
        Bgr::new(80.0, 80.0, 150.0).mix(skin, 0.4),
        2,
    )
}

#[cfg(test)]
mod tests {
    use opencv::core::Rect;

    use super::*;
    use crate::synth::testing::*;
    use crate::synth::{Motion, SynthRenderer};

    #[test]
    fn background_has_a_skin_coloured_decoy_but_is_mostly_not_skin() {
        for seed in 1..=6 {
            let r = SynthRenderer::new(cfg(Motion::Wave, seed, 1.0)).unwrap();
            let mask = skin_mask(&r.background);
            let frac = f64::from(core::count_non_zero(&mask).unwrap()) / (640.0 * 480.0);
            assert!(
                (0.02..0.15).contains(&frac),
                "seed {seed}: skin fraction {frac}"
            );
        }
    }

    #[test]
    fn distractors_happen_a_few_times_away_from_the_hand() {
        for motion in Motion::ALL {
            for seed in 1..=10 {
                let r = SynthRenderer::new(cfg(motion, seed, 6.0)).unwrap();
                let m = r.palm_length_px();
                let mut events = std::collections::BTreeSet::new();
                for k in 0..r.frame_count() {
                    let t = k as f64 / 30.0;
                    if let Some((d, at)) = Distractor::active_at(&r.scene, t) {
                        events.insert((t / DISTRACTOR_PERIOD_S) as u64);
                        let palm = r.scene.palm_at(t);
                        let gap = (at - palm).len() - d.radius;
                        // Fingertips reach about 1.35 palm lengths from the
                        // palm centre: the object never touches the hand.
                        assert!(
                            gap > 1.6 * m,
                            "{motion} seed {seed} frame {k}: {gap} px from the palm"
                        );
                        let p = v2(at.x, at.y);
                        assert!(p.x > 0.0 && p.y > 0.0 && p.x < 640.0 && p.y < 480.0);
                    }
                }
                assert!(
                    events.len() >= 2,
                    "{motion} seed {seed}: {} events",
                    events.len()
                );
            }
        }
        // Off means off: frames with and without them differ only where one is.
        let on = SynthRenderer::new(cfg(Motion::Wave, 1, 6.0)).unwrap();
        let off = SynthRenderer::new(SynthConfig {
            distractors: false,
            ..cfg(Motion::Wave, 1, 6.0)
        })
        .unwrap();
        let mut differing = 0;
        for k in (0..180).step_by(3) {
            if bytes(&rendered(&on, k)) != bytes(&rendered(&off, k)) {
                differing += 1;
                assert!(Distractor::active_at(&on.scene, k as f64 / 30.0).is_some());
            }
        }
        assert!(differing > 0);
    }

    #[test]
    fn face_option_adds_a_skin_region_near_the_top() {
        let plain = SynthRenderer::new(cfg(Motion::Wave, 2, 1.0)).unwrap();
        let face = SynthRenderer::new(SynthConfig {
            face: true,
            ..cfg(Motion::Wave, 2, 1.0)
        })
        .unwrap();
        let top = Rect::new(0, 0, 640, 160);
        let skin_top = |r: &SynthRenderer| {
            let m = skin_mask(&r.background);
            core::count_non_zero(&Mat::roi(&m, top).unwrap()).unwrap()
        };
        let added = skin_top(&face) - skin_top(&plain);
        assert!(added > 2000, "face added {added} skin pixels");
    }
}
