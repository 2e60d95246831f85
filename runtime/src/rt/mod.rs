//! The clock and the real-time setup of a process: the monotonic clock and absolute sleeps
//! (here), SCHED_FIFO priority, CPU affinity, mlockall and timer slack ([`sched`]), signals and
//! the life of child processes ([`signals`]), and the cyclictest-style probe ([`jitter`]). Where
//! the OS refuses a setting the node gets a warning to report and carries on: a real-time run on
//! a machine that cannot give it FIFO priority is still a run, and its timing figures say what it
//! got. This is the only module that calls the OS's clock and scheduler (`unsafe` FFI, each call
//! under `// SAFETY:`).

#![allow(unsafe_code)]

pub mod jitter;
pub mod sched;
pub mod signals;

pub use sched::{RtGranted, RtRequest, apply, process_cpu_s, set_nice};
pub use signals::{
    default_stop_signals, send_signal, signal_name, stop_on_signals, stop_with_parent,
};

/// Monotonic time (CLOCK_MONOTONIC) in nanoseconds.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

/// Sleeps until the monotonic time `deadline_ns` with `clock_nanosleep(TIMER_ABSTIME)`.
/// Returns early, without error, when a signal interrupts the sleep (the caller checks its stop flag).
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be null with TIMER_ABSTIME.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clock_is_monotonic_and_sleep_until_waits() {
        let a = now_ns();
        sleep_until_ns(a + 2_000_000);
        let b = now_ns();
        assert!(b >= a + 2_000_000, "{a} {b}");
        // A deadline in the past returns at once.
        sleep_until_ns(a);
    }
}
