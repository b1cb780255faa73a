//! The live view as a pipeline sink: frames, detections and commands on
//! latest-only connections. The engine waits on the commands when the view
//! has them (each one shows the frame it is for), else on the frames.

use crate::engine::stage::{Outcome, Received, RunCtx, Sink, StageError};
use crate::msg::MessageType;
use crate::stages::view::ViewNode;

impl Sink for ViewNode {
    fn take(&mut self, m: Received<'_>, _ctx: &RunCtx) -> Result<(), StageError> {
        match m {
            Received::Frame(f) => self.frame(f.header(), f.pixels())?,
            Received::Detection(d) => self.detection(d),
            Received::Command(c) => self.command(c)?,
            Received::RecordStatus(r) => self.record_status(r),
            Received::Ack(a) => self.ack(a),
            other => return Err(format!("the view does not take {}", other.ty()).into()),
        }
        Ok(())
    }

    fn connect(&mut self, connected: &[MessageType]) -> usize {
        // Without commands (a recording) each frame is shown as it comes.
        self.set_paired(connected.contains(&MessageType::Command));
        connected
            .iter()
            .position(|t| *t == MessageType::Command)
            .or_else(|| connected.iter().position(|t| *t == MessageType::Frame))
            .unwrap_or(0)
    }

    fn idle(&mut self, dropped: &[(MessageType, u64)], _ctx: &RunCtx) -> Result<(), StageError> {
        let of = |ty| dropped.iter().find(|d| d.0 == ty).map_or(0, |d| d.1);
        self.set_skipped(of(MessageType::Frame), of(MessageType::Command));
        Ok(ViewNode::idle(self)?)
    }

    fn sent(&self) -> Option<u64> {
        Some(self.frames_shown())
    }

    fn finish(
        self: Box<Self>,
        _complete: bool,
        _ctx: &RunCtx,
    ) -> Result<Option<Box<dyn Outcome>>, StageError> {
        ViewNode::finish(*self);
        Ok(None)
    }
}
