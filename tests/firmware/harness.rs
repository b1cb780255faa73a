//! Test harness for the firmware tests: builds the firmware once, runs the
//! simulated arm (`firmware/build/mimic-arm-sim`), reads the pulses it
//! observed, and guards every test with a watchdog.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// The repository root, from this file's own path (the harness is also
/// compiled by out-of-tree builds, where CARGO_MANIFEST_DIR differs).
pub fn repo_root() -> PathBuf {
    let here = Path::new(file!());
    let abs = if here.is_absolute() {
        here.to_path_buf()
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join(here)
    };
    // tests/firmware/harness.rs → the repository root
    abs.ancestors()
        .nth(3)
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

pub fn firmware_dir() -> PathBuf {
    repo_root().join("firmware")
}

/// Runs `make -C firmware TARGET` once per process (all callers wait for the
/// first). `Err` carries the reason, for a skip message.
fn make_once(cell: &'static OnceLock<Result<(), String>>, target: &str) -> Result<(), String> {
    cell.get_or_init(|| {
        let out = Command::new("make")
            .arg("-C")
            .arg(firmware_dir())
            .arg(target)
            .output()
            .map_err(|e| format!("cannot run make: {e}"))?;
        if out.status.success() {
            Ok(())
        } else {
            let err = String::from_utf8_lossy(&out.stderr);
            let tail: Vec<&str> = err.lines().rev().take(4).collect();
            Err(format!(
                "`make -C firmware {target}` failed ({}): {}",
                out.status,
                tail.into_iter().rev().collect::<Vec<_>>().join(" | ")
            ))
        }
    })
    .clone()
}

/// Builds the firmware and the simulator (`make -C firmware all`).
pub fn build_firmware() -> Result<(), String> {
    static CELL: OnceLock<Result<(), String>> = OnceLock::new();
    make_once(&CELL, "all")
}

/// Returns true, printing why, when the AVR toolchain or simavr is missing.
pub fn skip_without_firmware(test: &str) -> bool {
    match build_firmware() {
        Ok(()) => false,
        Err(reason) => {
            println!("skipping {test}: {reason} (setup.sh installs gcc-avr avr-libc simavr libsimavr-dev)");
            true
        }
    }
}

/// Runs `f` on its own thread and fails the test if it takes longer than
/// `limit` (a hung serial read or simulator must not hang CI).
pub fn with_watchdog<T: Send + 'static>(
    name: &str,
    limit: Duration,
    f: impl FnOnce() -> T + Send + 'static,
) -> T {
    // The link tests measure timing against a simulator running in real
    // time; run them one at a time so they do not load the two cores for
    // each other (the watchdog's clock starts once it is this test's turn).
    static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _turn = ONE_AT_A_TIME
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let (tx, rx) = mpsc::channel();
    let handle = std::thread::Builder::new()
        .name(name.into())
        .spawn(move || {
            let r = f();
            let _ = tx.send(());
            r
        })
        .expect("spawn test thread");
    match rx.recv_timeout(limit) {
        // Finished (or panicked, which join reports).
        Ok(()) | Err(mpsc::RecvTimeoutError::Disconnected) => match handle.join() {
            Ok(v) => v,
            Err(p) => std::panic::resume_unwind(p),
        },
        Err(mpsc::RecvTimeoutError::Timeout) => {
            panic!(
                "{name}: watchdog: still running after {} s (hung?)",
                limit.as_secs()
            )
        }
    }
}

/// One observed servo pulse.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pulse {
    pub t_us: u64,
    pub channel: u8,
    pub us: f64,
}

/// Both channels' pulses of one PWM period (they rise together).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Period {
    pub t_us: u64,
    pub us: [f64; 2],
}

impl Period {
    /// The pulses rounded to whole microseconds (what the host commands).
    pub fn whole_us(&self) -> [u16; 2] {
        [self.us[0].round() as u16, self.us[1].round() as u16]
    }
}

/// Statistics the simulator prints on exit.
#[derive(Clone, Debug, Default)]
pub struct SimStats {
    pub line: String,
    pub sim_s: f64,
    pub wall_s: f64,
    pub max_lag_ms: f64,
    pub slips: u64,
    pub bytes_in: u64,
}

/// A running `mimic-arm-sim`.
pub struct Sim {
    child: Option<Child>,
    pub pty: String,
    pub dir: tempfile::TempDir,
    pulses_path: PathBuf,
    stderr_path: PathBuf,
    lines: mpsc::Receiver<String>,
}

