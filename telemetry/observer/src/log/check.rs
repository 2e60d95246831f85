//! `cfmmr check FILE`: a recording judged against a timing contract, for CI: each node's
//! deadline misses and data age, and the recording's own wholeness.

use super::RunLog;
use cfmmr_runtime::supervise::Outcome;
use cfmmr_runtime::wire::OS_BASELINE;
use serde::Serialize;
use thiserror::Error;

/// The timing contract `cfmmr check` holds a run to.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckOptions {
    /// Most deadline misses a node may have.
    pub max_misses: u64,
    /// Largest data age at actuation an axle may show at `percentile` (us); `None`: the plant
    /// period plus the axle period of the recorded config.
    pub max_data_age_us: Option<f64>,
    /// The percentile the data age is judged at, in (0, 100].
    pub percentile: f64,
    /// A run that did not complete is reported (`info`), not failed: a deliberate partial check.
    pub allow_incomplete: bool,
}

/// One node's verdict.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NodeVerdict {
    /// The node (or `recording` for the file itself).
    pub node: String,
    /// `pass`, `fail`, or `info` (the OS baseline is reported, not judged).
    pub verdict: &'static str,
    /// Deadline misses.
    pub deadline_misses: u64,
    /// Data age at the percentile (us), axles only.
    pub data_age_us: Option<f64>,
    /// What broke the contract, in words.
    pub reasons: Vec<String>,
}

/// The verdicts of `cfmmr check`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckReport {
    /// The file.
    pub file: String,
    /// Every node passed and the recording is whole.
    pub pass: bool,
    /// Deadline misses allowed per node.
    pub max_misses: u64,
    /// Data age allowed (us).
    pub max_data_age_us: f64,
    /// The percentile the data age is judged at.
    pub percentile: f64,
    /// Per node, then the recording, then the run's completeness (`run`).
    pub nodes: Vec<NodeVerdict>,
}

/// A bad `cfmmr check` option.
#[derive(Debug, Error)]
#[error("{key} = {value} {allowed}")]
pub struct CheckOptionError {
    /// The flag.
    pub key: &'static str,
    /// Its value.
    pub value: String,
    /// The allowed range.
    pub allowed: &'static str,
}

/// Judges a run against a timing contract.
pub fn check(log: &RunLog, opts: &CheckOptions) -> Result<CheckReport, CheckOptionError> {
    if !(opts.percentile.is_finite() && opts.percentile > 0.0 && opts.percentile <= 100.0) {
        return Err(CheckOptionError {
            key: "--percentile",
            value: opts.percentile.to_string(),
            allowed: "must be in (0, 100]",
        });
    }
    if let Some(u) = opts.max_data_age_us
        && !(u.is_finite() && u > 0.0)
    {
        return Err(CheckOptionError {
            key: "--max-data-age-us",
            value: u.to_string(),
            allowed: "must be a positive number of microseconds",
        });
    }
    let max_data_age_us = opts.max_data_age_us.unwrap_or_else(|| {
        log.config.as_ref().map_or(2000.0, |c| {
            1e6 / f64::from(c.rates.plant_hz) + 1e6 / f64::from(c.rates.axle_hz)
        })
    });
    let mut nodes = Vec::new();
    for n in log.nodes() {
        let data_age_us = log.timing.axle_data_age_at(&n.node, opts.percentile);
        let mut reasons = Vec::new();
        if n.deadline_misses > opts.max_misses {
            reasons.push(format!(
                "{} deadline misses > {}",
                n.deadline_misses, opts.max_misses
            ));
        }
        if let Some(age) = data_age_us
            && age > max_data_age_us
        {
            reasons.push(format!(
                "data age p{} {age:.1} us > {max_data_age_us:.1} us",
                opts.percentile
            ));
        }
        if n.execution.count == 0 && n.node != OS_BASELINE {
            reasons.push("no timing recorded".into());
        }
        let verdict = if n.node == OS_BASELINE {
            // Reported beside the nodes, never judged.
            reasons.clear();
            "info"
        } else if reasons.is_empty() {
            "pass"
        } else {
            "fail"
        };
        nodes.push(NodeVerdict {
            node: n.node,
            verdict,
            deadline_misses: n.deadline_misses,
            data_age_us,
            reasons,
        });
    }
    let mut reasons: Vec<String> = log
        .scan
        .gaps
        .iter()
        .map(|g| format!("damaged {}", g.describe()))
        .collect();
    match log.topic_stats() {
        None => reasons.push("no final histogram snapshot: the run did not end cleanly".into()),
        Some(topics) => {
            let dropped: u64 = topics.iter().map(|t| t.dropped).sum();
            let unrecorded: u64 = topics.iter().map(|t| t.record_dropped).sum();
            if dropped + unrecorded > 0 {
                reasons.push(format!(
                    "{dropped} samples dropped, {unrecorded} not recorded"
                ));
            }
        }
    }
    if log.undecodable > 0 {
        reasons.push(format!("{} messages do not decode", log.undecodable));
    }
    nodes.push(NodeVerdict {
        node: "recording".into(),
        verdict: if reasons.is_empty() { "pass" } else { "fail" },
        deadline_misses: 0,
        data_age_us: None,
        reasons,
    });
    nodes.push(file_verdict(log));
    nodes.push(run_verdict(log, opts.allow_incomplete));
    Ok(CheckReport {
        file: log.path.clone(),
        pass: nodes.iter().all(|n| n.verdict != "fail"),
        max_misses: opts.max_misses,
        max_data_age_us,
        percentile: opts.percentile,
        nodes,
    })
}

