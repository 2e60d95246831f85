//! `cfmmr report`: a run's summary (the paper's Table 1 columns and the run-wide figures, as the
//! plant computed them), its per-node timing, and its plots, all from the recording.
//!
//! Plots (PNG and SVG each): the centre point's path with the wheels' paths and the target (the
//! paper's Fig. 6), the rear axle's angular velocity with its reference (Fig. 5), the speed and
//! the curvature with their bounds, and the latency histograms on log-log axes.

use super::{RecordedRun, RunLog, node_order, run_metadata};
use cfmmr_runtime::node::report::NodeTiming;
use cfmmr_runtime::step::SimulationReport;
use cfmmr_runtime::wire::MAX_AXLES;
use cfmmr_telemetry::plot::{PlotError, Series, XyPlot, histogram_points};
use cfmmr_telemetry::timing::Percentiles;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// The timing part of a report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReportTiming {
    /// Per node: wake-up latency and execution percentiles, deadline misses.
    pub nodes: Vec<NodeTiming>,
    /// Data age at actuation, all axles.
    pub data_age: Percentiles,
    /// Inter-axle actuation skew.
    pub actuation_skew: Percentiles,
    /// Events recorded.
    pub events: u64,
}

/// What `cfmmr report --json` prints: the summary `launch --json` printed for the run (its
/// fields at the top level), the run's mode and id, its timing, and the plots written.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    /// The plant's summary of the run, as recorded.
    #[serde(flatten)]
    pub summary: Option<SimulationReport>,
    /// `realtime` or `lockstep`.
    pub mode: String,
    /// The run id.
    pub run_id: String,
    /// The file.
    pub file: String,
    /// What cut the file short, if anything.
    pub damage: Option<String>,
    /// Timing from the recorded messages.
    pub telemetry: ReportTiming,
    /// The plots written.
    pub plots: Vec<String>,
}

/// Builds the report of `path`, writing its plots into `out` (created if needed).
pub fn report(log: &RunLog, run: &RecordedRun, out: &Path) -> Result<RunReport, PlotError> {
    std::fs::create_dir_all(out).map_err(|e| PlotError {
        path: out.display().to_string(),
        message: e.to_string(),
    })?;
    let meta = |k: &str| run_metadata(&log.scan, k).unwrap_or_default().to_owned();
    let mut plots = Vec::new();
    for plot in plots_of(log, run) {
        let (stem, p) = plot;
        plots.extend(p.write(out, stem)?.iter().map(|f| f.display().to_string()));
    }
    let jitter = log.jitter();
    Ok(RunReport {
        summary: log.summary.clone(),
        mode: meta("mode"),
        run_id: meta("run_id"),
        file: log.path.clone(),
        damage: log.scan.damage.clone(),
        telemetry: ReportTiming {
            nodes: jitter.nodes,
            data_age: jitter.data_age,
            actuation_skew: jitter.actuation_skew,
            events: jitter.events,
        },
        plots,
    })
}

/// The default output directory of a report: `<file stem>-report` beside the file.
pub fn default_out_dir(file: &Path) -> PathBuf {
    let stem = file
        .file_stem()
        .map_or_else(|| "run".into(), |s| s.to_string_lossy().into_owned());
    file.with_file_name(format!("{stem}-report"))
}

fn plots_of(log: &RunLog, run: &RecordedRun) -> Vec<(&'static str, XyPlot)> {
    let mut plots = vec![
        ("path", path_plot(run)),
        ("rear_axle_omega", omega_plot(run)),
    ];
    plots.extend(bound_plots(run));
    plots.extend(timing_plots(log, run));
    plots
}

/// An x-y plot with linear axes.
fn xy(title: &str, x: &str, y: &str, series: Vec<Series>, equal: bool) -> XyPlot {
    XyPlot {
        title: title.to_owned(),
        x_label: x.to_owned(),
        y_label: y.to_owned(),
        series,
        equal_aspect: equal,
        log_log: false,
        legend_lower_right: equal,
    }
}

/// Fig. 6: the path of O, the wheels' paths, the target and the start.
fn path_plot(run: &RecordedRun) -> XyPlot {
    let c = &run.config;
    let n = c.robot.n_axles;
    let half_track = c.robot.half_track_m;
    let mut path = vec![Series::line(
        "centre point O",
        run.truth
            .iter()
            .map(|t| (t.centre[0], t.centre[1]))
            .collect(),
    )];
    for axle in 0..n.min(MAX_AXLES) {
        for (side, sign) in [("left", 1.0), ("right", -1.0)] {
            let wheel = run
                .truth
                .iter()
                .map(|t| {
                    let [x, y, h] = t.axles[axle].pose;
                    (
                        x - sign * half_track * h.sin(),
                        y + sign * half_track * h.cos(),
                    )
                })
                .collect();
            path.push(Series::dashed(
                &format!("axle {} {side} wheel", axle + 1),
                wheel,
            ));
        }
    }
    let [tx, ty, _] = c.scenario.target;
    let [sx, sy, _] = c.scenario.start;
    path.push(Series::markers("target", vec![(tx, ty)]));
    path.push(Series::markers("start", vec![(sx, sy)]));
    xy(
        "Paths of the centre point and the wheels (Fig. 6)",
        "x (m)",
        "y (m)",
        path,
        true,
    )
}

