//! IMPALA's actors and learner as Python objects, for rollout workers that live in other
//! processes or on other machines (`cinder.ray` puts each [`PyRolloutWorker`] in a Ray actor).
//! Weights travel as checkpoint bytes (safetensors with cinder's header), rollouts as flat
//! little-endian arrays that the package turns into NumPy arrays.
//!
//! A rollout is `steps` env steps of each of a worker's `N` copies with the behaviour policy,
//! recorded with its log-probabilities and the version of the weights that acted. The learner
//! cuts it into segments (one per copy and episode; a segment the rollout's end cuts off
//! bootstraps from the copy's next observation, a truncated episode from its final one) and
//! makes one REINFORCE update with V-trace over them ([`Reinforce::learn_from`]).

use pyo3::prelude::*;
use pyo3::types::PyBytes;
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

use super::{apply_overrides, f32_bytes, f32_values, f64_values, json, kwargs, value_error};
use crate::agent::reinforce::{ActorPolicy, OffPolicyCorrection, ReinforceConfig};
use crate::agent::{Agent, Reinforce};
use crate::buffer::{Episode, EpisodeStep};
use crate::config::{Backend, ConfigError, Preset, parse_table};
use crate::env::{self, Env, VecEnv};
use crate::train::{EVAL_SEED_OFFSET, evaluate};

/// A private temporary path for a checkpoint on its way to or from bytes (checkpoints are
/// read and written as files: one code path for both), removed when dropped.
struct ScratchFile(std::path::PathBuf);

impl ScratchFile {
    fn new() -> Self {
        static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        Self(std::env::temp_dir().join(format!(
            "cinder-weights-{}-{n}.safetensors",
            std::process::id()
        )))
    }
}

impl Drop for ScratchFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// A checkpoint's bytes as an agent.
fn reinforce_from_bytes(bytes: &[u8]) -> PyResult<Reinforce> {
    let file = ScratchFile::new();
    std::fs::write(&file.0, bytes).map_err(value_error)?;
    Reinforce::load(&file.0, &Backend::Flex.device()).map_err(value_error)
}

/// The bytes of `agent`'s checkpoint.
fn checkpoint_bytes(agent: &Reinforce) -> PyResult<Vec<u8>> {
    let file = ScratchFile::new();
    agent.save(&file.0).map_err(value_error)?;
    std::fs::read(&file.0).map_err(value_error)
}

/// A rollout as flat arrays: `steps × N` rows, time-major.
type Rollout<'py> = (
    Bound<'py, PyBytes>, // observations, float32, steps × N × obs_dim
    Bound<'py, PyBytes>, // actions as sampled (unclipped), float32, steps × N × action_dim
    Bound<'py, PyBytes>, // rewards, float64, steps × N
    Vec<bool>,           // terminated, steps × N
    Vec<bool>,           // truncated, steps × N
    Bound<'py, PyBytes>, // behaviour log-probabilities, float64, steps × N
    Bound<'py, PyBytes>, // final observations (zeros where the episode went on), float32
    Bound<'py, PyBytes>, // each copy's observation after the last step, float32, N × obs_dim
);

/// One actor: `N` copies of an env and the policy of the latest weights it was sent.
#[pyclass(name = "RolloutWorker", module = "cinder._cinder", unsendable)]
pub struct PyRolloutWorker {
    envs: VecEnv<'static>,
    policy: Option<ActorPolicy>,
    version: Option<u64>,
    observations: Vec<f32>,
    rng: Xoshiro256PlusPlus,
}

