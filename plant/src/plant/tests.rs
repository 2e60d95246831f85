//! Tests of the plant: rest, straight runs, energy, encoders, seeds, slip, substeps, guards.

use super::*;
use std::f64::consts::PI;

fn quiet_params() -> PlantParams {
    let mut p = PlantParams::default();
    p.disturbance.force_max_n = 0.0;
    p.disturbance.torque_max_nm = 0.0;
    p
}

fn plant(params: &PlantParams, seed: u64) -> Plant {
    match Plant::new(params, Pose::new(0.0, 0.0, 0.0), seed) {
        Ok(p) => p,
        Err(e) => panic!("plant construction failed: {e}"),
    }
}

fn equal_torques(n: usize, torque_nm: f64) -> Vec<WheelTorques> {
    vec![
        WheelTorques {
            left_nm: torque_nm,
            right_nm: torque_nm,
        };
        n
    ]
}

fn bits(truth: &[AxleTruth]) -> Vec<u64> {
    truth
        .iter()
        .flat_map(|t| {
            [
                t.pose.x_m,
                t.pose.y_m,
                t.pose.heading_rad,
                t.speed_mps,
                t.yaw_rate_radps,
                t.wheel_angle_rad[0],
                t.wheel_angle_rad[1],
                t.frame_force[0],
                t.frame_force[1],
                t.frame_force[2],
            ]
        })
        .map(f64::to_bits)
        .collect()
}

#[test]
fn smooth_sign_is_an_odd_bounded_sigmoid() {
    assert_eq!(smooth_sign(0.0), 0.0);
    for k in 1..=3000 {
        let x = f64::from(k) * 0.01;
        let y = smooth_sign(x);
        assert!(y > 0.0 && y < 1.0 && smooth_sign(-x) == -y, "{x}");
        assert!(y > smooth_sign(x - 0.01), "monotonic at {x}");
    }
    assert!((smooth_sign(1e-6) - 1e-6).abs() < 1e-17, "slope 1 at 0");
    assert!(smooth_sign(10.0) > 0.995 && smooth_sign(1e300) <= 1.0);
}

#[test]
fn near_angle_matches_sin_cos() {
    let mut near = NearAngle::default();
    let mut angle = -0.3;
    for k in 0..20_000 {
        // Small steps with an occasional jump, as a heading moves over RK4 stages.
        angle += if k % 997 == 0 { 0.5 } else { 0.0037 };
        let (s, c) = near.sin_cos(angle);
        let (s0, c0) = angle.sin_cos();
        assert!((s - s0).abs() < 1e-15 && (c - c0).abs() < 1e-15, "{angle}");
    }
}

#[test]
fn initial_placement_is_straight_about_the_centre() {
    let params = PlantParams {
        n_axles: 3,
        ..quiet_params()
    };
    let start = Pose::new(1.0, -2.0, 0.7);
    let p = Plant::new(&params, start, 0).ok();
    let Some(p) = p else {
        panic!("three-axle plant must build");
    };
    let (s, c) = 0.7f64.sin_cos();
    for (i, t) in p.truth().iter().enumerate() {
        let offset = (1.0 - i as f64) * 0.35;
        assert!((t.pose.x_m - (1.0 + offset * c)).abs() < 1e-12);
        assert!((t.pose.y_m - (-2.0 + offset * s)).abs() < 1e-12);
        assert_eq!(t.pose.heading_rad, 0.7);
    }
    let centre = p.truth_centre();
    assert!((centre.x_m - 1.0).abs() < 1e-12 && (centre.y_m + 2.0).abs() < 1e-12);
    assert_eq!(p.odometry_centre(), centre);
    assert_eq!(p.sensors()[0].counts, [0, 0]);
    assert_eq!(p.step_count(), 0);
}