impl Sim {
    /// Starts the simulator on the built firmware and waits for its pty.
    /// Note: it is tied to the *thread* that starts it (it exits when that
    /// thread ends), so start it on the thread that uses it.
    pub fn start() -> Sim {
        let fw = firmware_dir();
        let dir = tempfile::tempdir().expect("temp dir");
        let pulses_path = dir.path().join("pulses.csv");
        let stderr_path = dir.path().join("sim.stderr");
        let stderr = std::fs::File::create(&stderr_path).expect("sim stderr file");
        let mut child = Command::new(fw.join("build/mimic-arm-sim"))
            .arg(fw.join("build/mimic_arm.elf"))
            .arg("--pulses")
            .arg(&pulses_path)
            .arg("--exit-with-parent")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .expect("start mimic-arm-sim");
        let stdout = child.stdout.take().expect("sim stdout");
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { return };
                if tx.send(line).is_err() {
                    return;
                }
            }
        });
        let mut sim = Sim {
            child: Some(child),
            pty: String::new(),
            dir,
            pulses_path,
            stderr_path,
            lines,
        };
        sim.pty = sim.next_pty(Duration::from_secs(10));
        sim
    }

    /// Waits for the next `pty: PATH` line on the simulator's stdout.
    pub fn next_pty(&mut self, timeout: Duration) -> String {
        let line = self.lines.recv_timeout(timeout).unwrap_or_else(|e| {
            panic!("mimic-arm-sim printed no pty line ({e}): {}", self.stderr())
        });
        line.strip_prefix("pty: ")
            .unwrap_or_else(|| panic!("unexpected first line from mimic-arm-sim: {line:?}"))
            .to_string()
    }

    pub fn pid(&self) -> i32 {
        self.child.as_ref().map_or(0, |c| c.id() as i32)
    }

    /// Sends a signal (SIGUSR1 unplugs the cable, SIGUSR2 plugs it in).
    pub fn signal(&self, sig: i32) {
        let pid = self.pid();
        assert!(pid > 0, "simulator not running");
        // SAFETY: kill(2) with the pid of our own, still-unreaped child and a
        // valid signal number has no memory-safety preconditions.
        let r = unsafe { libc::kill(pid, sig) };
        assert_eq!(r, 0, "kill({pid}, {sig}) failed");
    }

    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr_path).unwrap_or_default()
    }

    /// SIGTERM, then waits (up to 10 s) for exit status 0 and returns the
    /// statistics the simulator printed.
    pub fn stop(mut self) -> (SimStats, Vec<Pulse>) {
        self.signal(libc::SIGTERM);
        let mut child = self.child.take().expect("child");
        let deadline = Instant::now() + Duration::from_secs(10);
        let status = loop {
            if let Some(s) = child.try_wait().expect("wait for the simulator") {
                break s;
            }
            if Instant::now() > deadline {
                let _ = child.kill();
                panic!("mimic-arm-sim did not exit within 10 s of SIGTERM");
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        let err = self.stderr();
        assert!(
            status.success(),
            "mimic-arm-sim exited with {status}: {err}"
        );
        (parse_stats(&err), self.pulses())
    }

    /// The pulses observed so far.
    pub fn pulses(&self) -> Vec<Pulse> {
        read_pulses(&self.pulses_path)
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn parse_stats(stderr: &str) -> SimStats {
    let line = stderr
        .lines()
        .rev()
        .find(|l| l.contains("simulated"))
        .unwrap_or_default()
        .to_string();
    let num_after = |key: &str| -> f64 {
        line.split(key)
            .nth(1)
            .and_then(|r| r.split_whitespace().next())
            .and_then(|w| {
                w.trim_matches(|c: char| !c.is_ascii_digit() && c != '.')
                    .parse()
                    .ok()
            })
            .unwrap_or(f64::NAN)
    };
    SimStats {
        sim_s: num_after("simulated "),
        wall_s: num_after(" in "),
        max_lag_ms: num_after("max lag "),
        slips: num_after("ms, ").max(0.0) as u64,
        bytes_in: num_after("pulses, ").max(0.0) as u64,
        line,
    }
}

pub fn read_pulses(path: &Path) -> Vec<Pulse> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let mut lines = text.lines();
    if let Some(h) = lines.next() {
        assert_eq!(h, "t_us,channel,pulse_us", "pulses header");
    }
    lines
        .filter_map(|l| {
            let mut f = l.split(',');
            Some(Pulse {
                t_us: f.next()?.parse().ok()?,
                channel: f.next()?.parse().ok()?,
                us: f.next()?.parse().ok()?,
            })
        })
        .collect()
}

/// Pairs channel 1 and 2 pulses that rose in the same period.
pub fn periods(pulses: &[Pulse]) -> Vec<Period> {
    let mut out: Vec<Period> = Vec::new();
    let mut open: Option<(u64, [Option<f64>; 2])> = None;
    for p in pulses {
        let ch = usize::from(p.channel.saturating_sub(1)).min(1);
        match &mut open {
            Some((t, v)) if p.t_us.abs_diff(*t) < 1000 => v[ch] = Some(p.us),
            _ => {
                if let Some((t, [Some(a), Some(b)])) = open.take() {
                    out.push(Period {
                        t_us: t,
                        us: [a, b],
                    });
                }
                let mut v = [None, None];
                v[ch] = Some(p.us);
                open = Some((p.t_us, v));
            }
        }
    }
    if let Some((t, [Some(a), Some(b)])) = open {
        out.push(Period {
            t_us: t,
            us: [a, b],
        });
    }
    out
}

/// Finds commanded pulse pairs among the observed periods, in order and
/// near their time: command k (at `t_s` from the first) is looked for from
/// the previous match on, up to its scheduled distance from that match plus
/// `slack_s`. Returns per command the index of the period showing it (a
/// repeated command maps to the period of its predecessor), or `None`.
pub fn match_commands_timed(
    commands: &[(f64, [u16; 2])],
    periods: &[Period],
    slack_s: f64,
) -> Vec<Option<usize>> {
    let mut out = Vec::with_capacity(commands.len());
    let mut last: Option<(usize, f64)> = None; // (period index, command time)
    for &(t, c) in commands {
        let from = last.map_or(0, |(i, _)| i);
        let limit_us =
            last.map(|(i, t_prev)| periods[i].t_us as f64 + ((t - t_prev) + slack_s) * 1e6);
        let found = periods[from..]
            .iter()
            .take_while(|p| limit_us.is_none_or(|l| (p.t_us as f64) <= l))
            .position(|p| p.whole_us() == c)
            .map(|i| from + i);
        if let Some(i) = found {
            last = Some((i, t));
        }
        out.push(found);
    }
    out
}

/// Mean and maximum of a sample.
pub fn mean_max(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0);
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let max = v.iter().copied().fold(f64::MIN, f64::max);
    (mean, max)
}
