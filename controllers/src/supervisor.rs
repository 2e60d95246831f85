//! Beyond the paper: a supervisor in the kinematic layer that reaches the target from any start pose.
//!
//! The law (13)-(14) needs the robot outside the convergence circles and can stall under the
//! curvature bound (v -> 0 while the heading is still wrong), or drive away for good when the robot
//! points straight away from the target (theta + alpha = 0 with alpha = +-pi is an equilibrium of
//! (11)). The paper's remedy (end of Sect. III.B) is to first move to a conforming pose and then
//! manoeuvre from that new initial condition. The supervisor does exactly that:
//! 1. it detects trouble: inside the circles (z < 0) or a singular denominator of (13) when (13)
//!    takes over, or no progress (e did not shrink by `progress_min_m` within `progress_window_s`)
//!    while the robot is farther than `done_radius_m` from the target and either off the path
//!    manifold (|theta + alpha| > 0.1 rad), facing away (cos alpha < 0) or inside the circles
//!    (z < 0, where v = 0 for good): the law's own final approach along the manifold is slow but
//!    not stuck;
//! 2. it plans the shortest forward path of bounded curvature (a Dubins path, turning radius r of
//!    (7), so |kappa| = 1/r <= kappa_max) to the staging pose `standoff_m` behind the target, facing
//!    it, where e = standoff, theta = alpha = 0: the law then drives straight in;
//! 3. it follows that path at `speed_mps` <= v_max, steering back onto it from the fed-back pose
//!    (a path-following correction, [`follow`]; in Case 1 the fed-back pose is the plan's own and
//!    the command is exactly the plan's), then hands back to (13) with e(0) taken anew.
//!
//! A train of three or more axles ends straight on its slots only if its front axle, which leads
//! (`crate::train`), drives the last (n - 1) L straight in: with `final_straight_m` set, the staging
//! pose lies that much farther back, and the first step stages the leader unless the train already
//! stands on the target's line ([`KinematicController::waive_staging`]).
//!
//! The bounds v in [0, v_max] and |kappa| <= kappa_max hold at every step in both modes.

use crate::geometry::Pose;
use crate::kinematic::{
    KinematicCommand, KinematicLimits, LawGuards, PolarError, bounded_law, reference_motion,
};
use dubins_paths::f64::{DubinsPath, PosRot};
use dubins_paths::{PathType, SegmentType};
use thiserror::Error;

/// |theta + alpha| within which the robot counts as on the path manifold (7) (rad).
pub const MANIFOLD_TOLERANCE_RAD: f64 = 0.1;

/// Parameters of the supervisor, validated by [`SupervisorParams::validate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisorParams {
    /// Off: the bare law (13)-(14), as in the paper.
    pub enabled: bool,
    /// Distance of the staging pose behind the target (m).
    pub standoff_m: f64,
    /// Window over which e must shrink by `progress_min_m` (s).
    pub progress_window_s: f64,
    /// Progress expected within a window (m).
    pub progress_min_m: f64,
    /// Beyond the first rule: a window that closes less than e window / horizon is a creep
    /// (the approach would take longer than this), whatever the manifold says (s); 0: off.
    pub progress_horizon_s: f64,
    /// Within this distance of the target the supervisor does not intervene (m).
    pub done_radius_m: f64,
    /// Speed along the manoeuvre (m/s), at most v_max.
    pub speed_mps: f64,
    /// Manoeuvres allowed in one run; after that the law runs alone.
    pub max_manoeuvres: u32,
    /// A straight final segment the law must drive in before the target, added to the standoff;
    /// when > 0 the run starts with a staging manoeuvre (m). 0 for two axles; (n - 1) L for a
    /// train, set by the kinematic layer, not a config key.
    pub final_straight_m: f64,
    /// Once the law brings the robot within this distance of the target it parks (v = kappa =
    /// 0) until pushed farther than `done_radius_m` away (m). 0 (off) for two axles, as in the
    /// paper; set by the kinematic layer for a train, not a config key: near the target (13)'s
    /// final approach has v ~ 0 and kappa at its bound, and the frame's forces nudge a train's
    /// leader along until the law drives it past.
    pub park_radius_m: f64,
}

impl Default for SupervisorParams {
    fn default() -> Self {
        Self {
            enabled: true,
            standoff_m: 0.7,
            progress_window_s: 3.0,
            progress_min_m: 0.01,
            progress_horizon_s: 20.0,
            done_radius_m: 0.04,
            speed_mps: 0.4,
            max_manoeuvres: 4,
            final_straight_m: 0.0,
            park_radius_m: 0.0,
        }
    }
}

