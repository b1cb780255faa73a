//! The live command sink's link to the arm: the firmware protocol over a
//! serial port ([`crate::arm::serial`]), one target per command, sent as soon
//! as the command arrives (the camera paces a live pipeline).
//!
//! As in [`crate::arm::playback`]: the firmware's speed limit comes from the arm
//! file's joint speeds; before the first command the arm moves to it at the
//! approach speed (printing "moving to start pose"; commands that arrive
//! meanwhile wait in the pipeline's queue); at the end it returns to the
//! arm file's rest pose, unless the run was stopped by Ctrl-C/SIGTERM
//! (then it holds where it is).

use crate::arm::playback::{approach_step_us, playing_step_us, rest_pulses};
use crate::arm::serial::{LinkEvent, LinkReport, SerialArm, SerialConfig};
use crate::arm::Arm;
use crate::msg::CommandMsg;
use crate::stages::command::node::CommandsConfig;
use crate::stages::load_arm;
use crate::stages::SinkError;

/// An open, configured arm.
pub struct LiveLink {
    link: SerialArm,
    arm: Arm,
    started: bool,
}

impl LiveLink {
    /// Opens, handshakes and configures the arm; fails with the port's error.
    /// Opens the arm on `port` with `cfg`'s baud rate and arm.
    pub fn open(cfg: &CommandsConfig, port: &str) -> Result<Self, SinkError> {
        let arm = load_arm(cfg.arm.as_deref())?;
        rest_pulses(&arm).map_err(|e| SinkError::Other(e.to_string()))?;
        let serial = SerialConfig {
            baud: cfg.baud,
            max_step_us: playing_step_us(&arm),
            ..SerialConfig::default()
        };
        let mut link = SerialArm::open_for_arm(port, &arm, &serial)
            .map_err(|e| SinkError::Other(e.to_string()))?;
        link.set_observer(|e: &LinkEvent| {
            if let LinkEvent::Approaching { what, to_us, .. } = e {
                eprintln!(
                    "mimic: moving to {what} [{}, {}] µs at the approach speed",
                    to_us[0], to_us[1]
                );
            }
        });
        Ok(Self {
            link,
            arm,
            started: false,
        })
    }

    /// Sends one command's pulses (the first after the move to it).
    pub fn send(&mut self, c: &CommandMsg) -> Result<(), String> {
        if !self.started {
            self.started = true;
            let rest = rest_pulses(&self.arm).map_err(|e| e.to_string())?;
            // Ctrl-C during the move stops it (the arm holds).
            let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            let _watch = crate::engine::signals::watch(stop.clone());
            self.link
                .approach(
                    "start pose",
                    c.pulse_us,
                    approach_step_us(&self.arm),
                    rest,
                    Some(&*stop),
                )
                .map_err(|e| e.to_string())?;
        }
        self.link
            .send_target(c.pulse_us)
            .map(|_| ())
            .map_err(|e| e.to_string())
    }

    /// The device's newest answer: the pulses it outputs, and the targets
    /// acknowledged and refused so far.
    pub fn acknowledged(&self) -> Option<([u16; 2], u64, u64)> {
        let r = self.link.report();
        let out = r.device?.out;
        let out = out.as_slice();
        let pulse = |j: usize| out.get(j).copied().unwrap_or(0);
        Some(([pulse(0), pulse(1)], r.acked, r.refused))
    }

    /// Waits for the last acknowledgements; what the arm did with the
    /// commands. An arm that refused or never acknowledged them is an error.
    pub fn finish(mut self) -> Result<LinkReport, SinkError> {
        let rest = rest_pulses(&self.arm).map_err(|e| SinkError::Other(e.to_string()))?;
        if let (true, false, Some(r)) = (self.started, crate::engine::signals::requested(), rest) {
            self.link
                .approach("rest pose", r, approach_step_us(&self.arm), None, None)
                .map_err(|e| SinkError::Other(e.to_string()))?;
        }
        let r = self
            .link
            .finish()
            .map_err(|e| SinkError::Other(e.to_string()))?;
        r.check().map_err(SinkError::Other)?;
        Ok(r)
    }
}
