//! IMPALA's actor–learner split (Espeholt et al. 2018) for REINFORCE: actor threads, each with
//! its own env, roll out episodes with a copy of the policy that is `lag` updates old, while the
//! learner updates; the learner corrects for the stale data with V-trace or not at all, as the
//! agent's `off_policy_correction` says.
//!
//! Deterministic despite the threads: batch `u` (the agent's `episodes_per_update` episodes) is
//! always collected with the policy of update `max(0, u − lag)`, episode `i` of it from its own
//! env seed and random stream, and the learner consumes batches in order. The actors therefore
//! run up to `lag` batches ahead of the learner, which is where the parallelism comes from
//! (with `lag = 0` only the episodes of one batch run in parallel).

use std::collections::BTreeMap;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

use super::{EVAL_SEED_OFFSET, EvalResult, evaluate};
use crate::agent::reinforce::ActorPolicy;
use crate::agent::{Agent, Reinforce};
use crate::buffer::{Episode, EpisodeStep};
use crate::env::Env;
use crate::error::{Error, Result};

/// Settings of an actor–learner run.
#[derive(Clone, Debug, PartialEq)]
pub struct ActorLearnerConfig {
    /// Actor threads.
    pub actors: usize,
    /// How many updates the acting policy lags the learner's.
    pub lag: usize,
    /// Env steps to train for (the run stops at the first update past it).
    pub total_steps: u64,
    /// Evaluate (deterministically) whenever the env steps pass a multiple of this (0: only at
    /// the end).
    pub eval_freq: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
}

/// What an actor–learner run produced.
#[derive(Clone, Debug)]
pub struct ActorLearnerReport {
    /// Env steps the learner trained on.
    pub steps: u64,
    /// Updates made.
    pub updates: u64,
    /// `(env steps, evaluation)` at each evaluation.
    pub evaluations: Vec<(u64, EvalResult)>,
    /// Wall time.
    pub wall_time_s: f64,
}

/// One episode to collect: batch `batch`, episode `index` of it, with `policy`.
struct Job {
    batch: u64,
    index: usize,
    policy: Arc<ActorPolicy>,
}

