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
        // O's command never leaves its bounds; the two axles' references pivot as v -> 0 (36).
        assert_eq!(v["bound_violations"], v["axle_bound_violations"], "{v}");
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
    for needle in [
        "converged",
        "whole train: heading error",
        "Table 1",
        "manoeuvres: 0",
        "bounds: the law's command max speed",
        "axles' references speed",
    ] {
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
    assert_eq!(v["bound_violations"], v["axle_bound_violations"], "{v}");
    let converged = v["converged_share"].as_f64().unwrap_or(-1.0);
    let stalled = v["stalled_share"].as_f64().unwrap_or(-1.0);
    assert!(
        (0.0..=1.0).contains(&converged)
            && (0.0..=1.0).contains(&stalled)
            && converged + stalled <= 1.0,
        "{v}"
    );
    // By the whole-train verdict (O within 5 cm, its heading within 0.1 rad, both axles within
    // 0.10 m of their slots): 28 of these 32 poses; the other four end 1.0-1.4 cm from the
    // target with the heading still over 0.1 rad, as the paper's law leaves it.
    assert!(converged >= 0.85, "{v}");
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

/// A matrix of bad configs (files and `--set` values): each is refused with exit status 2 and
/// one line naming the key (or the file), and none panics.
/// `--set` overrides a config refuses, each with what its one-line error must name.
fn bad_sets() -> Vec<(&'static str, &'static str)> {
    vec![
        ("scenario.case=\"two\"", "scenario.case"),
        ("scenario.case=7", "scenario.case"),
        ("scenario.start=[0.0, 1.0]", "scenario.start"),
        ("scenario.target=[1.0]", "scenario.target"),
        ("scenario.duration_s=-1", "scenario.duration_s"),
        ("robot.n_axles=1", "robot.n_axles"),
        ("robot.n_axles=17", "the wire messages hold 16 axles"),
        ("robot.n_axles=-3", "robot.n_axles"),
        ("robot.mass_kg=-2.0", "robot.mass_kg"),
        ("robot.mass_kg=nan", "robot.mass_kg"),
        ("robot=3", "robot"),
        ("rates.plant_hz=0", "rates.plant_hz"),
        ("rates.kinematic_hz=7", "rates.kinematic_hz"),
        ("rates.axle_hz=333", "rates.axle_hz"),
        ("kinematic.radius_m=0.3", "kinematic.radius_m"),
        ("kinematic.v_max_mps=inf", "kinematic.v_max_mps"),
        ("disturbance.force_max_n=-1", "disturbance.force_max_n"),
        ("plant.substeps=0", "plant.substeps"),
        ("plant.watchdog_periods=0", "plant.watchdog_periods"),
        ("realtime.priority=100", "realtime.priority"),
        ("realtime.priority=300", "realtime.priority"),
        ("realtime.priority=-1", "realtime.priority"),
        ("realtime.overrun=\"later\"", "realtime.overrun"),
        ("realtime.kinematic_phase=1.5", "realtime.kinematic_phase"),
        ("realtime.axle_phase=-0.1", "realtime.axle_phase"),
        ("realtime.cpus=[5000]", "realtime.cpus"),
        ("realtime.startup_ms=99999999", "realtime.startup_ms"),
        (
            "realtime.lockstep_timeout_s=0",
            "realtime.lockstep_timeout_s",
        ),
        ("realtime.telemetry_nice=25", "realtime.telemetry_nice"),
        ("record.compression=\"brotli\"", "record.compression"),
        ("record.zstd_level=0", "record.zstd_level"),
        ("record.chunk_kib=1", "record.chunk_kib"),
        ("record.flush_ms=60001", "record.flush_ms"),
        ("record.flush_ms=-5", "record.flush_ms"),
        ("record.queue_len=1", "record.queue_len"),
        ("record.scene_hz=1001", "record.scene_hz"),
        ("record.scene_hz=-1", "record.scene_hz"),
        ("live.max_rate_hz=100001", "live.max_rate_hz"),
        ("live.max_rate_hz=-1", "live.max_rate_hz"),
        ("model.mass_kg=10.0", "model.mass_kg"),
        ("model.half_track_m=0", "model.half_track_m"),
        (
            "model.viscous_force_per_mps=0.5",
            "model.viscous_force_per_mps",
        ),
        (
            "robot.wheel_radius_scale=[0.3, 1.0]",
            "robot.wheel_radius_scale",
        ),
        ("robot.wheel_radius_scale=[1.0]", "robot.wheel_radius_scale"),
        (
            "sensors.encoder_noise_counts=-1",
            "sensors.encoder_noise_counts",
        ),
        ("sensors.encoder_miss_rate=nan", "sensors.encoder_miss_rate"),
        ("slip.friction_coefficient=11", "slip.friction_coefficient"),
        ("noequals", "--set noequals"),
        ("robot.n_axles=", "--set robot.n_axles="),
    ]
}

#[test]
fn a_matrix_of_bad_configs_is_refused_naming_the_key() {
    let dir = scratch("config-matrix");
    let file = |name: &str, bytes: &[u8]| {
        let path = dir.join(name);
        if let Err(e) = std::fs::write(&path, bytes) {
            panic!("{e}");
        }
        path.display().to_string()
    };
    let mut cases: Vec<(Vec<String>, String)> = vec![
        (vec![file("empty.toml", b"")], "is empty".into()),
        (
            vec![file("comment.toml", b"# nothing\n\n")],
            "is empty".into(),
        ),
        (
            vec![dir.display().to_string()],
            "is not a regular file".into(),
        ),
        (
            vec![dir.join("missing.toml").display().to_string()],
            "cannot read config file".into(),
        ),
        (
            vec![file("utf8.toml", b"\xff\xfe[robot]\n")],
            "valid UTF-8".into(),
        ),
        (
            vec![file("syntax.toml", b"[robot\n")],
            "is not valid TOML".into(),
        ),
        (
            vec![file("table.toml", b"[robots]\nn = 1\n")],
            "unknown field `robots`".into(),
        ),
        (
            vec![file("key.toml", b"[robot]\nwheels = 4\n")],
            "robot.wheels".into(),
        ),
        (
            vec![file("dup.toml", b"[robot]\nn_axles = 2\nn_axles = 3\n")],
            "is not valid TOML".into(),
        ),
    ];
    let scout = scout().display().to_string();
    for (set, key) in bad_sets() {
        cases.push((vec![scout.clone(), "--set".into(), set.into()], key.into()));
    }
    assert!(cases.len() >= 30, "{} cases", cases.len());
    for (args, key) in &cases {
        for command in ["simulate", "launch"] {
            let out = cfmmr(std::iter::once(command.to_owned()).chain(args.iter().cloned()));
            let err = stderr(&out);
            assert_eq!(out.status.code(), Some(2), "{command} {args:?}: {err}");
            assert_eq!(
                err.trim_end().lines().count(),
                1,
                "{command} {args:?}: {err}"
            );
            assert!(err.contains(key.as_str()), "{command} {args:?}: {err}");
            assert!(!err.contains("panicked"), "{err}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bridge_and_remote_refuse_bad_flags_naming_them() {
    let dir = scratch("bridge-flags");
    let bad_json5 = write(&dir, "bad.json5", "{ mode: \"peer\", listen: ");
    let cases: Vec<(Vec<String>, String)> = vec![
        (
            [
                "bridge",
                "--prefix",
                "r1",
                "--zenoh-config",
                "/nonexistent/z.json5",
            ]
            .map(String::from)
            .to_vec(),
            "--zenoh-config /nonexistent/z.json5".into(),
        ),
        (
            vec![
                "bridge".into(),
                "--prefix".into(),
                "r1".into(),
                "--zenoh-config".into(),
                bad_json5.display().to_string(),
            ],
            format!("--zenoh-config {}", bad_json5.display()),
        ),
        (
            ["bridge", "--prefix", "r1", "--poll-us", "0"]
                .map(String::from)
                .to_vec(),
            "--poll-us = 0 must be in 10..=100000".into(),
        ),
        (
            ["bridge", "--prefix", "r1", "--discover-ms", "1"]
                .map(String::from)
                .to_vec(),
            "--discover-ms = 1 must be in 10..=60000".into(),
        ),
        (
            ["bridge", "--prefix", "bad/run"].map(String::from).to_vec(),
            "must be 1-64 characters".into(),
        ),
        (
            vec![
                "launch".into(),
                scout().display().to_string(),
                "--remote".into(),
                "axle3".into(),
            ],
            "--remote axle3: the config has 2 axles (axle1-axle2)".into(),
        ),
        (
            vec![
                "launch".into(),
                scout().display().to_string(),
                "--remote".into(),
                "plant".into(),
            ],
            "must be kinematic or axleN".into(),
        ),
    ];
    for (args, expected) in cases {
        let out = cfmmr(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        let err = stderr(&out);
        assert!(
            err.contains(&expected),
            "{args:?}: expected {expected:?} in {err:?}"
        );
        assert!(stdout(&out).is_empty(), "{args:?}");
    }
}
