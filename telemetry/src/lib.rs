//! Run metrics: the paper's Table 1 summary of a run and latency histograms, MCAP recording and reading (damaged files included).
//!
//! Telemetry observes: it knows nothing of the controllers' or the plant's internals.

pub mod plot;
pub mod read;
pub mod record;
pub mod recover;
pub mod summary;
pub mod timing;
