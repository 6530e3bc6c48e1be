//! The one training loop every agent uses, evaluation, schedules, exploration noise and
//! metrics.
//!
//! The loop: act (exploring) → step the env → hand the transition to the agent, which stores
//! it and updates when its schedule says so → on episode end log the return and reset → every
//! `eval_freq` steps run a deterministic evaluation on a separate env instance. Metrics go to
//! `metrics.csv` in the run directory, with the final checkpoint beside it. Offline learners
//! ([`Agent::learns_offline`]: behaviour cloning, LQR) run fit rounds instead of env steps, with
//! the same metrics, evaluations and checkpoints; [`actor_learner`] runs REINFORCE with actor
//! threads, IMPALA-style.

pub mod actor_learner;
pub mod callback;
mod metrics;
pub mod resume;
pub mod run;
pub mod tensorboard;

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

pub use crate::agent::noise;
pub use crate::agent::schedule::LinearSchedule;
use crate::agent::{Agent, Experience};
pub use crate::config::{OnNan, TrainConfig};
use crate::env::{Env, VecEnv, make_from_spec};
use crate::error::{Error, Result};
use callback::{Callback, Control, EvaluationView};
pub use metrics::{COLUMNS, MetricsRow, MetricsTable, MetricsWriter};
pub use resume::{LatestCheckpoint, TrainingState};

/// `agent.learn(&mut env, steps)` for every agent: the training loop with its default
/// settings (bring it into scope with `use cinder::train::Learn`, or `cinder::prelude::*`).
pub trait Learn {
    /// Trains for `steps` env steps with the default loop settings (no files written); use
    /// [`Trainer`] for evaluation, metrics and checkpoints.
    fn learn(&mut self, env: &mut dyn Env, steps: u64) -> Result<TrainReport>;
}

