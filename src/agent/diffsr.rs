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
//! Choices, as in the authors' code (`back_critic_grad = false`): the critics read `ψ` from the
//! **EMA** copy and **no critic gradient reaches ψ** (it learns from score matching and the
//! reward head only); the actor's loss `−mean Q_1(ψ_ema(s, μ_ω(s)))` reaches the action through
//! a frozen copy of the EMA `ψ` and the first critic.

use std::path::Path;

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

pub use super::actor_critic::FourierCritics;
use super::actor_critic::{
    Actor, ActorAndCritics, Exploration, continuous_spaces, critic_regression_loss, critic_target,
    smoothed_target_action,
};
use super::{ActInfo, Agent, AgentInfo, Experience, Loss};
use crate::buffer::{Devices, ReplayBatch, ReplayBuffer};
use crate::checkpoint::{self, Checkpoint, Layout};
use crate::config::{ConfigError, Preset, buffer_size, fraction, in_range, positive, widths};
use crate::env::{Action, Env, standard_normals};
use crate::error::{Result, check_observation};
use crate::nn::{Activation, FusedAdam, MlpConfig, frozen_autodiff, polyak_update, to_vec};
use crate::repr::score::{NoiseSchedule, ScoreBatch, ScoreModel, ScoreModelConfig, level_features};
use crate::train::TrainingState;
use crate::train::noise::NoiseConfig;

/// Diff-SR hyperparameters. The defaults are the values settled on for Pendulum-v1 (see
/// docs/diffsr.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DiffSrConfig {
    /// Seed of every random stream.
    pub seed: u64,
    /// Representation dimension d of `ψ`.
    pub feature_dim: usize,
    /// Hidden widths of the `ψ` network.
    pub psi_hidden: Vec<usize>,
    /// Hidden widths of the score network `G(s̃', β)`.
    pub score_hidden: Vec<usize>,
    /// Width of the noise-level features.
    pub level_dim: usize,
    /// Number of noise levels T of the VP schedule.
    pub noise_levels: usize,
    /// Fourier width of the reward head.
    pub reward_hidden: usize,
    /// Weight of the reward error in the representation loss.
    pub reward_coef: f64,
    /// Adam step size of the representation.
    pub score_learning_rate: f64,
    /// Score-matching steps per env step.
    pub repr_updates_per_step: usize,
    /// EMA coefficient of the representation copy the critics read.
    pub feature_tau: f64,
    /// Fourier width of each critic (`W ∈ R^{fourier × d}`).
    pub critic_fourier: usize,
    /// Hidden widths of each critic's head `w` after the Fourier features (`[]`: linear).
    pub critic_hidden: Vec<usize>,
    /// Adam step size of actor and critics.
    pub learning_rate: f64,
    /// Hidden widths of the actor.
    pub actor_arch: Vec<usize>,
    /// Replay capacity.
    pub buffer_size: usize,
    /// Uniform-random steps before learning.
    pub learning_starts: u64,
    /// Minibatch size.
    pub batch_size: usize,
    /// Discount γ.
    pub gamma: f64,
    /// Polyak τ of actor and critic targets.
    pub tau: f64,
    /// Actor and target updates every this many critic updates.
    pub policy_delay: u64,
    /// Target-policy smoothing noise σ.
    pub target_policy_noise: f64,
    /// Its clip.
    pub target_noise_clip: f64,
    /// Exploration noise.
    pub action_noise: NoiseConfig,
}

impl Default for DiffSrConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            feature_dim: 64,
            psi_hidden: vec![128, 128],
            score_hidden: vec![256],
            level_dim: 16,
            noise_levels: 50,
            reward_hidden: 64,
            reward_coef: 0.1,
            score_learning_rate: 3e-4,
            repr_updates_per_step: 1,
            feature_tau: 0.005,
            critic_fourier: 128,
            critic_hidden: vec![128],
            learning_rate: 1e-3,
            actor_arch: vec![256, 256],
            buffer_size: 1_000_000,
            learning_starts: 5_000,
            batch_size: 256,
            gamma: 0.98,
            tau: 0.005,
            policy_delay: 2,
            target_policy_noise: 0.2,
            target_noise_clip: 0.5,
            action_noise: NoiseConfig::Gaussian { sigma: 0.1 },
        }
    }
}

