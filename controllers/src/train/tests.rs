use super::*;
use crate::cascade::{axle_offset, bent_shape};

const L: f64 = 0.35;
const DT: f64 = 1e-3;
const KAPPA_MAX: f64 = 3.0;

/// A command that keeps changing: v in [0.2, 0.4] m/s, kappa swinging through +-2.5 1/m, so the
/// train's bend psi changes at every step.
fn command(t: f64) -> KinematicCommand {
    let v = 0.3 + 0.1 * (0.3 * t).sin();
    let kappa = 2.5 * (0.7 * t).sin();
    KinematicCommand {
        v_mps: v,
        kappa_per_m: kappa,
        phi_dot_radps: kappa * v,
    }
}

/// Drives a train of `n` from the straight shape with an ideal leader for `steps`, calling
/// `check(step, previous refs' poses, refs, poses)` after every step.
fn drive(
    n: usize,
    steps: usize,
    mut check: impl FnMut(usize, &[Pose], &[AxleReference], &[Pose]),
) -> FollowTheLeader {
    let mut shape = vec![Pose::default(); n];
    straight_slots(Pose::default(), L, &mut shape);
    let mut f = FollowTheLeader::new(n, L, KAPPA_MAX);
    f.start(&shape);
    let mut leader = shape[0];
    let (mut refs, mut poses) = (vec![AxleReference::default(); n], shape.clone());
    let mut previous = shape;
    for k in 0..steps {
        let cmd = command(k as f64 * DT);
        f.step(leader, &cmd, DT, &mut refs, &mut poses);
        check(k, &previous, &refs, &poses);
        previous.copy_from_slice(&poses);
        leader = leader.advance_arc(cmd.v_mps, cmd.phi_dot_radps, DT);
    }
    f
}

/// Why the cascade is not generalised past two axles: with every axle on one arc, an inner axle
/// must move sideways at about -(L / 4) (b^2 - a_i^2) psi_dot as psi changes, which a unicycle
/// cannot. For two axles (a = +-1, b = 1) the term vanishes.
#[test]
fn the_one_arc_shape_asks_inner_axles_to_move_sideways() {
    for (n, axle, expected) in [(2, 0, 0.0), (3, 1, -0.35), (8, 3, -0.35 / 4.0 * 48.0)] {
        let b = (n - 1) as f64;
        let a = axle_offset(axle, n);
        assert_eq!(-(L / 4.0) * (b * b - a * a), expected);
        let (psi, dpsi) = (0.01, 1e-7);
        let mut p0 = vec![Pose::default(); n];
        let mut p1 = p0.clone();
        bent_shape(Pose::default(), psi, L, &mut p0);
        bent_shape(Pose::default(), psi + dpsi, L, &mut p1);
        let (s, c) = p0[axle].heading_rad.sin_cos();
        let sideways =
            (-s * (p1[axle].x_m - p0[axle].x_m) + c * (p1[axle].y_m - p0[axle].y_m)) / dpsi;
        assert!(
            (sideways - expected).abs() <= 0.01 * expected.abs() + 2e-5,
            "n {n} axle {axle}: {sideways} m/rad vs {expected}"
        );
    }
}

/// Every axle's reference is a unicycle path: from one step to the next its pose moves along its
/// heading (no sideways component beyond the arc's own second-order term) and turns by its
/// omega dt; its speed is the leader's, at most v_max, and its curvature within kappa_max.
#[test]
fn every_reference_is_a_unicycle_path_within_the_bounds() {
    for n in [3, 4, 8] {
        let mut worst_sideways: f64 = 0.0;
        drive(n, 40_000, |k, previous, refs, poses| {
            if k == 0 {
                return;
            }
            let v = command(k as f64 * DT).v_mps;
            for i in 0..n {
                let d = poses[i].relative_to(previous[i]);
                let ds = v * DT;
                // Along the heading by about ds, sideways only by the arc's kappa ds^2 / 2.
                let tolerance = 0.5 * KAPPA_MAX * ds * ds + 1e-9;
                worst_sideways = worst_sideways.max(d.y_m.abs());
                assert!(
                    d.y_m.abs() <= tolerance,
                    "n {n} step {k} axle {i}: sideways {}",
                    d.y_m
                );
                assert!(
                    (d.x_m - ds).abs() <= 0.02 * ds,
                    "n {n} step {k} axle {i}: along {}",
                    d.x_m
                );
                assert!(
                    (d.heading_rad - refs[i].omega_radps * DT).abs()
                        <= 0.02 * KAPPA_MAX * ds + 1e-9,
                    "n {n} step {k} axle {i}: turned {} against omega dt {}",
                    d.heading_rad,
                    refs[i].omega_radps * DT
                );
                assert!(refs[i].v_mps == v && v <= 0.5);
                assert!(refs[i].omega_radps.abs() <= KAPPA_MAX * v * (1.0 + 1e-12));
            }
        });
        assert!(worst_sideways > 0.0, "n {n}: the check saw no motion");
    }
}

