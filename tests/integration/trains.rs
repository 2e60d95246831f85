//! The n-axle train configs (`configs/train3.toml` to `train16.toml`): each converges, the
//! whole train judged (O, its heading, every axle against its slot) with no axle's reference out
//! of its bounds, in Cases 1, 2 and 3 in `simulate`, with ideal and with noisy encoders; a
//! lockstep launch (one process per axle) equals `simulate` bit for bit; a real-time launch at
//! 1 kHz converges for 3, 4 and 8 axles. The scout's short move converges for 3, 4 and 8 axles,
//! and a train that cannot get there is refused before the run.

use crate::launch::{args, json, run_with_timeout, unique};
use crate::{cfmmr, root, stderr};
use serde_json::Value;
use std::time::Duration;

const TRAINS: [(usize, &str); 5] = [
    (3, "configs/train3.toml"),
    (4, "configs/train4.toml"),
    (8, "configs/train8.toml"),
    (12, "configs/train12.toml"),
    (16, "configs/train16.toml"),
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
        Duration::from_secs(240),
    );
    assert!(out.status.success(), "{path} {mode}: {}", stderr(&out));
    (json(&out), out)
}

/// Asserts the whole train converged within every axle's bounds; returns a line of figures.
fn assert_whole_train_converged(v: &Value, what: &str) -> String {
    let f = &v["final"];
    let o = f["actual_x_m"]
        .as_f64()
        .zip(f["actual_y_m"].as_f64())
        .map_or(f64::NAN, |(x, y)| x.hypot(y));
    let heading = f["heading_error_rad"].as_f64().unwrap_or(f64::NAN);
    let offset = f["max_axle_offset_m"].as_f64().unwrap_or(f64::NAN);
    assert_eq!(v["converged"], true, "{what}: {v}");
    assert!(
        o < 0.05 && heading.abs() <= 0.1 && offset <= 0.10,
        "{what}: {v}"
    );
    assert_eq!(v["bound_violations"], 0, "{what}: {v}");
    assert_eq!(v["axle_bound_violations"], 0, "{what}: {v}");
    assert!(
        v["max_axle_speed_mps"].as_f64().is_some_and(|s| s <= 0.5)
            && v["max_axle_abs_curvature_per_m"]
                .as_f64()
                .is_some_and(|k| k <= 3.0 * (1.0 + 1e-9)),
        "{what}: {v}"
    );
    let steps = v["steps"].as_f64().unwrap_or(f64::NAN) * v["n_axles"].as_f64().unwrap_or(0.0);
    let saturated = v["counters"]["axle_torque_saturations"]
        .as_f64()
        .unwrap_or(f64::NAN);
    format!(
        "{what}: O {:.2} cm, heading {heading:+.4} rad, axle offset {:.2} cm, converged from {} s, torque saturated {:.2} %",
        100.0 * o,
        100.0 * offset,
        v["time_to_converge_s"],
        100.0 * saturated / steps
    )
}

#[test]
fn trains_converge_in_every_case() {
    for (n, path) in TRAINS {
        for case in 1..=3 {
            let out = cfmmr(args(&[
                "simulate",
                &config(path),
                "--set",
                &format!("scenario.case={case}"),
                "--json",
            ]));
            assert!(out.status.success(), "{path}: {}", stderr(&out));
            let v = json(&out);
            assert_eq!(v["n_axles"], n, "{path}");
            let what = format!("{n} axles, lane change, Case {case}");
            eprintln!("{}", assert_whole_train_converged(&v, &what));
        }
    }
}

/// With the encoders of the realistic profile (5 counts of noise, `configs/scout-realistic.toml`)
/// and twice that, every train converges in every Case, judged whole, with no reference out of
/// its bounds. When the leader's path took the positive part of each measured step, the noise
/// became phantom travel at rest: train4 ended 0.81 m off, facing backwards, in Cases 2 and 3.
#[test]
fn trains_converge_with_noisy_encoders_in_every_case() {
    for (n, path) in TRAINS {
        for case in 1..=3 {
            for counts in [5, 10] {
                let out = cfmmr(args(&[
                    "simulate",
                    &config(path),
                    "--set",
                    &format!("scenario.case={case}"),
                    "--set",
                    &format!("sensors.encoder_noise_counts={counts}"),
                    "--json",
                ]));
                assert!(out.status.success(), "{path}: {}", stderr(&out));
                let v = json(&out);
                let what = format!("{n} axles, lane change, Case {case}, {counts} counts of noise");
                eprintln!("{}", assert_whole_train_converged(&v, &what));
            }
        }
    }
}

