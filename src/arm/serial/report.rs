//! What the link tells its user: events as they happen, and a report of the run.

use std::time::Duration;

use crate::arm::protocol::{FirmwareVersion, Outcome, Pulses, Status};

use super::{Lateness, JOINTS};

/// A send later than this counts in [`LinkReport::late_sends`] (s).
pub const LATE_SEND_S: f64 = 0.010;

/// What happened on the link, for the user (the CLI prints these).
#[derive(Clone, Debug, PartialEq)]
pub enum LinkEvent {
    Connected {
        port: String,
        firmware: FirmwareVersion,
    },
    /// The firmware's watchdog tripped: it holds `holding_us`.
    WatchdogTripped {
        holding_us: Pulses,
    },
    /// The firmware refused a frame (it stays where it was).
    Refused {
        seq: u16,
        outcome: Outcome,
    },
    /// The port disappeared or failed; the arm holds until it is back.
    Lost {
        reason: String,
    },
    Reconnected {
        after: Duration,
        skipped: u64,
    },
    /// Moving to `to_us` (`what`: "start pose", "rest pose", …) at most
    /// `step_us` per 20 ms period, from `from_us` where the firmware said
    /// the arm was; `None` when it did not know (it had output nothing
    /// yet): then from `assumed_us` (output at once), or, without it, `to_us`
    /// is output at once.
    Approaching {
        what: &'static str,
        from_us: Option<[u16; JOINTS]>,
        assumed_us: Option<[u16; JOINTS]>,
        to_us: [u16; JOINTS],
        step_us: u16,
    },
}

/// Receives [`LinkEvent`]s on the sending thread.
pub type Observer = Box<dyn FnMut(&LinkEvent) + Send>;

/// A period during which the link was down.
#[derive(Clone, Debug, PartialEq)]
pub struct Outage {
    pub reason: String,
    pub duration: Duration,
    /// Frames whose time passed meanwhile (not sent).
    pub skipped: u64,
}

/// The link's account of a run.
#[derive(Clone, Debug, PartialEq)]
pub struct LinkReport {
    pub port: String,
    pub firmware: FirmwareVersion,
    /// Targets written to the port.
    pub sent: u64,
    /// Targets the firmware acknowledged as accepted.
    pub acked: u64,
    /// Frames the firmware refused.
    pub refused: u64,
    /// Frames not sent: link down, or already past the next frame's time.
    pub skipped: u64,
    /// Lateness of the sends against their deadlines.
    pub lateness: Lateness,
    /// Sends more than [`LATE_SEND_S`] late (a busy machine): such a frame
    /// may reach the firmware within one 20 ms servo period of the next
    /// one, and then only the later of the two is output.
    pub late_sends: u64,
    /// Round trip target → acknowledgement: mean and max (s).
    pub ack_mean_s: f64,
    pub ack_max_s: f64,
    /// Corrupted frames received from the device.
    pub bad_frames_received: u64,
    /// The device's last status (its counters: bad frames, clamped values…).
    pub device: Option<Status>,
    /// Unsolicited watchdog reports received.
    pub watchdog_reports: u64,
    pub outages: Vec<Outage>,
    /// Device clock rate over host clock rate during the run (1.0 = exact);
    /// for the simulator this is its speed relative to real time.
    pub device_clock_ratio: Option<f64>,
}

impl LinkReport {
    /// An arm that refused commands, or never acknowledged the ones it was
    /// sent, did not do what it was told: an error naming the counts.
    pub fn check(&self) -> Result<(), String> {
        if self.refused > 0 || (self.sent > 0 && self.acked == 0) {
            return Err(format!(
                "the arm on {} acknowledged {} of {} targets and refused {} ({} not sent)",
                self.port, self.acked, self.sent, self.refused, self.skipped
            ));
        }
        Ok(())
    }
}

/// Result of one send attempt.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sent {
    /// Written with this sequence number.
    Frame(u16),
    /// Not written: the link is down (the arm holds).
    Skipped,
}