/// A supervisor parameter outside its allowed range.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("kinematic.{key} = {value} {allowed}")]
pub struct SupervisorParamsError {
    /// The offending key, without the `kinematic.` prefix.
    pub key: &'static str,
    /// Its value.
    pub value: f64,
    /// The allowed range.
    pub allowed: String,
}

impl SupervisorParams {
    /// Checks every field against `limits`; the error names the key, value and range.
    pub fn validate(&self, limits: &KinematicLimits) -> Result<(), SupervisorParamsError> {
        let check = |key, value: f64, lo: f64, hi: f64| {
            if value.is_finite() && value > lo && value <= hi {
                Ok(())
            } else {
                Err(SupervisorParamsError {
                    key,
                    value,
                    allowed: format!("must be in ({lo}, {hi}]"),
                })
            }
        };
        check("supervisor_standoff_m", self.standoff_m, 0.0, 100.0)?;
        check(
            "supervisor_progress_window_s",
            self.progress_window_s,
            0.0,
            3600.0,
        )?;
        check("supervisor_progress_min_m", self.progress_min_m, 0.0, 10.0)?;
        if !(self.progress_horizon_s.is_finite()
            && (0.0..=3600.0).contains(&self.progress_horizon_s))
        {
            return Err(SupervisorParamsError {
                key: "supervisor_progress_horizon_s",
                value: self.progress_horizon_s,
                allowed: "must be in [0, 3600] (0: off)".into(),
            });
        }
        check("supervisor_done_radius_m", self.done_radius_m, 0.0, 10.0)?;
        check(
            "supervisor_speed_mps",
            self.speed_mps,
            0.0,
            limits.v_max_mps,
        )?;
        for (key, value) in [
            ("final_straight_m", self.final_straight_m),
            ("park_radius_m", self.park_radius_m),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(SupervisorParamsError {
                    key,
                    value,
                    allowed: "must be finite and >= 0".into(),
                });
            }
        }
        Ok(())
    }
}

/// What the kinematic layer is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Mode {
    /// The law (13)-(14).
    #[default]
    Law,
    /// Following a Dubins path to the staging pose.
    Manoeuvre,
    /// Parked on the target (a train, within `park_radius_m`): v = kappa = 0.
    Parked,
}

/// Why a manoeuvre started.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ManoeuvreCause {
    /// Inside the convergence circles (z < 0) or a singular (13) when the law took over.
    NonConformingStart,
    /// No progress within the window: a stall, or driving away.
    NoProgress,
    /// A train's leader is staged at the start so the train drives its last (n - 1) L straight.
    Staging,
}

impl ManoeuvreCause {
    /// The cause's code on the wire (`KinematicStatus::manoeuvre_cause`).
    pub fn code(self) -> u64 {
        match self {
            Self::NonConformingStart => 0,
            Self::NoProgress => 1,
            Self::Staging => 2,
        }
    }

    /// The cause's name in reports, by its wire code.
    pub fn name_of(code: u64) -> &'static str {
        match code {
            0 => "non_conforming_start",
            1 => "no_progress",
            2 => "staging",
            _ => "?",
        }
    }
}

/// Counters of the kinematic layer over a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct KinematicCounters {
    /// Manoeuvres started.
    pub manoeuvres: u32,
    /// Of those, started because the law took over from a non-conforming pose.
    pub non_conforming_starts: u32,
    /// Of those, started because of no progress.
    pub no_progress: u32,
    /// Of those, a train's staging at the start.
    pub staging: u32,
    /// Steps at which (13)'s denominator was singular (v set to 0).
    pub singular_denominator_steps: u64,
    /// Steps at which z < 0 (inside the convergence circles: tanh(z) < 0 pulls v to 0).
    pub inside_circle_steps: u64,
    /// Steps at which (13)'s v was clamped into [0, v_max].
    pub speed_clamp_steps: u64,
    /// Steps at which kappa was clamped into [-kappa_max, kappa_max].
    pub curvature_clamp_steps: u64,
}

/// One step's output of the kinematic layer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KinematicOutput {
    /// The bounded command for O.
    pub cmd: KinematicCommand,
    /// The polar error (6) the step saw.
    pub err: PolarError,
    /// The mode the step ran in.
    pub mode: Mode,
    /// Set on the step a manoeuvre started.
    pub started: Option<ManoeuvreCause>,
}

