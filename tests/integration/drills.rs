//! Fault drills over the real binary, real processes and real shared memory, each guarded by a
//! timeout: `kill -9` of every node kind in both modes, an axle frozen by SIGSTOP, forged samples
//! (NaN, infinity, steps out of order) injected on a run's topics, and a run on a loaded machine.
//! Each checks what the README's drill table states. Latencies are measured and printed
//! (`cargo test --release drill -- --nocapture`), and asserted only against bounds loose enough
//! never to flake on a shared machine: the figures belong in the table, not in a verdict.

use crate::launch::{json, launch_args, pids_with, unique, wait_for_nodes, wait_with_timeout};
use crate::stderr;
use cfmmr_runtime::rt::now_ns;
use cfmmr_runtime::wire::{
    AxleReferenceMsg, KinematicStatus, LoopTiming, SensorSample, TorqueCommand, TruthSample,
    WireMessage,
};
use serde_json::Value;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Starts `cfmmr` in a process group of its own (its pid is the group id), so the test can
/// check afterwards that no process of the group is left.
pub(crate) fn spawn_group(args: &[String]) -> Child {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_cfmmr"));
    cmd.args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0);
    // SIGINT and SIGTERM at their default action, whatever the test harness inherited (a
    // harness started as a background job of a non-interactive shell ignores SIGINT).
    cfmmr_runtime::rt::default_stop_signals(&mut cmd);
    match cmd.spawn() {
        Ok(c) => c,
        Err(e) => panic!("cannot start cfmmr: {e}"),
    }
}

/// The live processes of process group `pgid` (from `/proc/<pid>/stat`).
pub(crate) fn group_members(pgid: u32) -> Vec<u32> {
    crate::launch::proc_pids("stat", |raw| {
        // `pid (comm) state ppid pgrp ...`; comm may hold spaces, so split after the last ')'.
        let stat = String::from_utf8_lossy(raw);
        stat.rsplit_once(')').is_some_and(|(_, rest)| {
            rest.split_whitespace()
                .nth(2)
                .and_then(|g| g.parse::<u32>().ok())
                == Some(pgid)
        })
    })
}

