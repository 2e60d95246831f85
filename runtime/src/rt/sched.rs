//! What a node asks of the scheduler (SCHED_FIFO priority, a CPU, mlockall) and what it gets;
//! its nice value and its CPU time.

use serde::{Deserialize, Serialize};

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
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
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
        match pin_to(cpu) {
            Ok(()) => granted.cpu = Some(cpu),
            Err(why) => granted
                .warnings
                .push(format!("pinning to CPU {cpu} refused: {why}")),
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

/// Pins the calling thread to `cpu`; why not, in words, when the OS refuses.
fn pin_to(cpu: usize) -> Result<(), String> {
    if cpu >= libc::CPU_SETSIZE as usize {
        return Err(format!(
            "a CPU set holds CPUs 0-{} only",
            libc::CPU_SETSIZE - 1
        ));
    }
    // SAFETY: `set` is a zeroed cpu_set_t, CPU_SET writes inside it for cpu < CPU_SETSIZE
    // (checked above), and sched_setaffinity reads size_of::<cpu_set_t>() bytes of it.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        return Ok(());
    }
    let err = std::io::Error::last_os_error();
    Err(match allowed_cpus() {
        Some(allowed) if !allowed.contains(&cpu) => {
            format!("this process may run on CPUs {allowed:?} only ({err})")
        }
        _ => err.to_string(),
    })
}

/// The CPUs the calling thread may run on.
fn allowed_cpus() -> Option<Vec<usize>> {
    // SAFETY: `set` is a zeroed cpu_set_t that sched_getaffinity fills (size given), and
    // CPU_ISSET reads inside it for indices below CPU_SETSIZE.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return None;
        }
        Some(
            (0..libc::CPU_SETSIZE as usize)
                .filter(|&c| libc::CPU_ISSET(c, &set))
                .collect(),
        )
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_impossible_cpu_is_a_warning_not_a_failure() {
        let g = apply(&RtRequest {
            priority: 0,
            cpu: Some(100_000),
            mlockall: false,
        });
        assert_eq!(g.cpu, None);
        assert_eq!(g.warnings.len(), 1, "{g:?}");
        assert!(!g.warnings[0].contains("os error 0"), "{g:?}");
        // A CPU a set can hold that this machine does not have: the allowed ones are named.
        let g = apply(&RtRequest {
            priority: 0,
            cpu: Some(1000),
            mlockall: false,
        });
        assert!(
            g.warnings[0].contains("may run on CPUs"),
            "the cause is named: {g:?}"
        );
    }
}
