//! The n-axle scaling benchmark: cost per plant step against the number of axles (2 to 16), in
//! lockstep across processes (one per axle) and in-process, and the real-time limit of this
//! machine: the largest train whose loops hold their deadlines at 1 kHz.
//!
//! `cargo bench --bench trains` prints one table. Lockstep cost per step is the plant node's mean
//! cycle time (it waits for every axle process each step, so it is the whole chain's cost); the
//! in-process figure is `simulate`'s. The real-time rows run `launch` for `CFMMR_BENCH_DURATION_S`
//! (default 5) seconds at `CFMMR_BENCH_PRIORITY` (default 0: SCHED_OTHER); a train "holds" when
//! no node misses more than 0.1 % of its deadlines. `CFMMR_BENCH_QUICK=1` runs 2, 4 and 8 axles
//! only, for 2 s.

mod common;

use common::{launch, lockstep_step_us, simulate_step_us};

fn quick() -> bool {
    std::env::var_os("CFMMR_BENCH_QUICK").is_some()
}

fn env_f64(name: &str, default: f64) -> f64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// What a real-time run of `n` axles did.
struct RealTime {
    worst_miss_share: f64,
    worst_node: String,
    /// The OS baseline probe's share of late wake-ups: what the platform alone gives.
    baseline_miss_share: Option<f64>,
    exec_p99_us: f64,
    data_age_p99_us: f64,
    cpu_s: f64,
}

fn realtime(n: usize, duration_s: f64, priority: u32) -> Option<RealTime> {
    let extra = [format!("realtime.priority={priority}")];
    let v = launch(n, "realtime", duration_s, &extra)?;
    let mut rt = RealTime {
        worst_miss_share: 0.0,
        worst_node: String::new(),
        baseline_miss_share: None,
        exec_p99_us: 0.0,
        data_age_p99_us: v["telemetry"]["data_age"]["p99_us"].as_f64().unwrap_or(0.0),
        cpu_s: 0.0,
    };
    for n in v["nodes"].as_array()? {
        rt.cpu_s += n["report"]["stats"]["cpu_s"].as_f64().unwrap_or(0.0);
        if n["node"] == "telemetry" {
            continue;
        }
        let loops = n["loops"].as_u64().unwrap_or(0).max(1) as f64;
        let share = n["overruns"].as_u64().unwrap_or(0) as f64 / loops;
        if share >= rt.worst_miss_share {
            rt.worst_miss_share = share;
            rt.worst_node = n["node"].as_str().unwrap_or_default().to_owned();
        }
    }
    for t in v["telemetry"]["nodes"].as_array()? {
        if t["node"] == "os_baseline" {
            let count = t["wake_latency"]["count"].as_f64().unwrap_or(0.0).max(1.0);
            rt.baseline_miss_share = t["deadline_misses"].as_f64().map(|m| m / count);
        } else {
            let p99 = t["execution"]["p99_us"].as_f64().unwrap_or(0.0);
            rt.exec_p99_us = rt.exec_p99_us.max(p99);
        }
    }
    Some(rt)
}

fn main() {
    let axles: &[usize] = if quick() {
        &[2, 4, 8]
    } else {
        &[2, 3, 4, 6, 8, 12, 16]
    };
    let lockstep_s = if quick() { 2.0 } else { 10.0 };
    let rt_s = env_f64("CFMMR_BENCH_DURATION_S", if quick() { 2.0 } else { 5.0 });
    let priority = env_f64("CFMMR_BENCH_PRIORITY", 0.0) as u32;
    println!(
        "n-axle scaling: lockstep {lockstep_s} s, real time {rt_s} s at 1 kHz, priority {priority}"
    );
    println!(
        "| axles | lockstep us/step | per axle | in-process us/step | per axle | rt worst miss share | rt worst node | OS baseline miss share | rt exec p99 us (worst node) | rt data age p99 us | rt CPU s | holds |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut limit = None;
    for &n in axles {
        let lock = lockstep_step_us(n, lockstep_s);
        let sim = simulate_step_us(n, lockstep_s);
        let rt = realtime(n, rt_s, priority);
        let f = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.2}"));
        let per = |v: Option<f64>| v.map(|v| v / n as f64);
        let holds = rt.as_ref().is_some_and(|r| r.worst_miss_share <= 0.001);
        if holds {
            limit = Some(n);
        }
        match &rt {
            Some(r) => println!(
                "| {n} | {} | {} | {} | {} | {:.3} % | {} | {} | {:.1} | {:.0} | {:.2} | {} |",
                f(lock),
                f(per(lock)),
                f(sim),
                f(per(sim)),
                r.worst_miss_share * 100.0,
                r.worst_node,
                r.baseline_miss_share
                    .map_or("-".to_owned(), |b| format!("{:.3} %", b * 100.0)),
                r.exec_p99_us,
                r.data_age_p99_us,
                r.cpu_s,
                if holds { "yes" } else { "no" }
            ),
            None => println!(
                "| {n} | {} | {} | {} | {} | - | - | - | - | - | - | run failed |",
                f(lock),
                f(per(lock)),
                f(sim),
                f(per(sim))
            ),
        }
    }
    match limit {
        Some(n) => println!(
            "real-time limit here: {n} axles (the largest train tried with no node missing more \
             than 0.1 % of its deadlines at 1 kHz)"
        ),
        None => println!("real-time limit here: none of the trains tried held its deadlines"),
    }
}