/// Nothing of run `run_id` is left: no process of its group, no iceoryx2 node, no service.
pub(crate) fn assert_nothing_left(what: &str, pgid: u32, run_id: &str) {
    let began = Instant::now();
    loop {
        let procs = group_members(pgid);
        let nodes: Vec<_> = cfmmr_runtime::ipc::list_nodes()
            .into_iter()
            .filter(|(name, _)| {
                name.starts_with(&format!("cfmmr-{run_id}-"))
                    || name.starts_with(&format!("{run_id}-"))
            })
            .collect();
        let prefix = cfmmr_runtime::ipc::run_prefix(run_id);
        let services: Vec<_> = cfmmr_runtime::ipc::list_services()
            .into_iter()
            .filter(|s| s.starts_with(&prefix))
            .collect();
        if procs.is_empty() && nodes.is_empty() && services.is_empty() {
            return;
        }
        assert!(
            began.elapsed() < Duration::from_secs(3),
            "{what}: left behind: processes {procs:?}, iceoryx2 nodes {nodes:?}, services {services:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Sends `sig` to `pid` and returns the monotonic time just before.
pub(crate) fn signal_now(pid: u32, sig: i32) -> u64 {
    let t = now_ns();
    assert!(
        cfmmr_runtime::rt::send_signal(pid, sig),
        "kill({pid}, {sig}) failed"
    );
    t
}

/// What a test reads back from a recording (with cfmmr's own reader).
#[derive(Debug, Default)]
struct Recorded {
    /// Plant steps of the `truth` messages, in file order, with their stamps.
    truth: Vec<(u64, u64)>,
    /// Every applied torque in `truth` was finite.
    torques_finite: bool,
    /// The plant's own loop counter: the last `timing/plant` message.
    plant_timing: Option<LoopTiming>,
    /// The events, in file order.
    events: Vec<Value>,
    /// Torque messages on `forged/torque/0` with a non-finite torque (forgeries, recorded apart
    /// as they were sent).
    forged_torques: u64,
    /// What stopped the read, if anything.
    damage: Option<String>,
}

fn read_recording(path: &Path) -> Recorded {
    let mut r = Recorded {
        torques_finite: true,
        ..Recorded::default()
    };
    let scan = cfmmr_telemetry::read::read_log(path, |m| match m.channel.topic.as_str() {
        "truth" => {
            if let Some(t) = TruthSample::from_cdr(m.data) {
                r.truth.push((t.step, t.stamp_ns));
                r.torques_finite &= t
                    .axles
                    .iter()
                    .all(|a| a.applied_torque_nm.iter().all(|v| v.is_finite()));
            }
        }
        "timing/plant" => r.plant_timing = LoopTiming::from_cdr(m.data),
        "events" => {
            if let Ok(v) = serde_json::from_slice(m.data) {
                r.events.push(v);
            }
        }
        // Forged samples are recorded apart from the genuine stream.
        "forged/torque/0" => {
            if let Some(t) = TorqueCommand::from_cdr(m.data) {
                r.forged_torques += u64::from(!t.left_nm.is_finite());
            }
        }
        _ => {}
    });
    match scan {
        Ok(s) => r.damage = s.damage,
        Err(e) => panic!("{}: {e}", path.display()),
    }
    r
}

pub(crate) fn node<'a>(v: &'a Value, name: &str) -> &'a Value {
    match v["nodes"]
        .as_array()
        .and_then(|n| n.iter().find(|n| n["node"] == name))
    {
        Some(n) => n,
        None => panic!("no node {name} in {v}"),
    }
}

fn events_of<'a>(rec: &'a Recorded, kind: &str, node: &str) -> Vec<&'a Value> {
    rec.events
        .iter()
        .filter(|e| e["kind"] == kind && e["node"] == node)
        .collect()
}

