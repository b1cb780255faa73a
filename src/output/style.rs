//! The one colour scheme of mimic's figures and of the overlay video.
//!
//! ```text
//! let c = style::DETECTION;          // an Rgb
//! let bgr = c.bgr();                 // [b, g, r] for OpenCV drawing
//! let t = style::time_colour(0.25);  // the colour of a quarter through the clip
//! ```
//!
//! Each colour names a role, not a hue, so a kept detection is the same blue
//! in `detections.png` and in `overlay.mp4`, and a limit is the same red in
//! `joints.png` and in the bench figure. The hues are Okabe and Ito's
//! colour-blind-safe set; time runs through viridis (dark blue → yellow),
//! which stays ordered in grey scale too.

/// A colour, 8 bits per channel, in RGB order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rgb(pub u8, pub u8, pub u8);

impl Rgb {
    /// OpenCV's channel order, as `f64`s for a `Scalar`.
    pub fn bgr(self) -> [f64; 4] {
        [self.2 as f64, self.1 as f64, self.0 as f64, 0.0]
    }

    /// This colour mixed with white: `amount` 0 is the colour, 1 white.
    pub fn lighten(self, amount: f64) -> Rgb {
        let a = amount.clamp(0.0, 1.0);
        let m = |c: u8| (c as f64 + (255.0 - c as f64) * a).round() as u8;
        Rgb(m(self.0), m(self.1), m(self.2))
    }
}

/// Okabe and Ito's colour-blind-safe hues, named once; the roles below pick
/// from them.
mod okabe_ito {
    use super::Rgb;
    pub const BLUE: Rgb = Rgb(0, 114, 178);
    pub const ORANGE: Rgb = Rgb(230, 159, 0);
    pub const BLUISH_GREEN: Rgb = Rgb(0, 158, 115);
    pub const REDDISH_PURPLE: Rgb = Rgb(204, 121, 167);
    pub const SKY_BLUE: Rgb = Rgb(86, 180, 233);
    pub const VERMILLION: Rgb = Rgb(213, 94, 0);
}
use okabe_ito::*;

/// A raw detection that survived outlier rejection (drawn as o).
pub const DETECTION: Rgb = BLUE;
/// A detection rejected as an outlier (drawn as ×).
pub const OUTLIER: Rgb = VERMILLION;
/// The smooth path in a time plot, and the trail in the overlay.
pub const SMOOTH: Rgb = BLUISH_GREEN;
/// The synthetic demonstration's ground truth.
pub const TRUTH: Rgb = REDDISH_PURPLE;
/// The planned arm path (the smooth path scaled into the workspace).
pub const PLANNED: Rgb = BLUISH_GREEN;
/// What the quantised servo commands execute (forward kinematics).
pub const EXECUTED: Rgb = Rgb(30, 30, 30);
/// Joint 1 (shoulder, θ1).
pub const SHOULDER: Rgb = BLUE;
/// Joint 2 (elbow, θ2).
pub const ELBOW: Rgb = ORANGE;
/// A limit the data must stay inside: joint limits, speed limits, the
/// frame budget and the latency target.
pub const LIMIT: Rgb = VERMILLION;
/// The reachable workspace (area fill).
pub const WORKSPACE: Rgb = Rgb(222, 233, 244);
/// The workspace's inscribed rectangle.
pub const RECTANGLE: Rgb = SKY_BLUE;
/// The drawn arm's links.
pub const ARM: Rgb = Rgb(60, 60, 60);
/// The hand's landmark skeleton in the overlay (pale, under the marks).
pub const HAND: Rgb = Rgb(160, 230, 230);
/// Text, axes and outlines.
pub const INK: Rgb = Rgb(40, 40, 40);
/// Grid lines and secondary marks.
pub const GRID: Rgb = Rgb(200, 200, 200);

/// Colours for a list of series with no role of their own (bench runs).
pub const SERIES: [Rgb; 7] = [
    BLUE,
    ORANGE,
    BLUISH_GREEN,
    REDDISH_PURPLE,
    SKY_BLUE,
    VERMILLION,
    Rgb(120, 120, 120),
];

/// Viridis at 9 stops (matplotlib's values), interpolated linearly.
const VIRIDIS: [Rgb; 9] = [
    Rgb(68, 1, 84),
    Rgb(71, 45, 123),
    Rgb(59, 82, 139),
    Rgb(44, 114, 142),
    Rgb(33, 145, 140),
    Rgb(40, 174, 128),
    Rgb(94, 201, 98),
    Rgb(173, 220, 48),
    Rgb(253, 231, 37),
];

/// The colour of time `f` through a clip (0 = start, 1 = end; clamped).
pub fn time_colour(f: f64) -> Rgb {
    let f = if f.is_finite() {
        f.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = f * (VIRIDIS.len() - 1) as f64;
    let i = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let u = x - i as f64;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    let mix = |p: u8, q: u8| (p as f64 + (q as f64 - p as f64) * u).round() as u8;
    Rgb(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_runs_from_dark_to_light_and_clamps() {
        assert_eq!(time_colour(0.0), VIRIDIS[0]);
        assert_eq!(time_colour(1.0), VIRIDIS[8]);
        assert_eq!(time_colour(-3.0), VIRIDIS[0]);
        assert_eq!(time_colour(f64::NAN), VIRIDIS[0]);
        let lum = |c: Rgb| 0.3 * c.0 as f64 + 0.59 * c.1 as f64 + 0.11 * c.2 as f64;
        let mut last = -1.0;
        for k in 0..=20 {
            let l = lum(time_colour(k as f64 / 20.0));
            assert!(l > last, "viridis gets lighter");
            last = l;
        }
    }

    #[test]
    fn bgr_swaps_and_lighten_reaches_white() {
        assert_eq!(Rgb(1, 2, 3).bgr(), [3.0, 2.0, 1.0, 0.0]);
        assert_eq!(Rgb(0, 100, 200).lighten(1.0), Rgb(255, 255, 255));
        assert_eq!(Rgb(0, 100, 200).lighten(0.0), Rgb(0, 100, 200));
    }
}
