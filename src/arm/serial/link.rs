//! The byte-level side: the open port and its reader thread, writing a
//! frame, waiting for one during the handshake, the device's clock.

use std::io::{self, Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender};
use serialport::TTYPort;

use crate::arm::protocol::{Decoder, EncodeError, Frame, FrameError, MAX_WIRE};

use super::error::lost_reason;
use super::SerialArmError;

pub(super) enum Incoming {
    /// A frame and when the reader thread received it.
    Frame(Frame, Instant),
    Bad(FrameError),
    Lost(String),
}

/// An open, configured port and its reader thread.
pub(super) struct Link {
    pub(super) port: TTYPort,
    pub(super) rx: Receiver<Incoming>,
    pub(super) stop: Arc<AtomicBool>,
    pub(super) reader: Option<JoinHandle<()>>,
}

impl Drop for Link {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.reader.take() {
            // The reader wakes at least every READ_POLL; a panic there has
            // already been reported by the runtime.
            let _ = h.join();
        }
    }
}

/// Read timeout of the reader thread: how quickly it notices `stop`.
pub(super) const READ_POLL: Duration = Duration::from_millis(50);

/// Unwraps the device's 32-bit µs clock against the host clock.
pub(super) struct DeviceClock {
    pub(super) host0: Instant,
    pub(super) last_dev: u32,
    pub(super) dev_elapsed_us: u64,
    pub(super) host_elapsed: Duration,
}

impl DeviceClock {
    pub(super) fn update(&mut self, host: Instant, dev: u32) {
        self.dev_elapsed_us += u64::from(dev.wrapping_sub(self.last_dev));
        self.last_dev = dev;
        self.host_elapsed = host.saturating_duration_since(self.host0);
    }

    pub(super) fn ratio(&self) -> Option<f64> {
        let h = self.host_elapsed.as_secs_f64();
        (h > 0.5).then(|| self.dev_elapsed_us as f64 * 1e-6 / h)
    }
}

pub(super) fn write_frame(port: &mut TTYPort, frame: &Frame) -> Result<(), LinkFailure> {
    let mut buf = [0u8; MAX_WIRE];
    let n = frame.encode(&mut buf).map_err(LinkFailure::Encode)?;
    port.write_all(&buf[..n]).map_err(LinkFailure::Io)
}

/// Failures below the port-name level, named by the caller.
pub(super) enum LinkFailure {
    Io(io::Error),
    Encode(EncodeError),
}

impl LinkFailure {
    pub(super) fn into_error(self, port: &str) -> SerialArmError {
        match self {
            LinkFailure::Io(source) => SerialArmError::Io {
                port: port.into(),
                source,
            },
            LinkFailure::Encode(source) => SerialArmError::Encode {
                port: port.into(),
                source,
            },
        }
    }
}

/// Bytes seen during the handshake: all of them, and those in valid frames.
#[derive(Default)]
pub(super) struct Traffic {
    received: usize,
    in_frames: usize,
}

impl Traffic {
    /// Bytes that were not part of any valid frame (noise, garbage).
    pub(super) fn noise(&self) -> usize {
        self.received.saturating_sub(self.in_frames)
    }
}

/// Waits on the port itself (before the reader thread exists) for a frame
/// that `want` accepts. Returns the frame, or `Ok(None)` on timeout.
pub(super) fn await_frame(
    port: &mut TTYPort,
    decoder: &mut Decoder,
    until: Instant,
    traffic: &mut Traffic,
    mut want: impl FnMut(&Frame) -> bool,
) -> io::Result<Option<Frame>> {
    let mut buf = [0u8; 256];
    loop {
        if Instant::now() >= until {
            return Ok(None);
        }
        let n = match port.read(&mut buf) {
            Ok(n) => n,
            Err(e) if e.kind() == io::ErrorKind::TimedOut => continue,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        traffic.received += n;
        for &b in &buf[..n] {
            let frame_len = decoder.pending() + 1;
            if let Some(Ok(f)) = decoder.push(b) {
                traffic.in_frames += frame_len;
                if want(&f) {
                    return Ok(Some(f));
                }
            }
        }
    }
}

pub(super) fn read_loop(mut port: TTYPort, tx: Sender<Incoming>, stop: Arc<AtomicBool>) {
    let mut decoder = Decoder::new();
    let mut buf = [0u8; 512];
    while !stop.load(Ordering::Relaxed) {
        match port.read(&mut buf) {
            Ok(0) => {
                let _ = tx.send(Incoming::Lost("end of file on the port".into()));
                return;
            }
            Ok(n) => {
                for &b in &buf[..n] {
                    let item = match decoder.push(b) {
                        Some(Ok(f)) => Incoming::Frame(f, Instant::now()),
                        Some(Err(e)) => Incoming::Bad(e),
                        None => continue,
                    };
                    if tx.send(item).is_err() {
                        return; // the sink is gone
                    }
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
                ) => {}
            Err(e) => {
                let _ = tx.send(Incoming::Lost(lost_reason(&e)));
                return;
            }
        }
    }
}
