//! Stage 3 as a pipeline node: the sliding-window link-distance rule.

use crate::engine::stage::{RunCtx, Stage, StageError};
use crate::msg::DetectionMsg;
use crate::stages::outlier::{Decision, OnlineLinkFilter};
use crate::stages::registry;
use crate::stages::NodeError;

/// Stage 3 live: the sliding-window link-distance rule.
pub struct OutlierNode {
    filter: OnlineLinkFilter,
}

impl OutlierNode {
    pub fn new(cfg: &registry::OutlierConfig) -> Result<Self, NodeError> {
        Ok(Self {
            filter: OnlineLinkFilter::new(cfg.k, cfg.statistic, cfg.window)?,
        })
    }

    pub fn process(&mut self, mut m: DetectionMsg) -> DetectionMsg {
        if m.detected != 0 {
            m.kept = match self.filter.push(m.frame, [m.x_px, m.y_px]) {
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
    fn process(
        &mut self,
        m: &DetectionMsg,
        _: &RunCtx,
    ) -> Result<Option<DetectionMsg>, StageError> {
        Ok(Some(OutlierNode::process(self, *m)))
    }
}
