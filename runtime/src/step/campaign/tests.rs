//! The campaign's draws, statistics, shards and merge, and a run re-run from its overrides.

use super::draw::splitmix64;
use super::report::{ErrorPercentiles, reproduce_line};
use super::*;
use crate::config::CampaignConfig;

const SCOUT: &str = include_str!("../../../../configs/scout.toml");

fn sets(s: &[&str]) -> Vec<String> {
    s.iter().map(|s| (*s).to_owned()).collect()
}

fn scout(s: &[&str]) -> Config {
    match Config::from_toml_str(SCOUT, "configs/scout.toml", &sets(s)) {
        Ok(c) => c,
        Err(e) => panic!("{s:?}: {e}"),
    }
}

fn refused(s: &[&str]) -> String {
    match Config::from_toml_str(SCOUT, "configs/scout.toml", &sets(s)) {
        Ok(_) => panic!("{s:?} accepted"),
        Err(e) => e.to_string(),
    }
}

fn no_progress(_: usize, _: usize) {}

#[test]
fn campaign_splitmix64_matches_the_reference_vector() {
    // SplitMix64 from state 0: its first output (Vigna's reference implementation).
    assert_eq!(splitmix64(0), 0xE220_A839_7B1D_CDAF);
    assert_ne!(run_seed(1, 0), run_seed(1, 1));
    assert_ne!(run_seed(1, 0), run_seed(2, 0));
}

#[test]
fn campaign_draws_are_a_function_of_seed_and_index_within_the_ranges() {
    let c = scout(&[]);
    let again = scout(&[]);
    let other_seed = scout(&["campaign.seed=2"]);
    let k = &c.campaign;
    let within = |v: f64, [lo, hi]: [f64; 2]| lo <= v && v <= hi;
    let mut cases = [0u32; 4];
    for run in 0..300 {
        let d = RunDraw::new(&c, run);
        assert_eq!(d, RunDraw::new(&again, run), "run {run}");
        assert_ne!(d, RunDraw::new(&other_seed, run), "run {run}");
        assert_ne!(d, RunDraw::new(&c, run + 1), "run {run}");
        assert!(within(d.mass_scale, k.mass_scale), "{d:?}");
        assert!(within(d.inertia_scale, k.inertia_scale), "{d:?}");
        assert!(within(d.wheel_radius_scale, k.wheel_radius_scale), "{d:?}");
        assert!(within(d.half_track_scale, k.half_track_scale), "{d:?}");
        assert!(within(d.disturbance_scale, k.disturbance_scale), "{d:?}");
        assert!(within(d.start_distance_m, k.start_distance_m), "{d:?}");
        assert!(within(d.start_bearing_rad, k.start_bearing_rad), "{d:?}");
        assert!(within(d.start_heading_rad, k.start_heading_rad), "{d:?}");
        assert!(d.disturbance_seed < 1 << 63, "{d:?}");
        cases[usize::from(d.case)] += 1;
        let [x, y, _] = d.start(&c);
        let dist = (x - 1.0).hypot(y - 0.5);
        assert!((dist - d.start_distance_m).abs() < 1e-12, "{d:?}");
    }
    assert_eq!(cases[0], 0);
    assert!(cases[1..].iter().all(|&n| n > 60), "{cases:?}");
    // A one-case list and a zero-width range draw exactly that.
    let fixed = scout(&["campaign.cases=[2]", "campaign.mass_scale=[1.05, 1.05]"]);
    for run in 0..50 {
        let d = RunDraw::new(&fixed, run);
        assert_eq!((d.case, d.mass_scale), (2, 1.05), "{d:?}");
    }
}

