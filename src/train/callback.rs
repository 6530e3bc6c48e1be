//! Callbacks: code of the user's (or a built-in rule) that the training loop calls at each
//! episode end, each evaluation and each checkpoint, and that may stop the run, as
//! Stable-Baselines3's `BaseCallback` (`StopTrainingOnRewardThreshold`,
//! `StopTrainingOnNoModelImprovement`).
//!
//! A stopped run ends as one that reached its budget: the final checkpoint is written, the run
//! directory is marked finished, and [`TrainReport::stopped_by`](super::TrainReport::stopped_by)
//! says why. Callbacks draw no random numbers, so a run that is not stopped gives the same
//! numbers with or without them.

use std::path::Path;

use super::{EvalResult, MetricsRow};
use crate::config::TrainConfig;

/// What the loop does after a callback.
#[derive(Clone, Debug, PartialEq)]
pub enum Control {
    /// Go on.
    Continue,
    /// End the run after this step, for the reason given.
    Stop(String),
}

/// An evaluation as a callback sees it.
#[derive(Clone, Debug, PartialEq)]
pub struct EvaluationView<'a> {
    /// Env steps so far.
    pub step: u64,
    /// This evaluation.
    pub result: &'a EvalResult,
    /// The best evaluation mean before this one, if there was one.
    pub previous_best: Option<f64>,
}

/// Code the training loop calls; each method defaults to going on.
pub trait Callback {
    /// A training episode ended; `row` is its `metrics.csv` row.
    fn on_episode_end(&mut self, row: &MetricsRow) -> Control {
        let _ = row;
        Control::Continue
    }

    /// An evaluation ran (after `best.safetensors` was written if it is the best).
    fn on_evaluation(&mut self, evaluation: &EvaluationView<'_>) -> Control {
        let _ = evaluation;
        Control::Continue
    }

    /// A resumable checkpoint was written to `dir` at `step`.
    fn on_checkpoint(&mut self, step: u64, dir: &Path) -> Control {
        let _ = (step, dir);
        Control::Continue
    }
}

/// Stops once an evaluation's mean return reaches a threshold (`--stop-at-return R`; SB3's
/// `StopTrainingOnRewardThreshold`).
#[derive(Clone, Debug, PartialEq)]
pub struct StopAtReturn(pub f64);

impl Callback for StopAtReturn {
    fn on_evaluation(&mut self, evaluation: &EvaluationView<'_>) -> Control {
        let mean = evaluation.result.mean;
        if mean >= self.0 {
            Control::Stop(format!(
                "the evaluation at step {} reached {mean:.2} ≥ {} (stop_at_return)",
                evaluation.step, self.0
            ))
        } else {
            Control::Continue
        }
    }
}

/// Stops when this many evaluations in a row have not beaten the best before them
/// (`--stop-after-no-improvement N`; SB3's `StopTrainingOnNoModelImprovement` with
/// `min_evals = 0`).
#[derive(Clone, Debug, PartialEq)]
pub struct StopWithoutImprovement {
    /// Evaluations without a new best that end the run.
    pub patience: usize,
    /// Evaluations without a new best so far.
    pub since_best: usize,
}

impl StopWithoutImprovement {
    /// Stops after `patience` evaluations without a new best.
    pub fn new(patience: usize) -> Self {
        Self {
            patience,
            since_best: 0,
        }
    }
}

impl Callback for StopWithoutImprovement {
    fn on_evaluation(&mut self, evaluation: &EvaluationView<'_>) -> Control {
        // Strictly better, as SB3: a tie is no improvement.
        match evaluation.previous_best {
            Some(best) if evaluation.result.mean <= best => self.since_best += 1,
            _ => self.since_best = 0,
        }
        if self.since_best >= self.patience {
            Control::Stop(format!(
                "{} evaluations without a new best (stop_after_no_improvement)",
                self.since_best
            ))
        } else {
            Control::Continue
        }
    }
}

/// The built-in callbacks a [`TrainConfig`] asks for (`stop_at_return`,
/// `stop_after_no_improvement`).
pub fn built_in(config: &TrainConfig) -> Vec<Box<dyn Callback>> {
    let mut callbacks: Vec<Box<dyn Callback>> = Vec::new();
    if let Some(threshold) = config.stop_at_return {
        callbacks.push(Box::new(StopAtReturn(threshold)));
    }
    if let Some(patience) = config.stop_after_no_improvement {
        callbacks.push(Box::new(StopWithoutImprovement::new(patience)));
    }
    callbacks
}
