//! Diff-SR: TD3 on the score-based spectral representation of
//! [`repr::score`](crate::repr::score).
//!
//! Under `T(s' | s, a) ∝ exp(ψ(s, a)ᵀ ν(s'))` the Q-function is linear in the random Fourier
//! features of `ψ`, so each critic is a head on `ψ`:
//!
//! ```text
//!   Q_i(s, a) = w_i(φ_ω(W_i LayerNorm(ψ(s, a)))),   φ_ω(x) = [sin x, cos x]
//! ```
//!
//! with `w_i` linear (`critic_hidden = []`) or a small ELU MLP (the authors' default, one
//! hidden layer). Each env step after warm-up runs `repr_updates_per_step` score-matching steps
//! on replay batches (noise levels drawn uniformly from the VP schedule), moves an EMA copy of
//! the representation (`feature_tau`), then TD3's update:
//! `y = r + γ(1 − d) min_i Q_i⁻(ψ_ema(s', a'))` with a smoothed target action `a'`, the actor
//! `μ_ω(s)` on the raw state every `policy_delay` updates, Polyak targets.
//!
//! The TD3 part is [`FeatureTd3`], shared with CTRL-SR and SPEDER.
//!
//! Choices, as in the authors' code (`back_critic_grad = false`): the critics read `ψ` from the
//! **EMA** copy and **no critic gradient reaches ψ** (it learns from score matching and the
//! reward head only); the actor's loss `−mean Q_1(ψ_ema(s, μ_ω(s)))` reaches the action through
//! a frozen copy of the EMA `ψ` and the first critic.

use std::path::Path;

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::{Device, Tensor};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

pub use super::actor_critic::FourierCritics;
use super::actor_critic::features::{
    FeatureTd3, Features, HeadSizes, Td3Settings, UcbConfig, feature_td3_hyperparameters,
    td3_settings_of,
};
use super::actor_critic::{Actor, continuous_spaces};
use super::off_policy::{Cadence, OffPolicy, OffPolicyLearner};
use super::{ActInfo, AgentInfo, Experience, Loss};
use crate::buffer::{Devices, ReplayBatch, ReplayBuffer};
use crate::config::{ConfigError, Preset, buffer_size};
use crate::env::{Action, Env, standard_normals};
use crate::error::Result;
use crate::nn::{Activation, FusedAdam, frozen_autodiff, to_vec};
use crate::repr::score::{NoiseSchedule, ScoreBatch, ScoreModel, ScoreModelConfig, level_features};
use crate::state::TrainingState;

feature_td3_hyperparameters! {
    /// Diff-SR hyperparameters. The defaults are the values settled on for Pendulum-v1 (see
    /// docs/diffsr.md).
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    pub struct DiffSrConfig {
        /// Seed of every random stream.
        seed: u64 = 0,
        /// Representation dimension d of `ψ`.
        feature_dim: usize = 64 => [positive, width],
        /// Hidden widths of the `ψ` network.
        psi_hidden: Vec<usize> = vec![128, 128] => [widths],
        /// Hidden widths of the score network `G(s̃', β)`.
        score_hidden: Vec<usize> = vec![256] => [widths],
        /// Width of the noise-level features.
        level_dim: usize = 16 => [positive, width],
        /// Number of noise levels T of the VP schedule.
        noise_levels: usize = 50 => [positive, width],
        /// Fourier width of the reward head.
        reward_hidden: usize = 64 => [positive, width],
        /// Weight of the reward error in the representation loss.
        reward_coef: f64 = 0.1 => [in_range(0.0, f64::INFINITY)],
        /// Adam step size of the representation.
        score_learning_rate: f64 = 3e-4 => [positive],
        /// Score-matching steps per env step.
        repr_updates_per_step: usize = 1 => [repeats],
        /// EMA coefficient of the representation copy the critics read.
        feature_tau: f64 = 0.005 => [fraction],
        /// Fourier width of each critic (`W ∈ R^{fourier × d}`).
        critic_fourier: usize = 128 => [positive, width],
        /// Hidden widths of each critic's head `w` after the Fourier features (`[]`: linear).
        critic_hidden: Vec<usize> = vec![128] => [widths],
        /// The UCB exploration bonus in the TD target (`ucb = { alpha = … }`; off by default, and
        /// then not written, so configs and checkpoints without it read as before).
        #[serde(skip_serializing_if = "UcbConfig::is_default")]
        ucb: UcbConfig = UcbConfig::default(),
    }
}

