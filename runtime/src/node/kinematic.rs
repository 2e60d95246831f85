//! The kinematic node's process: the sensor samples of every axle in (all of one plant step),
//! the kinematic layer's step, one reference per axle and the layer's status out.

use super::report::{ControllerReport, NoDetail};
use super::schedule::{
    ControllerEnd, Lockstep, RunEnd, Schedule, Started, await_step, every, input, let_consumer_run,
    report, start,
};
use super::{DriveMode, NodeRunError, RunArgs};
use crate::ipc::{Pub, Sub};
use crate::rt;
use crate::step::KinematicStep;
use crate::step::guard::{Guard, newest_step};
use crate::wire::{AxleReferenceMsg, KinematicStatus, NodeKind, SensorSample, Topic};
use std::sync::atomic::Ordering;

/// Runs the kinematic node's process to its end.
pub fn run_kinematic(run: &RunArgs) -> Result<ControllerReport, NodeRunError> {
    let Started {
        stop,
        rt: granted,
        ports,
        mut timer,
        origins,
    } = start(run, NodeKind::Kinematic)?;
    let c = &run.config;
    let n = c.robot.n_axles;
    let mut kinematic = KinematicStep::new(c)?;
    let mut sensor_subs = (0..n)
        .map(|i| input::<SensorSample>(&ports, &origins, Topic::Sensors(i)))
        .collect::<Result<Vec<_>, _>>()?;
    let mut reference_pubs = (0..n)
        .map(|i| ports.publisher::<AxleReferenceMsg>(&Topic::Reference(i).name()))
        .collect::<Result<Vec<_>, _>>()?;
    let mut status_pub = ports.publisher::<KinematicStatus>(&Topic::Kinematic.name())?;
    let mut sensors = vec![SensorSample::default(); n];
    let mut references = vec![AxleReferenceMsg::default(); n];
    let mut guards: Vec<Guard> = (0..n).map(Guard::for_axle).collect();
    let ls = Lockstep {
        stop: &stop,
        config: c,
        node: "kinematic",
    };
    let kin_every = every(c, c.rates.kinematic_hz);
    let mut schedule = Schedule::new(run, c.realtime.kinematic_phase, kin_every);
    let mut run_end = RunEnd::new(run);
    let mut completed = true;
    let mut have_all = false;
    let mut k = 0;
    while k < run.steps {
        if stop.load(Ordering::Relaxed) {
            completed = false;
            break;
        }
        let (woke, latency) = schedule.tick(run.mode);
        match run_end.check(sensors[0].step, woke) {
            Some(ControllerEnd::LastStep) => break,
            Some(ControllerEnd::PlantSilent) => {
                completed = false;
                break;
            }
            None => {}
        }
        let mut fresh = true;
        match run.mode {
            DriveMode::Lockstep => {
                for (i, (sub, guard)) in sensor_subs.iter_mut().zip(&mut guards).enumerate() {
                    let refresh = || {
                        reference_pubs.iter().for_each(Pub::refresh);
                        status_pub.refresh();
                    };
                    let topic = Topic::Sensors(i);
                    let rejected = &mut timer.stats.rejected;
                    let Some(s) = await_step(sub, k, &ls, guard, rejected, refresh, topic)? else {
                        completed = false;
                        break;
                    };
                    sensors[i] = s;
                }
                if !completed {
                    break;
                }
            }
            DriveMode::Realtime => {
                let newest = newest_step(woke, run.epoch_ns, run.plant_period_ns());
                let rejected = &mut timer.stats.rejected;
                for ((slot, sub), guard) in
                    sensors.iter_mut().zip(&mut sensor_subs).zip(&mut guards)
                {
                    if let Some(s) = sub.newest(|s| guard.accept(s, newest, rejected)) {
                        *slot = s;
                    }
                }
                // Until every axle has reported once there is nothing to control; all samples
                // must also be of one plant step.
                have_all = have_all || sensors.iter().all(|s| s.stamp_ns != 0);
                fresh = have_all && sensors.iter().all(|s| s.step == sensors[0].step);
            }
        }
        if fresh {
            let status = kinematic.step(&sensors, &mut references);
            for (p, r) in reference_pubs.iter_mut().zip(&references) {
                p.send(r);
            }
            status_pub.send(&status);
        }
        timer.stats.rejected.unknown_publisher = sensor_subs.iter().map(Sub::refused_origin).sum();
        let end = rt::now_ns();
        let_consumer_run(run.mode);
        timer.record(sensors[0].step, woke, latency, end.saturating_sub(woke));
        match run.mode {
            DriveMode::Realtime => schedule.advance(end, &mut timer.stats),
            DriveMode::Lockstep => k += kin_every,
        }
    }
    let send_failures =
        reference_pubs.iter().map(Pub::send_failures).sum::<u64>() + status_pub.send_failures();
    let stats = timer.finish(send_failures);
    // Complete: a lockstep controller ran all its steps, a real-time one saw the plant's last;
    // one stopped by a signal before that is not.
    Ok(report(
        NodeKind::Kinematic,
        stats,
        granted,
        completed,
        NoDetail {},
    ))
}
