//! `cfmmr campaign` over the real binary: four shards as four processes at once merged back into
//! the unsharded report, the worst runs' reproduce lines executed by a shell, bad input, and the
//! SLURM and Kubernetes files of `deploy/`.

use crate::{cfmmr, json_field_text, root, scout, scratch, shared_machine, stderr, stdout, write};
use serde_json::Value;
use std::process::{Command, Stdio};

/// The small campaign of these tests.
const SMALL: [&str; 4] = [
    "--set",
    "campaign.runs=24",
    "--set",
    "campaign.duration_s=5.0",
];

/// `campaign CONFIG <SMALL> <extra>` as arguments.
fn campaign_args(extra: &[&str]) -> Vec<String> {
    let mut args = vec!["campaign".to_owned(), scout().display().to_string()];
    args.extend(SMALL.iter().chain(extra).map(|s| (*s).to_owned()));
    args
}

/// Runs the binary, expects success, and returns its standard output.
fn ok(args: &[String]) -> String {
    let out = cfmmr(args);
    assert!(out.status.success(), "{args:?}: {}", stderr(&out));
    stdout(&out)
}

fn parse(text: &str) -> Value {
    match serde_json::from_str(text.trim()) {
        Ok(v) => v,
        Err(e) => panic!("not JSON ({e}): {text}"),
    }
}

/// The report without what depends on where and how it ran.
fn comparable(mut v: Value) -> Value {
    if let Some(o) = v.as_object_mut() {
        for key in [
            "wall_time_s",
            "runs_per_s",
            "plant_steps_per_s",
            "threads",
            "shard",
            "merged_files",
        ] {
            assert!(o.remove(key).is_some(), "{key} missing");
        }
    }
    v
}

