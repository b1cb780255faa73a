//! Parsers for option values, so a bad value is a usage error (exit 2)
//! that names the flag and the range, before anything runs.

use std::fmt;
use std::str::FromStr;

/// A number above zero (`--lambda`, `--k`, `--seconds`, `--speed`).
pub fn positive(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(format!("must be a positive number, got {s}"))
    }
}

/// A finite number, negative allowed (`--from`, `--to`, angles).
pub fn finite(s: &str) -> Result<f64, String> {
    number(s)
}

fn number(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("must be a finite number, got {s}")),
        Err(_) => Err(format!("{s:?} is not a number")),
    }
}

/// A frame size `WIDTHxHEIGHT` (the one `--size` of every command).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Size {
    pub width: u32,
    pub height: u32,
}

impl FromStr for Size {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (w, h) = s
            .split_once(['x', 'X'])
            .ok_or_else(|| format!("must be WIDTHxHEIGHT (e.g. 640x480), got {s:?}"))?;
        let side = |t: &str, what: &str| match t.trim().parse::<u32>() {
            Ok(v) if (1..=16_384).contains(&v) => Ok(v),
            _ => Err(format!(
                "{what} {t:?} must be a whole number of pixels, 1..16384"
            )),
        };
        Ok(Size {
            width: side(w, "width")?,
            height: side(h, "height")?,
        })
    }
}

impl fmt::Display for Size {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}x{}", self.width, self.height)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_are_checked_with_their_range() {
        assert_eq!(positive("2.5"), Ok(2.5));
        assert!(positive("-1").unwrap_err().contains("positive"));
        assert!(positive("0").is_err());
        assert!(positive("nan").unwrap_err().contains("finite"));
        assert_eq!(finite("-1.5"), Ok(-1.5));
        assert!(finite("x").is_err());
        assert_eq!(
            "640x480".parse::<Size>(),
            Ok(Size {
                width: 640,
                height: 480
            })
        );
        assert!("640".parse::<Size>().is_err());
        assert!("0x480".parse::<Size>().is_err());
        assert!("-640x480".parse::<Size>().is_err());
    }
}
