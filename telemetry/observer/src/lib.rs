//! The observer of a cfmmr run (layer 2): what watches a run without taking part in its control.
//!
//! - [`recorder`]: the telemetry process (`cfmmr node telemetry`): every topic followed, the
//!   timing histograms and the events ([`observe`]), the OS baseline probe, the MCAP recording.
//! - [`live`]: the Foxglove live view (`launch --live`, `replay --live`).
//! - [`log`]: the tools over a recording: the run log read in one pass, `check`, `replay
//!   --verify` and `--resimulate`, `replay` (republishing), `report`.
//!
//! It knows the plant and the controllers only through the runtime's step functions (to re-run
//! recorded controllers); it never depends on them directly.

pub mod live;
pub mod log;
pub mod observe;
pub mod recorder;
