//! The cost of recording: real-time runs at 1 kHz with and without `--record`, for 2 and 8
//! axles, interleaved (off, on, on, off, ...) so that a drift of the host hits both sides alike.
//! For every node it prints the median over the repetitions of its p99 execution time and of
//! its p99 wake-up latency, the ratio with / without, its deadline misses, and for the recorded
//! runs every sample dropped or not recorded (the budget: p99 execution within 5 %, zero drops).
//!
//! `cargo bench --bench recording` (about 5 minutes). Environment: `CFMMR_BENCH_QUICK=1` for a
//! short run; `CFMMR_BENCH_REPS` (default 3) and `CFMMR_BENCH_DURATION_S` (default 10; a train
//! runs at least the 20 s it needs to reach its target, which the config's validation demands);
//! `CFMMR_BENCH_PRIORITY` (default 80: SCHED_FIFO with mlockall; 0 keeps SCHED_OTHER).
//! `CFMMR_BENCH_SIDE=live` measures the live view instead: `--live` against nothing, and the
//! live process's CPU; with `CFMMR_BENCH_LIVE_CLIENT=1` a Foxglove client is connected and
//! subscribed to every channel for the whole run, and the traffic it received is printed.
//! `CFMMR_BENCH_VS=/path/to/cfmmr` runs that binary too (a build from before a change), its
//! runs interleaved with this one's in the same rounds, each with its own tables;
//! `CFMMR_BENCH_VS_SET='KEY=VALUE ...'` runs a baseline with these `--set`s (this build when
//! `CFMMR_BENCH_VS` is unset: a setting against its default, e.g. `live.max_rate_hz=100`);
//! `CFMMR_BENCH_SET` adds `--set`s to every run; `CFMMR_BENCH_AXLES` (default `2,8`) chooses
//! the trains.

mod common;
#[path = "../tests/integration/fox.rs"]
mod fox;

use serde_json::Value;
use std::collections::BTreeMap;
use std::process::Command;