#[test]
fn rest_stays_exactly_at_rest() {
    let mut p = plant(&quiet_params(), 3);
    let before = bits(p.truth());
    let zero = equal_torques(2, 0.0);
    for _ in 0..1000 {
        p.step(&zero);
    }
    assert_eq!(bits(p.truth()), before);
    assert_eq!(p.sensors()[1].counts, [0, 0]);
    assert_eq!(p.counters(), PlantCounters::default());
    assert_eq!(p.time_s(), 1000.0 * 0.001);
}

#[test]
fn equal_torques_drive_straight_to_the_steady_speed() {
    for n_axles in [2, 4] {
        drive_straight(n_axles);
    }
}

fn drive_straight(n_axles: usize) {
    let mut params = PlantParams {
        n_axles,
        ..quiet_params()
    };
    // A larger viscous friction shortens the time constant m / b_v to 0.4 s.
    params.axle.viscous_force_per_mps = 5.0;
    let mut p = plant(&params, 0);
    let torque_nm = 0.05;
    let torques = equal_torques(n_axles, torque_nm);
    for _ in 0..5000 {
        p.step(&torques);
    }
    let a = &params.axle;
    let expected_mps =
        (2.0 * torque_nm / a.wheel_radius_m - a.coulomb_force_n) / a.viscous_force_per_mps;
    for t in p.truth() {
        assert!(
            (t.speed_mps - expected_mps).abs() < 1e-3 * expected_mps,
            "{}",
            t.speed_mps
        );
        assert_eq!(t.pose.y_m, 0.0);
        assert_eq!(t.pose.heading_rad, 0.0);
        assert_eq!(t.yaw_rate_radps, 0.0);
    }
    // The frame neither stretches nor bends on a straight run with equal axles.
    for pair in p.truth().windows(2) {
        assert!((pair[0].pose.x_m - pair[1].pose.x_m - 0.35).abs() < 1e-9);
    }
}

#[test]
fn undamped_frame_conserves_energy() {
    let mut params = quiet_params();
    params.axle.viscous_force_per_mps = 0.0;
    params.axle.viscous_torque_per_radps = 0.0;
    params.axle.coulomb_force_n = 0.0;
    params.axle.coulomb_torque_nm = 0.0;
    params.frame.axial_damping_ns_per_m = 0.0;
    let poses = [Pose::new(0.177, 0.01, 0.2), Pose::new(-0.175, 0.0, -0.1)];
    let Ok(mut p) = Plant::with_axle_poses(&params, &poses, 0) else {
        panic!("perturbed plant must build");
    };
    let e0 = p.mechanical_energy_j();
    assert!(e0 > 1e-3, "the perturbed shape must store energy: {e0}");
    let zero = equal_torques(2, 0.0);
    let mut peak_drift = 0.0f64;
    for _ in 0..1000 {
        p.step(&zero);
        peak_drift = peak_drift.max((p.mechanical_energy_j() - e0).abs() / e0);
    }
    assert!(peak_drift < 1e-3, "relative energy drift {peak_drift}");
    // Something must have moved, or the test proves nothing.
    assert!(p.truth()[0].speed_mps.abs() + p.truth()[1].speed_mps.abs() > 0.0);
}

#[test]
fn encoders_quantise_and_odometry_follows_a_straight_run() {
    let mut p = plant(&quiet_params(), 0);
    let torques = equal_torques(2, 0.05);
    let cpr = p.params().encoder.counts_per_rev as f64;
    let per_count_m = 2.0 * PI * p.params().axle.wheel_radius_m / cpr;
    for _ in 0..2000 {
        p.step(&torques);
        for (t, s) in p.truth().iter().zip(p.sensors()) {
            for w in 0..2 {
                let expected = (t.wheel_angle_rad[w] * cpr / (2.0 * PI)).floor() as i64;
                assert!((s.counts[w] - expected).abs() <= 1);
                assert_eq!(
                    s.counts[w],
                    (t.wheel_angle_rad[w] * (cpr / (2.0 * PI))).floor() as i64
                );
            }
            assert!((s.odometry.x_m - t.pose.x_m).abs() < 3.0 * per_count_m);
            assert!((s.odometry.y_m - t.pose.y_m).abs() < 3.0 * per_count_m);
            // Speed from one step of counts is within one count per step of the truth.
            assert!((s.speed_mps - t.speed_mps).abs() < 1.5 * per_count_m / 0.001);
        }
    }
    assert!(p.sensors()[0].counts[0] > 1000);
    let (odo, truth) = (p.odometry_centre(), p.truth_centre());
    assert!((odo.x_m - truth.x_m).abs() < 3.0 * per_count_m);
}

