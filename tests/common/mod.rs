//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A fresh scratch directory for one test, removed on drop.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(name: &str) -> Self {
        let d = std::env::temp_dir().join(format!("mimic-it-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).expect("scratch dir");
        Scratch(d)
    }
    pub fn path(&self, f: &str) -> PathBuf {
        self.0.join(f)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The longest any one command of a test may run before the test fails.
pub const TIMEOUT: std::time::Duration = std::time::Duration::from_secs(300);

/// A child in its own process group, killed with everything it started when
/// dropped: a test never leaves processes behind, and never kills another
/// test's.
pub struct Child {
    pub child: std::process::Child,
    out: Option<std::thread::JoinHandle<Vec<u8>>>,
    err: Option<std::thread::JoinHandle<Vec<u8>>>,
    done: bool,
}

impl Child {
    /// Starts `cmd` with its output captured, in a new process group.
    pub fn spawn(mut cmd: Command) -> Child {
        use std::io::Read;
        use std::os::unix::process::CommandExt;
        cmd.process_group(0)
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped());
        let mut child = cmd.spawn().expect("start the command");
        let mut so = child.stdout.take().expect("stdout");
        let mut se = child.stderr.take().expect("stderr");
        let out = std::thread::spawn(move || {
            let mut v = Vec::new();
            let _ = so.read_to_end(&mut v);
            v
        });
        let err = std::thread::spawn(move || {
            let mut v = Vec::new();
            let _ = se.read_to_end(&mut v);
            v
        });
        Child {
            child,
            out: Some(out),
            err: Some(err),
            done: false,
        }
    }

    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// Sends `sig` to the child only.
    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on the pid of our own child, not yet reaped.
        unsafe { libc::kill(self.pid(), sig) };
    }

    /// Waits up to `limit`; on timeout kills the whole group and fails the
    /// test with what the command printed.
    pub fn wait(mut self, limit: std::time::Duration) -> Output {
        let t0 = std::time::Instant::now();
        let status = loop {
            match self.child.try_wait().expect("wait") {
                Some(s) => break s,
                None if t0.elapsed() > limit => {
                    self.kill_group();
                    let _ = self.child.wait();
                    let (o, e) = self.collect();
                    panic!(
                        "timed out after {:.0} s\nstdout:\n{}\nstderr:\n{}",
                        limit.as_secs_f64(),
                        String::from_utf8_lossy(&o),
                        String::from_utf8_lossy(&e)
                    );
                }
                None => std::thread::sleep(std::time::Duration::from_millis(5)),
            }
        };
        // Anything the command left running in its group goes with it.
        self.kill_group();
        self.done = true;
        let (stdout, stderr) = self.collect();
        Output {
            status,
            stdout,
            stderr,
        }
    }

    fn collect(&mut self) -> (Vec<u8>, Vec<u8>) {
        let take = |h: Option<std::thread::JoinHandle<Vec<u8>>>| {
            h.map(|h| h.join().unwrap_or_default()).unwrap_or_default()
        };
        (take(self.out.take()), take(self.err.take()))
    }

    fn kill_group(&self) {
        // SAFETY: killpg(2) on the process group our child leads (it was
        // started with process_group(0)); only its own processes are in it.
        unsafe { libc::killpg(self.pid(), libc::SIGKILL) };
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        if !self.done {
            self.kill_group();
            let _ = self.child.wait();
        }
    }
}

/// The arguments of a command line written as one string, split at white
/// space (so none of them may contain any).
pub fn words(line: &str) -> Vec<&str> {
    line.split_whitespace().collect()
}

/// A `mimic` command with the tests' environment.
pub fn mimic_cmd(cwd: &Path, args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_mimic"));
    c.args(args).current_dir(cwd).env("MIMIC_LOG", "error");
    c
}

/// Starts `mimic run builtin:bench` in `cwd` in processes mode with the skin
/// detector, its source lasting `seconds`, with `sets` (`--set` items) added.
pub fn bench_processes(cwd: &Path, seconds: &str, sets: &[&str]) -> Child {
    let source = format!("source.seconds={seconds}");
    let mut args = vec![
        "run",
        "builtin:bench",
        "--mode",
        "processes",
        "--detector",
        "skin",
        "--set",
        &source,
    ];
    for set in sets {
        args.extend(["--set", set]);
    }
    Child::spawn(mimic_cmd(cwd, &args))
}

/// Runs the `mimic` binary with `args` in `cwd`, failing the test if it
/// runs longer than [`TIMEOUT`].
pub fn mimic(cwd: &Path, args: &[&str]) -> Output {
    Child::spawn(mimic_cmd(cwd, args)).wait(TIMEOUT)
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The names of the hidden entries (`.` first) of `dir`.
pub fn hidden_entries(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect()
}

/// The dev clips directory beside the checkout, if present.
pub fn dev_clips() -> Option<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/dev");
    d.is_dir().then_some(d)
}

/// Writes a 30 fps MPEG-4 video of `n` frames drawn by `draw` (BGR 8-bit).
pub fn write_video(
    path: &Path,
    w: i32,
    h: i32,
    n: usize,
    draw: impl Fn(usize, &mut opencv::core::Mat),
) {
    let mut wr =
        mimic::video::Encoder::create(path, w, h, 30.0, mimic::video::Codec::Mpeg4).unwrap();
    for k in 0..n {
        let mut m = opencv::core::Mat::new_rows_cols_with_default(
            h,
            w,
            opencv::core::CV_8UC3,
            opencv::core::Scalar::all(120.0),
        )
        .unwrap();
        draw(k, &mut m);
        wr.write(&m).unwrap();
    }
    wr.finish().unwrap();
}

/// Whether the hand-landmark models are installed and intact. When they are
/// not, a test that needs them prints why it skips; under CI (`CI=true`),
/// where `setup.sh` installs them, their absence is a failure.
pub fn models_installed(what: &str) -> bool {
    let v = mimic::stages::detect::landmarks::Variant::Full;
    match mimic::stages::detect::landmarks::models::check(v, None) {
        Ok(_) => true,
        Err(e) => {
            if std::env::var("CI").is_ok_and(|v| v == "true") {
                panic!("CI=true but {what} cannot run: {e}");
            }
            println!("skipped ({what}): {e}");
            false
        }
    }
}

/// Asserts a failed run: exit code 1, no panic, and exactly one error line
/// (besides the one warning a machine without the landmark models prints),
/// containing `needle`.
pub fn assert_clear_failure(o: &Output, needle: &str) {
    let err = stderr(o);
    assert!(
        !o.status.success(),
        "expected failure, got success; stderr: {err}"
    );
    assert_eq!(o.status.code(), Some(1), "exit code; stderr: {err}");
    assert!(!err.contains("panicked"), "panic: {err}");
    assert!(err.contains(needle), "expected {needle:?} in: {err}");
    let lines: Vec<&str> = err
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with("mimic: warning:"))
        .collect();
    assert_eq!(lines.len(), 1, "one line expected: {err}");
}

/// Runs the `mimic` binary with `args` in `cwd` and extra environment `env`.
pub fn mimic_env(cwd: &Path, args: &[&str], env: &[(&str, &std::ffi::OsStr)]) -> Output {
    let mut c = mimic_cmd(cwd, args);
    for (k, v) in env {
        c.env(k, v);
    }
    Child::spawn(c).wait(TIMEOUT)
}
