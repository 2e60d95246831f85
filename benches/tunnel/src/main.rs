//! The iceoryx2 Zenoh tunnel (0.8.1), measured as `benches/bridge.rs` measures `cfmmr bridge`:
//! a 96 B sample's one-way age from its send on host A to a receiver's poll (every 20 us) on host
//! B, 5 s at 1 kHz, then offered rates for 2 s each. Host A is this machine; host B has its own
//! iceoryx2 (`tests/integration/hosts.rs`), and the two tunnels talk Zenoh over loopback or
//! across two network namespaces. Each tunnel discovers every 200 ms and propagates every
//! 100 us, the bridge's defaults. Run as root:
//! `cargo run --release --manifest-path benches/tunnel/Cargo.toml`.

#[path = "../../../tests/integration/hosts.rs"]
mod hosts;

use hdrhistogram::Histogram;
use hosts::{Host, Hosts, cpu_s, zenoh_config};
use iceoryx2::prelude::*;
use iceoryx2_tunnel::Tunnel;
use iceoryx2_tunnel_zenoh::ZenohBackend;
use std::process::{Child, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// `[seq, stamp_ns, phase, ...]`: 96 bytes, as `cfmmr/msg/SensorSample`.
type Payload = [u64; 12];

fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid clock id and a valid out-pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn env(name: &str) -> String {
    std::env::var(name).unwrap_or_default()
}

fn service(node: &Node<ipc::Service>, name: &str) -> Option<PortFactory> {
    let name = ServiceName::new(name).ok()?;
    node.service_builder(&name)
        .publish_subscribe::<Payload>()
        .subscriber_max_buffer_size(512)
        .open_or_create()
        .ok()
}

type PortFactory =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, Payload, ()>;

/// The tunnel role: discover and propagate until SIGTERM.
fn tunnel() {
    let stop = Arc::new(AtomicBool::new(false));
    let _ = signal_hook_like(&stop);
    let config = match zenoh::Config::from_file(env("BENCH_ZENOH_CONFIG")) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("tunnel: {e}");
            return;
        }
    };
    let mut tunnel = match Tunnel::<ipc::Service, ZenohBackend<ipc::Service>>::create(
        &iceoryx2_tunnel::Config::default(),
        &iceoryx2::config::Config::default(),
        &config,
    ) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("tunnel: {e:?}");
            return;
        }
    };
    let mut next_discovery = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        if Instant::now() >= next_discovery {
            next_discovery = Instant::now() + Duration::from_millis(200);
            let _ = tunnel.discover();
        }
        let _ = tunnel.propagate();
        std::thread::sleep(Duration::from_micros(100));
    }
}

/// SIGTERM and SIGINT set `stop` (no extra crate: a static flag and a plain handler).
fn signal_hook_like(stop: &Arc<AtomicBool>) -> Option<()> {
    static FLAG: AtomicBool = AtomicBool::new(false);
    extern "C" fn on_signal(_: libc::c_int) {
        FLAG.store(true, Ordering::Relaxed);
    }
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
    }
    let stop = Arc::clone(stop);
    std::thread::spawn(move || {
        while !FLAG.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(10));
        }
        stop.store(true, Ordering::Relaxed);
    });
    Some(())
}

/// The receiver role: count and age samples of one phase for a while, print one JSON line.
fn receiver() {
    let seconds: f64 = env("BENCH_RECEIVE_S").parse().unwrap_or(5.0);
    let phase: u64 = env("BENCH_PHASE").parse().unwrap_or(0);
    let Ok(node) = NodeBuilder::new().create::<ipc::Service>() else {
        return;
    };
    let Some(service) = service(&node, "cfmmr-tunnel-bench/sensors") else {
        eprintln!("receiver: no service");
        return;
    };
    let Ok(sub) = service.subscriber_builder().buffer_size(512).create() else {
        eprintln!("receiver: no subscriber");
        return;
    };
    let mut h = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).ok();
    let mut count = 0u64;
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    while Instant::now() < end {
        while let Ok(Some(s)) = sub.receive() {
            if s[2] != phase {
                continue;
            }
            count += 1;
            if let Some(h) = h.as_mut() {
                let _ = h.record(now_ns().saturating_sub(s[1]).max(1));
            }
        }
        std::thread::sleep(Duration::from_micros(20));
    }
    let p = |q: f64| {
        h.as_ref()
            .map_or(0.0, |h| h.value_at_quantile(q) as f64 / 1e3)
    };
    println!(
        "{}",
        serde_json::json!({"count": count, "p50_us": p(0.5), "p90_us": p(0.9), "p99_us": p(0.99),
            "p99_9_us": p(0.999), "max_us": h.as_ref().map_or(0.0, |h| h.max() as f64 / 1e3)})
    );
}

fn spawn(host: &Host, envs: &[(&str, String)]) -> Option<Child> {
    let me = std::env::current_exe().ok()?;
    host.command(me)
        .envs(envs.iter().map(|(k, v)| (*k, v.as_str())))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .ok()
}

