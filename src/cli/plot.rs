//! `plot`: learning curves of runs' metrics.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Args, ValueEnum};
use serde_json::json;

use cinder::Error;
use cinder::plot::{self, CurveKind, PlotOptions};

/// Which rows of `metrics.csv` to draw.
#[derive(Clone, Copy, ValueEnum)]
pub enum Kind {
    /// Evaluations if there are any, else training episodes.
    Auto,
    /// Evaluation rows.
    Eval,
    /// Training episodes.
    Train,
}

/// `cinder plot`.
#[derive(Args)]
pub struct PlotArgs {
    /// metrics.csv files.
    #[arg(required = true)]
    pub metrics: Vec<PathBuf>,
    /// Output image (.svg or .png).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Chart title.
    #[arg(long, default_value = "learning curve")]
    pub title: String,
    /// Which rows to draw.
    #[arg(long, value_enum, default_value_t = Kind::Auto)]
    pub kind: Kind,
    /// Trailing-mean window for training returns, in episodes.
    #[arg(long, default_value_t = 10)]
    pub smooth: usize,
    /// Legend labels, one per file (default: the run directory's name).
    #[arg(long)]
    pub label: Vec<String>,
    /// Draw a dashed reference line at this return.
    #[arg(long, allow_hyphen_values = true)]
    pub reference: Option<f64>,
    /// Legend label of the reference line.
    #[arg(long, default_value = "target")]
    pub reference_label: String,
}

/// Draws the curves; one JSON line.
pub fn run(a: PlotArgs) -> Result<ExitCode, Error> {
    let kind = match a.kind {
        Kind::Auto => CurveKind::Auto,
        Kind::Eval => CurveKind::Eval,
        Kind::Train => CurveKind::Train,
    };
    let series = a
        .metrics
        .iter()
        .enumerate()
        .map(|(i, path)| {
            let name = a.label.get(i).cloned().unwrap_or_else(|| run_name(path));
            plot::series_from_metrics(path, &name, kind, a.smooth)
        })
        .collect::<Result<Vec<_>, _>>()?;
    let options = PlotOptions {
        title: a.title,
        reference: a.reference.map(|y| (y, a.reference_label)),
        ..PlotOptions::default()
    };
    plot::plot(&series, &a.output, &options)?;
    println!("{}", json!({ "written": a.output, "series": series.len() }));
    Ok(ExitCode::SUCCESS)
}

/// The run directory's name of a `metrics.csv` path.
fn run_name(path: &Path) -> String {
    path.parent()
        .and_then(|p| p.file_name())
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}
