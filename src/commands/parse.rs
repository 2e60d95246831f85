//! The value parsers several tasks' arguments share.

use cfmmr_runtime::wire::{MAX_AXLES, NodeKind};

/// `--live HOST:PORT`.
pub fn parse_live(s: &str) -> Result<String, String> {
    cfmmr_observer::live::parse_addr(s)
        .map(|_| s.to_owned())
        .map_err(|e| e.to_string())
}

/// `--remote NODE`: `kinematic` or `axleN`.
pub fn parse_remote(s: &str) -> Result<NodeKind, String> {
    match NodeKind::parse(s) {
        Some(k @ NodeKind::Kinematic) => Ok(k),
        Some(k @ NodeKind::Axle(i)) if i < MAX_AXLES => Ok(k),
        _ => Err(format!(
            "must be kinematic or axleN with N in 1..={MAX_AXLES}"
        )),
    }
}

/// `--run-id` and `--prefix`: what a service name can hold.
pub fn parse_run_id(s: &str) -> Result<String, String> {
    let ok = !s.is_empty()
        && s.len() <= 64
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(s.to_owned())
    } else {
        Err("must be 1-64 characters of [A-Za-z0-9_-]".into())
    }
}