#[test]
fn same_seed_is_bit_identical_and_seeds_differ() {
    let params = PlantParams::default();
    let mut a = plant(&params, 11);
    let mut b = plant(&params, 11);
    let mut c = plant(&params, 12);
    for k in 0..1000 {
        let phase = k as f64 * 0.01;
        let torques = [
            WheelTorques {
                left_nm: 0.05 * phase.sin(),
                right_nm: 0.06,
            },
            WheelTorques {
                left_nm: 0.04,
                right_nm: 0.05 * phase.cos(),
            },
        ];
        a.step(&torques);
        b.step(&torques);
        c.step(&torques);
    }
    assert_eq!(bits(a.truth()), bits(b.truth()));
    assert_eq!(a.sensors(), b.sensors());
    assert_ne!(bits(a.truth()), bits(c.truth()));
    assert!(a.truth()[0].disturbance_force_n != 0.0);
}

#[test]
fn slip_makes_odometry_deviate_from_truth() {
    let mut params = quiet_params();
    params.slip.enabled = true;
    let mut p = plant(&params, 0);
    let torques = [
        WheelTorques {
            left_nm: 0.03,
            right_nm: 0.06,
        },
        WheelTorques {
            left_nm: 0.03,
            right_nm: 0.06,
        },
    ];
    for _ in 0..2000 {
        p.step(&torques);
    }
    let (odo, truth) = (p.odometry_centre(), p.truth_centre());
    let error_m = (odo.x_m - truth.x_m).hypot(odo.y_m - truth.y_m);
    assert!(error_m > 1e-3, "odometry error {error_m}");
    assert!(p.truth().iter().any(|t| t.lateral_slip_mps != 0.0));

    // The same run without slip keeps the odometry within a few counts of the truth on the
    // forward distance (the turn adds only a small dead-reckoning error).
    params.slip.enabled = false;
    let mut q = plant(&params, 0);
    for _ in 0..2000 {
        q.step(&torques);
    }
    assert!(q.truth().iter().all(|t| t.lateral_slip_mps == 0.0));
    let (odo, truth) = (q.odometry_centre(), q.truth_centre());
    assert!((odo.x_m - truth.x_m).hypot(odo.y_m - truth.y_m) < error_m);
}

#[test]
fn reusing_the_end_of_step_frame_forces_changes_nothing() {
    // Slip enabled with zero gains recomputes the first RK4 stage's frame forces instead of reusing
    // those of the end of the last step; both must give the same bits.
    let params = PlantParams::default();
    let mut slip_params = params;
    slip_params.slip.enabled = true;
    slip_params.slip.longitudinal_mps_per_n = 0.0;
    slip_params.slip.lateral_mps_per_n = 0.0;
    let poses = [Pose::new(0.18, 0.02, 0.3), Pose::new(-0.17, 0.0, -0.2)];
    let (Ok(mut a), Ok(mut b)) = (
        Plant::with_axle_poses(&params, &poses, 5),
        Plant::with_axle_poses(&slip_params, &poses, 5),
    ) else {
        panic!("both plants must build");
    };
    let torques = [
        WheelTorques {
            left_nm: 0.02,
            right_nm: 0.07,
        },
        WheelTorques {
            left_nm: 0.05,
            right_nm: 0.01,
        },
    ];
    for _ in 0..3000 {
        a.step(&torques);
        b.step(&torques);
    }
    assert_eq!(bits(a.truth()), bits(b.truth()));
}

