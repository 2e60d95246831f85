//! The multi-process benchmark: lockstep steps per second for 2 to 16 axles next to the
//! in-process `simulate` (and whether its cost per step is linear in the axles), and the one-way
//! hop latency of the port wrapper next to raw iceoryx2 (same service settings) and a crossbeam
//! channel, all measured in the same run.
//!
//! `cargo bench --bench ipc` prints three tables. Steps per second of a lockstep run come from the
//! plant node's own loop timing (its mean cycle time, start-up excluded), over `CFMMR_BENCH_REPS`
//! rounds (default 3), beside a baseline binary's in the same rounds when `CFMMR_BENCH_VS` names
//! one; `CFMMR_BENCH_SET` adds `--set`s to both (`realtime.cpus=[0,1]`: pinned). Hop latency: a
//! sender thread stamps a sample with CLOCK_MONOTONIC every 20 us, a receiver thread polls and
//! records (receive time - stamp) into an HdrHistogram; both threads are in one process, so they
//! share the clock. Set `CFMMR_BENCH_QUICK=1` for a short run.

mod common;

use cfmmr_runtime::ipc::Ports;
use cfmmr_runtime::rt::now_ns;
use cfmmr_runtime::wire::SensorSample;
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

fn quick() -> bool {
    std::env::var_os("CFMMR_BENCH_QUICK").is_some()
}

fn percentiles(h: &Histogram<u64>) -> [f64; 4] {
    [0.5, 0.99, 0.999, 1.0].map(|q| h.value_at_quantile(q) as f64 / 1e3)
}

/// The sender a hop measurement builds inside its own thread (iceoryx2 `ipc` ports stay on the
/// thread that made them).
type Sender = Box<dyn FnMut(u64)>;

/// Builds a sender on a paced sender thread and busy-polls `receive` on this thread.
fn hop<B, R>(samples: usize, build: B, mut receive: R) -> Option<Histogram<u64>>
where
    B: FnOnce() -> Option<Sender> + Send + 'static,
    R: FnMut() -> Option<u64>,
{
    let done = Arc::new(AtomicBool::new(false));
    let sender_done = Arc::clone(&done);
    let sender = std::thread::spawn(move || {
        let Some(mut send) = build() else {
            sender_done.store(true, Ordering::Relaxed);
            return false;
        };
        let mut next = now_ns() + 10_000_000;
        for _ in 0..samples + 100 {
            while now_ns() < next {
                std::hint::spin_loop();
            }
            send(now_ns());
            next += 20_000;
        }
        sender_done.store(true, Ordering::Relaxed);
        true
    });
    let mut h = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).ok()?;
    let mut seen = 0usize;
    while !done.load(Ordering::Relaxed) {
        if let Some(stamp) = receive() {
            seen += 1;
            // The first samples warm caches and page in the shared memory.
            if seen > 100 {
                let _ = h.record(now_ns().saturating_sub(stamp).max(1));
            }
        }
    }
    sender.join().ok().filter(|ok| *ok).map(|_| h)
}