impl<A: Agent + ?Sized> Learn for A {
    fn learn(&mut self, env: &mut dyn Env, steps: u64) -> Result<TrainReport> {
        Trainer::new(TrainConfig::steps(steps)).run(self, env)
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
    // Grown as episodes end, not reserved up front: `episodes` is the caller's number.
    let (mut returns, mut lengths) = (Vec::new(), Vec::new());
    for i in 0..episodes {
        let mut obs = env.reset(Some(seed.wrapping_add(i as u64)));
        let (mut ret, mut len) = (0.0, 0);
        loop {
            agent.set_action_masks(env.action_mask().as_deref())?;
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
    /// Updates skipped because their loss was not finite (with [`OnNan::Continue`]).
    pub skipped_updates: u64,
    /// Why a callback ended the run before its budget, if one did.
    pub stopped_by: Option<String>,
}

/// File name of the final checkpoint in a run directory.
pub const FINAL_CHECKPOINT: &str = "model.safetensors";
/// File name of the best-evaluated checkpoint in a run directory.
pub const BEST_CHECKPOINT: &str = "best.safetensors";

/// File name of the agent written when a loss became non-finite, for inspection.
pub const DIVERGED_CHECKPOINT: &str = "diverged.safetensors";
/// File name of the metrics in a run directory.
pub const METRICS_FILE: &str = "metrics.csv";

/// The loop checks the agent's parameters for NaN and infinities at least this often (env
/// steps), besides before every checkpoint and evaluation and at the end.
pub const PARAMETER_CHECK_INTERVAL: u64 = 1_000;

/// Stops with [`Error::NonFiniteParameter`] (after writing `diverged.safetensors` into the run
/// directory) if one of the agent's parameters is not finite.
fn check_parameters<A: Agent + ?Sized>(agent: &A, step: u64, run_dir: Option<&Path>) -> Result<()> {
    match agent.non_finite_parameter() {
        None => Ok(()),
        Some(name) => {
            if let Some(dir) = run_dir {
                agent.save(&dir.join(DIVERGED_CHECKPOINT))?;
            }
            Err(Error::NonFiniteParameter { name, step })
        }
    }
}

/// Seed offset of the evaluation env, so evaluation starts never coincide with training ones.
pub const EVAL_SEED_OFFSET: u64 = 1_000_000;

/// The training loop, with its optional outputs.
pub struct Trainer<'a> {
    /// Loop settings.
    pub config: TrainConfig,
    /// Where to write `metrics.csv`, the final checkpoint `model.safetensors`, the
    /// best-evaluated one `best.safetensors` and resumable checkpoints (nothing is written if
    /// `None`).
    pub run_dir: Option<PathBuf>,
    /// The evaluation env; if `None`, a fresh instance of the training env's registered id is
    /// made (evaluation is skipped for unregistered envs).
    pub eval_env: Option<&'a mut dyn Env>,
    /// When set (by a signal handler, say), the loop finishes the current step, writes a
    /// checkpoint and returns [`Error::Interrupted`].
    pub stop: Option<Arc<AtomicBool>>,
    /// The run directory's lock, if the caller took it already ([`Trainer::run_lock`]);
    /// otherwise the loop takes it when it starts.
    pub lock: Option<resume::RunLock>,
    /// Called at each episode end, evaluation and checkpoint ([`Trainer::callback`]), after
    /// the built-in ones the config asks for (`stop_at_return`, `stop_after_no_improvement`).
    pub callbacks: Vec<Box<dyn Callback>>,
}

/// Everything the loop itself carries from step to step, saved in checkpoints.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct LoopState {
    step: u64,
    total_steps: u64,
    seed: u64,
    episodes: u64,
    /// Env copies stepped side by side (the agent's [`Agent::num_envs`]).
    num_envs: usize,
    /// The running return and length of each copy's episode.
    episode_returns: Vec<f64>,
    episode_lens: Vec<u64>,
    recent: VecDeque<f64>,
    loss_sums: Vec<f64>,
    loss_counts: Vec<u64>,
    last_eval: Option<EvalResult>,
    best_eval: Option<EvalResult>,
    eval_message: String,
    elapsed_s: f64,
    metrics_bytes: u64,
    /// Every copy's current observation, `num_envs × obs_dim`.
    observation: Vec<f32>,
    action_dim: usize,
    skipped_updates: u64,
}

const LOOP_KEY: &str = "loop";
const ALGORITHM_KEY: &str = "agent.algorithm";
const ACTIONS_KEY: &str = "loop.actions";

/// Restores the env copies to where the saved run left them by replaying its logged actions
/// from `reset(Some(seed))`; fails if the replay does not end at the saved observations.
fn replay_env(envs: &mut VecEnv<'_>, state: &LoopState, actions: &[f32]) -> Result<Vec<f32>> {
    let n = envs.len();
    if state.num_envs != n {
        return Err(Error::Resume(format!(
            "the run stepped {} env copies, this agent steps {n}",
            state.num_envs
        )));
    }
    let d = state.action_dim.max(1);
    if actions.len() as u64 != state.step * d as u64 || !state.step.is_multiple_of(n as u64) {
        return Err(Error::Resume(format!(
            "the action log holds {} values, {} steps of {d} over {n} copies were expected",
            actions.len(),
            state.step
        )));
    }
    let mut obs = envs.reset(Some(state.seed));
    for batch in actions.chunks_exact(n * d) {
        obs = envs.step_flat(batch)?.observations;
    }
    if !crate::buffer::bits_equal(&obs, &state.observation) {
        return Err(Error::Resume(format!(
            "replaying {} logged actions did not bring {} back to the saved observation: the \
             env is not deterministic given its seed and actions",
            state.step,
            envs.spec().id
        )));
    }
    Ok(obs)
}

/// Refuses a vector env whose number of copies is not the agent's.
fn check_copies<A: Agent + ?Sized>(agent: &A, envs: &VecEnv<'_>) -> Result<()> {
    if envs.len() != agent.num_envs() {
        return Err(Error::Env(crate::env::EnvError::InvalidArgument {
            env: envs.spec().id,
            message: format!(
                "the vector env has {} copies, `{}` collects from {}",
                envs.len(),
                agent.algorithm(),
                agent.num_envs()
            ),
        }));
    }
    Ok(())
}

/// Whether a multiple of `every` lies in `(before, now]`: a step count that moves by the
/// number of env copies at a time passes each multiple once (for one copy: `now` is one).
fn crossed(before: u64, now: u64, every: u64) -> bool {
    every > 0 && before / every != now / every
}

/// Writes a resumable checkpoint of `agent` and the loop into `run_dir`.
fn write_run_checkpoint<A: Agent + ?Sized>(
    run_dir: &Path,
    agent: &A,
    loop_state: &LoopState,
    actions: &[f32],
    save_replay: bool,
) -> Result<PathBuf> {
    let mut state = TrainingState::new(save_replay);
    agent.save_training_state(&mut state)?;
    state.put_value(ALGORITHM_KEY, agent.algorithm());
    state.put_value(LOOP_KEY, loop_state);
    let d = loop_state.action_dim.max(1);
    state.put_f32(ACTIONS_KEY, vec![actions.len() / d, d], actions.to_vec());
    resume::write_checkpoint(run_dir, loop_state.step, &state)
}

/// `writer`, also writing TensorBoard event files where the config asks for them.
fn tensorboard(
    writer: MetricsWriter,
    config: &TrainConfig,
    loss_names: &[&str],
) -> Result<MetricsWriter> {
    match &config.tensorboard {
        Some(dir) => writer.with_tensorboard(dir, loss_names),
        None => Ok(writer),
    }
}

/// The loop of an offline learner ([`Agent::learns_offline`]): fit rounds, each logged as a
/// `fit` row (`step` = round), with a deterministic evaluation every `eval_freq` rounds and at
/// the end; no env steps.
fn run_offline<A: Agent + ?Sized>(
    agent: &mut A,
    env: &mut dyn Env,
    mut eval_env: Option<&mut dyn Env>,
    config: &TrainConfig,
    run_dir: Option<&Path>,
    loss_names: &[&'static str],
) -> Result<TrainReport> {
    let start = Instant::now();
    let mut metrics = match run_dir {
        Some(dir) => Some(tensorboard(
            MetricsWriter::create(&dir.join(METRICS_FILE), loss_names)?,
            config,
            loss_names,
        )?),
        None => None,
    };
    let seed = agent.seed().wrapping_add(EVAL_SEED_OFFSET);
    let (mut last_eval, mut best_eval): (Option<EvalResult>, Option<EvalResult>) = (None, None);
    let mut round = 0;
    loop {
        let losses = agent.fit_offline(env, round + 1)?;
        let done = losses.is_none();
        if let Some(losses) = losses {
            round += 1;
            if let Some((name, value)) = losses.iter().find(|(_, v)| !v.is_finite()) {
                if let Some(dir) = run_dir {
                    agent.save(&dir.join(DIVERGED_CHECKPOINT))?;
                }
                return Err(Error::NonFiniteLoss {
                    name: name.to_string(),
                    value: *value,
                    step: round,
                });
            }
            check_parameters(agent, round, run_dir)?;
            if let Some(m) = metrics.as_mut() {
                let elapsed = start.elapsed().as_secs_f64();
                m.write(&MetricsRow {
                    kind: "fit",
                    step: round,
                    episode: 0,
                    episode_return: f64::NAN,
                    length: f64::NAN,
                    eval_std: None,
                    time_s: elapsed,
                    steps_per_s: 0.0,
                    losses: loss_names
                        .iter()
                        .map(|n| losses.iter().find(|(k, _)| k == n).map(|(_, v)| *v))
                        .collect(),
                })?;
            }
        }
        // The end evaluates once, unless the last round's periodic evaluation just ran.
        let periodic = config.eval_freq > 0 && round > 0 && round.is_multiple_of(config.eval_freq);
        let eval_due = if done {
            !periodic || round == 0
        } else {
            periodic
        };
        if eval_due
            && config.eval_episodes > 0
            && let Some(eval_env) = eval_env.as_deref_mut()
        {
            let result = evaluate(agent, eval_env, config.eval_episodes, seed, true)?;
            if let Some(m) = metrics.as_mut() {
                m.write(&MetricsRow {
                    kind: "eval",
                    step: round,
                    episode: 0,
                    episode_return: result.mean,
                    length: result.mean_length(),
                    eval_std: Some(result.std),
                    time_s: start.elapsed().as_secs_f64(),
                    steps_per_s: 0.0,
                    losses: vec![None; loss_names.len()],
                })?;
            }
            if best_eval.as_ref().is_none_or(|b| result.mean >= b.mean) {
                if let Some(dir) = run_dir {
                    agent.save(&dir.join(BEST_CHECKPOINT))?;
                }
                best_eval = Some(result.clone());
            }
            last_eval = Some(result);
        }
        if done {
            break;
        }
    }
    if let Some(dir) = run_dir {
        agent.save(&dir.join(FINAL_CHECKPOINT))?;
    }
    Ok(TrainReport {
        steps: 0,
        episodes: 0,
        wall_time_s: start.elapsed().as_secs_f64(),
        steps_per_s: 0.0,
        final_eval: last_eval,
        best_eval,
        last_returns_mean: None,
        skipped_updates: 0,
        // Offline fits run every round they are given; callbacks act on online runs.
        stopped_by: None,
    })
}

impl<'a> Trainer<'a> {
    /// A trainer with these settings and no outputs.
    pub fn new(config: TrainConfig) -> Self {
        Self {
            config,
            run_dir: None,
            eval_env: None,
            stop: None,
            lock: None,
            callbacks: Vec::new(),
        }
    }

    /// Evaluates on `env` (a user's env the registry cannot make again, say) instead of a
    /// fresh instance of the training env's id.
    pub fn eval_env(mut self, env: &'a mut dyn Env) -> Self {
        self.eval_env = Some(env);
        self
    }

    /// Adds a callback (see [`callback`]).
    pub fn callback(mut self, callback: impl Callback + 'static) -> Self {
        self.callbacks.push(Box::new(callback));
        self
    }

    /// The run directory's lock, taken by the caller before it prepared the directory (the
    /// CLI does, so that checking and replacing an earlier run cannot race another process).
    pub fn run_lock(mut self, lock: resume::RunLock) -> Self {
        self.lock = Some(lock);
        self
    }

    /// Writes metrics and the final checkpoint under `dir`.
    pub fn run_dir(mut self, dir: impl Into<PathBuf>) -> Self {
        self.run_dir = Some(dir.into());
        self
    }

    /// Shows a progress bar on stderr (or not).
    pub fn progress(mut self, show: bool) -> Self {
        self.config.progress = show;
        self
    }

    /// Stops cleanly (checkpoint, then [`Error::Interrupted`]) once `flag` is set.
    pub fn stop_flag(mut self, flag: Arc<AtomicBool>) -> Self {
        self.stop = Some(flag);
        self
    }

    /// Trains `agent` on `env` (and on `agent.num_envs() − 1` more copies made from its spec,
    /// for agents that collect from several).
    pub fn run<A: Agent + ?Sized>(self, agent: &mut A, env: &mut dyn Env) -> Result<TrainReport> {
        let mut envs = VecEnv::around(env, agent.num_envs())?;
        self.run_from(agent, &mut envs, None)
    }

    /// Trains `agent` on the copies of `envs` (as many as the agent's
    /// [`num_envs`](Agent::num_envs)): for a user's env the registry cannot make again, or to
    /// step the copies on threads ([`VecEnv::with_threads`]).
    pub fn run_vec<A: Agent + ?Sized>(
        self,
        agent: &mut A,
        envs: &mut VecEnv<'_>,
    ) -> Result<TrainReport> {
        check_copies(agent, envs)?;
        self.run_from(agent, envs, None)
    }

    /// Continues the run in the run directory from its latest checkpoint. `agent` and `env`
    /// must be built as the run's were (same algorithm, config, seed and env); their state is
    /// replaced by the checkpoint's, and the run goes on to `config.total_steps` with
    /// `metrics.csv` appended to. With the replay buffer saved, the result is bit-identical to
    /// a run that was never interrupted (wall-clock columns aside).
    pub fn resume<A: Agent + ?Sized>(
        self,
        agent: &mut A,
        env: &mut dyn Env,
    ) -> Result<TrainReport> {
        let mut envs = VecEnv::around(env, agent.num_envs())?;
        self.resume_vec(agent, &mut envs)
    }

    /// [`resume`](Trainer::resume) on the copies of `envs`.
    pub fn resume_vec<A: Agent + ?Sized>(
        self,
        agent: &mut A,
        envs: &mut VecEnv<'_>,
    ) -> Result<TrainReport> {
        check_copies(agent, envs)?;
        let run_dir = self.run_dir.clone().ok_or_else(|| {
            Error::Resume("resuming needs the run directory (Trainer::run_dir)".into())
        })?;
        let latest = resume::latest_checkpoint(&run_dir)?.ok_or_else(|| {
            Error::Resume(format!(
                "{} has no checkpoint ({} is missing): the run wrote none before it stopped",
                run_dir.display(),
                resume::LATEST_FILE
            ))
        })?;
        if latest.finished {
            return Err(Error::Resume(format!(
                "the run in {} finished; its final model is {}",
                run_dir.display(),
                run_dir.join(FINAL_CHECKPOINT).display()
            )));
        }
        let state = resume::read_checkpoint(&run_dir, &latest)?;
        let algorithm: String = state.value(ALGORITHM_KEY)?;
        if algorithm != agent.algorithm() {
            return Err(Error::Resume(format!(
                "the checkpoint holds a `{algorithm}` run, not `{}`",
                agent.algorithm()
            )));
        }
        let loop_state: LoopState = state.value(LOOP_KEY)?;
        if loop_state.total_steps != self.config.total_steps {
            return Err(Error::Resume(format!(
                "the run was for {} steps, the config asks for {}",
                loop_state.total_steps, self.config.total_steps
            )));
        }
        if loop_state.seed != agent.seed() {
            return Err(Error::Resume(format!(
                "the run's seed is {}, the agent's is {}",
                loop_state.seed,
                agent.seed()
            )));
        }
        let losses = agent.loss_names().len();
        if loop_state.loss_sums.len() != losses || loop_state.loss_counts.len() != losses {
            return Err(Error::Resume(format!(
                "the loop state holds {} loss sums and {} counts where `{}` needs {losses}",
                loop_state.loss_sums.len(),
                loop_state.loss_counts.len(),
                agent.algorithm()
            )));
        }
        agent.load_training_state(&state)?;
        let (_, actions) = state.f32(ACTIONS_KEY)?;
        replay_env(envs, &loop_state, actions)?;
        let actions = actions.to_vec();
        // The state holds a copy of the replay buffer (GBs for long windows): free it before
        // training on.
        drop(state);
        self.run_from(agent, envs, Some((loop_state, actions)))
    }

    fn run_from<A: Agent + ?Sized>(
        self,
        agent: &mut A,
        envs: &mut VecEnv<'_>,
        resumed: Option<(LoopState, Vec<f32>)>,
    ) -> Result<TrainReport> {
        let Trainer {
            config,
            run_dir,
            eval_env,
            stop,
            lock,
            callbacks,
        } = self;
        config.validate()?;
        // Held to the end of the run: a second process on this directory is refused.
        let _lock = match (lock, &run_dir) {
            (Some(lock), _) => Some(lock),
            (None, Some(dir)) => Some(resume::RunLock::acquire(dir)?),
            (None, None) => None,
        };
        if let Some(dir) = &run_dir {
            resume::remove_stale_temporaries(dir)?;
        }
        let mut own_eval_env = match eval_env {
            None => make_from_spec(&envs.spec()).ok(),
            Some(_) => None,
        };
        let mut eval_env: Option<&mut dyn Env> = match eval_env {
            Some(e) => Some(e),
            None => own_eval_env.as_deref_mut().map(|e| e as &mut dyn Env),
        };
        if eval_env.is_none() && config.eval_episodes > 0 {
            // A user's env that the registry cannot make again: say so now, not by a missing
            // evaluation at the end.
            eprintln!(
                "note: {} cannot be made again from its spec, so this run has no evaluations; \
                 give the trainer one with Trainer::eval_env",
                envs.spec().id
            );
        }
        if agent.learns_offline() {
            if resumed.is_some() {
                return Err(Error::Resume(format!(
                    "`{}` learns offline in one go; train it again instead of resuming",
                    agent.algorithm()
                )));
            }
            let loss_names = agent.loss_names();
            return run_offline(
                agent,
                envs.copy_mut(0),
                eval_env,
                &config,
                run_dir.as_deref(),
                &loss_names,
            );
        }
        let mut run = OnlineRun::start(agent, envs, &config, run_dir.as_deref(), resumed)?;
        run.callbacks = callback::built_in(&config);
        run.callbacks.extend(callbacks);
        let n = envs.len();
        let d = envs.observation_space().flat_dim();
        let mut obs = std::mem::take(&mut run.st.observation);
        let mut step = run.st.step;
        while step < config.total_steps {
            agent.set_action_masks(envs.action_masks()?.as_deref())?;
            let actions = agent.explore_batch(&obs)?;
            let outcome = envs.step(&actions)?;
            let before = step;
            step += n as u64;
            if let Some(i) = outcome.rewards.iter().position(|r| !r.is_finite()) {
                // A user's env can return one; stored, it would poison the replay and resumes.
                return Err(Error::NonFiniteReward {
                    value: outcome.rewards[i],
                    step: before + i as u64 + 1,
                });
            }
            for action in &actions {
                run.actions.extend(action.to_vec());
            }
            let experiences: Vec<Experience<'_>> = (0..n)
                .map(|i| Experience {
                    observation: &obs[i * d..(i + 1) * d],
                    action: &actions[i],
                    reward: outcome.rewards[i],
                    next_observation: outcome.next_observation(i),
                    terminated: outcome.terminated[i],
                    truncated: outcome.truncated[i],
                })
                .collect();
            let losses = agent.observe_batch(&experiences)?;
            run.absorb_losses(agent, losses, step)?;
            for i in 0..n {
                run.st.episode_returns[i] += outcome.rewards[i];
                run.st.episode_lens[i] += 1;
                if outcome.done(i) {
                    run.end_episode(i, step)?;
                }
            }
            obs = outcome.observations;
            let finished = step >= config.total_steps;
            let eval_due = crossed(before, step, config.eval_freq) || finished;
            let stop_now = stop
                .as_ref()
                .is_some_and(|flag| flag.load(Ordering::SeqCst));
            let checkpoint_due = crossed(before, step, config.checkpoint_freq) && !finished;
            // Never evaluate, checkpoint or finish with broken weights: the last good
            // checkpoint must stay the last one.
            if eval_due
                || checkpoint_due
                || stop_now
                || crossed(before, step, PARAMETER_CHECK_INTERVAL)
            {
                check_parameters(agent, step, run.run_dir)?;
            }
            if let Some(eval_env) = eval_env.as_deref_mut() {
                let film_due = crossed(before, step, config.video_every) || finished;
                run.watch(agent, eval_env, step, eval_due, film_due)?;
            }
            if let Some(bar) = &run.progress
                && (crossed(before, step, 256) || finished)
            {
                bar.set_position(step.min(config.total_steps));
            }
            if checkpoint_due || stop_now {
                run.checkpoint(agent, step, &obs)?;
            }
            if stop_now {
                if let Some(bar) = &run.progress {
                    bar.abandon();
                }
                return Err(Error::Interrupted {
                    step,
                    run_dir: run_dir.clone(),
                });
            }
            run.steps_done = step;
            if run.stopped_by.is_some() {
                break;
            }
        }
        run.finish(agent)
    }
}

/// An online run in progress: the loop's state and what it writes.
struct OnlineRun<'r> {
    config: &'r TrainConfig,
    run_dir: Option<&'r Path>,
    loss_names: Vec<&'static str>,
    st: LoopState,
    /// Every env action so far, flat (the resume replays them).
    actions: Vec<f32>,
    metrics: Option<MetricsWriter>,
    progress: Option<ProgressBar>,
    start: Instant,
    /// Whether the agent can write resumable checkpoints (cleared at the first that says no).
    resumable: bool,
    callbacks: Vec<Box<dyn Callback>>,
    /// Why a callback stopped the run.
    stopped_by: Option<String>,
    /// The last env step taken.
    steps_done: u64,
    /// The env turned out not to draw itself: no more videos (`video_every`).
    no_video: bool,
}

impl<'r> OnlineRun<'r> {
    /// A new run from `reset(Some(seed))`, or a resumed one from its saved state; the metrics
    /// file and the progress bar opened, the agent told the budget.
    fn start<A: Agent + ?Sized>(
        agent: &mut A,
        envs: &mut VecEnv<'_>,
        config: &'r TrainConfig,
        run_dir: Option<&'r Path>,
        resumed: Option<(LoopState, Vec<f32>)>,
    ) -> Result<Self> {
        let loss_names = agent.loss_names();
        let is_resumed = resumed.is_some();
        let (st, actions) = match resumed {
            Some(r) => r,
            None => {
                let seed = agent.seed();
                let observation = envs.reset(Some(seed));
                let n = envs.len();
                let state = LoopState {
                    total_steps: config.total_steps,
                    seed,
                    num_envs: n,
                    episode_returns: vec![0.0; n],
                    episode_lens: vec![0; n],
                    loss_sums: vec![0.0; loss_names.len()],
                    loss_counts: vec![0; loss_names.len()],
                    observation,
                    action_dim: envs.action_space().flat_dim(),
                    ..LoopState::default()
                };
                (state, Vec::new())
            }
        };
        let metrics = match run_dir {
            Some(dir) => {
                let path = dir.join(METRICS_FILE);
                let writer = match is_resumed {
                    true => MetricsWriter::append(&path, st.metrics_bytes)?,
                    false => MetricsWriter::create(&path, &loss_names)?,
                };
                Some(tensorboard(writer, config, &loss_names)?)
            }
            None => None,
        };
        let progress = config.progress.then(|| {
            let bar = ProgressBar::new(config.total_steps);
            bar.set_style(
                ProgressStyle::with_template(
                    "{spinner} [{elapsed_precise}] {wide_bar} {pos}/{len} ({per_sec}, eta {eta}) {msg}",
                )
                .expect("valid template"),
            );
            bar.set_position(st.step);
            bar
        });
        agent.begin_training(config.total_steps - st.step.min(config.total_steps));
        let st_step = st.step;
        if config.on_nan == OnNan::Continue {
            agent.skip_non_finite_updates()?;
        }
        Ok(Self {
            config,
            run_dir,
            loss_names,
            st,
            actions,
            metrics,
            progress,
            start: Instant::now(),
            resumable: true,
            callbacks: Vec::new(),
            stopped_by: None,
            steps_done: st_step,
            no_video: false,
        })
    }

