//! An axle controller's process: its own sensor sample and its reference in, the robust law's
//! step, its wheel torques out.

use super::report::{ControllerReport, NoDetail};
use super::schedule::{
    ControllerEnd, Lockstep, RunEnd, Schedule, Started, await_step, every, input, let_consumer_run,
    report, start,
};
use super::{DriveMode, NodeRunError, RunArgs};
use crate::ipc::{Pub, Sub};
use crate::rt;
use crate::step::AxleStep;
use crate::step::guard::{Guard, newest_step};
use crate::wire::{AxleReferenceMsg, NodeKind, SensorSample, Topic, TorqueCommand};
use std::sync::atomic::Ordering;

/// Runs axle controller `index`'s process (0 = front) to its end.
pub fn run_axle(run: &RunArgs, index: usize) -> Result<ControllerReport, NodeRunError> {
    let kind = NodeKind::Axle(index);
    let Started {
        stop,
        rt: granted,
        ports,
        mut timer,
        origins,
    } = start(run, kind)?;
    let c = &run.config;
    let name = kind.name();
    let mut axle = AxleStep::new(c, index)?;
    let mut sensor_sub: Sub<SensorSample> = input(&ports, &origins, Topic::Sensors(index))?;
    let mut reference_sub: Sub<AxleReferenceMsg> =
        input(&ports, &origins, Topic::Reference(index))?;
    let mut torque_pub: Pub<TorqueCommand> = ports.publisher(&Topic::Torque(index).name())?;
    let (kin_every, axle_every) = (every(c, c.rates.kinematic_hz), every(c, c.rates.axle_hz));
    let mut schedule = Schedule::new(run, c.realtime.axle_phase, axle_every);
    let mut run_end = RunEnd::new(run);
    let mut completed = true;
    let mut sensor = SensorSample::default();
    // Whether a reference came, the plant step of the newest, and how old it may get.
    let (mut have_reference, mut reference_step) = (false, 0u64);
    let stale_after = u64::from(c.axle_controller.reference_timeout_periods) * kin_every;
    let mut last_reference: Option<u64> = None;
    let (mut sensor_guard, mut reference_guard) = (Guard::for_axle(index), Guard::for_axle(index));
    let ls = Lockstep {
        stop: &stop,
        config: c,
        node: &name,
    };
    let mut k = 0;
    while k < run.steps {
        if stop.load(Ordering::Relaxed) {
            completed = false;
            break;
        }
        let (woke, latency) = schedule.tick(run.mode);
        match run_end.check(sensor.step, woke) {
            Some(ControllerEnd::LastStep) => break,
            Some(ControllerEnd::PlantSilent) => {
                completed = false;
                break;
            }
            None => {}
        }
        // Act on this cycle; hold the axle safe on a stale reference instead.
        let (mut act, mut held) = (true, false);
        match run.mode {
            DriveMode::Lockstep => {
                let Some(s) = await_step(
                    &mut sensor_sub,
                    k,
                    &ls,
                    &mut sensor_guard,
                    &mut timer.stats.rejected,
                    || torque_pub.refresh(),
                    Topic::Sensors(index),
                )?
                else {
                    completed = false;
                    break;
                };
                sensor = s;
                // The newest kinematic step at or before k: its reference is published before the
                // plant moves past it, and a newer one overwrites an older (as in-process).
                let kk = k - k % kin_every;
                if last_reference.is_none_or(|last| last < kk) {
                    let refresh = || torque_pub.refresh();
                    let (guard, rejected) = (&mut reference_guard, &mut timer.stats.rejected);
                    let topic = Topic::Reference(index);
                    let Some(r) =
                        await_step(&mut reference_sub, kk, &ls, guard, rejected, refresh, topic)?
                    else {
                        completed = false;
                        break;
                    };
                    axle.on_reference(&r);
                    last_reference = Some(kk);
                }
            }
            DriveMode::Realtime => {
                let newest = newest_step(woke, run.epoch_ns, run.plant_period_ns());
                let rejected = &mut timer.stats.rejected;
                if let Some(s) = sensor_sub.newest(|s| sensor_guard.accept(s, newest, rejected)) {
                    sensor = s;
                }
                if let Some(r) =
                    reference_sub.newest(|r| reference_guard.accept(r, newest, rejected))
                {
                    axle.on_reference(&r);
                    have_reference = true;
                    reference_step = r.step;
                }
                // No torque before the first reference (the plant's watchdog holds the axle).
                act = have_reference && sensor.stamp_ns != 0;
                // A reference older than the timeout: hold the axle safe until a fresh one.
                held = act && sensor.step.saturating_sub(reference_step) > stale_after;
            }
        }
        if held {
            timer.stats.stale_reference_cycles += 1;
            torque_pub.send(&axle.hold(&sensor, rt::now_ns()));
        } else if act {
            torque_pub.send(&axle.step(&sensor, rt::now_ns()));
        }
        timer.stats.rejected.unknown_publisher =
            sensor_sub.refused_origin() + reference_sub.refused_origin();
        let end = rt::now_ns();
        let_consumer_run(run.mode);
        timer.record(sensor.step, woke, latency, end.saturating_sub(woke));
        match run.mode {
            DriveMode::Realtime => schedule.advance(end, &mut timer.stats),
            DriveMode::Lockstep => k += axle_every,
        }
    }
    let stats = timer.finish(torque_pub.send_failures());
    // Complete: a lockstep controller ran all its steps, a real-time one saw the plant's last;
    // one stopped by a signal before that is not.
    Ok(report(kind, stats, granted, completed, NoDetail {}))
}
