//! Beyond the paper: reference generation for trains of three or more axles, by follow-the-leader.
//!
//! For two axles the cascade (35)-(36) is exact to first order. For n >= 3 the cascade's
//! one-arc shape asks the inner axles to move sideways whenever psi changes (a unicycle cannot),
//! so the train's references here are built differently (Nakamura et al., IEEE T-RA 2001;
//! Bolzern et al. 1998; ARCHITECTURE.md gives the choice):
//! - the front axle leads: its reference is the pose the kinematic law (13) regulates, toward the
//!   front axle's slot in the straight train centred on the target;
//! - the leader lays down a path, its pose against arc length s, kept in a ring buffer sized for
//!   the train's length and sampled every [`PATH_SPACING_M`] of forward travel;
//! - axle i (0 = front) follows that path at the arc-length offset i L behind the leader: its
//!   reference pose is the path's pose there, its speed the leader's v, its yaw rate v times the
//!   path's curvature there. Every reference is a unicycle path (no sideways component), every
//!   axle moves at v <= v_max, and the curvature an axle is asked is one the leader drove
//!   (|kappa| <= kappa_max; in Cases 2 and 3 the measured path is clamped to it and counted);
//! - on a path of constant curvature kappa, neighbours at arc distance L sit on the chord of an
//!   arc bent by 2 psi = kappa L: exactly the frame's pure-bending shape (no axial strain), so the
//!   references ask nothing of the frame's compliance but bending;
//! - the path starts as the measured shape of the train (a Hermite curve through the measured
//!   axle poses, axle i at s = -i L), so every reference starts at its axle.
//!
//! The whole train ends straight on the target only if the leader's last (n - 1) L of travel is
//! straight: the supervisor stages the leader (`SupervisorParams::final_straight_m`).

use crate::cascade::AxleReference;
use crate::geometry::{NearAngle, Pose, wrap_angle};
use crate::kinematic::KinematicCommand;
use std::collections::VecDeque;

/// The leader's forward travel between two path samples (m).
pub const PATH_SPACING_M: f64 = 1e-3;

/// How far the leader's measured travel may run ahead of its commanded travel before the
/// followers' references move on with it (m).
///
/// The followers' arc length advances by the leader's *commanded* speed, held within this slack
/// behind its measured travel: in Cases 2 and 3 the frame can push the leader forward while the
/// law commands v ~ 0, and references tied to measured travel alone would then move forward,
/// drive the followers, push the leader further and creep the train past its target.
pub const FOLLOW_SLACK_M: f64 = 0.01;

/// One sample of the leader's path: its pose at arc length `s_m`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct PathSample {
    s_m: f64,
    pose: Pose,
}

/// The leader's path, pose against arc length, for the train's length behind the leader.
///
/// Sized once: extending it never allocates. Between samples the path is the arc of constant
/// curvature from one sample's heading to the next's.
#[derive(Debug, Clone)]
pub struct TrainPath {
    samples: VecDeque<PathSample>,
    capacity: usize,
    per_frame: usize,
    head_s_m: f64,
    head: Pose,
    /// Queries behind the oldest sample (extrapolated straight back); none in a sound run.
    extrapolated: u64,
    /// Samples dropped from the front since the start: a sample's absolute number is this plus
    /// its index.
    dropped: u64,
    /// Per axle, the absolute number of the first sample past its last query (each axle's arc
    /// length moves by less than a sample per step, so its next search starts there) and the
    /// sine and cosine of its last pose's heading.
    cursors: Vec<(u64, NearAngle)>,
}

impl TrainPath {
    /// A path for a train of `n_axles` joined by frames of `frame_length_m`.
    pub fn new(n_axles: usize, frame_length_m: f64) -> Self {
        let per_frame = (frame_length_m / PATH_SPACING_M).ceil().max(1.0) as usize;
        // Samples are at least L / per_frame apart, so (n - 1) L holds at most
        // (n - 1) per_frame + 1 of them; one more below the rear axle and some slack.
        let capacity = n_axles.saturating_sub(1) * per_frame + 4;
        Self {
            samples: VecDeque::with_capacity(capacity),
            capacity,
            per_frame,
            head_s_m: 0.0,
            head: Pose::default(),
            extrapolated: 0,
            dropped: 0,
            cursors: vec![(0, NearAngle::default()); n_axles],
        }
    }