/// Fig. 5: the rear axle's angular velocity and its reference.
fn omega_plot(run: &RecordedRun) -> XyPlot {
    let n = run.config.robot.n_axles;
    let rear = n.saturating_sub(1).min(MAX_AXLES - 1);
    let mut omega = vec![Series::line(
        "rear axle, actual",
        run.truth
            .iter()
            .map(|t| (t.sim_time_s, t.axles[rear].yaw_rate_radps))
            .collect(),
    )];
    if let Some(refs) = run.references.get(rear) {
        omega.push(Series::dashed(
            "rear axle, reference",
            refs.iter().map(|r| (r.sim_time_s, r.omega_radps)).collect(),
        ));
    }
    xy(
        "Rear axle angular velocity (Fig. 5)",
        "time (s)",
        "angular velocity (rad/s)",
        omega,
        false,
    )
}

/// The commanded speed and curvature with their bounds.
fn bound_plots(run: &RecordedRun) -> Vec<(&'static str, XyPlot)> {
    let end = run.kinematic.last().map_or(1.0, |s| s.sim_time_s);
    let bound = |name: &str, v: f64| Series::dashed(name, vec![(0.0, v), (end, v)]);
    let k = &run.config.kinematic;
    let speed: Vec<(f64, f64)> = run
        .kinematic
        .iter()
        .map(|s| (s.sim_time_s, s.v_mps))
        .collect();
    let kappa: Vec<(f64, f64)> = run
        .kinematic
        .iter()
        .map(|s| (s.sim_time_s, s.kappa_per_m))
        .collect();
    vec![
        (
            "speed",
            xy(
                "Commanded speed v of O and its bound",
                "time (s)",
                "v (m/s)",
                vec![
                    Series::line("v", speed),
                    bound("v_max", k.v_max_mps),
                    bound("0", 0.0),
                ],
                false,
            ),
        ),
        (
            "curvature",
            xy(
                "Commanded curvature of O and its bounds",
                "time (s)",
                "curvature (1/m)",
                vec![
                    Series::line("kappa", kappa),
                    bound("+kappa_max", k.kappa_max_per_m),
                    bound("-kappa_max", -k.kappa_max_per_m),
                ],
                false,
            ),
        ),
    ]
}

/// A log-log plot of latency histograms.
fn log_log(title: &str, y: &str, series: Vec<Series>) -> XyPlot {
    XyPlot {
        title: title.to_owned(),
        x_label: "latency (us)".into(),
        y_label: y.to_owned(),
        series,
        equal_aspect: false,
        log_log: true,
        legend_lower_right: false,
    }
}

/// The latency histograms, log-log: wake-up latency (real time only: lockstep loops do not
/// sleep), execution time, data age and skew.
fn timing_plots(log: &RunLog, run: &RecordedRun) -> Vec<(&'static str, XyPlot)> {
    let snapshot = log.timing.snapshot(0, Some(Vec::new()));
    let mut histograms = snapshot.histograms.clone();
    histograms.sort_by_key(|h| node_order(h.name.split('/').next().unwrap_or("")));
    let hist = |title: &str, suffix: &str| {
        let series = histograms
            .iter()
            .filter_map(|h| {
                let name = h.name.strip_suffix(suffix)?;
                (!name.is_empty() && !h.buckets.is_empty())
                    .then(|| Series::line(name.trim_end_matches('/'), histogram_points(&h.buckets)))
            })
            .collect();
        log_log(title, "cycles", series)
    };
    let mut plots = Vec::new();
    if run.mode != "lockstep" {
        plots.push((
            "wake_latency",
            hist("Wake-up latency per node", "wake_latency"),
        ));
    }
    plots.push(("execution", hist("Execution time per node", "execution")));
    let named = |name: &str, label: &str| {
        snapshot
            .histograms
            .iter()
            .find(|h| h.name == name)
            .map(|h| Series::line(label, histogram_points(&h.buckets)))
    };
    let series = [
        named("data_age", "data age at actuation"),
        named("actuation_skew", "inter-axle skew"),
    ]
    .into_iter()
    .flatten()
    .collect();
    plots.push((
        "data_age",
        log_log(
            "Data age at actuation and inter-axle skew",
            "samples",
            series,
        ),
    ));
    plots
}