impl DiffSrConfig {
    /// The `[agent]` table of the embedded preset `diffsr-<env>`.
    pub fn from_preset(env: &str) -> Result<Self> {
        Ok(Preset::embedded(DiffSr::ID, env)?.agent_config()?)
    }

    /// Checks value ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (field, v) in [
            ("feature_dim", self.feature_dim),
            ("level_dim", self.level_dim),
            ("noise_levels", self.noise_levels),
            ("reward_hidden", self.reward_hidden),
            ("critic_fourier", self.critic_fourier),
            ("batch_size", self.batch_size),
            ("buffer_size", self.buffer_size),
        ] {
            positive(field, v as f64)?;
        }
        if [
            &self.psi_hidden,
            &self.score_hidden,
            &self.critic_hidden,
            &self.actor_arch,
        ]
        .iter()
        .any(|widths| widths.contains(&0))
        {
            return Err(ConfigError::Invalid {
                field: "psi_hidden/score_hidden/critic_hidden/actor_arch".into(),
                message: "layer widths must be positive".into(),
            });
        }
        for (field, v) in [
            ("feature_dim", self.feature_dim),
            ("level_dim", self.level_dim),
            ("noise_levels", self.noise_levels),
            ("reward_hidden", self.reward_hidden),
            ("critic_fourier", self.critic_fourier),
        ] {
            widths(field, &[v])?;
        }
        widths("psi_hidden", &self.psi_hidden)?;
        widths("score_hidden", &self.score_hidden)?;
        widths("critic_hidden", &self.critic_hidden)?;
        widths("actor_arch", &self.actor_arch)?;
        buffer_size(self.buffer_size, 1, self.batch_size)?;
        if !self.level_dim.is_multiple_of(2) {
            return Err(ConfigError::Invalid {
                field: "level_dim".into(),
                message: "must be even (cosine and sine features)".into(),
            });
        }
        positive("policy_delay", self.policy_delay as f64)?;
        positive("learning_rate", self.learning_rate)?;
        positive("score_learning_rate", self.score_learning_rate)?;
        in_range("gamma", self.gamma, 0.0, 1.0)?;
        fraction("tau", self.tau)?;
        fraction("feature_tau", self.feature_tau)?;
        in_range("reward_coef", self.reward_coef, 0.0, f64::INFINITY)?;
        in_range(
            "target_policy_noise",
            self.target_policy_noise,
            0.0,
            f64::INFINITY,
        )?;
        in_range(
            "target_noise_clip",
            self.target_noise_clip,
            0.0,
            f64::INFINITY,
        )?;
        Ok(())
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

/// A Diff-SR agent for a Box observation and a bounded Box action space.
pub struct DiffSr {
    config: DiffSrConfig,
    info: AgentInfo,
    exploration: Exploration,
    schedule: NoiseSchedule,
    obs_dim: usize,
    act_dim: usize,
    devices: Devices,
    model: ScoreModel,
    model_ema: ScoreModel,
    heads: ActorAndCritics<Actor, FourierCritics, Actor>,
    repr_optimizer: ModuleOptimizer,
    replay: ReplayBuffer,
    rng: Xoshiro256PlusPlus,
    updates: u64,
}

