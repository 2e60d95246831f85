//! End-to-end tests of the real `cfmmr` binary, gathered in one test binary so it links once.

mod alloc;
mod bridge;
mod campaign;
mod cli;
mod drills;
mod fox;
mod hosts;
mod integrity;
mod launch;
mod live;
mod readers;
mod record;
mod robustness;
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

/// The text of the JSON value of top-level key `key` in the one-line JSON object `json`, as it
/// was printed (no parser touches it: a float that a parser would round stays as it was).
pub fn json_field_text(json: &str, key: &str) -> Option<String> {
    let start = json.find(&format!("\"{key}\":"))? + key.len() + 3;
    let rest = &json[start..];
    let (mut depth, mut in_string, mut escaped) = (0i32, false, false);
    for (i, c) in rest.char_indices() {
        match c {
            _ if escaped => escaped = false,
            '\\' if in_string => escaped = true,
            '"' => in_string = !in_string,
            '{' | '[' if !in_string => depth += 1,
            '}' | ']' if !in_string => {
                depth -= 1;
                if depth == 0 {
                    return Some(rest[..=i].to_owned());
                }
                if depth < 0 {
                    return Some(rest[..i].to_owned());
                }
            }
            ',' if !in_string && depth == 0 => return Some(rest[..i].to_owned()),
            _ => {}
        }
    }
    None
}

/// The official Python MCAP readers the tests check recordings with, pinned.
const PY_READERS: [&str; 4] = [
    "mcap==1.6.0",
    "mcap-ros2-support==0.6.0",
    "mcap-protobuf-support==0.6.0",
    "protobuf==7.37.0",
];

/// A Python with the official MCAP readers: a virtual environment under `target/`, made the first
/// time a test needs it (under a file lock, so tests and test runs in parallel do not race) and
/// reused after. A fresh machine needs only `python3`, with `venv` and `pip`, and PyPI.
pub fn python() -> PathBuf {
    static PYTHON: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    PYTHON.get_or_init(provision_python).clone()
}

fn provision_python() -> PathBuf {
    let target = root().join("target");
    let venv = target.join("py-readers");
    let py = venv.join("bin/python");
    let ready = |py: &Path| {
        Command::new(py)
            .args(["-c", "import mcap, mcap_ros2, mcap_protobuf"])
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if let Err(e) = std::fs::create_dir_all(&target) {
        panic!("cannot make {}: {e}", target.display());
    }
    let lock = match std::fs::File::create(target.join("py-readers.lock")) {
        Ok(f) => f,
        Err(e) => panic!("cannot make the venv's lock: {e}"),
    };
    // Blocks until the lock is ours; it goes with the file when this returns.
    if let Err(e) = lock.lock() {
        panic!("cannot lock the venv: {e}");
    }
    if !ready(&py) {
        let run = |cmd: &mut Command, what: &str| match cmd.output() {
            Ok(o) if o.status.success() => {}
            Ok(o) => panic!("{what}: {}", String::from_utf8_lossy(&o.stderr)),
            Err(e) => panic!("{what}: {e}"),
        };
        run(
            Command::new("python3")
                .args(["-m", "venv", "--clear"])
                .arg(&venv),
            "python3 -m venv (the tests' MCAP readers need python3 with venv)",
        );
        run(
            Command::new(&py)
                .args([
                    "-m",
                    "pip",
                    "install",
                    "--quiet",
                    "--disable-pip-version-check",
                ])
                .args(PY_READERS),
            "pip install of the official MCAP readers",
        );
        assert!(ready(&py), "the readers do not import after their install");
    }
    py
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