/// Drill 1: `kill -9` of each node kind, in real time and in lockstep.
#[test]
fn drill_kill_9_of_each_node_kind() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("drill-kill");
    let mut detections_ms = Vec::new();
    for mode in ["realtime", "lockstep"] {
        for victim in ["plant", "kinematic", "axle", "telemetry"] {
            detections_ms.push(kill_9(&dir, mode, victim));
        }
    }
    detections_ms.sort_by(f64::total_cmp);
    eprintln!(
        "drill 1: detection latency over {} kills: p50 {:.2} ms, max {:.2} ms",
        detections_ms.len(),
        detections_ms[detections_ms.len() / 2],
        detections_ms[detections_ms.len() - 1]
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// One kill of drill 1: `kill -9` of `victim` in a run of `mode`; the supervisor's detection
/// latency (ms).
fn kill_9(dir: &Path, mode: &str, victim: &str) -> f64 {
    let what = format!("kill -9 {victim} ({mode})");
    let run_id = unique(&format!("k9{victim}{mode}"));
    let path = dir.join(format!("{victim}-{mode}.mcap"));
    let child = spawn_group(&launch_args(&run_id, mode, "600", &path));
    let pgid = child.id();
    wait_for_nodes(&run_id, 5, Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(1200));
    let needle = match victim {
        "axle" => "node axle --index 0".to_owned(),
        v => format!("node {v} "),
    };
    let pids = pids_with(&[&needle, &run_id]);
    if pids.len() != 1 {
        let out = wait_with_timeout(child, Duration::from_secs(30));
        panic!(
            "{what}: {pids:?}: {}\n{}",
            stderr(&out),
            crate::stdout(&out)
        );
    }
    let killed_at = signal_now(pids[0], libc::SIGKILL);
    let out = wait_with_timeout(child, Duration::from_secs(30));
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{what}: {err}");
    let name = if victim == "axle" { "axle1" } else { victim };
    assert!(
        err.contains(&format!("{name} (pid {})", pids[0]))
            && err.contains("killed by SIGKILL (signal 9)"),
        "{what}: {err}"
    );
    let v = json(&out);
    assert_eq!(v["outcome"], "node_failed", "{what}");
    let detected = v["failure_detected_ns"].as_u64().unwrap_or(0);
    let latency_ms = detected.saturating_sub(killed_at) as f64 / 1e6;
    // The figure goes in the README; 1 s only catches a supervisor that stopped looking.
    assert!(
        detected >= killed_at && latency_ms < 1000.0,
        "{what}: {latency_ms} ms"
    );
    let (n, plant_steps, unrecorded_ms) =
        check_recording_of_kill(&what, &path, &v, victim, mode, killed_at);
    eprintln!(
        "drill 1: {what}: detected after {latency_ms:.2} ms; {n} of {plant_steps} plant \
         steps recorded; recording ends {unrecorded_ms:.1} ms before the kill"
    );
    assert_nothing_left(&what, pgid, &run_id);
    latency_ms
}

/// The file of a kill is whole (recovered, when its writer was the victim) and holds every step
/// of the plant up to the fault; a dead controller's axles were in safe stop first. Returns the
/// steps recorded, the plant's steps, and how long before the kill the recording ends (ms).
fn check_recording_of_kill(
    what: &str,
    path: &Path,
    v: &Value,
    victim: &str,
    mode: &str,
    killed_at: u64,
) -> (u64, u64, f64) {
    // The file is whole (recovered, when its writer was the victim) and holds every step
    // of the plant up to the fault.
    let rec = read_recording(path);
    assert_eq!(rec.damage, None, "{what}: not finalised");
    assert_eq!(
        v["recording_recovered"].is_null(),
        victim != "telemetry",
        "{what}: {}",
        v["recording_recovered"]
    );
    let steps: Vec<u64> = rec.truth.iter().map(|t| t.0).collect();
    let n = steps.len() as u64;
    assert!(n > 100, "{what}: {n} steps recorded");
    assert!(
        steps.iter().enumerate().all(|(i, s)| *s == i as u64),
        "{what}: the recorded plant steps have a gap"
    );
    let plant_steps = match victim {
        // The plant's own counter, when it survived; its last published one otherwise.
        "plant" => rec.plant_timing.map_or(0, |t| t.step + 1),
        _ => node(v, "plant")["loops"].as_u64().unwrap_or(0),
    };
    let last_stamp = rec.truth.last().map_or(0, |t| t.1);
    let unrecorded_before_fault_ms = killed_at.saturating_sub(last_stamp) as f64 / 1e6;
    if victim == "telemetry" || victim == "plant" {
        // Whatever telemetry had not yet written out died with it: at most the last
        // `record.flush_ms` (50 ms) before the kill, plus its queue. A dead plant's
        // samples that telemetry had not yet taken die with the plant's memory (in
        // lockstep the plant runs up to 256 steps ahead of telemetry).
        // (A dead plant's own counter died with it: the last `timing/plant` recorded
        // may lag the last `truth`, which it drained first.)
        assert!(
            victim == "plant" || n <= plant_steps,
            "{what}: {n} > {plant_steps}"
        );
        assert!(
            unrecorded_before_fault_ms < 100.0,
            "{what}: the last {unrecorded_before_fault_ms} ms before the fault are lost"
        );
    } else {
        // Every step the plant ran is in the file; a plant stopped while it waited for
        // the dead node's sample had published the truth of one step more than it ran.
        assert!(
            n == plant_steps || n == plant_steps + 1,
            "{what}: {n} steps recorded, the plant ran {plant_steps}"
        );
    }

    // A controller died: in real time the plant's watchdog put every axle into safe stop
    // before the plant was stopped; in lockstep the plant waited for the missing command
    // and never integrated a step without it.
    if mode == "realtime" && matches!(victim, "kinematic" | "axle") {
        let plant_exit = rec
            .events
            .iter()
            .position(|e| e["kind"] == "node_exit" && e["node"] == "plant");
        for axle in ["axle1", "axle2"] {
            let stop = rec
                .events
                .iter()
                .rposition(|e| e["kind"] == "safe_stop" && e["node"] == axle);
            assert!(
                stop.is_some() && stop < plant_exit,
                "{what}: no safe stop of {axle} before the plant stopped: {:?}",
                rec.events
            );
        }
    }
    (n, plant_steps, unrecorded_before_fault_ms)
}

/// Drill 2: an axle controller frozen for 0.5 s (SIGSTOP, then SIGCONT).
#[test]
fn drill_sigstop_of_an_axle_trips_the_watchdog_and_it_recovers() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("drill-stop");
    let run_id = unique("stop");
    let path = dir.join("stop.mcap");
    let child = spawn_group(&launch_args(&run_id, "realtime", "4", &path));
    let pgid = child.id();
    wait_for_nodes(&run_id, 5, Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(1500));
    let axle = pids_with(&["node axle --index 0", &run_id]);
    assert_eq!(axle.len(), 1, "{axle:?}");
    let stopped_at = signal_now(axle[0], libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(500));
    let resumed_at = signal_now(axle[0], libc::SIGCONT);
    let out = wait_with_timeout(child, Duration::from_secs(30));
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let v = json(&out);
    assert_eq!(v["outcome"], "completed");
    // The loop counts show the half second: the frozen axle ran ~500 fewer cycles (skipped).
    let (plant, axle1, axle2) = (node(&v, "plant"), node(&v, "axle1"), node(&v, "axle2"));
    assert_eq!(plant["loops"], 4000, "{plant}");
    // Judged against axle2, which shared the same load (on a busy machine both skip cycles
    // besides the freeze: 716 and 200 in one loaded run).
    let skipped = axle1["skipped"].as_u64().unwrap_or(0);
    let beside = axle2["skipped"].as_u64().unwrap_or(0);
    assert!(
        (400..=700).contains(&skipped.saturating_sub(beside)),
        "axle1 skipped {skipped} cycles, axle2 {beside}: {axle1} {axle2}"
    );
    let lost = axle2["loops"].as_u64().unwrap_or(0) - axle1["loops"].as_u64().unwrap_or(0);
    assert!(lost >= 400, "axle1 ran {lost} cycles fewer than axle2");
    let watchdog = &v["watchdog"];
    assert!(
        watchdog["safe_stops"].as_u64() >= Some(1),
        "{}",
        v["watchdog"]
    );
    assert!(
        watchdog["recoveries"].as_u64() >= Some(1),
        "{}",
        v["watchdog"]
    );

    // The events are in the log, in order, within the freeze.
    let rec = read_recording(&path);
    assert_eq!(rec.damage, None);
    let stop = events_of(&rec, "safe_stop", "axle1");
    let back = events_of(&rec, "recovered", "axle1");
    let at = |e: &Value| e["time_ns"].as_u64().unwrap_or(0);
    let stop_t = stop.iter().map(|e| at(e)).find(|t| *t >= stopped_at);
    let back_t = back.iter().map(|e| at(e)).find(|t| *t >= resumed_at);
    let (Some(stop_t), Some(back_t)) = (stop_t, back_t) else {
        panic!(
            "no safe stop and recovery of axle1 around the freeze: {:?}",
            rec.events
        );
    };
    eprintln!(
        "drill 2: safe stop {:.1} ms after SIGSTOP, recovery {:.1} ms after SIGCONT; axle1 \
         skipped {skipped} cycles; plant ran all 4000 steps",
        (stop_t - stopped_at) as f64 / 1e6,
        (back_t - resumed_at) as f64 / 1e6,
    );
    assert!(
        stop_t < resumed_at,
        "the safe stop came after the freeze ended"
    );
    assert_nothing_left("SIGSTOP drill", pgid, &run_id);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A test-only publisher on `topic` of a live run.
fn forger<T>(ports: &cfmmr_runtime::ipc::Ports, topic: &str) -> cfmmr_runtime::ipc::Pub<T>
where
    T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static,
{
    match ports.publisher(topic) {
        Ok(p) => p,
        Err(e) => panic!("{topic}: {e}"),
    }
}

/// Drill 4: forged samples injected on a live run's topics by a test-only publisher under the
/// run's prefix: NaN and infinite values, a step out of order, a step from the future, the wrong
/// axle. Each consumer refuses them by origin and counts them, keeps its last good value, the event
/// is in the log, the forgeries are recorded apart, and the plant never applies a non-finite torque.
#[test]
fn drill_forged_samples_are_refused_counted_and_logged() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("drill-inject");
    let run_id = unique("inject");
    let path = dir.join("inject.mcap");
    let child = spawn_group(&launch_args(&run_id, "realtime", "4", &path));
    let pgid = child.id();
    wait_for_nodes(&run_id, 5, Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(1000));
    let ports = match cfmmr_runtime::ipc::Ports::new(&run_id, &format!("{run_id}-forger")) {
        Ok(p) => p,
        Err(e) => panic!("{e}"),
    };
    let mut torque = forger::<TorqueCommand>(&ports, "torque/0");
    let mut sensors = forger::<SensorSample>(&ports, "sensors/1");
    let mut reference = forger::<AxleReferenceMsg>(&ports, "reference/0");
    let mut kinematic = forger::<KinematicStatus>(&ports, "kinematic");
    // Each forgery is sent many times over half a second: a consumer sees the newest sample of
    // each publisher once per cycle.
    for i in 0..300u64 {
        // 75 sends of each forgery in turn.
        let kind = i / 75;
        let bad = TorqueCommand {
            step: if kind == 1 { 3 } else { 1000 + i },
            axle: if kind == 2 { 1 } else { 0 },
            left_nm: if kind == 0 { f64::NAN } else { 0.0 },
            right_nm: if kind == 3 { f64::INFINITY } else { 0.0 },
            ..TorqueCommand::default()
        };
        torque.send(&bad);
        sensors.send(&SensorSample {
            step: if kind == 1 { u64::MAX } else { 1000 + i },
            axle: 1,
            speed_mps: if kind == 1 { 0.0 } else { f64::INFINITY },
            ..SensorSample::default()
        });
        reference.send(&AxleReferenceMsg {
            step: 1000 + i,
            v_mps: f64::NAN,
            ..AxleReferenceMsg::default()
        });
        kinematic.send(&KinematicStatus {
            step: 5,
            kappa_per_m: f64::NEG_INFINITY,
            ..KinematicStatus::default()
        });
        std::thread::sleep(Duration::from_micros(1700));
    }
    let out = wait_with_timeout(child, Duration::from_secs(30));
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let v = json(&out);
    assert_eq!(v["outcome"], "completed");
    let rejected = |n: &str| node(&v, n)["report"]["stats"]["rejected"].clone();
    let count = |r: &Value, k: &str| r[k].as_u64().unwrap_or(0);
    // The forger is no node of the run: every consumer refuses its samples by origin, before
    // their values are looked at (the guard's checks of values, steps and axles hold for the
    // genuine publishers; the unit tests of `step::guard` try each).
    for n in ["plant", "axle1", "axle2", "kinematic"] {
        let r = rejected(n);
        assert!(count(&r, "unknown_publisher") > 0, "{n}: {r}");
    }
    let plant = rejected("plant");
    let (axle1, axle2) = (rejected("axle1"), rejected("axle2"));
    // The controllers kept working on their last good values: the run still met its bounds.
    // (The two axles' references pivot as v -> 0, the paper's (36); O's command never leaves.)
    assert_eq!(v["bound_violations"], v["axle_bound_violations"], "{v}");
    assert!(
        v["final"]["e_m"].as_f64().is_some_and(f64::is_finite),
        "{v}"
    );

    let rec = read_recording(&path);
    assert_eq!(rec.damage, None);
    assert!(rec.torques_finite, "the plant applied a non-finite torque");
    assert!(
        rec.forged_torques > 0,
        "the log does not show the forgeries"
    );
    for n in ["plant", "axle1", "axle2"] {
        assert!(
            !events_of(&rec, "rejected_input", n).is_empty(),
            "no rejected_input event of {n}: {:?}",
            rec.events
        );
    }
    eprintln!(
        "drill 4: refused: plant {plant}, axle1 {axle1}, axle2 {axle2}, kinematic {}; {} forged \
         torques in the log, none applied",
        rejected("kinematic"),
        rec.forged_torques
    );
    drop((torque, sensors, reference, kinematic, ports));
    assert_nothing_left("injection drill", pgid, &run_id);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Busy processes, one per core, killed when dropped.
struct Load(Vec<Child>);

impl Load {
    fn start() -> Self {
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        Self(
            (0..cores)
                .map(|_| {
                    match Command::new("sh")
                        .args(["-c", "while :; do :; done"])
                        .stdin(Stdio::null())
                        .spawn()
                    {
                        Ok(c) => c,
                        Err(e) => panic!("cannot start a busy process: {e}"),
                    }
                })
                .collect(),
        )
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Drill 7: the whole 2-axle run in real time with every core loaded by busy processes.
#[test]
fn drill_a_loaded_machine_keeps_the_run_going_and_counts_its_overruns() {
    let _machine = crate::whole_machine();
    let dir = crate::scratch("drill-load");
    let run_id = unique("load");
    let path = dir.join("load.mcap");
    let load = Load::start();
    let child = spawn_group(&launch_args(&run_id, "realtime", "5", &path));
    let pgid = child.id();
    let out = wait_with_timeout(child, Duration::from_secs(60));
    drop(load);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let v = json(&out);
    assert_eq!(v["outcome"], "completed");
    assert_eq!(node(&v, "plant")["loops"], 5000);
    // Honest counts: what each node counted itself equals what telemetry saw it report (the
    // node's last cycle may overrun after its last report).
    let telemetry = v["telemetry"]["nodes"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let mut misses = Vec::new();
    for n in ["plant", "kinematic", "axle1", "axle2"] {
        let own = node(&v, n)["overruns"].as_u64().unwrap_or(0);
        let seen = telemetry
            .iter()
            .find(|t| t["node"] == n)
            .and_then(|t| t["deadline_misses"].as_u64());
        let Some(seen) = seen else {
            panic!("telemetry has no {n}: {}", v["telemetry"]);
        };
        assert!(
            own.abs_diff(seen) <= 1,
            "{n}: counted {own}, reported {seen}"
        );
        misses.push(format!("{n} {own}"));
    }
    // The control stays within its bounds, and the plant applied finite torques throughout.
    // (The two axles' references pivot as v -> 0, the paper's (36); O's command never leaves.)
    assert_eq!(v["bound_violations"], v["axle_bound_violations"], "{v}");
    let rec = read_recording(&path);
    assert_eq!(rec.damage, None);
    assert!(rec.torques_finite);
    assert_eq!(rec.truth.len(), 5000);
    let age = &v["telemetry"]["data_age"];
    eprintln!(
        "drill 7: loaded, 5000 of 5000 plant steps; deadline misses {}; data age p99 {} us, \
         max {} us; safe stops {}",
        misses.join(", "),
        age["p99_us"],
        age["max_us"],
        v["watchdog"]["safe_stops"]
    );
    assert_nothing_left("load drill", pgid, &run_id);
    let _ = std::fs::remove_dir_all(&dir);
}