/// What one manoeuvre did, for the run's report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ManoeuvreRecord {
    /// Time since the controller started when the manoeuvre began (s).
    pub time_s: f64,
    /// Why it began.
    pub cause: ManoeuvreCause,
    /// The Dubins word of the path, e.g. "LSR".
    pub path: &'static str,
    /// Length of the path (m).
    pub length_m: f64,
    /// The pose it started from.
    pub from: Pose,
    /// The staging pose it drove to.
    pub staging: Pose,
}

#[derive(Debug, Clone, Copy)]
struct Plan {
    /// Curvature and length of the three segments.
    segments: [(f64, f64); 3],
    /// The plan's arc length reached.
    travelled_m: f64,
    /// The plan's pose at `travelled_m`.
    reference: Pose,
}

/// The kinematic controller: the law (13)-(14) under the supervisor. Pure: time comes in as `dt_s`.
#[derive(Debug, Clone)]
pub struct KinematicController {
    limits: KinematicLimits,
    sup: SupervisorParams,
    target: Pose,
    e0_m: Option<f64>,
    plan: Option<Plan>,
    time_s: f64,
    checkpoint: (f64, f64),
    counters: KinematicCounters,
    log: Vec<ManoeuvreRecord>,
    stage_first: bool,
    parked: bool,
    /// The curvature of the last law command at or above `rest_speed_mps`.
    moving_kappa: f64,
}

impl KinematicController {
    /// A controller regulating to `target`. Parameters must have been validated.
    pub fn new(limits: KinematicLimits, sup: SupervisorParams, target: Pose) -> Self {
        Self {
            limits,
            sup,
            target,
            e0_m: None,
            plan: None,
            time_s: 0.0,
            checkpoint: (0.0, f64::INFINITY),
            counters: KinematicCounters::default(),
            // Sized once: recording a manoeuvre never allocates in the loop.
            log: Vec::with_capacity(sup.max_manoeuvres as usize),
            stage_first: sup.final_straight_m > 0.0,
            parked: false,
            moving_kappa: 0.0,
        }
    }

    /// The train already stands on the target's line: no staging at the start.
    pub fn waive_staging(&mut self) {
        self.stage_first = false;
    }

    /// The staging pose every manoeuvre drives to: `standoff_m + final_straight_m` behind the
    /// target, facing it.
    pub fn staging_pose(&self) -> Pose {
        let back = self.sup.standoff_m + self.sup.final_straight_m;
        let (s, c) = self.target.heading_rad.sin_cos();
        Pose::new(
            self.target.x_m - back * c,
            self.target.y_m - back * s,
            self.target.heading_rad,
        )
    }

    /// The length of the shortest path of bounded curvature from `pose` to the staging pose (m).
    pub fn staging_path_length_m(&self, pose: Pose) -> Option<f64> {
        let staging = self.staging_pose();
        DubinsPath::shortest_from(
            PosRot::from_floats(pose.x_m, pose.y_m, pose.heading_rad),
            PosRot::from_floats(staging.x_m, staging.y_m, staging.heading_rad),
            self.limits.radius_m,
        )
        .ok()
        .map(|p| p.length())
    }

    /// Every manoeuvre so far, in order.
    pub fn manoeuvre_log(&self) -> &[ManoeuvreRecord] {
        &self.log
    }

    /// The target (the reference frame R; it moves when v_des > 0).
    pub fn target(&self) -> Pose {
        self.target
    }

    /// Counters so far.
    pub fn counters(&self) -> KinematicCounters {
        self.counters
    }

    /// The limits the controller holds.
    pub fn limits(&self) -> &KinematicLimits {
        &self.limits
    }