/// The sensors, traction, tyres and train length are drawn only where `[campaign]` gives their
/// range: then each run sets them (and only them beside the rest), with the other draws as
/// they were; left out, the base config's values hold and no override is added.
#[test]
fn campaign_sensor_tyre_and_train_draws_join_only_where_given() {
    let plain = scout(&[]);
    let given = scout(&[
        "campaign.n_axles=[3, 4]",
        "campaign.encoder_noise_counts=[0.0, 10.0]",
        "campaign.encoder_miss_rate=[0.0, 0.1]",
        "campaign.friction_coefficient=[0.5, 1.0]",
        "campaign.tyre_scale=[0.99, 1.01]",
    ]);
    let mut lengths = [0; 2];
    for run in 0..200 {
        let (a, b) = (RunDraw::new(&plain, run), RunDraw::new(&given, run));
        assert_eq!(
            (a.mass_scale, a.case, a.disturbance_seed),
            (b.mass_scale, b.case, b.disturbance_seed)
        );
        assert_eq!(
            a.overrides(&plain),
            RunDraw::new(&plain, run).overrides(&plain)
        );
        assert!(
            a.overrides(&plain)
                .iter()
                .all(|s| !s.starts_with("sensors.") && !s.starts_with("robot.n_axles"))
        );
        let n = b.n_axles.unwrap_or(0);
        lengths[usize::from(n == 4)] += 1;
        assert!(n == 3 || n == 4, "{b:?}");
        let noise = b.encoder_noise_counts.unwrap_or(f64::NAN);
        let miss = b.encoder_miss_rate.unwrap_or(f64::NAN);
        let mu = b.friction_coefficient.unwrap_or(f64::NAN);
        let [l, r] = b.tyre_scale.unwrap_or([f64::NAN; 2]);
        assert!(
            (0.0..10.0).contains(&noise) && (0.0..0.1).contains(&miss),
            "{b:?}"
        );
        assert!(
            (0.5..1.0).contains(&mu) && (0.99..1.01).contains(&l) && (0.99..1.01).contains(&r),
            "{b:?}"
        );
        assert_ne!(l, r, "each wheel its own");
        let sets = b.overrides(&given);
        let tail = &sets[sets.len() - 5..];
        assert_eq!(
            tail,
            [
                format!("robot.n_axles={n}"),
                format!("sensors.encoder_noise_counts={noise:?}"),
                format!("sensors.encoder_miss_rate={miss:?}"),
                format!("slip.friction_coefficient={mu:?}"),
                format!("robot.wheel_radius_scale=[{l:?}, {r:?}]"),
            ]
        );
    }
    assert!(lengths.iter().all(|&k| k > 70), "{lengths:?}");
}

#[test]
fn campaign_draws_are_pinned() {
    // The draws of run 0 of the default campaign: identical on every machine (a change of the
    // generator, the mixing or the order of the draws changes them). They depend on
    // `[campaign]` and the target only, not on the robot.
    let c = Config::default();
    let d = RunDraw::new(&c, 0);
    assert_eq!(d, PINNED_RUN_0);
    // Its overrides: the plant's scaled values, the disturbance bounds and the scenario.
    let r = &c.robot;
    let expected = [
        format!("robot.mass_kg={:?}", r.mass_kg * d.mass_scale),
        format!("robot.inertia_kgm2={:?}", r.inertia_kgm2 * d.inertia_scale),
        format!(
            "robot.wheel_radius_m={:?}",
            r.wheel_radius_m * d.wheel_radius_scale
        ),
        format!(
            "robot.half_track_m={:?}",
            r.half_track_m * d.half_track_scale
        ),
        // The controllers keep the nominal robot: the mismatch.
        format!("model.mass_kg={:?}", r.mass_kg),
        format!("model.inertia_kgm2={:?}", r.inertia_kgm2),
        format!("model.wheel_radius_m={:?}", r.wheel_radius_m),
        format!("model.half_track_m={:?}", r.half_track_m),
        format!(
            "disturbance.force_max_n={:?}",
            c.disturbance.force_max_n * d.disturbance_scale
        ),
        format!(
            "disturbance.torque_max_nm={:?}",
            c.disturbance.torque_max_nm * d.disturbance_scale
        ),
        "scenario.start=[1.8239833540926025, 0.5991674877382999, 2.453349985695712]".to_owned(),
        "scenario.case=1".to_owned(),
        "scenario.seed=1816052243386550209".to_owned(),
        "scenario.duration_s=60.0".to_owned(),
    ];
    assert_eq!(d.overrides(&c), expected);
    // A base that believes otherwise passes its own belief on.
    let mut believes = c.clone();
    believes.model.mass_kg = Some(2.5);
    assert_eq!(model_overrides(&believes)[0], "model.mass_kg=2.5");
}