/// Rolls out one episode with `policy` from the env seed and random stream of `(seed, batch,
/// index)`.
fn rollout(
    env: &mut dyn Env,
    policy: &ActorPolicy,
    seed: u64,
    batch: u64,
    index: usize,
    per_batch: usize,
) -> Result<Episode> {
    let episode_id = batch * per_batch as u64 + index as u64;
    let mut rng =
        Xoshiro256PlusPlus::seed_from_u64(seed ^ episode_id.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let mut obs = env.reset(Some(seed.wrapping_add(episode_id)));
    let mut steps = Vec::new();
    loop {
        let (sample, log_prob, action) = policy.sample(&obs, &mut rng)?;
        let outcome = env.step(&action)?;
        steps.push(EpisodeStep {
            observation: obs,
            action: sample,
            reward: outcome.reward,
            behaviour_log_prob: Some(log_prob),
        });
        if outcome.done() {
            return Ok(Episode {
                steps,
                terminated: outcome.terminated,
                final_observation: outcome.observation,
            });
        }
        obs = outcome.observation;
    }
}

/// Trains `agent` with `config.actors` actor threads, each with an env from `make_env`, and
/// evaluates on `eval_env`.
pub fn run(
    agent: &mut Reinforce,
    make_env: &(dyn Fn() -> Result<Box<dyn Env>> + Sync),
    eval_env: &mut dyn Env,
    config: &ActorLearnerConfig,
) -> Result<ActorLearnerReport> {
    if config.actors == 0 {
        return Err(crate::config::ConfigError::Invalid {
            field: "actors".into(),
            message: "an actor–learner run needs at least one actor".into(),
        }
        .into());
    }
    crate::config::repeats("actors", config.actors)?;
    crate::config::repeats("lag", config.lag)?;
    let start = Instant::now();
    let per_batch = agent.config().episodes_per_update;
    let seed = agent.seed();
    let (job_tx, job_rx) = mpsc::channel::<Job>();
    let job_rx = Arc::new(Mutex::new(job_rx));
    let (result_tx, result_rx) = mpsc::channel::<(u64, usize, Result<Episode>)>();
    std::thread::scope(|scope| {
        // Owned here, so that leaving the scope early (an error) closes the job queue and the
        // actors waiting on it end before the scope joins them.
        let job_tx = job_tx;
        for actor in 0..config.actors {
            let jobs = Arc::clone(&job_rx);
            let results = result_tx.clone();
            // The builder, not `scope.spawn`, so that a thread the OS refuses (too many actors)
            // is an error rather than a panic.
            let spawned = std::thread::Builder::new()
                .name(format!("actor-{actor}"))
                .spawn_scoped(scope, move || {
                    let mut env = match make_env() {
                        Ok(env) => env,
                        Err(e) => {
                            let _ = results.send((u64::MAX, 0, Err(e)));
                            return;
                        }
                    };
                    loop {
                        let job = match jobs.lock() {
                            Ok(queue) => queue.recv(),
                            Err(_) => return,
                        };
                        let Ok(job) = job else { return };
                        let episode = rollout(
                            env.as_mut(),
                            &job.policy,
                            seed,
                            job.batch,
                            job.index,
                            per_batch,
                        );
                        if results.send((job.batch, job.index, episode)).is_err() {
                            return;
                        }
                    }
                });
            spawned.map_err(Error::Spawn)?;
        }
        drop(result_tx);
        let dispatch = |batch: u64, policy: &Arc<ActorPolicy>| -> Result<()> {
            for index in 0..per_batch {
                job_tx
                    .send(Job {
                        batch,
                        index,
                        policy: Arc::clone(policy),
                    })
                    .map_err(|_| Error::Resume("the actor threads stopped".into()))?;
            }
            Ok(())
        };
        // Batches 0..=lag all use the initial policy; batch u + lag + 1 goes out after update u.
        let initial = Arc::new(agent.actor());
        for batch in 0..=config.lag as u64 {
            dispatch(batch, &initial)?;
        }
        let mut pending: BTreeMap<(u64, usize), Episode> = BTreeMap::new();
        let (mut steps, mut updates, mut evaluations) = (0u64, 0u64, Vec::new());
        let mut next_eval = config.eval_freq;
        while steps < config.total_steps {
            let batch = updates;
            while (0..per_batch).any(|i| !pending.contains_key(&(batch, i))) {
                let (b, i, episode) = result_rx
                    .recv()
                    .map_err(|_| Error::Resume("the actor threads stopped".into()))?;
                pending.insert((b, i), episode?);
            }
            let episodes: Vec<Episode> = (0..per_batch)
                .filter_map(|i| pending.remove(&(batch, i)))
                .collect();
            steps += episodes.iter().map(|e| e.steps.len() as u64).sum::<u64>();
            let losses = agent.learn_from(&episodes)?;
            if let Some((name, value)) = losses.iter().find(|(_, v)| !v.is_finite()) {
                return Err(Error::NonFiniteLoss {
                    name: name.to_string(),
                    value: *value,
                    step: steps,
                });
            }
            updates += 1;
            dispatch(updates + config.lag as u64, &Arc::new(agent.actor()))?;
            let last = steps >= config.total_steps;
            if (config.eval_freq > 0 && steps >= next_eval) || last {
                while config.eval_freq > 0 && next_eval <= steps {
                    next_eval += config.eval_freq;
                }
                let result = evaluate(
                    agent,
                    eval_env,
                    config.eval_episodes,
                    seed.wrapping_add(EVAL_SEED_OFFSET),
                    true,
                )?;
                evaluations.push((steps, result));
            }
        }
        // Closing the job queue ends the actors; the scope joins them.
        drop(job_tx);
        Ok(ActorLearnerReport {
            steps,
            updates,
            evaluations,
            wall_time_s: start.elapsed().as_secs_f64(),
        })
    })
}
