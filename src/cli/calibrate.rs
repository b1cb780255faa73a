//! `mimic calibrate`: the terminal step-through of [`mimic::arm::calibrate`],
//! in raw mode, moving the arm as the keys say.

use std::io::{IsTerminal, Read, Write};
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;

use mimic::arm::calibrate::{diff, Calibration, Key, Step, HELP};
use mimic::arm::playback::{approach_step_us, rest_pulses};
use mimic::arm::protocol::PulseRange;
use mimic::arm::serial::{self, SerialArm, SerialConfig};
use mimic::arm::Arm;

#[derive(Args)]
pub struct CalibrateArgs {
    /// Serial port of the arm (see `mimic ports`)
    #[arg(long, env = "MIMIC_SERIAL")]
    pub serial: String,
    /// The arm file to start from (default: built-in)
    #[arg(long, env = "MIMIC_ARM")]
    pub arm: Option<PathBuf>,
    /// Where to write the calibrated arm file (must not exist)
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = serial::DEFAULT_BAUD)]
    pub baud: u32,
}

/// The terminal in raw mode (keys one by one, no echo) until dropped.
struct RawMode {
    saved: libc::termios,
}

impl RawMode {
    fn enter() -> std::io::Result<RawMode> {
        // SAFETY: tcgetattr fills the termios struct it is given (zeroed
        // first, a valid bit pattern for this plain C struct); fd 0 is open.
        let mut t: libc::termios = unsafe { std::mem::zeroed() };
        if unsafe { libc::tcgetattr(0, &mut t) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
        let saved = t;
        // SAFETY: cfmakeraw only edits the struct; tcsetattr reads it.
        unsafe { libc::cfmakeraw(&mut t) };
        if unsafe { libc::tcsetattr(0, libc::TCSANOW, &t) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(RawMode { saved })
    }
}

impl Drop for RawMode {
    /// Ends the status line and gives the terminal back (on every way out,
    /// errors included, so the error is on a line of its own).
    fn drop(&mut self) {
        let mut out = std::io::stdout();
        let _ = out.write_all(b"\r\n");
        let _ = out.flush();
        // SAFETY: restores the settings read in `enter` on the same fd.
        unsafe { libc::tcsetattr(0, libc::TCSANOW, &self.saved) };
    }
}

/// Takes the keys off the front of what the terminal sent (arrow keys are
/// 3 bytes); an escape sequence cut off at the end stays in `pending` for
/// the next read.
fn keys(pending: &mut Vec<u8>) -> Vec<Key> {
    let mut out = Vec::new();
    let mut k = 0;
    while k < pending.len() {
        let n = if pending[k] == 0x1b {
            if pending.len() < k + 3 {
                break; // the rest of the sequence is still coming
            }
            3
        } else {
            1
        };
        if let Some(key) = Key::parse(&pending[k..k + n]) {
            out.push(key);
        }
        k += n;
    }
    pending.drain(..k);
    out
}

pub fn cmd_calibrate(a: CalibrateArgs) -> Result<()> {
    let old = Arm::load_or_default(a.arm.as_deref())?;
    if a.out.exists() {
        bail!(
            "{} exists: give --out a new file (nothing is overwritten)",
            a.out.display()
        );
    }
    if !std::io::stdin().is_terminal() {
        bail!("mimic calibrate reads keys from a terminal, and stdin is not one");
    }
    // The keys may go past the old file's pulse range (it may be wrong),
    // to the usual servo range at least.
    let range = (
        old.shoulder_servo
            .min_us
            .min(old.elbow_servo.min_us)
            .min(500),
        old.shoulder_servo
            .max_us
            .max(old.elbow_servo.max_us)
            .max(2500),
    );
    let step = approach_step_us(&old);
    let serial = SerialConfig {
        baud: a.baud,
        // Every move at the approach speed.
        max_step_us: step,
        // An unplugged arm ends the calibration at once.
        reconnect_timeout: None,
        ..SerialConfig::default()
    };
    let limits = [PulseRange {
        min_us: range.0,
        max_us: range.1,
    }; 2];
    let mut link = SerialArm::open(&a.serial, limits, &serial)?;
    let mut cal = Calibration::new(&old, range);
    eprintln!("mimic: moving to start pose (each joint at the middle of its range)");
    link.approach("start pose", cal.pulses(), step, rest_pulses(&old)?, None)?;
    let raw = RawMode::enter().context("switching the terminal to raw mode")?;
    let mut term = std::io::stdout();
    write!(term, "{HELP}\r\n")?;
    let mut stdin = std::io::stdin().lock();
    let mut buf = [0u8; 64];
    let mut pending = Vec::new();
    'keys: loop {
        write!(term, "\r\x1b[K{}", cal.status_line())?;
        term.flush()?;
        let n = stdin.read(&mut buf).context("reading the keys")?;
        if n == 0 {
            drop(raw);
            bail!("the terminal closed: nothing written");
        }
        pending.extend_from_slice(&buf[..n]);
        for key in keys(&mut pending) {
            match cal.key(key) {
                Step::Move => {
                    link.send_target(cal.pulses())?;
                }
                Step::Stay => {}
                Step::NextJoint => write!(term, "\r\n")?,
                Step::Done => break 'keys,
                Step::Quit => {
                    drop(raw);
                    bail!("calibration left: nothing written");
                }
            }
        }
    }
    write!(term, "\r\x1b[K{}", cal.status_line())?;
    drop(raw);
    let new = cal.finish()?;
    let text = new.to_toml();
    let tmp = a.out.with_extension("toml.partial");
    std::fs::write(&tmp, &text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &a.out).with_context(|| format!("writing {}", a.out.display()))?;
    link.finish()?.check().map_err(anyhow::Error::msg)?;
    let origin = a
        .arm
        .as_ref()
        .map_or("the built-in arm".to_string(), |p| p.display().to_string());
    println!("wrote {}; changes against {origin}:", a.out.display());
    let lines = diff(&old.to_toml(), &text);
    if lines.is_empty() {
        println!("  (none)");
    }
    for l in lines {
        println!("  {l}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bytes_split_into_keys() {
        let mut b = b"+\x1b[C0\x1b[Bq\x1b[".to_vec();
        assert_eq!(
            keys(&mut b),
            vec![
                Key::Plus,
                Key::Right,
                Key::Mark(mimic::arm::calibrate::Mark::Zero),
                Key::Down,
                Key::Quit
            ]
        );
        assert_eq!(b, b"\x1b[");
        b.push(b'A');
        assert_eq!(keys(&mut b), vec![Key::Up]);
        assert!(b.is_empty());
    }
}