    /// Shows an event to every callback; the first to ask for a stop gives the reason.
    fn notify(&mut self, mut event: impl FnMut(&mut dyn Callback) -> Control) {
        for callback in &mut self.callbacks {
            if let Control::Stop(why) = event(callback.as_mut()) {
                self.stopped_by.get_or_insert(why);
            }
        }
    }

    /// Seconds of the whole run, earlier sessions of a resumed one included.
    fn elapsed(&self) -> f64 {
        self.st.elapsed_s + self.start.elapsed().as_secs_f64()
    }

    /// Adds an update's losses to the episode's sums; a non-finite one is counted and skipped
    /// (`on_nan = continue`) or stops the run after writing the diverged agent.
    fn absorb_losses<A: Agent + ?Sized>(
        &mut self,
        agent: &A,
        losses: Vec<crate::agent::Loss>,
        step: u64,
    ) -> Result<()> {
        for (name, value) in losses {
            if !value.is_finite() && self.config.on_nan == OnNan::Continue {
                self.st.skipped_updates += 1;
                continue;
            }
            if !value.is_finite() {
                if let Some(dir) = self.run_dir {
                    agent.save(&dir.join(DIVERGED_CHECKPOINT))?;
                }
                return Err(Error::NonFiniteLoss {
                    name: name.to_string(),
                    value,
                    step,
                });
            }
            if let Some(i) = self.loss_names.iter().position(|n| *n == name) {
                self.st.loss_sums[i] += value;
                self.st.loss_counts[i] += 1;
            }
        }
        Ok(())
    }