impl DiffSr {
    /// Algorithm id.
    pub const ID: &'static str = "diffsr";
    /// Loss names reported to the metrics.
    pub const LOSSES: [&'static str; 4] = ["score", "reward", "critic", "actor"];

    /// A fresh agent for `env`.
    pub fn new(config: DiffSrConfig, env: &dyn Env, device: &Device) -> Result<Self> {
        let info = AgentInfo::new(Self::ID, env, config.seed);
        Self::build(config, info, device, None)
    }

    fn init_networks(
        config: &DiffSrConfig,
        obs_dim: usize,
        act_dim: usize,
        device: &Device,
    ) -> DiffSrNetworks {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.seed);
        let model = ScoreModel::new(&config.score_model(obs_dim, act_dim), &mut rng, device);
        let actor = Actor {
            net: MlpConfig::new(obs_dim, &config.actor_arch, act_dim, Activation::Relu)
                .init(&mut rng, device),
        };
        let critics = FourierCritics::init(
            2,
            config.feature_dim,
            config.critic_fourier,
            &config.critic_hidden,
            &mut rng,
            device,
        );
        DiffSrNetworks {
            model_ema: model.clone(),
            model,
            actor,
            critics,
        }
    }

    fn build(
        config: DiffSrConfig,
        info: AgentInfo,
        device: &Device,
        networks: Option<DiffSrNetworks>,
    ) -> Result<Self> {
        config.validate()?;
        let (scaler, obs_dim, act_dim) = continuous_spaces(&info)?;
        let devices = Devices::new(device);
        let n = match networks {
            Some(n) => n,
            None => Self::init_networks(&config, obs_dim, act_dim, &devices.autodiff),
        };
        Ok(Self {
            schedule: NoiseSchedule::vp(config.noise_levels),
            model_ema: n.model_ema.valid(),
            model: n.model,
            heads: ActorAndCritics::new(n.actor, n.critics, 1e-8),
            repr_optimizer: FusedAdam::new(1e-8).init(),
            replay: ReplayBuffer::new(
                config.buffer_size,
                obs_dim,
                act_dim,
                config.seed.wrapping_add(1),
            ),
            exploration: Exploration::new(
                scaler,
                &config.action_noise,
                act_dim,
                config.seed.wrapping_add(2),
            ),
            rng: Xoshiro256PlusPlus::seed_from_u64(config.seed.wrapping_add(3)),
            config,
            info,
            obs_dim,
            act_dim,
            devices,
            updates: 0,
        })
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
        &self.heads.critics
    }

    /// The noise schedule.
    pub fn schedule(&self) -> &NoiseSchedule {
        &self.schedule
    }

    /// The replay buffer.
    pub fn replay(&self) -> &ReplayBuffer {
        &self.replay
    }

    /// The actor's scaled action for one observation.
    pub fn policy(&self, observation: &[f32]) -> Result<Vec<f32>> {
        check_observation(observation, self.obs_dim)?;
        let x = self.devices.tensor(observation, self.obs_dim, false);
        Ok(to_vec(self.heads.acting.forward(x)))
    }

    /// `ψ(s, a)` of the EMA representation for one observation and env action.
    pub fn features(&self, observation: &[f32], action: &[f32]) -> Result<Vec<f32>> {
        Ok(to_vec(self.ema_features(observation, action)?))
    }

    fn ema_features(&self, observation: &[f32], action: &[f32]) -> Result<Tensor<2>> {
        check_observation(observation, self.obs_dim)?;
        let x = self.devices.tensor(observation, self.obs_dim, false);
        let a = self
            .devices
            .tensor(&self.exploration.scaler.scale(action), self.act_dim, false);
        Ok(self.model_ema.features(x, a))
    }

    /// The critics' values for one observation and env action.
    pub fn q_values(&self, observation: &[f32], action: &[f32]) -> Result<Vec<f32>> {
        let psi = self.ema_features(observation, action)?;
        Ok(self
            .heads
            .critics
            .valid()
            .forward(psi)
            .into_iter()
            .flat_map(to_vec)
            .collect())
    }