fn env_or<T: std::str::FromStr>(key: &str, default: T) -> T {
    std::env::var(key)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// One run's per-node (p99 exec, p99 wake, misses) and its drops, or why it failed.
struct Run {
    nodes: BTreeMap<String, (f64, f64, u64)>,
    drops: u64,
    bytes: u64,
    /// CPU time of the telemetry process (s).
    telemetry_cpu_s: f64,
    /// CPU time of the live process (s; NaN without one).
    live_cpu_s: f64,
    /// What a connected live client received: message frames and bytes.
    client: Option<(u64, u64)>,
}

fn run(
    (exe, sets): (&str, &[String]),
    n: usize,
    duration_s: f64,
    priority: u8,
    record: Option<&std::path::Path>,
    live: bool,
) -> Result<Run, String> {
    let config = format!("{}/configs/scout.toml", env!("CARGO_MANIFEST_DIR"));
    let mut cmd = Command::new(exe);
    cmd.args([
        "launch",
        &config,
        "--json",
        "--duration-s",
        &duration_s.to_string(),
    ])
    .args(["--set", &format!("robot.n_axles={n}")])
    .args(["--set", &format!("realtime.priority={priority}")])
    .args(["--set", &format!("realtime.mlockall={}", priority > 0)]);
    for set in sets {
        cmd.args(["--set", set]);
    }
    if let Some(path) = record {
        cmd.arg("--record").arg(path);
    }
    let with_client = live && std::env::var_os("CFMMR_BENCH_LIVE_CLIENT").is_some();
    let port = if with_client {
        std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map_err(|e| e.to_string())?
            .port()
    } else {
        0
    };
    if live {
        cmd.args(["--live", &format!("127.0.0.1:{port}")]);
    }
    let child = cmd
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .map_err(|e| e.to_string())?;
    let client = with_client.then(|| {
        std::thread::spawn(move || {
            let mut socket = fox::connect(port, std::time::Duration::from_secs(20)).ok()?;
            let taken = fox::take_everything(&mut socket);
            Some((taken.messages, taken.bytes))
        })
    });
    let out = child.wait_with_output().map_err(|e| e.to_string())?;
    let client = client.and_then(|c| c.join().ok().flatten());
    let v: Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| format!("{e}: {}", String::from_utf8_lossy(&out.stderr)))?;
    let t = &v["telemetry"];
    let mut nodes = BTreeMap::new();
    for node in t["nodes"].as_array().into_iter().flatten() {
        let name = node["node"].as_str().unwrap_or("?").to_owned();
        nodes.insert(
            name,
            (
                node["execution"]["p99_us"].as_f64().unwrap_or(0.0),
                node["wake_latency"]["p99_us"].as_f64().unwrap_or(0.0),
                node["deadline_misses"].as_u64().unwrap_or(0),
            ),
        );
    }
    let drops = t["topics"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|x| x["dropped"].as_u64().unwrap_or(0) + x["record_dropped"].as_u64().unwrap_or(0))
        .sum::<u64>()
        + t["events_dropped"].as_u64().unwrap_or(0);
    let bytes = t["recording"]["bytes"].as_u64().unwrap_or(0);
    let cpu_of = |name: &str| {
        v["nodes"]
            .as_array()
            .into_iter()
            .flatten()
            .find(|n| n["node"] == name)
            .and_then(|n| n["report"]["stats"]["cpu_s"].as_f64())
            .unwrap_or(f64::NAN)
    };
    Ok(Run {
        nodes,
        drops,
        bytes,
        telemetry_cpu_s: cpu_of("telemetry"),
        live_cpu_s: cpu_of("live"),
        client,
    })
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

fn main() {
    let quick = std::env::var_os("CFMMR_BENCH_QUICK").is_some();
    let reps: usize = env_or("CFMMR_BENCH_REPS", if quick { 1 } else { 3 });
    let duration_s: f64 = env_or("CFMMR_BENCH_DURATION_S", if quick { 3.0 } else { 10.0 });
    let priority: u8 = env_or("CFMMR_BENCH_PRIORITY", 80);
    let live = std::env::var("CFMMR_BENCH_SIDE").is_ok_and(|s| s == "live");
    let what = if live { "the live view" } else { "recording" };
    let dir = std::env::temp_dir().join(format!("cfmmr-bench-recording-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    println!(
        "cost of {what}: real time at 1 kHz, {reps} x {duration_s} s per side, interleaved, \
         SCHED_{} priority {priority}",
        if priority > 0 { "FIFO" } else { "OTHER" }
    );
    let this = env!("CARGO_BIN_EXE_cfmmr").to_owned();
    let (every_run, vs_sets) = (common::bench_sets(), common::sets_of("CFMMR_BENCH_VS_SET"));
    // (label, binary, its `--set`s)
    let mut exes = vec![("this build".to_owned(), this.clone(), every_run.clone())];
    let other = std::env::var("CFMMR_BENCH_VS").ok();
    if other.is_some() || !vs_sets.is_empty() {
        let exe = other.unwrap_or(this);
        let sets: Vec<String> = every_run.iter().chain(&vs_sets).cloned().collect();
        let with = if vs_sets.is_empty() {
            String::new()
        } else {
            format!(" with --set {}", vs_sets.join(" --set "))
        };
        exes.push((format!("baseline {exe}{with}"), exe, sets));
    }
    let trains: Vec<usize> = std::env::var("CFMMR_BENCH_AXLES")
        .unwrap_or_else(|_| "2,8".into())
        .split(',')
        .filter_map(|n| n.trim().parse().ok())
        .collect();
    let side = Side {
        duration_s,
        live,
        what,
    };
    for n in trains {
        // A train's staging manoeuvre needs 18 s before it can reach its target.
        let duration_s = if n > 2 {
            duration_s.max(20.0)
        } else {
            duration_s
        };
        let side = Side { duration_s, ..side };
        // Per binary, its runs without and with; every round runs each binary, in turn first.
        let mut runs: Vec<(Vec<Run>, Vec<Run>)> =
            exes.iter().map(|_| (Vec::new(), Vec::new())).collect();
        for rep in 0..reps {
            for k in 0..exes.len() {
                let e = (k + rep) % exes.len();
                // Alternate which side goes first.
                for recorded in [rep % 2 == 1, rep % 2 == 0] {
                    let path = dir.join(format!("n{n}-{rep}-{e}.mcap"));
                    let record = (recorded && !live).then_some(path.as_path());
                    match run(
                        (&exes[e].1, &exes[e].2),
                        n,
                        duration_s,
                        priority,
                        record,
                        recorded && live,
                    ) {
                        Ok(r) if recorded => runs[e].1.push(r),
                        Ok(r) => runs[e].0.push(r),
                        Err(e) => println!("  {n} axles, run failed: {e}"),
                    }
                    let _ = std::fs::remove_file(&path);
                }
            }
        }
        for ((label, _, _), (off, on)) in exes.iter().zip(&runs) {
            print_side(&side, &format!("{n} axles, {label}"), off, on);
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// What every table of a run says.
struct Side {
    duration_s: f64,
    live: bool,
    what: &'static str,
}

/// The tables of one train and one binary: each node's p99 without and with, the drops, the
/// file's size and telemetry's CPU.
fn print_side(side: &Side, title: &str, off: &[Run], on: &[Run]) {
    let Side {
        duration_s,
        live,
        what,
    } = *side;
    println!();
    println!("{title}: median over runs of p99 (us)");
    println!(
        "  {:<12} {:>10} {:>10} {:>7}   {:>10} {:>10} {:>7}   {:>8} {:>8}",
        "node",
        "exec off",
        "exec on",
        "ratio",
        "wake off",
        "wake on",
        "ratio",
        "miss off",
        "miss on"
    );
    let names: Vec<String> = off
        .first()
        .map(|r| r.nodes.keys().cloned().collect())
        .unwrap_or_default();
    for name in names {
        let pick = |runs: &[Run], f: fn(&(f64, f64, u64)) -> f64| {
            median(
                runs.iter()
                    .filter_map(|r| r.nodes.get(&name).map(f))
                    .collect(),
            )
        };
        let (e0, e1) = (pick(off, |x| x.0), pick(on, |x| x.0));
        let (w0, w1) = (pick(off, |x| x.1), pick(on, |x| x.1));
        let (m0, m1) = (pick(off, |x| x.2 as f64), pick(on, |x| x.2 as f64));
        println!(
            "  {name:<12} {e0:>10.1} {e1:>10.1} {:>7.3}   {w0:>10.1} {w1:>10.1} {:>7.3}   {m0:>8.0} {m1:>8.0}",
            e1 / e0,
            w1 / w0
        );
    }
    let drops: Vec<u64> = on.iter().map(|r| r.drops).collect();
    let mb_per_min: Vec<f64> = on
        .iter()
        .map(|r| r.bytes as f64 / 1e6 * 60.0 / duration_s)
        .collect();
    if !live {
        println!(
            "  recorded runs: samples dropped or not recorded {drops:?}; file size {:.1} MB per minute",
            median(mb_per_min)
        );
    }
    let cpu = |runs: &[Run]| {
        100.0 * median(runs.iter().map(|r| r.telemetry_cpu_s).collect()) / duration_s
    };
    println!(
        "  telemetry process CPU: {:.1} % of one core without {what}, {:.1} % with",
        cpu(off),
        cpu(on)
    );
    if live {
        let live_cpu = 100.0 * median(on.iter().map(|r| r.live_cpu_s).collect()) / duration_s;
        let clients: Vec<(u64, u64)> = on.iter().filter_map(|r| r.client).collect();
        match clients.first() {
            None => {
                println!("  live process CPU: {live_cpu:.1} % of one core (no client connected)")
            }
            Some(_) => {
                let rate = |f: fn(&(u64, u64)) -> u64| {
                    median(clients.iter().map(|c| f(c) as f64 / duration_s).collect())
                };
                println!(
                    "  live process CPU: {live_cpu:.1} % of one core, a client subscribed to \
                     every channel: {:.0} messages/s, {:.2} MB/s received",
                    rate(|c| c.0),
                    rate(|c| c.1) / 1e6
                );
            }
        }
    }
}
