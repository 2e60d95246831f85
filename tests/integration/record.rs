//! Recordings: `launch --record` read back by the official Python `mcap` reader and decoders
//! (not our code), the per-node histograms in the file against the summary printed at the end,
//! `cfmmr jitter FILE` and `cfmmr check FILE`, and damaged files: truncated, corrupted, empty,
//! foreign, and the file of a telemetry process killed with SIGKILL.

use crate::launch::{
    args, decode_mcap, json, kill, pids_with, run_with_timeout, scout_arg, spawn, unique,
    wait_with_timeout,
};
use crate::{cfmmr, cfmmr_json, stderr, stdout};
use serde_json::Value;
use std::path::Path;
use std::time::{Duration, Instant};

/// A 3 s lockstep run of the scout recorded to `path`; returns `launch --json`'s object.
fn record_lockstep(path: &Path, name: &str) -> Value {
    record_lockstep_for(path, name, "3")
}

/// A lockstep run of the scout of `duration_s` recorded to `path`; returns `launch --json`'s
/// object.
pub(crate) fn record_lockstep_for(path: &Path, name: &str, duration_s: &str) -> Value {
    let out = run_with_timeout(
        &crate::launch::launch_args(&unique(name), "lockstep", duration_s, path),
        Duration::from_secs(60),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    json(&out)
}

/// What the official readers make of a 3 s lockstep recording's scene and clock.
fn assert_scene_and_wall_clock(d: &Value) {
    // The robot in 3D, 30 times a second of the run, decoded by the official protobuf decoder:
    // both axles as boxes in `world`, the front one L/2 ahead of O.
    let scenes = d["topics"]["scene"]["count"].as_u64().unwrap_or(0);
    assert!((89..=91).contains(&scenes), "{d}");
    assert_eq!(d["schemas"]["scene"], "foxglove.SceneUpdate", "{d}");
    assert_eq!(
        d["scene_first"],
        serde_json::json!({"entities": ["robot", "target"], "frame_id": "world", "cubes": 2, "axle0": [0.175, 0.0]}),
        "{d}"
    );
    // Timing carries the simulated time of its step (the plant's 1 kHz).
    assert_eq!(
        d["timing_plant_last"],
        serde_json::json!({"step": 2999, "sim_time_s": 2.999}),
        "{d}"
    );
    // Log times are on the wall clock (2025 or later, not 1970), and a lockstep run's timeline
    // has its simulated length: the truth from step 0 to 2999 spans 2.999 s.
    let (first, last) = (
        d["truth_log_time"][0].as_u64().unwrap_or(0),
        d["truth_log_time"][1].as_u64().unwrap_or(0),
    );
    assert!(first > 1_735_689_600_000_000_000, "{d}");
    assert_eq!(last - first, 2_999_000_000, "{d}");
}

#[test]
fn a_recording_reads_with_the_official_mcap_and_ros2_decoders() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("record");
    let path = dir.join("run.mcap");
    let v = record_lockstep(&path, "rec");
    let recording = &v["telemetry"]["recording"];
    let messages = recording["messages"].as_u64().unwrap_or(0);
    // 12 topics x 3000 steps, 4 node exits, their 4 events, the plant's summary, at least the
    // final snapshot, and 89-91 scenes (30 a second).
    let base = 12 * 3000 + 4 + 4 + 1 + 89;
    assert!((base + 1..base + 12).contains(&messages), "{recording}");
    assert!(recording["error"].is_null(), "{recording}");
    let d = decode_mcap(&path);
    // 12 CDR topics, the supervisor's exits, events, histogram snapshots, the summary, the
    // run's outcome and the 3D scene.
    assert_eq!(d["summary_channels"], 18, "{d}");
    assert_scene_and_wall_clock(&d);
    // The plant's summary is the one `launch` printed.
    for key in ["final", "converged", "counters", "steps", "manoeuvres"] {
        assert_eq!(d["summary"][key], v[key], "{key}");
    }
    for topic in [
        "sensors/0",
        "sensors/1",
        "truth",
        "reference/0",
        "reference/1",
        "kinematic",
        "torque/0",
        "torque/1",
    ] {
        let t = &d["topics"][topic];
        assert_eq!(
            (t["count"].as_u64(), t["first"].as_u64(), t["last"].as_u64()),
            (Some(3000), Some(0), Some(2999)),
            "{topic}: {t}"
        );
    }
    for node in ["plant", "kinematic", "axle1", "axle2"] {
        let t = &d["topics"][format!("timing/{node}")];
        assert_eq!(
            (t["count"].as_u64(), t["first"].as_u64(), t["last"].as_u64()),
            (Some(3000), Some(1), Some(3000)),
            "{node}: {t}"
        );
    }
    assert_eq!(d["schemas"]["truth"], "cfmmr/msg/TruthSample");
    assert_eq!(d["schemas"]["events"], "cfmmr.Event");
    // The scout starts straight at the origin: the front axle is L/2 ahead of O.
    assert_eq!(d["truth_first"]["n_axles"], 2);
    assert_eq!(
        d["truth_first"]["axle0_pose"],
        serde_json::json!([0.175, 0.0, 0.0])
    );
    assert_eq!(d["torque0_last"]["step"], 2999);
    for (name, key) in [("config", "toml"), ("run", "cfmmr"), ("run", "host")] {
        assert!(
            d["metadata"][name]
                .as_array()
                .is_some_and(|k| k.iter().any(|x| x == key)),
            "{name}.{key}: {d}"
        );
    }
    // Every node's exit is an event, named, with how it ended.
    let mut exits: Vec<String> = d["events"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|e| e["kind"] == "node_exit")
        .map(|e| {
            assert!(
                e["detail"].as_str().is_some_and(|d| d.contains("exited 0")),
                "{e}"
            );
            e["node"].as_str().unwrap_or_default().to_owned()
        })
        .collect();
    exits.sort();
    assert_eq!(exits, ["axle1", "axle2", "kinematic", "plant"], "{d}");
    // The per-node histograms in the file, as the independent decoder reads them, are the
    // summary `launch` printed at the end.
    let snapshot = &d["final_snapshot"];
    let printed = &v["telemetry"];
    for key in ["nodes", "data_age", "actuation_skew"] {
        assert_eq!(snapshot[key], printed[key], "{key}");
    }
    assert!(
        snapshot["histograms"]
            .as_array()
            .is_some_and(|h| h.len() == 2 * 4 + 2 + 2),
        "{snapshot}"
    );
    // `cfmmr jitter FILE` rebuilds the same figures from the recorded timing messages.
    let (code, j) = cfmmr_json(&["jitter", &path.display().to_string(), "--json"]);
    assert_eq!(code, Some(0), "{j}");
    assert_eq!(j["nodes"], printed["nodes"], "{j}");
    assert_eq!(j["data_age"], printed["data_age"], "{j}");
    assert_eq!(j["snapshot_agrees"], true, "{j}");
    assert_eq!(j["damage"], Value::Null, "{j}");
    assert_eq!(j["mode"], "lockstep", "{j}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn check_passes_a_kept_contract_and_fails_a_broken_one() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("check");
    let path = dir.join("run.mcap");
    record_lockstep(&path, "check");
    let file = path.display().to_string();
    // Lockstep has no deadlines to miss; a generous data-age budget holds.
    let (code, v) = cfmmr_json(&["check", &file, "--max-data-age-us", "1e7", "--json"]);
    assert_eq!(code, Some(0), "{v}");
    assert_eq!(v["pass"], true, "{v}");
    let verdicts: Vec<_> = v["nodes"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|n| {
            (
                n["node"].as_str().unwrap_or("").to_owned(),
                n["verdict"].clone(),
            )
        })
        .collect();
    // Four nodes, the recording, the file's bookkeeping and the run's completeness.
    assert_eq!(verdicts.len(), 7, "{v}");
    assert!(verdicts.iter().all(|(_, verdict)| verdict == "pass"), "{v}");
    assert_eq!(verdicts[5].0, "file", "{v}");
    assert_eq!(verdicts[6].0, "run", "{v}");
    // A data age no real run can meet (1 ns at p50) breaks the axles' contract.
    let out = cfmmr([
        "check",
        &file,
        "--max-data-age-us",
        "0.001",
        "--percentile",
        "50",
    ]);
    assert_eq!(out.status.code(), Some(1), "{}", stdout(&out));
    let text = stdout(&out);
    assert!(
        text.contains("axle1        FAIL") && text.contains("data age p50"),
        "{text}"
    );
    assert!(text.contains("plant        PASS"), "{text}");
    // Bad options name the flag.
    for (flag, value) in [
        ("--percentile", "0"),
        ("--percentile", "101"),
        ("--max-data-age-us", "-1"),
    ] {
        let out = cfmmr(["check", &file, flag, value]);
        assert_eq!(out.status.code(), Some(2), "{flag} {value}");
        assert!(stderr(&out).contains(flag), "{}", stderr(&out));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn damaged_empty_and_foreign_files_give_clear_errors() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("damaged");
    let path = dir.join("run.mcap");
    record_lockstep(&path, "damaged");
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) => panic!("{e}"),
    };
    let write = |name: &str, b: &[u8]| {
        let p = dir.join(name);
        if let Err(e) = std::fs::write(&p, b) {
            panic!("{e}");
        }
        p.display().to_string()
    };
    // Cut short: read up to the cut, said so, never a panic; `check` fails it.
    let cut = write("cut.mcap", &bytes[..bytes.len() * 2 / 3]);
    let (code, j) = cfmmr_json(&["jitter", &cut, "--json"]);
    assert_eq!(code, Some(0), "{j}");
    assert!(
        j["damage"]
            .as_str()
            .is_some_and(|d| d.contains("cut short")),
        "{j}"
    );
    let recovered = j["nodes"][0]["execution"]["count"].as_u64().unwrap_or(0);
    assert!((1..3000).contains(&recovered), "{j}");
    assert_eq!(j["snapshot_agrees"], Value::Null, "{j}");
    let out = cfmmr(["check", &cut, "--max-data-age-us", "1e7"]);
    assert_eq!(out.status.code(), Some(1), "{}", stdout(&out));
    assert!(
        stdout(&out).contains("recording    FAIL"),
        "{}",
        stdout(&out)
    );
    // Bytes flipped in the middle: a chunk fails its CRC; the chunks before it are read. (One
    // every 997 bytes over 64 KiB: some land in chunk data, not only in message indexes, which
    // a linear read does not need.)
    let mut flipped = bytes.clone();
    let mid = flipped.len() / 2;
    for at in (mid..(mid + 65_536).min(flipped.len())).step_by(997) {
        flipped[at] ^= 0x5a;
    }
    let flipped = write("flipped.mcap", &flipped);
    let (code, j) = cfmmr_json(&["jitter", &flipped, "--json"]);
    assert_eq!(code, Some(0), "{j}");
    assert!(j["damage"].is_string(), "{j}");
    // Every other reader takes what the damaged files hold, and says so.
    let out_dir = dir.join("partial").display().to_string();
    for file in [&cut, &flipped] {
        let (code, r) = cfmmr_json(&["report", file, "--json", "--out", &out_dir]);
        assert_eq!(code, Some(0), "report {file}: {r}");
        assert!(r["damage"].is_string(), "{r}");
        // What was read replays exactly, but a damaged file is not verified: exit 1.
        let (code, v) = cfmmr_json(&["replay", "--verify", file, "--json"]);
        assert_eq!(code, Some(1), "verify {file}: {v}");
        assert_eq!(v["identical"], true, "{v}");
        assert_eq!(v["verified"], false, "{v}");
        let (code, v) = cfmmr_json(&["replay", file, "--rate", "0", "--json"]);
        assert_eq!(code, Some(0), "replay {file}: {v}");
    }
    // Not MCAP at all, or MCAP from another tool: exit 2, the file named.
    let mut noise = Vec::with_capacity(4096);
    let mut x = 0x2545_f491_4f6c_dd1du64;
    for _ in 0..512 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        noise.extend_from_slice(&x.to_le_bytes());
    }
    let foreign = dir.join("foreign.mcap");
    let made = std::process::Command::new(crate::python())
        .arg("-c")
        .arg(
            "import sys\nfrom mcap.writer import Writer\nw = Writer(open(sys.argv[1], 'wb'))\n\
             w.start()\ns = w.register_schema(name='other/Thing', encoding='jsonschema', data=b'{}')\n\
             c = w.register_channel(topic='/thing', message_encoding='json', schema_id=s)\n\
             w.add_message(channel_id=c, log_time=1, publish_time=1, data=b'{\"a\": 1}')\nw.finish()\n",
        )
        .arg(&foreign)
        .status();
    assert!(made.is_ok_and(|s| s.success()), "python mcap writer");
    for (file, why) in [
        (write("empty.mcap", b""), "empty"),
        (write("noise.mcap", &noise), "MCAP magic"),
        (
            dir.join("missing.mcap").display().to_string(),
            "cannot read",
        ),
        (foreign.display().to_string(), "not a cfmmr recording"),
    ] {
        let out_dir = dir.join("report").display().to_string();
        for cmd in [
            &["jitter"][..],
            &["check"],
            &["report", "--out", &out_dir],
            &["replay", "--verify"],
            &["replay", "--resimulate"],
            &["replay", "--rate", "0"],
        ] {
            let out = cfmmr(cmd.iter().copied().chain([file.as_str()]));
            assert_eq!(out.status.code(), Some(2), "{cmd:?} {file}");
            let err = stderr(&out);
            assert!(err.contains(&file) && err.contains(why), "{cmd:?}: {err}");
            assert!(!err.contains("panicked"), "{err}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_killed_telemetry_process_leaves_a_file_that_is_recovered_whole() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("killtelemetry");
    let path = dir.join("run.mcap");
    let run_id = unique("killtel");
    let child = spawn(&crate::launch::launch_args(
        &run_id, "lockstep", "600", &path,
    ));
    // Let it write a few chunks, then SIGKILL the telemetry process: no summary, no footer.
    let began = Instant::now();
    while std::fs::metadata(&path).map_or(0, |m| m.len()) < 4_000_000 {
        assert!(began.elapsed() < Duration::from_secs(60), "no recording");
        std::thread::sleep(Duration::from_millis(20));
    }
    let pids = pids_with(&["node telemetry", &run_id]);
    assert_eq!(pids.len(), 1, "{pids:?}");
    kill(pids[0], "KILL");
    let out = wait_with_timeout(child, Duration::from_secs(30));
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("telemetry") && stderr(&out).contains("SIGKILL"),
        "{}",
        stderr(&out)
    );
    // The supervisor recovered the file whole, with everything its flushed chunks held.
    assert!(json(&out)["recording_recovered"]["messages"].as_u64() > Some(10_000));
    let (code, j) = cfmmr_json(&["jitter", &path.display().to_string(), "--json"]);
    assert_eq!(code, Some(0), "{j}");
    assert_eq!(j["damage"], Value::Null, "{j}");
    assert_eq!(j["snapshot_agrees"], Value::Null, "{j}");
    let counts: Vec<u64> = j["nodes"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|n| n["execution"]["count"].as_u64().unwrap_or(0))
        .collect();
    assert_eq!(counts.len(), 4, "{j}");
    assert!(counts.iter().all(|c| *c > 1000), "{j}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn replay_verify_is_identical_for_lockstep_and_names_a_changed_byte() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("verify");
    let path = dir.join("run.mcap");
    record_lockstep(&path, "verify");
    let file = path.display().to_string();
    let (code, v) = cfmmr_json(&["replay", "--verify", &file, "--json"]);
    assert_eq!(code, Some(0), "{v}");
    assert_eq!(v["identical"], true, "{v}");
    assert_eq!(v["verified"], true, "{v}");
    // 3000 kinematic statuses, 2 x 3000 references and 2 x 3000 torques.
    assert_eq!(v["compared"], 15000, "{v}");
    assert_eq!(v["unverifiable"], 0, "{v}");
    // One bit of one recorded torque (axle 2, step 1500, left_nm), changed by the official
    // Python writer: the replay names that step, topic and field.
    let altered = dir.join("altered.mcap");
    let script = crate::root().join("tests/integration/py/alter_mcap.py");
    let out = std::process::Command::new(crate::python())
        .arg(&script)
        .arg(&path)
        .arg(&altered)
        .args(["torque/1", "1500", "32"])
        .output();
    assert!(
        out.as_ref()
            .is_ok_and(|o| o.status.success() && o.stdout.starts_with(b"1")),
        "{out:?}"
    );
    let (code, v) = cfmmr_json(&[
        "replay",
        "--verify",
        &altered.display().to_string(),
        "--json",
    ]);
    assert_eq!(code, Some(1), "{v}");
    let first = &v["first_difference"];
    assert_eq!(
        (&first["step"], &first["topic"], &first["field"]),
        (
            &Value::from(1500),
            &Value::from("torque/1"),
            &Value::from("left_nm")
        ),
        "{v}"
    );
    assert_eq!(v["fields"].as_array().map(Vec::len), Some(1), "{v}");
    // With ideal timing the lockstep run is the run itself.
    let (code, r) = cfmmr_json(&["replay", "--resimulate", &file, "--json"]);
    assert_eq!(code, Some(0), "{r}");
    assert_eq!(r["final_position_difference_m"], 0.0, "{r}");
    assert_eq!(r["max_path_difference_m"], 0.0, "{r}");
    assert_eq!(r["max_tracking_error_difference_m"], 0.0, "{r}");
    assert_eq!(r["outcome_changed"], false, "{r}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn report_json_is_the_launch_summary_and_the_plots_are_written() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("report");
    let path = dir.join("run.mcap");
    let launched = record_lockstep(&path, "report");
    let out = dir.join("plots");
    let (code, r) = cfmmr_json(&[
        "report",
        &path.display().to_string(),
        "--json",
        "--out",
        &out.display().to_string(),
    ]);
    assert_eq!(code, Some(0), "{r}");
    // Every field of the summary `launch --json` printed, and the run's identity.
    let summary_keys = [
        "final",
        "converged",
        "time_to_5cm_s",
        "time_to_converge_s",
        "max_speed_mps",
        "max_abs_curvature_per_m",
        "max_axle_speed_mps",
        "min_axle_speed_mps",
        "max_axle_abs_curvature_per_m",
        "bound_violations",
        "axle_bound_violations",
        "manoeuvres",
        "manoeuvre_log",
        "steps",
        "case",
        "n_axles",
        "duration_s",
        "counters",
        "watchdog",
        "mode",
        "run_id",
    ];
    for key in summary_keys {
        // A 3 s run does not converge: its times to converge are null in both.
        assert!(
            key.starts_with("time_to_") || !launched[key].is_null(),
            "launch --json lacks {key}"
        );
        assert_eq!(r[key], launched[key], "{key}");
    }
    assert_eq!(
        r["telemetry"]["nodes"], launched["telemetry"]["nodes"],
        "{r}"
    );
    // Paths, rear-axle angular velocity, speed, curvature, execution time, data age; no wake-up
    // latency in lockstep. Each as PNG and SVG.
    let plots: Vec<String> = r["plots"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|p| p.as_str().map(str::to_owned))
        .collect();
    assert_eq!(plots.len(), 12, "{plots:?}");
    for p in &plots {
        let bytes = std::fs::read(p).unwrap_or_default();
        if p.ends_with(".png") {
            assert_eq!(bytes.get(1..4), Some(&b"PNG"[..]), "{p}");
        } else {
            let text = String::from_utf8_lossy(&bytes);
            assert!(text.contains("<svg") && text.contains("</svg>"), "{p}");
        }
    }
    let path_svg = std::fs::read_to_string(out.join("path.svg")).unwrap_or_default();
    for label in [
        "x (m)",
        "y (m)",
        "centre point O",
        "target",
        "axle 2 right wheel",
    ] {
        assert!(path_svg.contains(label), "path.svg lacks {label}");
    }
    // Human output names Table 1's columns.
    let text = stdout(&cfmmr([
        "report",
        &path.display().to_string(),
        "--out",
        &out.display().to_string(),
    ]));
    assert!(
        text.contains("Table 1") && text.contains("|XA,YA|"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_live_axle_node_runs_from_a_replay() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("replaylive");
    let path = dir.join("run.mcap");
    // A real-time recording, so that its samples are spaced as a live run's.
    let out = run_with_timeout(
        &args(&[
            "launch",
            &scout_arg(),
            "--json",
            "--duration-s",
            "3",
            "--run-id",
            &unique("rtrec"),
            "--record",
            &path.display().to_string(),
        ]),
        Duration::from_secs(60),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let file = path.display().to_string();
    // As fast as possible, every wire topic: the counts are the file's.
    let (code, r) = cfmmr_json(&["replay", &file, "--rate", "0", "--json"]);
    assert_eq!(code, Some(0), "{r}");
    assert_eq!(r["topics"]["sensors/0"], 3000, "{r}");
    assert_eq!(r["passes"], 1, "{r}");
    // A live axle-1 controller against the replay's run id, fed only the replayed sensors and
    // references: it computes torques from them.
    let replay_id = unique("replayed");
    let (_ports, mut torques) =
        crate::listen::<cfmmr_runtime::wire::TorqueCommand>(&replay_id, "torque/0");
    let epoch = cfmmr_runtime::rt::now_ns() + 300_000_000;
    let node = spawn(&args(&[
        "node",
        "axle",
        "--index",
        "0",
        "--config",
        &scout_arg(),
        "--run-id",
        &replay_id,
        "--mode",
        "realtime",
        "--epoch-ns",
        &epoch.to_string(),
        "--steps",
        "1000000",
    ]));
    std::thread::sleep(Duration::from_millis(300));
    let replay = spawn(&args(&[
        "replay",
        &file,
        "--run-id",
        &replay_id,
        "--topics",
        "sensors/*",
        "--topics",
        "reference/*",
        "--json",
    ]));
    let began = Instant::now();
    let (mut received, mut steps) = (0u64, std::collections::BTreeSet::new());
    let mut replay = Some(replay);
    while let Some(mut child) = replay.take() {
        torques.drain(|t| {
            received += 1;
            steps.insert(t.step);
        });
        match child.try_wait() {
            Ok(Some(_)) => {
                let out = child.wait_with_output();
                assert!(out.as_ref().is_ok_and(|o| o.status.success()), "{out:?}");
            }
            _ if began.elapsed() > Duration::from_secs(30) => {
                let _ = child.kill();
                panic!("the replay did not end");
            }
            _ => {
                replay = Some(child);
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
    torques.drain(|t| {
        received += 1;
        steps.insert(t.step);
    });
    kill(node.id(), "TERM");
    let out = wait_with_timeout(node, Duration::from_secs(10));
    assert!(out.status.success(), "{}", stderr(&out));
    // The node ran from the replayed samples: torques for most of the recorded steps.
    assert!(received > 1000, "{received} torques");
    assert!(steps.len() > 1000, "{} distinct steps", steps.len());
    let _ = std::fs::remove_dir_all(&dir);
}

/// `check` judges completeness: a lockstep run whose `launch` was SIGKILLed mid-run FAILs on
/// `run` (no run summary, or fewer steps than planned), named; `--allow-incomplete` reports it.
#[test]
fn check_fails_a_run_that_did_not_complete() {
    let _machine = crate::shared_machine();
    let dir = crate::scratch("check-incomplete");
    let path = dir.join("killed.mcap");
    let run_id = crate::launch::unique("chkkill");
    let child = crate::drills::spawn_group(&crate::launch::launch_args(
        &run_id, "lockstep", "600", &path,
    ));
    let pgid = child.id();
    crate::launch::wait_for_nodes(&run_id, 5, std::time::Duration::from_secs(20));
    std::thread::sleep(std::time::Duration::from_millis(1500));
    crate::drills::signal_now(pgid, libc::SIGKILL);
    let _ = crate::launch::wait_with_timeout(child, std::time::Duration::from_secs(30));
    crate::drills::assert_nothing_left("check of a killed run", pgid, &run_id);
    let file = path.display().to_string();
    let (code, v) = cfmmr_json(&["check", &file, "--max-data-age-us", "1e7", "--json"]);
    assert_eq!(code, Some(1), "{v}");
    let run = v["nodes"]
        .as_array()
        .and_then(|n| n.iter().find(|n| n["node"] == "run"))
        .cloned()
        .unwrap_or_default();
    assert_eq!(run["verdict"], "fail", "{v}");
    // The plant, stopped by its parent's death, may still write its summary: then its steps
    // say it.
    let why = run["reasons"].to_string();
    assert!(
        why.contains("run summary") || why.contains("planned steps"),
        "{v}"
    );
    let (_, partial) = cfmmr_json(&[
        "check",
        &file,
        "--max-data-age-us",
        "1e7",
        "--allow-incomplete",
        "--json",
    ]);
    let run = partial["nodes"]
        .as_array()
        .and_then(|n| n.iter().find(|n| n["node"] == "run"))
        .cloned()
        .unwrap_or_default();
    assert_eq!(run["verdict"], "info", "{partial}");
    let _ = std::fs::remove_dir_all(&dir);
}
