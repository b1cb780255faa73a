//! Stage 3 as a pipeline node: the sliding-window link-distance rule.

use crate::engine::stage::{Processed, RunCtx, Stage};
use crate::msg::DetectionMsg;
use crate::stages::outlier::reacquire::{OnlineReacquire, Reacquire, Seen, Verdict};
use crate::stages::outlier::{Decision, OnlineLinkFilter, Statistic};
use serde::Deserialize;

/// Stage 3 live: the sliding-window link-distance rule, after the
/// re-acquisition rule (`reacquire`).
pub struct OutlierNode {
    filter: OnlineLinkFilter,
    reacquire: OnlineReacquire,
}

impl OutlierNode {
    pub fn new(cfg: &OutlierConfig) -> Result<Self, crate::stages::outlier::OutlierError> {
        Ok(Self {
            filter: OnlineLinkFilter::new(cfg.k, cfg.statistic, cfg.window)?
                .with_min_radii(cfg.min_radii)?,
            reacquire: OnlineReacquire::new(Reacquire {
                radii: cfg.reacquire_radii,
                ..Reacquire::default()
            })?,
        })
    }

    pub fn process(&mut self, mut m: DetectionMsg) -> DetectionMsg {
        m.kept = 0;
        m.restart = 0;
        if m.detected == 0 {
            return m;
        }
        let seen = Seen::new(
            m.frame,
            [m.x_px, m.y_px],
            m.radius_px,
            m.source == DetectionMsg::SOURCE_LANDMARKS,
            [m.width as f64, m.height as f64],
        );
        let kept = match self.reacquire.judge(&seen) {
            // Not the hand: the link filter never sees it.
            Verdict::Reject => false,
            verdict => {
                // The network's hand far from the model-free run before it:
                // that run was something else, and its links say nothing
                // of this hand.
                if verdict == Verdict::Restart {
                    self.filter.reset();
                    m.restart = 1;
                }
                let kept =
                    self.filter.push_sized(m.frame, seen.point, seen.radius) == Decision::Accept;
                if kept || seen.network {
                    self.reacquire.used(seen);
                }
                kept
            }
        };
        m.kept = u8::from(kept);
        m
    }
}

impl Stage for OutlierNode {
    type In = DetectionMsg;
    type Out = DetectionMsg;
    fn process(&mut self, m: &DetectionMsg, _: &RunCtx) -> Processed<DetectionMsg> {
        Ok(Some(OutlierNode::process(self, *m)))
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct OutlierConfig {
    pub k: f64,
    pub statistic: Statistic,
    pub window: usize,
    /// Links (per frame) no longer than this many palm radii of the
    /// detection are never outliers: the onset of a fast move after a rest.
    pub min_radii: f64,
    /// The landmark network's hand farther than this many of its palm
    /// radius from the model-free run just before it restarts the track
    /// (0: never); see `stages::outlier::reacquire`.
    pub reacquire_radii: f64,
}

impl Default for OutlierConfig {
    fn default() -> Self {
        Self {
            // The window's statistic is local: in a slow stretch its σ is small
            // and the fast stretch after it looks like outliers. k = 3 over 30
            // links rejects what the batch rule (k = 2 over the whole clip)
            // rejects, measured on the synthetic clips.
            k: 3.0,
            statistic: Statistic::MeanStd,
            window: 30,
            min_radii: 1.0,
            reacquire_radii: Reacquire::default().radii,
        }
    }
}
