//! `cfmmr simulate` and `cfmmr scan` over the real binary: JSON fields, determinism, bad input.

use crate::{cfmmr, scout, scratch, stderr, stdout, write};
use serde_json::Value;

fn json(out: &std::process::Output) -> Value {
    assert!(
        out.status.success(),
        "status {:?}: {}",
        out.status,
        stderr(out)
    );
    match serde_json::from_str(&stdout(out)) {
        Ok(v) => v,
        Err(e) => panic!("not JSON ({e}): {}", stdout(out)),
    }
}

#[test]
fn simulate_json_has_the_table_1_fields_and_converges() {
    for case in 1..=3 {
        let v = json(&cfmmr([
            "simulate".as_ref(),
            scout().as_os_str(),
            "--json".as_ref(),
            "--set".as_ref(),
            format!("scenario.case={case}").as_ref(),
        ]));
        for key in [
            "e_m",
            "theta_rad",
            "alpha_rad",
            "xo_d_m",
            "yo_d_m",
            "odometry_x_m",
            "odometry_y_m",
            "actual_x_m",
            "actual_y_m",
            "dev_m",
        ] {
            assert!(
                v["final"][key].is_f64(),
                "case {case}: final.{key} missing in {v}"
            );
        }
        for key in ["time_to_5cm_s", "max_speed_mps", "max_abs_curvature_per_m"] {
            assert!(v[key].is_f64(), "case {case}: {key} missing in {v}");
        }
        assert_eq!(v["converged"], Value::Bool(true), "case {case}: {v}");
        assert_eq!(v["manoeuvres"].as_u64(), Some(0), "{v}");
        assert_eq!(v["steps"].as_u64(), Some(30_000), "{v}");
        assert_eq!(v["bound_violations"].as_u64(), Some(0), "{v}");
        assert!(v["max_speed_mps"].as_f64().is_some_and(|s| s <= 0.5));
        assert!(
            v["max_abs_curvature_per_m"]
                .as_f64()
                .is_some_and(|k| k <= 3.0)
        );
    }
}

#[test]
fn simulate_is_bit_identical_run_to_run() {
    let run = || {
        stdout(&cfmmr([
            "simulate".as_ref(),
            scout().as_os_str(),
            "--json".as_ref(),
            "--set".as_ref(),
            "scenario.case=2".as_ref(),
        ]))
    };
    let a = run();
    assert!(a.contains("\"final\""), "{a}");
    assert_eq!(a, run());
}

