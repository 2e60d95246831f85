//! What `cfmmr bridge` costs: the latency it adds and the rate it carries, between two hosts on
//! this machine (each with its own iceoryx2), over loopback and between two network namespaces
//! joined by a veth pair, against iceoryx2 alone on one host.
//!
//! `cargo bench --bench bridge` (as root: it makes the namespaces). A publisher on host A sends
//! `sensors/0` samples (100 B on the wire) stamped with CLOCK_MONOTONIC at the send; a receiver
//! process on host B (the same clock: one machine) takes each sample's age when it polls it (every
//! 20 us). Latency runs at 1 kHz for `CFMMR_BENCH_DURATION_S` (default 5) s; the throughput runs
//! offer 1k to 100k samples/s for 2 s each and count what arrived. The same receiver on host A
//! gives the iceoryx2-only baseline. `CFMMR_BENCH_POLL_US` sets the bridges' `--poll-us` (100).

#[path = "../tests/integration/hosts.rs"]
mod hosts;

use cfmmr_runtime::ipc::Ports;
use cfmmr_runtime::rt;
use cfmmr_runtime::wire::SensorSample;
use hdrhistogram::Histogram;
use hosts::{Host, Hosts, cpu_s, zenoh_config};
use serde_json::Value;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

const EXE: &str = env!("CARGO_BIN_EXE_cfmmr");
const TOPIC: &str = "sensors/0";

fn env_f64(name: &str, default: f64) -> f64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// The receiver role (run on a host by the benchmark itself): counts samples and their age for
/// `CFMMR_BENCH_RECEIVE_S` seconds, then prints one JSON line.
fn receiver() {
    let run_id = std::env::var("CFMMR_BENCH_RUN").unwrap_or_default();
    let seconds = env_f64("CFMMR_BENCH_RECEIVE_S", 5.0);
    let Ok(ports) = Ports::new(&run_id, &format!("{run_id}-receiver")) else {
        eprintln!("receiver: no ports");
        return;
    };
    let Ok(mut sub) = ports.queue_subscriber::<SensorSample>(TOPIC) else {
        eprintln!("receiver: no subscriber");
        return;
    };
    let mut h = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).ok();
    let (mut count, mut first_seq, mut last_seq) = (0u64, u64::MAX, 0u64);
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    // The first sample sent is `step` 1: a history sample of an earlier phase is 0 or older.
    let phase = std::env::var("CFMMR_BENCH_PHASE")
        .ok()
        .and_then(|p| p.parse::<u64>().ok())
        .unwrap_or(0);
    while Instant::now() < end {
        sub.drain(|s| {
            if s.axle != phase {
                return;
            }
            let now = rt::now_ns();
            count += 1;
            first_seq = first_seq.min(s.step);
            last_seq = last_seq.max(s.step);
            if let Some(h) = h.as_mut() {
                let _ = h.record(now.saturating_sub(s.stamp_ns).max(1));
            }
        });
        std::thread::sleep(Duration::from_micros(20));
    }
    let p = |q: f64| {
        h.as_ref()
            .map_or(0.0, |h| h.value_at_quantile(q) as f64 / 1e3)
    };
    println!(
        "{}",
        serde_json::json!({
            "count": count, "first": first_seq, "last": last_seq,
            "p50_us": p(0.5), "p90_us": p(0.9), "p99_us": p(0.99), "p99_9_us": p(0.999),
            "max_us": h.as_ref().map_or(0.0, |h| h.max() as f64 / 1e3),
        })
    );
}

fn spawn(host: &Host, program: &str, args: &[&str], envs: &[(&str, String)]) -> Option<Child> {
    let mut cmd = host.command(program);
    cmd.args(args)
        .envs(envs.iter().map(|(k, v)| (*k, v.as_str())))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null());
    cmd.spawn().ok()
}

fn json_of(child: Child) -> Option<Value> {
    let out = child.wait_with_output().ok()?;
    serde_json::from_slice(&out.stdout).ok()
}

/// Publishes `rate` samples/s of phase `phase` for `seconds` and returns what the receiver on
/// `host` saw.
fn measure(
    ports: &Ports,
    host: &Host,
    run_id: &str,
    phase: u64,
    rate: f64,
    seconds: f64,
) -> Option<(u64, Value)> {
    let me = std::env::current_exe().ok()?;
    let me = me.to_str()?;
    let envs = [
        ("CFMMR_BENCH_ROLE", "receiver".to_owned()),
        ("CFMMR_BENCH_RUN", run_id.to_owned()),
        ("CFMMR_BENCH_RECEIVE_S", (seconds + 2.0).to_string()),
        ("CFMMR_BENCH_PHASE", phase.to_string()),
    ];
    let receiver = spawn(host, me, &[], &envs)?;
    let mut publisher = ports.publisher::<SensorSample>(TOPIC).ok()?;
    // The receiver's subscriber, and both bridges' discovery (200 ms), come first.
    std::thread::sleep(Duration::from_millis(800));
    let period_ns = (1e9 / rate) as u64;
    // Up to 100 samples per wake-up, so high rates are not bound by the sleep's resolution.
    let batch = ((rate / 10_000.0).ceil() as u64).clamp(1, 100);
    let n = (rate * seconds) as u64;
    let start = rt::now_ns();
    let mut sent = 0;
    while sent < n {
        rt::sleep_until_ns(start + sent * period_ns);
        for _ in 0..batch.min(n - sent) {
            sent += 1;
            publisher.send(&SensorSample {
                step: sent,
                axle: phase,
                stamp_ns: rt::now_ns(),
                ..SensorSample::default()
            });
        }
    }
    Some((sent, json_of(receiver)?))
}