    /// Logs the episode env copy `copy` finished (return, length, the mean of each loss since
    /// the last episode end of any copy) and starts its next.
    fn end_episode(&mut self, copy: usize, step: u64) -> Result<()> {
        let st = &mut self.st;
        st.episodes += 1;
        let (episode_return, episode_len) = (st.episode_returns[copy], st.episode_lens[copy]);
        st.recent.push_back(episode_return);
        if st.recent.len() > 100 {
            st.recent.pop_front();
        }
        let elapsed = st.elapsed_s + self.start.elapsed().as_secs_f64();
        let row = MetricsRow {
            kind: "train",
            step,
            episode: st.episodes,
            episode_return,
            length: episode_len as f64,
            eval_std: None,
            time_s: elapsed,
            steps_per_s: step as f64 / elapsed.max(1e-9),
            losses: st
                .loss_sums
                .iter()
                .zip(&st.loss_counts)
                .map(|(s, &c)| (c > 0).then(|| s / c as f64))
                .collect(),
        };
        if let Some(m) = self.metrics.as_mut() {
            m.write(&row)?;
        }
        self.notify(|c| c.on_episode_end(&row));
        let st = &mut self.st;
        st.loss_sums.iter_mut().for_each(|s| *s = 0.0);
        st.loss_counts.iter_mut().for_each(|c| *c = 0);
        if let Some(bar) = &self.progress {
            let mean = st.recent.iter().sum::<f64>() / st.recent.len() as f64;
            bar.set_message(format!("ep_ret_mean {mean:.1}{}", st.eval_message));
        }
        st.episode_returns[copy] = 0.0;
        st.episode_lens[copy] = 0;
        Ok(())
    }

