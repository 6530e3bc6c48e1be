//! TD3 on a learned factored representation `T(s' | s, a) = φ(s, a)ᵀ μ(s')`
//! ([`repr::bilinear`](crate::repr::bilinear)): the agent CTRL-SR and SPEDER share, which differ
//! only in the [`BilinearObjective`] that fits `φ, μ` (see [`ctrlsr`](crate::agent::ctrlsr) and
//! [`speder`](crate::agent::speder) for their equations).
//!
//! Each env step after the warm-up:
//!
//! ```text
//!   representation:  min_{φ,μ,θ_r}  L_obj(Φ, M) + c_r · mean (φ(s,a)ᵀθ_r − r)²     (replay batch)
//!   EMA copy:        φ̄ ← (1 − τ_φ) φ̄ + τ_φ φ
//!   critics:         Q_i(s, a) = w_i([sin, cos](W_i LayerNorm(φ̄(s, a))))
//!                    y = r + γ (1 − d) min_i Q_i⁻(φ̄(s', a')),   a' = TD3's smoothed μ_ω⁻(s')
//!   actor (delayed): min_ω −mean Q_1(φ̄(s, μ_ω(s)))
//! ```
//!
//! As for Diff-SR (the TD3 part is [`FeatureTd3`], which both run): the critics read the **EMA**
//! features `φ̄`, which follow the online `φ` by EMA (the authors' CTRL code reads a copy of the
//! current `φ` instead), and **no critic or actor
//! gradient reaches `φ`** — it learns from its own objective and the reward head only. The actor
//! reaches the action through frozen copies of `φ̄` and the first critic.

use std::marker::PhantomData;
use std::path::Path;

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::{Device, Tensor};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use super::features::{
    FeatureTd3, Features, HeadSizes, Td3Settings, UcbConfig, feature_td3_hyperparameters,
    td3_settings_of,
};
use super::{Actor, FourierCritics, continuous_spaces};
use crate::agent::off_policy::{Cadence, OffPolicy, OffPolicyLearner};
use crate::agent::{ActInfo, AgentInfo, Experience, Loss};
use crate::buffer::{Devices, ReplayBatch, ReplayBuffer};
use crate::config::{ConfigError, Preset, buffer_size};
use crate::env::{Action, Env};
use crate::error::Result;
use crate::nn::{Activation, FusedAdam, frozen_autodiff, to_vec};
use crate::repr::bilinear::{BilinearModel, BilinearModelConfig};
use crate::state::TrainingState;

/// The loss that fits `φ` and `μ` on a batch: what distinguishes CTRL-SR from SPEDER.
pub trait BilinearObjective: Send + Sync + 'static {
    /// Algorithm id (CLI, checkpoints, presets).
    const ID: &'static str;
    /// Name of the objective's value in the metrics.
    const LOSS: &'static str;
    /// The objective (`[1]`, to minimise) for `Φ = [φ(s_i, a_i)]` and `M = [μ(s'_i)]`
    /// (`[B, d]` each, row `i` one transition).
    fn loss(phi: Tensor<2>, mu: Tensor<2>) -> Tensor<1>;
}

feature_td3_hyperparameters! {
    /// Hyperparameters of CTRL-SR and SPEDER. The defaults are the Pendulum-v1 presets' values.
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    pub struct BilinearConfig {
        /// Seed of every random stream.
        seed: u64 = 0,
        /// Feature dimension d of `φ` and `μ`.
        feature_dim: usize = 64 => [width],
        /// Hidden widths of the `φ(s, a)` network.
        phi_hidden: Vec<usize> = vec![128, 128] => [widths],
        /// Hidden widths of the `μ(s')` network.
        mu_hidden: Vec<usize> = vec![128, 128] => [widths],
        /// Weight `c_r` of the reward error in the representation loss.
        reward_coef: f64 = 0.1 => [in_range(0.0, f64::INFINITY)],
        /// Adam step size of the representation.
        repr_learning_rate: f64 = 3e-4 => [positive],
        /// Representation steps per env step.
        repr_updates_per_step: usize = 1 => [repeats],
        /// EMA coefficient `τ_φ` of the feature copy the critics read.
        feature_tau: f64 = 0.005 => [fraction],
        /// Fourier width of each critic (`W ∈ R^{fourier × d}`).
        critic_fourier: usize = 128 => [width],
        /// Hidden widths of each critic's head `w` after the Fourier features (`[]`: linear).
        critic_hidden: Vec<usize> = vec![128] => [widths],
        /// The UCB exploration bonus in the TD target (`ucb = { alpha = … }`; off by default, and
        /// then not written, so configs and checkpoints without it read as before).
        #[serde(skip_serializing_if = "UcbConfig::is_default")]
        ucb: UcbConfig = UcbConfig::default(),
    }
}

