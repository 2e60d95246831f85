//! What telemetry derives from the streams of a run: the timing histograms ([`timing`]) and the
//! events ([`events`]). Both the telemetry process (live) and the log tools (from a recording)
//! feed them, sample by sample.

pub mod events;
pub mod timing;

pub use events::{Event, EventDetector, EventKind};
pub use timing::{HistogramBuckets, RunTiming, TimingSnapshot};
