//! End-to-end tests of the real `cfmmr` binary, gathered in one test binary so it links once.

mod alloc;
mod bridge;
mod cli;
mod drills;
mod fox;
mod hosts;
mod launch;
mod live;
mod record;
mod trains;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The scout config.
pub fn scout() -> PathBuf {
    root().join("configs/scout.toml")
}

/// Runs the `cfmmr` binary with `args`.
pub fn cfmmr<I, S>(args: I) -> Output
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    match Command::new(env!("CARGO_BIN_EXE_cfmmr"))
        .args(args)
        .output()
    {
        Ok(out) => out,
        Err(e) => panic!("cannot run cfmmr: {e}"),
    }
}

/// Runs the binary with `args`: its exit code and its standard output as JSON (`Null` if it
/// is not JSON).
pub fn cfmmr_json(args: &[&str]) -> (Option<i32>, serde_json::Value) {
    let out = cfmmr(args);
    let v = serde_json::from_str(stdout(&out).trim()).unwrap_or(serde_json::Value::Null);
    (out.status.code(), v)
}

/// A queue subscriber on `topic` of the run `run_id`, for a test to listen in; keep the ports
/// alive while it is used.
pub fn listen<T>(
    run_id: &str,
    topic: &str,
) -> (cfmmr_runtime::ipc::Ports, cfmmr_runtime::ipc::Sub<T>)
where
    T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static,
{
    let ports = match cfmmr_runtime::ipc::Ports::new(run_id, &format!("{run_id}-test")) {
        Ok(p) => p,
        Err(e) => panic!("{e}"),
    };
    match ports.queue_subscriber::<T>(topic) {
        Ok(s) => (ports, s),
        Err(e) => panic!("{e}"),
    }
}

/// A TCP port free on this machine at the time of asking.
pub fn free_port() -> u16 {
    match std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()) {
        Ok(a) => a.port(),
        Err(e) => panic!("no free port: {e}"),
    }
}

/// Standard output as text.
pub fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Standard error as text.
pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A scratch directory for one test.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cfmmr-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    if let Err(e) = std::fs::create_dir_all(&dir) {
        panic!("cannot create {}: {e}", dir.display());
    }
    dir
}

/// Writes `text` to `dir/name` and returns the path.
pub fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    if let Err(e) = std::fs::write(&path, text) {
        panic!("cannot write {}: {e}", path.display());
    }
    path
}

/// The load drill has the machine to itself: it takes this for writing, and every test that runs
/// real processes takes it for reading, so its busy processes never slow another test down.
static MACHINE: std::sync::RwLock<()> = std::sync::RwLock::new(());

/// A share of the machine, for a test that runs real processes.
pub fn shared_machine() -> std::sync::RwLockReadGuard<'static, ()> {
    MACHINE
        .read()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The whole machine, for the load drill.
pub fn whole_machine() -> std::sync::RwLockWriteGuard<'static, ()> {
    MACHINE
        .write()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}
