//! cfmmr's formats: the paper's Table 1 summary of a run and latency histograms (always), MCAP
//! recording, reading (damaged files included) and recovery (feature `mcap`), and plots
//! (feature `plot`, with the decimation that bounds a long run's lines).
//!
//! Telemetry observes: it knows nothing of the controllers' or the plant's internals, nor of the
//! wire types.

#[cfg(feature = "plot")]
pub mod decimate;
#[cfg(feature = "plot")]
pub mod plot;
#[cfg(feature = "mcap")]
pub mod read;
#[cfg(feature = "mcap")]
pub mod record;
pub mod recover;
pub mod summary;
pub mod timing;
