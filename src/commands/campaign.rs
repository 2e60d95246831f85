//! `cfmmr campaign CONFIG`: a Monte Carlo campaign of closed-loop runs on every core, one shard
//! of it (`--shard I/N`, `--shard auto` on a cluster) written to a result file (`--out`), and
//! `cfmmr campaign --merge` of the shards' files into the whole campaign's report.

use super::print::print_json;
use super::{bad_input, load};
use anyhow::Context;
use cfmmr_runtime::step::campaign::{
    CampaignReport, CampaignResult, CampaignRunError, RunStats, Shard, merge, run_campaign,
};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// The most runs a campaign holds (`campaign.runs`).
const MAX_RUNS: u32 = 10_000_000;

/// `cfmmr campaign`.
#[derive(clap::Args)]
pub struct Args {
    /// Scenario config (TOML); its [campaign] table sets the campaign.
    #[arg(required_unless_present = "merge", conflicts_with = "merge")]
    config: Option<PathBuf>,
    /// Override a config key with a TOML value (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE", conflicts_with = "merge")]
    set: Vec<String>,
    /// Runs in the campaign (sets campaign.runs).
    #[arg(long, value_name = "N", conflicts_with = "merge")]
    runs: Option<u32>,
    /// Run one shard: I/N runs the runs whose index mod N is I; auto takes I and N from a SLURM
    /// job array or a Kubernetes Indexed Job (with CFMMR_SHARD_COUNT).
    #[arg(long, value_name = "I/N|auto", conflicts_with = "merge")]
    shard: Option<String>,
    /// Merge result files into the whole campaign's report (a directory: every *.json in it).
    #[arg(long, value_name = "DIR_OR_FILES", num_args = 1..)]
    merge: Vec<PathBuf>,
    /// Write the result file (the campaign's identity and every run's record) to FILE.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Print one JSON object instead of the human summary.
    #[arg(long)]
    json: bool,
}

/// Runs the campaign (or merges result files) and prints its report.
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    if !a.merge.is_empty() {
        return run_merge(&a);
    }
    let Some(path) = &a.config else {
        eprintln!("cfmmr campaign: give CONFIG, or --merge with result files");
        return Ok(bad_input());
    };
    let mut sets = a.set.clone();
    if let Some(n) = a.runs {
        if !(1..=MAX_RUNS).contains(&n) {
            eprintln!("cfmmr campaign: --runs {n} must be in [1, {MAX_RUNS}]");
            return Ok(bad_input());
        }
        sets.push(format!("campaign.runs={n}"));
    }
    let shard = match a.shard.as_deref() {
        None => Ok(Shard::WHOLE),
        Some("auto") => Shard::from_env(|k| std::env::var(k).ok()),
        Some(s) => Shard::parse(s),
    };
    let shard = match shard {
        Ok(s) => s,
        Err(e) => {
            eprintln!("cfmmr campaign: {e}");
            return Ok(bad_input());
        }
    };
    let Some(cfg) = load(path, &sets) else {
        return Ok(bad_input());
    };
    // The result file is claimed before hours of runs, so a bad --out fails now.
    let out = match a.out.as_deref().map(ResultFile::create).transpose() {
        Ok(out) => out,
        Err(e) => {
            eprintln!("cfmmr campaign: {e:#}");
            return Ok(bad_input());
        }
    };
    let progress = Progress::new();
    let shown = path.display().to_string();
    let ran = run_campaign(&cfg, &shown, &sets, shard, &|done, total| {
        progress.update(done, total);
    });
    progress.finish();
    let result = match ran {
        Ok(r) => r,
        Err(e @ (CampaignRunError::EmptyShard { .. } | CampaignRunError::Run { .. })) => {
            eprintln!("cfmmr campaign: {e}");
            return Ok(bad_input());
        }
        Err(e) => return Err(e).context("running the campaign"),
    };
    let plots = match (&a.out, out) {
        (Some(path), Some(out)) => {
            out.write(&result)?;
            super::campaign_plots::write(path, &result)?
        }
        _ => Vec::new(),
    };
    let code = print_report(&result.report(), a.json)?;
    print_plots(&plots, a.json);
    Ok(code)
}

/// Where the plots went, on the human summary's last lines.
fn print_plots(plots: &[PathBuf], json: bool) {
    if json || plots.is_empty() {
        return;
    }
    println!("  plots:");
    for p in plots {
        println!("    {}", p.display());
    }
}

/// `--merge`: the result files, merged, reported (and written with `--out`).
fn run_merge(a: &Args) -> anyhow::Result<ExitCode> {
    let out = match a.out.as_deref().map(ResultFile::create).transpose() {
        Ok(out) => out,
        Err(e) => {
            eprintln!("cfmmr campaign: {e:#}");
            return Ok(bad_input());
        }
    };
    let merged = match read_results(&a.merge).and_then(|files| Ok(merge(files)?)) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("cfmmr campaign: {e:#}");
            return Ok(bad_input());
        }
    };
    let plots = match (&a.out, out) {
        (Some(path), Some(out)) => {
            out.write(&merged)?;
            super::campaign_plots::write(path, &merged)?
        }
        _ => Vec::new(),
    };
    let code = print_report(&merged.report(), a.json)?;
    print_plots(&plots, a.json);
    Ok(code)
}