    /// A deterministic evaluation: its metrics row, and `best.safetensors` when it is the best
    /// so far (ties go to the later, more trained policy, as SB3's `EvalCallback`).
    fn evaluate<A: Agent + ?Sized>(
        &mut self,
        agent: &mut A,
        eval_env: &mut dyn Env,
        step: u64,
    ) -> Result<()> {
        let result = evaluate(
            agent,
            eval_env,
            self.config.eval_episodes,
            self.st.seed.wrapping_add(EVAL_SEED_OFFSET),
            true,
        )?;
        let elapsed = self.elapsed();
        if let Some(m) = self.metrics.as_mut() {
            m.write(&MetricsRow {
                kind: "eval",
                step,
                episode: self.st.episodes,
                episode_return: result.mean,
                length: result.mean_length(),
                eval_std: Some(result.std),
                time_s: elapsed,
                steps_per_s: step as f64 / elapsed.max(1e-9),
                losses: vec![None; self.loss_names.len()],
            })?;
        }
        self.st.eval_message = format!(", eval {:.1} ± {:.1}", result.mean, result.std);
        let previous_best = self.st.best_eval.as_ref().map(|b| b.mean);
        if previous_best.is_none_or(|best| result.mean >= best) {
            if let Some(dir) = self.run_dir {
                agent.save(&dir.join(BEST_CHECKPOINT))?;
            }
            self.st.best_eval = Some(result.clone());
        }
        let view = EvaluationView {
            step,
            result: &result,
            previous_best,
        };
        self.notify(|c| c.on_evaluation(&view));
        self.st.last_eval = Some(result);
        Ok(())
    }