    /// Starts the path as the measured shape (front first): a cubic Hermite curve through each
    /// pair of neighbours, tangent to their headings, with axle i at s = -i `frame_length_m`.
    pub fn start(&mut self, shape: &[Pose], frame_length_m: f64) {
        self.samples.clear();
        self.extrapolated = 0;
        self.dropped = 0;
        self.cursors.fill((0, NearAngle::default()));
        let n = shape.len();
        let per_frame = self.per_frame;
        for k in (1..n).rev() {
            let (rear, front) = (shape[k], shape[k - 1]);
            let s0 = -(k as f64) * frame_length_m;
            for j in 0..per_frame {
                let t = j as f64 / per_frame as f64;
                let pose = if j == 0 {
                    rear
                } else {
                    hermite(rear, front, t)
                };
                self.push(s0 + t * frame_length_m, pose);
            }
        }
        if let Some(&front) = shape.first() {
            self.push(0.0, front);
            self.head = front;
        }
        self.head_s_m = 0.0;
    }

    fn push(&mut self, s_m: f64, pose: Pose) {
        if self.samples.len() >= self.capacity {
            self.samples.pop_front();
            self.dropped += 1;
        }
        self.samples.push_back(PathSample { s_m, pose });
    }

    /// The leader has moved to `pose`: its travel along its heading, signed, moves the path's
    /// head, and a head past the newest sample by [`PATH_SPACING_M`] extends the path.
    ///
    /// Signed, so that what is not travel cannot add up to travel: a measured pose jitters by
    /// encoder noise (about 24 um a wheel at 5 counts of 60000 a revolution), and the positive
    /// part alone of each step's displacement turned that jitter at rest into about 9 mm/s of
    /// phantom travel, on which the followers' references crowded the leader. The signed sum
    /// telescopes to the displacement along the heading: noise, missed counts and slip that
    /// come and go cancel, and only what the odometry keeps (a bias) remains.
    pub fn extend(&mut self, pose: Pose) {
        let h = self.head;
        let mean = h.heading_rad + 0.5 * wrap_angle(pose.heading_rad - h.heading_rad);
        let ds = mean.cos() * (pose.x_m - h.x_m) + mean.sin() * (pose.y_m - h.y_m);
        self.head_s_m += ds;
        self.head = pose;
        let last = self.samples.back().map_or(f64::NEG_INFINITY, |p| p.s_m);
        if self.head_s_m - last >= PATH_SPACING_M {
            self.push(self.head_s_m, pose);
        }
    }

    /// The leader's arc length (m).
    pub fn head_s_m(&self) -> f64 {
        self.head_s_m
    }

    /// Queries that fell behind the path's oldest sample.
    pub fn extrapolated(&self) -> u64 {
        self.extrapolated
    }

    /// The path's pose and curvature (1/m) at arc length `s_m` (at most the newest sample's).
    pub fn at(&mut self, s_m: f64) -> (Pose, f64) {
        if self.samples.is_empty() {
            return (self.head, 0.0);
        }
        let pp = self.samples.partition_point(|p| p.s_m <= s_m);
        let (from, kappa, ds) = self.arc_at(s_m, pp);
        (from.advance_arc(1.0, kappa, ds), kappa)
    }