#[test]
fn substeps_converge_to_the_same_motion() {
    let mut params = PlantParams::default();
    params.disturbance.force_max_n = 0.0;
    params.disturbance.torque_max_nm = 0.0;
    let poses = [Pose::new(0.18, 0.02, 0.3), Pose::new(-0.17, 0.0, -0.2)];
    let fine = PlantParams {
        substeps: 4,
        ..params
    };
    let (Ok(mut a), Ok(mut b)) = (
        Plant::with_axle_poses(&params, &poses, 0),
        Plant::with_axle_poses(&fine, &poses, 0),
    ) else {
        panic!("both plants must build");
    };
    let torques = equal_torques(2, 0.04);
    for _ in 0..500 {
        a.step(&torques);
        b.step(&torques);
    }
    // RK4's error on the stiff, damped axial transient of the perturbed start is about 1e-6 m at
    // one substep; the axles meanwhile moved about 0.1 m.
    for (ta, tb) in a.truth().iter().zip(b.truth()) {
        assert!((ta.pose.x_m - tb.pose.x_m).abs() < 1e-5);
        assert!((ta.pose.y_m - tb.pose.y_m).abs() < 1e-5);
        assert!((ta.pose.heading_rad - tb.pose.heading_rad).abs() < 1e-5);
    }
    assert!((a.truth()[0].pose.x_m - 0.18).abs() > 0.05);
    assert_eq!(a.time_s(), b.time_s());
}

#[test]
fn bad_commands_are_clamped_and_counted() {
    let mut p = plant(&quiet_params(), 0);
    p.step(&[
        WheelTorques {
            left_nm: 5.0,
            right_nm: f64::NAN,
        },
        WheelTorques {
            left_nm: -2.0,
            right_nm: f64::INFINITY,
        },
    ]);
    let c = p.counters();
    assert_eq!(c.torque_saturations, 2);
    assert_eq!(c.non_finite_commands, 2);
    assert_eq!(p.truth()[0].applied_torque_nm, [1.0, 0.0]);
    assert_eq!(p.truth()[1].applied_torque_nm, [-1.0, 0.0]);
    p.step(&[]);
    p.step(&equal_torques(3, 0.0));
    assert_eq!(p.counters().command_length_mismatches, 2);
    assert!(p.truth().iter().all(|t| t.pose.is_finite()));
}

#[test]
fn construction_refuses_bad_poses() {
    let params = quiet_params();
    let err = Plant::with_axle_poses(&params, &[Pose::default()], 0).err();
    assert_eq!(
        err.map(|e| e.to_string()).as_deref(),
        Some("poses.len() = 1 must equal n_axles = 2")
    );
    let same = [Pose::new(1.0, 1.0, 0.0), Pose::new(1.0, 1.0, 0.0)];
    let err = Plant::with_axle_poses(&params, &same, 0).err();
    assert!(matches!(
        err,
        Some(PlantParamsError::PosesCoincide { index: 0, .. })
    ));
    let err = Plant::new(&params, Pose::new(f64::NAN, 0.0, 0.0), 0).err();
    assert!(matches!(err, Some(PlantParamsError::PoseNotFinite { .. })));
    let bad = PlantParams {
        n_axles: 1,
        ..params
    };
    assert!(Plant::new(&bad, Pose::default(), 0).is_err());
}

fn dist(a: Pose, b: Pose) -> f64 {
    (a.x_m - b.x_m).hypot(a.y_m - b.y_m)
}

/// The true and the odometric distance of axle 0 after `steps` of `torque` on a quiet plant.
fn run_straight(params: &PlantParams, steps: usize, torque_nm: f64) -> Plant {
    let mut p = plant(params, 3);
    let torques = equal_torques(params.n_axles, torque_nm);
    for _ in 0..steps {
        p.step(&torques);
    }
    p
}

