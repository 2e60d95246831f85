//! `cfmmr launch` over the real binary, real processes and real iceoryx2 shared memory: lockstep
//! equals `simulate` bit for bit, real time converges, clean Ctrl-C, a relaunch after `kill -9`
//! of the whole run, two runs at once. Every child process is guarded by a timeout. The fault
//! drills are in `drills.rs`.

use crate::{cfmmr, scout, stderr, stdout};
use serde_json::Value;
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Runs the binary with `args`, killing it (and failing the test) after `limit`.
pub(crate) fn run_with_timeout(args: &[String], limit: Duration) -> Output {
    let child = spawn(args);
    wait_with_timeout(child, limit)
}

/// `name:wchan` of every thread of process `pid` (what the kernel says each waits in).
fn where_threads_wait(pid: u32) -> String {
    let read = |p: std::path::PathBuf| std::fs::read_to_string(p).unwrap_or_default();
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return "?".into();
    };
    let mut out: Vec<String> = tasks
        .flatten()
        .map(|t| {
            let dir = t.path();
            format!(
                "{}:{}",
                read(dir.join("comm")).trim(),
                read(dir.join("wchan")).trim()
            )
        })
        .collect();
    out.sort();
    out.join(", ")
}

pub(crate) fn spawn(args: &[String]) -> Child {
    match Command::new(env!("CARGO_BIN_EXE_cfmmr"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
    {
        Ok(c) => c,
        Err(e) => panic!("cannot start cfmmr: {e}"),
    }
}

pub(crate) fn wait_with_timeout(mut child: Child, limit: Duration) -> Output {
    let began = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(_)) => break,
            Ok(None) if began.elapsed() > limit => {
                // Where each thread of the stuck process waits, for the failure message.
                let threads = where_threads_wait(child.id());
                let _ = child.kill();
                let out = child.wait_with_output();
                panic!("timed out after {limit:?}; its threads wait in {threads}: {out:?}");
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => panic!("wait failed: {e}"),
        }
    }
    match child.wait_with_output() {
        Ok(o) => o,
        Err(e) => panic!("cannot collect output: {e}"),
    }
}

pub(crate) fn args(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| (*s).to_owned()).collect()
}

/// `launch` of the scout in `mode` for `duration_s`, as `run_id`, recorded to `record`.
pub(crate) fn launch_args(
    run_id: &str,
    mode: &str,
    duration_s: &str,
    record: &Path,
) -> Vec<String> {
    args(&[
        "launch",
        &scout_arg(),
        "--json",
        "--mode",
        mode,
        "--duration-s",
        duration_s,
        "--run-id",
        run_id,
        "--record",
        &record.display().to_string(),
    ])
}

pub(crate) fn with_sets(mut base: Vec<String>, sets: &[&str]) -> Vec<String> {
    for s in sets {
        base.push("--set".into());
        base.push((*s).to_owned());
    }
    base
}

pub(crate) fn json(out: &Output) -> Value {
    match serde_json::from_str(stdout(out).trim()) {
        Ok(v) => v,
        Err(e) => panic!(
            "not JSON ({e}); status {:?}; stdout {}; stderr {}",
            out.status,
            stdout(out),
            stderr(out)
        ),
    }
}

/// Two `--json` outputs print the same bytes for `final` (Table 1's errors).
pub(crate) fn assert_same_final(a: &Output, b: &Output, what: &str) {
    let (a, b) = (stdout(a), stdout(b));
    let fa = crate::json_field_text(&a, "final");
    assert!(fa.is_some(), "{what}: no final in {a}");
    assert_eq!(fa, crate::json_field_text(&b, "final"), "{what}");
}

pub(crate) fn scout_arg() -> String {
    scout().display().to_string()
}

/// The pids of the live processes whose `/proc/<pid>/<file>` satisfies `keep`.
pub(crate) fn proc_pids(file: &str, keep: impl Fn(&[u8]) -> bool) -> Vec<u32> {
    let mut pids = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return pids;
    };
    for e in entries.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        if std::fs::read(e.path().join(file)).is_ok_and(|raw| keep(&raw)) {
            pids.push(pid);
        }
    }
    pids
}

/// The pids of the processes whose command line holds every one of `needles`.
pub(crate) fn pids_with(needles: &[&str]) -> Vec<u32> {
    proc_pids("cmdline", |raw| {
        let cmd = String::from_utf8_lossy(raw).replace('\0', " ");
        let argv = cmd.split(' ');
        // A needle with a space is a piece of the command line; one without must be a whole
        // argument, so that run `t1-k9` does not match run `t1-k9x`.
        let found = |n: &&str| {
            if n.contains(' ') {
                cmd.contains(*n)
            } else {
                argv.clone().any(|a| a == *n)
            }
        };
        needles.iter().all(found)
    })
}

