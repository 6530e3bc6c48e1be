//! The off-policy runner: the plumbing every replay agent shares, written once (the shape of
//! Stable-Baselines3's `OffPolicyAlgorithm`).
//!
//! [`OffPolicy<L>`] owns the agent's record ([`AgentInfo`], with the env-step counter), the
//! replay buffer, the warm-up (uniform actions for the first `learning_starts` steps), the
//! training cadence (a round every `train_freq` steps once past the warm-up), the switch of the
//! non-finite guard, checkpoint writing and loading, and the resume state. The learner `L`
//! supplies only what is its own: its networks, how it acts, how it stores a transition, and
//! one training round ([`OffPolicyLearner::train`]) — which stays in the algorithm's file,
//! next to its equations. Every step runs
//!
//! ```text
//!   explore:  steps < learning_starts ? L::warmup_action : L::explore_action
//!   observe:  L::record(replay, transition); steps += 1; L::after_step(steps, transition);
//!             if steps > learning_starts and steps % train_freq == 0: L::train(replay)
//! ```
//!
//! A runner dereferences to its learner, so an agent's own methods (`q_values`, `actor`, …)
//! are called on the agent directly.

use std::ops::{Deref, DerefMut};
use std::path::Path;

use burn::module::Module;
use burn::tensor::Device;
use serde::Serialize;
use serde::de::DeserializeOwned;

use super::{ActInfo, Agent, AgentInfo, Experience, Loss};
use crate::buffer::{ReplayBuffer, SequenceBuffer};
use crate::checkpoint::{self, Checkpoint, Layout};
use crate::env::{Action, Env};
use crate::error::Result;
use crate::nn::first_non_finite;
use crate::state::TrainingState;

/// When the runner trains: never during the first `learning_starts` env steps, then a round
/// every `train_freq` env steps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Cadence {
    /// Env steps of warm-up (uniform actions, no training).
    pub learning_starts: u64,
    /// A training round every this many env steps after the warm-up.
    pub train_freq: u64,
}

/// A buffer the runner keeps for its learner and saves with the training state.
pub trait ReplayStore: Send {
    /// The buffer's name in the training state.
    const STATE_NAME: &'static str;
    /// Adds the buffer (its sampling stream; its contents when the state includes replay).
    fn save_state(&self, state: &mut TrainingState);
    /// Restores what [`save_state`](Self::save_state) wrote.
    fn load_state(&mut self, state: &TrainingState) -> Result<()>;
}

impl ReplayStore for ReplayBuffer {
    const STATE_NAME: &'static str = "replay";
    fn save_state(&self, state: &mut TrainingState) {
        ReplayBuffer::save_state(self, state, Self::STATE_NAME);
    }
    fn load_state(&mut self, state: &TrainingState) -> Result<()> {
        ReplayBuffer::load_state(self, state, Self::STATE_NAME)
    }
}

impl ReplayStore for SequenceBuffer {
    const STATE_NAME: &'static str = "sequences";
    fn save_state(&self, state: &mut TrainingState) {
        SequenceBuffer::save_state(self, state, Self::STATE_NAME);
    }
    fn load_state(&mut self, state: &TrainingState) -> Result<()> {
        SequenceBuffer::load_state(self, state, Self::STATE_NAME)
    }
}

/// What an off-policy algorithm supplies to its [`OffPolicy`] runner.
pub trait OffPolicyLearner: Send + Sized {
    /// Its hyperparameters (the `[agent]` table; written into checkpoints).
    type Config: Clone + Serialize + DeserializeOwned;
    /// The networks a checkpoint holds.
    type Networks: Module;
    /// The replay buffer it learns from.
    type Buffer: ReplayStore;

    /// The seed in `config` (the agent's record keeps it).
    fn seed(config: &Self::Config) -> u64;
    /// Checks `config` against `info`'s spaces and builds the learner and its buffer, from
    /// `networks` when given (a loaded checkpoint) or a seeded initialisation.
    fn build(
        config: Self::Config,
        info: &AgentInfo,
        device: &Device,
        networks: Option<Self::Networks>,
    ) -> Result<(Self, Self::Buffer)>;
    /// Networks of the right shapes for `config` and `info`'s spaces on `autodiff`, for a
    /// checkpoint to load into (the config is checked first: sizes may come from a file).
    fn skeleton(
        config: &Self::Config,
        info: &AgentInfo,
        autodiff: &Device,
    ) -> Result<Self::Networks>;

    /// The hyperparameters.
    fn config(&self) -> &Self::Config;
    /// A copy of the networks a checkpoint holds.
    fn networks(&self) -> Self::Networks;
    /// When the runner trains.
    fn cadence(&self) -> Cadence;
    /// Names of the losses [`train`](Self::train) reports.
    fn loss_names(&self) -> Vec<&'static str>;

    /// The action for `observation`: the policy's mode if `deterministic`, else a sample.
    fn act(&mut self, observation: &[f32], deterministic: bool) -> Result<Action>;
    /// The deterministic action with what the learner knows about it.
    fn inspect(&mut self, observation: &[f32]) -> Result<ActInfo>;
    /// A uniformly random action (the warm-up); the observation is only checked.
    fn warmup_action(&mut self, observation: &[f32]) -> Result<Action>;
    /// The exploring action after the warm-up.
    fn explore_action(&mut self, observation: &[f32]) -> Result<Action> {
        self.act(observation, false)
    }

