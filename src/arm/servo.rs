//! Joint angle ↔ servo pulse width (paper stage 7).
//!
//! Hobby servos are commanded by the width of a pulse, typically 500–2500 µs
//! over about 180°. Each joint's servo is mounted with some offset and
//! possibly reversed, so the mapping from the kinematic joint angle to the
//! pulse is an affine map per joint:
//!
//! `pulse_us = offset_us + direction · us_per_deg · theta_deg`
//!
//! The firmware receives whole microseconds, so [`ServoCalibration::pulse_us`]
//! rounds, and [`ServoCalibration::angle_deg`] inverts the affine map exactly
//! so that the angle the arm really goes to (the forward kinematics of the
//! quantised commands, the paper's Figure 13) can be computed. An angle whose
//! pulse would leave the servo's safe range is an error rather than being
//! silently clamped: it means the joint limits and the servo calibration
//! disagree, which the arm file check ([`crate::arm`]) rejects up front.

use thiserror::Error;

/// Calibration of one servo.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoCalibration {
    /// Pulse width (µs) at joint angle 0°.
    pub offset_us: f64,
    /// +1 if the pulse grows with the joint angle, −1 if the servo is
    /// mounted reversed.
    pub direction: i8,
    /// Pulse change per degree of joint angle (µs/°), > 0.
    pub us_per_deg: f64,
    /// Smallest pulse the servo may be sent (µs).
    pub min_us: u16,
    /// Largest pulse the servo may be sent (µs).
    pub max_us: u16,
}

/// A bad calibration, or an angle the servo cannot be commanded to.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum ServoError {
    #[error("offset_us must be finite, got {offset_us}")]
    InvalidOffset { offset_us: f64 },
    #[error("direction must be 1 or -1, got {direction}")]
    InvalidDirection { direction: i8 },
    #[error("us_per_deg must be positive and finite, got {us_per_deg}")]
    InvalidGain { us_per_deg: f64 },
    #[error("min_us ({min_us}) must be below max_us ({max_us})")]
    InvalidPulseRange { min_us: u16, max_us: u16 },
    #[error("angle {angle_deg}° is not finite")]
    NonFiniteAngle { angle_deg: f64 },
    #[error(
        "angle {angle_deg:.3}° needs a {pulse_us:.1} µs pulse, outside the servo range {min_us}..{max_us} µs"
    )]
    OutOfRange {
        angle_deg: f64,
        pulse_us: f64,
        min_us: u16,
        max_us: u16,
    },
}

impl ServoError {
    /// The calibration field a validation error is about (`None` for the
    /// errors about an angle), so callers can name it in messages.
    pub fn field(&self) -> Option<&'static str> {
        match self {
            ServoError::InvalidOffset { .. } => Some("offset_us"),
            ServoError::InvalidDirection { .. } => Some("direction"),
            ServoError::InvalidGain { .. } => Some("us_per_deg"),
            ServoError::InvalidPulseRange { .. } => Some("min_us"),
            ServoError::NonFiniteAngle { .. } | ServoError::OutOfRange { .. } => None,
        }
    }
}

impl ServoCalibration {
    /// A typical hobby servo: 500–2500 µs over 180°, i.e. 2000/180 µs per
    /// degree, with the given pulse at 0° and direction.
    pub fn hobby(offset_us: f64, direction: i8) -> Self {
        ServoCalibration {
            offset_us,
            direction,
            us_per_deg: 2000.0 / 180.0,
            min_us: 500,
            max_us: 2500,
        }
    }

    pub fn validate(&self) -> Result<(), ServoError> {
        if !self.offset_us.is_finite() {
            return Err(ServoError::InvalidOffset {
                offset_us: self.offset_us,
            });
        }
        if self.direction != 1 && self.direction != -1 {
            return Err(ServoError::InvalidDirection {
                direction: self.direction,
            });
        }
        if !(self.us_per_deg.is_finite() && self.us_per_deg > 0.0) {
            return Err(ServoError::InvalidGain {
                us_per_deg: self.us_per_deg,
            });
        }
        if self.min_us >= self.max_us {
            return Err(ServoError::InvalidPulseRange {
                min_us: self.min_us,
                max_us: self.max_us,
            });
        }
        Ok(())
    }

    /// The exact (unrounded) pulse for an angle.
    pub fn pulse_exact_us(&self, theta_deg: f64) -> f64 {
        self.offset_us + f64::from(self.direction) * self.us_per_deg * theta_deg
    }

    /// The pulse (whole µs, as the firmware receives it) for a joint angle.
    /// Errors if the calibration is invalid, the angle is not finite, or the
    /// rounded pulse falls outside `[min_us, max_us]`.
    pub fn pulse_us(&self, theta_deg: f64) -> Result<u16, ServoError> {
        let p = self.checked_pulse(theta_deg)?;
        let r = p.round();
        if r < f64::from(self.min_us) || r > f64::from(self.max_us) {
            return Err(ServoError::OutOfRange {
                angle_deg: theta_deg,
                pulse_us: p,
                min_us: self.min_us,
                max_us: self.max_us,
            });
        }
        // In range of the u16 limits, so the cast is exact.
        Ok(r as u16)
    }

    /// Like [`pulse_us`](Self::pulse_us) but clamps an out-of-range pulse to
    /// the nearest limit instead of failing. Still an error for an invalid
    /// calibration or a non-finite angle, which have no sensible pulse.
    pub fn pulse_us_clamped(&self, theta_deg: f64) -> Result<u16, ServoError> {
        let p = self.checked_pulse(theta_deg)?;
        let r = p
            .round()
            .clamp(f64::from(self.min_us), f64::from(self.max_us));
        Ok(r as u16)
    }