/// What the encoders cannot observe, a fix can: with a worn tyre the odometry parts from the
/// truth by centimetres, and with a 10 Hz pose fix of 5 mm noise it stays within about the
/// fix's noise; without noise and with gain 1 each fix puts it on the truth.
#[test]
fn a_pose_fix_holds_the_odometry_of_a_worn_tyre_to_the_truth() {
    let mut worn = quiet_params();
    worn.axle.wheel_radius_scale = [0.98, 1.0];
    let drift = |p: &Plant| dist(p.truth()[0].pose, p.sensors()[0].odometry);
    // Pushed gently: 0.23 m/s after the 6 s; the odometry 4.3 cm off, fixed 4.4 mm.
    let open = run_straight(&worn, 6000, 0.01);
    let mut fixed = worn;
    fixed.pose_fix = crate::PoseFixParams {
        every_steps: 100,
        noise_m: 0.005,
        noise_rad: 0.01,
        gain: 0.1,
    };
    let held = run_straight(&fixed, 6000, 0.01);
    assert!(drift(&open) > 0.02, "{}", drift(&open));
    assert!(
        drift(&held) < 0.005,
        "{} against {}",
        drift(&held),
        drift(&open)
    );
    // The same truth: a fix changes what the robot believes, not what it does.
    assert_eq!(bits(open.truth()), bits(held.truth()));
    let mut exact = fixed;
    exact.pose_fix.noise_m = 0.0;
    exact.pose_fix.noise_rad = 0.0;
    exact.pose_fix.gain = 1.0;
    let on = run_straight(&exact, 6000, 0.01);
    let (t, s) = (on.truth()[0].pose, on.sensors()[0].odometry);
    assert!(dist(t, s) < 1e-12 && (t.heading_rad - s.heading_rad).abs() < 1e-12);
}

#[test]
fn a_worn_tyre_curves_the_robot_and_misleads_its_odometry() {
    let ideal = run_straight(&quiet_params(), 3000, 0.05);
    let (t, s) = (ideal.truth()[0], ideal.sensors()[0]);
    assert!(t.pose.heading_rad.abs() < 1e-9);
    assert!(dist(t.pose, s.odometry) < 1e-3, "{t:?} {s:?}");
    let mut worn = quiet_params();
    // The left tyre 2 % smaller: it pushes harder for the same torque, and turns faster.
    worn.axle.wheel_radius_scale = [0.98, 1.0];
    let p = run_straight(&worn, 3000, 0.05);
    let (t, s) = (p.truth()[0], p.sensors()[0]);
    assert!(t.pose.heading_rad < -1e-3, "it turns right: {t:?}");
    // The odometry converts the counts with the nominal radius: it sees another path.
    assert!(dist(t.pose, s.odometry) > 5e-3, "{t:?} {s:?}");
}

#[test]
fn encoder_noise_is_seeded_and_not_accumulated() {
    let mut noisy = quiet_params();
    noisy.encoder.noise_counts = 3.0;
    let a = run_straight(&noisy, 2000, 0.05);
    let b = run_straight(&noisy, 2000, 0.05);
    assert_eq!(
        a.sensors(),
        b.sensors(),
        "the same seed gives the same noise"
    );
    let ideal = run_straight(&quiet_params(), 2000, 0.05);
    assert_eq!(
        bits(a.truth()),
        bits(ideal.truth()),
        "noise changes no truth"
    );
    let (cn, ci) = (a.sensors()[0].counts, ideal.sensors()[0].counts);
    assert_ne!(cn, ci);
    // Each reading is off by its own noise (3 counts, so within 6 sigma), never by a sum.
    assert!(
        (cn[0] - ci[0]).abs() <= 18 && (cn[1] - ci[1]).abs() <= 18,
        "{cn:?} {ci:?}"
    );
}

#[test]
fn missed_counts_stay_missed() {
    let mut missing = quiet_params();
    missing.encoder.miss_rate = 0.25;
    let steps = 4000;
    let a = run_straight(&missing, steps, 0.05);
    let ideal = run_straight(&quiet_params(), steps, 0.05);
    let behind = ideal.sensors()[0].counts[0] - a.sensors()[0].counts[0];
    // Every reading of a turning wheel loses 0.25 counts on average (the wheel turns several
    // counts per reading after the first few): about 1000 of 4000.
    assert!((900..=1100).contains(&behind), "{behind} counts behind");
    assert!(a.sensors()[0].odometry.x_m < ideal.sensors()[0].odometry.x_m);
}

