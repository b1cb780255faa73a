//! What the command line shows while it works: logs, progress bars and
//! status lines, each only where a person is watching.
//!
//! ```text
//! term::init(verbose, quiet);             // once, in main
//! let bar = term::bar(len, "frames", "replay");
//! let status = term::Status::start("mirror", move || line());
//! ```
//!
//! Logs go to stderr at `warn` unless `RUST_LOG` (or its alias `MIMIC_LOG`)
//! or `-v`/`-q` say otherwise, in colour only when stderr is a terminal and
//! `NO_COLOR` is not set. Bars and status lines are drawn on stderr only
//! when it is a terminal and `-q` was not given; stdout stays for results,
//! so `mimic … > file` and `mimic … | grep` see only those.

use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use mimic::engine::runtime::{Progress, ProgressFn};

static QUIET: AtomicBool = AtomicBool::new(false);

/// Whether stderr is a terminal a person watches (and `-q` was not given).
pub fn interactive() -> bool {
    !QUIET.load(Ordering::Relaxed) && std::io::stderr().is_terminal()
}

/// Whether colour may be written to stderr.
pub fn colour() -> bool {
    std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none_or(|v| v.is_empty())
}

/// Sets up logging: `MIMIC_LOG`, else `RUST_LOG`, else the level `-v`
/// (info, -vv debug, -vvv trace) and `-q` (errors only) choose.
pub fn init(verbose: u8, quiet: bool) {
    QUIET.store(quiet, Ordering::Relaxed);
    let level = match (quiet, verbose) {
        (true, _) => "error",
        (false, 0) => "warn",
        (false, 1) => "info",
        (false, 2) => "debug",
        (false, _) => "trace",
    };
    let filter = ["MIMIC_LOG", "RUST_LOG"]
        .iter()
        .find_map(|v| {
            let text = std::env::var(v).ok().filter(|t| !t.trim().is_empty())?;
            match tracing_subscriber::EnvFilter::try_new(&text) {
                Ok(f) => Some(f),
                Err(e) => {
                    eprintln!(
                        "mimic: warning: {v}={text:?} is not a log filter ({e}); using {level}"
                    );
                    None
                }
            }
        })
        .unwrap_or_else(|| tracing_subscriber::EnvFilter::new(level));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(colour())
        .with_writer(std::io::stderr)
        .init();
}

/// A bar's style; `{rate}` is items per second in whole numbers
/// (indicatif's own `{per_sec}` prints four decimals: "35.5977/s").
fn style(template: &str) -> ProgressStyle {
    ProgressStyle::with_template(template)
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .with_key(
            "rate",
            |s: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                let _ = write!(w, "{:.0}/s", s.per_sec());
            },
        )
        .progress_chars("=> ")
}

/// A bar of `len` `unit`s on stderr, hidden unless [`interactive`].
pub fn bar(len: u64, unit: &str, what: &str) -> ProgressBar {
    if !interactive() {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    pb.set_style(style(&format!(
        "{{msg:>8}} [{{bar:40}}] {{pos}}/{{len}} {unit} {{rate}} eta {{eta}}"
    )));
    pb.set_message(what.to_string());
    pb
}

/// The bar of a replay: frames detected of `frames`, then a spinner while
/// the batch stages and figures run, then the overlay's frames rendered.
pub fn replay_progress(frames: u64) -> (ProgressFn, ProgressBar) {
    let pb = bar(frames, "frames", "replay");
    let b = pb.clone();
    let f: ProgressFn = Arc::new(move |p: Progress| match p {
        Progress::Received(n) => b.set_position(n),
        Progress::Planning => {
            b.set_style(
                ProgressStyle::with_template(
                    "{msg:>8} {spinner} outliers, spline, IK, figures ({elapsed})",
                )
                .unwrap_or_else(|_| ProgressStyle::default_spinner()),
            );
            b.set_message("plan");
            b.enable_steady_tick(Duration::from_millis(120));
        }
        Progress::Rendering { done, total } => {
            if done == 0 {
                b.disable_steady_tick();
                b.set_style(style(
                    "{msg:>8} [{bar:40}] {pos}/{len} frames {rate} eta {eta}",
                ));
                b.set_message("render");
                b.set_length(total);
                b.reset();
            }
            b.set_position(done);
        }
    });
    (f, pb)
}

/// One line on stderr, redrawn four times a second from `line()` while a
/// live command runs; nothing when stderr is not a terminal. Cleared on drop.
pub struct Status {
    pb: ProgressBar,
    done: Arc<AtomicBool>,
    handle: Option<std::thread::JoinHandle<()>>,
}

impl Status {
    pub fn start(what: &str, mut line: impl FnMut() -> String + Send + 'static) -> Status {
        let done = Arc::new(AtomicBool::new(false));
        if !interactive() {
            return Status {
                pb: ProgressBar::hidden(),
                done,
                handle: None,
            };
        }
        let pb = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr());
        pb.set_style(
            ProgressStyle::with_template(&format!("{what} {{elapsed:>4}} {{msg}}"))
                .unwrap_or_else(|_| ProgressStyle::default_spinner()),
        );
        let (p, d) = (pb.clone(), done.clone());
        let handle = std::thread::Builder::new()
            .name("status".into())
            .spawn(move || {
                while !d.load(Ordering::Acquire) {
                    p.set_message(line());
                    p.tick();
                    std::thread::sleep(Duration::from_millis(250));
                }
            })
            .ok();
        Status { pb, done, handle }
    }
}

impl Drop for Status {
    fn drop(&mut self) {
        self.done.store(true, Ordering::Release);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
        self.pb.finish_and_clear();
    }
}
