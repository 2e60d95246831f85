//! `cfmmr report`: a run's summary (the paper's Table 1 columns and the run-wide figures, as the
//! plant computed them), its per-node timing, and its plots, all from the recording.
//!
//! Plots (PNG and SVG each): the centre point's path with the wheels' paths and the target (the
//! paper's Fig. 6), the rear axle's angular velocity with its reference (Fig. 5), the speed and
//! the curvature with their bounds, and the latency histograms on log-log axes.
//!
//! The lines are gathered while the file is read ([`Lines`]), each decimated to what a plot can
//! show ([`Decimator`]), so a report of a day-long run holds as much as one of a minute.

use super::{RunLog, node_order, run_metadata};
use cfmmr_runtime::config::Config;
use cfmmr_runtime::node::report::NodeTiming;
use cfmmr_runtime::step::SimulationReport;
use cfmmr_runtime::wire::{AxleReferenceMsg, KinematicStatus, MAX_AXLES, TruthSample};
use cfmmr_telemetry::decimate::Decimator;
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

/// The lines of a run's plots, gathered from its control streams as they are read.
#[derive(Debug, Clone)]
pub struct Lines {
    /// The run's config.
    pub config: Config,
    /// The centre point O (x, y).
    centre: Decimator,
    /// Per axle, its left and right wheel (x, y).
    wheels: Vec<[Decimator; 2]>,
    /// The rear axle's index, its yaw rate and its reference (t, rad/s).
    rear: usize,
    omega: Decimator,
    omega_reference: Decimator,
    /// The commanded speed and curvature (t, value), and the time of the last status.
    speed: Decimator,
    kappa: Decimator,
    end_s: Option<f64>,
}

impl Lines {
    /// No line yet, of a run of `config`.
    pub fn new(config: &Config) -> Self {
        let n = config.robot.n_axles.min(MAX_AXLES);
        Self {
            config: config.clone(),
            centre: Decimator::default(),
            wheels: vec![[Decimator::default(), Decimator::default()]; n],
            rear: n.saturating_sub(1),
            omega: Decimator::default(),
            omega_reference: Decimator::default(),
            speed: Decimator::default(),
            kappa: Decimator::default(),
            end_s: None,
        }
    }

    /// A recorded `truth` sample: O, the wheels, the rear axle's yaw rate.
    pub fn truth(&mut self, t: &TruthSample) {
        self.centre.push((t.centre[0], t.centre[1]));
        let half_track = self.config.robot.half_track_m;
        for (axle, sides) in t.axles.iter().zip(&mut self.wheels) {
            let [x, y, h] = axle.pose;
            for (d, sign) in sides.iter_mut().zip([1.0, -1.0]) {
                d.push((
                    x - sign * half_track * h.sin(),
                    y + sign * half_track * h.cos(),
                ));
            }
        }
        if let Some(a) = t.axles.get(self.rear) {
            self.omega.push((t.sim_time_s, a.yaw_rate_radps));
        }
    }

    /// A recorded `reference/<i>` message.
    pub fn reference(&mut self, i: usize, r: &AxleReferenceMsg) {
        if i == self.rear {
            self.omega_reference.push((r.sim_time_s, r.omega_radps));
        }
    }

    /// A recorded `kinematic` status.
    pub fn status(&mut self, s: &KinematicStatus) {
        self.speed.push((s.sim_time_s, s.v_mps));
        self.kappa.push((s.sim_time_s, s.kappa_per_m));
        self.end_s = Some(s.sim_time_s);
    }
}

/// Builds the report of `path`, writing its plots into `out` (created if needed).
pub fn report(log: &RunLog, run: &Lines, out: &Path) -> Result<RunReport, PlotError> {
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

fn plots_of(log: &RunLog, run: &Lines) -> Vec<(&'static str, XyPlot)> {
    let mut plots = vec![
        ("path", path_plot(run)),
        ("rear_axle_omega", omega_plot(run)),
    ];
    plots.extend(bound_plots(run));
    plots.extend(timing_plots(log));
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
fn path_plot(run: &Lines) -> XyPlot {
    let c = &run.config;
    let mut path = vec![Series::line("centre point O", run.centre.points())];
    for (axle, sides) in run.wheels.iter().enumerate() {
        for (side, d) in ["left", "right"].iter().zip(sides) {
            path.push(Series::dashed(
                &format!("axle {} {side} wheel", axle + 1),
                d.points(),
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
fn omega_plot(run: &Lines) -> XyPlot {
    let mut omega = vec![Series::line("rear axle, actual", run.omega.points())];
    if run.omega_reference.seen() > 0 {
        omega.push(Series::dashed(
            "rear axle, reference",
            run.omega_reference.points(),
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
fn bound_plots(run: &Lines) -> Vec<(&'static str, XyPlot)> {
    let end = run.end_s.unwrap_or(1.0);
    let bound = |name: &str, v: f64| Series::dashed(name, vec![(0.0, v), (end, v)]);
    let k = &run.config.kinematic;
    vec![
        (
            "speed",
            xy(
                "Commanded speed v of O and its bound",
                "time (s)",
                "v (m/s)",
                vec![
                    Series::line("v", run.speed.points()),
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
                    Series::line("kappa", run.kappa.points()),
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
fn timing_plots(log: &RunLog) -> Vec<(&'static str, XyPlot)> {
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
    if log.mode() != Some("lockstep") {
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
