//! The live view as a pipeline sink: frames, detections and commands on
//! latest-only connections. The engine waits on the commands when the view
//! has them (each one shows the frame it is for), else on the frames.

use crate::engine::stage::{Ending, Received, RunCtx, Sink, StageError};
use crate::msg::MessageType;
use crate::stages::view::ViewNode;
use serde::Deserialize;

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

    fn finish(self: Box<Self>, _complete: bool, _ctx: &RunCtx) -> Ending {
        ViewNode::finish(*self);
        Ok(None)
    }
}

/// The live view (`mimic mirror --view`): a web page with the camera
/// image and overlay, the arm and the readouts.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ViewConfig {
    /// Address and port to serve the page on; anything but loopback is
    /// reachable from the network (a warning says so).
    pub addr: String,
    /// JPEG quality, 10..=100.
    pub quality: i32,
    /// The most frames per second encoded for the page.
    pub max_fps: f64,
    /// Frames wider than this are scaled down before encoding, pixels.
    pub max_width: i32,
    /// Arm file, for the arm drawing and its workspace.
    pub arm: Option<String>,
    /// Seconds of e2e latency the p50/p99 readouts and the plot cover.
    pub window_s: f64,
    /// Stamp each frame's `seq` into its top-left corner as 16 black/white
    /// blocks, so a page can tell which frame it shows (latency
    /// measurements of the page itself).
    pub stamp: bool,
}

impl Default for ViewConfig {
    fn default() -> Self {
        Self {
            addr: "127.0.0.1:8080".into(),
            quality: 75,
            max_fps: 30.0,
            max_width: 960,
            arm: None,
            window_s: 5.0,
            stamp: false,
        }
    }
}