#[pymethods]
impl PyRolloutWorker {
    /// `num_envs` copies of `id`; copy i starts from seed `seed + i`, and the actions are
    /// sampled from a stream of `seed`.
    #[new]
    #[pyo3(signature = (id, num_envs, seed, kwargs_json = "{}"))]
    fn new(id: &str, num_envs: usize, seed: u64, kwargs_json: &str) -> PyResult<Self> {
        if num_envs == 0 || num_envs > env::vector::MAX_COPIES {
            return Err(value_error(format!(
                "a rollout worker needs 1 to {} env copies, not {num_envs}",
                env::vector::MAX_COPIES
            )));
        }
        let kwargs = kwargs(kwargs_json)?;
        let envs = (0..num_envs)
            .map(|_| env::make_with(id, &kwargs))
            .collect::<Result<Vec<_>, _>>()
            .map_err(value_error)?;
        let mut envs = VecEnv::new(envs).map_err(value_error)?;
        let observations = envs.reset(Some(seed));
        Ok(Self {
            envs,
            policy: None,
            version: None,
            observations,
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
        })
    }

    /// Acts from now on with the weights of a learner's checkpoint bytes, labelled `version`.
    fn set_weights(&mut self, weights: &[u8], version: u64) -> PyResult<()> {
        let agent = reinforce_from_bytes(weights)?;
        if agent.observation_space() != self.envs.observation_space()
            || agent.action_space() != self.envs.action_space()
        {
            return Err(value_error(format!(
                "the weights are for observations {} and actions {}, this worker's env has {} \
                 and {}",
                json(agent.observation_space()),
                json(agent.action_space()),
                json(self.envs.observation_space()),
                json(self.envs.action_space())
            )));
        }
        self.policy = Some(agent.actor());
        self.version = Some(version);
        Ok(())
    }

    /// The version of the weights that acts (None before the first `set_weights`).
    fn version(&self) -> Option<u64> {
        self.version
    }

    /// Number of env copies.
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    /// `steps` steps of every copy with the current weights (copies whose episode ends reset
    /// in the same step and go on).
    fn rollout<'py>(&mut self, py: Python<'py>, steps: usize) -> PyResult<Rollout<'py>> {
        let policy = self
            .policy
            .as_ref()
            .ok_or_else(|| value_error("a rollout needs weights: call set_weights first"))?;
        if steps == 0 || steps > 1 << 20 {
            return Err(value_error(format!(
                "a rollout is 1 to {} steps, not {steps}",
                1 << 20
            )));
        }
        let (n, d) = (self.envs.len(), self.envs.observation_space().flat_dim());
        let rows = steps * n;
        let mut observations = Vec::with_capacity(rows * d);
        let mut samples = Vec::new();
        let mut rewards = Vec::with_capacity(rows);
        let (mut terminated, mut truncated) = (Vec::with_capacity(rows), Vec::with_capacity(rows));
        let mut log_probs = Vec::with_capacity(rows);
        let mut finals = vec![0.0f32; rows * d];
        for t in 0..steps {
            let mut actions = Vec::with_capacity(n);
            for o in self.observations.chunks_exact(d) {
                let (sample, log_prob, action) =
                    policy.sample(o, &mut self.rng).map_err(value_error)?;
                samples.extend_from_slice(&sample);
                log_probs.push(log_prob);
                actions.push(action);
            }
            observations.extend_from_slice(&self.observations);
            let out = self.envs.step(&actions).map_err(value_error)?;
            for (i, last) in out.final_observations.iter().enumerate() {
                if let Some(last) = last {
                    finals[(t * n + i) * d..(t * n + i + 1) * d].copy_from_slice(last);
                }
            }
            rewards.extend_from_slice(&out.rewards);
            terminated.extend_from_slice(&out.terminated);
            truncated.extend_from_slice(&out.truncated);
            self.observations = out.observations;
        }
        Ok((
            f32_bytes(py, &observations),
            f32_bytes(py, &samples),
            PyBytes::new(py, bytemuck::cast_slice(&rewards)),
            terminated,
            truncated,
            PyBytes::new(py, bytemuck::cast_slice(&log_probs)),
            f32_bytes(py, &finals),
            f32_bytes(py, &self.observations),
        ))
    }
}

