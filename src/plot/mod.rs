//! Learning-curve plots (`cinder plot`): return against env steps for one or more runs, as
//! SVG or PNG (chosen by the output's extension).

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;

use crate::error::{Error, Result};
use crate::train::MetricsTable;

/// DejaVu Sans cut down to the glyphs plots need, registered with plotters for text layout
/// and PNG rendering (SVG viewers draw the text with their own fonts).
const FONT: &[u8] = include_bytes!("DejaVuSans-subset.ttf");

/// Matplotlib's "tab10" colours: distinct and readable on white.
const COLORS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
            .unwrap_or_else(|_| panic!("the embedded font is a valid TrueType file"));
    });
}

/// One curve.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// `(step, return)` points in step order.
    pub points: Vec<(u64, f64)>,
}

/// Which rows of `metrics.csv` to draw.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CurveKind {
    /// Deterministic evaluations if the run has any, else training episodes.
    Auto,
    /// Evaluation rows.
    Eval,
    /// Training episodes, smoothed over a window of episodes.
    Train,
}

/// Extracts the curve of one metrics file; training returns are smoothed with a trailing mean
/// over `smooth` episodes.
pub fn series_from_metrics(
    path: &Path,
    label: &str,
    kind: CurveKind,
    smooth: usize,
) -> Result<Series> {
    let table = MetricsTable::read(path)?;
    let eval = table.series("eval");
    let use_eval = match kind {
        CurveKind::Eval => true,
        CurveKind::Train => false,
        CurveKind::Auto => !eval.is_empty(),
    };
    let points = if use_eval {
        eval
    } else {
        let train = table.series("train");
        let w = smooth.max(1);
        (0..train.len())
            .map(|i| {
                let lo = (i + 1).saturating_sub(w);
                let window = &train[lo..=i];
                let mean = window.iter().map(|p| p.1).sum::<f64>() / window.len() as f64;
                (train[i].0, mean)
            })
            .collect()
    };
    if points.is_empty() {
        return Err(Error::Plot(format!(
            "{} has no rows to plot",
            path.display()
        )));
    }
    Ok(Series {
        label: label.to_string(),
        points,
    })
}

/// Plot options.
#[derive(Clone, Debug, PartialEq)]
pub struct PlotOptions {
    /// Title above the chart.
    pub title: String,
    /// Label of the x axis.
    pub x_label: String,
    /// Label of the y axis.
    pub y_label: String,
    /// A dashed horizontal reference line (e.g. a target return) and its label.
    pub reference: Option<(f64, String)>,
    /// Width and height in pixels.
    pub size: (u32, u32),
}

impl Default for PlotOptions {
    fn default() -> Self {
        Self {
            title: "learning curve".into(),
            x_label: "env steps".into(),
            y_label: "return".into(),
            reference: None,
            size: (900, 540),
        }
    }
}

/// Draws the curves to `out` (`.svg` or `.png`).
pub fn plot(series: &[Series], out: &Path, options: &PlotOptions) -> Result<()> {
    plot_with_bands(series, &[], out, options)
}

/// A shaded band `(step, low, high)` around a curve (a confidence interval, say).
pub type Band = Vec<(u64, f64, f64)>;

/// Draws the curves to `out` (`.svg` or `.png`), each `series[i]` over a shaded `bands[i]`
/// where one is given.
pub fn plot_with_bands(
    series: &[Series],
    bands: &[Band],
    out: &Path,
    options: &PlotOptions,
) -> Result<()> {
    let bands: Vec<Band> = bands
        .iter()
        .map(|b| {
            b.iter()
                .copied()
                .filter(|p| p.1.is_finite() && p.2.is_finite())
                .collect()
        })
        .collect();
    if let Some((y, _)) = &options.reference
        && !y.is_finite()
    {
        return Err(Error::Plot(format!(
            "the reference line must be finite, not {y}"
        )));
    }
    // NaN or infinite returns (a diverged run) cannot be drawn; they are left out.
    let series: Vec<Series> = series
        .iter()
        .map(|s| Series {
            label: s.label.clone(),
            points: s
                .points
                .iter()
                .copied()
                .filter(|p| p.1.is_finite())
                .collect(),
        })
        .collect();
    let series = series.as_slice();
    if series.is_empty() || series.iter().all(|s| s.points.is_empty()) {
        return Err(Error::Plot(
            "nothing to plot: no finite returns in the given metrics".into(),
        ));
    }
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| Error::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    // Text layout needs font metrics for both formats.
    register_font();
    match out.extension().and_then(|e| e.to_str()) {
        Some("svg") => draw(
            SVGBackend::new(out, options.size).into_drawing_area(),
            series,
            &bands,
            options,
        ),
        Some("png") => draw(
            BitMapBackend::new(out, options.size).into_drawing_area(),
            series,
            &bands,
            options,
        ),
        _ => Err(Error::Plot(format!(
            "{}: the output must end in .svg or .png",
            out.display()
        ))),
    }
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    series: &[Series],
    bands: &[Band],
    options: &PlotOptions,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| Error::Plot(e.to_string());
    root.fill(&WHITE).map_err(err)?;
    let x_max = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.0))
        .max()
        .unwrap_or(1)
        .max(1) as f64;
    let mut ys: Vec<f64> = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .chain(bands.iter().flatten().flat_map(|p| [p.1, p.2]))
        .collect();
    if let Some((y, _)) = &options.reference {
        ys.push(*y);
    }
    let y_min = ys.iter().copied().fold(f64::INFINITY, f64::min);
    let y_max = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let pad = ((y_max - y_min) * 0.05).max(1e-6);
    // Enough decimals to tell ten ticks across the range apart, no more.
    let decimals = (-((y_max - y_min + 2.0 * pad) / 10.0).log10().floor()).clamp(0.0, 8.0) as usize;
    let mut chart = ChartBuilder::on(&root)
        .caption(&options.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..x_max, (y_min - pad)..(y_max + pad))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(&options.x_label)
        .x_label_formatter(&|x| {
            if x_max >= 10_000.0 {
                format!("{}k", x / 1000.0)
            } else {
                format!("{x:.0}")
            }
        })
        .y_label_formatter(&|y| {
            let label = format!("{y:.decimals$}");
            // A tick a hair below zero reads "0", not "-0.00".
            match label.strip_prefix('-') {
                Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
                _ => label,
            }
        })
        .y_desc(&options.y_label)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    for (i, band) in bands.iter().enumerate().filter(|(_, b)| !b.is_empty()) {
        let color = COLORS[i % COLORS.len()].mix(0.2);
        let upper = band.iter().map(|&(x, _, high)| (x as f64, high));
        let lower = band.iter().rev().map(|&(x, low, _)| (x as f64, low));
        chart
            .draw_series(std::iter::once(Polygon::new(
                upper.chain(lower).collect::<Vec<_>>(),
                color.filled(),
            )))
            .map_err(err)?;
    }
    for (i, s) in series.iter().enumerate() {
        let color = COLORS[i % COLORS.len()].to_rgba();
        chart
            .draw_series(LineSeries::new(
                s.points.iter().map(|&(x, y)| (x as f64, y)),
                color.stroke_width(2),
            ))
            .map_err(err)?
            .label(s.label.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
    }
    if let Some((y, label)) = &options.reference {
        let y = *y;
        chart
            .draw_series(DashedLineSeries::new(
                vec![(0.0, y), (x_max, y)],
                6,
                4,
                BLACK.stroke_width(1),
            ))
            .map_err(err)?
            .label(label.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], BLACK.stroke_width(1))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}
