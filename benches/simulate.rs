//! `simulate`'s speed, plant steps per second, of this build and of a baseline binary in the
//! same rounds (A B A B), with the ratio taken round by round: the machine's speed drifts, so a
//! figure is only as good as the baseline run beside it.
//!
//! `CFMMR_BENCH_VS=/path/to/old/cfmmr cargo bench --bench simulate`; `CFMMR_BENCH_REPS` rounds
//! (default 5). Each figure is a whole `cfmmr simulate` process: its wall time for the workload
//! less its wall time for a short run of the same (start-up, config and the first steps), over
//! the steps between, each the fastest of five (noise on a shared machine only slows a run).
//! Workloads: the two-axle scout, Cases 1-3, 30 s each (less 1 s); an eight-axle train, 40 s to
//! (3, 0.5, 0) (less the 15 s its validation asks at least).

mod common;

use std::process::{Command, Stdio};
use std::time::Instant;

/// A workload: its name, its `--set`s, its length and that of its short run (s).
struct Workload {
    name: &'static str,
    sets: &'static [&'static str],
    duration_s: f64,
    short_s: f64,
}

const WORKLOADS: [Workload; 4] = [
    Workload {
        name: "scout, Case 1",
        sets: &["scenario.case=1"],
        duration_s: 30.0,
        short_s: 1.0,
    },
    Workload {
        name: "scout, Case 2",
        sets: &["scenario.case=2"],
        duration_s: 30.0,
        short_s: 1.0,
    },
    Workload {
        name: "scout, Case 3",
        sets: &["scenario.case=3"],
        duration_s: 30.0,
        short_s: 1.0,
    },
    Workload {
        name: "8 axles, Case 1",
        sets: &["robot.n_axles=8", "scenario.target=[3.0, 0.5, 0.0]"],
        duration_s: 40.0,
        short_s: 15.0,
    },
];

/// The plant runs at 1 kHz in the scout config.
const PLANT_HZ: f64 = 1000.0;
/// Runs of each length; the fastest counts.
const TRIES: usize = 5;

/// Wall seconds of one `simulate` of `w` for `duration_s`, or None when it failed.
fn wall_s(bin: &str, w: &Workload, duration_s: f64) -> Option<f64> {
    let mut cmd = Command::new(bin);
    cmd.arg("simulate")
        .arg(format!("{}/configs/scout.toml", env!("CARGO_MANIFEST_DIR")))
        .args(["--set", &format!("scenario.duration_s={duration_s:?}")]);
    for s in w.sets {
        cmd.args(["--set", s]);
    }
    let began = Instant::now();
    let status = cmd
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .ok()?;
    status.success().then(|| began.elapsed().as_secs_f64())
}

fn fastest(bin: &str, w: &Workload, duration_s: f64) -> Option<f64> {
    (0..TRIES)
        .filter_map(|_| wall_s(bin, w, duration_s))
        .min_by(f64::total_cmp)
}

/// Plant steps per second of `bin` on `w`: (long - short) over the steps between.
fn steps_per_s(bin: &str, w: &Workload) -> Option<f64> {
    let long = fastest(bin, w, w.duration_s)?;
    let short = fastest(bin, w, w.short_s)?;
    let steps = (w.duration_s - w.short_s) * PLANT_HZ;
    (long > short).then(|| steps / (long - short))
}

fn main() {
    let this = env!("CARGO_BIN_EXE_cfmmr");
    let baseline = std::env::var("CFMMR_BENCH_VS").ok();
    let reps: usize = std::env::var("CFMMR_BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    println!("simulate, M plant steps/s, {reps} rounds (min / median / max)");
    match &baseline {
        Some(b) => println!("baseline in the same rounds: {b}"),
        None => println!("no baseline (set CFMMR_BENCH_VS=/path/to/cfmmr)"),
    }
    println!("| workload | this build | baseline | this / baseline, round by round |");
    println!("|---|---|---|---|");
    for w in &WORKLOADS {
        let (mut ours, mut theirs, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..reps {
            let a = steps_per_s(this, w);
            let b = baseline.as_deref().and_then(|b| steps_per_s(b, w));
            if let Some(a) = a {
                ours.push(a / 1e6);
            }
            if let Some(b) = b {
                theirs.push(b / 1e6);
            }
            if let (Some(a), Some(b)) = (a, b) {
                ratios.push(a / b);
            }
        }
        println!(
            "| {} | {} | {} | {} |",
            w.name,
            common::spread(&ours, 3),
            common::spread(&theirs, 3),
            common::spread(&ratios, 3)
        );
    }
}
