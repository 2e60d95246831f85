//! Every value's range, one function per table; the error names the key, the value and the
//! allowed range. The plant and the controllers check their own parameters (RK4 stability and
//! the sampled-stability bound of the axle gains included); their keys are renamed to ours.

use super::{
    Config, ConfigLoadError, RealtimeConfig, RecordConfig, ScanConfig, ScenarioConfig, invalid,
};
use crate::wire::MAX_AXLES;
use cfmmr_controllers::Pose;
use cfmmr_controllers::axle::{AxleController, AxleGainsError};
use cfmmr_controllers::interaction::train_least_time_s;
use cfmmr_controllers::train::straight_slots;

/// `Ok` when `value` lies in `range`, else the error naming `key`.
fn within<T: PartialOrd + std::fmt::Display>(
    key: &str,
    value: T,
    range: std::ops::RangeInclusive<T>,
    allowed: &str,
) -> Result<(), ConfigLoadError> {
    if range.contains(&value) {
        Ok(())
    } else {
        Err(invalid(key, value, allowed))
    }
}

/// `Ok` when `value` is finite and in `(0, max]`, else the error naming `key`.
fn positive_up_to(key: &str, value: f64, max: f64, allowed: &str) -> Result<(), ConfigLoadError> {
    if value.is_finite() && value > 0.0 && value <= max {
        Ok(())
    } else {
        Err(invalid(key, value, allowed))
    }
}

/// A run's length `key`: in (0, 86400] s and at least one plant step.
fn run_length(key: &str, duration_s: f64, config: &Config) -> Result<(), ConfigLoadError> {
    positive_up_to(key, duration_s, 86_400.0, "must be in (0, 86400]")?;
    if config.steps_for(duration_s) == 0 {
        return Err(invalid(
            key,
            duration_s,
            format!(
                "is shorter than one plant step: must be at least 1 / rates.plant_hz = {} s",
                1.0 / f64::from(config.rates.plant_hz)
            ),
        ));
    }
    Ok(())
}

impl Config {
    /// Checks every value's range; the error names the key, the value and the allowed range.
    pub fn validate(&self) -> Result<(), ConfigLoadError> {
        within(
            "robot.n_axles",
            self.robot.n_axles,
            2..=MAX_AXLES,
            &format!("must be in [2, {MAX_AXLES}] (the wire messages hold {MAX_AXLES} axles)"),
        )?;
        self.validate_rates()?;
        // The plant checks its own parameters, RK4 stability included.
        self.plant_params()
            .validate()
            .map_err(super::convert::plant_error)?;
        self.validate_model()?;
        self.validate_kinematic()?;
        within(
            "plant.watchdog_periods",
            self.plant.watchdog_periods,
            1..=100_000,
            "must be in [1, 100000]",
        )?;
        self.validate_axle_controller()?;
        self.scenario.validate(self)?;
        self.validate_train()?;
        self.realtime.validate()?;
        self.campaign.validate(self)?;
        self.record.validate()?;
        within(
            "live.max_rate_hz",
            self.live.max_rate_hz,
            0..=100_000,
            "must be in [0, 100000] (0: every sample)",
        )?;
        self.scan.validate()
    }

    /// `[rates]`: the controllers' rates divide the plant's.
    fn validate_rates(&self) -> Result<(), ConfigLoadError> {
        let rates = &self.rates;
        within(
            "rates.plant_hz",
            rates.plant_hz,
            1..=100_000,
            "must be in [1, 100000]",
        )?;
        for (key, hz) in [
            ("rates.kinematic_hz", rates.kinematic_hz),
            ("rates.axle_hz", rates.axle_hz),
        ] {
            if hz == 0 || hz > rates.plant_hz || !rates.plant_hz.is_multiple_of(hz) {
                return Err(invalid(
                    key,
                    hz,
                    format!(
                        "must divide rates.plant_hz = {} (controllers run every k-th plant step)",
                        rates.plant_hz
                    ),
                ));
            }
        }
        let fix = self.sensors.pose_fix_hz;
        if fix > rates.plant_hz || (fix > 0 && !rates.plant_hz.is_multiple_of(fix)) {
            return Err(invalid(
                "sensors.pose_fix_hz",
                fix,
                format!(
                    "must be 0 (no fix) or divide rates.plant_hz = {} (a fix comes with a plant step)",
                    rates.plant_hz
                ),
            ));
        }
        Ok(())
    }

