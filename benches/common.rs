//! What more than one benchmark measures the same way: each bench is a crate of its own and
//! includes this file (`mod common;`).

#![allow(dead_code)]

use cfmmr_runtime::{Config, simulate};
use serde_json::Value;
use std::process::Command;
use std::time::Instant;

/// The scout config.
pub fn scout() -> String {
    format!("{}/configs/scout.toml", env!("CARGO_MANIFEST_DIR"))
}

/// `cfmmr launch` of the scout with `n` axles in `mode` for `duration_s`, with `--set` of
/// `extra`: its `--json` object.
pub fn launch(n: usize, mode: &str, duration_s: f64, extra: &[String]) -> Option<Value> {
    launch_with(env!("CARGO_BIN_EXE_cfmmr"), n, mode, duration_s, extra)
}

/// [`launch`] of the binary `bin` (a baseline build).
pub fn launch_with(
    bin: &str,
    n: usize,
    mode: &str,
    duration_s: f64,
    extra: &[String],
) -> Option<Value> {
    let mut cmd = Command::new(bin);
    cmd.args(["launch", &scout(), "--mode", mode, "--json", "--duration-s"])
        .arg(duration_s.to_string())
        .args(["--set", &format!("robot.n_axles={n}")]);
    for s in extra {
        cmd.args(["--set", s]);
    }
    let out = cmd.output().ok()?;
    serde_json::from_slice(&out.stdout).ok()
}

/// The node `name` of a launch's report.
pub fn node<'a>(v: &'a Value, name: &str) -> Option<&'a Value> {
    v["nodes"].as_array()?.iter().find(|n| n["node"] == name)
}

/// Lockstep cost per plant step (us) across processes: the plant node's mean cycle, which spans
/// the whole chain (it waits for every other node each step; start-up is not in it).
pub fn lockstep_step_us(n: usize, duration_s: f64) -> Option<f64> {
    lockstep_step_us_of(env!("CARGO_BIN_EXE_cfmmr"), n, duration_s)
}

/// [`lockstep_step_us`] of the binary `bin`, with the `--set`s of `CFMMR_BENCH_SET` (separated
/// by white space, e.g. `realtime.cpus=[0,1]`).
pub fn lockstep_step_us_of(bin: &str, n: usize, duration_s: f64) -> Option<f64> {
    let v = launch_with(bin, n, "lockstep", duration_s, &bench_sets())?;
    node(&v, "plant")?["report"]["stats"]["mean_exec_ns"]
        .as_f64()
        .map(|ns| ns / 1e3)
}

/// The `--set`s of `CFMMR_BENCH_SET`.
pub fn bench_sets() -> Vec<String> {
    sets_of("CFMMR_BENCH_SET")
}

/// The `--set`s in the environment variable `key` (separated by white space).
pub fn sets_of(key: &str) -> Vec<String> {
    std::env::var(key)
        .unwrap_or_default()
        .split_whitespace()
        .map(str::to_owned)
        .collect()
}

/// In-process cost per plant step (us): `simulate`'s wall time over its steps.
pub fn simulate_step_us(n: usize, duration_s: f64) -> Option<f64> {
    let sets = [
        format!("robot.n_axles={n}"),
        format!("scenario.duration_s={duration_s:?}"),
    ];
    let config = Config::load(std::path::Path::new(&scout()), &sets).ok()?;
    let began = Instant::now();
    let r = simulate(&config).ok()?;
    Some(began.elapsed().as_secs_f64() * 1e6 / r.summary.steps.max(1) as f64)
}

/// min / median / max with `digits` decimals, or "failed" when nothing was measured.
pub fn spread(v: &[f64], digits: usize) -> String {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    match (s.first(), s.get(s.len() / 2), s.last()) {
        (Some(lo), Some(mid), Some(hi)) => {
            format!("{lo:.digits$} / {mid:.digits$} / {hi:.digits$}")
        }
        _ => "failed".into(),
    }
}
