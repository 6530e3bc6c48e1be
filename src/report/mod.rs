//! `cinder report`: runs grouped (by algorithm and env, say), each group's final scores over
//! seeds as mean, median and interquartile mean with a stratified-bootstrap confidence interval,
//! the probability that one group's run beats another's, and learning curves as the IQM over
//! seeds with a confidence band ([`stats`] has the definitions).
//!
//! A run is a run directory: `run.toml` names its algorithm, env (with its mask and window) and
//! seed; its score is the last evaluation row of `metrics.csv`, or with [`Score::Fresh`] the
//! `mean` of `fresh.json`, the line `cinder eval RUN/model.safetensors --episodes 20 >
//! RUN/fresh.json` prints. Groups pool their runs over tasks: with `--group-by algo` the tasks
//! (envs) are the strata of the bootstrap, as rliable aggregates over a benchmark's games.

pub mod stats;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{Error, Result};
use crate::train::resume::RunSettings;
use crate::train::{METRICS_FILE, MetricsTable};

/// The file a run's fresh evaluation is saved in (`cinder eval … > RUN_DIR/fresh.json`).
pub const FRESH_FILE: &str = "fresh.json";

/// Which number is a run's score.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Score {
    /// The last evaluation row of `metrics.csv`.
    Last,
    /// The mean of `fresh.json` (a final evaluation on fresh episodes).
    Fresh,
}

/// A field runs are grouped by.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Key {
    /// The algorithm id.
    Algo,
    /// The env id with its observation mask and history window.
    Env,
}

/// One run directory's identity, score and evaluation curve.
#[derive(Clone, Debug, PartialEq)]
pub struct Run {
    /// Its directory.
    pub dir: PathBuf,
    /// Algorithm id.
    pub algo: String,
    /// The env id, with ` mask=…` and ` window=L` where the run had them.
    pub env: String,
    /// The agent's seed.
    pub seed: u64,
    /// Its score.
    pub score: f64,
    /// `(step, evaluation mean)` rows.
    pub curve: Vec<(u64, f64)>,
}

fn invalid(dir: &Path, message: impl std::fmt::Display) -> Error {
    Error::Report(format!("{}: {message}", dir.display()))
}

impl Run {
    /// Reads the run in `dir`.
    pub fn read(dir: &Path, score: Score) -> Result<Self> {
        if !dir.join(crate::train::resume::SETTINGS_FILE).is_file() {
            return Err(invalid(dir, "no run.toml: not a cinder run directory"));
        }
        let settings = RunSettings::read(dir)?;
        let curve = MetricsTable::read(&dir.join(METRICS_FILE))?.series("eval");
        let score = match score {
            Score::Last => curve
                .last()
                .map(|p| p.1)
                .ok_or_else(|| invalid(dir, "metrics.csv has no evaluation row"))?,
            Score::Fresh => {
                let path = dir.join(FRESH_FILE);
                let text = std::fs::read_to_string(&path).map_err(|e| {
                    invalid(
                        dir,
                        format!("no {FRESH_FILE} ({e}); write it with `cinder eval`"),
                    )
                })?;
                let value: serde_json::Value = serde_json::from_str(&text)
                    .map_err(|e| invalid(dir, format!("{FRESH_FILE}: {e}")))?;
                value["mean"]
                    .as_f64()
                    .ok_or_else(|| invalid(dir, format!("{FRESH_FILE} has no number `mean`")))?
            }
        };
        if !score.is_finite() {
            return Err(invalid(dir, format!("its score is {score}")));
        }
        let mut env = settings.env.clone();
        if let Some(mask) = &settings.mask {
            let kept: Vec<String> = mask.iter().map(usize::to_string).collect();
            env += &format!(" mask={}", kept.join(","));
        }
        if let Some(window) = settings.window {
            env += &format!(" window={window}");
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            algo: settings.algo,
            env,
            seed: settings.seed,
            score,
            curve,
        })
    }

    fn key(&self, keys: &[Key]) -> String {
        let part = |k: &Key| match k {
            Key::Algo => self.algo.as_str(),
            Key::Env => self.env.as_str(),
        };
        keys.iter().map(part).collect::<Vec<_>>().join(" · ")
    }
}

