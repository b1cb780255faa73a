//! Ctrl-C and SIGTERM, handled in one place for every command.
//!
//! ```text
//! signals::install();                 // once, first thing in main
//! while !signals::requested() { … }   // a long loop stops cleanly
//! let _w = signals::watch(cancel);    // or: copy the request into a flag
//! ```
//!
//! The first Ctrl-C (or SIGTERM) only sets a flag that every long loop
//! polls — the pipeline's nodes, the recorder, the playback — so the
//! command ends cleanly: files finished, staging removed, the arm holding.
//! A second one ends the process at once with status 130 (the user insists;
//! the next run removes what this one left). Handlers come from
//! `signal-hook`, which does only async-signal-safe work in them. The
//! supervisor of processes mode forwards a stop to its children as SIGTERM.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

/// The exit status of a command stopped by Ctrl-C or SIGTERM (128 + SIGINT).
pub const EXIT_INTERRUPTED: u8 = 130;

fn flag() -> &'static Arc<AtomicBool> {
    static STOP: OnceLock<Arc<AtomicBool>> = OnceLock::new();
    STOP.get_or_init(|| Arc::new(AtomicBool::new(false)))
}

/// Installs the handlers for SIGINT and SIGTERM (idempotent): the first
/// signal requests a stop, the next one exits with [`EXIT_INTERRUPTED`].
pub fn install() {
    static ONCE: OnceLock<()> = OnceLock::new();
    ONCE.get_or_init(|| {
        use signal_hook::consts::{SIGINT, SIGTERM};
        for sig in [SIGINT, SIGTERM] {
            // Registered first, so it sees the flag as the previous signal
            // left it: set means this is the second one.
            if let Err(e) = signal_hook::flag::register_conditional_shutdown(
                sig,
                i32::from(EXIT_INTERRUPTED),
                flag().clone(),
            ) {
                tracing::warn!(signal = sig, error = %e, "cannot install the forced-exit handler");
            }
            if let Err(e) = signal_hook::flag::register(sig, flag().clone()) {
                tracing::warn!(signal = sig, error = %e, "cannot install the stop handler");
            }
        }
    });
}

/// Whether a stop was requested (by a signal or [`request`]).
pub fn requested() -> bool {
    flag().load(Ordering::SeqCst)
}

/// Requests a stop from code (as if a signal had come).
pub fn request() {
    flag().store(true, Ordering::SeqCst);
}

/// A running watch that copies a stop request into a flag; it ends when
/// dropped.
pub struct Watch {
    done: Arc<AtomicBool>,
    handle: Option<std::thread::JoinHandle<()>>,
}

/// Installs the handlers and starts a thread that sets `stop` when a stop is
/// requested (for code that takes a cancel flag of its own, like playback).
pub fn watch(stop: Arc<AtomicBool>) -> Watch {
    install();
    let done = Arc::new(AtomicBool::new(false));
    let d = done.clone();
    let handle = std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            while !d.load(Ordering::Acquire) && !stop.load(Ordering::Acquire) {
                if requested() {
                    stop.store(true, Ordering::Release);
                    break;
                }
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
        })
        .ok();
    Watch { done, handle }
}

impl Drop for Watch {
    fn drop(&mut self) {
        self.done.store(true, Ordering::Release);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}
