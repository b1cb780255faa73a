//! Stage 3 as a pipeline node: the sliding-window link-distance rule.

use crate::engine::stage::{Processed, RunCtx, Stage};
use crate::msg::DetectionMsg;
use crate::stages::outlier::{Decision, OnlineLinkFilter, Statistic};
use serde::Deserialize;

/// Stage 3 live: the sliding-window link-distance rule.
pub struct OutlierNode {
    filter: OnlineLinkFilter,
}

impl OutlierNode {
    pub fn new(cfg: &OutlierConfig) -> Result<Self, crate::stages::outlier::OutlierError> {
        Ok(Self {
            filter: OnlineLinkFilter::new(cfg.k, cfg.statistic, cfg.window)?
                .with_min_radii(cfg.min_radii)?,
        })
    }

    pub fn process(&mut self, mut m: DetectionMsg) -> DetectionMsg {
        if m.detected != 0 {
            m.kept = match self
                .filter
                .push_sized(m.frame, [m.x_px, m.y_px], m.radius_px)
            {
                Decision::Accept => 1,
                Decision::Reject => 0,
            };
        } else {
            m.kept = 0;
        }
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
        }
    }
}