/// Neighbouring references stay within the frame's compliance at every step, as psi changes.
/// A module of length L whose ends turn by t0 (rear) and t1 (front) against its chord has, bent
/// without axial strain (a shallow cubic), the chord L / (1 + (2 t0^2 - t0 t1 + 2 t1^2) / 30):
/// the references' chord is that within a millimetre (0.5 N on the 500 N/m axial spring; the
/// rest is the expansion's next order), never longer than L, and no end turns by more than a
/// module driven at kappa_max (kappa_max L).
#[test]
fn neighbours_stay_consistent_with_the_frame_as_psi_changes() {
    for n in [3, 4, 8] {
        let (mut worst, mut bends): (f64, Vec<f64>) = (0.0, Vec::new());
        drive(n, 40_000, |k, _, _, poses| {
            for (i, w) in poses.windows(2).enumerate() {
                let along = (w[0].y_m - w[1].y_m).atan2(w[0].x_m - w[1].x_m);
                let t1 = wrap_angle(w[0].heading_rad - along);
                let t0 = wrap_angle(w[1].heading_rad - along);
                let model = L / (1.0 + (2.0 * t0 * t0 - t0 * t1 + 2.0 * t1 * t1) / 30.0);
                let chord = w[0].distance_m(w[1]);
                worst = worst.max((chord - model).abs());
                assert!(
                    chord <= L + 1e-9,
                    "n {n} step {k} module {i}: stretched to {chord}"
                );
                assert!(
                    (chord - model).abs() <= 1e-3,
                    "n {n} step {k} module {i}: chord {chord} against {model} (ends {t0} {t1})"
                );
                assert!(
                    t0.abs().max(t1.abs()) <= KAPPA_MAX * L,
                    "n {n} step {k} module {i}: ends turned {t0} {t1}"
                );
                if k % 1000 == 0 {
                    bends.push(t1 - t0);
                }
            }
        });
        // psi really changed: the modules bent both ways, beyond 0.2 rad.
        let (lo, hi) = bends
            .iter()
            .fold((0.0_f64, 0.0_f64), |(a, b), &x| (a.min(x), b.max(x)));
        assert!(lo < -0.2 && hi > 0.2, "n {n}: bends only in [{lo}, {hi}]");
        eprintln!("n {n}: chord within {worst:.2e} m of the unstrained module's");
    }
}

/// On a path of constant curvature the train takes the frame's pure-bending shape exactly:
/// every module bent by kappa L, its chord 2 sin(kappa L / 2) / kappa.
#[test]
fn constant_curvature_gives_the_pure_bending_shape() {
    let n = 8;
    let kappa: f64 = 2.0;
    let mut shape = vec![Pose::default(); n];
    straight_slots(Pose::default(), L, &mut shape);
    let mut f = FollowTheLeader::new(n, L, KAPPA_MAX);
    f.start(&shape);
    let cmd = KinematicCommand {
        v_mps: 0.3,
        kappa_per_m: kappa,
        phi_dot_radps: 0.3 * kappa,
    };
    let (mut refs, mut poses) = (vec![AxleReference::default(); n], shape.clone());
    let mut leader = shape[0];
    // Drive farther than the train's length so the straight start is behind the rear axle.
    for _ in 0..((n as f64 * L / (0.3 * DT)) as usize) {
        f.step(leader, &cmd, DT, &mut refs, &mut poses);
        leader = leader.advance_arc(cmd.v_mps, cmd.phi_dot_radps, DT);
    }
    let chord = 2.0 * (0.5 * kappa * L).sin() / kappa;
    for w in poses.windows(2) {
        assert!((w[0].distance_m(w[1]) - chord).abs() < 1e-6);
        assert!((wrap_angle(w[0].heading_rad - w[1].heading_rad) - kappa * L).abs() < 1e-6);
    }
    for r in &refs[1..] {
        assert!((r.omega_radps - cmd.phi_dot_radps).abs() < 1e-6 * cmd.phi_dot_radps);
    }
}

/// The references start at the measured axles, whatever their shape.
#[test]
fn references_start_at_the_measured_shape() {
    for n in [3, 4, 8] {
        // A bent, uneven shape: each module turned a little more than the last.
        let mut shape = vec![Pose::new(0.2, -0.1, 0.3); n];
        for i in 1..n {
            let p = shape[i - 1];
            let h = p.heading_rad - 0.05 * i as f64;
            shape[i] = Pose::new(p.x_m - L * h.cos(), p.y_m - L * h.sin(), h);
        }
        let mut f = FollowTheLeader::new(n, L, KAPPA_MAX);
        f.start(&shape);
        let (mut refs, mut poses) = (vec![AxleReference::default(); n], vec![Pose::default(); n]);
        f.step(shape[0], &command(0.0), DT, &mut refs, &mut poses);
        for (i, (p, a)) in poses.iter().zip(&shape).enumerate() {
            assert!(
                p.distance_m(*a) < 1e-12,
                "n {n} axle {i}: {p:?} against {a:?}"
            );
            assert!((p.heading_rad - a.heading_rad).abs() < 1e-12);
        }
    }
}