const PINNED_RUN_0: RunDraw = RunDraw {
    mass_scale: 1.0314825798953153,
    inertia_scale: 0.9923214713934793,
    // [1, 1] by default: drawn (the generator moves on) but always 1.
    wheel_radius_scale: 1.0,
    half_track_scale: 1.0,
    disturbance_scale: 0.6498697859045739,
    start_distance_m: 0.829929369552627,
    start_bearing_rad: 0.11977524850469257,
    start_heading_rad: 2.453349985695712,
    case: 1,
    disturbance_seed: 1_816_052_243_386_550_209,
    n_axles: None,
    encoder_noise_counts: None,
    encoder_miss_rate: None,
    friction_coefficient: None,
    tyre_scale: None,
};

#[test]
fn campaign_target_frame_bearing_and_world_heading() {
    let c = scout(&[
        "scenario.target=[2.0, -1.0, 1.5707963267948966]",
        "campaign.start_distance_m=[1.0, 1.0]",
        "campaign.start_bearing_rad=[0.0, 0.0]",
        "campaign.start_heading_rad=[0.25, 0.25]",
    ]);
    let [x, y, h] = RunDraw::new(&c, 7).start(&c);
    // Bearing 0 from a target facing +y: one metre ahead of it along +y.
    assert!(
        (x - 2.0).abs() < 1e-12 && (y - 0.0).abs() < 1e-12,
        "{x} {y}"
    );
    assert_eq!(h, 0.25);
}

#[test]
fn campaign_run_configs_from_the_overrides_equal_the_reproduce_lines_configs() {
    let user = sets(&["scenario.target=[0.7, -0.2, 0.4]", "campaign.seed=9"]);
    let base = match Config::from_toml_str(SCOUT, "scout.toml", &user) {
        Ok(c) => c,
        Err(e) => panic!("{e}"),
    };
    let base_toml = base.to_toml().unwrap_or_default();
    let reloaded = Config::from_toml_str(&base_toml, "base", &[]).ok();
    assert_eq!(reloaded.as_ref(), Some(&base), "to_toml loads back");
    for run in 0..100 {
        let o = RunDraw::new(&base, run).overrides(&base);
        let ours = super::run_config(&base_toml, run, &o).map(|c| c.to_toml().ok());
        let all: Vec<String> = user.iter().chain(&o).cloned().collect();
        let line = Config::from_toml_str(SCOUT, "scout.toml", &all).map(|c| c.to_toml().ok());
        match (ours, line) {
            (Ok(a), Ok(b)) => assert_eq!(a, b, "run {run}"),
            (a, b) => panic!("run {run}: {a:?} {b:?}"),
        }
    }
}