    /// [`Self::at`] for axle `axle`'s query, searched from where its last one ended (the same
    /// sample as the binary search finds, in a step or two), the pose's heading's sine and
    /// cosine near its last.
    pub fn at_axle(&mut self, axle: usize, s_m: f64) -> (Pose, f64) {
        let n = self.samples.len();
        let Some(&(cursor, _)) = self.cursors.get(axle).filter(|_| n > 0) else {
            return self.at(s_m);
        };
        // The first sample past s_m (the partition point), walked to from the cursor.
        let mut pp = usize::try_from(cursor.saturating_sub(self.dropped))
            .unwrap_or(n)
            .min(n);
        while pp < n && self.samples[pp].s_m <= s_m {
            pp += 1;
        }
        while pp > 0 && self.samples[pp - 1].s_m > s_m {
            pp -= 1;
        }
        let (from, kappa, ds) = self.arc_at(s_m, pp);
        let (cursor, near) = &mut self.cursors[axle];
        *cursor = self.dropped + pp as u64;
        (from.advance_arc_near(1.0, kappa, ds, near), kappa)
    }

    /// The sample the pose at `s_m` is advanced from, the curvature and the arc length to
    /// advance, given the number `pp` of samples at or before `s_m` (the path's head when it has
    /// none).
    fn arc_at(&mut self, s_m: f64, pp: usize) -> (Pose, f64, f64) {
        let n = self.samples.len();
        let Some(&first) = self.samples.front() else {
            return (self.head, 0.0, 0.0);
        };
        if s_m < first.s_m || n < 2 {
            self.extrapolated += u64::from(s_m < first.s_m);
            return (first.pose, 0.0, s_m - first.s_m);
        }
        let j = pp.clamp(1, n - 1) - 1;
        let (a, b) = (self.samples[j], self.samples[j + 1]);
        let span = b.s_m - a.s_m;
        let kappa = if span > 0.0 {
            wrap_angle(b.pose.heading_rad - a.pose.heading_rad) / span
        } else {
            0.0
        };
        (a.pose, kappa, s_m - a.s_m)
    }
}

/// The cubic Hermite curve from `rear` to `front` (tangents along their headings, scaled by the
/// chord) at t in [0, 1], heading along the curve's tangent.
fn hermite(rear: Pose, front: Pose, t: f64) -> Pose {
    let chord = rear.distance_m(front);
    let (s0, c0) = rear.heading_rad.sin_cos();
    let (s1, c1) = front.heading_rad.sin_cos();
    let (t2, t3) = (t * t, t * t * t);
    let (h00, h10, h01, h11) = (
        2.0 * t3 - 3.0 * t2 + 1.0,
        t3 - 2.0 * t2 + t,
        -2.0 * t3 + 3.0 * t2,
        t3 - t2,
    );
    let (d00, d10, d01, d11) = (
        6.0 * t2 - 6.0 * t,
        3.0 * t2 - 4.0 * t + 1.0,
        -6.0 * t2 + 6.0 * t,
        3.0 * t2 - 2.0 * t,
    );
    let x = h00 * rear.x_m + h10 * chord * c0 + h01 * front.x_m + h11 * chord * c1;
    let y = h00 * rear.y_m + h10 * chord * s0 + h01 * front.y_m + h11 * chord * s1;
    let dx = d00 * rear.x_m + d10 * chord * c0 + d01 * front.x_m + d11 * chord * c1;
    let dy = d00 * rear.y_m + d10 * chord * s0 + d01 * front.y_m + d11 * chord * s1;
    Pose::new(x, y, dy.atan2(dx))
}

/// Counters of the follow-the-leader generator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TrainCounters {
    /// Axle references whose path curvature exceeded kappa_max and was clamped (the measured
    /// path of Cases 2 and 3).
    pub curvature_clamps: u64,
    /// Path queries behind the oldest sample (none in a sound run).
    pub extrapolated: u64,
}

/// The follow-the-leader reference generator of a train of three or more axles.
#[derive(Debug, Clone)]
pub struct FollowTheLeader {
    path: TrainPath,
    frame_length_m: f64,
    kappa_max_per_m: f64,
    /// The followers' arc-length head: the leader's commanded travel, within
    /// [`FOLLOW_SLACK_M`] behind its measured travel.
    sigma_m: f64,
    curvature_clamps: u64,
}

