//! The robotics lecture's tabular methods on finite MDPs (`Discrete` observations and
//! actions): batch Bellman iteration over collected transitions, online ε-greedy Q-learning,
//! and value iteration on a known transition table as the exact reference.
//!
//! ```text
//!   Bellman equation (one per transition):  Q(x, u) = r + γ max_u' Q(x', u')   (= r at an exit)
//!   Q-learning (TD update):                 Q(x, u) ← Q(x, u) + α (r + γ(1 − d) max_u' Q(x', u') − Q(x, u))
//!   value iteration:                        Q(s, a) = Σ_s' p(s'|s,a) (r + γ(1 − d) max_a' Q(s', a'))
//! ```

use std::path::Path;

use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor, TensorData};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use super::{ActInfo, Agent, AgentInfo, Experience, Loss};
use crate::agent::LinearSchedule;
use crate::checkpoint::{self, Checkpoint, CheckpointError, Layout};
use crate::config::hyperparameters;
use crate::config::{ConfigError, MAX_PARAMETERS, Preset};
use crate::env::toy::TabularEnv;
use crate::env::{Action, Env};
use crate::error::{Error, Result};
use crate::nn::{first_non_finite, to_vec};
use crate::state::TrainingState;

/// A table `Q[state][action]`.
pub type QTable = Vec<Vec<f64>>;

/// A zero table.
pub fn zero_table(n_states: usize, n_actions: usize) -> QTable {
    vec![vec![0.0; n_actions]; n_states]
}

/// `max_u Q(x, u)`.
pub fn max_q(q: &QTable, state: usize) -> f64 {
    q[state].iter().copied().fold(f64::NEG_INFINITY, f64::max)
}

/// `argmax_u Q(x, u)` (the lowest index among ties).
pub fn greedy(q: &QTable, state: usize) -> usize {
    q[state]
        .iter()
        .enumerate()
        .fold(
            (0, f64::NEG_INFINITY),
            |b, (i, &v)| if v > b.1 { (i, v) } else { b },
        )
        .0
}

/// One collected transition, as an equation of the batch Bellman iteration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BellmanTransition {
    /// State x.
    pub state: usize,
    /// Action u.
    pub action: usize,
    /// Reward r.
    pub reward: f64,
    /// Next state x'.
    pub next_state: usize,
    /// The episode ended here: `Q(x, u) = r`.
    pub exit: bool,
}

/// One sweep of the lecture's batch Bellman iteration: for each transition in order,
/// substitute the current Q-values on the right side and solve for the left side, in place.
/// Returns the largest change.
pub fn bellman_sweep(q: &mut QTable, transitions: &[BellmanTransition], gamma: f64) -> f64 {
    let mut change: f64 = 0.0;
    for t in transitions {
        let new = if t.exit {
            t.reward
        } else {
            t.reward + gamma * max_q(q, t.next_state)
        };
        change = change.max((new - q[t.state][t.action]).abs());
        q[t.state][t.action] = new;
    }
    change
}

/// Sweeps until no value changes by more than `tolerance` (the fixed point of the Bellman
/// operator on these transitions) or `max_sweeps`; returns the sweeps run.
pub fn bellman_fixed_point(
    q: &mut QTable,
    transitions: &[BellmanTransition],
    gamma: f64,
    tolerance: f64,
    max_sweeps: usize,
) -> usize {
    for sweep in 1..=max_sweeps {
        if bellman_sweep(q, transitions, gamma) <= tolerance {
            return sweep;
        }
    }
    max_sweeps
}

/// Value iteration on a known transition table to `tolerance`; returns the optimal `Q`.
pub fn value_iteration(env: &TabularEnv, gamma: f64, tolerance: f64) -> QTable {
    let (ns, na) = (env.n_states(), env.n_actions());
    let mut q = zero_table(ns, na);
    loop {
        let v: Vec<f64> = (0..ns).map(|s| max_q(&q, s)).collect();
        let mut change: f64 = 0.0;
        for (s, row) in q.iter_mut().enumerate() {
            for (a, value) in row.iter_mut().enumerate() {
                let new: f64 = env
                    .transitions(s, a)
                    .iter()
                    .map(|t| {
                        let future = if t.terminated {
                            0.0
                        } else {
                            gamma * v[t.next_state]
                        };
                        t.probability * (t.reward + future)
                    })
                    .sum();
                change = change.max((new - *value).abs());
                *value = new;
            }
        }
        if change <= tolerance {
            return q;
        }
    }
}