impl DiffSrConfig {
    /// The `[agent]` table of the embedded preset `diffsr-<env>`.
    pub fn from_preset(env: &str) -> Result<Self> {
        Ok(Preset::embedded(DiffSr::ID, env)?.agent_config()?)
    }

    /// Checks value ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_fields()?;
        self.ucb.validate()?;
        self.action_noise.validate()?;
        buffer_size(self.buffer_size, 1, self.batch_size)?;
        if !self.level_dim.is_multiple_of(2) {
            return Err(ConfigError::Invalid {
                field: "level_dim".into(),
                message: "must be even (cosine and sine features)".into(),
            });
        }
        self.td3().validate()
    }

    /// TD3's settings.
    pub fn td3(&self) -> Td3Settings {
        td3_settings_of!(self)
    }

    /// The representation's sizes for a state of `state_dim` and actions of `action_dim`.
    pub fn score_model(&self, state_dim: usize, action_dim: usize) -> ScoreModelConfig {
        ScoreModelConfig {
            state_dim,
            action_dim,
            feature_dim: self.feature_dim,
            psi_hidden: self.psi_hidden.clone(),
            score_hidden: self.score_hidden.clone(),
            level_dim: self.level_dim,
            reward_hidden: self.reward_hidden,
            activation: Activation::Elu,
        }
    }
}

/// The networks a Diff-SR checkpoint holds.
#[derive(Module, Debug)]
pub struct DiffSrNetworks {
    /// The representation trained by score matching.
    pub model: ScoreModel,
    /// Its EMA copy, which the actor and critics read.
    pub model_ema: ScoreModel,
    /// The actor on the state.
    pub actor: Actor,
    /// The critics.
    pub critics: FourierCritics,
}

/// A Diff-SR agent for a Box observation and a bounded Box action space: the
/// [`DiffSrLearner`] on the off-policy runner.
pub type DiffSr = OffPolicy<DiffSrLearner>;

/// Diff-SR's own part of a [`DiffSr`] agent: the score model, its EMA copy and the TD3 core.
pub struct DiffSrLearner {
    config: DiffSrConfig,
    schedule: NoiseSchedule,
    model: ScoreModel,
    model_ema: ScoreModel,
    repr_optimizer: ModuleOptimizer,
    core: FeatureTd3,
}

impl Features for ScoreModel {
    fn features(&self, states: Tensor<2>, actions: Tensor<2>) -> Tensor<2> {
        ScoreModel::features(self, states, actions)
    }
}

impl DiffSr {
    /// Algorithm id.
    pub const ID: &'static str = "diffsr";

    /// A fresh agent for `env`.
    pub fn new(config: DiffSrConfig, env: &dyn Env, device: &Device) -> Result<Self> {
        Self::create(Self::ID, config, env, device)
    }

    /// Rebuilds a saved agent.
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        Self::load_as(Self::ID, path, device)
    }
}

impl DiffSrLearner {
    /// Loss names reported to the metrics.
    pub const LOSSES: [&'static str; 4] = ["score", "reward", "critic", "actor"];

    fn init_networks(
        config: &DiffSrConfig,
        obs_dim: usize,
        act_dim: usize,
        device: &Device,
    ) -> DiffSrNetworks {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.seed);
        let model = ScoreModel::new(&config.score_model(obs_dim, act_dim), &mut rng, device);
        let (actor, critics) = HeadSizes {
            obs_dim,
            act_dim,
            actor_arch: &config.actor_arch,
            feature_dim: config.feature_dim,
            critic_fourier: config.critic_fourier,
            critic_hidden: &config.critic_hidden,
        }
        .init(&mut rng, device);
        DiffSrNetworks {
            model_ema: model.clone(),
            model,
            actor,
            critics,
        }
    }

