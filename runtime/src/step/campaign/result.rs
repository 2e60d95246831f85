//! A campaign's result file (`cfmmr campaign --out FILE`): the campaign's identity and every
//! run's record, so that shards merged back give the report of the whole campaign exactly; and
//! the merge, which refuses what does not make one campaign.
//!
//! The identity is the config path and `--set` arguments as given (for the reproduce lines),
//! the hash of the resolved config, `campaign.seed` and `campaign.runs`. Two files belong to one
//! campaign when hash, seed and runs agree; the merge takes path and arguments from its first
//! file. Every run of the campaign must be in exactly one file, in the file of its shard.

use super::Shard;
use super::report::{
    CampaignReport, RunRecord, RunStats, per_case, per_n_axles, reproduce_line, worst_runs,
};
use crate::config::Config;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use thiserror::Error;

/// What a result file says it is in its `format` field.
pub const RESULT_FORMAT: &str = "cfmmr-campaign-result/2";

/// FNV-1a, 64 bits, of `bytes`: an identity check between files of one campaign (not a
/// defence against a forged file).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Which campaign a result belongs to.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignIdentity {
    /// The config path as given on the command line.
    pub config: String,
    /// The `--set` arguments as given (`--runs N` as `campaign.runs=N`), before each run's own.
    pub sets: Vec<String>,
    /// `fnv1a64:` and the hex FNV-1a of `Config::to_toml()` of the resolved config, with
    /// `campaign.threads` set to 0 (the thread count changes no result).
    pub config_hash: String,
    /// `campaign.seed`.
    pub seed: u64,
    /// `campaign.runs`.
    pub runs: u32,
}

impl CampaignIdentity {
    /// The identity of the campaign of `config`, loaded from `path` with `sets`.
    pub fn of(config: &Config, path: &str, sets: &[String]) -> Result<Self, toml::ser::Error> {
        let mut resolved = config.clone();
        resolved.campaign.threads = 0;
        let text = resolved.to_toml()?;
        Ok(Self {
            config: path.to_owned(),
            sets: sets.to_vec(),
            config_hash: format!("fnv1a64:{:016x}", fnv1a64(text.as_bytes())),
            seed: config.campaign.seed,
            runs: config.campaign.runs,
        })
    }

    /// The command line that re-runs `record` alone.
    pub fn reproduce(&self, record: &RunRecord) -> String {
        let sets: Vec<String> = self.sets.iter().chain(&record.overrides).cloned().collect();
        reproduce_line(&self.config, &sets)
    }
}

/// A result file: one shard's runs (or the whole campaign's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignResult {
    /// [`RESULT_FORMAT`].
    pub format: String,
    /// The campaign.
    pub campaign: CampaignIdentity,
    /// The shard these runs are (0/1: every run).
    pub shard: Shard,
    /// Result files merged into this one (0: run here).
    pub merged_files: usize,
    /// Worker threads (of a merge, the sum).
    pub threads: usize,
    /// Wall-clock time (s; of a merge, the longest).
    pub wall_time_s: f64,
    /// Every run's record, by run index.
    pub records: Vec<RunRecord>,
}

impl CampaignResult {
    /// The report of these runs.
    pub fn report(&self) -> CampaignReport {
        let all = RunStats::of(self.records.iter());
        let wall = self.wall_time_s.max(f64::MIN_POSITIVE);
        CampaignReport {
            per_case: per_case(&self.records),
            per_n_axles: per_n_axles(&self.records),
            worst: worst_runs(&self.records, |r| self.campaign.reproduce(r)),
            seed: self.campaign.seed,
            config: self.campaign.config.clone(),
            config_hash: self.campaign.config_hash.clone(),
            shard: self.shard,
            merged_files: self.merged_files,
            wall_time_s: self.wall_time_s,
            runs_per_s: all.runs as f64 / wall,
            plant_steps_per_s: all.plant_steps as f64 / wall,
            threads: self.threads,
            all,
        }
    }

    /// Reads a result file's text; `file` names it in the error.
    pub fn from_json(text: &str, file: &str) -> Result<Self, CampaignMergeError> {
        let not = |reason: String| CampaignMergeError::NotAResult {
            file: file.to_owned(),
            reason,
        };
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| not(format!("not JSON ({e})")))?;
        if value.get("format").and_then(|f| f.as_str()) != Some(RESULT_FORMAT) {
            return Err(not(format!("no \"format\": \"{RESULT_FORMAT}\"")));
        }
        serde_json::from_value(value).map_err(|e| not(e.to_string()))
    }
}