    /// `[model]`: what the controllers believe, each within a factor of 2 of the `[robot]` truth
    /// (a model further off is not a mismatch but another robot).
    fn validate_model(&self) -> Result<(), ConfigLoadError> {
        let (m, r) = (&self.model, &self.robot);
        for (key, model, truth) in [
            ("model.mass_kg", m.mass_kg, r.mass_kg),
            ("model.inertia_kgm2", m.inertia_kgm2, r.inertia_kgm2),
            ("model.wheel_radius_m", m.wheel_radius_m, r.wheel_radius_m),
            ("model.half_track_m", m.half_track_m, r.half_track_m),
        ] {
            if let Some(v) = model
                && !(v.is_finite() && v >= 0.5 * truth && v <= 2.0 * truth)
            {
                return Err(invalid(
                    key,
                    v,
                    format!(
                        "must be in [{}, {}] (within a factor of 2 of the robot's {truth})",
                        0.5 * truth,
                        2.0 * truth
                    ),
                ));
            }
        }
        if let Some(mu) = m.friction_coefficient
            && !(mu.is_finite() && (0.0..=10.0).contains(&mu))
        {
            return Err(invalid(
                "model.friction_coefficient",
                mu,
                "must be in [0, 10] (0: no traction control)",
            ));
        }
        Ok(())
    }

    /// `[kinematic]`: the law's limits, the supervisor and the cascade filter.
    fn validate_kinematic(&self) -> Result<(), ConfigLoadError> {
        let limits = self.kinematic_limits();
        limits
            .validate()
            .map_err(|e| invalid(&format!("kinematic.{}", e.key), e.value, e.allowed))?;
        self.supervisor_params()
            .validate(&limits)
            .map_err(|e| invalid(&format!("kinematic.{}", e.key), e.value, e.allowed))?;
        let psi = self.kinematic.psi_filter_s;
        if !(psi.is_finite() && (0.0..=10.0).contains(&psi)) {
            return Err(invalid("kinematic.psi_filter_s", psi, "must be in [0, 10]"));
        }
        let rate = self.kinematic.bend_rate_per_m;
        if !(rate.is_finite() && (0.0..=1e4).contains(&rate)) {
            return Err(invalid(
                "kinematic.bend_rate_per_m",
                rate,
                "must be in [0, 10000] (0: the paper's (35) at every step)",
            ));
        }
        Ok(())
    }

    /// A train of three or more axles can reach its target, or is refused before the run: its
    /// leader is staged by the supervisor so the train ends straight, on a fixed target, within
    /// the run's length.
    fn validate_train(&self) -> Result<(), ConfigLoadError> {
        let n = self.robot.n_axles;
        if n <= 2 {
            return Ok(());
        }
        let why = format!(
            "a train of {n} axles ends straight on its target only through the supervisor's staging (ARCHITECTURE.md, \"Trains\")"
        );
        let k = &self.kinematic;
        if !k.supervisor {
            return Err(invalid(
                "kinematic.supervisor",
                k.supervisor,
                format!("must be true: {why}"),
            ));
        }
        if k.supervisor_max_manoeuvres == 0 {
            return Err(invalid(
                "kinematic.supervisor_max_manoeuvres",
                k.supervisor_max_manoeuvres,
                format!("must be at least 1: {why}"),
            ));
        }
        if k.v_des_mps != 0.0 {
            return Err(invalid(
                "kinematic.v_des_mps",
                k.v_des_mps,
                format!(
                    "must be 0 for a train of {n} axles (a moving target is followed by two axles only)"
                ),
            ));
        }
        let Some(case) = self.case() else {
            return Ok(());
        };
        let mut shape = vec![Pose::default(); n];
        straight_slots(self.start_pose(), self.frame.length_m, &mut shape);
        let least = train_least_time_s(&self.layer_params(case), self.target_pose(), &shape);
        match least {
            Some(t) if self.scenario.duration_s < t => Err(invalid(
                "scenario.duration_s",
                self.scenario.duration_s,
                format!(
                    "is too short for a train of {n} axles to reach its target: its staging manoeuvre at kinematic.supervisor_speed_mps and the straight drive in at v_max take at least {t:.1} s"
                ),
            )),
            _ => Ok(()),
        }
    }