    /// The config.
    pub fn config(&self) -> &DiffSrConfig {
        &self.config
    }

    /// The representation trained by score matching.
    pub fn model(&self) -> &ScoreModel {
        &self.model
    }

    /// The critics.
    pub fn critics(&self) -> &FourierCritics {
        &self.core.heads.critics
    }

    /// The noise schedule.
    pub fn schedule(&self) -> &NoiseSchedule {
        &self.schedule
    }

    /// The actor's scaled action for one observation.
    pub fn policy(&self, observation: &[f32]) -> Result<Vec<f32>> {
        self.core.policy(observation)
    }

    /// `ψ(s, a)` of the EMA representation for one observation and env action.
    pub fn features(&self, observation: &[f32], action: &[f32]) -> Result<Vec<f32>> {
        Ok(to_vec(self.core.features_of(
            &self.model_ema,
            observation,
            action,
        )?))
    }

    /// The critics' values for one observation and env action.
    pub fn q_values(&self, observation: &[f32], action: &[f32]) -> Result<Vec<f32>> {
        self.core.q_values(&self.model_ema, observation, action)
    }

    /// The UCB bonus `α sqrt(ψ̄ᵀ Σ⁻¹ ψ̄)` of one observation and env action as of the last
    /// update (`None` when the bonus is off).
    pub fn exploration_bonus(&self, observation: &[f32], action: &[f32]) -> Result<Option<f64>> {
        self.core
            .exploration_bonus(&self.model_ema, observation, action)
    }

    /// The score objective's inputs for a batch, with one noise level per row drawn uniformly
    /// from the schedule (on the autodiff device).
    pub fn score_batch(&mut self, batch: &ReplayBatch) -> ScoreBatch {
        let b = batch.size;
        let dim = self.config.level_dim;
        let n = self.core.obs_dim;
        let rng = &mut self.core.rng;
        let t: Vec<usize> = (0..b)
            .map(|_| rng.random_range(0..self.schedule.len()))
            .collect();
        let levels: Vec<f32> = t.iter().map(|&i| self.schedule.levels[i] as f32).collect();
        let features: Vec<f32> = t.iter().flat_map(|&i| level_features(i + 1, dim)).collect();
        let noise = standard_normals(rng, b * n);
        let d = &self.core.devices;
        ScoreBatch {
            states: d.tensor(&batch.observations, n, true),
            actions: d.tensor(&batch.actions, self.core.act_dim, true),
            next_states: d.tensor(&batch.next_observations, n, true),
            rewards: d.tensor(&batch.rewards, 1, true),
            levels: d.tensor(&levels, 1, true),
            level_features: d.tensor(&features, dim, true),
            noise: d.tensor(&noise, n, true),
        }
    }

    /// One score-matching step on a batch, then the EMA update; returns (score loss, reward
    /// error).
    pub fn representation_step(&mut self, batch: &ReplayBatch) -> (f64, f64) {
        let inputs = self.score_batch(batch);
        let terms = self.model.loss(&inputs, self.config.reward_coef);
        let values = (
            terms.per_sample.mean().into_scalar::<f32>() as f64,
            terms.reward.into_scalar::<f32>() as f64,
        );
        self.core.representation_step(
            &mut self.model,
            &mut self.model_ema,
            &mut self.repr_optimizer,
            terms.loss,
            self.config.score_learning_rate,
            self.config.feature_tau,
        );
        values
    }

    /// TD3's step on the EMA representation (the bonus's `Σ` over `replay`); returns the
    /// losses.
    pub fn actor_critic_step(
        &mut self,
        replay: &ReplayBuffer,
        batch: &ReplayBatch,
    ) -> Result<Vec<Loss>> {
        let settings = self.config.td3();
        self.core.step(replay, &self.model_ema, batch, &settings)
    }
}

impl OffPolicyLearner for DiffSrLearner {
    type Config = DiffSrConfig;
    type Networks = DiffSrNetworks;
    type Buffer = ReplayBuffer;

    fn seed(config: &DiffSrConfig) -> u64 {
        config.seed
    }