/// The learner: a REINFORCE agent with a value baseline and V-trace, updated from rollouts
/// that may come from older weights.
#[pyclass(name = "ImpalaLearner", module = "cinder._cinder", unsendable)]
pub struct PyImpalaLearner {
    agent: Reinforce,
    eval_env: Box<dyn Env>,
    version: u64,
}

/// Splits a rollout (time-major, `steps × n` rows) into one segment per copy and episode.
#[allow(clippy::too_many_arguments)]
fn segments(
    n: usize,
    d: usize,
    a: usize,
    observations: &[f32],
    actions: &[f32],
    rewards: &[f64],
    terminated: &[bool],
    truncated: &[bool],
    log_probs: &[f64],
    finals: &[f32],
    next: &[f32],
) -> Vec<Episode> {
    let steps = rewards.len() / n;
    let mut out = Vec::new();
    for i in 0..n {
        let mut current = Vec::new();
        for t in 0..steps {
            let r = t * n + i;
            current.push(EpisodeStep {
                observation: observations[r * d..(r + 1) * d].to_vec(),
                action: actions[r * a..(r + 1) * a].to_vec(),
                reward: rewards[r],
                behaviour_log_prob: Some(log_probs[r]),
            });
            if terminated[r] || truncated[r] {
                out.push(Episode {
                    steps: std::mem::take(&mut current),
                    terminated: terminated[r],
                    final_observation: finals[r * d..(r + 1) * d].to_vec(),
                });
            }
        }
        if !current.is_empty() {
            out.push(Episode {
                steps: current,
                terminated: false,
                final_observation: next[i * d..(i + 1) * d].to_vec(),
            });
        }
    }
    out
}

#[pymethods]
impl PyImpalaLearner {
    /// A learner for `id`: the `reinforce-<id>` preset's agent settings where there is one
    /// (else the defaults), then `agent_json`'s overrides, with V-trace on.
    #[new]
    #[pyo3(signature = (id, seed, agent_json = "{}", kwargs_json = "{}"))]
    fn new(id: &str, seed: u64, agent_json: &str, kwargs_json: &str) -> PyResult<Self> {
        let kwargs = kwargs(kwargs_json)?;
        let env = env::make_with(id, &kwargs).map_err(value_error)?;
        let mut table = match Preset::embedded(Reinforce::ID, id) {
            Ok(p) => p.agent,
            Err(ConfigError::NoPreset { .. }) => toml::Table::new(),
            Err(e) => return Err(value_error(e)),
        };
        apply_overrides(&mut table, agent_json)?;
        let mut config: ReinforceConfig =
            parse_table(&table, "the learner's agent settings").map_err(value_error)?;
        config.seed = seed;
        config.baseline = true;
        config.gae_lambda = None;
        config.policy_lag = 0;
        config.off_policy_correction = OffPolicyCorrection::Vtrace;
        config.validate().map_err(value_error)?;
        let agent =
            Reinforce::new(config, env.as_ref(), &Backend::Flex.device()).map_err(value_error)?;
        Ok(Self {
            agent,
            eval_env: env,
            version: 0,
        })
    }