hyperparameters! {
    /// Q-learning hyperparameters.
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    pub struct QLearningConfig {
        /// Seed of exploration.
        seed: u64 = 0,
        /// Step size α at the start.
        learning_rate: f64 = 0.1 => [positive, in_range(0.0, 1.0)],
        /// Step size after the decay.
        learning_rate_final: f64 = 0.1 => [in_range(0.0, 1.0)],
        /// Fraction of training over which α decays linearly.
        learning_rate_fraction: f64 = 1.0 => [in_range(0.0, 1.0)],
        /// Discount γ.
        gamma: f64 = 0.99 => [in_range(0.0, 1.0)],
        /// ε at the start.
        exploration_initial_eps: f64 = 1.0 => [in_range(0.0, 1.0)],
        /// ε after the decay.
        exploration_final_eps: f64 = 0.05 => [in_range(0.0, 1.0)],
        /// Fraction of training over which ε decays linearly.
        exploration_fraction: f64 = 0.5 => [in_range(0.0, 1.0)],
        /// Initial value of every table entry.
        q_init: f64 = 0.0,
    }
}

impl QLearningConfig {
    /// The `[agent]` table of the embedded preset `qlearning-<env>`.
    pub fn from_preset(env: &str) -> Result<Self> {
        Ok(Preset::embedded(QLearning::ID, env)?.agent_config()?)
    }

    /// Checks value ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_fields()?;
        Ok(())
    }
}

/// The Q-table as a Burn module, so it saves like every other checkpoint (one tensor,
/// `q_table`, `[states, actions]`).
#[derive(Module, Debug)]
pub struct QTableModule {
    /// `Q[state, action]`.
    pub q_table: Param<Tensor<2>>,
}

/// Online ε-greedy tabular Q-learning.
pub struct QLearning {
    config: QLearningConfig,
    info: AgentInfo,
    q: QTable,
    rng: Xoshiro256PlusPlus,
    epsilon_schedule: LinearSchedule,
    alpha_schedule: LinearSchedule,
    epsilon: f64,
    alpha: f64,
    total_steps: u64,
    device: Device,
}

impl QLearning {
    /// Algorithm id.
    pub const ID: &'static str = "qlearning";

    /// A fresh agent for an env with `Discrete` observations and actions.
    pub fn new(config: QLearningConfig, env: &dyn Env, device: &Device) -> Result<Self> {
        let info = AgentInfo::new(Self::ID, env, config.seed)?;
        Self::build(config, info, device)
    }

    fn build(config: QLearningConfig, info: AgentInfo, device: &Device) -> Result<Self> {
        config.validate()?;
        let (Some(ns), Some(na)) = (info.observation_space.n(), info.action_space.n()) else {
            return Err(Error::UnsupportedSpace {
                algorithm: Self::ID.into(),
                what: format!(
                    "{} observations with {} actions (both must be Discrete)",
                    info.observation_space, info.action_space
                ),
            });
        };
        if ns
            .checked_mul(na)
            .is_none_or(|cells| cells > MAX_PARAMETERS)
        {
            return Err(Error::UnsupportedSpace {
                algorithm: Self::ID.into(),
                what: format!(
                    "a table of {ns} states × {na} actions (at most {MAX_PARAMETERS} entries)"
                ),
            });
        }
        Ok(Self {
            q: vec![vec![config.q_init; na]; ns],
            rng: Xoshiro256PlusPlus::seed_from_u64(config.seed),
            epsilon_schedule: LinearSchedule::new(
                config.exploration_initial_eps,
                config.exploration_final_eps,
                config.exploration_fraction,
            ),
            alpha_schedule: LinearSchedule::new(
                config.learning_rate,
                config.learning_rate_final,
                config.learning_rate_fraction,
            ),
            epsilon: config.exploration_initial_eps,
            alpha: config.learning_rate,
            config,
            info,
            total_steps: 0,
            device: device.clone().inner(),
        })
    }

    /// The table.
    pub fn table(&self) -> &QTable {
        &self.q
    }

    /// Replaces the table (e.g. with value iteration's, to evaluate that policy).
    pub fn set_table(&mut self, q: QTable) -> Result<()> {
        if q.len() != self.q.len() || q.iter().any(|r| r.len() != self.q[0].len()) {
            return Err(Error::UnsupportedSpace {
                algorithm: Self::ID.into(),
                what: "a table of another shape".into(),
            });
        }
        self.q = q;
        Ok(())
    }

    fn state_of(&self, observation: &[f32]) -> Result<usize> {
        // The observation space is Discrete(number of table rows): checked as an index of it.
        super::check_observation_of(&self.info.observation_space, observation)?;
        Ok(observation[0] as usize)
    }

    fn module(&self) -> QTableModule {
        let (ns, na) = (self.q.len(), self.q[0].len());
        let flat: Vec<f32> = self.q.iter().flatten().map(|&v| v as f32).collect();
        QTableModule {
            q_table: Param::from_tensor(Tensor::from_data(
                TensorData::new(flat, [ns, na]),
                &self.device,
            )),
        }
    }

