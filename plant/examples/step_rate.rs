//! Rough plant step rate, for a quick look while tuning the step path; the real benchmarks live in the
//! `cfmmr` bench commands.
//!
//! Run with `cargo run --release -p cfmmr-plant --example step_rate [n_axles] [slip 0|1] [steps]`; it
//! prints the best of five rounds, since a shared machine makes single rounds noisy.

use std::time::Instant;

use cfmmr_plant::{Plant, PlantParams, Pose, WheelTorques};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n_axles: usize = args.first().map_or(Ok(2), |a| a.parse())?;
    let slip = args.get(1).is_some_and(|a| a == "1");
    let steps: u64 = args.get(2).map_or(Ok(500_000), |a| a.parse())?;
    let mut params = PlantParams {
        n_axles,
        ..PlantParams::default()
    };
    params.slip.enabled = slip;
    let torques = vec![
        WheelTorques {
            left_nm: 0.05,
            right_nm: 0.06,
        };
        n_axles
    ];
    let mut best_ns = f64::INFINITY;
    let mut plant = Plant::new(&params, Pose::default(), 1)?;
    for _ in 0..5 {
        // Every round runs the same trajectory, so the rounds differ only by machine noise.
        plant = Plant::new(&params, Pose::default(), 1)?;
        let start = Instant::now();
        for _ in 0..steps {
            plant.step(&torques);
        }
        best_ns = best_ns.min(start.elapsed().as_secs_f64() * 1e9 / steps as f64);
    }
    println!(
        "n_axles {n_axles} slip {slip}: best {best_ns:.1} ns/step, {:.2} M steps/s (x = {:.3} m)",
        1e3 / best_ns,
        plant.truth_centre().x_m
    );
    Ok(())
}