/// What `cinder report` computes, and how.
#[derive(Clone, Debug, PartialEq)]
pub struct ReportOptions {
    /// The fields runs are grouped by.
    pub group_by: Vec<Key>,
    /// Bootstrap resamples (rliable's default is 50,000).
    pub reps: usize,
    /// Confidence of the intervals.
    pub confidence: f64,
    /// Seed of the bootstrap.
    pub seed: u64,
}

impl Default for ReportOptions {
    fn default() -> Self {
        Self {
            group_by: vec![Key::Algo, Key::Env],
            reps: 50_000,
            confidence: 0.95,
            seed: 0,
        }
    }
}

/// One group's aggregate (the JSON object `cinder report --json` prints per group).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GroupSummary {
    /// The group's key, e.g. `sac · gym:Hopper-v5`.
    pub group: String,
    /// Runs in it.
    pub n: usize,
    /// Mean score.
    pub mean: f64,
    /// Median score.
    pub median: f64,
    /// Interquartile mean.
    pub iqm: f64,
    /// Its stratified bootstrap interval `[low, high]`.
    pub iqm_ci: [f64; 2],
    /// Its tasks (the envs its runs ran on).
    pub tasks: Vec<String>,
    /// `P(this group > other)` for each other group on the same tasks.
    pub improvement: Vec<Improvement>,
}

/// The probability that a run of one group beats a run of another on the same tasks.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Improvement {
    /// The other group.
    pub over: String,
    /// `P(X > Y)`.
    pub probability: f64,
    /// Its stratified bootstrap interval.
    pub ci: [f64; 2],
}

/// A group's learning curve: at each evaluation step all its runs share, the IQM over runs and
/// its interval.
#[derive(Clone, Debug, PartialEq)]
pub struct GroupCurve {
    /// The group's key.
    pub group: String,
    /// `(step, iqm, low, high)`.
    pub points: Vec<(u64, f64, f64, f64)>,
}

/// The runs of each group (by key), by task (by env).
type Groups<'a> = BTreeMap<String, BTreeMap<String, Vec<&'a Run>>>;

/// The runs of each group, by task.
fn grouped<'a>(runs: &'a [Run], keys: &[Key]) -> Groups<'a> {
    let mut groups = Groups::new();
    for run in runs {
        groups
            .entry(run.key(keys))
            .or_default()
            .entry(run.env.clone())
            .or_default()
            .push(run);
    }
    groups
}

fn scores(tasks: &BTreeMap<String, Vec<&Run>>) -> Vec<Vec<f64>> {
    tasks
        .values()
        .map(|runs| runs.iter().map(|r| r.score).collect())
        .collect()
}

/// Each group's summary, in the order of their keys.
pub fn summarise(runs: &[Run], options: &ReportOptions) -> Result<Vec<GroupSummary>> {
    check(options)?;
    let groups = grouped(runs, &options.group_by);
    let summaries = groups
        .iter()
        .map(|(group, tasks)| {
            let by_task = scores(tasks);
            let all = stats::pooled(&by_task);
            let ci = stats::stratified_bootstrap_ci(
                &by_task,
                stats::iqm,
                options.reps,
                options.confidence,
                options.seed,
            );
            let improvement = groups
                .iter()
                .filter(|(other, other_tasks)| {
                    *other != group && other_tasks.keys().eq(tasks.keys())
                })
                .map(|(other, other_tasks)| {
                    let (x, y) = (&by_task, &scores(other_tasks));
                    let ci =
                        stats::improvement_ci(x, y, options.reps, options.confidence, options.seed);
                    Improvement {
                        over: other.clone(),
                        probability: stats::probability_of_improvement(x, y),
                        ci: [ci.0, ci.1],
                    }
                })
                .collect();
            GroupSummary {
                group: group.clone(),
                n: all.len(),
                mean: stats::mean(&all),
                median: stats::median(&all),
                iqm: stats::iqm(&all),
                iqm_ci: [ci.0, ci.1],
                tasks: tasks.keys().cloned().collect(),
                improvement,
            }
        })
        .collect();
    Ok(summaries)
}

