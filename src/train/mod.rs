//! The one training loop every agent uses, evaluation, schedules, exploration noise and
//! metrics.
//!
//! The loop: act (exploring) → step the env → hand the transition to the agent, which stores
//! it and updates when its schedule says so → on episode end log the return and reset → every
//! `eval_freq` steps run a deterministic evaluation on a separate env instance. Metrics go to
//! `metrics.csv` in the run directory, with the final checkpoint beside it.

mod metrics;
pub mod noise;
mod schedule;

use std::path::PathBuf;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use crate::agent::{Agent, Experience};
use crate::env::{Env, make_from_spec};
use crate::error::{Error, Result};
pub use metrics::{COLUMNS, MetricsRow, MetricsTable, MetricsWriter};
pub use schedule::LinearSchedule;

/// Training-loop settings (the `[train]` table of a preset).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Env steps to train for.
    pub total_steps: u64,
    /// Run a deterministic evaluation every this many steps (0: only at the end).
    pub eval_freq: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Draw a progress bar on stderr (hidden when stderr is not a terminal).
    pub progress: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            total_steps: 10_000,
            eval_freq: 0,
            eval_episodes: 10,
            progress: false,
        }
    }
}

impl TrainConfig {
    /// Defaults with the given budget.
    pub fn steps(total_steps: u64) -> Self {
        Self {
            total_steps,
            ..Self::default()
        }
    }
}

/// Mean and spread of evaluation returns.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    /// Mean return.
    pub mean: f64,
    /// Population standard deviation of the returns (as SB3's `evaluate_policy`).
    pub std: f64,
    /// Each episode's return.
    pub returns: Vec<f64>,
    /// Each episode's length.
    pub lengths: Vec<usize>,
}

impl EvalResult {
    /// Summarises returns and lengths.
    pub fn from_episodes(returns: Vec<f64>, lengths: Vec<usize>) -> Self {
        let n = returns.len().max(1) as f64;
        let mean = returns.iter().sum::<f64>() / n;
        let var = returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n;
        Self {
            mean,
            std: var.sqrt(),
            returns,
            lengths,
        }
    }

    /// Mean episode length.
    pub fn mean_length(&self) -> f64 {
        self.lengths.iter().sum::<usize>() as f64 / self.lengths.len().max(1) as f64
    }
}

/// Runs `episodes` episodes with the agent's deterministic (or stochastic) actions; episode
/// `i` starts from `reset(Some(seed + i))`, so every evaluation sees the same start states.
pub fn evaluate<A: Agent + ?Sized>(
    agent: &mut A,
    env: &mut dyn Env,
    episodes: usize,
    seed: u64,
    deterministic: bool,
) -> Result<EvalResult> {
    let mut returns = Vec::with_capacity(episodes);
    let mut lengths = Vec::with_capacity(episodes);
    for i in 0..episodes {
        let mut obs = env.reset(Some(seed.wrapping_add(i as u64)));
        let (mut ret, mut len) = (0.0, 0);
        loop {
            let action = agent.act(&obs, deterministic)?;
            let step = env.step(&action)?;
            ret += step.reward;
            len += 1;
            if step.done() {
                break;
            }
            obs = step.observation;
        }
        returns.push(ret);
        lengths.push(len);
    }
    Ok(EvalResult::from_episodes(returns, lengths))
}

/// What a training run produced.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainReport {
    /// Env steps taken.
    pub steps: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Wall time of the whole run, evaluations included.
    pub wall_time_s: f64,
    /// Env steps per second.
    pub steps_per_s: f64,
    /// The last evaluation.
    pub final_eval: Option<EvalResult>,
    /// The best evaluation (its policy is saved as [`BEST_CHECKPOINT`] in the run directory).
    pub best_eval: Option<EvalResult>,
    /// Mean return of the last 100 training episodes.
    pub last_returns_mean: Option<f64>,
}

/// File name of the final checkpoint in a run directory.
pub const FINAL_CHECKPOINT: &str = "model.safetensors";
/// File name of the best-evaluated checkpoint in a run directory.
pub const BEST_CHECKPOINT: &str = "best.safetensors";

/// Seed offset of the evaluation env, so evaluation starts never coincide with training ones.
pub const EVAL_SEED_OFFSET: u64 = 1_000_000;

/// The training loop, with its optional outputs.
pub struct Trainer<'a> {
    /// Loop settings.
    pub config: TrainConfig,
    /// Where to write `metrics.csv`, the final checkpoint `model.safetensors` and the
    /// best-evaluated one `best.safetensors` (nothing is written if `None`).
    pub run_dir: Option<PathBuf>,
    /// The evaluation env; if `None`, a fresh instance of the training env's registered id is
    /// made (evaluation is skipped for unregistered envs).
    pub eval_env: Option<&'a mut dyn Env>,
}

impl<'a> Trainer<'a> {
    /// A trainer with these settings and no outputs.
    pub fn new(config: TrainConfig) -> Self {
        Self {
            config,
            run_dir: None,
            eval_env: None,
        }
    }

    /// Writes metrics and the final checkpoint under `dir`.
    pub fn run_dir(mut self, dir: impl Into<PathBuf>) -> Self {
        self.run_dir = Some(dir.into());
        self
    }

