//! A lockstep run of a config computed in-process, step by step: the messages a recording of it
//! holds, for the readers' tests. The kinematic node steps at every plant step.

use cfmmr_runtime::Config;
use cfmmr_runtime::step::{AxleStep, KinematicStep, PlantStep};
use cfmmr_runtime::wire::{
    AxleReferenceMsg, KinematicStatus, SensorSample, TorqueCommand, TruthSample,
};

/// What one plant step publishes, stamped `t`.
pub(super) struct Step {
    pub(super) k: u64,
    pub(super) t: u64,
    pub(super) sensors: Vec<SensorSample>,
    pub(super) truth: TruthSample,
    pub(super) status: KinematicStatus,
    pub(super) references: Vec<AxleReferenceMsg>,
    pub(super) torques: Vec<TorqueCommand>,
}

/// Runs `steps` steps of `c`, handing each to `each`; the plant at the end.
pub(super) fn lockstep(c: &Config, steps: u64, mut each: impl FnMut(&Step)) -> PlantStep {
    let n = c.robot.n_axles;
    let mut plant = PlantStep::new(c, c.start_pose()).unwrap();
    let mut kinematic = KinematicStep::new(c).unwrap();
    let mut axles: Vec<AxleStep> = (0..n).map(|i| AxleStep::new(c, i).unwrap()).collect();
    let mut s = Step {
        k: 0,
        t: 0,
        sensors: vec![SensorSample::default(); n],
        truth: TruthSample::default(),
        status: KinematicStatus::default(),
        references: vec![AxleReferenceMsg::default(); n],
        torques: vec![TorqueCommand::default(); n],
    };
    for k in 0..steps {
        s.k = k;
        s.t = 1_000_000 * (k + 1);
        plant.sensors(s.t, &mut s.sensors);
        s.truth = plant.truth(s.t);
        s.status = kinematic.step(&s.sensors, &mut s.references);
        plant.on_kinematic(&s.status);
        for (a, r) in axles.iter_mut().zip(&s.references) {
            a.on_reference(r);
        }
        for ((a, sensor), tq) in axles.iter_mut().zip(&s.sensors).zip(&mut s.torques) {
            *tq = a.step(sensor, s.t + 1);
            plant.on_torque(tq);
        }
        each(&s);
        plant.advance();
    }
    plant
}