impl BilinearConfig {
    /// The `[agent]` table of the embedded preset `<algo>-<env>` (`algo`: `ctrlsr` or `speder`).
    pub fn from_preset(algo: &str, env: &str) -> Result<Self> {
        Ok(Preset::embedded(algo, env)?.agent_config()?)
    }

    /// Checks value ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_fields()?;
        self.ucb.validate()?;
        self.action_noise.validate()?;
        buffer_size(self.buffer_size, 1, self.batch_size)?;
        if self.batch_size < 2 {
            return Err(ConfigError::Invalid {
                field: "batch_size".into(),
                message: format!(
                    "{} is too small: the objective needs another row's next state (at least 2)",
                    self.batch_size
                ),
            });
        }
        self.td3().validate()
    }

    /// TD3's settings.
    pub fn td3(&self) -> Td3Settings {
        td3_settings_of!(self)
    }

    /// The representation's sizes for a state of `state_dim` and actions of `action_dim`.
    pub fn model(&self, state_dim: usize, action_dim: usize) -> BilinearModelConfig {
        BilinearModelConfig {
            state_dim,
            action_dim,
            feature_dim: self.feature_dim,
            phi_hidden: self.phi_hidden.clone(),
            mu_hidden: self.mu_hidden.clone(),
            activation: Activation::Elu,
        }
    }
}

impl Features for BilinearModel {
    fn features(&self, states: Tensor<2>, actions: Tensor<2>) -> Tensor<2> {
        BilinearModel::features(self, states, actions)
    }
}

/// The networks a CTRL-SR or SPEDER checkpoint holds.
#[derive(Module, Debug)]
pub struct BilinearNetworks {
    /// The representation `φ, μ, θ_r`.
    pub model: BilinearModel,
    /// Its EMA copy, which the actor and critics read.
    pub model_ema: BilinearModel,
    /// The actor on the state.
    pub actor: Actor,
    /// The critics on `φ̄(s, a)`.
    pub critics: FourierCritics,
}

/// The values of one representation step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReprLosses {
    /// The objective `L_obj(Φ, M)`.
    pub objective: f64,
    /// The reward head's mean squared error.
    pub reward: f64,
}

/// TD3 on the features of a [`BilinearModel`] fitted by the objective `O`, for a Box
/// observation and a bounded Box action space: the [`BilinearLearner`] on the off-policy
/// runner.
pub type BilinearTd3<O> = OffPolicy<BilinearLearner<O>>;

/// The learner of a [`BilinearTd3`] agent: the representation, its EMA copy and the TD3 core.
pub struct BilinearLearner<O: BilinearObjective> {
    config: BilinearConfig,
    model: BilinearModel,
    model_ema: BilinearModel,
    repr_optimizer: ModuleOptimizer,
    core: FeatureTd3,
    objective: PhantomData<O>,
}

impl<O: BilinearObjective> BilinearTd3<O> {
    /// Algorithm id.
    pub const ID: &'static str = O::ID;

    /// The `[agent]` table of the embedded preset `<id>-<env>` (`CtrlSr::preset("Pendulum-v1")`).
    pub fn preset(env: &str) -> Result<BilinearConfig> {
        BilinearConfig::from_preset(O::ID, env)
    }

    /// A fresh agent for `env`.
    pub fn new(config: BilinearConfig, env: &dyn Env, device: &Device) -> Result<Self> {
        Self::create(O::ID, config, env, device)
    }

    /// Rebuilds a saved agent (a file of another algorithm is an error).
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        Self::load_as(O::ID, path, device)
    }
}