    /// The score objective's inputs for a batch, with one noise level per row drawn uniformly
    /// from the schedule (on the autodiff device).
    pub fn score_batch(&mut self, batch: &ReplayBatch) -> ScoreBatch {
        let b = batch.size;
        let dim = self.config.level_dim;
        let t: Vec<usize> = (0..b)
            .map(|_| self.rng.random_range(0..self.schedule.len()))
            .collect();
        let levels: Vec<f32> = t.iter().map(|&i| self.schedule.levels[i] as f32).collect();
        let features: Vec<f32> = t.iter().flat_map(|&i| level_features(i + 1, dim)).collect();
        let noise = standard_normals(&mut self.rng, b * self.obs_dim);
        ScoreBatch {
            states: self.devices.tensor(&batch.observations, self.obs_dim, true),
            actions: self.devices.tensor(&batch.actions, self.act_dim, true),
            next_states: self
                .devices
                .tensor(&batch.next_observations, self.obs_dim, true),
            rewards: self.devices.tensor(&batch.rewards, 1, true),
            levels: self.devices.tensor(&levels, 1, true),
            level_features: self.devices.tensor(&features, dim, true),
            noise: self.devices.tensor(&noise, self.obs_dim, true),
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
        if self.heads.skip_non_finite
            && !(terms.loss.clone().into_scalar::<f32>() as f64).is_finite()
        {
            return values;
        }
        let grads = GradientsParams::from_grads(terms.loss.backward(), &self.model);
        let model = std::mem::replace(&mut self.model, self.model_ema.clone());
        self.model = self
            .repr_optimizer
            .step(self.config.score_learning_rate, model, grads);
        let ema = std::mem::replace(&mut self.model_ema, self.model.valid());
        self.model_ema = polyak_update(ema, &self.model, self.config.feature_tau);
        values
    }

    /// TD3's step on the EMA representation; returns the losses.
    pub fn actor_critic_step(&mut self, batch: &ReplayBatch) -> Vec<Loss> {
        self.updates += 1;
        let (b, m) = (batch.size, self.act_dim);
        let next_obs = self
            .devices
            .tensor(&batch.next_observations, self.obs_dim, false);
        let smoothing: Vec<f32> = standard_normals(&mut self.rng, b * m)
            .into_iter()
            .map(|e| e * self.config.target_policy_noise as f32)
            .collect();
        let next_action = smoothed_target_action(
            self.heads.actor_target.forward(next_obs.clone()),
            self.devices.tensor(&smoothing, m, false),
            self.config.target_noise_clip,
        );
        let next_q = self
            .heads
            .critics_target
            .forward(self.model_ema.features(next_obs, next_action));
        let y = critic_target(
            self.devices.tensor(&batch.rewards, 1, false),
            self.devices.tensor(&batch.terminated, 1, false),
            next_q,
            self.config.gamma,
        )
        .autodiff();
        let psi = self
            .model_ema
            .features(
                self.devices
                    .tensor(&batch.observations, self.obs_dim, false),
                self.devices.tensor(&batch.actions, m, false),
            )
            .autodiff();
        let critic_loss = critic_regression_loss(self.heads.critics.forward(psi), &y);
        let critic_loss = self
            .heads
            .step_critics(critic_loss, self.config.learning_rate);
        let mut losses = vec![("critic", critic_loss)];

        if self.updates.is_multiple_of(self.config.policy_delay) {
            let obs = self.devices.tensor(&batch.observations, self.obs_dim, true);
            let frozen_model = frozen_autodiff(&self.model_ema);
            let frozen_critics = self.heads.critics.clone().no_grad();
            let psi = frozen_model.features(obs.clone(), self.heads.actor.forward(obs));
            let actor_loss = frozen_critics.nets[0].forward(psi).mean().neg();
            let actor_loss = self.heads.step_actor(actor_loss, self.config.learning_rate);
            losses.push(("actor", actor_loss));
            self.heads.update_targets(self.config.tau);
        }
        self.heads.refresh_acting();
        losses
    }

    fn networks(&self) -> DiffSrNetworks {
        DiffSrNetworks {
            model: self.model.clone(),
            model_ema: frozen_autodiff(&self.model_ema),
            actor: self.heads.actor.clone(),
            critics: self.heads.critics.clone(),
        }
    }

    /// Rebuilds a saved agent.
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        let ckpt = Checkpoint::read(path)?;
        let (info, config): (AgentInfo, DiffSrConfig) = AgentInfo::read(&ckpt, Self::ID)?;
        config.validate()?;
        let autodiff = device.clone().inner().autodiff();
        let skeleton = Self::init_networks(
            &config,
            info.observation_space.flat_dim(),
            info.action_space.flat_dim(),
            &autodiff,
        );
        let networks = ckpt.load_into(skeleton)?;
        Self::build(config, info, device, Some(networks))
    }
}

