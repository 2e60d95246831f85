//! Run integrity, as a new user and as an attacker would try it: a node that leaves early, two
//! runs on one id or one recording, a forged controller, a full disk, a frozen kinematic node,
//! and the smaller edges of the command line. Each test failed on the code before the fix.

use crate::drills::{assert_nothing_left, node, signal_now, spawn_group};
use crate::launch::{
    args, json, kill, pids_with, run_with_timeout, scout_arg, spawn, unique, wait_for_nodes,
    wait_with_timeout,
};
use crate::stderr;
use cfmmr_telemetry::read::read_log;
use serde_json::Value;
use std::path::Path;
use std::time::{Duration, Instant};

/// The pid of the process whose command line holds every needle (exactly one).
fn the_pid(needles: &[&str]) -> u32 {
    let pids = pids_with(needles);
    assert_eq!(pids.len(), 1, "{needles:?}: {pids:?}");
    pids[0]
}

/// A real-time scout run of `duration_s`, recorded to `record`.
fn realtime(run_id: &str, duration_s: &str, record: &Path, sets: &[&str]) -> Vec<String> {
    crate::launch::with_sets(
        crate::launch::launch_args(run_id, "realtime", duration_s, record),
        sets,
    )
}

/// The JSON messages of `topic` in a recording.
fn recorded_json(path: &Path, topic: &str) -> Vec<Value> {
    let mut out = Vec::new();
    let scan = read_log(path, |m| {
        if m.channel.topic == topic
            && let Ok(v) = serde_json::from_slice::<Value>(m.data)
        {
            out.push(v);
        }
    });
    assert!(scan.is_ok(), "{}: {scan:?}", path.display());
    out
}

/// Item 1: a node that ends before the run's last step, with exit status 0 (SIGTERM from
/// outside), fails the run: exit 1, the node and its step named, the rest stopped, and the
/// recording holds the verdict.
#[test]
fn a_node_that_exits_0_mid_run_fails_the_run() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("early-exit");
    for (victim, needle) in [
        ("kinematic", "node kinematic "),
        ("plant", "node plant "),
        ("axle1", "node axle --index 0"),
        ("telemetry", "node telemetry "),
    ] {
        let run_id = unique(&format!("early{victim}"));
        let path = dir.join(format!("{victim}.mcap"));
        let child = spawn_group(&realtime(&run_id, "6", &path, &[]));
        let pgid = child.id();
        wait_for_nodes(&run_id, 5, Duration::from_secs(20));
        std::thread::sleep(Duration::from_millis(1500));
        let pid = the_pid(&[needle, &run_id]);
        let sent = signal_now(pid, libc::SIGTERM);
        let out = wait_with_timeout(child, Duration::from_secs(30));
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(1), "{victim}: {err}");
        let v = json(&out);
        assert_eq!(v["outcome"], "node_failed", "{victim}: {v}");
        let failure = v["failure"].as_str().unwrap_or_default();
        assert!(
            failure.starts_with(&format!("{victim} (pid {pid}) exited 0 at step "))
                && failure.ends_with(" of 6000"),
            "{victim}: {failure}"
        );
        let detected = v["failure_detected_ns"].as_u64().unwrap_or(0);
        eprintln!(
            "early exit of {victim}: {failure}; detected {:.1} ms after SIGTERM",
            detected.saturating_sub(sent) as f64 / 1e6
        );
        // The recording says how the run ended (telemetry's own end is in the report only).
        if victim != "telemetry" {
            let outcome = recorded_json(&path, "supervisor/outcome");
            assert!(
                outcome.iter().any(|o| o["outcome"] == "node_failed"),
                "{victim}: {outcome:?}"
            );
        }
        assert_nothing_left(victim, pgid, &run_id);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Item 2: a run id and a recording path have one owner; a stale owner is taken over.
