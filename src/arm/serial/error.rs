//! What goes wrong on the link: one error type whose messages name the port,
//! and how a failed open, read or write is put into words.

use std::io;
use std::time::Duration;

use thiserror::Error;

use crate::arm::protocol::{EncodeError, FirmwareVersion, Outcome};

/// Why the arm link failed. Every message names the port.
#[derive(Debug, Error)]
pub enum SerialArmError {
    #[error(
        "serial port {port} does not exist (is the arm plugged in? `mimic ports` lists the ports)"
    )]
    PortMissing { port: String },
    #[error("serial port {port} is busy: another program has it open")]
    PortBusy { port: String },
    #[error(
        "serial port {port}: permission denied (on Linux, join the dialout group and log in again)"
    )]
    PermissionDenied { port: String },
    #[error("serial port {port} cannot be opened: {reason}")]
    Open { port: String, reason: String },
    #[error(
        "{port}: no answer to the handshake within {} ms at {baud} baud ({})",
        .waited.as_millis(),
        no_answer_hint(*.noise_bytes)
    )]
    NoAnswer {
        port: String,
        baud: u32,
        waited: Duration,
        noise_bytes: usize,
    },
    #[error(
        "{port}: the firmware (version {firmware}) speaks protocol version {device}, this mimic \
         speaks version {host}: flash firmware/build/mimic_arm.hex from this checkout"
    )]
    VersionMismatch {
        port: String,
        device: u8,
        host: u8,
        firmware: FirmwareVersion,
    },
    #[error("{port}: the firmware drives {device} joints, the arm has {host}")]
    JointCount {
        port: String,
        device: u8,
        host: usize,
    },
    #[error(
        "{port}: the {joint} range {min_us}..{max_us} µs is outside what the firmware accepts \
         ({device_min_us}..{device_max_us} µs)"
    )]
    LimitsUnsupported {
        port: String,
        joint: &'static str,
        min_us: u16,
        max_us: u16,
        device_min_us: u16,
        device_max_us: u16,
    },
    #[error("{port}: the firmware refused the configuration: {outcome}")]
    ConfigRefused { port: String, outcome: Outcome },
    #[error("{port}: the firmware refused the move to the {what}: {outcome}")]
    MoveRefused {
        port: String,
        what: &'static str,
        outcome: Outcome,
    },
    #[error("{port}: no answer to {what} within {} ms", .waited.as_millis())]
    Timeout {
        port: String,
        what: &'static str,
        waited: Duration,
    },
    #[error("{port}: link lost ({reason}) and not back within {} ms", .waited.as_millis())]
    Disconnected {
        port: String,
        reason: String,
        waited: Duration,
    },
    #[error("{port}: {source}")]
    Io {
        port: String,
        #[source]
        source: io::Error,
    },
    #[error("{port}: {source}")]
    Encode {
        port: String,
        #[source]
        source: EncodeError,
    },
    #[error("cannot list serial ports: {reason}")]
    List { reason: String },
}

fn no_answer_hint(noise_bytes: usize) -> String {
    if noise_bytes == 0 {
        "nothing received: is the mimic firmware flashed and running?".into()
    } else {
        format!(
            "{noise_bytes} bytes of noise received: wrong baud rate, or not the mimic firmware?"
        )
    }
}

pub(super) fn open_error(port: &str, e: serialport::Error) -> SerialArmError {
    let port = port.to_string();
    match e.kind {
        serialport::ErrorKind::NoDevice => SerialArmError::PortBusy { port },
        serialport::ErrorKind::Io(io::ErrorKind::NotFound) => SerialArmError::PortMissing { port },
        serialport::ErrorKind::Io(io::ErrorKind::PermissionDenied) => {
            SerialArmError::PermissionDenied { port }
        }
        _ => SerialArmError::Open {
            port,
            reason: e.description,
        },
    }
}

/// How a failed read or write on the port is reported.
pub(super) fn lost_reason(e: &io::Error) -> String {
    if e.kind() == io::ErrorKind::BrokenPipe {
        "the port hung up (cable pulled?)".to_string()
    } else {
        e.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_answer_hints_at_the_cause() {
        assert!(no_answer_hint(0).contains("flashed"));
        assert!(no_answer_hint(12).contains("wrong baud"));
    }
}