    /// Called before `total_steps` more env steps, with `steps_done` already trained.
    fn begin_training(&mut self, steps_done: u64, total_steps: u64) {
        let _ = (steps_done, total_steps);
    }
    /// Checks a transition and stores it in `replay`.
    fn record(&mut self, replay: &mut Self::Buffer, experience: &Experience<'_>) -> Result<()>;
    /// Called after each stored transition with the new step count (schedules, target
    /// updates, per-episode state).
    fn after_step(&mut self, steps: u64, experience: &Experience<'_>) {
        let _ = (steps, experience);
    }
    /// One training round on `replay`: the algorithm's update, as its paper states it.
    fn train(&mut self, replay: &mut Self::Buffer) -> Result<Vec<Loss>>;

    /// From now on, an update with a non-finite loss leaves the networks as they were.
    fn skip_non_finite_updates(&mut self);
    /// Adds the learner's own training state: networks, targets, optimisers, streams.
    fn save_state(&self, state: &mut TrainingState) -> Result<()>;
    /// Restores what [`save_state`](Self::save_state) wrote; `replay` is already restored.
    fn load_state(&mut self, state: &TrainingState, replay: &Self::Buffer) -> Result<()>;
}

/// An off-policy agent: a learner `L` with the plumbing every replay agent shares.
pub struct OffPolicy<L: OffPolicyLearner> {
    info: AgentInfo,
    replay: L::Buffer,
    learner: L,
}

impl<L: OffPolicyLearner> OffPolicy<L> {
    /// A fresh agent of algorithm `algorithm` for `env`.
    pub fn create(
        algorithm: &'static str,
        config: L::Config,
        env: &dyn Env,
        device: &Device,
    ) -> Result<Self> {
        let info = AgentInfo::new(algorithm, env, L::seed(&config))?;
        Self::from_parts(config, info, device, None)
    }

    /// An agent with the record `info`, from `networks` or a seeded initialisation.
    pub(crate) fn from_parts(
        config: L::Config,
        info: AgentInfo,
        device: &Device,
        networks: Option<L::Networks>,
    ) -> Result<Self> {
        let (learner, replay) = L::build(config, &info, device, networks)?;
        Ok(Self {
            info,
            replay,
            learner,
        })
    }

    /// Rebuilds a saved agent of `algorithm` (a file of another algorithm is an error); ready
    /// to act, training continues with a fresh replay buffer and optimiser state.
    pub fn load_as(algorithm: &'static str, path: &Path, device: &Device) -> Result<Self> {
        let ckpt = Checkpoint::read(path)?;
        let (info, config): (AgentInfo, L::Config) = AgentInfo::read(&ckpt, algorithm)?;
        let autodiff = device.clone().inner().autodiff();
        let skeleton = L::skeleton(&config, &info, &autodiff)?;
        let networks = ckpt.load_into(skeleton)?;
        Self::from_parts(config, info, device, Some(networks))
    }

    /// The hyperparameters.
    pub fn config(&self) -> &L::Config {
        self.learner.config()
    }

    /// The replay buffer.
    pub fn replay(&self) -> &L::Buffer {
        &self.replay
    }

    /// The learner.
    pub fn learner(&self) -> &L {
        &self.learner
    }

    /// One training round now, whatever the cadence (the replay must hold a batch).
    pub fn train_round(&mut self) -> Result<Vec<Loss>> {
        self.learner.train(&mut self.replay)
    }
}

impl<L: OffPolicyLearner> Deref for OffPolicy<L> {
    type Target = L;
    fn deref(&self) -> &L {
        &self.learner
    }
}

impl<L: OffPolicyLearner> DerefMut for OffPolicy<L> {
    fn deref_mut(&mut self) -> &mut L {
        &mut self.learner
    }
}

impl<L: OffPolicyLearner> Agent for OffPolicy<L> {
    fn info(&self) -> &AgentInfo {
        &self.info
    }

    fn begin_training(&mut self, total_steps: u64) {
        self.learner.begin_training(self.info.steps, total_steps);
    }

    fn act(&mut self, observation: &[f32], deterministic: bool) -> Result<Action> {
        self.learner.act(observation, deterministic)
    }

    fn inspect(&mut self, observation: &[f32]) -> Result<ActInfo> {
        self.learner.inspect(observation)
    }

    fn explore(&mut self, observation: &[f32]) -> Result<Action> {
        if self.info.steps < self.learner.cadence().learning_starts {
            return self.learner.warmup_action(observation);
        }
        self.learner.explore_action(observation)
    }

    fn observe(&mut self, experience: &Experience<'_>) -> Result<Vec<Loss>> {
        self.learner.record(&mut self.replay, experience)?;
        self.info.steps += 1;
        let steps = self.info.steps;
        self.learner.after_step(steps, experience);
        let cadence = self.learner.cadence();
        if steps > cadence.learning_starts && steps.is_multiple_of(cadence.train_freq) {
            return self.learner.train(&mut self.replay);
        }
        Ok(Vec::new())
    }

    fn loss_names(&self) -> Vec<&'static str> {
        self.learner.loss_names()
    }

    fn write_checkpoint(&self, path: &Path, layout: Layout) -> Result<()> {
        let metadata = self.info.metadata(self.learner.config());
        let networks = self.learner.networks();
        Ok(checkpoint::write(&networks, &metadata, path, layout)?)
    }

    fn non_finite_parameter(&self) -> Option<String> {
        first_non_finite(&self.learner.networks())
    }

    fn skip_non_finite_updates(&mut self) -> Result<()> {
        self.learner.skip_non_finite_updates();
        Ok(())
    }

    fn save_training_state(&self, state: &mut TrainingState) -> Result<()> {
        state.put_value("agent.steps", &self.info.steps);
        self.replay.save_state(state);
        self.learner.save_state(state)
    }

    fn load_training_state(&mut self, state: &TrainingState) -> Result<()> {
        self.info.steps = state.value("agent.steps")?;
        self.replay.load_state(state)?;
        self.learner.load_state(state, &self.replay)
    }
}
