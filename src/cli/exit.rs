//! How a command ends: its exit status and its last line.
//!
//! | status | when |
//! | --- | --- |
//! | 0 | done (also when stdout was closed early: `mimic arm \| head -1`) |
//! | 1 | an error: `mimic: error: …`, one line |
//! | 2 | a bad command line ([`Usage`], or clap's own checks) |
//! | 130 | stopped by Ctrl-C or SIGTERM ([`Interrupted`], or any end after one) |

use std::process::ExitCode;

use mimic::engine::signals::EXIT_INTERRUPTED;

/// A command line that cannot work (flags that contradict): exit status 2.
#[derive(Debug)]
pub struct Usage(pub String);

impl std::fmt::Display for Usage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Usage {}

/// Ctrl-C or SIGTERM stopped the command; the text says what was kept.
#[derive(Debug)]
pub struct Interrupted(pub String);

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "interrupted: {}", self.0)
    }
}

impl std::error::Error for Interrupted {}

/// The error and its causes on one line. Library errors often already quote
/// their cause in their own message; a cause whose text is already there is
/// not repeated. Line breaks inside messages (OpenCV's) become spaces.
pub fn one_line(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if !out.contains(&text) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&text);
        }
    }
    out.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// A command line clap refused: help and version as clap prints them, an
/// error as one `mimic: error:` line with where to look (status 2).
pub fn usage(e: clap::Error) -> ExitCode {
    use clap::error::ErrorKind;
    match e.kind() {
        ErrorKind::DisplayHelp
        | ErrorKind::DisplayVersion
        | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
            let code = e.exit_code();
            let _ = e.print();
            return ExitCode::from(code as u8);
        }
        _ => {}
    }
    let text = e.render().to_string();
    let first = text
        .lines()
        .map(str::trim)
        .find(|l| !l.is_empty())
        .unwrap_or("bad command line");
    let first = first.strip_prefix("error: ").unwrap_or(first);
    // What clap says besides: the values allowed, a suggestion.
    let extra: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| l.starts_with("[possible values:") || l.starts_with("tip:"))
        .collect();
    let first = if extra.is_empty() {
        first.to_string()
    } else {
        format!("{first} {}", extra.join("; "))
    };
    let usage = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("Usage: "))
        .map(|u| format!(" (usage: {u}; more with --help)"))
        .unwrap_or_else(|| " (more with --help)".into());
    eprintln!("mimic: error: {first}{usage}");
    ExitCode::from(2)
}

/// Whether a panic payload is the standard library's "failed printing to
/// stdout: Broken pipe": the reader went away, which is not an error.
fn is_broken_pipe(payload: &(dyn std::any::Any + Send)) -> bool {
    let text = payload
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| payload.downcast_ref::<&str>().copied())
        .unwrap_or("");
    text.contains("Broken pipe") && text.contains("failed printing to std")
}

/// Keeps the panic hook from printing the broken-pipe panic of `println!`
/// when stdout is closed (`mimic arm | head -1`); [`finish`] then exits 0.
pub fn quiet_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if !is_broken_pipe(info.payload()) {
            default(info);
        }
    }));
}

/// The exit status and last line of a command's outcome.
pub fn finish(outcome: std::thread::Result<anyhow::Result<()>>) -> u8 {
    let result = match outcome {
        Ok(r) => r,
        Err(payload) if is_broken_pipe(payload.as_ref()) => return 0,
        Err(payload) => std::panic::resume_unwind(payload),
    };
    let interrupted = mimic::engine::signals::requested();
    match result {
        Ok(()) if interrupted => {
            eprintln!("mimic: interrupted");
            EXIT_INTERRUPTED
        }
        Ok(()) => 0,
        Err(e) if e.downcast_ref::<Interrupted>().is_some() => {
            eprintln!("mimic: {e}");
            EXIT_INTERRUPTED
        }
        Err(e) if interrupted => {
            eprintln!("mimic: interrupted: {}", one_line(&e));
            EXIT_INTERRUPTED
        }
        Err(e) if e.downcast_ref::<Usage>().is_some() => {
            eprintln!("mimic: error: {}", one_line(&e));
            2
        }
        Err(e) => {
            eprintln!("mimic: error: {}", one_line(&e));
            1
        }
    }
}

/// Ends the process with `status` once a command is over, without running
/// the C++ libraries' global destructors.
///
/// Everything of mimic's own is finished and dropped by then (outputs
/// committed, children reaped, shared memory released), but a replay with
/// the landmark networks then spent 40–65 ms in the destructors of tables
/// it never needed: onnxruntime's operator schemas and the DICOM dictionary
/// that OpenCV's image codecs pull in through GDAL (`perf` of the exit).
/// Both standard streams, Rust's and C's, are flushed first, so no output is
/// lost.
pub fn now(status: u8) -> ! {
    use std::io::Write as _;
    // A closed stdout (`| head`) is not an error at this point.
    let _ = std::io::stdout().flush();
    let _ = std::io::stderr().flush();
    // SAFETY: fflush(NULL) flushes every C stdio stream and is always safe
    // to call; _exit ends the process at once, which is what is asked.
    unsafe {
        libc::fflush(std::ptr::null_mut());
        libc::_exit(status.into())
    }
}