impl<O: BilinearObjective> BilinearLearner<O> {
    fn init_networks(
        config: &BilinearConfig,
        obs_dim: usize,
        act_dim: usize,
        device: &Device,
    ) -> BilinearNetworks {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.seed);
        let model = BilinearModel::new(&config.model(obs_dim, act_dim), &mut rng, device);
        let (actor, critics) = HeadSizes {
            obs_dim,
            act_dim,
            actor_arch: &config.actor_arch,
            feature_dim: config.feature_dim,
            critic_fourier: config.critic_fourier,
            critic_hidden: &config.critic_hidden,
        }
        .init(&mut rng, device);
        BilinearNetworks {
            model_ema: model.clone(),
            model,
            actor,
            critics,
        }
    }

    /// The config.
    pub fn config(&self) -> &BilinearConfig {
        &self.config
    }

    /// The representation being trained.
    pub fn model(&self) -> &BilinearModel {
        &self.model
    }

    /// Its EMA copy, which the critics and the actor's loss read.
    pub fn model_ema(&self) -> &BilinearModel {
        &self.model_ema
    }

    /// The critics.
    pub fn critics(&self) -> &FourierCritics {
        &self.core.heads.critics
    }

    /// The actor's scaled action for one observation.
    pub fn policy(&self, observation: &[f32]) -> Result<Vec<f32>> {
        self.core.policy(observation)
    }

    /// `φ̄(s, a)` of the EMA representation for one observation and env action.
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

    /// The UCB bonus `α sqrt(φ̄ᵀ Σ⁻¹ φ̄)` of one observation and env action as of the last
    /// update (`None` when the bonus is off).
    pub fn exploration_bonus(&self, observation: &[f32], action: &[f32]) -> Result<Option<f64>> {
        self.core
            .exploration_bonus(&self.model_ema, observation, action)
    }

    /// The representation's loss on a batch (on the autodiff device): the objective, the reward
    /// error, and `objective + reward_coef · reward` to minimise.
    pub fn representation_loss(&self, batch: &ReplayBatch) -> (Tensor<1>, Tensor<1>, Tensor<1>) {
        let (d, n, m) = (&self.core.devices, self.core.obs_dim, self.core.act_dim);
        let phi = self.model.features(
            d.tensor(&batch.observations, n, true),
            d.tensor(&batch.actions, m, true),
        );
        let mu = self
            .model
            .next_features(d.tensor(&batch.next_observations, n, true));
        let objective = O::loss(phi.clone(), mu);
        let reward = self
            .model
            .reward_error(phi, d.tensor(&batch.rewards, 1, true));
        let total = objective.clone() + reward.clone().mul_scalar(self.config.reward_coef);
        (objective, reward, total)
    }

    /// One Adam step of the representation on a batch, then the EMA update of its copy.
    pub fn representation_step(&mut self, batch: &ReplayBatch) -> ReprLosses {
        let (objective, reward, total) = self.representation_loss(batch);
        let values = ReprLosses {
            objective: objective.into_scalar::<f32>() as f64,
            reward: reward.into_scalar::<f32>() as f64,
        };
        self.core.representation_step(
            &mut self.model,
            &mut self.model_ema,
            &mut self.repr_optimizer,
            total,
            self.config.repr_learning_rate,
            self.config.feature_tau,
        );
        values
    }

    /// TD3's step on the EMA features (the bonus's `Σ` over `replay`); returns the losses.
    pub fn actor_critic_step(
        &mut self,
        replay: &ReplayBuffer,
        batch: &ReplayBatch,
    ) -> Result<Vec<Loss>> {
        self.core
            .step(replay, &self.model_ema, batch, &self.config.td3())
    }
}

impl<O: BilinearObjective> OffPolicyLearner for BilinearLearner<O> {
    type Config = BilinearConfig;
    type Networks = BilinearNetworks;
    type Buffer = ReplayBuffer;

    fn seed(config: &BilinearConfig) -> u64 {
        config.seed
    }

    fn build(
        config: BilinearConfig,
        info: &AgentInfo,
        device: &Device,
        networks: Option<BilinearNetworks>,
    ) -> Result<(Self, ReplayBuffer)> {
        config.validate()?;
        let devices = Devices::new(device);
        let n = match networks {
            Some(n) => n,
            None => Self::skeleton(&config, info, &devices.autodiff)?,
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
            model_ema: n.model_ema.valid(),
            model: n.model,
            repr_optimizer: FusedAdam::new(1e-8).init(),
            core,
            config,
            objective: PhantomData,
        };
        Ok((learner, replay))
    }

    fn skeleton(
        config: &BilinearConfig,
        info: &AgentInfo,
        autodiff: &Device,
    ) -> Result<BilinearNetworks> {
        config.validate()?;
        let (_, obs_dim, act_dim) = continuous_spaces(info)?;
        Ok(Self::init_networks(config, obs_dim, act_dim, autodiff))
    }

    fn config(&self) -> &BilinearConfig {
        &self.config
    }

    fn networks(&self) -> BilinearNetworks {
        BilinearNetworks {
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
        self.core
            .loss_names(&[O::LOSS, "reward", "critic", "actor"])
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
        self.core.record(replay, e, O::ID)
    }

    /// `repr_updates_per_step` representation steps, each on a fresh batch, then TD3's step
    /// on the last of them.
    fn train(&mut self, replay: &mut ReplayBuffer) -> Result<Vec<Loss>> {
        let mut losses = Vec::new();
        let mut batch = None;
        for _ in 0..self.config.repr_updates_per_step {
            let b = replay.sample(self.config.batch_size);
            let values = self.representation_step(&b);
            losses.extend([(O::LOSS, values.objective), ("reward", values.reward)]);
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