    /// One step: the command for O at `pose` (the pose the interaction case feeds back), held for `dt_s`.
    pub fn step(&mut self, pose: Pose, dt_s: f64) -> KinematicOutput {
        let err = PolarError::of(pose, self.target);
        let mut started = None;
        // A train stages its leader first even when the leader starts on its slot: the rest of
        // the train need not.
        if self.plan.is_none()
            && self.sup.enabled
            && (err.e_m > self.sup.done_radius_m || self.stage_first)
        {
            started = self.trouble(err);
            if let Some(cause) = started {
                self.start_manoeuvre(pose, cause);
            }
        }
        let parked = self.plan.is_none() && self.parked(err);
        let (cmd, mode) = match self.plan.as_mut() {
            Some(plan) => {
                let (cmd, clamped) = follow(
                    plan,
                    pose,
                    self.sup.speed_mps,
                    self.limits.kappa_max_per_m,
                    self.limits.radius_m,
                );
                self.counters.curvature_clamp_steps += u64::from(clamped);
                plan.advance(self.sup.speed_mps, dt_s);
                (cmd, Mode::Manoeuvre)
            }
            None if parked => (KinematicCommand::default(), Mode::Parked),
            None => {
                let e0 = *self.e0_m.get_or_insert(err.e_m);
                let (mut cmd, guards) = bounded_law(&self.limits, err, e0);
                self.count(guards);
                // Beyond the paper (`KinematicLimits::rest_speed_mps`): at rest the curvature
                // holds.
                if cmd.v_mps < self.limits.rest_speed_mps {
                    cmd.kappa_per_m = self.moving_kappa;
                    cmd.phi_dot_radps = cmd.kappa_per_m * cmd.v_mps;
                }
                (cmd, Mode::Law)
            }
        };
        if cmd.v_mps >= self.limits.rest_speed_mps {
            self.moving_kappa = cmd.kappa_per_m;
        }
        if let Some(plan) = self.plan
            && plan.travelled_m >= plan.segments.iter().map(|s| s.1).sum::<f64>()
        {
            // Hand back to (13) from the new initial condition.
            self.plan = None;
            self.e0_m = None;
            self.checkpoint = (self.time_s, f64::INFINITY);
        }
        let (v_r, kappa_r) = reference_motion(&self.limits, err.e_m);
        if v_r != 0.0 {
            self.target = self.target.advance_arc(v_r, v_r * kappa_r, dt_s);
        }
        self.time_s += dt_s;
        KinematicOutput {
            cmd,
            err,
            mode,
            started,
        }
    }

    /// Whether the robot stays parked (law mode): it parks within `park_radius_m` of the target
    /// and leaves when farther than `done_radius_m`.
    fn parked(&mut self, err: PolarError) -> bool {
        if err.e_m <= self.sup.park_radius_m && self.e0_m.is_some() {
            self.parked = true;
        } else if err.e_m > self.sup.done_radius_m {
            self.parked = false;
        }
        self.parked
    }

    /// Decides whether the law is in trouble at this step (law mode, supervisor on).
    fn trouble(&mut self, err: PolarError) -> Option<ManoeuvreCause> {
        if self.counters.manoeuvres >= self.sup.max_manoeuvres {
            return None;
        }
        if self.stage_first {
            self.stage_first = false;
            return Some(ManoeuvreCause::Staging);
        }
        if self.e0_m.is_none() {
            // The law takes over now: is the pose conforming?
            let (_, guards) = bounded_law(&self.limits, err, err.e_m);
            if guards.inside_manifold || guards.singular_denominator {
                return Some(ManoeuvreCause::NonConformingStart);
            }
            self.checkpoint = (self.time_s, err.e_m);
            return None;
        }
        let (t0, e_at_t0) = self.checkpoint;
        if !e_at_t0.is_finite() {
            self.checkpoint = (self.time_s, err.e_m);
        } else if self.time_s - t0 >= self.sup.progress_window_s {
            // The law's own final approach is slow (v ~ k_1 z near the target) but runs on the
            // manifold (theta + alpha ~ 0) facing the target; a stall is off the manifold, and
            // driving away faces away (cos alpha < 0).
            let off_manifold = (err.theta_rad + err.alpha_rad).abs() > MANIFOLD_TOLERANCE_RAD;
            let facing_away = err.alpha_rad.cos() < 0.0;
            // Tracking errors can leave the robot just inside the circles near the target, where
            // tanh(z) < 0 holds v at 0 for good.
            let inside = err.manifold_gap_m(self.limits.radius_m, self.limits.epsilon) < 0.0;
            let progress = e_at_t0 - err.e_m;
            // On the manifold (13) can creep as well as stall: v ~ tanh(z) with z ~ 0, and the
            // heading corrects at phi_dot <= kappa_max v. A window that closes less than
            // e / horizon of the distance per second would need longer than the horizon to
            // arrive: a creep, which staging and a straight approach end in seconds.
            // Within twice the done radius the last centimetres of a sound approach are slow
            // too (and a measured pose's noise is their size), and so is the straight final
            // approach a train's staging sets up, facing the target (|alpha| within the
            // manifold's tolerance): both are left to the first rule.
            let horizon = self.sup.progress_horizon_s;
            let creeping = horizon > 0.0
                && e_at_t0 > 2.0 * self.sup.done_radius_m
                && err.alpha_rad.abs() > MANIFOLD_TOLERANCE_RAD
                && progress < e_at_t0 * self.sup.progress_window_s / horizon;
            if progress < self.sup.progress_min_m && (off_manifold || facing_away || inside)
                || creeping
            {
                return Some(ManoeuvreCause::NoProgress);
            }
            self.checkpoint = (self.time_s, err.e_m);
        }
        None
    }

