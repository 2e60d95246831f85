//! Scratch: scan of the law on the ideal unicycle.
use cfmmr_controllers::kinematic::*;
use cfmmr_controllers::supervisor::*;
use cfmmr_controllers::*;
fn main() {
    let mut l = KinematicLimits::default();
    l.radius_m = 0.35;
    let mut sup = SupervisorParams::default();
    sup.enabled = std::env::var("SUP").is_ok();
    if let Ok(r) = std::env::var("STAND") { sup.standoff_m = r.parse().unwrap(); }
    let dur: f64 = std::env::var("DUR").map(|s| s.parse().unwrap()).unwrap_or(60.0);
    let target = Pose::new(0.0, 0.0, 0.0);
    let (mut conv, mut tot, mut man) = (0, 0, 0);
    let dt = 0.002;
    for di in 0..6 { for bi in 0..16 { for hi in 0..16 {
        let d = 0.5 + 0.5 * di as f64;
        let b = bi as f64 * std::f64::consts::TAU / 16.0;
        let h = hi as f64 * std::f64::consts::TAU / 16.0;
        let mut p = Pose::new(d * b.cos(), d * b.sin(), h);
        let mut k = KinematicController::new(l, sup, target);
        for _ in 0..(dur / dt) as usize {
            let o = k.step(p, dt);
            p = p.advance_arc(o.cmd.v_mps, o.cmd.phi_dot_radps, dt);
        }
        tot += 1;
        man += k.counters().manoeuvres;
        if p.distance_m(target) < 0.05 { conv += 1; } else if std::env::var("V").is_ok() {
            let fe = PolarError::of(p, target);
            println!("fail d={d} b={b:.2} h={h:.2} final e={:.3} th={:.2} al={:.2} {:?}", fe.e_m, fe.theta_rad, fe.alpha_rad, k.counters());
        }
    }}}
    println!("converged {conv}/{tot} = {:.4} manoeuvres {man}", conv as f64 / tot as f64);
}
