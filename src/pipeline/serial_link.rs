//! The live command sink's link to the arm: the firmware protocol over a
//! serial port ([`crate::serial_arm`]), one target per command, sent as soon
//! as the command arrives (the camera paces a live pipeline).

use crate::msg::CommandMsg;
use crate::pipeline::nodes::load_arm;
use crate::pipeline::sinks::SinkError;
use crate::pipeline::stages::CommandsConfig;
use crate::serial_arm::{SerialArm, SerialConfig};

/// A function sending one command to the arm of `cfg.port`.
pub type SendCommand = Box<dyn FnMut(&CommandMsg) -> Result<(), String> + Send>;

/// Opens, handshakes and configures the arm; fails with the port's error.
pub fn open(cfg: &CommandsConfig) -> Result<SendCommand, SinkError> {
    let arm = load_arm(cfg.arm.as_deref())?;
    let serial = SerialConfig {
        baud: cfg.baud,
        ..SerialConfig::default()
    };
    let mut link = SerialArm::open_for_arm(&cfg.port, &arm, &serial)
        .map_err(|e| SinkError::Other(e.to_string()))?;
    Ok(Box::new(move |c: &CommandMsg| {
        link.send_target(c.pulse_us)
            .map(|_| ())
            .map_err(|e| e.to_string())
    }))
}