    fn start_manoeuvre(&mut self, pose: Pose, cause: ManoeuvreCause) {
        let staging = self.staging_pose();
        let staging = PosRot::from_floats(staging.x_m, staging.y_m, staging.heading_rad);
        let start = PosRot::from_floats(pose.x_m, pose.y_m, pose.heading_rad);
        let rho = self.limits.radius_m;
        // A shortest path exists for every pair of poses (LSL and RSR always do); should the
        // library find none, the law keeps control and the no-progress rule tries again later.
        let Ok(path) = DubinsPath::shortest_from(start, staging, rho) else {
            self.checkpoint = (self.time_s, f64::INFINITY);
            return;
        };
        let types = path.path_type.to_segment_types();
        let mut segments = [(0.0, 0.0); 3];
        for (i, seg) in segments.iter_mut().enumerate() {
            let kappa = match types[i] {
                SegmentType::L => 1.0 / rho,
                SegmentType::R => -1.0 / rho,
                SegmentType::S => 0.0,
            };
            *seg = (kappa, path.segment_length(i));
        }
        self.plan = Some(Plan {
            segments,
            travelled_m: 0.0,
            reference: pose,
        });
        self.counters.manoeuvres += 1;
        let path = match path.path_type {
            PathType::LSL => "LSL",
            PathType::LSR => "LSR",
            PathType::RSL => "RSL",
            PathType::RSR => "RSR",
            PathType::RLR => "RLR",
            PathType::LRL => "LRL",
        };
        let record = ManoeuvreRecord {
            time_s: self.time_s,
            cause,
            path,
            length_m: segments.iter().map(|s| s.1).sum(),
            from: pose,
            staging: Pose::new(staging.x(), staging.y(), staging.rot()),
        };
        // Capacity is max_manoeuvres, and no more are started: this push never reallocates.
        if self.log.len() < self.log.capacity() {
            self.log.push(record);
        }
        match cause {
            ManoeuvreCause::NonConformingStart => self.counters.non_conforming_starts += 1,
            ManoeuvreCause::NoProgress => self.counters.no_progress += 1,
            ManoeuvreCause::Staging => self.counters.staging += 1,
        }
    }

    fn count(&mut self, guards: LawGuards) {
        let c = &mut self.counters;
        c.singular_denominator_steps += u64::from(guards.singular_denominator);
        c.inside_circle_steps += u64::from(guards.inside_manifold);
        c.speed_clamp_steps += u64::from(guards.speed_clamped);
        c.curvature_clamp_steps += u64::from(guards.curvature_clamped);
    }
}

impl Plan {
    /// The curvature of the segment at the plan's arc length.
    fn curvature(&self) -> f64 {
        let mut end = 0.0;
        let mut kappa = 0.0;
        for &(k, len) in &self.segments {
            end += len;
            kappa = k;
            if self.travelled_m < end {
                break;
            }
        }
        kappa
    }

    /// Moves the plan's point by `ds_m` along its current segment (backward when negative).
    fn slide(&mut self, ds_m: f64) {
        self.reference = self.reference.advance_arc(1.0, self.curvature(), ds_m);
        self.travelled_m += ds_m;
    }

    /// Advances the plan's point over one period at the manoeuvre's speed.
    fn advance(&mut self, speed_mps: f64, dt_s: f64) {
        let kappa = self.curvature();
        self.reference = self
            .reference
            .advance_arc(speed_mps, kappa * speed_mps, dt_s);
        self.travelled_m += speed_mps * dt_s;
    }
}