    /// The evaluation (when due and evaluations are on) and the video (when due and
    /// `video_every` is set) of this step, both on the evaluation env.
    fn watch<A: Agent + ?Sized>(
        &mut self,
        agent: &mut A,
        eval_env: &mut dyn Env,
        step: u64,
        eval_due: bool,
        film_due: bool,
    ) -> Result<()> {
        if eval_due && self.config.eval_episodes > 0 {
            self.evaluate(agent, eval_env, step)?;
        }
        if film_due && self.config.video_every > 0 {
            self.film(agent, eval_env, step)?;
        }
        Ok(())
    }

    /// One deterministic evaluation episode filmed as `RUN_DIR/videos/step-<step>.gif`
    /// (`video_every`); an env that does not draw is said once and not filmed again. Like an
    /// evaluation, it leaves the training numbers as they are.
    fn film<A: Agent + ?Sized>(
        &mut self,
        agent: &mut A,
        eval_env: &mut dyn Env,
        step: u64,
    ) -> Result<()> {
        let Some(dir) = self.run_dir.filter(|_| !self.no_video) else {
            return Ok(());
        };
        let seed = self.st.seed.wrapping_add(EVAL_SEED_OFFSET);
        match crate::video::record_episodes(agent, eval_env, 1, seed) {
            Ok(frames) => {
                let videos = dir.join("videos");
                std::fs::create_dir_all(&videos).map_err(resume::io_error(&videos))?;
                let fps = crate::video::frames_per_second(&eval_env.spec().id);
                crate::video::write(&videos.join(format!("step-{step}.gif")), &frames, fps)
            }
            Err(Error::Video(message)) => {
                eprintln!("warning: no videos of this run: {message}");
                self.no_video = true;
                Ok(())
            }
            Err(e) => Err(e),
        }
    }

