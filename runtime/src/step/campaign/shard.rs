//! Shards: a campaign split into N parts by run index (run i belongs to shard i mod N), each
//! run by its own process, on its own node of a cluster, and merged after.
//!
//! `--shard auto` takes the shard from the scheduler's environment:
//! - SLURM job arrays: I = (`SLURM_ARRAY_TASK_ID` - `SLURM_ARRAY_TASK_MIN`) / `SLURM_ARRAY_TASK_STEP`
//!   (min 0 and step 1 when unset), N = `SLURM_ARRAY_TASK_COUNT`; the array must be one range
//!   (`--array=0-63`, `--array=1-64`, `--array=0-126:2`), not a list.
//! - Kubernetes Indexed Jobs: I = `JOB_COMPLETION_INDEX`, N = `CFMMR_SHARD_COUNT`. Kubernetes
//!   does not export a Job's completion count to its pods, so the Job must set
//!   `CFMMR_SHARD_COUNT` to its `spec.completions` (`deploy/k8s-campaign.yaml` does).
//!
//! SLURM's variables win when both are set.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// One shard of a campaign: the runs whose index mod `count` is `index`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Shard {
    /// I, 0 <= I < N.
    pub index: u32,
    /// N >= 1.
    pub count: u32,
}

/// Why a shard was refused; every message names `--shard` (and the variable it came from).
#[derive(Debug, Error, PartialEq, Eq)]
pub enum ShardError {
    /// `--shard` is neither `I/N` nor `auto`.
    #[error("--shard {arg}: must be I/N with whole numbers 0 <= I < N, or auto")]
    Syntax {
        /// The argument as given.
        arg: String,
    },
    /// I or N out of range.
    #[error("--shard {arg}: {why}")]
    Range {
        /// The argument (or the variables) it came from.
        arg: String,
        /// What is wrong.
        why: String,
    },
    /// `--shard auto` without a scheduler's variables.
    #[error(
        "--shard auto: neither SLURM_ARRAY_TASK_ID (a SLURM job array) nor JOB_COMPLETION_INDEX (a Kubernetes Indexed Job) is set; give --shard I/N"
    )]
    NoScheduler,
    /// `--shard auto` with one variable of a pair but not the other, or one that is no number.
    #[error("--shard auto: {why}")]
    Variable {
        /// What is wrong.
        why: String,
    },
}

impl Shard {
    /// The whole campaign as one shard.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// A shard, checked: N >= 1 and I < N. `arg` names where it came from in the error.
    pub fn new(index: u32, count: u32, arg: &str) -> Result<Self, ShardError> {
        let range = |why: String| ShardError::Range {
            arg: arg.to_owned(),
            why,
        };
        if count == 0 {
            return Err(range("N must be at least 1".into()));
        }
        if index >= count {
            return Err(range(format!(
                "I = {index} must be below N = {count} (0 <= I < N)"
            )));
        }
        Ok(Self { index, count })
    }

    /// `I/N` (`auto` is [`Shard::from_env`]'s).
    pub fn parse(arg: &str) -> Result<Self, ShardError> {
        let syntax = || ShardError::Syntax {
            arg: arg.to_owned(),
        };
        let (i, n) = arg.split_once('/').ok_or_else(syntax)?;
        let number = |s: &str| {
            if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) {
                return Err(syntax());
            }
            s.parse::<u32>().map_err(|_| ShardError::Range {
                arg: arg.to_owned(),
                why: format!("{s} is larger than {}", u32::MAX),
            })
        };
        Self::new(number(i)?, number(n)?, arg)
    }

    /// The shard the scheduler gave this process (the module doc says how), reading variables
    /// through `var`.
    pub fn from_env(var: impl Fn(&str) -> Option<String>) -> Result<Self, ShardError> {
        let number = |name: &str| -> Result<Option<u64>, ShardError> {
            match var(name) {
                None => Ok(None),
                Some(v) => v
                    .trim()
                    .parse::<u64>()
                    .map(Some)
                    .map_err(|_| ShardError::Variable {
                        why: format!("{name} = {v:?} is not a whole number"),
                    }),
            }
        };
        let missing = |set: &str, unset: &str, hint: &str| ShardError::Variable {
            why: format!("{set} is set but {unset} is not{hint}"),
        };
        let (index, count, from) = if let Some(id) = number("SLURM_ARRAY_TASK_ID")? {
            let count = number("SLURM_ARRAY_TASK_COUNT")?
                .ok_or_else(|| missing("SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT", ""))?;
            let min = number("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let step = number("SLURM_ARRAY_TASK_STEP")?.unwrap_or(1).max(1);
            if id < min || !(id - min).is_multiple_of(step) {
                return Err(ShardError::Variable {
                    why: format!(
                        "SLURM_ARRAY_TASK_ID = {id} is not in the range from SLURM_ARRAY_TASK_MIN = {min} by SLURM_ARRAY_TASK_STEP = {step}: the array must be one range such as --array=0-63"
                    ),
                });
            }
            let what = format!(
                "auto (SLURM_ARRAY_TASK_ID = {id}, SLURM_ARRAY_TASK_MIN = {min}, SLURM_ARRAY_TASK_COUNT = {count})"
            );
            ((id - min) / step, count, what)
        } else if let Some(index) = number("JOB_COMPLETION_INDEX")? {
            let count = number("CFMMR_SHARD_COUNT")?.ok_or_else(|| {
                missing(
                    "JOB_COMPLETION_INDEX",
                    "CFMMR_SHARD_COUNT",
                    " (Kubernetes does not export a Job's completions: set it to spec.completions)",
                )
            })?;
            let what =
                format!("auto (JOB_COMPLETION_INDEX = {index}, CFMMR_SHARD_COUNT = {count})");
            (index, count, what)
        } else {
            return Err(ShardError::NoScheduler);
        };
        let fit = |v: u64| {
            u32::try_from(v).map_err(|_| ShardError::Range {
                arg: from.clone(),
                why: format!("{v} is larger than {}", u32::MAX),
            })
        };
        Self::new(fit(index)?, fit(count)?, &from)
    }

    /// Whether run `run` belongs to this shard.
    pub fn holds(&self, run: u32) -> bool {
        run % self.count == self.index
    }

    /// This shard's runs of a campaign of `runs` runs, in index order.
    pub fn runs(&self, runs: u32) -> impl Iterator<Item = u32> + use<> {
        (self.index..runs).step_by(self.count as usize)
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}