#[test]
fn simulate_prints_a_human_summary() {
    let out = cfmmr(["simulate".as_ref(), scout().as_os_str()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    for needle in ["converged", "Table 1", "manoeuvres: 0", "0 violations"] {
        assert!(text.contains(needle), "{needle:?} not in {text}");
    }
}

#[test]
fn bad_input_exits_2_with_one_line_naming_the_key() {
    let dir = scratch("bad-config");
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec![
                write(&dir, "unknown.toml", "[robot]\nwheels = 4\n")
                    .display()
                    .to_string(),
            ],
            "robot.wheels: unknown field `wheels`",
        ),
        (
            vec![
                write(&dir, "type.toml", "[scenario]\ncase = \"two\"\n")
                    .display()
                    .to_string(),
            ],
            "scenario.case: invalid type: string \"two\"",
        ),
        (
            vec![
                write(&dir, "mass.toml", "[robot]\nmass_kg = -2.0\n")
                    .display()
                    .to_string(),
            ],
            "robot.mass_kg = -2 must be finite and > 0",
        ),
        (
            vec![
                write(&dir, "radius.toml", "[kinematic]\nradius_m = 0.3\n")
                    .display()
                    .to_string(),
            ],
            "kinematic.radius_m = 0.3 is below 1/kappa_max_per_m = 0.333333",
        ),
        (
            vec![
                write(&dir, "axles.toml", "[robot]\nn_axles = 1\n")
                    .display()
                    .to_string(),
            ],
            "robot.n_axles = 1 must be in [2, 16]",
        ),
        (
            vec![write(&dir, "syntax.toml", "[robot\n").display().to_string()],
            "is not valid TOML",
        ),
        (
            vec![dir.join("missing.toml").display().to_string()],
            "cannot read config file",
        ),
        (
            vec![
                scout().display().to_string(),
                "--set".into(),
                "scenario.case=7".into(),
            ],
            "scenario.case = 7 must be 1, 2 or 3",
        ),
        (
            vec![
                scout().display().to_string(),
                "--set".into(),
                "scenario.start=[0.0, 1.0]".into(),
            ],
            "scenario.start",
        ),
        (
            vec![
                scout().display().to_string(),
                "--set".into(),
                "rates.axle_hz=333".into(),
            ],
            "rates.axle_hz = 333 must divide rates.plant_hz = 1000",
        ),
        (
            vec![
                scout().display().to_string(),
                "--set".into(),
                "kinematic.v_max_mps=nan".into(),
            ],
            "kinematic.v_max_mps = NaN must be finite and > 0",
        ),
    ];
    for (args, expected) in cases {
        for sub in ["simulate", "scan"] {
            let mut all = vec![sub.to_owned()];
            all.extend(args.iter().cloned());
            let out = cfmmr(&all);
            assert_eq!(out.status.code(), Some(2), "{all:?}: {}", stderr(&out));
            let err = stderr(&out);
            assert!(
                err.contains(expected),
                "{all:?}: expected {expected:?} in {err:?}"
            );
            assert_eq!(err.trim_end().lines().count(), 1, "{all:?}: {err:?}");
            assert!(stdout(&out).is_empty());
        }
    }
}

#[test]
fn scan_reports_shares_and_bound_violations() {
    let out = cfmmr([
        "scan".as_ref(),
        scout().as_os_str(),
        "--json".as_ref(),
        "--set".as_ref(),
        "scan.distances=2".as_ref(),
        "--set".as_ref(),
        "scan.bearings=4".as_ref(),
        "--set".as_ref(),
        "scan.headings=4".as_ref(),
        "--set".as_ref(),
        "scan.duration_s=60.0".as_ref(),
    ]);
    let v = json(&out);
    assert_eq!(v["poses"].as_u64(), Some(32), "{v}");
    assert_eq!(v["bound_violations"].as_u64(), Some(0), "{v}");
    let converged = v["converged_share"].as_f64().unwrap_or(-1.0);
    let stalled = v["stalled_share"].as_f64().unwrap_or(-1.0);
    assert!(
        (0.0..=1.0).contains(&converged)
            && (0.0..=1.0).contains(&stalled)
            && converged + stalled <= 1.0,
        "{v}"
    );
    assert!(converged >= 0.9, "{v}");
    assert!(
        v["manoeuvres"].as_u64().is_some_and(|m| m > 0),
        "some of these poses start inside the circles: {v}"
    );
}

#[test]
fn jitter_reports_percentiles_and_refuses_bad_flags() {
    let v = json(&cfmmr([
        "jitter",
        "--rate-hz",
        "500",
        "--duration-s",
        "0.4",
        "--json",
    ]));
    assert_eq!(v["samples"].as_u64(), Some(200), "{v}");
    for key in [
        "min_us", "mean_us", "p50_us", "p90_us", "p99_us", "p99_9_us", "max_us",
    ] {
        assert!(v[key].as_f64().is_some_and(|x| x >= 0.0), "{key} in {v}");
    }
    assert!(
        v["p50_us"].as_f64() <= v["p99_9_us"].as_f64()
            && v["p99_9_us"].as_f64() <= v["max_us"].as_f64(),
        "{v}"
    );
    assert!(
        v["over_period"].is_u64() && v["rt"]["warnings"].is_array(),
        "{v}"
    );
    let out = cfmmr(["jitter", "--rate-hz", "0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("--rate-hz = 0 must be in [1, 100000]"),
        "{}",
        stderr(&out)
    );
}
