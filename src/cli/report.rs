//! `report`: runs aggregated over seeds (IQM, bootstrap intervals, probability of improvement).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, ValueEnum};

use cinder::Error;
use cinder::plot::{self, PlotOptions, Series};
use cinder::report::{self, Key, ReportOptions, Run, Score};

/// Which number is a run's score.
#[derive(Clone, Copy, ValueEnum)]
pub enum ScoreArg {
    /// The last evaluation row of metrics.csv.
    Last,
    /// The mean of RUN_DIR/fresh.json (`cinder eval RUN_DIR/model.safetensors --episodes 20 >
    /// RUN_DIR/fresh.json`).
    Fresh,
}

/// A field to group runs by.
#[derive(Clone, Copy, ValueEnum)]
pub enum KeyArg {
    /// The algorithm.
    Algo,
    /// The env, with its mask and window.
    Env,
}

/// `cinder report`.
#[derive(Args)]
pub struct ReportArgs {
    /// Run directories.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Group runs by these fields (comma-separated); runs of one group on different envs are
    /// pooled with the envs as the bootstrap's strata.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [KeyArg::Algo, KeyArg::Env])]
    pub group_by: Vec<KeyArg>,
    /// A run's score.
    #[arg(long, value_enum, default_value_t = ScoreArg::Last)]
    pub score: ScoreArg,
    /// Bootstrap resamples.
    #[arg(long, default_value_t = 50_000)]
    pub reps: usize,
    /// Seed of the bootstrap.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Confidence of the intervals.
    #[arg(long, default_value_t = 0.95)]
    pub confidence: f64,
    /// Write the Markdown table here (default: print it).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Draw each group's IQM learning curve with its interval as a band (.svg or .png).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Print one JSON object per group instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Reads the runs, prints or writes the report, draws the curves.
pub fn run(a: ReportArgs) -> Result<ExitCode, Error> {
    let score = match a.score {
        ScoreArg::Last => Score::Last,
        ScoreArg::Fresh => Score::Fresh,
    };
    for (i, dir) in a.runs.iter().enumerate() {
        if a.runs[..i].contains(dir) {
            return Err(Error::Report(format!(
                "{} is given twice (each run counts once)",
                dir.display()
            )));
        }
    }
    let runs = a
        .runs
        .iter()
        .map(|dir| Run::read(dir, score))
        .collect::<Result<Vec<_>, _>>()?;
    let options = ReportOptions {
        group_by: a
            .group_by
            .iter()
            .map(|k| match k {
                KeyArg::Algo => Key::Algo,
                KeyArg::Env => Key::Env,
            })
            .collect(),
        reps: a.reps,
        confidence: a.confidence,
        seed: a.seed,
    };
    let summaries = report::summarise(&runs, &options)?;
    if a.json {
        for s in &summaries {
            println!(
                "{}",
                serde_json::to_string(s).expect("a summary serialises")
            );
        }
    }
    let table = report::markdown(&summaries, &options);
    match &a.output {
        Some(path) => cinder::checkpoint::atomic_write(path, table.as_bytes())?,
        None if !a.json => print!("{table}"),
        None => {}
    }
    if let Some(path) = &a.plot {
        let curves = report::curves(&runs, &options)?;
        let series: Vec<Series> = curves
            .iter()
            .map(|c| Series {
                label: c.group.clone(),
                points: c.points.iter().map(|p| (p.0, p.1)).collect(),
            })
            .collect();
        let bands: Vec<plot::Band> = curves
            .iter()
            .map(|c| c.points.iter().map(|p| (p.0, p.2, p.3)).collect())
            .collect();
        let title = format!(
            "IQM over seeds, {:.0}% bootstrap CI",
            options.confidence * 100.0
        );
        let options = PlotOptions {
            title,
            y_label: "evaluation return".into(),
            ..PlotOptions::default()
        };
        plot::plot_with_bands(&series, &bands, path, &options)?;
    }
    Ok(ExitCode::SUCCESS)
}