#[test]
fn a_run_id_and_a_recording_have_one_owner() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("owner");
    let run_id = unique("owned");
    let first_path = dir.join("first.mcap");
    let first = spawn(&realtime(&run_id, "8", &first_path, &[]));
    wait_for_nodes(&run_id, 5, Duration::from_secs(20));
    let owner = first.id();
    // The same id: refused, naming the id and the owner.
    let second = run_with_timeout(
        &realtime(&run_id, "2", &dir.join("second.mcap"), &[]),
        Duration::from_secs(20),
    );
    let err = stderr(&second);
    assert_eq!(second.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&run_id) && err.contains(&format!("pid {owner}")),
        "{err}"
    );
    // A replay on the live id: refused too.
    let replay = run_with_timeout(
        &args(&[
            "replay",
            &first_path.display().to_string(),
            "--run-id",
            &run_id,
        ]),
        Duration::from_secs(20),
    );
    assert_eq!(replay.status.code(), Some(2), "{}", stderr(&replay));
    assert!(stderr(&replay).contains(&run_id), "{}", stderr(&replay));
    // Another id, the recording the first run writes: refused before it touches the file.
    let other = run_with_timeout(
        &realtime(&unique("thief"), "2", &first_path, &[]),
        Duration::from_secs(20),
    );
    let err = stderr(&other);
    assert_eq!(other.status.code(), Some(2), "{err}");
    assert!(err.contains("first.mcap"), "{err}");
    let out = wait_with_timeout(first, Duration::from_secs(40));
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert_eq!(json(&out)["outcome"], "completed");
    // A stale owner: a launch killed by SIGKILL leaves its id (and its run directory), which
    // the next launch on that id takes over.
    let stale = unique("stale");
    let killed = spawn(&realtime(&stale, "600", &dir.join("stale.mcap"), &[]));
    wait_for_nodes(&stale, 5, Duration::from_secs(20));
    kill(killed.id(), "KILL");
    let _ = wait_with_timeout(killed, Duration::from_secs(10));
    let began = Instant::now();
    while !pids_with(&["node", &stale]).is_empty() && began.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let again = run_with_timeout(
        &realtime(&stale, "1", &dir.join("again.mcap"), &[]),
        Duration::from_secs(40),
    );
    assert_eq!(again.status.code(), Some(0), "{}", stderr(&again));
    assert!(
        !std::env::temp_dir().join(format!("cfmmr-{stale}")).exists(),
        "the run directory of {stale} is left"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Item 3: a second axle controller started against a live run, with the genuine one's command
/// line and an edited config, is refused by origin: its torques are never applied.
#[test]
fn a_forged_axle_controller_is_refused_by_origin() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("forged-axle");
    let run_id = unique("forgeaxle");
    let path = dir.join("forged.mcap");
    let child = spawn(&realtime(&run_id, "5", &path, &[]));
    wait_for_nodes(&run_id, 5, Duration::from_secs(20));
    let genuine = the_pid(&["node axle --index 0", &run_id]);
    let cmdline = std::fs::read(format!("/proc/{genuine}/cmdline")).unwrap_or_default();
    let mut words: Vec<String> = cmdline
        .split(|b| *b == 0)
        .filter(|w| !w.is_empty())
        .map(|w| String::from_utf8_lossy(w).into_owned())
        .collect();
    // The forger's config: the genuine one with a stiffer gain.
    let at = words.iter().position(|w| w == "--config").map(|i| i + 1);
    let Some(at) = at else {
        panic!("no --config in {words:?}")
    };
    let text = std::fs::read_to_string(&words[at]).unwrap_or_default();
    assert!(text.lines().any(|l| l.starts_with("k_x = ")), "{text}");
    let edited: Vec<String> = text
        .lines()
        .map(|l| match l.starts_with("k_x = ") {
            true => "k_x = 9.0".to_owned(),
            false => l.to_owned(),
        })
        .collect();
    let forged = crate::write(&dir, "forged.toml", &edited.join("\n"));
    words[at] = forged.display().to_string();
    let forger = std::process::Command::new(&words[0])
        .args(&words[1..])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start the forger: {e}"));
    let out = wait_with_timeout(child, Duration::from_secs(40));
    let forger_out = wait_with_timeout(forger, Duration::from_secs(20));
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let v = json(&out);
    let forger_loops = serde_json::from_slice::<Value>(&forger_out.stdout)
        .map(|f| f["stats"]["loops"].as_u64().unwrap_or(0))
        .unwrap_or(0);
    let refused = node(&v, "plant")["report"]["stats"]["rejected"]["unknown_publisher"]
        .as_u64()
        .unwrap_or(0);
    eprintln!("forged axle: {forger_loops} forged cycles, the plant refused {refused} by origin");
    assert!(forger_loops > 1000, "the forger ran: {forger_loops}");
    assert!(
        refused > 1000,
        "refused by origin: {refused} of {forger_loops}: {v}"
    );
    let events = recorded_json(&path, "events");
    assert!(
        events
            .iter()
            .any(|e| e["kind"] == "rejected_input" && e["node"] == "plant"),
        "no rejected_input event"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Item 4: a recording that cannot be written (a full disk) fails the run, with the OS's own
/// message, unless `record.on_error = "continue"`.
#[test]
fn a_full_disk_fails_the_recording_and_the_run() {
    let _machine = crate::shared_machine();
    let full = Path::new("/dev/full");
    let out = run_with_timeout(
        &realtime(&unique("full"), "2", full, &[]),
        Duration::from_secs(40),
    );
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    let v = json(&out);
    assert_eq!(v["outcome"], "recording_failed", "{v}");
    assert!(err.contains("No space left on device"), "{err}");
    let carry_on = run_with_timeout(
        &realtime(
            &unique("fullok"),
            "2",
            full,
            &["record.on_error=\"continue\""],
        ),
        Duration::from_secs(40),
    );
    assert_eq!(carry_on.status.code(), Some(0), "{}", stderr(&carry_on));
    let v = json(&carry_on);
    assert_eq!(v["outcome"], "completed", "{v}");
    assert!(
        v["telemetry"]["recording"]["error"]
            .as_str()
            .is_some_and(|e| e.contains("No space left on device")),
        "{v}"
    );
    // A disk that fills during the run (a 1 MiB tmpfs in a mount namespace of the run's own):
    // the run stops with the OS's words, and what was written reads back up to the failure.
    let dir = crate::scratch("full-tmpfs");
    let exe = env!("CARGO_BIN_EXE_cfmmr");
    let script = format!(
        "mount -t tmpfs -o size=1m cfmmr-full {d} && \
         {exe} launch {c} --json --duration-s 10 --run-id {id} --record {d}/run.mcap \
           > {d}.launch.json 2> {d}.launch.err; echo $? > {d}.code; \
         {exe} jitter {d}/run.mcap --json > {d}.jitter.json 2>&1; true",
        d = dir.display(),
        c = scout_arg(),
        id = unique("tmpfsfull"),
    );
    let status = std::process::Command::new("unshare")
        .args(["--mount", "--propagation", "private", "sh", "-c", &script])
        .status();
    assert!(status.is_ok_and(|s| s.success()), "unshare (needs root)");
    let read =
        |ext: &str| std::fs::read_to_string(format!("{}.{ext}", dir.display())).unwrap_or_default();
    assert_eq!(read("code").trim(), "1", "{}", read("launch.err"));
    let v: Value = serde_json::from_str(read("launch.json").trim()).unwrap_or(Value::Null);
    assert_eq!(v["outcome"], "recording_failed", "{v}");
    assert!(
        read("launch.err").contains("No space left on device"),
        "{}",
        read("launch.err")
    );
    let j: Value = serde_json::from_str(read("jitter.json").trim()).unwrap_or(Value::Null);
    eprintln!(
        "full tmpfs: {}; {} messages read back from the 1 MiB file ({})",
        v["failure"], j["messages"], j["damage"]
    );
    assert!(j["messages"].as_u64().is_some_and(|m| m > 1000), "{j}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Item 5: a frozen kinematic node (SIGSTOP for 0.5 s in real time) leaves the axles with stale
/// references: they hold zero torque until fresh ones come, and the log says so.
#[test]
fn a_frozen_kinematic_node_stops_the_axles() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("frozen-kinematic");
    let run_id = unique("frozenkin");
    let path = dir.join("frozen.mcap");
    let child = spawn(&realtime(&run_id, "4", &path, &[]));
    wait_for_nodes(&run_id, 5, Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(1500));
    let pid = the_pid(&["node kinematic ", &run_id]);
    let stopped = signal_now(pid, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(500));
    signal_now(pid, libc::SIGCONT);
    let out = wait_with_timeout(child, Duration::from_secs(40));
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let v = json(&out);
    let events = recorded_json(&path, "events");
    for axle in ["axle1", "axle2"] {
        let stale = node(&v, axle)["report"]["stats"]["stale_reference_cycles"]
            .as_u64()
            .unwrap_or(0);
        assert!(
            stale > 300,
            "{axle}: {stale} cycles held on a stale reference: {v}"
        );
        let stop = events.iter().find(|e| {
            e["kind"] == "stale_reference"
                && e["node"] == axle
                && e["time_ns"].as_u64().is_some_and(|t| t >= stopped)
        });
        let Some(stop) = stop else {
            panic!("{axle}: no stale_reference event: {events:?}");
        };
        eprintln!(
            "frozen kinematic: {axle} stopped {:.1} ms after SIGSTOP, held {stale} cycles",
            (stop["time_ns"].as_u64().unwrap_or(0) - stopped) as f64 / 1e6
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Item 6: `--record` without a path writes `<run_id>.mcap` in the working directory.
#[test]
fn record_without_a_path_names_the_file_after_the_run() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("record-nopath");
    let run_id = unique("nopath");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_cfmmr"))
        .args([
            "launch",
            &scout_arg(),
            "--mode",
            "lockstep",
            "--duration-s",
            "1",
            "--run-id",
            &run_id,
            "--record",
        ])
        .current_dir(&dir)
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(
        dir.join(format!("{run_id}.mcap")).exists(),
        "no {run_id}.mcap"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Item 7: a killed supervisor's nodes end without a panic, and its run directory is cleaned by
/// the next launch; a frozen kinematic node in lockstep is blamed, not the axle that waited.
#[test]
fn a_killed_supervisor_leaves_no_panic_and_a_frozen_peer_is_named() {
    let _machine = crate::shared_machine();
    let run_id = unique("k9quiet");
    let child = spawn(&args(&[
        "launch",
        &scout_arg(),
        "--duration-s",
        "600",
        "--run-id",
        &run_id,
    ]));
    wait_for_nodes(&run_id, 5, Duration::from_secs(20));
    kill(child.id(), "KILL");
    let out = wait_with_timeout(child, Duration::from_secs(10));
    let began = Instant::now();
    while !pids_with(&["node", &run_id]).is_empty() && began.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(200));
    assert!(!stderr(&out).contains("panicked"), "{}", stderr(&out));
    // Any later launch sweeps the dead run's directory.
    let next = run_with_timeout(
        &args(&[
            "launch",
            &scout_arg(),
            "--mode",
            "lockstep",
            "--duration-s",
            "1",
            "--run-id",
            &unique("sweep"),
        ]),
        Duration::from_secs(40),
    );
    assert_eq!(next.status.code(), Some(0), "{}", stderr(&next));
    assert!(
        !std::env::temp_dir()
            .join(format!("cfmmr-{run_id}"))
            .exists(),
        "the run directory of the killed launch is left"
    );
    // Lockstep: the kinematic node frozen; the axles and the plant time out waiting for it.
    a_frozen_lockstep_node_is_named("kinematic", "node kinematic ");
}

/// Lockstep: an axle frozen; the plant times out waiting for its torque, and the other nodes
/// (which wait for the plant's sensors, and time out first) name the plant: the supervisor
/// follows them to the axle.
#[test]
fn a_frozen_axle_is_named_not_the_plant_that_waited_for_it() {
    let _machine = crate::shared_machine();
    a_frozen_lockstep_node_is_named("axle2", "node axle --index 1 ");
}

/// Freezes (SIGSTOP) node `name` (its command line has `command_line`) of a lockstep run and asserts the
/// run's failure names it.
fn a_frozen_lockstep_node_is_named(name: &str, command_line: &str) {
    let frozen = unique(&format!("frozen-{name}"));
    let child = spawn(&args(&[
        "launch",
        &scout_arg(),
        "--mode",
        "lockstep",
        "--json",
        "--duration-s",
        "600",
        "--run-id",
        &frozen,
        "--set",
        "realtime.lockstep_timeout_s=2.0",
    ]));
    wait_for_nodes(&frozen, 5, Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(300));
    let pid = the_pid(&[command_line, &frozen]);
    signal_now(pid, libc::SIGSTOP);
    let out = wait_with_timeout(child, Duration::from_secs(40));
    let _ = cfmmr_runtime::rt::send_signal(pid, libc::SIGCONT);
    let v = json(&out);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let failure = v["failure"].as_str().unwrap_or_default();
    assert!(
        failure.starts_with(&format!("{name} (pid {pid})")),
        "the frozen node is named: {failure}"
    );
}

/// Item 7: input edges: a FIFO or a device as a config, a huge config, a run of zero steps, an
/// impossible CPU.
#[test]
fn config_files_must_be_small_regular_files_and_runs_take_a_step() {
    let dir = crate::scratch("config-edges");
    let fifo = dir.join("fifo.toml");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    assert!(made.is_ok_and(|s| s.success()), "mkfifo");
    let huge = dir.join("huge.toml");
    std::fs::write(&huge, format!("# {}\n", "x".repeat(2 << 20))).unwrap_or_else(|e| panic!("{e}"));
    for (file, expected) in [
        (fifo.display().to_string(), "is not a regular file"),
        ("/dev/zero".to_owned(), "is not a regular file"),
        (huge.display().to_string(), "larger than 1 MiB"),
    ] {
        let began = Instant::now();
        let out = run_with_timeout(&args(&["simulate", &file]), Duration::from_secs(10));
        assert_eq!(out.status.code(), Some(2), "{file}: {}", stderr(&out));
        assert!(stderr(&out).contains(expected), "{file}: {}", stderr(&out));
        assert!(
            began.elapsed() < Duration::from_secs(5),
            "{file}: slow refusal"
        );
    }
    let out = crate::cfmmr([
        "simulate",
        &scout_arg(),
        "--set",
        "scenario.duration_s=1e-9",
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("scenario.duration_s = 0.000000001"),
        "{}",
        stderr(&out)
    );
    let out = crate::cfmmr(["launch", &scout_arg(), "--duration-s", "1e-9"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let out = crate::cfmmr(["jitter", "--duration-s", "0.05", "--cpu", "9999"]);
    let text = crate::stdout(&out);
    assert!(
        text.contains("CPU 9999") && !text.contains("os error 0"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Item 8: lockstep equals `simulate` in the bytes it prints, not in values a parser rounded.
#[test]
fn lockstep_prints_the_same_bytes_as_simulate() {
    let _machine = crate::shared_machine();
    let sim = crate::cfmmr(["simulate", &scout_arg(), "--json"]);
    let out = run_with_timeout(
        &args(&[
            "launch",
            &scout_arg(),
            "--mode",
            "lockstep",
            "--json",
            "--run-id",
            &unique("bytes"),
        ]),
        Duration::from_secs(120),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let a = crate::json_field_text(&crate::stdout(&sim), "final");
    let b = crate::json_field_text(&crate::stdout(&out), "final");
    assert!(a.is_some(), "{}", crate::stdout(&sim));
    assert_eq!(a, b, "the final errors differ in their printed bytes");
}