/// Whether the file's own bookkeeping (footer, summary, indexes, statistics) agrees with what it
/// holds; each inconsistency names the record and the field.
fn file_verdict(log: &RunLog) -> NodeVerdict {
    let scan = &log.scan;
    let mut reasons = scan.bookkeeping.clone();
    if scan.bookkeeping_problems > reasons.len() {
        reasons.push(format!(
            "and {} more",
            scan.bookkeeping_problems - reasons.len()
        ));
    }
    NodeVerdict {
        node: "file".into(),
        verdict: if reasons.is_empty() { "pass" } else { "fail" },
        deadline_misses: 0,
        data_age_us: None,
        reasons,
    }
}

/// Whether the recorded run completed: its run summary was recorded, the plant ran every step
/// the recorded config plans, and the supervisor's outcome (when recorded) says `completed`.
fn run_verdict(log: &RunLog, allow_incomplete: bool) -> NodeVerdict {
    let mut reasons = Vec::new();
    let planned = log
        .config
        .as_ref()
        .map(|c| c.steps_for(c.scenario.duration_s));
    // The summary counts the steps it observed, from the first kinematic status on: in real
    // time that is a step or two after the plant's first. The plant's recorded loops count all.
    let loops = log
        .nodes()
        .iter()
        .find(|n| n.node == "plant")
        .map_or(0, |n| n.execution.count);
    match (&log.summary, planned) {
        (None, _) => reasons.push("no run summary recorded: the run did not end cleanly".into()),
        (Some(s), Some(planned)) if s.summary.steps.max(loops) < planned => {
            reasons.push(format!(
                "the plant ran {} of {planned} planned steps",
                s.summary.steps.max(loops)
            ));
        }
        _ => {}
    }
    if let Some(o) = &log.outcome
        && o.outcome != Outcome::Completed
    {
        let failure = o.failure.as_deref().unwrap_or("no node named");
        reasons.push(format!("the run's outcome is {:?}: {failure}", o.outcome));
    }
    let verdict = match (reasons.is_empty(), allow_incomplete) {
        (true, _) => "pass",
        (false, true) => "info",
        (false, false) => "fail",
    };
    NodeVerdict {
        node: "run".into(),
        verdict,
        deadline_misses: 0,
        data_age_us: None,
        reasons,
    }
}
