//! The OS baseline probe: a cyclictest-style loop at the plant's rate, priority and CPU, in a
//! thread of the telemetry process, beside the nodes (real time only). Its cycles reach the
//! telemetry loop through a bounded queue as `LoopTiming` samples of `timing/os_baseline`, which
//! telemetry records and publishes (the live view follows them like any node's timing).

use super::queue::{Rec, Sink};
use crate::observe::RunTiming;
use cfmmr_runtime::node::RunArgs;
use cfmmr_runtime::rt::{self, RtGranted, RtRequest};
use cfmmr_runtime::wire::LoopTiming;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// Samples the OS baseline probe's queue to the telemetry loop holds (4 s at 1 kHz).
const BASELINE_QUEUE: usize = 4096;

/// When the OS baseline probe wakes, as a fraction of the plant period after each plant
/// deadline: where no node wakes with the default phases (kinematic 0.3, axles 0.6).
const BASELINE_PHASE: f64 = 0.9;

/// The OS baseline probe: a cyclictest-style loop at the plant's rate, priority and CPU, in its
/// own thread of the telemetry process; its cycles go to telemetry as `LoopTiming` samples.
pub(super) fn start_baseline(
    run: &RunArgs,
    stop: &Arc<AtomicBool>,
) -> (
    crossbeam_channel::Receiver<LoopTiming>,
    std::thread::JoinHandle<RtGranted>,
) {
    let c = &run.config;
    let request = RtRequest {
        priority: c.realtime.priority,
        cpu: c.realtime.cpus.first().map(|&cpu| cpu as usize),
        mlockall: false,
    };
    let period_ns = 1_000_000_000 / u64::from(c.rates.plant_hz);
    let first_ns = run.epoch_ns + (BASELINE_PHASE * period_ns as f64) as u64;
    let (tx, rx) = crossbeam_channel::bounded::<LoopTiming>(BASELINE_QUEUE);
    let stop = Arc::clone(stop);
    let thread = std::thread::spawn(move || {
        let granted = rt::apply(&request);
        let mut over_period = 0;
        rt::jitter::probe(period_ns, first_ns, None, &stop, |cycle, intended, woke| {
            let latency = woke.saturating_sub(intended);
            over_period += u64::from(latency > period_ns);
            // A full queue loses a probe sample, never blocks the probe.
            let _ = tx.try_send(LoopTiming {
                cycle,
                step: cycle - 1,
                stamp_ns: woke,
                wake_latency_ns: latency as i64,
                exec_ns: 0,
                overruns: over_period,
                ..LoopTiming::default()
            });
        });
        granted
    });
    (rx, thread)
}

/// The OS baseline probe's waiting cycles: into its histograms, onto `timing/os_baseline` (for
/// the live view) and into the recording.
pub(super) fn drain_baseline(
    b: &mut super::Baseline,
    timing: &mut RunTiming,
    sink: Option<&Sink>,
    channel: Option<u16>,
) {
    for v in b.rx.try_iter() {
        b.stats.received += 1;
        timing.on_timing(b.index, &v);
        b.publisher.send(&v);
        if let (Some(sink), Some(channel)) = (sink, channel)
            && !sink.push(Rec::wire_at(channel, v.stamp_ns, None, &v))
        {
            b.stats.record_dropped += 1;
        }
    }
}