impl Agent for DiffSr {
    fn info(&self) -> &AgentInfo {
        &self.info
    }

    fn act(&mut self, observation: &[f32], deterministic: bool) -> Result<Action> {
        let scaled = self.policy(observation)?;
        Ok(self.exploration.action(scaled, deterministic))
    }

    fn inspect(&mut self, observation: &[f32]) -> Result<ActInfo> {
        Ok(self.exploration.inspect(&self.policy(observation)?))
    }

    fn explore(&mut self, observation: &[f32]) -> Result<Action> {
        if self.info.steps < self.config.learning_starts {
            check_observation(observation, self.obs_dim)?;
            return Ok(self.exploration.uniform(&mut self.rng));
        }
        self.act(observation, false)
    }

    fn observe(&mut self, e: &Experience<'_>) -> Result<Vec<Loss>> {
        self.exploration
            .record(&mut self.replay, e, self.obs_dim, Self::ID)?;
        self.info.steps += 1;
        if self.info.steps <= self.config.learning_starts {
            return Ok(Vec::new());
        }
        let mut losses = Vec::new();
        let mut batch = None;
        for _ in 0..self.config.repr_updates_per_step {
            let b = self.replay.sample(self.config.batch_size);
            let (score, reward) = self.representation_step(&b);
            losses.extend([("score", score), ("reward", reward)]);
            batch = Some(b);
        }
        let batch = batch.unwrap_or_else(|| self.replay.sample(self.config.batch_size));
        losses.extend(self.actor_critic_step(&batch));
        Ok(losses)
    }

    fn loss_names(&self) -> Vec<&'static str> {
        Self::LOSSES.to_vec()
    }

    fn write_checkpoint(&self, path: &Path, layout: Layout) -> Result<()> {
        let metadata = self.info.metadata(&self.config);
        Ok(checkpoint::write(
            &self.networks(),
            &metadata,
            path,
            layout,
        )?)
    }

    fn skip_non_finite_updates(&mut self) -> Result<()> {
        self.heads.skip_non_finite = true;
        Ok(())
    }

    fn save_training_state(&self, state: &mut TrainingState) -> Result<()> {
        state.put_value("agent.steps", &self.info.steps);
        state.put_value("agent.updates", &self.updates);
        state.put_value("agent.rng", &self.rng);
        state.put_module("model", &self.model)?;
        state.put_module("model_ema", &self.model_ema)?;
        state.put_optimizer("repr_optimizer", &self.repr_optimizer)?;
        self.exploration.save_state(state);
        self.replay.save_state(state, "replay");
        self.heads.save_state(state)
    }

    fn load_training_state(&mut self, state: &TrainingState) -> Result<()> {
        self.info.steps = state.value("agent.steps")?;
        self.updates = state.value("agent.updates")?;
        self.rng = state.value("agent.rng")?;
        self.model = state.module("model", self.model.clone())?;
        self.model_ema = state.module("model_ema", self.model_ema.clone())?;
        self.repr_optimizer = state.optimizer("repr_optimizer", self.repr_optimizer.clone())?;
        self.exploration.load_state(state)?;
        self.replay.load_state(state, "replay")?;
        self.heads.load_state(state)
    }
}