/// Each group's learning curve (IQM over its runs at the evaluation steps they all have).
pub fn curves(runs: &[Run], options: &ReportOptions) -> Result<Vec<GroupCurve>> {
    check(options)?;
    let groups = grouped(runs, &options.group_by);
    Ok(groups
        .iter()
        .map(|(group, tasks)| {
            let members: Vec<&Run> = tasks.values().flatten().copied().collect();
            let steps: Vec<u64> = members[0]
                .curve
                .iter()
                .map(|p| p.0)
                .filter(|s| members.iter().all(|r| r.curve.iter().any(|p| p.0 == *s)))
                .collect();
            let points = steps
                .into_iter()
                .map(|step| {
                    let at_step: Vec<Vec<f64>> = tasks
                        .values()
                        .map(|runs| {
                            let value = |r: &&Run| {
                                let row = r.curve.iter().find(|p| p.0 == step);
                                row.expect("the steps are those every run of the group has")
                                    .1
                            };
                            runs.iter().map(value).collect()
                        })
                        .collect();
                    let (low, high) = stats::stratified_bootstrap_ci(
                        &at_step,
                        stats::iqm,
                        options.reps,
                        options.confidence,
                        options.seed,
                    );
                    (step, stats::iqm(&stats::pooled(&at_step)), low, high)
                })
                .collect();
            GroupCurve {
                group: group.clone(),
                points,
            }
        })
        .collect())
}

fn check(options: &ReportOptions) -> Result<()> {
    if options.reps == 0 || options.reps > 10_000_000 {
        return Err(Error::Report(format!(
            "reps must be in 1..=10000000, got {}",
            options.reps
        )));
    }
    if !(options.confidence > 0.0 && options.confidence < 1.0) {
        return Err(Error::Report(format!(
            "the confidence must be in (0, 1), got {}",
            options.confidence
        )));
    }
    if options.group_by.is_empty() {
        return Err(Error::Report("group by at least one of algo, env".into()));
    }
    Ok(())
}

/// The summaries as a Markdown table (and a table of the probabilities of improvement where
/// two groups share their tasks).
pub fn markdown(summaries: &[GroupSummary], options: &ReportOptions) -> String {
    let pct = (options.confidence * 100.0).round();
    let mut out = format!(
        "| group | runs | mean | median | IQM | IQM {pct}% CI |\n|---|---:|---:|---:|---:|---|\n"
    );
    for s in summaries {
        out += &format!(
            "| {} | {} | {:.1} | {:.1} | {:.1} | [{:.1}, {:.1}] |\n",
            s.group, s.n, s.mean, s.median, s.iqm, s.iqm_ci[0], s.iqm_ci[1]
        );
    }
    let pairs: Vec<(&GroupSummary, &Improvement)> = summaries
        .iter()
        .flat_map(|s| s.improvement.iter().map(move |i| (s, i)))
        .collect();
    if !pairs.is_empty() {
        out += &format!("\n| X | Y | P(X > Y) | {pct}% CI |\n|---|---|---:|---|\n");
        for (s, i) in pairs {
            out += &format!(
                "| {} | {} | {:.2} | [{:.2}, {:.2}] |\n",
                s.group, i.over, i.probability, i.ci[0], i.ci[1]
            );
        }
    }
    out += &format!(
        "\nIQM: mean of the middle 50% of the runs' scores; intervals: {} stratified bootstrap \
         resamples (seed {}), percentile method, as rliable.\n",
        options.reps, options.seed
    );
    out
}