    /// The current weights as checkpoint bytes (what a worker's `set_weights` takes).
    fn weights<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        Ok(PyBytes::new(py, &checkpoint_bytes(&self.agent)?))
    }

    /// Updates made so far: the version of `weights()`.
    fn version(&self) -> u64 {
        self.version
    }

    /// Env steps learned from so far.
    fn steps(&self) -> u64 {
        self.agent.steps_trained()
    }

    /// One update from a rollout of `num_envs` copies (the arrays of a worker's `rollout`),
    /// the rollout's weights `version` for the record. Returns the losses and the log
    /// importance ratios `log π/μ` of the data under the weights before the update (mean,
    /// mean absolute, and the fraction of steps whose ratio V-trace truncates at ρ̄), as JSON.
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (num_envs, observations, actions, rewards, terminated, truncated,
                        log_probs, final_observations, next_observations))]
    fn learn(
        &mut self,
        num_envs: usize,
        observations: &[u8],
        actions: &[u8],
        rewards: &[u8],
        terminated: Vec<bool>,
        truncated: Vec<bool>,
        log_probs: &[u8],
        final_observations: &[u8],
        next_observations: &[u8],
    ) -> PyResult<String> {
        let d = self.agent.observation_space().flat_dim();
        let a = self.agent.action_space().flat_dim();
        let (observations, actions) = (f32_values(observations)?, f32_values(actions)?);
        let (finals, next) = (
            f32_values(final_observations)?,
            f32_values(next_observations)?,
        );
        let rewards = f64_values(rewards, "rewards")?;
        let log_probs = f64_values(log_probs, "log-probabilities")?;
        let rows = rewards.len();
        let shapes_ok = num_envs > 0
            && rows > 0
            && rows.is_multiple_of(num_envs)
            && observations.len() == rows * d
            && actions.len() == rows * a
            && terminated.len() == rows
            && truncated.len() == rows
            && log_probs.len() == rows
            && finals.len() == rows * d
            && next.len() == num_envs * d;
        if !shapes_ok {
            return Err(value_error(format!(
                "a rollout of {rows} rows over {num_envs} copies with observations of {d} and \
                 actions of {a} values does not match the arrays' sizes ({} observation, {} \
                 action, {} flag, {} log-probability, {} final and {} next values)",
                observations.len(),
                actions.len(),
                terminated.len(),
                log_probs.len(),
                finals.len(),
                next.len()
            )));
        }
        let non_finite = observations.iter().chain(&actions).any(|v| !v.is_finite())
            || rewards.iter().chain(&log_probs).any(|v| !v.is_finite());
        if non_finite {
            return Err(value_error("the rollout holds NaN or infinite values"));
        }
        let episodes = segments(
            num_envs,
            d,
            a,
            &observations,
            &actions,
            &rewards,
            &terminated,
            &truncated,
            &log_probs,
            &finals,
            &next,
        );
        let log_ratios = self
            .agent
            .log_importance_ratios(&episodes)
            .map_err(value_error)?;
        let losses = self.agent.learn_from(&episodes).map_err(value_error)?;
        self.version += 1;
        let count = log_ratios.len() as f64;
        let rho_bar = self.agent.config().vtrace_rho_bar.ln();
        let mut report = serde_json::Map::new();
        for (name, value) in losses {
            report.insert(name.into(), serde_json::json!(value));
        }
        report.insert(
            "log_ratio_mean".into(),
            serde_json::json!(log_ratios.iter().sum::<f64>() / count),
        );
        report.insert(
            "log_ratio_abs_mean".into(),
            serde_json::json!(log_ratios.iter().map(|r| r.abs()).sum::<f64>() / count),
        );
        report.insert(
            "truncated_fraction".into(),
            serde_json::json!(log_ratios.iter().filter(|&&r| r > rho_bar).count() as f64 / count),
        );
        report.insert("segments".into(), serde_json::json!(episodes.len()));
        Ok(serde_json::Value::Object(report).to_string())
    }

    /// The deterministic policy's mean and standard deviation of the return over `episodes`
    /// evaluation episodes (seeded as the training loop seeds them).
    fn evaluate(&mut self, episodes: usize) -> PyResult<(f64, f64)> {
        let seed = self.agent.seed().wrapping_add(EVAL_SEED_OFFSET);
        let result = evaluate(
            &mut self.agent,
            self.eval_env.as_mut(),
            episodes,
            seed,
            true,
        )
        .map_err(value_error)?;
        Ok((result.mean, result.std))
    }

    /// Writes the learner's agent as a checkpoint (`cinder eval` and `cinder.load` open it).
    fn save(&self, path: std::path::PathBuf) -> PyResult<()> {
        self.agent.save(&path).map_err(value_error)
    }
}