    fn build(
        config: DiffSrConfig,
        info: &AgentInfo,
        device: &Device,
        networks: Option<DiffSrNetworks>,
    ) -> Result<(Self, ReplayBuffer)> {
        config.validate()?;
        let (_, obs_dim, act_dim) = continuous_spaces(info)?;
        let devices = Devices::new(device);
        let n = match networks {
            Some(n) => n,
            None => Self::init_networks(&config, obs_dim, act_dim, &devices.autodiff),
        };
        let (core, replay) = FeatureTd3::new(
            info,
            n.actor,
            n.critics,
            config.buffer_size,
            &config.action_noise,
            config.seed,
            devices,
            &config.ucb,
            config.feature_dim,
        )?;
        let learner = Self {
            schedule: NoiseSchedule::vp(config.noise_levels),
            model_ema: n.model_ema.valid(),
            model: n.model,
            repr_optimizer: FusedAdam::new(1e-8).init(),
            core,
            config,
        };
        Ok((learner, replay))
    }

    fn skeleton(
        config: &DiffSrConfig,
        info: &AgentInfo,
        autodiff: &Device,
    ) -> Result<DiffSrNetworks> {
        config.validate()?;
        let (_, obs_dim, act_dim) = continuous_spaces(info)?;
        Ok(Self::init_networks(config, obs_dim, act_dim, autodiff))
    }

    fn config(&self) -> &DiffSrConfig {
        &self.config
    }

    fn networks(&self) -> DiffSrNetworks {
        DiffSrNetworks {
            model: self.model.clone(),
            model_ema: frozen_autodiff(&self.model_ema),
            actor: self.core.heads.actor.clone(),
            critics: self.core.heads.critics.clone(),
        }
    }

    fn cadence(&self) -> Cadence {
        Cadence {
            learning_starts: self.config.learning_starts,
            train_freq: 1,
        }
    }

    fn loss_names(&self) -> Vec<&'static str> {
        self.core.loss_names(&Self::LOSSES)
    }

    fn act(&mut self, observation: &[f32], deterministic: bool) -> Result<Action> {
        self.core.act(observation, deterministic)
    }

    fn inspect(&mut self, observation: &[f32]) -> Result<ActInfo> {
        self.core.inspect(observation)
    }

    fn warmup_action(&mut self, observation: &[f32]) -> Result<Action> {
        self.core.warmup_action(observation)
    }

    fn record(&mut self, replay: &mut ReplayBuffer, e: &Experience<'_>) -> Result<()> {
        self.core.record(replay, e, DiffSr::ID)
    }

    /// `repr_updates_per_step` score-matching steps, each on a fresh batch, then TD3's step on
    /// the last of them.
    fn train(&mut self, replay: &mut ReplayBuffer) -> Result<Vec<Loss>> {
        let mut losses = Vec::new();
        let mut batch = None;
        for _ in 0..self.config.repr_updates_per_step {
            let b = replay.sample(self.config.batch_size);
            let (score, reward) = self.representation_step(&b);
            losses.extend([("score", score), ("reward", reward)]);
            batch = Some(b);
        }
        let batch = batch.unwrap_or_else(|| replay.sample(self.config.batch_size));
        losses.extend(self.actor_critic_step(replay, &batch)?);
        Ok(losses)
    }

    fn skip_non_finite_updates(&mut self) {
        self.core.heads.skip_non_finite = true;
    }

    fn save_state(&self, state: &mut TrainingState) -> Result<()> {
        state.put_module("model", &self.model)?;
        state.put_module("model_ema", &self.model_ema)?;
        state.put_optimizer("repr_optimizer", &self.repr_optimizer)?;
        self.core.save_state(state)
    }

    fn load_state(&mut self, state: &TrainingState, _: &ReplayBuffer) -> Result<()> {
        self.model = state.module("model", self.model.clone())?;
        self.model_ema = state.module("model_ema", self.model_ema.clone())?;
        self.repr_optimizer = state.optimizer("repr_optimizer", self.repr_optimizer.clone())?;
        self.core.load_state(state)
    }
}
