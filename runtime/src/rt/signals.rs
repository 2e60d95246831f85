//! Signals: the stop flag of SIGINT and SIGTERM, sending a signal, a signal's name, and children
//! that die with their parent.

/// A flag that SIGINT or SIGTERM sets (the process then stops cleanly at its next check).
pub fn stop_on_signals() -> std::io::Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, std::sync::Arc::clone(&stop))?;
    }
    Ok(stop)
}

/// Sends signal `sig` to process `pid`; false if it could not be sent (e.g. the process is gone).
pub fn send_signal(pid: u32, sig: i32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return false;
    };
    // SAFETY: kill takes a pid and a signal number; no memory is passed.
    unsafe { libc::kill(pid, sig) == 0 }
}

/// Starts the process `cmd` with SIGINT and SIGTERM at their default action, whatever this
/// process inherited: a program started as a background job of a non-interactive shell ignores
/// SIGINT, its children would inherit that, and a signal landing before a child installs its
/// handlers would be lost instead of ending it.
pub fn default_stop_signals(cmd: &mut std::process::Command) {
    use std::os::unix::process::CommandExt;
    // SAFETY: the closure runs in the child between fork and exec and calls only the
    // async-signal-safe signal, with plain integer arguments.
    unsafe {
        cmd.pre_exec(|| {
            libc::signal(libc::SIGINT, libc::SIG_DFL);
            libc::signal(libc::SIGTERM, libc::SIG_DFL);
            Ok(())
        });
    }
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