pub(crate) fn kill(pid: u32, sig: &str) {
    let _ = Command::new("kill")
        .arg(format!("-{sig}"))
        .arg(pid.to_string())
        .status();
}

/// Waits until `count` node processes of `run_id` are up.
pub(crate) fn wait_for_nodes(run_id: &str, count: usize, limit: Duration) {
    let began = Instant::now();
    while pids_with(&["node", run_id]).len() < count {
        assert!(
            began.elapsed() < limit,
            "the nodes of {run_id} did not start"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

pub(crate) fn unique(name: &str) -> String {
    format!("t{}-{name}", std::process::id())
}

/// The first CPU this process may run on (`Cpus_allowed_list` of /proc/self/status).
fn first_allowed_cpu() -> u32 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            let list = s
                .lines()
                .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))?;
            let first = list.trim().split([',', '-']).next()?;
            first.parse().ok()
        })
        .unwrap_or(0)
}

#[test]
fn lockstep_launch_equals_simulate_bit_for_bit() {
    let _machine = crate::shared_machine();
    // Lockstep pins its nodes to `realtime.cpus` too, but never raises them to SCHED_FIFO (its
    // waits poll): the first case asks for both.
    let pinned = format!("realtime.cpus=[{}]", first_allowed_cpu());
    let cases: &[&[&str]] = &[
        &["scenario.case=1", &pinned, "realtime.priority=50"],
        &["scenario.case=1"],
        &["scenario.case=2"],
        &["scenario.case=3"],
        &[
            "scenario.case=3",
            "robot.n_axles=4",
            "scenario.target=[3.0, 0.5, 0.0]",
            "scenario.duration_s=15.0",
        ],
        &[
            "scenario.case=2",
            "rates.kinematic_hz=200",
            "rates.axle_hz=500",
            "scenario.duration_s=10.0",
        ],
    ];
    for sets in cases {
        let sim_out = cfmmr(with_sets(args(&["simulate", &scout_arg(), "--json"]), sets));
        let sim = json(&sim_out);
        let run_id = unique(&format!("eq{}", sets.join("").len()));
        let out = run_with_timeout(
            &with_sets(
                args(&[
                    "launch",
                    &scout_arg(),
                    "--mode",
                    "lockstep",
                    "--json",
                    "--run-id",
                    &run_id,
                ]),
                sets,
            ),
            Duration::from_secs(120),
        );
        assert!(out.status.success(), "{sets:?}: {}", stderr(&out));
        let launched = json(&out);
        assert_eq!(launched["outcome"], "completed", "{launched}");
        // Bit for bit: the printed text of the final errors, which no parser has rounded.
        assert_same_final(&out, &sim_out, &format!("{sets:?}"));
        for key in [
            "converged",
            "time_to_5cm_s",
            "max_speed_mps",
            "max_abs_curvature_per_m",
            "manoeuvres",
            "steps",
            "counters",
        ] {
            assert_eq!(launched[key], sim[key], "{sets:?}: {key}");
        }
        let n = sim["n_axles"].as_u64().unwrap_or(0) as usize;
        let nodes = launched["nodes"].as_array().cloned().unwrap_or_default();
        assert_eq!(
            nodes.len(),
            3 + n,
            "telemetry, plant, kinematic and the axles: {launched}"
        );
        // Telemetry saw every sample of every topic.
        let topics = launched["telemetry"]["topics"]
            .as_array()
            .cloned()
            .unwrap_or_default();
        // Sensors, references, torques and timing per axle; truth, kinematic, the plant's and
        // the kinematic node's timing, and the supervisor's node exits.
        assert_eq!(topics.len(), 4 * n + 5, "{launched}");
        for t in &topics {
            assert_eq!(t["dropped"], 0, "{sets:?}: {t}");
            assert!(t["received"].as_u64().unwrap_or(0) > 0, "{sets:?}: {t}");
        }
        let steps = sim["steps"].as_u64().unwrap_or(0);
        // The plant publishes truth and every axle's sensors once per step.
        for t in topics.iter().filter(|t| {
            t["topic"] == "truth"
                || t["topic"]
                    .as_str()
                    .is_some_and(|n| n.starts_with("sensors/"))
        }) {
            assert_eq!(t["received"].as_u64(), Some(steps), "{sets:?}: {t}");
        }
        for node in &nodes {
            if sets.contains(&pinned.as_str()) && node["node"] != "telemetry" {
                let rt = &node["report"]["rt"];
                assert_eq!(
                    rt["cpu"].as_u64(),
                    Some(u64::from(first_allowed_cpu())),
                    "{node}"
                );
                assert_eq!(rt["priority"], 0, "no SCHED_FIFO in lockstep: {node}");
            }
            assert_eq!(node["exit_code"], 0, "{node}");
            assert!(node["loops"].as_u64().unwrap_or(0) > 0, "{node}");
            // No guard refuses a genuine sample, also when a node runs slower than the plant.
            if let Some(r) = node["report"]["stats"]["rejected"].as_object() {
                assert!(r.values().all(|c| c == 0), "{sets:?}: {node}");
            }
        }
    }
}