struct Setup {
    name: &'static str,
    hosts: Hosts,
    /// Bridges, when the receiver is across them.
    bridges: Vec<Child>,
    /// The receiver's host: A (iceoryx2 only) or B.
    across: bool,
}

fn setup(name: &'static str, netns: bool, bridged: bool, run_id: &str) -> Option<Setup> {
    let hosts = if netns {
        Hosts::netns().ok()?
    } else {
        Hosts::loopback().ok()?
    };
    let mut bridges = Vec::new();
    if bridged {
        let dir = std::env::temp_dir().join(format!("cfmmr-bench-bridge-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok()?;
        let port = 17_000 + (std::process::id() % 1000) as u16;
        let listen = zenoh_config(&dir, "a.json5", true, &hosts.a.addr, port);
        let connect = zenoh_config(&dir, "b.json5", false, &hosts.a.addr, port);
        let poll = std::env::var("CFMMR_BENCH_POLL_US").unwrap_or_else(|_| "100".into());
        for (host, config) in [(&hosts.a, &listen), (&hosts.b, &connect)] {
            let config = config.to_str()?;
            bridges.push(spawn(
                host,
                EXE,
                &[
                    "bridge",
                    "--prefix",
                    run_id,
                    "--zenoh-config",
                    config,
                    "--json",
                    "--poll-us",
                    &poll,
                ],
                &[],
            )?);
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    Some(Setup {
        name,
        hosts,
        bridges,
        across: bridged,
    })
}

fn stop(bridges: Vec<Child>) -> Vec<Value> {
    bridges
        .into_iter()
        .filter_map(|b| {
            rt::send_signal(b.id(), libc::SIGTERM);
            json_of(b)
        })
        .collect()
}

fn main() {
    if std::env::var("CFMMR_BENCH_ROLE").as_deref() == Ok("receiver") {
        receiver();
        return;
    }
    let seconds = env_f64("CFMMR_BENCH_DURATION_S", 5.0);
    let rates = [1_000.0, 10_000.0, 50_000.0, 100_000.0];
    println!(
        "bridge: one-way age of a 100 B sample from send to the receiver's poll (20 us), at 1 kHz for {seconds} s; then offered rates for 2 s each"
    );
    println!(
        "{:<30} {:>9} {:>9} {:>9} {:>9} {:>9} {:>10}  delivered at 1k/10k/50k/100k per s",
        "path", "p50 us", "p90 us", "p99 us", "p99.9 us", "max us", "bridge cpu"
    );
    let mut baseline_p50 = None;
    for (name, netns, bridged) in [
        ("iceoryx2 only (one host)", false, false),
        ("bridge, loopback", false, true),
        ("bridge, two network namespaces", true, true),
    ] {
        let run_id = format!("bbench{}-{}", std::process::id(), name.len());
        let Some(s) = setup(name, netns, bridged, &run_id) else {
            println!("{name:<30} could not be set up (root, iproute2 and util-linux needed)");
            continue;
        };
        let Ok(ports) = Ports::new(&run_id, &format!("{run_id}-publisher")) else {
            continue;
        };
        let host = if s.across { &s.hosts.b } else { &s.hosts.a };
        let cpu0: f64 = s.bridges.iter().map(|b| cpu_s(b.id())).sum();
        let began = Instant::now();
        let latency = measure(&ports, host, &run_id, 1, 1_000.0, seconds);
        let cpu = (s.bridges.iter().map(|b| cpu_s(b.id())).sum::<f64>() - cpu0)
            / began.elapsed().as_secs_f64();
        let mut delivered = Vec::new();
        for (i, rate) in rates.iter().enumerate() {
            let got = measure(&ports, host, &run_id, 2 + i as u64, *rate, 2.0);
            delivered.push(match got {
                Some((sent, v)) => {
                    format!(
                        "{:.1}%",
                        100.0 * v["count"].as_f64().unwrap_or(0.0) / sent as f64
                    )
                }
                None => "-".into(),
            });
        }
        let reports = stop(s.bridges);
        match latency {
            Some((_, v)) => {
                let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
                let ratio = match baseline_p50 {
                    None => {
                        baseline_p50 = Some(f("p50_us"));
                        String::new()
                    }
                    Some(b) => format!(" ({:.1}x p50)", f("p50_us") / b),
                };
                let cpu = if bridged {
                    format!("{:.1}%", 100.0 * cpu)
                } else {
                    "-".into()
                };
                println!(
                    "{:<30} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>10}  {}{ratio}",
                    s.name,
                    f("p50_us"),
                    f("p90_us"),
                    f("p99_us"),
                    f("p99_9_us"),
                    f("max_us"),
                    cpu,
                    delivered.join(" / ")
                );
            }
            None => println!("{name:<30} the receiver reported nothing"),
        }
        for r in reports {
            let dropped = r["inbox_dropped"].as_u64().unwrap_or(0);
            if dropped > 0 {
                println!("  a bridge's inbox dropped {dropped} samples");
            }
        }
    }
    println!(
        "(bridge cpu: both bridge processes together, % of one core, during the 1 kHz run. The \
         iceoryx2 Zenoh tunnel, measured the same way: \
         cargo run --release --manifest-path benches/tunnel/Cargo.toml)"
    );
}
