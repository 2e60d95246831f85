//! Plots of a run, written as PNG and SVG: x-y line plots (paths, time series with their bounds)
//! and latency histograms on log-log axes. The text is drawn with an embedded DejaVu Sans
//! (`assets/`, its licence beside it), so no system font is needed.

use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use thiserror::Error;

/// A plot could not be drawn or written.
#[derive(Debug, Error)]
#[error("cannot draw {path}: {message}")]
pub struct PlotError {
    /// The file.
    pub path: String,
    /// Why.
    pub message: String,
}

/// One line of a plot.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Its legend entry.
    pub name: String,
    /// (x, y) points, in order.
    pub points: Vec<(f64, f64)>,
    /// Drawn dashed (bounds, references).
    pub dashed: bool,
    /// Drawn as one marker per point instead of a line (a target, a start).
    pub marker: bool,
}

impl Series {
    /// A solid line.
    pub fn line(name: &str, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.to_owned(),
            points,
            dashed: false,
            marker: false,
        }
    }

    /// A dashed line.
    pub fn dashed(name: &str, points: Vec<(f64, f64)>) -> Self {
        Self {
            dashed: true,
            ..Self::line(name, points)
        }
    }

    /// Markers.
    pub fn markers(name: &str, points: Vec<(f64, f64)>) -> Self {
        Self {
            marker: true,
            ..Self::line(name, points)
        }
    }
}

/// An x-y plot.
#[derive(Debug, Clone, PartialEq)]
pub struct XyPlot {
    /// The title.
    pub title: String,
    /// The x axis label, with its unit.
    pub x_label: String,
    /// The y axis label, with its unit.
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
    /// Same scale on both axes (a path in the plane).
    pub equal_aspect: bool,
    /// Log scales on both axes, for positive data (histograms).
    pub log_log: bool,
    /// Put the legend at the lower right instead of the upper right.
    pub legend_lower_right: bool,
}

const WIDTH: u32 = 1000;
const HEIGHT: u32 = 700;
const FONT: &str = "sans-serif";

fn register_font() -> bool {
    static DONE: OnceLock<bool> = OnceLock::new();
    *DONE.get_or_init(|| {
        plotters::style::register_font(
            FONT,
            FontStyle::Normal,
            include_bytes!("../assets/DejaVuSans.ttf"),
        )
        .is_ok()
    })
}

fn palette(i: usize) -> RGBColor {
    const COLOURS: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
    ];
    COLOURS[i % COLOURS.len()]
}

/// The range of `values` with a 5 % margin (a unit range around a single value).
fn span(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        return (lo - 0.5, hi + 0.5);
    }
    let m = 0.05 * (hi - lo);
    (lo - m, hi + m)
}

impl XyPlot {
    /// Writes `<dir>/<stem>.png` and `<dir>/<stem>.svg`; returns their paths.
    pub fn write(&self, dir: &Path, stem: &str) -> Result<Vec<PathBuf>, PlotError> {
        let png = dir.join(format!("{stem}.png"));
        let svg = dir.join(format!("{stem}.svg"));
        let fail = |path: &Path, e: &dyn std::fmt::Display| PlotError {
            path: path.display().to_string(),
            message: e.to_string(),
        };
        if !register_font() {
            return Err(fail(&png, &"the embedded font did not load"));
        }
        {
            let root = BitMapBackend::new(&png, (WIDTH, HEIGHT)).into_drawing_area();
            self.draw(&root).map_err(|e| fail(&png, &e))?;
            root.present().map_err(|e| fail(&png, &e))?;
        }
        {
            let root = SVGBackend::new(&svg, (WIDTH, HEIGHT)).into_drawing_area();
            self.draw(&root).map_err(|e| fail(&svg, &e))?;
            root.present().map_err(|e| fail(&svg, &e))?;
        }
        Ok(vec![png, svg])
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let points = || self.series.iter().flat_map(|s| s.points.iter());
        let (mut x, mut y) = (span(points().map(|p| p.0)), span(points().map(|p| p.1)));
        if self.equal_aspect {
            // Widen the narrower range so one metre is as long on both axes.
            let plot_ratio = f64::from(WIDTH - 90) / f64::from(HEIGHT - 110);
            let (w, h) = (x.1 - x.0, y.1 - y.0);
            if w / h < plot_ratio {
                let grow = (h * plot_ratio - w) / 2.0;
                x = (x.0 - grow, x.1 + grow);
            } else {
                let grow = (w / plot_ratio - h) / 2.0;
                y = (y.0 - grow, y.1 + grow);
            }
        }
        let mut builder = ChartBuilder::on(root);
        builder
            .caption(&self.title, (FONT, 26))
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(75);
        if self.log_log {
            let xs = || points().map(|p| p.0).filter(|v| *v > 0.0);
            let (lo, hi) = (
                xs().fold(f64::INFINITY, f64::min),
                xs().fold(0.0f64, f64::max),
            );
            let (lo, hi) = if lo.is_finite() {
                (lo / 2.0, hi * 2.0)
            } else {
                (0.1, 10.0)
            };
            let (x, y) = ((lo, hi.max(lo * 10.0)), (0.8, (y.1 * 2.0).max(10.0)));
            let mut chart = builder
                .build_cartesian_2d((x.0..x.1).log_scale(), (y.0..y.1).log_scale())
                .map_err(|e| e.to_string())?;
            self.draw_contents(&mut chart)?;
        } else {
            let mut chart = builder
                .build_cartesian_2d(x.0..x.1, y.0..y.1)
                .map_err(|e| e.to_string())?;
            self.draw_contents(&mut chart)?;
        }
        Ok(())
    }