#[test]
fn realtime_launch_converges_with_the_bounds_held() {
    let _machine = crate::shared_machine();
    let run_id = unique("rt");
    let out = run_with_timeout(
        // 45 s, not the scenario's 30: under the load of the tests running beside it, skipped
        // cycles slow the run down (it converged after 30 s once in a loaded full-suite run).
        &args(&[
            "launch",
            &scout_arg(),
            "--json",
            "--duration-s",
            "45",
            "--run-id",
            &run_id,
        ]),
        Duration::from_secs(120),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let v = json(&out);
    assert_eq!(v["outcome"], "completed");
    assert_eq!(v["mode"], "realtime");
    // O within 5 cm for good. The whole-train verdict `converged` also wants O's heading within
    // 0.1 rad, which the paper's two-axle law holds only near t = 30 s: it leaves the scout
    // 0.096 rad off at 30 s and 0.102-0.106 rad off from 45 s on in `simulate` (README, "What
    // does not work yet"). Real time is judged here on what it changes: position and bounds.
    let f = &v["final"];
    let o = f["actual_x_m"]
        .as_f64()
        .unwrap_or(1.0)
        .hypot(f["actual_y_m"].as_f64().unwrap_or(1.0));
    assert!(o < 0.05 && v["time_to_5cm_s"].is_number(), "{v}");
    assert!(
        f["heading_error_rad"]
            .as_f64()
            .is_some_and(|h| h.abs() < 0.15),
        "{v}"
    );
    assert!(
        f["max_axle_offset_m"].as_f64().is_some_and(|d| d < 0.10),
        "{v}"
    );
    assert_eq!(v["bound_violations"], v["axle_bound_violations"], "{v}");
    assert!(v["max_speed_mps"].as_f64().is_some_and(|s| s <= 0.5));
    assert!(
        v["max_abs_curvature_per_m"]
            .as_f64()
            .is_some_and(|k| k <= 3.0)
    );
    let t = &v["telemetry"];
    assert!(
        t["data_age"]["count"].as_u64().is_some_and(|c| c > 1000),
        "{t}"
    );
    assert!(
        t["actuation_skew"]["count"]
            .as_u64()
            .is_some_and(|c| c > 1000),
        "{t}"
    );
    // Plant, kinematic, two axles, and the OS baseline probe beside them.
    assert_eq!(t["nodes"].as_array().map(Vec::len), Some(5), "{t}");
    assert_eq!(t["nodes"][4]["node"], "os_baseline", "{t}");
    assert!(
        t["nodes"][4]["wake_latency"]["count"]
            .as_u64()
            .is_some_and(|c| c > 1000),
        "{t}"
    );
    for node in v["nodes"].as_array().cloned().unwrap_or_default() {
        // Overruns are counted and reported, whatever this machine gives.
        assert!(
            node["overruns"].is_u64() && node["skipped"].is_u64(),
            "{node}"
        );
        if node["node"] != "telemetry" {
            assert!(node["loops"].as_u64().unwrap_or(0) > 1000, "{node}");
            // The guards refuse no genuine sample in real time either.
            let rejected = &node["report"]["stats"]["rejected"];
            assert!(
                rejected
                    .as_object()
                    .is_some_and(|r| r.values().all(|c| c == 0)),
                "{node}"
            );
        }
    }
}

#[test]
fn ctrl_c_stops_every_node_cleanly() {
    let _machine = crate::shared_machine();
    let run_id = unique("int");
    let dir = crate::scratch("interrupted");
    let path = dir.join("int.mcap");
    let child = spawn(&launch_args(&run_id, "realtime", "600", &path));
    let pid = child.id();
    wait_for_nodes(&run_id, 5, Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(700));
    kill(pid, "INT");
    let out = wait_with_timeout(child, Duration::from_secs(20));
    assert_eq!(out.status.code(), Some(130), "{}", stderr(&out));
    let v = json(&out);
    assert_eq!(v["outcome"], "interrupted");
    for node in v["nodes"].as_array().cloned().unwrap_or_default() {
        assert_eq!(node["exit_code"], 0, "a clean stop: {node}");
    }
    assert!(
        pids_with(&["node", &run_id]).is_empty(),
        "nodes left behind"
    );
    // The recording was finalised: the official reader reads it to the end.
    let d = decode_mcap(&path);
    assert!(
        d["topics"]["truth"]["count"]
            .as_u64()
            .is_some_and(|c| c > 100),
        "{d}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Decodes a recording with the official `mcap` reader and ROS 2 decoder (Python).
pub(crate) fn decode_mcap(path: &std::path::Path) -> Value {
    let script = crate::root().join("tests/integration/py/decode_mcap.py");
    let decoded = match Command::new(crate::python())
        .arg(&script)
        .arg(path)
        .output()
    {
        Ok(o) => o,
        Err(e) => panic!("cannot run the readers' python: {e}"),
    };
    assert!(
        decoded.status.success(),
        "the official reader failed: {}",
        String::from_utf8_lossy(&decoded.stderr)
    );
    match serde_json::from_slice(&decoded.stdout) {
        Ok(d) => d,
        Err(e) => panic!("{e}: {}", String::from_utf8_lossy(&decoded.stdout)),
    }
}

#[test]
fn kill_9_of_launch_stops_its_nodes_and_a_relaunch_works() {
    let _machine = crate::shared_machine();
    let run_id = unique("k9");
    let child = spawn(&args(&[
        "launch",
        &scout_arg(),
        "--duration-s",
        "600",
        "--run-id",
        &run_id,
    ]));
    wait_for_nodes(&run_id, 5, Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(300));
    kill(child.id(), "KILL");
    // The supervisor cannot handle SIGKILL, but its nodes get SIGTERM when it dies
    // (PR_SET_PDEATHSIG) and stop by themselves.
    let began = Instant::now();
    while !pids_with(&["node", &run_id]).is_empty() {
        assert!(
            began.elapsed() < Duration::from_secs(5),
            "nodes outlived their supervisor: {:?}",
            pids_with(&["node", &run_id])
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = wait_with_timeout(child, Duration::from_secs(10));
    let again = unique("k9again");
    let out = run_with_timeout(
        &args(&[
            "launch",
            &scout_arg(),
            "--json",
            "--mode",
            "lockstep",
            "--duration-s",
            "2",
            "--run-id",
            &again,
        ]),
        Duration::from_secs(60),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let v = json(&out);
    assert_eq!(v["outcome"], "completed");
    // Whoever cleaned them (this launch, or another test's running beside it), nothing of the
    // killed run is left.
    let left: Vec<_> = cfmmr_runtime::ipc::list_nodes()
        .into_iter()
        .filter(|(name, _)| name.starts_with(&format!("cfmmr-{run_id}-")))
        .collect();
    assert!(left.is_empty(), "stale nodes of the killed run: {left:?}");
}

#[test]
fn two_runs_at_once_do_not_interfere() {
    let _machine = crate::shared_machine();
    let a = spawn(&with_sets(
        args(&[
            "launch",
            &scout_arg(),
            "--json",
            "--mode",
            "lockstep",
            "--run-id",
            &unique("twoa"),
        ]),
        &["scenario.case=1", "scenario.duration_s=10.0"],
    ));
    let b = spawn(&with_sets(
        args(&[
            "launch",
            &scout_arg(),
            "--json",
            "--mode",
            "lockstep",
            "--run-id",
            &unique("twob"),
        ]),
        &["scenario.case=3", "scenario.duration_s=10.0"],
    ));
    let (a, b) = (
        wait_with_timeout(a, Duration::from_secs(120)),
        wait_with_timeout(b, Duration::from_secs(120)),
    );
    for (out, case) in [(a, "scenario.case=1"), (b, "scenario.case=3")] {
        assert!(out.status.success(), "{case}: {}", stderr(&out));
        let sim = cfmmr(with_sets(
            args(&["simulate", &scout_arg(), "--json"]),
            &[case, "scenario.duration_s=10.0"],
        ));
        assert_same_final(&out, &sim, case);
    }
}

/// The shared memory a run creates is not writable by other users, and a port under another
/// run's prefix hears nothing of it.
#[test]
fn a_runs_shared_memory_is_private_and_other_prefixes_hear_nothing() {
    let _machine = crate::shared_machine();
    let run_id = unique("private");
    let child = spawn(&args(&[
        "launch",
        &scout_arg(),
        "--json",
        "--duration-s",
        "4",
        "--run-id",
        &run_id,
    ]));
    wait_for_nodes(&run_id, 5, Duration::from_secs(20));
    let wrong = unique("wrongprefix");
    let (_ports, mut sensors) =
        crate::listen::<cfmmr_runtime::wire::SensorSample>(&wrong, "sensors/0");
    let mut heard = 0;
    let mut checked = 0;
    let began = Instant::now();
    while began.elapsed() < Duration::from_millis(1500) {
        heard += sensors.drain(|_| {});
        // Every segment and every management file of the runs now alive: no write bit for
        // group or others. (iceoryx2's one global `*.global_mgmt` file, shared by every
        // process on the machine, is its own and is left out.)
        for dir in ["/dev/shm", "/tmp/iceoryx2/services", "/tmp/iceoryx2/nodes"] {
            for entry in walk(std::path::Path::new(dir)) {
                let name = entry.display().to_string();
                let foreign = dir == "/dev/shm" && !name.contains("iox2");
                if foreign || name.ends_with(".global_mgmt") {
                    continue;
                }
                use std::os::unix::fs::PermissionsExt;
                if let Ok(meta) = std::fs::metadata(&entry)
                    && meta.is_file()
                {
                    let mode = meta.permissions().mode() & 0o777;
                    assert_eq!(mode & 0o022, 0, "{name} has mode {mode:o}");
                    checked += 1;
                }
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(checked > 10, "only {checked} files seen");
    assert_eq!(heard, 0, "a port under another prefix received samples");
    let out = wait_with_timeout(child, Duration::from_secs(30));
    assert!(out.status.success(), "{}", stderr(&out));
}

/// Every file under `dir`, recursively (files that vanish meanwhile are skipped).
fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return out;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

/// Drill 3: SIGINT and SIGTERM to `launch` at moments from start-up to mid-run: a clean stop
/// every time (exit 130 or 143; no process of its group, no shared memory of the run left), and a
/// recording, if telemetry had begun one, finalised.
#[test]
fn signals_at_any_moment_stop_the_run_cleanly() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("signals");
    for (i, (delay_ms, sig, code)) in [
        (0u64, "INT", 130),
        (30, "TERM", 143),
        (120, "INT", 130),
        (350, "TERM", 143),
        (700, "INT", 130),
        (1500, "TERM", 143),
        // Two moments drawn at random (printed on failure), one per signal.
        (cfmmr_runtime::rt::now_ns() % 2000, "INT", 130),
        ((cfmmr_runtime::rt::now_ns() / 7) % 2000, "TERM", 143),
    ]
    .into_iter()
    .enumerate()
    {
        let run_id = unique(&format!("sig{i}"));
        let path = dir.join(format!("{i}.mcap"));
        let child = crate::drills::spawn_group(&args(&[
            "launch",
            &scout_arg(),
            "--json",
            "--duration-s",
            "600",
            "--run-id",
            &run_id,
            "--record",
            &path.display().to_string(),
        ]));
        let pgid = child.id();
        std::thread::sleep(Duration::from_millis(delay_ms));
        let what = format!("SIG{sig} after {delay_ms} ms");
        eprintln!("signals: {what}");
        kill(child.id(), sig);
        let out = wait_with_timeout(child, Duration::from_secs(30));
        // A signal that lands before `launch` has installed its handlers (the process is still
        // starting, no node exists yet) ends it by the default action: the shell still sees
        // 128 + the signal, and nothing is left behind (checked below).
        use std::os::unix::process::ExitStatusExt;
        let by_signal = out.status.signal() == Some(code - 128);
        assert!(
            out.status.code() == Some(code) || by_signal,
            "{what}: {:?} {}",
            out.status,
            stderr(&out)
        );
        assert!(
            !stderr(&out).contains("panicked"),
            "{what}: {}",
            stderr(&out)
        );
        // No process of the run's group, no iceoryx2 node or service of the run, is left.
        crate::drills::assert_nothing_left(&what, pgid, &run_id);
        if path.exists() {
            let (status, v) = crate::cfmmr_json(&["jitter", &path.display().to_string(), "--json"]);
            assert_eq!(status, Some(0), "{what}: {v}");
            assert_eq!(
                v["damage"],
                Value::Null,
                "{what}: the file is not finalised: {v}"
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
