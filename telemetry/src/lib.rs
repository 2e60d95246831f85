//! Run metrics: the paper's Table 1 summary of a run (later: histograms, MCAP recording, replay).
//!
//! Telemetry observes: it knows nothing of the controllers' or the plant's internals.

pub mod summary;
