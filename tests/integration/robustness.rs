//! Model mismatch, sensor noise and a traction limit (`configs/scout-realistic.toml`): the worn
//! tyre an encoder cannot observe and a pose fix can, and lockstep still equal to `simulate` bit
//! for bit with every imperfection on.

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

/// The realistic scout's worn tyre (2 % small) is an error its encoders cannot observe: in every
/// Case the odometry ends about 6 cm from the truth (DEV) and O more than 5 cm off the target.
/// A 10 Hz pose fix fused into the odometry takes it out where the positions are fed back
/// (the axles in every Case, the law in Case 3): Cases 1 and 3 then converge within 2.5 cm and
/// DEV falls below 5 mm, while Case 2, whose law integrates the tyre-biased velocities, stays
/// as far off.
#[test]
fn the_realistic_scouts_worn_tyre_is_unobservable_until_a_pose_fix() {
    let run = |case: u8, fix: bool| {
        let mut a = args(&[
            "simulate",
            &realistic(),
            "--set",
            &format!("scenario.case={case}"),
            "--json",
        ]);
        if fix {
            a.extend(["--set".to_owned(), "sensors.pose_fix_hz=10".to_owned()]);
        }
        let out = cfmmr(a);
        assert!(out.status.success(), "{}", stderr(&out));
        let v = json(&out);
        let dev = v["final"]["dev_m"].as_f64().unwrap_or(f64::NAN);
        (actual_error_m(&v), dev, v["converged"] == true)
    };
    for case in 1..=3 {
        let (error, dev, converged) = run(case, false);
        let (fixed, fixed_dev, fixed_converged) = run(case, true);
        eprintln!(
            "scout-realistic Case {case}: {error:.4} m off, DEV {dev:.4} m; with a pose fix {fixed:.4} m, DEV {fixed_dev:.4} m"
        );
        assert!(
            dev > 0.04 && error > 0.05 && !converged,
            "Case {case}: {error} {dev}"
        );
        assert!(fixed_dev < 0.005, "Case {case}: DEV {fixed_dev}");
        if case == 2 {
            assert!(fixed > 0.05 && !fixed_converged, "Case 2: {fixed}");
        } else {
            assert!(fixed < 0.025 && fixed_converged, "Case {case}: {fixed}");
        }
    }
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
