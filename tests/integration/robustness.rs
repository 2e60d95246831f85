//! Model mismatch, sensor noise and a traction limit (`configs/scout-realistic.toml`): the
//! paper's pattern, Case 2 clearly worse than Cases 1 and 3, and lockstep still equal to
//! `simulate` bit for bit with every imperfection on.

use crate::launch::{args, assert_same_final, json, run_with_timeout, unique};
use crate::{cfmmr, root, stderr};
use std::time::Duration;

fn realistic() -> String {
    root()
        .join("configs/scout-realistic.toml")
        .display()
        .to_string()
}

fn actual_error_m(v: &serde_json::Value) -> f64 {
    let f = &v["final"];
    f["actual_x_m"]
        .as_f64()
        .zip(f["actual_y_m"].as_f64())
        .map_or(f64::NAN, |(x, y)| x.hypot(y))
}

#[test]
fn the_realistic_scout_shows_the_papers_pattern() {
    let errors: Vec<f64> = (1..=3)
        .map(|case| {
            let out = cfmmr(args(&[
                "simulate",
                &realistic(),
                "--set",
                &format!("scenario.case={case}"),
                "--json",
            ]));
            assert!(out.status.success(), "{}", stderr(&out));
            let v = json(&out);
            // The mismatch shows: odometry and truth part (DEV), unlike the ideal scout's 3 um.
            assert!(
                v["final"]["dev_m"].as_f64().is_some_and(|d| d > 0.005),
                "{v}"
            );
            actual_error_m(&v)
        })
        .collect();
    eprintln!("scout-realistic, actual final error by Case: {errors:?}");
    assert!(
        errors[1] >= 2.0 * errors[0],
        "Case 2 against Case 1: {errors:?}"
    );
    assert!(errors[1] > errors[2], "Case 2 against Case 3: {errors:?}");
}

#[test]
fn lockstep_equals_simulate_with_every_imperfection_on() {
    let _machine = crate::shared_machine();
    let sets = [
        "--set",
        "scenario.case=2",
        "--set",
        "scenario.duration_s=8",
        "--set",
        "sensors.encoder_miss_rate=0.3",
        "--set",
        "slip.enabled=true",
    ];
    let mut sim = args(&["simulate", &realistic(), "--json"]);
    sim.extend(sets.iter().map(|s| (*s).to_owned()));
    let sim_out = cfmmr(sim);
    assert!(sim_out.status.success(), "{}", stderr(&sim_out));
    let run_id = unique("real");
    let mut launch = args(&[
        "launch",
        &realistic(),
        "--mode",
        "lockstep",
        "--json",
        "--run-id",
        &run_id,
    ]);
    launch.extend(sets.iter().map(|s| (*s).to_owned()));
    let out = run_with_timeout(&launch, Duration::from_secs(120));
    assert!(out.status.success(), "{}", stderr(&out));
    assert_same_final(&out, &sim_out, "scout-realistic, Case 2, lockstep");
}
