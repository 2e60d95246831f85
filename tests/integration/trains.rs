//! The n-axle train configs (`configs/train3.toml`, `train4.toml`, `train8.toml`): each
//! converges in `simulate`, in a lockstep launch (one process per axle) that equals `simulate`
//! bit for bit, and in a real-time launch at 1 kHz.

use crate::launch::{args, json, run_with_timeout, unique};
use crate::{cfmmr, root, stderr};
use serde_json::Value;
use std::time::Duration;

const TRAINS: [(usize, &str); 3] = [
    (3, "configs/train3.toml"),
    (4, "configs/train4.toml"),
    (8, "configs/train8.toml"),
];

fn config(path: &str) -> String {
    root().join(path).display().to_string()
}

fn launch(path: &str, mode: &str) -> (Value, std::process::Output) {
    let run_id = unique(&format!("tr{mode}"));
    let out = run_with_timeout(
        &args(&[
            "launch",
            &config(path),
            "--mode",
            mode,
            "--json",
            "--run-id",
            &run_id,
        ]),
        Duration::from_secs(180),
    );
    assert!(out.status.success(), "{path} {mode}: {}", stderr(&out));
    (json(&out), out)
}

#[test]
fn trains_converge_in_lockstep_equal_to_simulate() {
    let _machine = crate::shared_machine();
    for (n, path) in TRAINS {
        let sim_out = cfmmr(args(&["simulate", &config(path), "--json"]));
        let sim = json(&sim_out);
        assert_eq!(sim["n_axles"], n, "{path}");
        assert_eq!(sim["converged"], true, "{path}: {sim}");
        let (launched, out) = launch(path, "lockstep");
        assert_eq!(launched["outcome"], "completed", "{launched}");
        crate::launch::assert_same_final(&out, &sim_out, path);
        assert_eq!(launched["time_to_5cm_s"], sim["time_to_5cm_s"], "{path}");
        let nodes = launched["nodes"].as_array().map_or(0, Vec::len);
        assert_eq!(nodes, 3 + n, "one process per axle: {path}");
        eprintln!(
            "train of {n}: lockstep converged to 5 cm at t = {} s, as simulate",
            sim["time_to_5cm_s"]
        );
    }
}

#[test]
fn trains_converge_in_real_time() {
    // Eleven processes at 1 kHz on two cores: the machine to itself.
    let _machine = crate::whole_machine();
    for (n, path) in TRAINS {
        let (v, _) = launch(path, "realtime");
        assert_eq!(v["outcome"], "completed", "{path}: {v}");
        let misses: Vec<u64> = v["telemetry"]["nodes"]
            .as_array()
            .map(|nodes| {
                nodes
                    .iter()
                    .filter_map(|n| n["deadline_misses"].as_u64())
                    .collect()
            })
            .unwrap_or_default();
        eprintln!(
            "train of {n}, real time: converged {} at t = {} s; safe stops {}; deadline misses \
             per node {misses:?}",
            v["converged"], v["time_to_5cm_s"], v["watchdog"]["safe_stops"]
        );
        assert_eq!(v["converged"], true, "{path}: {v}");
    }
}
