//! The monotonic clock, absolute sleeps, and the real-time setup of a node process (SCHED_FIFO
//! priority, CPU affinity, mlockall, timer slack). Where the OS refuses a setting the node gets a
//! warning to report and carries on: a real-time run on a machine that cannot give it FIFO
//! priority is still a run, and its timing figures say what it got.

#![allow(unsafe_code)]

use serde::Serialize;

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

/// What a node asked of the OS.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RtRequest {
    /// SCHED_FIFO priority 1-99; 0 keeps SCHED_OTHER.
    pub priority: u8,
    /// CPU to pin the process to, if any.
    pub cpu: Option<usize>,
    /// Lock all pages in memory.
    pub mlockall: bool,
}

/// What the OS granted, and the warnings for what it refused.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize)]
pub struct RtGranted {
    /// SCHED_FIFO priority in force (0: SCHED_OTHER).
    pub priority: u8,
    /// CPU the process is pinned to.
    pub cpu: Option<usize>,
    /// Pages are locked.
    pub mlockall: bool,
    /// One line per refused request.
    pub warnings: Vec<String>,
}

/// Applies `req` to the calling process and thread; never fails.
pub fn apply(req: &RtRequest) -> RtGranted {
    let mut granted = RtGranted::default();
    // Sleepers under SCHED_OTHER wake ~50 us late from the default timer slack.
    // SAFETY: PR_SET_TIMERSLACK takes one integer argument; no memory is passed.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    if req.mlockall {
        // SAFETY: mlockall takes flags only.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            granted.mlockall = true;
        } else {
            granted.warnings.push(format!(
                "mlockall refused: {}",
                std::io::Error::last_os_error()
            ));
        }
    }
    if let Some(cpu) = req.cpu {
        // SAFETY: `set` is a zeroed cpu_set_t, CPU_SET writes inside it for cpu < CPU_SETSIZE
        // (checked), and sched_setaffinity reads size_of::<cpu_set_t>() bytes of it.
        let rc = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if cpu < libc::CPU_SETSIZE as usize {
                libc::CPU_SET(cpu, &mut set);
                libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &set)
            } else {
                -1
            }
        };
        if rc == 0 {
            granted.cpu = Some(cpu);
        } else {
            granted.warnings.push(format!(
                "pinning to CPU {cpu} refused: {}",
                std::io::Error::last_os_error()
            ));
        }
    }
    if req.priority > 0 {
        use thread_priority::{
            RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue,
            ThreadSchedulePolicy, set_thread_priority_and_policy, thread_native_id,
        };
        let result = ThreadPriorityValue::try_from(req.priority)
            .map_err(|e| format!("{e:?}"))
            .and_then(|v| {
                set_thread_priority_and_policy(
                    thread_native_id(),
                    ThreadPriority::Crossplatform(v),
                    ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
                )
                .map_err(|e| format!("{e:?}"))
            });
        match result {
            Ok(()) => granted.priority = req.priority,
            Err(e) => granted
                .warnings
                .push(format!("SCHED_FIFO priority {} refused: {e}", req.priority)),
        }
    }
    granted
}

/// A flag that SIGINT or SIGTERM sets (the process then stops cleanly at its next check).
pub fn stop_on_signals() -> std::io::Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, std::sync::Arc::clone(&stop))?;
    }
    Ok(stop)
}

/// Sets the calling thread's nice value (threads it spawns afterwards inherit it).
pub fn set_nice(nice: i32) -> Result<(), String> {
    // SAFETY: setpriority takes plain integers; who = 0 is the calling thread on Linux.
    let rc = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) };
    if rc == 0 {
        Ok(())
    } else {
        Err(format!(
            "nice {nice} refused: {}",
            std::io::Error::last_os_error()
        ))
    }
}

/// CPU time this process has used so far, user plus system (s).
pub fn process_cpu_s() -> f64 {
    // SAFETY: getrusage writes one rusage struct into the zeroed value it is given.
    let usage = unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        if libc::getrusage(libc::RUSAGE_SELF, &mut u) != 0 {
            return 0.0;
        }
        u
    };
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
    s(usage.ru_utime) + s(usage.ru_stime)
}

/// Sends signal `sig` to process `pid`; false if it could not be sent (e.g. the process is gone).
pub fn send_signal(pid: u32, sig: i32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return false;
    };
    // SAFETY: kill takes a pid and a signal number; no memory is passed.
    unsafe { libc::kill(pid, sig) == 0 }
}

/// Makes the process `cmd` starts receive SIGTERM when this process dies, however it dies
/// (SIGKILL included), so that no node outlives its supervisor. If this process is already gone
/// by the time the child starts, the child exits at once.
pub fn stop_with_parent(cmd: &mut std::process::Command) {
    use std::os::unix::process::CommandExt;
    // SAFETY: getpid is async-signal-safe and takes no arguments.
    let parent = unsafe { libc::getpid() };
    // SAFETY: the closure runs in the child between fork and exec and calls only the
    // async-signal-safe prctl, getppid and _exit, with plain integer arguments.
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            if libc::getppid() != parent {
                libc::_exit(143);
            }
            Ok(())
        });
    }
}

/// The name of a signal number, e.g. `SIGKILL`.
pub fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGHUP => "SIGHUP",
        libc::SIGINT => "SIGINT",
        libc::SIGQUIT => "SIGQUIT",
        libc::SIGILL => "SIGILL",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGFPE => "SIGFPE",
        libc::SIGKILL => "SIGKILL",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGPIPE => "SIGPIPE",
        libc::SIGTERM => "SIGTERM",
        libc::SIGSTOP => "SIGSTOP",
        _ => "signal",
    }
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

    #[test]
    fn an_impossible_cpu_is_a_warning_not_a_failure() {
        let g = apply(&RtRequest {
            priority: 0,
            cpu: Some(100_000),
            mlockall: false,
        });
        assert_eq!(g.cpu, None);
        assert_eq!(g.warnings.len(), 1, "{g:?}");
    }
}