/// The command along a plan from the fed-back `pose`: the plan's point first slides to the pose's
/// projection on it (so a lagging robot is not pulled across a bend), then the curvature is the
/// segment's plus a path-following correction of the lateral and heading errors,
/// kappa = kappa_p - y / l^2 - 2 sin(e_phi) / l with l = `length_m` (critically damped over l of
/// travel), clamped to +-`kappa_max`. In Case 1 the pose is the plan's own, both errors are exactly
/// zero and the command is the segment's. Returns the command and whether it was clamped.
fn follow(
    plan: &mut Plan,
    pose: Pose,
    speed_mps: f64,
    kappa_max: f64,
    length_m: f64,
) -> (KinematicCommand, bool) {
    let along = pose.relative_to(plan.reference).x_m;
    if along != 0.0 {
        plan.slide(along);
    }
    let e = pose.relative_to(plan.reference);
    let wanted =
        plan.curvature() - e.y_m / (length_m * length_m) - 2.0 * e.heading_rad.sin() / length_m;
    let kappa = wanted.clamp(-kappa_max, kappa_max);
    (
        KinematicCommand {
            v_mps: speed_mps,
            kappa_per_m: kappa,
            phi_dot_radps: kappa * speed_mps,
        },
        kappa != wanted,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(
        start: Pose,
        target: Pose,
        sup: SupervisorParams,
        seconds: f64,
    ) -> (Pose, KinematicCounters) {
        let limits = KinematicLimits {
            radius_m: 0.35,
            ..KinematicLimits::default()
        };
        let mut k = KinematicController::new(limits, sup, target);
        let dt = 0.002;
        let mut p = start;
        for _ in 0..(seconds / dt) as usize {
            let out = k.step(p, dt);
            assert!(out.cmd.v_mps >= 0.0 && out.cmd.v_mps <= limits.v_max_mps);
            assert!(out.cmd.kappa_per_m.abs() <= limits.kappa_max_per_m);
            p = p.advance_arc(out.cmd.v_mps, out.cmd.phi_dot_radps, dt);
        }
        (p, k.counters())
    }

    /// Near the target (13)'s v vanishes and its curvature is the bound by the sign of a
    /// noise-sized phi_dot: below `rest_speed_mps` the command keeps the curvature it last
    /// moved with (0: the paper's, which follows the sign).
    #[test]
    fn below_the_rest_speed_the_curvature_holds() {
        let target = Pose::new(1.0, 0.0, 0.0);
        let sup = SupervisorParams {
            enabled: false,
            ..Default::default()
        };
        let far = Pose::new(0.0, 0.0, 0.0);
        // Just short of the target, headed off it one way and then the other.
        let near = [Pose::new(0.995, 0.0, 0.2), Pose::new(0.995, 0.0, -0.2)];
        for rest in [0.0, 0.005] {
            let limits = KinematicLimits {
                rest_speed_mps: rest,
                ..KinematicLimits::default()
            };
            let mut k = KinematicController::new(limits, sup, target);
            let moving = k.step(far, 0.001).cmd;
            assert!(moving.v_mps >= 0.005, "{moving:?}");
            for p in near {
                let (law, _) = bounded_law(&limits, PolarError::of(p, target), 1.0);
                assert!(law.v_mps < 0.005 && law.kappa_per_m.abs() > 1.0, "{law:?}");
                let cmd = k.step(p, 0.001).cmd;
                let kappa = if rest > 0.0 {
                    moving.kappa_per_m
                } else {
                    law.kappa_per_m
                };
                assert_eq!(cmd.kappa_per_m, kappa, "rest {rest} at {p:?}");
                assert_eq!(cmd.phi_dot_radps, kappa * cmd.v_mps);
            }
        }
    }

    #[test]
    fn conforming_start_needs_no_manoeuvre() {
        let target = Pose::new(1.0, 0.5, 0.0);
        let (p, c) = run(Pose::default(), target, SupervisorParams::default(), 40.0);
        assert_eq!(c.manoeuvres, 0);
        assert!(p.distance_m(target) < 0.05, "{p:?}");
    }

    #[test]
    fn start_inside_the_circles_is_rescued() {
        // 0.3 m to the side of the target, facing along it: inside the circle of radius 0.35.
        let target = Pose::new(0.0, 0.0, 0.0);
        let start = Pose::new(0.0, 0.3, 0.0);
        let (bare, _) = run(
            start,
            target,
            SupervisorParams {
                enabled: false,
                ..Default::default()
            },
            40.0,
        );
        assert!(
            bare.distance_m(target) > 0.05,
            "the bare law should stall here: {bare:?}"
        );
        let (p, c) = run(start, target, SupervisorParams::default(), 40.0);
        assert!(c.non_conforming_starts >= 1, "{c:?}");
        assert!(
            c.inside_circle_steps == 0,
            "the manoeuvre starts before (13) runs inside: {c:?}"
        );
        assert!(p.distance_m(target) < 0.05, "{p:?} {c:?}");
    }

    #[test]
    fn facing_away_is_rescued() {
        // In front of the target, facing away from it: the bare law drives away for good.
        let target = Pose::new(0.0, 0.0, 0.0);
        let start = Pose::new(1.0, 0.0, 0.0);
        let (bare, _) = run(
            start,
            target,
            SupervisorParams {
                enabled: false,
                ..Default::default()
            },
            40.0,
        );
        assert!(bare.distance_m(target) > 5.0, "{bare:?}");
        let (p, c) = run(start, target, SupervisorParams::default(), 60.0);
        assert!(c.no_progress >= 1, "{c:?}");
        assert!(p.distance_m(target) < 0.05, "{p:?} {c:?}");
    }

    /// A train's leader is staged first, even from its own slot, and ends on the final
    /// straight: within the last final_straight_m it drives straight in.
    #[test]
    fn a_train_leader_is_staged_first_and_drives_in_straight() {
        let target = Pose::new(0.0, 0.0, 0.0);
        let sup = SupervisorParams {
            final_straight_m: 1.05,
            ..Default::default()
        };
        for start in [Pose::new(-1.0, 0.3, 0.0), Pose::new(0.01, 0.01, 2.0)] {
            let limits = KinematicLimits {
                radius_m: 0.35,
                ..KinematicLimits::default()
            };
            let mut k = KinematicController::new(limits, sup, target);
            let staging = k.staging_pose();
            assert!((staging.x_m + 1.75).abs() < 1e-12 && staging.y_m == 0.0);
            let (dt, mut p) = (0.002, start);
            let mut first = None;
            for _ in 0..(60.0 / dt) as usize {
                let out = k.step(p, dt);
                first.get_or_insert(out.started);
                // Past the staging pose the leader stays on the target's line.
                if k.counters().manoeuvres == 1 && out.mode != Mode::Manoeuvre && p.x_m > -1.7 {
                    assert!(p.y_m.abs() < 0.01 && p.heading_rad.abs() < 0.02, "{p:?}");
                }
                p = p.advance_arc(out.cmd.v_mps, out.cmd.phi_dot_radps, dt);
            }
            assert_eq!(first, Some(Some(ManoeuvreCause::Staging)), "{start:?}");
            assert_eq!(k.counters().staging, 1);
            assert!(p.distance_m(target) < 0.05, "{start:?}: {p:?}");
        }
    }

    /// Parked within park_radius_m the command is zero; pushed beyond done_radius_m the law
    /// takes over again.
    #[test]
    fn a_parked_train_holds_until_pushed_away() {
        let target = Pose::new(0.0, 0.0, 0.0);
        let sup = SupervisorParams {
            park_radius_m: 0.005,
            ..Default::default()
        };
        let mut k = KinematicController::new(KinematicLimits::default(), sup, target);
        let near = Pose::new(-0.2, 0.0, 0.0);
        assert_eq!(k.step(near, 0.001).mode, Mode::Law);
        let parked = k.step(Pose::new(-0.004, 0.0, 0.0), 0.001);
        assert_eq!(
            (parked.mode, parked.cmd),
            (Mode::Parked, KinematicCommand::default())
        );
        // Nudged, but within done_radius_m: still parked.
        assert_eq!(k.step(Pose::new(-0.03, 0.0, 0.0), 0.001).mode, Mode::Parked);
        let pushed = k.step(Pose::new(-0.2, 0.0, 0.0), 0.001);
        assert!(
            pushed.mode == Mode::Law && pushed.cmd.v_mps > 0.0,
            "{pushed:?}"
        );
        // Off (two axles, the paper's law): never parks.
        let mut bare = KinematicController::new(
            KinematicLimits::default(),
            SupervisorParams::default(),
            target,
        );
        bare.step(near, 0.001);
        assert_eq!(
            bare.step(Pose::new(-0.004, 0.0, 0.0), 0.001).mode,
            Mode::Law
        );
    }
}
