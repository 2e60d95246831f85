//! Benchmarks of the in-process closed loop: one steady-state step (plant, kinematic layer and
//! every axle controller) for 2, 4 and 8 axles, the plant's step alone under held torques (its
//! share of the loop), and a whole `simulate` of the default scenario.
//!
//! Run with `cargo bench -p cfmmr-runtime --bench closed_loop`; the steps per second figure is
//! `1 / time per step` (criterion prints the time and, with `Throughput::Elements`, elements/s).

use cfmmr_plant::{Plant, WheelTorques};
use cfmmr_runtime::{ClosedLoop, Config, simulate};
use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};
use std::hint::black_box;

fn scout(sets: &[String]) -> Config {
    let text = include_str!("../../configs/scout.toml");
    match Config::from_toml_str(text, "scout.toml", sets) {
        Ok(c) => c,
        Err(e) => panic!("{e}"),
    }
}

fn step(c: &mut Criterion) {
    let mut group = c.benchmark_group("closed_loop_step");
    const STEPS: u64 = 1000;
    group.throughput(Throughput::Elements(STEPS));
    for n in [2usize, 4, 8] {
        let config = scout(&[format!("robot.n_axles={n}")]);
        group.bench_function(format!("{n}_axles_x{STEPS}"), |b| {
            b.iter_batched_ref(
                || {
                    let mut run = match ClosedLoop::new(&config) {
                        Ok(r) => r,
                        Err(e) => panic!("{e}"),
                    };
                    // Past the start transient, into steady driving.
                    run.run(2000);
                    run
                },
                |run| {
                    run.run(STEPS);
                    black_box(run.plant().step_count())
                },
                BatchSize::LargeInput,
            );
        });
    }
    group.finish();
}

/// The plant alone: a steady turn under held torques, from a straight start.
fn plant_alone(c: &mut Criterion) {
    let mut group = c.benchmark_group("plant_step");
    const STEPS: u64 = 1000;
    group.throughput(Throughput::Elements(STEPS));
    for n in [2usize, 8] {
        let config = scout(&[format!("robot.n_axles={n}")]);
        let params = config.plant_params();
        let torques: Vec<_> = (0..n)
            .map(|_| WheelTorques {
                left_nm: 0.02,
                right_nm: 0.03,
            })
            .collect();
        group.bench_function(format!("{n}_axles_x{STEPS}"), |b| {
            b.iter_batched_ref(
                || {
                    let mut plant = match Plant::new(&params, cfmmr_plant::Pose::default(), 1) {
                        Ok(p) => p,
                        Err(e) => panic!("{e}"),
                    };
                    for _ in 0..2000 {
                        plant.step(&torques);
                    }
                    plant
                },
                |plant| {
                    for _ in 0..STEPS {
                        plant.step(&torques);
                    }
                    black_box(plant.step_count())
                },
                BatchSize::LargeInput,
            );
        });
    }
    group.finish();
}

fn whole_scenario(c: &mut Criterion) {
    let config = scout(&[]);
    let steps = config.steps_for(config.scenario.duration_s);
    let mut group = c.benchmark_group("simulate");
    group.throughput(Throughput::Elements(steps));
    group.sample_size(20);
    group.bench_function("scout_case1_30s", |b| {
        b.iter(|| black_box(simulate(&config).map(|r| r.summary.steps)))
    });
    group.finish();
}

mod group {
    #![allow(missing_docs)]
    use super::*;
    criterion_group!(benches, step, plant_alone, whole_scenario);
}

criterion_main!(group::benches);