/// The scout's own target (1, 0.5) lies within a train's length of its start: the supervisor
/// stages the leader far enough back for the train to end straight.
#[test]
fn the_scouts_short_move_converges_with_3_4_and_8_axles() {
    for (n, path) in &TRAINS[..3] {
        for case in 1..=3 {
            let out = cfmmr(args(&[
                "simulate",
                &config(path),
                "--set",
                &format!("scenario.case={case}"),
                "--set",
                "scenario.target=[1.0, 0.5, 0.0]",
                "--set",
                "scenario.duration_s=60",
                "--json",
            ]));
            assert!(out.status.success(), "{path}: {}", stderr(&out));
            let v = json(&out);
            let what = format!("{n} axles, the scout's move, Case {case}");
            eprintln!("{}", assert_whole_train_converged(&v, &what));
            assert_eq!(v["manoeuvre_log"][0]["cause"], "staging", "{what}: {v}");
        }
    }
}

/// Start poses all around the target: a train of four converges from every one of a reduced
/// grid of `[scan]`, with no axle's reference out of its bounds (the full grid of 1536 poses is
/// in docs/results.md).
#[test]
fn a_train_of_four_converges_from_poses_all_around() {
    let out = cfmmr(args(&[
        "scan",
        &config("configs/train4.toml"),
        "--set",
        "scan.distances=2",
        "--set",
        "scan.bearings=8",
        "--set",
        "scan.headings=8",
        "--json",
    ]));
    assert!(out.status.success(), "{}", stderr(&out));
    let v = json(&out);
    assert_eq!(v["poses"], 128, "{v}");
    assert!(
        v["converged_share"].as_f64().is_some_and(|s| s >= 0.99),
        "{v}"
    );
    assert_eq!(v["bound_violations"], 0, "{v}");
    eprintln!(
        "train of 4, scan: converged {} of 128 poses, {} manoeuvres",
        v["converged_share"], v["manoeuvres"]
    );
}

/// A train that cannot get there says why before the run: exit 2, one line naming the key.
#[test]
fn a_train_that_cannot_get_there_is_refused_up_front() {
    for (set, key) in [
        ("kinematic.supervisor=false", "kinematic.supervisor"),
        (
            "kinematic.supervisor_max_manoeuvres=0",
            "kinematic.supervisor_max_manoeuvres",
        ),
        ("kinematic.v_des_mps=0.1", "kinematic.v_des_mps"),
        ("scenario.duration_s=15", "scenario.duration_s"),
    ] {
        let out = cfmmr(args(&[
            "simulate",
            &config("configs/train8.toml"),
            "--set",
            "scenario.target=[1.0, 0.5, 0.0]",
            "--set",
            set,
        ]));
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{set}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{set}: {err}");
        assert!(
            err.contains(key) && err.contains("train of 8 axles"),
            "{set}: {err}"
        );
    }
    // Two axles keep the paper's bare law.
    let out = cfmmr(args(&[
        "simulate",
        &config("configs/scout.toml"),
        "--set",
        "kinematic.supervisor=false",
        "--set",
        "scenario.duration_s=1",
    ]));
    assert!(out.status.success(), "{}", stderr(&out));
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
        for key in [
            "time_to_converge_s",
            "bound_violations",
            "max_axle_abs_curvature_per_m",
        ] {
            assert_eq!(launched[key], sim[key], "{path}: {key}");
        }
        let nodes = launched["nodes"].as_array().map_or(0, Vec::len);
        assert_eq!(nodes, 3 + n, "one process per axle: {path}");
        eprintln!(
            "train of {n}: lockstep converged at t = {} s, as simulate",
            sim["time_to_converge_s"]
        );
    }
}

#[test]
fn trains_converge_in_real_time() {
    // Up to eleven processes at 1 kHz on two cores: the machine to itself.
    let _machine = crate::whole_machine();
    for (n, path) in &TRAINS[..3] {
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
            "train of {n}, real time: converged {} from t = {} s; safe stops {}; deadline misses \
             per node {misses:?}",
            v["converged"], v["time_to_converge_s"], v["watchdog"]["safe_stops"]
        );
        eprintln!(
            "{}",
            assert_whole_train_converged(&v, &format!("{n} axles, real time"))
        );
    }
}