    /// The mesh with the axis labels, the series, and the legend, on either kind of axes.
    fn draw_contents<'a, DB: DrawingBackend + 'a, X, Y>(
        &self,
        chart: &mut ChartContext<'a, DB, Cartesian2d<X, Y>>,
    ) -> Result<(), String>
    where
        X: plotters::coord::ranged1d::Ranged<ValueType = f64>
            + plotters::coord::ranged1d::ValueFormatter<f64>,
        Y: plotters::coord::ranged1d::Ranged<ValueType = f64>
            + plotters::coord::ranged1d::ValueFormatter<f64>,
        DB::ErrorType: 'static,
    {
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .label_style((FONT, 16))
            .draw()
            .map_err(|e| e.to_string())?;
        for (i, s) in self.series.iter().enumerate() {
            let colour = palette(i);
            let style = ShapeStyle::from(&colour).stroke_width(2);
            let anno = if s.marker {
                chart
                    .draw_series(
                        s.points
                            .iter()
                            .map(|p| Cross::new(*p, 9, style.stroke_width(3))),
                    )
                    .map_err(|e| e.to_string())?
            } else if self.log_log {
                chart
                    .draw_series(LineSeries::new(s.points.iter().copied(), style))
                    .map_err(|e| e.to_string())?;
                chart
                    .draw_series(s.points.iter().map(|p| Circle::new(*p, 3, style.filled())))
                    .map_err(|e| e.to_string())?
            } else if s.dashed {
                chart
                    .draw_series(DashedLineSeries::new(s.points.iter().copied(), 8, 6, style))
                    .map_err(|e| e.to_string())?
            } else {
                chart
                    .draw_series(LineSeries::new(s.points.iter().copied(), style))
                    .map_err(|e| e.to_string())?
            };
            anno.label(s.name.clone()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(3))
            });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT, 16))
            .position(if self.legend_lower_right {
                SeriesLabelPosition::LowerRight
            } else {
                SeriesLabelPosition::UpperRight
            })
            .draw()
            .map_err(|e| e.to_string())
    }
}

/// A latency histogram, re-binned for a log-log plot: ten bins a decade, one (bin centre us,
/// count) point per non-empty bin, from (value ns, count) pairs (the HdrHistogram buckets, far
/// too fine to plot as they are).
pub fn histogram_points(buckets: &[[u64; 2]]) -> Vec<(f64, f64)> {
    let mut bins: std::collections::BTreeMap<i64, u64> = std::collections::BTreeMap::new();
    for [v, c] in buckets.iter().filter(|[_, c]| *c > 0) {
        let us = (*v).max(1) as f64 / 1e3;
        *bins.entry((us.log10() * 10.0).floor() as i64).or_default() += c;
    }
    bins.into_iter()
        .map(|(b, c)| (10f64.powf((b as f64 + 0.5) / 10.0), c as f64))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_png_and_an_svg_with_text() {
        let dir = std::env::temp_dir().join(format!("cfmmr-plot-{}", std::process::id()));
        let _ = std::fs::create_dir_all(&dir);
        let plot = XyPlot {
            title: "A test".into(),
            x_label: "x (m)".into(),
            y_label: "y (m)".into(),
            series: vec![
                Series::line(
                    "path",
                    (0..100)
                        .map(|i| (i as f64 / 10.0, (i as f64 / 10.0).sin()))
                        .collect(),
                ),
                Series::dashed("bound", vec![(0.0, 1.0), (10.0, 1.0)]),
                Series::markers("target", vec![(5.0, 0.0)]),
            ],
            equal_aspect: true,
            log_log: false,
            legend_lower_right: true,
        };
        let files = plot.write(&dir, "t").unwrap();
        assert_eq!(files.len(), 2);
        let png = std::fs::read(&files[0]).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        let svg = std::fs::read_to_string(&files[1]).unwrap();
        assert!(
            svg.contains("A test") && svg.contains("target"),
            "{svg:.300}"
        );
        let hist = XyPlot {
            title: "latency".into(),
            x_label: "us".into(),
            y_label: "count".into(),
            series: vec![Series::line(
                "wake",
                histogram_points(&[[1000, 5], [20_000, 1], [3, 0]]),
            )],
            equal_aspect: false,
            log_log: true,
            legend_lower_right: false,
        };
        assert_eq!(
            histogram_points(&[[1000, 5], [1001, 2], [20_000, 1]]).len(),
            2,
            "1 us and 1.001 us share a bin"
        );
        assert_eq!(hist.write(&dir, "h").unwrap().len(), 2);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