    /// `[axle_controller]`: checked against the sampled-stability bound by constructing one.
    fn validate_axle_controller(&self) -> Result<(), ConfigLoadError> {
        within(
            "axle_controller.reference_timeout_periods",
            self.axle_controller.reference_timeout_periods,
            1..=100_000,
            "must be in [1, 100000] (kinematic periods)",
        )?;
        within(
            "axle_controller.speed_window_steps",
            self.axle_controller.speed_window_steps,
            1..=1000,
            "must be in [1, 1000] (1: one step's speed, the paper's)",
        )?;
        AxleController::new(
            self.axle_gains(),
            self.axle_model(),
            self.axle_dt_s(),
            Pose::default(),
        )
        .map(|_| ())
        .map_err(|e| {
            let (key, value) = match &e {
                AxleGainsError::NotPositive { key, value }
                | AxleGainsError::Negative { key, value } => (*key, *value),
                AxleGainsError::TooStiff { key, value, .. } => (*key, *value),
            };
            let text = e.to_string();
            let allowed = text
                .split_once(&format!("= {value} "))
                .map_or(text.clone(), |(_, rest)| rest.to_owned());
            invalid(&format!("axle_controller.{key}"), value, allowed)
        })
    }
}

impl ScenarioConfig {
    /// `[scenario]`: poses, the case and the run length.
    fn validate(&self, config: &Config) -> Result<(), ConfigLoadError> {
        for (key, pose) in [
            ("scenario.start", self.start),
            ("scenario.target", self.target),
        ] {
            if pose.iter().any(|v| !v.is_finite() || v.abs() > 1e6) {
                return Err(invalid(
                    key,
                    format!("{pose:?}"),
                    "must be [x_m, y_m, heading_rad], finite, |value| <= 1e6",
                ));
            }
        }
        if config.case().is_none() {
            return Err(invalid("scenario.case", self.case, "must be 1, 2 or 3"));
        }
        run_length("scenario.duration_s", self.duration_s, config)?;
        Ok(())
    }
}

impl RealtimeConfig {
    /// `[realtime]`: scheduling, phases and timeouts.
    fn validate(&self) -> Result<(), ConfigLoadError> {
        within(
            "realtime.priority",
            self.priority,
            0..=99,
            "must be in [0, 99] (0: SCHED_OTHER)",
        )?;
        if let Some(cpu) = self.cpus.iter().find(|c| **c >= 1024) {
            return Err(invalid(
                "realtime.cpus",
                cpu,
                "must hold CPU indices in [0, 1023]",
            ));
        }
        for (key, phase) in [
            ("realtime.kinematic_phase", self.kinematic_phase),
            ("realtime.axle_phase", self.axle_phase),
        ] {
            if !(phase.is_finite() && (0.0..1.0).contains(&phase)) {
                return Err(invalid(
                    key,
                    phase,
                    "must be in [0, 1) (a fraction of the plant period)",
                ));
            }
        }
        if self.axle_phase < self.kinematic_phase {
            return Err(invalid(
                "realtime.axle_phase",
                self.axle_phase,
                format!(
                    "must be >= realtime.kinematic_phase = {} (the axles act on the kinematic reference)",
                    self.kinematic_phase
                ),
            ));
        }
        within(
            "realtime.startup_ms",
            self.startup_ms,
            0..=60_000,
            "must be in [0, 60000]",
        )?;
        positive_up_to(
            "realtime.lockstep_timeout_s",
            self.lockstep_timeout_s,
            3600.0,
            "must be in (0, 3600]",
        )?;
        within(
            "realtime.telemetry_nice",
            self.telemetry_nice,
            0..=19,
            "must be in [0, 19]",
        )
    }
}

impl RecordConfig {
    /// `[record]`: compression, chunks and the queue.
    fn validate(&self) -> Result<(), ConfigLoadError> {
        within(
            "record.zstd_level",
            self.zstd_level,
            1..=19,
            "must be in [1, 19]",
        )?;
        within(
            "record.chunk_kib",
            self.chunk_kib,
            16..=65_536,
            "must be in [16, 65536]",
        )?;
        within(
            "record.flush_ms",
            self.flush_ms,
            0..=60_000,
            "must be in [0, 60000] (0: only when a chunk is full)",
        )?;
        within(
            "record.queue_len",
            self.queue_len,
            64..=1_048_576,
            "must be in [64, 1048576]",
        )?;
        within(
            "record.scene_hz",
            self.scene_hz,
            0..=1000,
            "must be in [0, 1000] (0: no scene)",
        )
    }
}

