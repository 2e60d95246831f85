//! What several tasks print alike: one line of JSON, the run summary (Table 1), the per-node
//! timing table, a progress line for long reads.

use anyhow::Context;
use cfmmr_runtime::Config;
use cfmmr_runtime::node::report::NodeTiming;
use cfmmr_runtime::step::SimulationReport;
use cfmmr_telemetry::timing::Percentiles;
use std::path::Path;

/// Prints `report` as one line of JSON (what every `--json` gives, and a node's report). When
/// whoever reads it is gone (a supervisor killed by SIGKILL), there is nobody to tell: that is no
/// failure, and no panic.
pub fn print_json(report: &impl serde::Serialize) -> anyhow::Result<()> {
    use std::io::Write;
    let text = serde_json::to_string(report).context("encoding the report")?;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(e).context("printing the report")
        }
        _ => Ok(()),
    }
}

/// The run summary a `simulate`, `launch` or `report` prints: the verdict, the bounds, the
/// manoeuvres, Table 1 and the guards.
pub fn print_simulation(command: &str, cfg: &Config, r: &SimulationReport) {
    let s = &r.summary;
    let f = &s.final_errors;
    let [tx, ty, th] = cfg.scenario.target;
    let [sx, sy, sh] = cfg.scenario.start;
    println!(
        "cfmmr {command}: {} axles, Case {}, {:.1} s, {} steps, start ({sx}, {sy}, {sh}) -> target ({tx}, {ty}, {th})",
        r.n_axles, r.case, r.duration_s, s.steps
    );
    let verdict = if s.converged {
        "converged"
    } else {
        "NOT converged"
    };
    match s.time_to_5cm_s {
        Some(t) => println!("  {verdict}: actual error below 5 cm from t = {t:.3} s"),
        None => println!(
            "  {verdict}: actual error {:.4} m at the end",
            f.actual_x_m.hypot(f.actual_y_m)
        ),
    }
    let since = s.time_to_converge_s.map_or_else(
        || "not at the end".to_owned(),
        |t| format!("from t = {t:.3} s"),
    );
    println!(
        "  whole train: heading error {:.4} rad (limit 0.1), largest axle offset from its slot {:.4} m (limit 0.10), all three {since}",
        f.heading_error_rad, f.max_axle_offset_m
    );
    println!(
        "  bounds: the law's command max speed {:.4} m/s (v_max {}), max |curvature| {:.4} 1/m (kappa_max {})",
        s.max_speed_mps,
        cfg.kinematic.v_max_mps,
        s.max_abs_curvature_per_m,
        cfg.kinematic.kappa_max_per_m,
    );
    println!(
        "          axles' references speed {:.4} to {:.4} m/s, max |curvature| {:.4} 1/m; {} steps out of bounds, {} of them by an axle",
        s.min_axle_speed_mps,
        s.max_axle_speed_mps,
        s.max_axle_abs_curvature_per_m,
        s.bound_violations,
        s.axle_bound_violations
    );
    println!("  manoeuvres: {}", r.manoeuvres);
    for m in &r.manoeuvre_log {
        println!(
            "    t = {:.3} s ({}): {} path of {:.3} m from ({:.3}, {:.3}, {:.3}) to the staging pose ({:.3}, {:.3}, {:.3})",
            m.time_s,
            m.cause,
            m.path,
            m.length_m,
            m.start[0],
            m.start[1],
            m.start[2],
            m.staging[0],
            m.staging[1],
            m.staging[2]
        );
    }
    println!("  Table 1 (final; positions in the target frame, m and rad):");
    println!(
        "    e {:.4}  theta {:.4}  alpha {:.4}",
        f.e_m, f.theta_rad, f.alpha_rad
    );
    println!("    Xo-d {:.4}  Yo-d {:.4}", f.xo_d_m, f.yo_d_m);
    println!(
        "    odometry Xo {:.4}  Yo {:.4}  |Xo,Yo| {:.4}",
        f.odometry_x_m,
        f.odometry_y_m,
        f.odometry_x_m.hypot(f.odometry_y_m)
    );
    println!(
        "    actual   XA {:.4}  YA {:.4}  |XA,YA| {:.4}   DEV {:.4}",
        f.actual_x_m,
        f.actual_y_m,
        f.actual_x_m.hypot(f.actual_y_m),
        f.dev_m
    );
    let c = &r.counters;
    println!(
        "  guards: singular (13) {} steps, v clamped {}, kappa clamped {}; axle torque saturations {}, xi clamps {}",
        c.singular_denominator_steps,
        c.speed_clamp_steps,
        c.curvature_clamp_steps,
        c.axle_torque_saturations,
        c.axle_xi_clamps
    );
}

/// Percentiles of a histogram (us) in one line.
fn percentiles_line(p: &Percentiles) -> String {
    format!(
        "p50 {:>8.1}  p99 {:>8.1}  p99.9 {:>8.1}  max {:>8.1}",
        p.p50_us, p.p99_us, p.p99_9_us, p.max_us
    )
}

/// The per-node timing table of a telemetry report or a recording.
pub fn print_timing_table(nodes: &[NodeTiming], data_age: &Percentiles, skew: &Percentiles) {
    let p = percentiles_line;
    for n in nodes {
        println!(
            "    {:<11} wake {}   exec {}   deadline misses {}",
            n.node,
            p(&n.wake_latency),
            p(&n.execution),
            n.deadline_misses
        );
    }
    println!("    data age at actuation   {}", p(data_age));
    println!("    inter-axle skew         {}", p(skew));
}

/// A progress reporter for reading a log: a percentage on standard error when it is a terminal
/// and the file is large enough for the wait to be noticed.
pub fn progress(what: &'static str, file: &Path) -> impl FnMut(u64, u64) {
    use std::io::{IsTerminal, Write};
    let show = std::io::stderr().is_terminal();
    let name = file.display().to_string();
    move |done, total| {
        if show && total > 8 << 20 {
            let mut err = std::io::stderr();
            let _ = write!(err, "\r{what} {name}: {:>3} %", done * 100 / total.max(1));
            if done >= total {
                let _ = writeln!(err);
            }
        }
    }
}