#[test]
fn campaign_four_shard_processes_merge_into_the_unsharded_report() {
    let _machine = shared_machine();
    let dir = scratch("campaign-shards");
    let shards = dir.join("shards");
    if let Err(e) = std::fs::create_dir_all(&shards) {
        panic!("{e}");
    }
    // Four real processes at once, one per shard.
    let children: Vec<_> = (0..4)
        .map(|i| {
            let out = shards.join(format!("shard-{i}.json")).display().to_string();
            let args = campaign_args(&["--shard", &format!("{i}/4"), "--out", &out, "--json"]);
            let started = Command::new(env!("CARGO_BIN_EXE_cfmmr"))
                .args(&args)
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn();
            match started {
                Ok(c) => c,
                Err(e) => panic!("cannot start shard {i}: {e}"),
            }
        })
        .collect();
    for (i, child) in children.into_iter().enumerate() {
        let out = match child.wait_with_output() {
            Ok(o) => o,
            Err(e) => panic!("shard {i}: {e}"),
        };
        assert!(out.status.success(), "shard {i}: {}", stderr(&out));
        let v = parse(&stdout(&out));
        assert_eq!(v["runs"].as_u64(), Some(6), "shard {i}: {v}");
        assert_eq!(v["shard"]["index"].as_u64(), Some(i as u64), "{v}");
        assert_eq!(v["shard"]["count"].as_u64(), Some(4), "{v}");
    }
    let whole_text = ok(&campaign_args(&["--json"]));
    let merged_text = ok(&[
        "campaign".into(),
        "--merge".into(),
        shards.display().to_string(),
        "--json".into(),
    ]);
    let (whole, merged) = (parse(&whole_text), parse(&merged_text));
    assert_eq!(whole["runs"].as_u64(), Some(24), "{whole}");
    assert_eq!(merged["merged_files"].as_u64(), Some(4), "{merged}");
    assert_eq!(merged["shard"]["count"].as_u64(), Some(1), "{merged}");
    for key in [
        "converged_share",
        "final_error_m",
        "bound_violations",
        "saturated_share",
        "per_case",
        "worst",
        "seed",
        "config",
        "config_hash",
    ] {
        assert!(!whole[key].is_null(), "{key} missing in {whole}");
        // Printed bytes, not values re-parsed: the statistics agree bit for bit.
        assert_eq!(
            json_field_text(&whole_text, key),
            json_field_text(&merged_text, key),
            "{key}"
        );
    }
    assert_eq!(comparable(whole.clone()), comparable(merged));
    let worst = whole["worst"].as_array().map_or(0, Vec::len);
    assert_eq!(worst, 5, "{whole}");
    let cases = whole["per_case"].as_object().map_or(0, |o| o.len());
    assert_eq!(cases, 3, "{whole}");
    let per_case_runs: u64 = ["1", "2", "3"]
        .iter()
        .filter_map(|c| whole["per_case"][c]["runs"].as_u64())
        .sum();
    assert_eq!(per_case_runs, 24, "{whole}");
    // The whole campaign's own result file merges to the same report too.
    let file = dir.join("whole.json").display().to_string();
    ok(&campaign_args(&["--out", &file]));
    let again = ok(&["campaign".into(), "--merge".into(), file, "--json".into()]);
    assert_eq!(comparable(parse(&again)), comparable(whole));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn campaign_worst_runs_reproduce_lines_give_the_same_final_error() {
    let _machine = shared_machine();
    // A user's --set that changes the run (the target) must be in the reproduce line too.
    let args = campaign_args(&[
        "--set",
        "campaign.runs=8",
        "--set",
        "scenario.target=[0.8, 0.3, 0.2]",
        "--json",
    ]);
    let report = parse(&ok(&args));
    let worst = report["worst"].as_array().cloned().unwrap_or_default();
    assert_eq!(worst.len(), 5, "{report}");
    let bin_dir = std::path::Path::new(env!("CARGO_BIN_EXE_cfmmr"))
        .parent()
        .map(|p| p.display().to_string())
        .unwrap_or_default();
    let path = format!("{bin_dir}:{}", std::env::var("PATH").unwrap_or_default());
    for w in worst {
        let line = w["reproduce"].as_str().unwrap_or_default();
        assert!(line.starts_with("cfmmr simulate "), "{w}");
        // The line as a shell runs it: its quoting is part of what is tested.
        let out = match Command::new("sh")
            .arg("-c")
            .arg(format!("{line} --json"))
            .env("PATH", &path)
            .output()
        {
            Ok(o) => o,
            Err(e) => panic!("sh: {e}"),
        };
        assert!(out.status.success(), "{line}: {}", stderr(&out));
        let v = parse(&stdout(&out));
        let f = &v["final"];
        let (x, y) = (f["actual_x_m"].as_f64(), f["actual_y_m"].as_f64());
        let (Some(x), Some(y)) = (x, y) else {
            panic!("{line}: no final in {v}")
        };
        let error = w["error_m"].as_f64().unwrap_or(f64::NAN);
        assert_eq!(x.hypot(y).to_bits(), error.to_bits(), "{line}: {v}");
        assert_eq!(v["converged"], w["converged"], "{line}");
        assert_eq!(v["case"], w["case"], "{line}");
    }
}

/// The README's figure, the scout's default campaign (+-10 % mass and inertia, 0.5-2 times the
/// disturbances, any start 0.5-1.5 m away, Cases 1-3, 60 s), with its tails: at least 95 % of
/// its 256 runs converge, judged whole (every one did on seeds 11-13), at least 90 % in every
/// Case, the worst ends within 5 cm, no axle is asked to reverse, no frame leaves its model's
/// range, under 5 % of steps have an axle's reference out of bounds and under 1 % of axle steps
/// a saturated torque (the paper's law, for the record: 91-96 % converged, worst 13-118 cm,
/// 20 % of steps out of bounds; docs/results.md).
#[test]
fn campaign_of_the_scout_converges_with_its_tails_held() {
    let _machine = shared_machine();
    let args = ["campaign", &scout().display().to_string(), "--json"].map(str::to_owned);
    let report = parse(&ok(&args));
    assert_eq!(report["runs"], 256, "{report}");
    assert!(
        report["converged_share"]
            .as_f64()
            .is_some_and(|s| s >= 0.95),
        "{report}"
    );
    assert!(
        report["final_error_m"]["max"]
            .as_f64()
            .is_some_and(|e| e < 0.05),
        "{report}"
    );
    assert_eq!(report["runs_with_reversing_axle"], 0, "{report}");
    assert_eq!(report["runs_with_frame_out_of_range"], 0, "{report}");
    let out_of_bounds = report["bound_violations"].as_f64().unwrap_or(f64::NAN)
        / report["plant_steps"].as_f64().unwrap_or(f64::NAN);
    assert!(out_of_bounds < 0.05, "{out_of_bounds}: {report}");
    assert!(
        report["saturated_share"].as_f64().is_some_and(|s| s < 0.01),
        "{report}"
    );
    for case in ["1", "2", "3"] {
        let share = report["per_case"][case]["converged_share"]
            .as_f64()
            .unwrap_or(0.0);
        assert!(share >= 0.9, "Case {case} converged {share}: {report}");
    }
}

/// `configs/campaign-trains.toml`: 256 trains of 3 to 16 axles with the realistic profile's
/// encoders and twice them, from starts all around, in every Case: at least 95 % converge,
/// judged whole, and no axle's reference leaves its bounds.
#[test]
fn campaign_of_trains_with_noisy_encoders_converges_in_95_percent() {
    let _machine = shared_machine();
    let config = root().join("configs/campaign-trains.toml");
    let args = ["campaign", &config.display().to_string(), "--json"].map(str::to_owned);
    let report = parse(&ok(&args));
    assert_eq!(report["runs"], 256, "{report}");
    assert!(
        report["converged_share"]
            .as_f64()
            .is_some_and(|s| s >= 0.95),
        "{report}"
    );
    assert_eq!(report["bound_violations"], 0, "{report}");
    assert_eq!(report["runs_with_reversing_axle"], 0, "{report}");
    let lengths = report["per_n_axles"].as_object().map_or(0, |m| m.len());
    assert_eq!(lengths, 6, "every train length ran: {report}");
    for case in ["1", "2", "3"] {
        let share = report["per_case"][case]["converged_share"]
            .as_f64()
            .unwrap_or(0.0);
        assert!(share >= 0.9, "Case {case} converged {share}: {report}");
    }
}

/// `configs/campaign-realistic.toml`: 256 scouts with the realistic profile's sensing, odometry
/// errors, traction and disturbances, and a pose fix, in Cases 1 and 3: at least 95 % converge.
#[test]
fn campaign_of_the_realistic_scout_converges_in_95_percent() {
    let _machine = shared_machine();
    let config = root().join("configs/campaign-realistic.toml");
    let args = ["campaign", &config.display().to_string(), "--json"].map(str::to_owned);
    let report = parse(&ok(&args));
    assert_eq!(report["runs"], 256, "{report}");
    assert!(
        report["converged_share"]
            .as_f64()
            .is_some_and(|s| s >= 0.95),
        "{report}"
    );
    assert_eq!(report["runs_with_reversing_axle"], 0, "{report}");
}

/// Runs `args`, expects exit status 2 and one line on standard error holding `expected`.
fn refused(args: &[String], env_clear: bool, expected: &str) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_cfmmr"));
    cmd.args(args);
    if env_clear {
        for var in [
            "SLURM_ARRAY_TASK_ID",
            "SLURM_ARRAY_TASK_COUNT",
            "SLURM_ARRAY_TASK_MIN",
            "JOB_COMPLETION_INDEX",
            "CFMMR_SHARD_COUNT",
        ] {
            cmd.env_remove(var);
        }
    }
    let out = match cmd.output() {
        Ok(o) => o,
        Err(e) => panic!("{e}"),
    };
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
    assert!(
        err.contains(expected),
        "{args:?}: expected {expected:?} in {err:?}"
    );
    assert!(!err.contains("panicked"), "{err}");
    assert!(stdout(&out).is_empty(), "{args:?}");
}