    /// A resumable checkpoint at `step` with `obs` the current observation (nothing without a
    /// run directory; a warning and no more checkpoints for an agent that cannot resume).
    fn checkpoint<A: Agent + ?Sized>(&mut self, agent: &A, step: u64, obs: &[f32]) -> Result<()> {
        let Some(dir) = self.run_dir.filter(|_| self.resumable) else {
            return Ok(());
        };
        let elapsed = self.elapsed();
        let before = self.st.elapsed_s;
        self.st.step = step;
        self.st.elapsed_s = elapsed;
        self.st.metrics_bytes = self
            .metrics
            .as_ref()
            .map_or(0, MetricsWriter::bytes_written);
        self.st.observation = obs.to_vec();
        let written =
            write_run_checkpoint(dir, agent, &self.st, &self.actions, self.config.save_replay);
        // The saved state holds the whole elapsed time; the running one keeps counting from
        // its own start.
        self.st.elapsed_s = before;
        self.st.observation = Vec::new();
        match written {
            Ok(_) => {
                self.notify(|c| c.on_checkpoint(step, dir));
                Ok(())
            }
            Err(e @ Error::ResumeUnsupported { .. }) => {
                // Train on without checkpoints rather than lose the run.
                eprintln!("warning: {e}; the run goes on without them");
                self.resumable = false;
                Ok(())
            }
            Err(e) => Err(e),
        }
    }

    /// Ends the run: the final checkpoint, `resume.json` marked finished, the report.
    fn finish<A: Agent + ?Sized>(self, agent: &A) -> Result<TrainReport> {
        if let Some(bar) = &self.progress {
            bar.finish();
        }
        let wall = self.elapsed();
        if let Some(dir) = self.run_dir {
            agent.save(&dir.join(FINAL_CHECKPOINT))?;
            resume::mark_finished(dir)?;
        }
        let st = self.st;
        Ok(TrainReport {
            steps: self.steps_done,
            episodes: st.episodes,
            wall_time_s: wall,
            steps_per_s: self.steps_done as f64 / wall.max(1e-9),
            final_eval: st.last_eval,
            best_eval: st.best_eval,
            last_returns_mean: (!st.recent.is_empty())
                .then(|| st.recent.iter().sum::<f64>() / st.recent.len() as f64),
            skipped_updates: st.skipped_updates,
            stopped_by: self.stopped_by,
        })
    }
}
