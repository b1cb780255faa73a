//! Pinning threads to CPU cores (`sched_setaffinity`), for benchmarks.
//!
//! A core list is checked against the machine before anything runs: a core
//! that does not exist and one this process may not use (a cgroup cpuset,
//! `taskset`) are different mistakes with different fixes, so they get
//! different messages.

use std::fmt;

/// Why a core list was refused or a pin failed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum AffinityError {
    #[error("bad core list {text:?}: {reason} (expected e.g. 0,1 or 0-3)")]
    Parse { text: String, reason: String },
    #[error("core {core} does not exist: this machine has {configured} cores (0-{last})", last = configured.saturating_sub(1))]
    NoSuchCore { core: usize, configured: usize },
    #[error("core {core} is not allowed for this process (allowed: {allowed}); check taskset or the cgroup cpuset")]
    NotAllowed { core: usize, allowed: CoreList },
    #[error("sched_{call}affinity failed: {reason}")]
    Syscall { call: &'static str, reason: String },
}

/// An ordered list of core numbers, as given (`0,1`, `2-3`).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CoreList(pub Vec<usize>);

impl CoreList {
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The core of the `i`-th of `n` workers: the first core for worker 0
    /// (the source: capture gets a core of its own), the others spread
    /// round-robin over the remaining cores (all on the one core if only
    /// one is given).
    pub fn core_for(&self, i: usize) -> Option<usize> {
        match self.0.len() {
            0 => None,
            1 => Some(self.0[0]),
            _ if i == 0 => Some(self.0[0]),
            n => Some(self.0[1 + (i - 1) % (n - 1)]),
        }
    }

    /// Checks that every core exists and is allowed for this process.
    pub fn check(&self) -> Result<(), AffinityError> {
        let configured = configured_cores();
        let allowed = allowed_cores()?;
        for &core in &self.0 {
            if core >= configured {
                return Err(AffinityError::NoSuchCore { core, configured });
            }
            if !allowed.0.contains(&core) {
                return Err(AffinityError::NotAllowed {
                    core,
                    allowed: allowed.clone(),
                });
            }
        }
        Ok(())
    }
}

impl fmt::Display for CoreList {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let parts: Vec<String> = self.0.iter().map(|c| c.to_string()).collect();
        f.write_str(&parts.join(","))
    }
}

impl std::str::FromStr for CoreList {
    type Err = AffinityError;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let bad = |reason: &str| AffinityError::Parse {
            text: text.to_string(),
            reason: reason.to_string(),
        };
        // Linux's cpu_set_t holds this many cores; a larger number is no core.
        let max = 8 * std::mem::size_of::<libc::cpu_set_t>();
        let num = |s: &str| {
            let n = s
                .trim()
                .parse::<usize>()
                .map_err(|_| bad(&format!("{:?} is not a core number", s.trim())))?;
            if n >= max {
                return Err(bad(&format!(
                    "core {n} is beyond the {max} cores Linux can name"
                )));
            }
            Ok(n)
        };
        let mut cores = Vec::new();
        for part in text.split(',') {
            if part.trim().is_empty() {
                return Err(bad("empty entry"));
            }
            match part.split_once('-') {
                Some((a, b)) => {
                    let (a, b) = (num(a)?, num(b)?);
                    if a > b {
                        return Err(bad(&format!("range {a}-{b} runs backwards")));
                    }
                    cores.extend(a..=b);
                }
                None => cores.push(num(part)?),
            }
        }
        let mut seen = std::collections::HashSet::new();
        if let Some(d) = cores.iter().find(|c| !seen.insert(**c)) {
            return Err(bad(&format!("core {d} is listed twice")));
        }
        Ok(CoreList(cores))
    }
}

/// Cores the kernel knows of (online or not).
pub fn configured_cores() -> usize {
    // SAFETY: sysconf has no memory-safety preconditions.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_CONF) };
    if n > 0 {
        n as usize
    } else {
        1
    }
}

/// Cores the calling thread may run on.
pub fn allowed_cores() -> Result<CoreList, AffinityError> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; the kernel writes at
    // most size_of::<cpu_set_t>() bytes into it.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    let rc =
        unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if rc != 0 {
        return Err(AffinityError::Syscall {
            call: "get",
            reason: std::io::Error::last_os_error().to_string(),
        });
    }
    let max = 8 * std::mem::size_of::<libc::cpu_set_t>();
    // SAFETY: CPU_ISSET reads the set for indices below its capacity.
    Ok(CoreList(
        (0..max)
            .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
            .collect(),
    ))
}

/// Pins the calling thread (and the threads it starts later) to `core`.
pub fn pin_current_thread(core: usize) -> Result<(), AffinityError> {
    let max = 8 * std::mem::size_of::<libc::cpu_set_t>();
    if core >= max {
        return Err(AffinityError::NoSuchCore {
            core,
            configured: configured_cores(),
        });
    }
    // SAFETY: as in allowed_cores; CPU_SET writes within the set's capacity
    // (checked above).
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    unsafe { libc::CPU_SET(core, &mut set) };
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if rc != 0 {
        let e = std::io::Error::last_os_error();
        if e.raw_os_error() == Some(libc::EINVAL) {
            return Err(AffinityError::NotAllowed {
                core,
                allowed: allowed_cores().unwrap_or_default(),
            });
        }
        return Err(AffinityError::Syscall {
            call: "set",
            reason: e.to_string(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_lists_and_ranges() {
        assert_eq!("0,1".parse::<CoreList>().unwrap().0, vec![0, 1]);
        assert_eq!("2-4,0".parse::<CoreList>().unwrap().0, vec![2, 3, 4, 0]);
        assert_eq!(" 3 ".parse::<CoreList>().unwrap().0, vec![3]);
        for bad in [
            "",
            "0,,1",
            "a",
            "1-0",
            "0,0",
            "-1",
            "1.5",
            "0-4611686018427387904",
            "5000",
        ] {
            assert!(bad.parse::<CoreList>().is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn source_gets_the_first_core_and_stages_share_the_rest() {
        let two = CoreList(vec![0, 1]);
        let got: Vec<_> = (0..7).map(|i| two.core_for(i).unwrap()).collect();
        assert_eq!(got, vec![0, 1, 1, 1, 1, 1, 1]);
        let three = CoreList(vec![4, 5, 6]);
        let got: Vec<_> = (0..5).map(|i| three.core_for(i).unwrap()).collect();
        assert_eq!(got, vec![4, 5, 6, 5, 6]);
        assert_eq!(CoreList(vec![2]).core_for(3), Some(2));
        assert_eq!(CoreList::default().core_for(0), None);
    }

    #[test]
    fn the_machine_checks_cores() {
        let allowed = allowed_cores().unwrap();
        assert!(!allowed.is_empty());
        assert!(CoreList(vec![allowed.0[0]]).check().is_ok());
        let n = configured_cores();
        assert_eq!(
            CoreList(vec![n + 7]).check(),
            Err(AffinityError::NoSuchCore {
                core: n + 7,
                configured: n
            })
        );
    }

    #[test]
    fn pinning_moves_the_thread() {
        let core = *allowed_cores().unwrap().0.last().unwrap();
        std::thread::spawn(move || {
            pin_current_thread(core).unwrap();
            assert_eq!(allowed_cores().unwrap().0, vec![core]);
            // SAFETY: sched_getcpu has no preconditions.
            assert_eq!(unsafe { libc::sched_getcpu() }, core as i32);
        })
        .join()
        .unwrap();
    }
}