/// Over a long run the path is never queried behind its oldest sample and never grows: it was
/// sized once for the train's length.
#[test]
fn the_path_is_sized_once_and_never_extrapolates() {
    for n in [3, 8, 16] {
        let capacity = TrainPath::new(n, L).samples.capacity();
        let f = drive(n, 200_000, |_, _, _, _| {});
        assert_eq!(f.path().samples.capacity(), capacity, "n {n}");
        assert!(f.path().samples.len() <= f.path().capacity);
        assert_eq!(f.counters(), TrainCounters::default(), "n {n}");
    }
}

/// Each axle's search from its cursor finds the sample the binary search finds (and the pose
/// to rounding: its heading's trig comes from a near angle): as the path
/// grows and drops samples, for queries that creep on (a step's travel) and that jump back
/// and forth, behind the oldest sample and past the newest.
#[test]
fn the_cursor_search_finds_what_the_binary_search_finds() {
    let n = 4;
    let mut f = drive(n, 20_000, |_, _, _, _| {});
    let mut path = f.path.clone();
    let mut leader = f.path().head;
    for k in 0..5_000u32 {
        let cmd = command(f64::from(k) * DT);
        leader = leader.advance_arc(cmd.v_mps, cmd.phi_dot_radps, DT);
        path.extend(leader);
        let head = path.head_s_m();
        let jump = if k % 997 == 0 {
            -0.7
        } else if k % 991 == 0 {
            0.5
        } else {
            0.0
        };
        for i in 0..n {
            let s = head - i as f64 * L + jump;
            let ((p, kappa), (q, kappa_searched)) = (path.at_axle(i, s), path.clone().at(s));
            // The same sample (the same curvature, bit for bit); the pose's trig near its last.
            assert_eq!(kappa, kappa_searched, "step {k} axle {i} at {s}");
            assert_eq!(p.heading_rad, q.heading_rad, "step {k} axle {i} at {s}");
            let off = (p.x_m - q.x_m).abs().max((p.y_m - q.y_m).abs());
            assert!(off < 1e-15, "step {k} axle {i} at {s}: {p:?} {q:?}");
        }
    }
    assert!(path.dropped > 0, "the ring wrapped");
    f.path = path;
    assert!(
        f.path().extrapolated() > 0,
        "a jump fell behind the oldest sample"
    );
}

/// A leader pushed ahead of its command (the frame's forces in Cases 2 and 3) does not carry
/// the followers' references with it: they hold, and the leader's reference holds it back.
#[test]
fn a_leader_pushed_ahead_of_its_command_moves_no_reference() {
    let n = 4;
    let mut shape = vec![Pose::default(); n];
    straight_slots(Pose::default(), L, &mut shape);
    let mut f = FollowTheLeader::new(n, L, KAPPA_MAX);
    f.start(&shape);
    let (mut refs, mut poses) = (vec![AxleReference::default(); n], shape.clone());
    let stop = KinematicCommand::default();
    for k in 1..=5 {
        let pushed = Pose::new(shape[0].x_m + 1e-3 * k as f64, 0.0, 0.0);
        f.step(pushed, &stop, DT, &mut refs, &mut poses);
    }
    for (p, s) in poses.iter().zip(&shape) {
        assert!(p.distance_m(*s) < 1e-12, "{p:?} moved from {s:?}");
    }
    // Beyond the slack the references follow the measured leader.
    f.step(
        Pose::new(shape[0].x_m + 0.02, 0.0, 0.0),
        &stop,
        DT,
        &mut refs,
        &mut poses,
    );
    assert!((poses[1].x_m - (shape[1].x_m + 0.02 - FOLLOW_SLACK_M)).abs() < 1e-9);
}

/// A measured (noisy) leader path is clamped to kappa_max for the followers, and counted.
#[test]
fn a_noisy_measured_path_is_clamped_and_counted() {
    let n = 3;
    let mut shape = vec![Pose::default(); n];
    straight_slots(Pose::default(), L, &mut shape);
    let mut f = FollowTheLeader::new(n, L, KAPPA_MAX);
    f.start(&shape);
    let (mut refs, mut poses) = (vec![AxleReference::default(); n], shape.clone());
    let cmd = KinematicCommand {
        v_mps: 0.3,
        kappa_per_m: 0.0,
        phi_dot_radps: 0.0,
    };
    let mut leader = shape[0];
    for k in 0..5000 {
        leader = leader.advance_arc(0.3, 0.0, DT);
        // Heading noise of +-5 mrad, as an encoder's would be at 1 mm spacing.
        let noisy = Pose::new(leader.x_m, leader.y_m, if k % 7 < 3 { 5e-3 } else { -5e-3 });
        f.step(noisy, &cmd, DT, &mut refs, &mut poses);
        for r in &refs[1..] {
            assert!(r.omega_radps.abs() <= KAPPA_MAX * 0.3 * (1.0 + 1e-12));
        }
    }
    assert!(f.counters().curvature_clamps > 0);
}