/// Why result files do not merge into one campaign; every message names the file.
#[derive(Debug, Error)]
pub enum CampaignMergeError {
    /// No file to merge.
    #[error("--merge: no result file given")]
    Empty,
    /// The file is not a campaign result.
    #[error("{file} is not a cfmmr campaign result file: {reason}")]
    NotAResult {
        /// The file.
        file: String,
        /// What is wrong.
        reason: String,
    },
    /// The file belongs to another campaign than the first file.
    #[error(
        "{file}: {what} {value} differs from {first}'s {first_value}: shards of different campaigns"
    )]
    OtherCampaign {
        /// The file.
        file: String,
        /// `config_hash`, `seed` or `runs`.
        what: &'static str,
        /// Its value there.
        value: String,
        /// The first file.
        first: String,
        /// Its value in the first file.
        first_value: String,
    },
    /// A run that is not the file's shard's, or beyond the campaign.
    #[error("{file}: run {run} does not belong to shard {shard} of a campaign of {runs} runs")]
    Foreign {
        /// The file.
        file: String,
        /// The run's index.
        run: u32,
        /// The file's shard.
        shard: Shard,
        /// The campaign's runs.
        runs: u32,
    },
    /// A run in two files (or twice in one).
    #[error("{file}: run {run} is also in {other}")]
    Duplicate {
        /// The file.
        file: String,
        /// The run's index.
        run: u32,
        /// The file that had it first.
        other: String,
    },
    /// Runs in no file.
    #[error(
        "{missing} of the campaign's {runs} runs are in none of the files (the first: run {first}): a shard file is missing"
    )]
    Missing {
        /// How many.
        missing: u32,
        /// The campaign's runs.
        runs: u32,
        /// The lowest missing index.
        first: u32,
    },
}

/// Merges result files (each its name and its parsed contents) into the whole campaign's
/// result: the same campaign in every file, every run exactly once, in its file's shard.
pub fn merge(files: Vec<(String, CampaignResult)>) -> Result<CampaignResult, CampaignMergeError> {
    let Some((first_name, first)) = files.first() else {
        return Err(CampaignMergeError::Empty);
    };
    let id = first.campaign.clone();
    let first_name = first_name.clone();
    let runs = id.runs;
    let mut owner: HashMap<u32, usize> = HashMap::new();
    for (k, (name, f)) in files.iter().enumerate() {
        let c = &f.campaign;
        // Seed and runs first: they are in the hash too, and name the difference better.
        for (what, value, first_value) in [
            ("seed", c.seed.to_string(), id.seed.to_string()),
            ("runs", c.runs.to_string(), id.runs.to_string()),
            ("config_hash", c.config_hash.clone(), id.config_hash.clone()),
        ] {
            if value != first_value {
                return Err(CampaignMergeError::OtherCampaign {
                    file: name.clone(),
                    what,
                    value,
                    first: first_name,
                    first_value,
                });
            }
        }
        for r in &f.records {
            if r.run >= runs || !f.shard.holds(r.run) {
                return Err(CampaignMergeError::Foreign {
                    file: name.clone(),
                    run: r.run,
                    shard: f.shard,
                    runs,
                });
            }
            if let Some(&other) = owner.get(&r.run) {
                return Err(CampaignMergeError::Duplicate {
                    file: name.clone(),
                    run: r.run,
                    other: files.get(other).map_or_else(String::new, |o| o.0.clone()),
                });
            }
            owner.insert(r.run, k);
        }
    }
    if let Some(first_missing) = (0..runs).find(|i| !owner.contains_key(i)) {
        return Err(CampaignMergeError::Missing {
            missing: runs - owner.len() as u32,
            runs,
            first: first_missing,
        });
    }
    let merged_files = files.len();
    let threads = files.iter().map(|(_, f)| f.threads).sum();
    let wall_time_s = files.iter().map(|(_, f)| f.wall_time_s).fold(0.0, f64::max);
    let mut records: Vec<RunRecord> = files.into_iter().flat_map(|(_, f)| f.records).collect();
    records.sort_by_key(|r| r.run);
    Ok(CampaignResult {
        format: RESULT_FORMAT.to_owned(),
        campaign: id,
        shard: Shard::WHOLE,
        merged_files,
        threads,
        wall_time_s,
        records,
    })
}
