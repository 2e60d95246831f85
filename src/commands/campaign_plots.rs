//! The plots `cfmmr campaign --out FILE` writes beside FILE, each as PNG and SVG: the final
//! error's CDF per Case (`<stem>-cdf`) and the start poses, converged or not (`<stem>-starts`).

use anyhow::Context;
use cfmmr_runtime::step::campaign::{CampaignResult, RunRecord};
use cfmmr_telemetry::plot::{Series, XyPlot};
use std::path::{Path, PathBuf};

/// The start position of a run, read off its `scenario.start` override (the record's source of
/// truth: the overrides are the run).
fn start_xy(r: &RunRecord) -> Option<(f64, f64)> {
    let value = r
        .overrides
        .iter()
        .find_map(|o| o.strip_prefix("scenario.start="))?;
    let mut xs = value
        .trim_matches(|c| c == '[' || c == ']')
        .split(',')
        .map(|v| v.trim().parse::<f64>());
    match (xs.next(), xs.next()) {
        (Some(Ok(x)), Some(Ok(y))) => Some((x, y)),
        _ => None,
    }
}

/// The empirical CDF of `errors` (m) against log10 of the error (errors span three decades):
/// (log10 error, share of runs at or below it); errors under 1 um count as 1 um.
fn cdf(mut errors: Vec<f64>) -> Vec<(f64, f64)> {
    errors.sort_by(f64::total_cmp);
    let n = errors.len().max(1) as f64;
    errors
        .into_iter()
        .enumerate()
        .map(|(i, e)| (e.max(1e-6).log10(), (i + 1) as f64 / n))
        .collect()
}

/// Writes both plots beside `out`; returns the files written.
pub fn write(out: &Path, result: &CampaignResult) -> anyhow::Result<Vec<PathBuf>> {
    let dir = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let stem = out
        .file_stem()
        .map_or_else(|| "campaign".into(), |s| s.to_string_lossy().into_owned());
    let records = &result.records;
    let series = (1..=3u8)
        .filter_map(|case| {
            let errors: Vec<f64> = records
                .iter()
                .filter(|r| r.case == case)
                .map(|r| r.final_error_m)
                .collect();
            (!errors.is_empty()).then(|| Series::line(&format!("Case {case}"), cdf(errors)))
        })
        .collect();
    let errors = XyPlot {
        title: format!("Final error of O, {} runs", records.len()),
        x_label: "log10 of the final error |XA, YA| (m): -2 is 1 cm".into(),
        y_label: "share of runs at or below".into(),
        series,
        equal_aspect: false,
        log_log: false,
        legend_lower_right: true,
    };
    let (converged, failed): (Vec<&RunRecord>, Vec<&RunRecord>) =
        records.iter().partition(|r| r.converged);
    let points = |rs: &[&RunRecord]| rs.iter().filter_map(|r| start_xy(r)).collect::<Vec<_>>();
    let starts = XyPlot {
        title: "Start positions of O".into(),
        x_label: "x (m)".into(),
        y_label: "y (m)".into(),
        series: vec![
            Series::markers(
                &format!("converged ({})", converged.len()),
                points(&converged),
            ),
            Series::markers(
                &format!("not converged ({})", failed.len()),
                points(&failed),
            ),
        ],
        equal_aspect: true,
        log_log: false,
        legend_lower_right: false,
    };
    let mut files = errors
        .write(dir, &format!("{stem}-cdf"))
        .context("drawing the error CDF")?;
    files.extend(
        starts
            .write(dir, &format!("{stem}-starts"))
            .context("drawing the start poses")?,
    );
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cdf_rises_to_one_over_sorted_errors() {
        // Sorted, against log10 of the error; an error of 0 counts as 1 um.
        let c = cdf(vec![1.0, 0.01, 0.1, 0.0]);
        assert_eq!(c, vec![(-6.0, 0.25), (-2.0, 0.5), (-1.0, 0.75), (0.0, 1.0)]);
    }
}