    /// Trains `agent` on `env`.
    pub fn run<A: Agent + ?Sized>(self, agent: &mut A, env: &mut dyn Env) -> Result<TrainReport> {
        let Trainer {
            config,
            run_dir,
            eval_env,
        } = self;
        let mut own_eval_env = match eval_env {
            None => make_from_spec(&env.spec()).ok(),
            Some(_) => None,
        };
        let mut eval_env: Option<&mut dyn Env> = match eval_env {
            Some(e) => Some(e),
            None => own_eval_env.as_deref_mut().map(|e| e as &mut dyn Env),
        };
        let loss_names = agent.loss_names();
        let mut metrics = match &run_dir {
            Some(dir) => Some(MetricsWriter::create(
                &dir.join("metrics.csv"),
                &loss_names,
            )?),
            None => None,
        };
        let progress = if config.progress {
            let bar = ProgressBar::new(config.total_steps);
            bar.set_style(
                ProgressStyle::with_template(
                    "{spinner} [{elapsed_precise}] {wide_bar} {pos}/{len} ({per_sec}, eta {eta}) {msg}",
                )
                .expect("valid template"),
            );
            Some(bar)
        } else {
            None
        };

        let seed = agent.seed();
        agent.begin_training(config.total_steps);
        let start = Instant::now();
        let mut obs = env.reset(Some(seed));
        let (mut episode_return, mut episode_len) = (0.0f64, 0u64);
        let mut episodes = 0u64;
        let mut recent: std::collections::VecDeque<f64> = std::collections::VecDeque::new();
        let mut loss_sums = vec![0.0f64; loss_names.len()];
        let mut loss_counts = vec![0u64; loss_names.len()];
        let mut last_eval: Option<EvalResult> = None;
        let mut best_eval: Option<EvalResult> = None;
        let mut eval_message = String::new();

        for step in 1..=config.total_steps {
            let action = agent.explore(&obs)?;
            let outcome = env.step(&action)?;
            let losses = agent.observe(&Experience {
                observation: &obs,
                action: &action,
                reward: outcome.reward,
                next_observation: &outcome.observation,
                terminated: outcome.terminated,
                truncated: outcome.truncated,
            })?;
            for (name, value) in losses {
                if !value.is_finite() {
                    return Err(Error::NonFiniteLoss {
                        name: name.to_string(),
                        value,
                        step,
                    });
                }
                if let Some(i) = loss_names.iter().position(|n| *n == name) {
                    loss_sums[i] += value;
                    loss_counts[i] += 1;
                }
            }
            episode_return += outcome.reward;
            episode_len += 1;
            if outcome.done() {
                episodes += 1;
                recent.push_back(episode_return);
                if recent.len() > 100 {
                    recent.pop_front();
                }
                let elapsed = start.elapsed().as_secs_f64();
                if let Some(m) = metrics.as_mut() {
                    m.write(&MetricsRow {
                        kind: "train",
                        step,
                        episode: episodes,
                        episode_return,
                        length: episode_len as f64,
                        eval_std: None,
                        time_s: elapsed,
                        steps_per_s: step as f64 / elapsed.max(1e-9),
                        losses: loss_sums
                            .iter()
                            .zip(&loss_counts)
                            .map(|(s, &c)| (c > 0).then(|| s / c as f64))
                            .collect(),
                    })?;
                }
                loss_sums.iter_mut().for_each(|s| *s = 0.0);
                loss_counts.iter_mut().for_each(|c| *c = 0);
                if let Some(bar) = &progress {
                    let mean = recent.iter().sum::<f64>() / recent.len() as f64;
                    bar.set_message(format!("ep_ret_mean {mean:.1}{eval_message}"));
                }
                obs = env.reset(None);
                episode_return = 0.0;
                episode_len = 0;
            } else {
                obs = outcome.observation;
            }

            let eval_due = (config.eval_freq > 0 && step.is_multiple_of(config.eval_freq))
                || step == config.total_steps;
            if eval_due
                && config.eval_episodes > 0
                && let Some(eval_env) = eval_env.as_deref_mut()
            {
                let result = evaluate(
                    agent,
                    eval_env,
                    config.eval_episodes,
                    seed.wrapping_add(EVAL_SEED_OFFSET),
                    true,
                )?;
                let elapsed = start.elapsed().as_secs_f64();
                if let Some(m) = metrics.as_mut() {
                    m.write(&MetricsRow {
                        kind: "eval",
                        step,
                        episode: episodes,
                        episode_return: result.mean,
                        length: result.mean_length(),
                        eval_std: Some(result.std),
                        time_s: elapsed,
                        steps_per_s: step as f64 / elapsed.max(1e-9),
                        losses: vec![None; loss_names.len()],
                    })?;
                }
                eval_message = format!(", eval {:.1} ± {:.1}", result.mean, result.std);
                // Keep the best evaluated policy, as SB3's EvalCallback does (ties go to the
                // later, more trained one).
                if best_eval
                    .as_ref()
                    .is_none_or(|b: &EvalResult| result.mean >= b.mean)
                {
                    if let Some(dir) = &run_dir {
                        agent.save(&dir.join(BEST_CHECKPOINT))?;
                    }
                    best_eval = Some(result.clone());
                }
                last_eval = Some(result);
            }
            if let Some(bar) = &progress
                && (step.is_multiple_of(256) || step == config.total_steps)
            {
                bar.set_position(step);
            }
        }
        if let Some(bar) = &progress {
            bar.finish();
        }
        let wall = start.elapsed().as_secs_f64();
        if let Some(dir) = &run_dir {
            agent.save(&dir.join(FINAL_CHECKPOINT))?;
        }
        Ok(TrainReport {
            steps: config.total_steps,
            episodes,
            wall_time_s: wall,
            steps_per_s: config.total_steps as f64 / wall.max(1e-9),
            final_eval: last_eval,
            best_eval,
            last_returns_mean: (!recent.is_empty())
                .then(|| recent.iter().sum::<f64>() / recent.len() as f64),
        })
    }
}