    /// The joint angle a pulse commands: the exact inverse of the affine map
    /// (meaningful for a calibration that passes [`validate`](Self::validate)).
    pub fn angle_deg(&self, pulse_us: u16) -> f64 {
        (f64::from(pulse_us) - self.offset_us) / (f64::from(self.direction) * self.us_per_deg)
    }

    /// The joint angles (degrees, ascending) that `[min_us, max_us]` covers.
    pub fn angle_range_deg(&self) -> (f64, f64) {
        let a = self.angle_deg(self.min_us);
        let b = self.angle_deg(self.max_us);
        (a.min(b), a.max(b))
    }

    fn checked_pulse(&self, theta_deg: f64) -> Result<f64, ServoError> {
        self.validate()?;
        if !theta_deg.is_finite() {
            return Err(ServoError::NonFiniteAngle {
                angle_deg: theta_deg,
            });
        }
        Ok(self.pulse_exact_us(theta_deg))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn shoulder() -> ServoCalibration {
        ServoCalibration::hobby(500.0, 1)
    }

    #[test]
    fn known_pulses() {
        let s = shoulder();
        assert_eq!(s.pulse_us(0.0), Ok(500));
        assert_eq!(s.pulse_us(90.0), Ok(1500));
        assert_eq!(s.pulse_us(180.0), Ok(2500));
        assert_eq!(s.pulse_us(125.0), Ok(1889)); // 1888.89 rounds up
        let e = ServoCalibration::hobby(1500.0, 1);
        assert_eq!(e.pulse_us(-90.0), Ok(500));
        assert_eq!(e.pulse_us(90.0), Ok(2500));
    }

    #[test]
    fn direction_minus_one() {
        let s = ServoCalibration::hobby(1500.0, -1);
        assert_eq!(s.pulse_us(90.0), Ok(500));
        assert_eq!(s.pulse_us(-90.0), Ok(2500));
        assert_eq!(s.pulse_us(45.0), Ok(1000));
        assert!((s.angle_deg(1000) - 45.0).abs() < 1e-12);
        assert_eq!(s.angle_range_deg(), (-90.0, 90.0));
    }

    #[test]
    fn out_of_range_is_error_and_clamped_variant_clamps() {
        let s = shoulder();
        match s.pulse_us(-10.0) {
            Err(ServoError::OutOfRange {
                pulse_us,
                min_us: 500,
                max_us: 2500,
                ..
            }) => assert!((pulse_us - 388.89).abs() < 0.01),
            other => panic!("{other:?}"),
        }
        assert!(s.pulse_us(181.0).is_err());
        assert_eq!(s.pulse_us_clamped(-10.0), Ok(500));
        assert_eq!(s.pulse_us_clamped(181.0), Ok(2500));
        assert_eq!(s.pulse_us_clamped(90.0), Ok(1500));
        // Just past the limit but rounding back inside is fine: the firmware
        // only ever sees the rounded value.
        assert_eq!(s.pulse_us(180.04), Ok(2500));
        let msg = s.pulse_us(-10.0).unwrap_err().to_string();
        assert!(
            msg.contains("-10.000°") && msg.contains("500..2500"),
            "{msg}"
        );
    }

    #[test]
    fn non_finite_and_invalid_calibrations() {
        let s = shoulder();
        assert!(matches!(
            s.pulse_us(f64::NAN),
            Err(ServoError::NonFiniteAngle { .. })
        ));
        assert!(matches!(
            s.pulse_us_clamped(f64::INFINITY),
            Err(ServoError::NonFiniteAngle { .. })
        ));
        let bad = [
            ServoCalibration { direction: 0, ..s },
            ServoCalibration { direction: 2, ..s },
            ServoCalibration {
                us_per_deg: 0.0,
                ..s
            },
            ServoCalibration {
                us_per_deg: f64::NAN,
                ..s
            },
            ServoCalibration {
                offset_us: f64::INFINITY,
                ..s
            },
            ServoCalibration {
                min_us: 2500,
                max_us: 2500,
                ..s
            },
        ];
        let fields = [
            "direction",
            "direction",
            "us_per_deg",
            "us_per_deg",
            "offset_us",
            "min_us",
        ];
        for (b, f) in bad.iter().zip(fields) {
            let e = b.validate().unwrap_err();
            assert_eq!(e.field(), Some(f), "{b:?}");
            // (NaN fields make the errors themselves incomparable.)
            assert_eq!(b.pulse_us(10.0).unwrap_err().field(), Some(f));
        }
        assert_eq!(s.validate(), Ok(()));
    }

    proptest! {
        #[test]
        fn prop_round_trip_within_half_us(
            theta in -90.0f64..90.0,
            dir in prop::bool::ANY,
            gain in 5.0f64..16.0,
        ) {
            let s = ServoCalibration {
                offset_us: 1500.0,
                direction: if dir { 1 } else { -1 },
                us_per_deg: gain,
                min_us: 0,
                max_us: 4000,
            };
            let p = s.pulse_us(theta).unwrap();
            let back = s.angle_deg(p);
            // Half a microsecond of pulse, expressed in degrees.
            prop_assert!((back - theta).abs() <= 0.5 / gain + 1e-9);
            // And the quantised angle maps to the same pulse again.
            prop_assert_eq!(s.pulse_us(back).unwrap(), p);
        }
    }
}