fn main() {
    // Trains need the time their validation demands to reach the target (14 s for 8 axles, 31 s
    // for 16); two axles do with 5.
    let duration = |n: usize| match (quick(), n) {
        (_, 9..) => 40.0,
        (true, 2) => 5.0,
        (true, _) => 20.0,
        (false, _) => 30.0,
    };
    let baseline = std::env::var("CFMMR_BENCH_VS").ok();
    let rounds: usize = std::env::var("CFMMR_BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    println!(
        "lockstep across processes vs in-process simulate (steps per second, {rounds} rounds: min / median / max)"
    );
    if let Some(b) = &baseline {
        println!("baseline binary in the same rounds: {b}");
    }
    let sets = common::bench_sets();
    if !sets.is_empty() {
        println!("lockstep with --set {}", sets.join(" --set "));
    }
    println!(
        "| axles | scenario s | lockstep (processes) | simulate (in-process) | lockstep / simulate | baseline lockstep | this / baseline, round by round |"
    );
    println!("|---|---|---|---|---|---|---|");
    // Without a baseline its columns are empty, not "failed".
    let vs = |s: String| if baseline.is_some() { s } else { "-".into() };
    // The median cost per step (us) of each train, for the linearity table.
    let mut costs = vec![];
    for n in AXLES {
        // Steps per second, from the cost per step.
        let rate = |us: Option<f64>| us.map(|us| 1e6 / us);
        let d = duration(n);
        let (mut ls, mut sim, mut base) = (vec![], vec![], vec![]);
        // Ratios of one round's figures only (a failed run leaves its round out of the ratio).
        let (mut over, mut ratio) = (vec![], vec![]);
        for _ in 0..rounds {
            let a = rate(common::lockstep_step_us(n, d));
            let s = rate(common::simulate_step_us(n, d));
            let b = baseline
                .as_deref()
                .and_then(|bin| rate(common::lockstep_step_us_of(bin, n, d)));
            ls.extend(a);
            sim.extend(s);
            base.extend(b);
            if let (Some(a), Some(s)) = (a, s) {
                over.push(a / s);
            }
            if let (Some(a), Some(b)) = (a, b) {
                ratio.push(a / b);
            }
        }
        println!(
            "| {n} | {d} | {} | {} | {} | {} | {} |",
            common::spread(&ls, 0),
            common::spread(&sim, 0),
            common::spread(&over, 3),
            vs(common::spread(&base, 0)),
            vs(common::spread(&ratio, 3))
        );
        if let Some(rate) = median(&ls) {
            costs.push((n, 1e6 / rate));
        }
    }
    linearity(&costs);

    let samples = if quick() { 30_000 } else { 150_000 };
    println!();
    println!("one-way hop latency, {samples} samples at 50 kHz, receiver busy-polling (us)");
    println!("| path | p50 | p99 | p99.9 | max | p50 / raw iceoryx2 |");
    println!("|---|---|---|---|---|---|");
    let run = format!("bench{}", std::process::id());

    // Four rounds, the paths interleaved (wrapper and raw alternate who goes first), merged per
    // path: the order of measurement and the machine's moment weigh on all alike.
    let (mut wrapper, mut raw, mut channel) = (None, None, None);
    let merge =
        |into: &mut Option<Histogram<u64>>, h: Option<Histogram<u64>>| match (into.as_mut(), h) {
            (Some(a), Some(b)) => {
                let _ = a.add(&b);
            }
            (None, Some(b)) => *into = Some(b),
            _ => {}
        };
    for round in 0..4 {
        let run = format!("{run}-{round}");
        if round % 2 == 0 {
            merge(&mut wrapper, wrapper_hop(&run, samples / 4));
            merge(&mut raw, raw_iceoryx2(&run, samples / 4));
        } else {
            merge(&mut raw, raw_iceoryx2(&run, samples / 4));
            merge(&mut wrapper, wrapper_hop(&run, samples / 4));
        }
        merge(&mut channel, channel_hop(samples / 4));
    }
    let raw_p50 = raw.as_ref().map(|h| percentiles(h)[0]);
    for (name, h) in [
        ("cfmmr port wrapper", wrapper.as_ref()),
        ("raw iceoryx2", raw.as_ref()),
        ("crossbeam channel", channel.as_ref()),
    ] {
        match h {
            Some(h) => {
                let p = percentiles(h);
                let ratio = raw_p50.map_or("-".into(), |r| format!("{:.3}", p[0] / r));
                println!(
                    "| {name} | {:.2} | {:.2} | {:.2} | {:.2} | {ratio} |",
                    p[0], p[1], p[2], p[3]
                );
            }
            None => println!("| {name} | failed | | | | |"),
        }
    }
}

/// The trains of the lockstep table.
const AXLES: [usize; 5] = [2, 4, 8, 12, 16];

fn median(v: &[f64]) -> Option<f64> {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s.get(s.len() / 2).copied()
}