#[test]
fn a_traction_limit_caps_the_push_and_spins_the_wheels() {
    let mut slippery = quiet_params();
    slippery.slip.friction_coefficient = 0.02;
    // 1 N m on 45 mm wheels asks 22 N a wheel; mu m g / 2 = 0.196 N is all the ground takes.
    let p = run_straight(&slippery, 1000, 1.0);
    let grip = run_straight(&quiet_params(), 1000, 1.0);
    let (t, s) = (p.truth()[0], p.sensors()[0]);
    assert!(t.speed_mps < 0.2 * grip.truth()[0].speed_mps, "{t:?}");
    assert!(t.speed_mps > 0.0);
    // The spinning wheels over-count: the odometry runs ahead of the truth.
    assert!(s.odometry.x_m - t.pose.x_m > 1e-3, "{s:?} {t:?}");
    // Without a limit, identical to before (the reuse of end-of-step frame forces included).
    let mut none = quiet_params();
    none.slip.friction_coefficient = 0.0;
    assert_eq!(
        bits(run_straight(&none, 500, 1.0).truth()),
        bits(run_straight(&quiet_params(), 500, 1.0).truth())
    );
}

/// A frame bent past its model's range (an axle turned more than a right angle from its chord)
/// is counted at every step it stays there, and its forces stay finite; a straight one is not.
#[test]
fn a_frame_folded_past_its_range_is_counted() {
    let params = quiet_params();
    let folded = [Pose::new(0.11, 0.0, 1.7), Pose::new(-0.11, 0.0, -1.7)];
    let mut p = match Plant::with_axle_poses(&params, &folded, 1) {
        Ok(p) => p,
        Err(e) => panic!("{e}"),
    };
    let still = equal_torques(2, 0.0);
    for _ in 0..10 {
        p.step(&still);
        assert!(
            p.truth()
                .iter()
                .all(|t| t.frame_force.iter().all(|f| f.is_finite()))
        );
    }
    assert_eq!(p.counters().frame_out_of_range_steps, 10);
    let mut straight = plant(&params, 1);
    straight.step(&still);
    assert_eq!(straight.counters().frame_out_of_range_steps, 0);
}

/// The traction limit is a circle at each wheel: a wheel pushing while its axle holds the frame
/// sideways transmits less than either alone, and the sum of both never passes mu m g / 2.
#[test]
fn traction_is_a_friction_circle_at_each_wheel() {
    let mut params = quiet_params();
    params.slip.friction_coefficient = 0.5;
    let t = match Traction::new(&params) {
        Some(t) => t,
        None => panic!("a limit"),
    };
    let cap = 0.5 * 0.5 * params.axle.mass_kg * GRAVITY_MPS2;
    for (push, lateral) in [
        (1.0, 0.0),
        (0.0, 2.0),
        (4.0, 0.0),
        (4.0, 9.0),
        (-3.0, -6.0),
        (0.3, 0.4),
    ] {
        let g = t.wheels(&[push, push], [push, push], lateral);
        for w in 0..2 {
            let sent_lateral = 0.5 * lateral - 0.5 * g.lateral_excess_n;
            let total = g.sent_n[w].hypot(sent_lateral);
            assert!(total <= cap * (1.0 + 1e-12), "{push} {lateral}: {g:?}");
            if push.hypot(0.5 * lateral) <= cap {
                assert_eq!((g.sent_n[w], g.lateral_excess_n), (push, 0.0));
            } else {
                assert!((total - cap).abs() < 1e-12, "on the circle: {g:?}");
                assert!((g.sent_n[w] + g.spin_n[w] - push).abs() < 1e-12);
            }
        }
    }
    // Pushing at the full circle longitudinally leaves the axle no lateral hold: it slides.
    let g = t.wheels(&[cap, cap], [cap, cap], 1.0);
    assert!(g.sent_n[0] < cap && g.lateral_excess_n > 0.0, "{g:?}");
}