/// The result files named by `--merge`: each file as given, each directory's `*.json` files in
/// name order; every one read and parsed, or the error naming it.
fn read_results(args: &[PathBuf]) -> anyhow::Result<Vec<(String, CampaignResult)>> {
    let mut files = Vec::new();
    for arg in args {
        if arg.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(arg)
                .with_context(|| format!("--merge {}: cannot list it", arg.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "json"))
                .collect();
            found.sort();
            if found.is_empty() {
                anyhow::bail!("--merge {}: no *.json file in it", arg.display());
            }
            files.extend(found);
        } else {
            files.push(arg.clone());
        }
    }
    files
        .into_iter()
        .map(|f| {
            let name = f.display().to_string();
            let text =
                std::fs::read_to_string(&f).with_context(|| format!("cannot read {name}"))?;
            Ok((name.clone(), CampaignResult::from_json(&text, &name)?))
        })
        .collect()
}

/// A result file being written: a temporary beside it, renamed over it once whole, so that a
/// shard killed half-way leaves no file a merge could take for a result.
struct ResultFile {
    path: PathBuf,
    temporary: PathBuf,
    file: std::fs::File,
}

impl ResultFile {
    /// Creates the temporary beside `path`.
    fn create(path: &Path) -> anyhow::Result<Self> {
        let mut name = path.file_name().unwrap_or_default().to_os_string();
        name.push(".tmp");
        let temporary = path.with_file_name(name);
        let file = std::fs::File::create(&temporary)
            .with_context(|| format!("--out {}: cannot write it", path.display()))?;
        Ok(Self {
            path: path.to_owned(),
            temporary,
            file,
        })
    }

    /// Writes `result` and puts the file in place.
    fn write(mut self, result: &CampaignResult) -> anyhow::Result<()> {
        use std::io::Write;
        let shown = self.path.display().to_string();
        let text = serde_json::to_string(result).context("encoding the result")?;
        writeln!(self.file, "{text}")
            .and_then(|()| self.file.sync_all())
            .and_then(|()| std::fs::rename(&self.temporary, &self.path))
            .with_context(|| format!("writing {shown}"))
    }
}

impl Drop for ResultFile {
    /// A result never written leaves no temporary behind (once renamed, there is none).
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.temporary);
    }
}

/// A progress line on standard error when it is a terminal; nothing otherwise.
struct Progress {
    show: bool,
    shown: std::sync::atomic::AtomicBool,
}

impl Progress {
    fn new() -> Self {
        use std::io::IsTerminal;
        Self {
            show: std::io::stderr().is_terminal(),
            shown: std::sync::atomic::AtomicBool::new(false),
        }
    }

    /// `done` of `total` runs (called from the worker threads, in any order).
    fn update(&self, done: usize, total: usize) {
        if self.show {
            use std::io::Write;
            self.shown.store(true, std::sync::atomic::Ordering::Relaxed);
            let _ = write!(
                std::io::stderr().lock(),
                "\rcfmmr campaign: {done}/{total} runs"
            );
        }
    }

    /// Ends the line, if one was begun, once every worker is done.
    fn finish(&self) {
        if self.shown.load(std::sync::atomic::Ordering::Relaxed) {
            eprintln!();
        }
    }
}

/// One line of a set of runs' statistics, and one of its tails.
fn stats_line(s: &RunStats) -> String {
    let e = &s.final_error_m;
    format!(
        "converged {:.2} %  final error p50 {:.4}  p90 {:.4}  p99 {:.4}  max {:.4} m  torque saturated in {:.3} % of axle steps (worst run {:.2} %)\n             out of bounds: {} steps ({} by an axle) in {} runs (worst run {:.2} % of its steps); axles asked to reverse in {} runs (down to {:.3} m/s); a frame out of its model's range in {} runs",
        100.0 * s.converged_share,
        e.p50,
        e.p90,
        e.p99,
        e.max,
        100.0 * s.saturated_share,
        100.0 * s.worst_saturated_share,
        s.bound_violations,
        s.axle_bound_violations,
        s.runs_with_bound_violations,
        100.0 * s.worst_bound_violation_share,
        s.runs_with_reversing_axle,
        s.min_axle_speed_mps,
        s.runs_with_frame_out_of_range,
    )
}

/// Prints the report: one JSON object, or the human summary.
fn print_report(r: &CampaignReport, json: bool) -> anyhow::Result<ExitCode> {
    if json {
        print_json(r)?;
        return Ok(ExitCode::SUCCESS);
    }
    let from = if r.merged_files > 0 {
        format!("merged from {} result files", r.merged_files)
    } else {
        format!("shard {}", r.shard)
    };
    println!(
        "cfmmr campaign: {} runs of {} (seed {}, {from}), {:.3} s wall time on {} threads: {:.2} runs/s, {:.3e} plant steps/s",
        r.all.runs, r.config, r.seed, r.wall_time_s, r.threads, r.runs_per_s, r.plant_steps_per_s
    );
    println!("  all      {}", stats_line(&r.all));
    for (case, s) in &r.per_case {
        println!("  Case {case}   {} ({} runs)", stats_line(s), s.runs);
    }
    if r.per_n_axles.len() > 1 {
        for (n, s) in &r.per_n_axles {
            println!("  {n:2} axles {} ({} runs)", stats_line(s), s.runs);
        }
    }
    println!("  worst runs by final error:");
    for w in &r.worst {
        println!(
            "    run {} (Case {}, {}): {:.4} m",
            w.run,
            w.case,
            if w.converged {
                "converged"
            } else {
                "NOT converged"
            },
            w.error_m
        );
        println!("      {}", w.reproduce);
    }
    Ok(ExitCode::SUCCESS)
}