/// Prints the cost per step against the least-squares line a + b n through the trains' median
/// costs: how far each lies off it says whether the cost grows linearly in the axles.
fn linearity(costs: &[(usize, f64)]) {
    println!();
    println!(
        "lockstep cost per step (us, median of the rounds) against its least-squares line a + b n"
    );
    if costs.len() < 2 {
        println!("too few trains measured for a line");
        return;
    }
    let m = costs.len() as f64;
    let (sx, sy) = costs
        .iter()
        .fold((0.0, 0.0), |(sx, sy), &(n, c)| (sx + n as f64, sy + c));
    let (mx, my) = (sx / m, sy / m);
    let (sxy, sxx) = costs.iter().fold((0.0, 0.0), |(sxy, sxx), &(n, c)| {
        let dx = n as f64 - mx;
        (sxy + dx * (c - my), sxx + dx * dx)
    });
    let b = sxy / sxx;
    let a = my - b * mx;
    println!("line: {a:.2} us + {b:.2} us per axle");
    println!("| axles | us per step | us per axle | the line | off the line |");
    println!("|---|---|---|---|---|");
    for &(n, c) in costs {
        let fit = a + b * n as f64;
        println!(
            "| {n} | {c:.2} | {:.2} | {fit:.2} | {:+.1} % |",
            c / n as f64,
            100.0 * (c - fit) / fit
        );
    }
}

fn wrapper_hop(run: &str, samples: usize) -> Option<Histogram<u64>> {
    let ports = Ports::new(run, &format!("{run}-rx")).ok()?;
    let mut sub = ports.subscriber::<SensorSample>("hop/wrapper").ok()?;
    let run = run.to_owned();
    let build = move || -> Option<Sender> {
        let tx = Ports::new(&run, &format!("{run}-tx")).ok()?;
        let mut publisher = tx.publisher::<SensorSample>("hop/wrapper").ok()?;
        Some(Box::new(move |stamp| {
            let _keep = &tx;
            publisher.send(&SensorSample {
                stamp_ns: stamp,
                ..SensorSample::default()
            });
        }))
    };
    hop(samples, build, move || sub.latest().map(|s| s.stamp_ns))
}

fn channel_hop(samples: usize) -> Option<Histogram<u64>> {
    let (tx, rx) = crossbeam_channel::bounded::<u64>(1);
    let build = move || -> Option<Sender> {
        Some(Box::new(move |stamp| {
            let _ = tx.try_send(stamp);
        }))
    };
    hop(samples, build, move || rx.try_recv().ok())
}

/// The raw iceoryx2 service of the hop, with the wrapper's service settings.
type RawService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, SensorSample, ()>;

fn raw_service(node: &Node<ipc::Service>, name: &str) -> Option<RawService> {
    let service_name = ServiceName::new(name).ok()?;
    node.service_builder(&service_name)
        .publish_subscribe::<SensorSample>()
        .history_size(1)
        .subscriber_max_buffer_size(cfmmr_runtime::ipc::QUEUE_DEPTH)
        .enable_safe_overflow(true)
        .max_publishers(2)
        .max_subscribers(cfmmr_runtime::ipc::MAX_SUBSCRIBERS_PER_SERVICE)
        .max_nodes(cfmmr_runtime::ipc::MAX_NODES_PER_SERVICE)
        .open_or_create()
        .ok()
}

fn raw_iceoryx2(run: &str, samples: usize) -> Option<Histogram<u64>> {
    let name = format!("cfmmr/{run}/hop/raw");
    let rx_node = NodeBuilder::new().create::<ipc::Service>().ok()?;
    let sub = raw_service(&rx_node, &name)?
        .subscriber_builder()
        .buffer_size(1)
        .create()
        .ok()?;
    let build = move || -> Option<Sender> {
        let node = NodeBuilder::new().create::<ipc::Service>().ok()?;
        let publisher = raw_service(&node, &name)?
            .publisher_builder()
            .create()
            .ok()?;
        Some(Box::new(move |stamp| {
            let _keep = &node;
            if let Ok(sample) = publisher.loan_uninit() {
                let _ = sample
                    .write_payload(SensorSample {
                        stamp_ns: stamp,
                        ..SensorSample::default()
                    })
                    .send();
            }
        }))
    };
    // The payload is copied out, as the wrapper (and any control loop) does.
    hop(samples, build, move || {
        sub.receive()
            .ok()
            .flatten()
            .map(|s| *s)
            .map(|p: SensorSample| p.stamp_ns)
    })
}