fn measure(
    publisher: &iceoryx2::port::publisher::Publisher<ipc::Service, Payload, ()>,
    host: &Host,
    phase: u64,
    rate: f64,
    seconds: f64,
) -> Option<(u64, serde_json::Value)> {
    let receiver = spawn(
        host,
        &[
            ("BENCH_ROLE", "receiver".into()),
            ("BENCH_RECEIVE_S", (seconds + 2.0).to_string()),
            ("BENCH_PHASE", phase.to_string()),
        ],
    )?;
    // The receiver's subscriber, and both tunnels' discovery (200 ms), come first.
    std::thread::sleep(Duration::from_millis(800));
    let period_ns = (1e9 / rate) as u64;
    let batch = ((rate / 10_000.0).ceil() as u64).clamp(1, 100);
    let n = (rate * seconds) as u64;
    let start = now_ns();
    let mut sent = 0;
    while sent < n {
        let due = start + sent * period_ns;
        while now_ns() < due {
            std::thread::sleep(Duration::from_nanos((due - now_ns()).min(50_000)));
        }
        for _ in 0..batch.min(n - sent) {
            sent += 1;
            let mut v: Payload = [0; 12];
            v[0] = sent;
            v[1] = now_ns();
            v[2] = phase;
            if let Ok(s) = publisher.loan_uninit() {
                let _ = s.write_payload(v).send();
            }
        }
    }
    let out = receiver.wait_with_output().ok()?;
    Some((sent, serde_json::from_slice(&out.stdout).ok()?))
}

fn main() {
    set_log_level(LogLevel::Error);
    match env("BENCH_ROLE").as_str() {
        "tunnel" => return tunnel(),
        "receiver" => return receiver(),
        _ => {}
    }
    let seconds = 5.0;
    println!("iceoryx2 Zenoh tunnel 0.8.1: one-way age of a 96 B sample, 1 kHz for {seconds} s");
    println!(
        "{:<32} {:>8} {:>8} {:>8} {:>9} {:>8} {:>10}  delivered at 1k/10k/50k/100k per s",
        "path", "p50 us", "p90 us", "p99 us", "p99.9 us", "max us", "tunnel cpu"
    );
    for (name, netns) in [
        ("tunnel, loopback", false),
        ("tunnel, two network namespaces", true),
    ] {
        let hosts = if netns {
            Hosts::netns()
        } else {
            Hosts::loopback()
        };
        let Ok(hosts) = hosts else {
            println!("{name:<32} could not be set up (root, iproute2 and util-linux needed)");
            continue;
        };
        let dir = std::env::temp_dir().join(format!("cfmmr-tunnel-bench-{}", std::process::id()));
        let _ = std::fs::create_dir_all(&dir);
        let port = 18_000 + (std::process::id() % 1000) as u16;
        let listen = zenoh_config(&dir, "a.json5", true, &hosts.a.addr, port);
        let connect = zenoh_config(&dir, "b.json5", false, &hosts.a.addr, port);
        let mut tunnels = Vec::new();
        for (host, config) in [(&hosts.a, &listen), (&hosts.b, &connect)] {
            let envs = [
                ("BENCH_ROLE", "tunnel".to_owned()),
                ("BENCH_ZENOH_CONFIG", config.display().to_string()),
            ];
            tunnels.extend(spawn(host, &envs));
        }
        std::thread::sleep(Duration::from_millis(500));
        let Ok(node) = NodeBuilder::new().create::<ipc::Service>() else {
            continue;
        };
        let Some(service) = service(&node, "cfmmr-tunnel-bench/sensors") else {
            continue;
        };
        let Ok(publisher) = service.publisher_builder().create() else {
            continue;
        };
        let cpu0: f64 = tunnels.iter().map(|t| cpu_s(t.id())).sum();
        let began = Instant::now();
        let latency = measure(&publisher, &hosts.b, 1, 1_000.0, seconds);
        let cpu = (tunnels.iter().map(|t| cpu_s(t.id())).sum::<f64>() - cpu0)
            / began.elapsed().as_secs_f64();
        let mut delivered = Vec::new();
        for (i, rate) in [1_000.0, 10_000.0, 50_000.0, 100_000.0].iter().enumerate() {
            delivered.push(
                match measure(&publisher, &hosts.b, 2 + i as u64, *rate, 2.0) {
                    Some((sent, v)) => format!(
                        "{:.1}%",
                        100.0 * v["count"].as_f64().unwrap_or(0.0) / sent as f64
                    ),
                    None => "-".into(),
                },
            );
        }
        for mut t in tunnels {
            // SAFETY: kill(2) on our own child's pid.
            unsafe { libc::kill(t.id() as i32, libc::SIGTERM) };
            let _ = t.wait();
        }
        match latency {
            Some((_, v)) => {
                let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
                println!(
                    "{name:<32} {:>8.1} {:>8.1} {:>8.1} {:>9.1} {:>8.1} {:>10}  {}",
                    f("p50_us"),
                    f("p90_us"),
                    f("p99_us"),
                    f("p99_9_us"),
                    f("max_us"),
                    format!("{:.1}%", 100.0 * cpu),
                    delivered.join(" / ")
                );
            }
            None => println!("{name:<32} the receiver reported nothing"),
        }
    }
}