#[test]
fn campaign_bad_input_exits_2_with_one_line_naming_it() {
    let _machine = shared_machine();
    let dir = scratch("campaign-bad");
    let tiny = |extra: &[&str]| {
        let mut a = campaign_args(&[
            "--set",
            "campaign.runs=2",
            "--set",
            "campaign.duration_s=1.0",
        ]);
        a.extend(extra.iter().map(|s| (*s).to_owned()));
        a
    };
    for (extra, expected) in [
        (
            &["--set", "campaign.mass_scale=[1.2, 1.1]"][..],
            "campaign.mass_scale = [1.2, 1.1] must be [lo, hi] with 0 < lo <= hi",
        ),
        (
            &["--set", "campaign.cases=[4]"][..],
            "campaign.cases = [4] must be",
        ),
        (
            &["--shard", "4/4"][..],
            "--shard 4/4: I = 4 must be below N = 4",
        ),
        (&["--shard", "x"][..], "--shard x: must be I/N"),
        (
            &["--shard", "2/3"][..],
            "--shard 2/3: a campaign of 2 runs has no run for shard 2",
        ),
        (&["--runs", "0"][..], "--runs 0 must be in [1, 10000000]"),
        (
            &["--out", "/nonexistent/dir/r.json"][..],
            "--out /nonexistent/dir/r.json",
        ),
        (
            &["--set", "campaign.mass_scale=[0.01, 0.01]"][..],
            "campaign run 0 is refused: plant.substeps",
        ),
    ] {
        refused(&tiny(extra), false, expected);
    }
    refused(
        &tiny(&["--shard", "auto"]),
        true,
        "--shard auto: neither SLURM_ARRAY_TASK_ID",
    );
    // Result files to merge: two shards of one campaign, one of another seed, a simulate report.
    let shard = |i: u32, seed: &str| {
        let file = dir.join(format!("s{i}-{seed}.json")).display().to_string();
        let seed = format!("campaign.seed={seed}");
        ok(&tiny(&[
            "--set",
            &seed,
            "--shard",
            &format!("{i}/2"),
            "--out",
            &file,
        ]));
        file
    };
    let (a, b, other) = (shard(0, "1"), shard(1, "1"), shard(1, "2"));
    let simulate = ok(&[
        "simulate".into(),
        scout().display().to_string(),
        "--json".into(),
    ]);
    let not_shard = write(&dir, "simulate.json", &simulate)
        .display()
        .to_string();
    let empty = dir.join("empty");
    if let Err(e) = std::fs::create_dir_all(&empty) {
        panic!("{e}");
    }
    let merge = |files: &[&str]| {
        let mut v = vec!["campaign".to_owned(), "--merge".to_owned()];
        v.extend(files.iter().map(|s| (*s).to_owned()));
        v
    };
    ok(&merge(&[&a, &b]));
    for (files, expected) in [
        (
            vec![a.as_str(), other.as_str()],
            format!("{other}: seed 2 differs from {a}'s 1: shards of different campaigns"),
        ),
        (
            vec![a.as_str(), not_shard.as_str()],
            format!("{not_shard} is not a cfmmr campaign result file"),
        ),
        (vec![a.as_str()], "a shard file is missing".to_owned()),
        (
            vec![a.as_str(), b.as_str(), b.as_str()],
            format!("{b}: run 1 is also in {b}"),
        ),
        (
            vec![empty.to_str().unwrap_or_default()],
            format!("--merge {}: no *.json file in it", empty.display()),
        ),
        (
            vec!["/nonexistent/r.json"],
            "cannot read /nonexistent/r.json".to_owned(),
        ),
    ] {
        refused(&merge(&files), false, &expected);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn campaign_deploy_files_are_valid_and_the_slurm_script_runs_a_shard() {
    let _machine = shared_machine();
    let script = root().join("deploy/slurm-campaign.sh");
    let checked = Command::new("bash").arg("-n").arg(&script).output();
    assert!(
        checked.as_ref().is_ok_and(|o| o.status.success()),
        "bash -n {}: {checked:?}",
        script.display()
    );
    let text = std::fs::read_to_string(&script).unwrap_or_default();
    for needle in [
        "#SBATCH --array=0-",
        "campaign \"$CONFIG\" --shard auto --out \"results/shard-$SLURM_ARRAY_TASK_ID.json\"",
        "--merge results",
    ] {
        assert!(
            text.contains(needle),
            "{needle:?} not in {}",
            script.display()
        );
    }
    // The script as SLURM would run array task 1 of --array=1-3: shard 0 of 3.
    let dir = scratch("campaign-slurm");
    let out = Command::new("bash")
        .arg(&script)
        .args([
            "--set",
            "campaign.runs=3",
            "--set",
            "campaign.duration_s=1.0",
        ])
        .current_dir(&dir)
        .env("CONFIG", scout())
        .env("CFMMR", env!("CARGO_BIN_EXE_cfmmr"))
        .env("SLURM_ARRAY_TASK_ID", "1")
        .env("SLURM_ARRAY_TASK_MIN", "1")
        .env("SLURM_ARRAY_TASK_COUNT", "3")
        .env_remove("SLURM_ARRAY_TASK_STEP")
        .output();
    let out = match out {
        Ok(o) => o,
        Err(e) => panic!("bash: {e}"),
    };
    assert!(out.status.success(), "{}", stderr(&out));
    let result = std::fs::read_to_string(dir.join("results/shard-1.json")).unwrap_or_default();
    let v = parse(&result);
    assert_eq!(
        v["shard"],
        serde_json::json!({"index": 0, "count": 3}),
        "{v}"
    );
    assert_eq!(v["records"].as_array().map(Vec::len), Some(1), "{v}");
    let _ = std::fs::remove_dir_all(&dir);
    check_k8s_job(&root().join("deploy/k8s-campaign.yaml"));
}

/// The Kubernetes Job: parsed as YAML when python3 has PyYAML, and its structure checked.
fn check_k8s_job(path: &std::path::Path) {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    for needle in [
        "apiVersion: batch/v1",
        "kind: Job",
        "completionMode: Indexed",
        "completions: 16",
        "parallelism: 16",
        "name: CFMMR_SHARD_COUNT",
        "value: \"16\"",
        "--shard auto",
        "volumeMounts:",
        "mountPath: /results",
        "/results/shard-${JOB_COMPLETION_INDEX}.json",
    ] {
        assert!(
            text.contains(needle),
            "{needle:?} not in {}",
            path.display()
        );
    }
    assert!(!text.contains('\t'), "YAML takes no tabs");
    let has_yaml = Command::new("python3")
        .args(["-c", "import yaml"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_yaml {
        eprintln!(
            "python3 with PyYAML not found: {} checked by its text",
            path.display()
        );
        return;
    }
    let program = "import json, sys, yaml\n\
        docs = [d for d in yaml.safe_load_all(open(sys.argv[1])) if d]\n\
        print(json.dumps(docs))";
    let out = Command::new("python3")
        .args(["-c", program])
        .arg(path)
        .output();
    let out = match out {
        Ok(o) if o.status.success() => o,
        other => panic!("{} does not parse as YAML: {other:?}", path.display()),
    };
    let docs = parse(&stdout(&out));
    let job = docs
        .as_array()
        .and_then(|d| d.iter().find(|d| d["kind"] == "Job"))
        .cloned()
        .unwrap_or(Value::Null);
    assert_eq!(job["apiVersion"], "batch/v1", "{job}");
    let spec = &job["spec"];
    assert_eq!(spec["completionMode"], "Indexed", "{spec}");
    let completions = spec["completions"].as_u64().unwrap_or(0);
    assert!(
        completions >= 1 && spec["parallelism"].as_u64() >= Some(1),
        "{spec}"
    );
    let pod = &spec["template"]["spec"];
    let container = &pod["containers"][0];
    let count = container["env"]
        .as_array()
        .and_then(|e| e.iter().find(|v| v["name"] == "CFMMR_SHARD_COUNT"))
        .map(|v| v["value"].clone());
    assert_eq!(
        count,
        Some(Value::String(completions.to_string())),
        "{container}"
    );
    let mount = &container["volumeMounts"][0];
    let volume = pod["volumes"]
        .as_array()
        .and_then(|v| v.iter().find(|v| v["name"] == mount["name"]));
    assert!(volume.is_some(), "the results mount has no volume: {pod}");
}

/// `--out FILE` also draws the final error's CDF per Case and the map of start poses, PNG and
/// SVG, beside FILE; the human summary names them.
#[test]
fn campaign_out_draws_the_error_cdf_and_the_start_map() {
    let dir = scratch("campaign-plots");
    let file = dir.join("c.json").display().to_string();
    let text = ok(&campaign_args(&["--out", &file]));
    for stem in ["c-cdf", "c-starts"] {
        let png = dir.join(format!("{stem}.png"));
        let svg = dir.join(format!("{stem}.svg"));
        let bytes = std::fs::read(&png).unwrap_or_default();
        assert!(
            bytes.starts_with(b"\x89PNG") && bytes.len() > 10_000,
            "{}",
            png.display()
        );
        let svg_text = std::fs::read_to_string(&svg).unwrap_or_default();
        assert!(
            svg_text.contains("<svg") && svg_text.contains("Case 1") || stem == "c-starts",
            "{}",
            svg.display()
        );
        assert!(text.contains(&png.display().to_string()), "{text}");
    }
    let starts = std::fs::read_to_string(dir.join("c-starts.svg")).unwrap_or_default();
    assert!(starts.contains("converged ("), "the legend counts the runs");
    let _ = std::fs::remove_dir_all(&dir);
}