impl FollowTheLeader {
    /// A generator for `n_axles` axles joined by frames of `frame_length_m`, holding every
    /// axle's curvature within `kappa_max_per_m`.
    pub fn new(n_axles: usize, frame_length_m: f64, kappa_max_per_m: f64) -> Self {
        Self {
            path: TrainPath::new(n_axles, frame_length_m),
            frame_length_m,
            kappa_max_per_m,
            sigma_m: 0.0,
            curvature_clamps: 0,
        }
    }

    /// Starts the path from the measured axle poses (front first).
    pub fn start(&mut self, shape: &[Pose]) {
        self.path.start(shape, self.frame_length_m);
        self.sigma_m = 0.0;
    }

    /// The path the leader laid.
    pub fn path(&self) -> &TrainPath {
        &self.path
    }

    /// Counters so far.
    pub fn counters(&self) -> TrainCounters {
        TrainCounters {
            curvature_clamps: self.curvature_clamps,
            extrapolated: self.path.extrapolated(),
        }
    }

    /// One step of `dt_s`: the leader is at `leader` and commanded `cmd`; writes every axle's
    /// reference velocities into `refs` and its reference pose (the path's pose at its offset)
    /// into `poses`.
    pub fn step(
        &mut self,
        leader: Pose,
        cmd: &KinematicCommand,
        dt_s: f64,
        refs: &mut [AxleReference],
        poses: &mut [Pose],
    ) {
        self.path.extend(leader);
        let v = cmd.v_mps;
        let measured = self.path.head_s_m();
        self.sigma_m =
            (self.sigma_m + v.max(0.0) * dt_s).clamp(measured - FOLLOW_SLACK_M, measured);
        let head = self.sigma_m;
        for (i, (r, p)) in refs.iter_mut().zip(poses.iter_mut()).enumerate() {
            if i == 0 {
                *r = AxleReference {
                    v_mps: v,
                    omega_radps: cmd.phi_dot_radps,
                };
                // Where the measured leader ran ahead of its command, its reference holds it
                // back on its own path, as the followers are.
                *p = if head < measured {
                    self.path.at_axle(0, head).0
                } else {
                    leader
                };
                continue;
            }
            let (pose, kappa) = self.path.at_axle(i, head - i as f64 * self.frame_length_m);
            let k = kappa.clamp(-self.kappa_max_per_m, self.kappa_max_per_m);
            self.curvature_clamps += u64::from(k != kappa);
            *r = AxleReference {
                v_mps: v,
                omega_radps: k * v,
            };
            *p = pose;
        }
    }
}

/// The slots of a straight train of `out.len()` axles centred on `centre` (front first): axle
/// i at (n - 1 - 2 i) L / 2 along the heading.
pub fn straight_slots(centre: Pose, frame_length_m: f64, out: &mut [Pose]) {
    let n = out.len();
    let (s, c) = centre.heading_rad.sin_cos();
    for (i, p) in out.iter_mut().enumerate() {
        let a = 0.5 * frame_length_m * (n as f64 - 1.0 - 2.0 * i as f64);
        *p = Pose::new(centre.x_m + a * c, centre.y_m + a * s, centre.heading_rad);
    }
}

/// The front axle's slot of a straight train of `n_axles` centred on `centre`.
pub fn front_slot(centre: Pose, frame_length_m: f64, n_axles: usize) -> Pose {
    let a = 0.5 * frame_length_m * (n_axles as f64 - 1.0);
    let (s, c) = centre.heading_rad.sin_cos();
    Pose::new(centre.x_m + a * c, centre.y_m + a * s, centre.heading_rad)
}

/// True when every pose lies on the target's line (within `lateral_m` of it and `heading_rad`
/// of its heading) behind `front_slot`: the straight path the train already stands on reaches the
/// slots, so the leader needs no staging.
pub fn lined_up(shape: &[Pose], front_slot: Pose, lateral_m: f64, heading_rad: f64) -> bool {
    shape.iter().all(|p| {
        let r = p.relative_to(front_slot);
        r.x_m <= 0.0 && r.y_m.abs() <= lateral_m && r.heading_rad.abs() <= heading_rad
    })
}

#[cfg(test)]
mod tests;