#[test]
fn campaign_run_rerun_from_its_reproduce_sets_gives_the_identical_final() {
    let user = sets(&[
        "campaign.duration_s=8.0",
        "campaign.runs=5",
        "scenario.target=[0.7, -0.2, 0.4]",
    ]);
    let base = match Config::from_toml_str(SCOUT, "scout.toml", &user) {
        Ok(c) => c,
        Err(e) => panic!("{e}"),
    };
    // Run 3 in-process, as the campaign runs it (shard 3/5 holds it alone).
    let result = match run_campaign(
        &base,
        "configs/scout.toml",
        &user,
        Shard { index: 3, count: 5 },
        &no_progress,
    ) {
        Ok(r) => r,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(result.records.len(), 1);
    let rec = &result.records[0];
    assert_eq!(rec.run, 3);
    let base_toml = base.to_toml().unwrap_or_default();
    let ours = super::run_config(&base_toml, 3, &rec.overrides)
        .and_then(|c| simulate(&c))
        .map(|r| r.summary.final_errors);
    // The same run as its reproduce line loads it: the file's text, the user's sets, its own.
    let all: Vec<String> = user.iter().chain(&rec.overrides).cloned().collect();
    let again = Config::from_toml_str(SCOUT, "configs/scout.toml", &all)
        .and_then(|c| simulate(&c))
        .map(|r| r.summary.final_errors);
    let (ours, again) = match (ours, again) {
        (Ok(a), Ok(b)) => (a, b),
        (a, b) => panic!("{a:?} {b:?}"),
    };
    let text = |f| serde_json::to_string(&f).unwrap_or_default();
    assert!(text(ours).contains("actual_x_m"));
    assert_eq!(text(ours), text(again));
    assert_eq!(
        rec.final_error_m.to_bits(),
        again.actual_x_m.hypot(again.actual_y_m).to_bits()
    );
    let line = result.campaign.reproduce(rec);
    assert!(
        line.starts_with("cfmmr simulate configs/scout.toml --set campaign.duration_s=8.0 "),
        "{line}"
    );
    assert!(line.contains(" --set 'scenario.start=["), "{line}");
}

#[test]
fn campaign_records_do_not_depend_on_threads_or_shards() {
    let base = |threads: &str| {
        scout(&[
            "campaign.runs=4",
            "campaign.duration_s=1.5",
            "campaign.cases=[1, 3]",
            threads,
        ])
    };
    let run = |c: &Config, shard| match run_campaign(c, "x.toml", &[], shard, &no_progress) {
        Ok(r) => r,
        Err(e) => panic!("{e}"),
    };
    let one = run(&base("campaign.threads=1"), Shard::WHOLE);
    let two = run(&base("campaign.threads=2"), Shard::WHOLE);
    assert_eq!(one.records, two.records);
    assert_eq!(one.campaign.config_hash, two.campaign.config_hash);
    assert_eq!(one.records.len(), 4);
    assert!(
        one.records
            .iter()
            .all(|r| r.plant_steps == 1500 && r.axle_steps == 3000)
    );
    let halves: Vec<(String, CampaignResult)> = (0..2)
        .map(|i| {
            let shard = Shard { index: i, count: 2 };
            (format!("s{i}"), run(&base("campaign.threads=1"), shard))
        })
        .collect();
    assert_eq!(halves[1].1.records[0].run, 1);
    let merged = match merge(halves) {
        Ok(m) => m,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(merged.records, one.records);
    let (mut a, mut b) = (merged.report(), one.report());
    for r in [&mut a, &mut b] {
        (r.wall_time_s, r.runs_per_s, r.plant_steps_per_s) = (0.0, 0.0, 0.0);
        (r.threads, r.merged_files) = (0, 0);
    }
    assert_eq!(a, b);
}

#[test]
fn campaign_refuses_empty_shards_and_draws_the_robot_cannot_take() {
    let c = scout(&["campaign.runs=3"]);
    let err = run_campaign(&c, "x", &[], Shard { index: 3, count: 4 }, &no_progress);
    let msg = err.map(|_| ()).map_err(|e| e.to_string());
    assert!(
        msg.as_ref()
            .is_err_and(|m| m.starts_with("--shard 3/4: a campaign of 3 runs")),
        "{msg:?}"
    );
    // A mass of 0.02 kg makes the plant too stiff for one RK4 substep: every run is refused.
    let c = scout(&["campaign.runs=3", "campaign.mass_scale=[0.01, 0.01]"]);
    let msg = run_campaign(&c, "x", &[], Shard::WHOLE, &no_progress)
        .map(|_| ())
        .map_err(|e| e.to_string());
    assert!(
        msg.as_ref().is_err_and(
            |m| m.starts_with("campaign run 0 is refused: plant.substeps")
                && m.contains("robot.mass_kg=0.02")
                && !m.contains('\n')
        ),
        "{msg:?}"
    );
}

#[test]
fn campaign_in_parallel_keeps_order_and_returns_the_lowest_failure() {
    for threads in [1, 2, 4, 8] {
        let ok: Result<Vec<usize>, ()> = super::in_parallel(50, threads, |i| Ok(i * i));
        assert_eq!(ok, Ok((0..50).map(|i| i * i).collect::<Vec<_>>()));
        let err = super::in_parallel(
            50,
            threads,
            |i| {
                if i == 31 || i == 17 { Err(i) } else { Ok(i) }
            },
        );
        assert_eq!(err, Err(17), "{threads} threads");
    }
}

#[test]
fn campaign_percentiles_are_nearest_rank() {
    let ten: Vec<f64> = (1..=10).map(f64::from).collect();
    assert_eq!(nearest_rank(&ten, 50), 5.0);
    assert_eq!(nearest_rank(&ten, 90), 9.0);
    assert_eq!(nearest_rank(&ten, 99), 10.0);
    assert_eq!(nearest_rank(&ten, 100), 10.0);
    assert_eq!(nearest_rank(&ten, 1), 1.0);
    assert_eq!(nearest_rank(&[4.0], 50), 4.0);
    assert!(nearest_rank(&[], 50).is_nan());
    let hundred: Vec<f64> = (1..=100).map(f64::from).collect();
    assert_eq!(nearest_rank(&hundred, 99), 99.0);
    assert_eq!(nearest_rank(&hundred, 50), 50.0);
    let mut shuffled = vec![0.3, 0.1, 0.5, 0.2, 0.4];
    let p = ErrorPercentiles::of(&mut shuffled);
    assert_eq!((p.p50, p.p90, p.p99, p.max), (0.3, 0.5, 0.5, 0.5));
}

#[test]
fn campaign_shell_quoting_and_reproduce_line() {
    assert_eq!(shell_quote("scenario.case=2"), "scenario.case=2");
    assert_eq!(shell_quote("configs/scout.toml"), "configs/scout.toml");
    assert_eq!(shell_quote("a b"), "'a b'");
    assert_eq!(shell_quote("[1.0, 2.0]"), "'[1.0, 2.0]'");
    assert_eq!(shell_quote("it's"), r"'it'\''s'");
    assert_eq!(shell_quote(""), "''");
    assert_eq!(shell_quote("$HOME"), "'$HOME'");
    assert_eq!(
        reproduce_line("my dir/c.toml", &sets(&["scenario.case=3", "x=[1, 2]"])),
        "cfmmr simulate 'my dir/c.toml' --set scenario.case=3 --set 'x=[1, 2]'"
    );
}

#[test]
fn campaign_shards_parse_and_partition_the_runs() {
    assert_eq!(Shard::parse("0/4"), Ok(Shard { index: 0, count: 4 }));
    assert_eq!(Shard::parse("3/4"), Ok(Shard { index: 3, count: 4 }));
    for (arg, expected) in [
        ("4/4", "--shard 4/4: I = 4 must be below N = 4 (0 <= I < N)"),
        ("0/0", "--shard 0/0: N must be at least 1"),
        ("x", "--shard x: must be I/N"),
        ("-1/4", "--shard -1/4: must be I/N"),
        ("1/", "--shard 1/: must be I/N"),
        (" 1/4", "--shard  1/4: must be I/N"),
        (
            "1/99999999999",
            "--shard 1/99999999999: 99999999999 is larger",
        ),
    ] {
        let msg = Shard::parse(arg).map_err(|e| e.to_string());
        assert!(
            msg.as_ref().is_err_and(|m| m.starts_with(expected)),
            "{arg}: {msg:?}"
        );
    }
    for count in 1..=7 {
        let mut seen = vec![0u32; 23];
        for index in 0..count {
            let s = Shard { index, count };
            for run in s.runs(23) {
                assert!(s.holds(run));
                seen[run as usize] += 1;
            }
        }
        assert!(seen.iter().all(|&n| n == 1), "{count}: {seen:?}");
    }
}

#[test]
fn campaign_shard_auto_reads_slurm_and_kubernetes() {
    let env = |vars: &'static [(&'static str, &'static str)]| {
        move |k: &str| {
            vars.iter()
                .find(|(name, _)| *name == k)
                .map(|(_, v)| (*v).to_owned())
        }
    };
    let shard = |index, count| Ok(Shard { index, count });
    // A SLURM array --array=4-6: ids 4, 5, 6, min 4.
    let slurm = env(&[
        ("SLURM_ARRAY_TASK_ID", "5"),
        ("SLURM_ARRAY_TASK_MIN", "4"),
        ("SLURM_ARRAY_TASK_COUNT", "3"),
    ]);
    assert_eq!(Shard::from_env(slurm), shard(1, 3));
    let stepped = env(&[
        ("SLURM_ARRAY_TASK_ID", "6"),
        ("SLURM_ARRAY_TASK_MIN", "0"),
        ("SLURM_ARRAY_TASK_STEP", "2"),
        ("SLURM_ARRAY_TASK_COUNT", "4"),
    ]);
    assert_eq!(Shard::from_env(stepped), shard(3, 4));
    let k8s = env(&[("JOB_COMPLETION_INDEX", "2"), ("CFMMR_SHARD_COUNT", "8")]);
    assert_eq!(Shard::from_env(k8s), shard(2, 8));
    let both = env(&[
        ("JOB_COMPLETION_INDEX", "2"),
        ("CFMMR_SHARD_COUNT", "8"),
        ("SLURM_ARRAY_TASK_ID", "0"),
        ("SLURM_ARRAY_TASK_COUNT", "2"),
    ]);
    assert_eq!(Shard::from_env(both), shard(0, 2));
    let cases: [(&'static [(&'static str, &'static str)], &str); 6] = [
        (&[], "--shard auto: neither SLURM_ARRAY_TASK_ID"),
        (
            &[("SLURM_ARRAY_TASK_ID", "1")],
            "--shard auto: SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not",
        ),
        (
            &[("JOB_COMPLETION_INDEX", "1")],
            "--shard auto: JOB_COMPLETION_INDEX is set but CFMMR_SHARD_COUNT is not (Kubernetes",
        ),
        (
            &[("JOB_COMPLETION_INDEX", "one"), ("CFMMR_SHARD_COUNT", "2")],
            "--shard auto: JOB_COMPLETION_INDEX = \"one\" is not a whole number",
        ),
        (
            &[("JOB_COMPLETION_INDEX", "2"), ("CFMMR_SHARD_COUNT", "2")],
            "--shard auto (JOB_COMPLETION_INDEX = 2, CFMMR_SHARD_COUNT = 2): I = 2 must be below N = 2",
        ),
        (
            &[
                ("SLURM_ARRAY_TASK_ID", "3"),
                ("SLURM_ARRAY_TASK_MIN", "4"),
                ("SLURM_ARRAY_TASK_COUNT", "2"),
            ],
            "--shard auto: SLURM_ARRAY_TASK_ID = 3 is not in the range",
        ),
    ];
    for (vars, expected) in cases {
        let msg = Shard::from_env(env(vars)).map_err(|e| e.to_string());
        assert!(
            msg.as_ref().is_err_and(|m| m.starts_with(expected)),
            "{vars:?}: {msg:?}"
        );
    }
}

#[test]
fn campaign_config_refusals_name_the_key_and_range() {
    assert_eq!(scout(&[]).campaign, CampaignConfig::default());
    for (set, expected) in [
        (
            "campaign.mass_scale=[1.2, 1.1]",
            "campaign.mass_scale = [1.2, 1.1] must be [lo, hi] with 0 < lo <= hi, finite",
        ),
        (
            "campaign.inertia_scale=[0.0, 1.1]",
            "campaign.inertia_scale = [0.0, 1.1]",
        ),
        (
            "campaign.disturbance_scale=[1.0, inf]",
            "campaign.disturbance_scale = [1.0, inf]",
        ),
        (
            "campaign.wheel_radius_scale=[1.0]",
            "campaign.wheel_radius_scale",
        ),
        (
            "campaign.start_distance_m=[-1.0, 1.0]",
            "campaign.start_distance_m = [-1.0, 1.0]",
        ),
        (
            "campaign.start_bearing_rad=[1.0, nan]",
            "campaign.start_bearing_rad = [1.0, NaN]",
        ),
        (
            "campaign.start_heading_rad=[2.0, 1.0]",
            "campaign.start_heading_rad = [2.0, 1.0]",
        ),
        (
            "campaign.cases=[4]",
            "campaign.cases = [4] must be a non-empty list of distinct cases from 1, 2, 3",
        ),
        ("campaign.cases=[]", "campaign.cases = []"),
        ("campaign.cases=[1, 1]", "campaign.cases = [1, 1]"),
        (
            "campaign.runs=0",
            "campaign.runs = 0 must be in [1, 10000000]",
        ),
        (
            "campaign.runs=10000001",
            "campaign.runs = 10000001 must be in [1, 10000000]",
        ),
        (
            "campaign.duration_s=0.0",
            "campaign.duration_s = 0 must be in (0, 86400]",
        ),
        (
            "campaign.duration_s=0.0001",
            "campaign.duration_s = 0.0001 is shorter than one plant step",
        ),
        (
            "campaign.threads=300",
            "campaign.threads = 300 must be in [0, 256]",
        ),
        ("campaign.seed=-1", "campaign.seed"),
        (
            "campaign.sample=3",
            "campaign.sample: unknown field `sample`",
        ),
    ] {
        let msg = refused(&[set]);
        assert!(msg.starts_with(expected), "{set}: {msg}");
        assert!(!msg.contains('\n'), "{msg}");
    }
}

/// A synthetic result of `shard` of a campaign of `runs` runs (records made up, not run).
fn synthetic(runs: u32, shard: Shard, seed: u64) -> CampaignResult {
    let records = shard
        .runs(runs)
        .map(|run| RunRecord {
            run,
            case: (run % 3 + 1) as u8,
            converged: run % 4 != 0,
            final_error_m: f64::from((run * 7919) % 101) / 1000.0,
            n_axles: 2 + (run % 2) as usize,
            bound_violations: u64::from(run % 5),
            axle_bound_violations: u64::from(run % 3),
            min_axle_speed_mps: if run % 7 == 0 { -0.1 } else { 0.0 },
            frame_out_of_range_steps: u64::from(run % 11 == 0),
            saturated_axle_steps: u64::from(run),
            axle_steps: 1000,
            plant_steps: 500,
            overrides: vec![format!("scenario.case={}", run % 3 + 1)],
        })
        .collect();
    CampaignResult {
        format: RESULT_FORMAT.to_owned(),
        campaign: CampaignIdentity {
            config: "c.toml".into(),
            sets: vec![],
            config_hash: "fnv1a64:0".into(),
            seed,
            runs,
        },
        shard,
        merged_files: 0,
        threads: 1,
        wall_time_s: 1.0,
        records,
    }
}

fn merged(files: Vec<(&str, CampaignResult)>) -> Result<CampaignResult, String> {
    merge(files.into_iter().map(|(n, f)| (n.to_owned(), f)).collect()).map_err(|e| e.to_string())
}

#[test]
fn campaign_merge_equals_the_whole_and_refuses_what_is_not_one_campaign() {
    let whole = synthetic(40, Shard::WHOLE, 1);
    let part = |i| synthetic(40, Shard { index: i, count: 3 }, 1);
    let m = merged(vec![("a", part(2)), ("b", part(0)), ("c", part(1))]);
    let m = m.unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(m.records, whole.records);
    let (a, b) = (m.report(), whole.report());
    assert_eq!(
        (a.all.clone(), a.per_case.clone(), a.worst.clone()),
        (b.all, b.per_case, b.worst)
    );
    assert_eq!((a.merged_files, a.threads, a.shard), (3, 3, Shard::WHOLE));
    assert_eq!(a.per_case.len(), 3);
    assert_eq!(a.worst.len(), 5);
    assert!(a.worst.windows(2).all(|w| w[0].error_m >= w[1].error_m));
    // Round trip through the file's JSON, bit for bit.
    let text = serde_json::to_string(&part(1)).unwrap_or_default();
    let back = CampaignResult::from_json(&text, "c");
    assert_eq!(back.ok(), Some(part(1)));
    let refusals: Vec<(Vec<(&str, CampaignResult)>, &str)> = vec![
        (
            vec![
                ("a", part(0)),
                ("b", synthetic(40, Shard { index: 1, count: 3 }, 2)),
                ("c", part(2)),
            ],
            "b: seed 2 differs from a's 1: shards of different campaigns",
        ),
        (
            vec![
                ("a", part(0)),
                ("b", synthetic(41, Shard { index: 1, count: 3 }, 1)),
            ],
            "b: runs 41 differs from a's 40",
        ),
        (
            vec![("a", part(0)), ("b", part(1)), ("c", part(1))],
            "c: run 1 is also in b",
        ),
        (
            vec![("a", part(0)), ("b", part(1))],
            "13 of the campaign's 40 runs are in none of the files (the first: run 2)",
        ),
        (vec![], "--merge: no result file given"),
    ];
    for (files, expected) in refusals {
        let msg = merged(files).map(|_| ());
        assert!(
            msg.as_ref().is_err_and(|m| m.starts_with(expected)),
            "{expected}: {msg:?}"
        );
    }
    let mut hashed = part(1);
    hashed.campaign.config_hash = "fnv1a64:1".into();
    let msg = merged(vec![("a", part(0)), ("b", hashed)]).map(|_| ());
    assert!(msg.is_err_and(|m| m.starts_with("b: config_hash fnv1a64:1 differs")));
    let mut foreign = part(1);
    foreign.records[0].run = 3;
    let msg = merged(vec![("a", part(0)), ("b", foreign)]).map(|_| ());
    assert!(msg.is_err_and(|m| m.starts_with("b: run 3 does not belong to shard 1/3")));
    for (text, expected) in [
        (
            "{\"steps\": 3}",
            "f is not a cfmmr campaign result file: no \"format\"",
        ),
        (
            "not json",
            "f is not a cfmmr campaign result file: not JSON",
        ),
        (
            "{\"format\": \"cfmmr-campaign-result/2\", \"records\": []}",
            "f is not a cfmmr campaign result file: missing field",
        ),
        // A file of the format before its records held the axles' tails is not merged with
        // today's.
        (
            "{\"format\": \"cfmmr-campaign-result/1\", \"records\": []}",
            "f is not a cfmmr campaign result file: no \"format\": \"cfmmr-campaign-result/2\"",
        ),
    ] {
        let msg = CampaignResult::from_json(text, "f")
            .map(|_| ())
            .map_err(|e| e.to_string());
        assert!(
            msg.as_ref().is_err_and(|m| m.starts_with(expected)),
            "{text}: {msg:?}"
        );
    }
}