    /// Rebuilds a saved agent with its table.
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        let ckpt = Checkpoint::read(path)?;
        let (info, config) = AgentInfo::read(&ckpt, Self::ID)?;
        // The spaces in the header size the table: they must agree with the stored tensor
        // before anything is allocated.
        if let (Some(ns), Some(na)) = (info.observation_space.n(), info.action_space.n()) {
            let stored = ckpt.shape("q_table");
            if stored != Some(&[ns, na][..]) {
                return Err(Error::Checkpoint(CheckpointError::Architecture {
                    path: path.to_path_buf(),
                    message: format!(
                        "the spaces {} → {} disagree with the stored `q_table` of shape {stored:?}",
                        info.observation_space, info.action_space
                    ),
                }));
            }
        }
        let mut agent = Self::build(config, info, device)?;
        let loaded = ckpt.load_into(agent.module())?;
        let na = agent.q[0].len();
        let flat = to_vec(loaded.q_table.val());
        agent.q = flat
            .chunks(na)
            .map(|r| r.iter().map(|&v| v as f64).collect())
            .collect();
        Ok(agent)
    }
}

impl Agent for QLearning {
    fn info(&self) -> &AgentInfo {
        &self.info
    }

    fn begin_training(&mut self, total_steps: u64) {
        self.total_steps = self.info.steps + total_steps;
    }

    fn act(&mut self, observation: &[f32], deterministic: bool) -> Result<Action> {
        let s = self.state_of(observation)?;
        if !deterministic && self.rng.random::<f64>() < self.epsilon {
            return Ok(Action::Discrete(self.rng.random_range(0..self.q[s].len())));
        }
        Ok(Action::Discrete(greedy(&self.q, s)))
    }

    fn inspect(&mut self, observation: &[f32]) -> Result<ActInfo> {
        let s = self.state_of(observation)?;
        Ok(ActInfo {
            action: vec![greedy(&self.q, s) as f32],
            q_values: Some(self.q[s].iter().map(|&v| v as f32).collect()),
            mean: None,
        })
    }

    fn observe(&mut self, e: &Experience<'_>) -> Result<Vec<Loss>> {
        let (s, s2) = (
            self.state_of(e.observation)?,
            self.state_of(e.next_observation)?,
        );
        let Action::Discrete(a) = *e.action else {
            return Err(Error::UnsupportedSpace {
                algorithm: Self::ID.into(),
                what: "a continuous action".into(),
            });
        };
        self.info.action_space.validate(e.action)?;
        let future = if e.terminated {
            0.0
        } else {
            self.config.gamma * max_q(&self.q, s2)
        };
        let td_error = e.reward + future - self.q[s][a];
        self.q[s][a] += self.alpha * td_error;
        self.info.steps += 1;
        let total = self.total_steps.max(self.info.steps);
        self.epsilon = self.epsilon_schedule.value(self.info.steps, total);
        self.alpha = self.alpha_schedule.value(self.info.steps, total);
        Ok(vec![("td_error", td_error.abs())])
    }

    fn loss_names(&self) -> Vec<&'static str> {
        vec!["td_error"]
    }

    fn write_checkpoint(&self, path: &Path, layout: Layout) -> Result<()> {
        let metadata = self.info.metadata(&self.config);
        Ok(checkpoint::write(&self.module(), &metadata, path, layout)?)
    }

    fn non_finite_parameter(&self) -> Option<String> {
        first_non_finite(&self.module())
    }

    fn save_training_state(&self, state: &mut TrainingState) -> Result<()> {
        state.put_value("agent.steps", &self.info.steps);
        state.put_value("agent.total_steps", &self.total_steps);
        state.put_value("agent.epsilon", &self.epsilon);
        state.put_value("agent.alpha", &self.alpha);
        state.put_value("agent.rng", &self.rng);
        // f64 values as JSON round-trip exactly; the table is small.
        state.put_value("agent.q", &self.q);
        Ok(())
    }

    fn load_training_state(&mut self, state: &TrainingState) -> Result<()> {
        let q: QTable = state.value("agent.q")?;
        if q.len() != self.q.len() || q.iter().zip(&self.q).any(|(a, b)| a.len() != b.len()) {
            return Err(Error::Resume(
                "the saved Q-table does not fit the env's spaces".into(),
            ));
        }
        self.q = q;
        self.info.steps = state.value("agent.steps")?;
        self.total_steps = state.value("agent.total_steps")?;
        self.epsilon = state.value("agent.epsilon")?;
        self.alpha = state.value("agent.alpha")?;
        self.rng = state.value("agent.rng")?;
        Ok(())
    }
}
