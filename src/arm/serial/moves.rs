//! Moving gently to a pose under a speed limit, and holding where the arm is.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::arm::protocol::{MsgType, Outcome, Status};

use super::{sleep_until, LinkEvent, SerialArm, SerialArmError, JOINTS};

impl SerialArm {
    /// Moves the arm from wherever the firmware says it is to `to`, every
    /// pulse changing by at most `step_us` per 20 ms PWM period: the
    /// firmware's speed limit is set to `step_us` for the move (and set
    /// back afterwards), and `to` is sent every [`APPROACH_RESEND`] (which
    /// feeds the watchdog) until the output has arrived.
    ///
    /// Servos report no position: a firmware that has output no pulse yet
    /// (just powered up or reset, as an Uno is when its port opens) does not
    /// know where they are, and its first target is output at once. Then
    /// `assume_from` (the arm's rest pose, where it was left last time) is
    /// sent first, and the move starts from there; without it `to` is
    /// output directly ([`Approach::jumped`]).
    ///
    /// The targets of the move are not counted in the
    /// [`LinkReport`](super::LinkReport)'s sent/acknowledged figures
    /// (refusals are). Stops early, holding ([`hold`](Self::hold)), when
    /// `cancel` becomes true.
    pub fn approach(
        &mut self,
        what: &'static str,
        to: [u16; JOINTS],
        step_us: u16,
        assume_from: Option<[u16; JOINTS]>,
        cancel: Option<&AtomicBool>,
    ) -> Result<Approach, SerialArmError> {
        let started = Instant::now();
        let step_us = step_us.max(1);
        let st = self.request_status()?;
        let known = active_pulses(&st);
        let (sent0, acked0, skipped0) = (self.report.sent, self.report.acked, self.report.skipped);
        let refused0 = self.report.refused;
        let playing_step = self.cfg.max_step_us;
        self.set_max_step_us(step_us)?;
        let mut result = Approach {
            from_us: known,
            to_us: to,
            step_us,
            jumped: false,
            assumed: false,
            cancelled: false,
            duration: Duration::ZERO,
        };
        self.emit(LinkEvent::Approaching {
            what,
            from_us: known,
            assumed_us: if known.is_none() { assume_from } else { None },
            to_us: to,
            step_us,
        });
        let from = match (known, assume_from) {
            (Some(f), _) => f,
            (None, Some(a)) => {
                // Output at once: the arm is taken to be there already. It
                // is held there for a few periods (the servos wake up
                // where they are) before the move starts.
                self.send_target(a)?;
                sleep_until(Instant::now() + Duration::from_millis(60), cancel);
                result.assumed = true;
                a
            }
            (None, None) => {
                result.jumped = true;
                to
            }
        };
        let periods = from
            .iter()
            .zip(&to)
            .map(|(a, b)| u64::from(a.abs_diff(*b)).div_ceil(u64::from(step_us)))
            .max()
            .unwrap_or(0);
        // Twice the time the firmware needs, and 2 s for the link.
        let give_up =
            Instant::now() + Duration::from_millis(2 * 20 * periods) + Duration::from_secs(2);
        loop {
            if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                result.cancelled = true;
                self.hold()?;
                break;
            }
            self.send_target(to)?;
            if !sleep_until(Instant::now() + APPROACH_RESEND, cancel) {
                continue; // cancelled: hold at the top of the loop
            }
            self.poll();
            let arrived = self.report.device.is_some_and(|d| {
                d.reply_to() == Some(MsgType::Target)
                    && !d.flags.slewing()
                    && active_pulses(&d) == Some(to)
            });
            if arrived {
                break;
            }
            if self.report.refused > refused0 {
                // An arm that refuses the move gets no movement either.
                return Err(SerialArmError::MoveRefused {
                    port: self.port_name.clone(),
                    what,
                    outcome: self.report.device.map_or(Outcome::Ok, |d| d.result),
                });
            }
            if Instant::now() > give_up {
                return Err(SerialArmError::Timeout {
                    port: self.port_name.clone(),
                    what: "the arm to reach the start pose",
                    waited: started.elapsed(),
                });
            }
        }
        // The move's acknowledgements are in before the counts are put back.
        let until = Instant::now() + self.cfg.reply_timeout;
        while self.report.acked + self.report.refused < self.report.sent && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(2));
            self.poll();
        }
        self.report.sent = sent0;
        self.report.acked = acked0;
        self.report.skipped = skipped0;
        self.set_max_step_us(playing_step)?;
        result.duration = started.elapsed();
        tracing::info!(port = %self.port_name, ?known, ?to, step_us, ms = result.duration.as_millis() as u64, "approach done");
        Ok(result)
    }

    /// Holds the arm where it is now: if the firmware is still slewing
    /// toward a target (a speed limit), sends its present output as the
    /// target, so it stops there instead of finishing the move (the
    /// protocol has no hold message; the watchdog would hold it
    /// `watchdog_ms` later). Returns the pulses held, `None` if the arm is
    /// not active.
    pub fn hold(&mut self) -> Result<Option<[u16; JOINTS]>, SerialArmError> {
        let st = self.request_status()?;
        let Some(out) = active_pulses(&st) else {
            return Ok(None);
        };
        if st.flags.slewing() && !st.flags.watchdog() {
            self.send_target(out)?;
        }
        Ok(Some(out))
    }
}

/// How often [`SerialArm::approach`] repeats its target (it must feed the
/// watchdog, whose shortest setting is 40 ms).
pub const APPROACH_RESEND: Duration = Duration::from_millis(30);

/// What [`SerialArm::approach`] did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Approach {
    /// Where the firmware said the arm was; `None`: it had output nothing
    /// yet, so nobody knew.
    pub from_us: Option<[u16; JOINTS]>,
    pub to_us: [u16; JOINTS],
    /// The speed limit of the move, µs per 20 ms period.
    pub step_us: u16,
    /// The position was unknown and `to` was output at once.
    pub jumped: bool,
    /// The position was unknown and the rest pose was taken for it.
    pub assumed: bool,
    /// Stopped by the cancel flag before arriving (the arm holds).
    pub cancelled: bool,
    pub duration: Duration,
}

/// The pulses the firmware outputs, if it outputs any.
fn active_pulses(st: &Status) -> Option<[u16; JOINTS]> {
    let out: [u16; JOINTS] = st.out.as_slice().try_into().ok()?;
    (st.flags.active() && out.iter().all(|&p| p > 0)).then_some(out)
}
