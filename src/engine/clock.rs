//! The one clock every stage and process agrees on.
//!
//! Latency is measured from a frame's capture time to the moment its command
//! is handed to the sink, possibly in another process; `CLOCK_MONOTONIC` is
//! shared by all processes of a machine and never jumps with wall-clock
//! adjustments.

/// Nanoseconds on `CLOCK_MONOTONIC` (defined beside the messages that carry it).
pub use crate::msg::monotonic_ns;

/// Sleeps until `deadline_ns` on the monotonic clock (returns at once if past).
pub fn sleep_until_ns(deadline_ns: u64) {
    let now = monotonic_ns();
    if deadline_ns > now {
        std::thread::sleep(std::time::Duration::from_nanos(deadline_ns - now));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_increases() {
        let a = monotonic_ns();
        let b = monotonic_ns();
        assert!(a > 0 && b >= a);
    }
}