impl ScanConfig {
    /// `[scan]`: the grid of start poses.
    fn validate(&self) -> Result<(), ConfigLoadError> {
        let [lo, hi] = self.distance_range_m;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && hi >= lo && hi <= 1e3) {
            return Err(invalid(
                "scan.distance_range_m",
                format!("{:?}", self.distance_range_m),
                "must be [lo, hi] with 0 < lo <= hi <= 1000",
            ));
        }
        for (key, n) in [
            ("scan.distances", self.distances),
            ("scan.bearings", self.bearings),
            ("scan.headings", self.headings),
        ] {
            within(key, n, 1..=10_000, "must be in [1, 10000]")?;
        }
        positive_up_to(
            "scan.duration_s",
            self.duration_s,
            86_400.0,
            "must be in (0, 86400]",
        )?;
        within(
            "scan.threads",
            self.threads,
            0..=256,
            "must be in [0, 256] (0: one per core)",
        )
    }
}

impl super::CampaignConfig {
    /// `[campaign]`: the run count, the ranges drawn from, the cases and the run length.
    fn validate(&self, config: &Config) -> Result<(), ConfigLoadError> {
        within(
            "campaign.runs",
            self.runs,
            1..=10_000_000,
            "must be in [1, 10000000]",
        )?;
        let range_ok = |[lo, hi]: [f64; 2]| lo.is_finite() && hi.is_finite() && lo <= hi;
        for (key, range) in [
            ("campaign.mass_scale", self.mass_scale),
            ("campaign.inertia_scale", self.inertia_scale),
            ("campaign.wheel_radius_scale", self.wheel_radius_scale),
            ("campaign.half_track_scale", self.half_track_scale),
            ("campaign.disturbance_scale", self.disturbance_scale),
        ] {
            if !(range_ok(range) && range[0] > 0.0) {
                return Err(invalid(
                    key,
                    format!("{range:?}"),
                    "must be [lo, hi] with 0 < lo <= hi, finite (a scale)",
                ));
            }
        }
        let d = self.start_distance_m;
        if !(range_ok(d) && d[0] >= 0.0 && d[1] <= 1e3) {
            return Err(invalid(
                "campaign.start_distance_m",
                format!("{d:?}"),
                "must be [lo, hi] with 0 <= lo <= hi <= 1000",
            ));
        }
        for (key, range) in [
            ("campaign.start_bearing_rad", self.start_bearing_rad),
            ("campaign.start_heading_rad", self.start_heading_rad),
        ] {
            if !(range_ok(range) && range[0] >= -1e3 && range[1] <= 1e3) {
                return Err(invalid(
                    key,
                    format!("{range:?}"),
                    "must be [lo, hi] with -1000 <= lo <= hi <= 1000, finite",
                ));
            }
        }
        let distinct = self
            .cases
            .iter()
            .enumerate()
            .all(|(i, c)| !self.cases[..i].contains(c));
        if self.cases.is_empty() || !distinct || self.cases.iter().any(|c| !(1..=3).contains(c)) {
            return Err(invalid(
                "campaign.cases",
                format!("{:?}", self.cases),
                "must be a non-empty list of distinct cases from 1, 2, 3",
            ));
        }
        if let Some(n) = &self.n_axles {
            let distinct = n.iter().enumerate().all(|(i, a)| !n[..i].contains(a));
            if n.is_empty() || !distinct || n.iter().any(|a| !(2..=MAX_AXLES).contains(a)) {
                return Err(invalid(
                    "campaign.n_axles",
                    format!("{n:?}"),
                    format!(
                        "must be a non-empty list of distinct axle counts from 2 to {MAX_AXLES}"
                    ),
                ));
            }
        }
        for (key, range, hi_max) in [
            (
                "campaign.encoder_noise_counts",
                self.encoder_noise_counts,
                1000.0,
            ),
            ("campaign.encoder_miss_rate", self.encoder_miss_rate, 100.0),
            (
                "campaign.friction_coefficient",
                self.friction_coefficient,
                10.0,
            ),
        ] {
            if let Some(r) = range
                && !(range_ok(r) && r[0] >= 0.0 && r[1] <= hi_max)
            {
                return Err(invalid(
                    key,
                    format!("{r:?}"),
                    format!("must be [lo, hi] with 0 <= lo <= hi <= {hi_max}"),
                ));
            }
        }
        if let Some(r) = self.tyre_scale
            && !(range_ok(r) && r[0] >= 0.5 && r[1] <= 1.5)
        {
            return Err(invalid(
                "campaign.tyre_scale",
                format!("{r:?}"),
                "must be [lo, hi] with 0.5 <= lo <= hi <= 1.5",
            ));
        }
        run_length("campaign.duration_s", self.duration_s, config)?;
        within(
            "campaign.threads",
            self.threads,
            0..=256,
            "must be in [0, 256] (0: one per core)",
        )
    }
}
