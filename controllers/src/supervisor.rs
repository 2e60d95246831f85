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
//! 3. it follows that path open loop by distance travelled at `speed_mps` <= v_max, then hands
//!    back to (13) with e(0) taken anew.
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
    /// Within this distance of the target the supervisor does not intervene (m).
    pub done_radius_m: f64,
    /// Speed along the manoeuvre (m/s), at most v_max.
    pub speed_mps: f64,
    /// Manoeuvres allowed in one run; after that the law runs alone.
    pub max_manoeuvres: u32,
}

impl Default for SupervisorParams {
    fn default() -> Self {
        Self {
            enabled: true,
            standoff_m: 0.7,
            progress_window_s: 3.0,
            progress_min_m: 0.01,
            done_radius_m: 0.04,
            speed_mps: 0.4,
            max_manoeuvres: 4,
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
        check("supervisor_done_radius_m", self.done_radius_m, 0.0, 10.0)?;
        check(
            "supervisor_speed_mps",
            self.speed_mps,
            0.0,
            limits.v_max_mps,
        )?;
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
}

/// Why a manoeuvre started.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ManoeuvreCause {
    /// Inside the convergence circles (z < 0) or a singular (13) when the law took over.
    NonConformingStart,
    /// No progress within the window: a stall, or driving away.
    NoProgress,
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
    travelled_m: f64,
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
        }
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
        if self.plan.is_none() && self.sup.enabled && err.e_m > self.sup.done_radius_m {
            started = self.trouble(err);
            if let Some(cause) = started {
                self.start_manoeuvre(pose, cause);
            }
        }
        let (cmd, mode) = match self.plan.as_mut() {
            Some(plan) => {
                let cmd = follow(plan, self.sup.speed_mps);
                plan.travelled_m += cmd.v_mps * dt_s;
                (cmd, Mode::Manoeuvre)
            }
            None => {
                let e0 = *self.e0_m.get_or_insert(err.e_m);
                let (cmd, guards) = bounded_law(&self.limits, err, e0);
                self.count(guards);
                (cmd, Mode::Law)
            }
        };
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

    /// Decides whether the law is in trouble at this step (law mode, supervisor on).
    fn trouble(&mut self, err: PolarError) -> Option<ManoeuvreCause> {
        if self.counters.manoeuvres >= self.sup.max_manoeuvres {
            return None;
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
            if e_at_t0 - err.e_m < self.sup.progress_min_m
                && (off_manifold || facing_away || inside)
            {
                return Some(ManoeuvreCause::NoProgress);
            }
            self.checkpoint = (self.time_s, err.e_m);
        }
        None
    }

    fn start_manoeuvre(&mut self, pose: Pose, cause: ManoeuvreCause) {
        let (s, c) = self.target.heading_rad.sin_cos();
        let staging = PosRot::from_floats(
            self.target.x_m - self.sup.standoff_m * c,
            self.target.y_m - self.sup.standoff_m * s,
            self.target.heading_rad,
        );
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

/// The command along a plan at its current distance.
fn follow(plan: &Plan, speed_mps: f64) -> KinematicCommand {
    let mut end = 0.0;
    let mut kappa = 0.0;
    for &(k, len) in &plan.segments {
        end += len;
        kappa = k;
        if plan.travelled_m < end {
            break;
        }
    }
    KinematicCommand {
        v_mps: speed_mps,
        kappa_per_m: kappa,
        phi_dot_radps: kappa * speed_mps,
    }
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
}
