//! SPEDE (Ren, Zhang, Szepesvári & Dai 2022, "A Free Lunch from the Noise: Provable and
//! Practical Exploration for Representation Learning"): for Gaussian-noise dynamics
//! `s' = f(s, a) + ε`, the random-Fourier features of the learned model's prediction are a
//! linear-MDP representation ([`repr::dynamics`](crate::repr::dynamics)), `Q` is linear in them,
//! and exploration is Thompson sampling from the posterior of the linear weights:
//!
//! ```text
//!   model:      min_{f,r̂}  (1/(Bn)) Σ ‖f̃(s, a) − s̃'‖² + c_r (1/B) Σ (r̂(s, a) − r)²  (regression)
//!   features:   ψ(s, a) = [cos(Ωᵀ f̃(s, a)), sin(Ωᵀ f̃(s, a)), r̂(s, a)],  Ω ~ N(0, σ⁻² I) fixed
//!   critics:    Q_i(s, a) = w_iᵀ ψ̄(s, a) + c_i          (ψ̄: the model's EMA copy)
//!               y = r + γ (1 − d) min_i Q_i⁻(s', a'),    a' = TD3's smoothed μ_ω⁻(s')
//!   actor:      min_ω −mean Q_1(s, μ_ω(s))               (delayed; through ψ̄ and f̃)
//!   posterior:  w ~ N(ŵ, β² Λ⁻¹),  Λ = λ I + Σ_{replay} ψ̄ ψ̄ᵀ
//!   acting:     once per episode draw ξ ~ N(0, β² Λ⁻¹); each step take the best of the actor's
//!               action and `candidates − 1` uniform ones under Q_1 + ξᵀψ̄, plus the action noise
//! ```
//!
//! `ŵ` is the first critic's weights as TD trains them (the ridge fit's mean, by gradient
//! steps); `Λ` is the precision of that regression, kept as the UCB bonus keeps `Σ`
//! ([`repr::ucb`](crate::repr::ucb): rank-one updates, rebuilt from the current features every
//! `ucb.rebuild_every` updates). The lecture's Thompson sampling draws the dynamics `f` per
//! episode; the issue asks for the linear weights (linear Thompson sampling on `Q`), which
//! needs no posterior over a neural `f`. The draw acts only on the choice of action, not on the
//! values backed up; the UCB bonus of the TD target (`ucb.alpha > 0`), on the same `Λ`, is
//! backed up (docs/spede.md compares them on MountainCarContinuous).
//!
//! The critic and actor never move the model: it learns from its own regression only.

use std::path::Path;

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::{Device, Tensor};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use super::actor_critic::features::{
    FeatureTd3, Features, Td3Settings, UcbConfig, feature_td3_hyperparameters, td3_settings_of,
};
use super::actor_critic::{Actor, FeatureCritics, LinearCritics, continuous_spaces};
use crate::agent::off_policy::{Cadence, OffPolicy, OffPolicyLearner};
use crate::agent::{ActInfo, AgentInfo, Experience, Loss};
use crate::buffer::{Devices, ReplayBatch, ReplayBuffer};
use crate::config::hyperparameters;
use crate::config::{ConfigError, Preset, buffer_size, count, in_range, widths};
use crate::env::{Action, Env, Space, standard_normal};
use crate::error::{Error, Result, check_observation};
use crate::nn::{Activation, FusedAdam, MlpConfig, frozen_autodiff, to_vec};
use crate::repr::dynamics::{RffDynamics, RffDynamicsConfig, box_standardisation, column_moments};
use crate::state::TrainingState;

hyperparameters! {
    /// Thompson sampling of the linear critic's weights (the `thompson` table).
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    pub struct ThompsonConfig {
        /// Posterior scale β of `ξ ~ N(0, β² Λ⁻¹)` (0: off — act by the actor and the noise).
        scale: f64 = 1.0,
        /// Actions compared under the sampled `Q` each step: the actor's and `candidates − 1`
        /// uniform ones.
        candidates: usize = 32,
    }
}

feature_td3_hyperparameters! {
    /// SPEDE's hyperparameters; the defaults are the Pendulum-v1 preset's.
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    pub struct SpedeConfig {
        /// Seed of every random stream.
        seed: u64 = 0,
        /// Random frequencies `m` (features `2m + 1`).
        num_frequencies: usize = 256,
        /// Kernel bandwidth σ in standardised state units.
        bandwidth: f64 = 0.5 => [positive],
        /// Hidden widths of the dynamics network and of the reward head.
        model_hidden: Vec<usize> = vec![256, 256] => [widths],
        /// Weight `c_r` of the reward error in the model loss.
        reward_coef: f64 = 1.0 => [in_range(0.0, f64::INFINITY)],
        /// Adam step size of the model.
        model_learning_rate: f64 = 1e-3 => [positive],
        /// Model steps per env step.
        model_updates_per_step: usize = 1 => [repeats],
        /// EMA coefficient of the model copy the critics read.
        feature_tau: f64 = 0.005 => [fraction],
        /// Thompson sampling.
        thompson: ThompsonConfig = ThompsonConfig::default(),
        /// `Λ`'s ridge λ and refresh schedule, and the optional UCB bonus in the TD target.
        ucb: UcbConfig = UcbConfig::default(),
    }
}

impl SpedeConfig {
    /// The `[agent]` table of the embedded preset `spede-<env>`.
    pub fn from_preset(env: &str) -> Result<Self> {
        Ok(Preset::embedded(Spede::ID, env)?.agent_config()?)
    }

    /// Checks value ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_fields()?;
        self.ucb.validate()?;
        self.action_noise.validate()?;
        widths("num_frequencies", &[self.num_frequencies])?;
        buffer_size(self.buffer_size, 1, self.batch_size)?;
        count("thompson.candidates", self.thompson.candidates)?;
        in_range("thompson.scale", self.thompson.scale, 0.0, 1e9)?;
        self.td3().validate()
    }

    /// TD3's settings.
    pub fn td3(&self) -> Td3Settings {
        td3_settings_of!(self)
    }

    /// The model's sizes for a state of `state_dim` and actions of `action_dim`.
    pub fn model(&self, state_dim: usize, action_dim: usize) -> RffDynamicsConfig {
        RffDynamicsConfig {
            state_dim,
            action_dim,
            hidden: self.model_hidden.clone(),
            num_frequencies: self.num_frequencies,
            bandwidth: self.bandwidth,
            activation: Activation::Elu,
        }
    }
}

impl Features for RffDynamics {
    fn features(&self, states: Tensor<2>, actions: Tensor<2>) -> Tensor<2> {
        RffDynamics::features(self, states, actions)
    }
}

/// The networks a SPEDE checkpoint holds.
#[derive(Module, Debug)]
pub struct SpedeNetworks {
    /// The dynamics model, reward head and random features.
    pub model: RffDynamics,
    /// Its EMA copy, which the actor and critics read.
    pub model_ema: RffDynamics,
    /// The actor on the state.
    pub actor: Actor,
    /// The linear critics on `ψ̄(s, a)`.
    pub critics: LinearCritics,
}

/// The values of one model step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModelLosses {
    /// The dynamics regression `L_f`.
    pub dynamics: f64,
    /// The reward error `L_r`.
    pub reward: f64,
}

/// A SPEDE agent for a Box observation and a bounded Box action space:
/// `Spede::new(SpedeConfig::from_preset("Pendulum-v1")?, &env, &device)`; the
/// [`SpedeLearner`] on the off-policy runner.
pub type Spede = OffPolicy<SpedeLearner>;

/// SPEDE's own part of a [`Spede`] agent: the dynamics model, its EMA copy, Thompson
/// sampling and the TD3 core.
pub struct SpedeLearner {
    config: SpedeConfig,
    /// The env's observation space (its bounds standardise the model's input).
    observation_space: Space,
    model: RffDynamics,
    model_ema: RffDynamics,
    model_optimizer: ModuleOptimizer,
    core: FeatureTd3<LinearCritics>,
    /// This episode's posterior draw `ξ` (`None`: draw at the next exploring step).
    draw: Option<Vec<f32>>,
    /// Thompson sampling's stream (draws and candidate actions).
    thompson_rng: Xoshiro256PlusPlus,
    /// Whether the standardisation still has components to take from the replay.
    standardise_from_data: bool,
}

impl Spede {
    /// Algorithm id.
    pub const ID: &'static str = "spede";

    /// A fresh agent for `env`.
    pub fn new(config: SpedeConfig, env: &dyn Env, device: &Device) -> Result<Self> {
        Self::create(Self::ID, config, env, device)
    }

    /// Rebuilds a saved agent (a file of another algorithm is an error).
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        Self::load_as(Self::ID, path, device)
    }
}

impl SpedeLearner {
    /// The standardisation of the observation Box: bounded components by their bounds, the
    /// others `(0, 1)` until the replay's warm-up gives their moments.
    fn standardisation(space: &Space) -> (Vec<f32>, Vec<f32>, bool) {
        let Space::Box { low, high, .. } = space else {
            return (Vec::new(), Vec::new(), false);
        };
        let per_component = box_standardisation(low, high);
        let from_data = per_component.iter().any(Option::is_none);
        let (center, scale) = per_component
            .iter()
            .map(|c| c.unwrap_or((0.0, 1.0)))
            .unzip();
        (center, scale, from_data)
    }

    fn init_networks(
        config: &SpedeConfig,
        info: &AgentInfo,
        device: &Device,
    ) -> (SpedeNetworks, bool) {
        let (obs_dim, act_dim) = (
            info.observation_space.flat_dim(),
            info.action_space.flat_dim(),
        );
        let (center, scale, from_data) = Self::standardisation(&info.observation_space);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.seed);
        let model_config = config.model(obs_dim, act_dim);
        let model = RffDynamics::new(&model_config, &center, &scale, &mut rng, device);
        let actor = Actor {
            net: MlpConfig::new(obs_dim, &config.actor_arch, act_dim, Activation::Relu)
                .init(&mut rng, device),
        };
        let critics = LinearCritics::init(2, model_config.feature_dim(), &mut rng, device);
        let networks = SpedeNetworks {
            model_ema: model.clone(),
            model,
            actor,
            critics,
        };
        (networks, from_data)
    }

    /// The config.
    pub fn config(&self) -> &SpedeConfig {
        &self.config
    }

    /// The model being trained.
    pub fn model(&self) -> &RffDynamics {
        &self.model
    }

    /// Its EMA copy, which the critics and the actor's loss read.
    pub fn model_ema(&self) -> &RffDynamics {
        &self.model_ema
    }

    /// The critics.
    pub fn critics(&self) -> &LinearCritics {
        &self.core.heads.critics
    }

    /// `Λ = λ I + Σ ψ̄ψ̄ᵀ` and its inverse, as of the last update.
    pub fn precision(&self) -> &crate::repr::ucb::UcbBonus {
        self.core
            .optimism
            .precision()
            .expect("SPEDE always tracks its features")
    }

    /// This episode's posterior draw `ξ`, if one has been made.
    pub fn posterior_draw(&self) -> Option<&[f32]> {
        self.draw.as_deref()
    }

    /// The actor's scaled action for one observation.
    pub fn policy(&self, observation: &[f32]) -> Result<Vec<f32>> {
        self.core.policy(observation)
    }

    /// `ψ̄(s, a)` of the EMA model for one observation and env action.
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

    /// The UCB bonus of one observation and env action (`None` unless `ucb.alpha > 0`).
    pub fn exploration_bonus(&self, observation: &[f32], action: &[f32]) -> Result<Option<f64>> {
        self.core
            .exploration_bonus(&self.model_ema, observation, action)
    }

    /// The model's losses on a batch (autodiff): `L_f`, `L_r` and `L_f + c_r L_r`.
    pub fn model_loss(&self, batch: &ReplayBatch) -> (Tensor<1>, Tensor<1>, Tensor<1>) {
        let (d, n, m) = (&self.core.devices, self.core.obs_dim, self.core.act_dim);
        let (dynamics, reward) = self.model.losses(
            d.tensor(&batch.observations, n, true),
            d.tensor(&batch.actions, m, true),
            d.tensor(&batch.next_observations, n, true),
            d.tensor(&batch.rewards, 1, true),
        );
        let total = dynamics.clone() + reward.clone().mul_scalar(self.config.reward_coef);
        (dynamics, reward, total)
    }

    /// One Adam step of the model on a batch, then the EMA update of its copy.
    pub fn model_step(&mut self, batch: &ReplayBatch) -> ModelLosses {
        let (dynamics, reward, total) = self.model_loss(batch);
        let values = ModelLosses {
            dynamics: dynamics.into_scalar::<f32>() as f64,
            reward: reward.into_scalar::<f32>() as f64,
        };
        self.core.representation_step(
            &mut self.model,
            &mut self.model_ema,
            &mut self.model_optimizer,
            total,
            self.config.model_learning_rate,
            self.config.feature_tau,
        );
        values
    }

    /// TD3's step on the EMA features (the posterior's `Λ` over `replay`); returns the
    /// losses.
    pub fn actor_critic_step(
        &mut self,
        replay: &ReplayBuffer,
        batch: &ReplayBatch,
    ) -> Result<Vec<Loss>> {
        self.core
            .step(replay, &self.model_ema, batch, &self.config.td3())
    }

    /// Standardises the unbounded observation components by the replay's moments (once, at
    /// the first update).
    fn standardise_unbounded(&mut self, replay: &ReplayBuffer) {
        let n = self.core.obs_dim;
        let all: Vec<usize> = (0..replay.len()).collect();
        let rows = replay.gather(&all);
        let (mean, std) = column_moments(&rows.observations, n);
        let (mut center, mut scale, _) = Self::standardisation(&self.observation_space);
        let bounded = match &self.observation_space {
            Space::Box { low, high, .. } => box_standardisation(low, high),
            _ => Vec::new(),
        };
        for (i, b) in bounded.iter().enumerate() {
            if b.is_none() {
                center[i] = mean[i];
                scale[i] = std[i];
            }
        }
        self.model.set_standardisation(&center, &scale);
        self.model_ema.set_standardisation(&center, &scale);
        self.model_ema = self.model_ema.valid();
        self.standardise_from_data = false;
    }

    /// A fresh posterior draw `ξ = β L⁻ᵀ g` (`Λ = L Lᵀ`, `g ~ N(0, I)`): covariance `β² Λ⁻¹`.
    fn draw_posterior(&mut self) -> Result<Vec<f32>> {
        let precision = self.precision();
        let normals: Vec<f64> = (0..precision.dim())
            .map(|_| standard_normal(&mut self.thompson_rng))
            .collect();
        let xi = self
            .precision()
            .posterior_draw(&normals)
            .map_err(Error::Kernel)?;
        Ok(xi
            .iter()
            .map(|&v| (v * self.config.thompson.scale) as f32)
            .collect())
    }

    /// The scaled action with the largest sampled value `Q_1 + ξᵀψ̄` among the actor's and
    /// `candidates − 1` uniform ones.
    fn thompson_action(&mut self, observation: &[f32], xi: &[f32]) -> Result<Vec<f32>> {
        let (n, m) = (self.core.obs_dim, self.core.act_dim);
        let k = self.config.thompson.candidates;
        let mut actions = self.core.policy(observation)?;
        actions.extend((0..(k - 1) * m).map(|_| self.thompson_rng.random_range(-1.0f32..=1.0)));
        let observations: Vec<f32> = (0..k).flat_map(|_| observation.iter().copied()).collect();
        let d = &self.core.devices;
        let psi = self.model_ema.features(
            d.tensor(&observations, n, false),
            d.tensor(&actions, m, false),
        );
        let xi = d.tensor(xi, 1, false);
        let sampled = self.core.heads.critics.valid().first(psi.clone()) + psi.matmul(xi);
        let values = to_vec(sampled);
        let best = values
            .iter()
            .enumerate()
            .fold(0, |best, (i, v)| if *v > values[best] { i } else { best });
        Ok(actions[best * m..(best + 1) * m].to_vec())
    }
}

impl OffPolicyLearner for SpedeLearner {
    type Config = SpedeConfig;
    type Networks = SpedeNetworks;
    type Buffer = ReplayBuffer;

    fn seed(config: &SpedeConfig) -> u64 {
        config.seed
    }

    fn build(
        config: SpedeConfig,
        info: &AgentInfo,
        device: &Device,
        networks: Option<SpedeNetworks>,
    ) -> Result<(Self, ReplayBuffer)> {
        config.validate()?;
        continuous_spaces(info)?;
        let devices = Devices::new(device);
        let (fresh, from_data) = Self::init_networks(&config, info, &devices.autodiff);
        // A model saved after the first update carries its standardisation; one saved during
        // the warm-up still takes the unbounded components from data.
        let standardised = networks.is_some() && info.steps > config.learning_starts;
        let n = networks.unwrap_or(fresh);
        let feature_dim = 2 * config.num_frequencies + 1;
        let (mut core, replay) = FeatureTd3::new(
            info,
            n.actor,
            n.critics,
            config.buffer_size,
            &config.action_noise,
            config.seed,
            devices,
            &config.ucb,
            feature_dim,
        )?;
        core.track_features(feature_dim)?;
        let learner = Self {
            observation_space: info.observation_space.clone(),
            model_ema: n.model_ema.valid(),
            model: n.model,
            model_optimizer: FusedAdam::new(1e-8).init(),
            core,
            draw: None,
            thompson_rng: Xoshiro256PlusPlus::seed_from_u64(config.seed.wrapping_add(4)),
            standardise_from_data: from_data && !standardised,
            config,
        };
        Ok((learner, replay))
    }

    fn skeleton(
        config: &SpedeConfig,
        info: &AgentInfo,
        autodiff: &Device,
    ) -> Result<SpedeNetworks> {
        config.validate()?;
        continuous_spaces(info)?;
        Ok(Self::init_networks(config, info, autodiff).0)
    }

    fn config(&self) -> &SpedeConfig {
        &self.config
    }

    fn networks(&self) -> SpedeNetworks {
        SpedeNetworks {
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
            .loss_names(&["dynamics", "reward", "critic", "actor"])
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

    /// Thompson sampling: the action with the largest `Q` under this episode's posterior
    /// draw (or the noisy actor when `thompson.scale = 0`).
    fn explore_action(&mut self, observation: &[f32]) -> Result<Action> {
        if self.config.thompson.scale == 0.0 {
            return self.core.act(observation, false);
        }
        check_observation(observation, self.core.obs_dim)?;
        let xi = match self.draw.take() {
            Some(xi) => xi,
            None => self.draw_posterior()?,
        };
        let scaled = self.thompson_action(observation, &xi)?;
        self.draw = Some(xi);
        Ok(self.core.exploration.action(scaled, false))
    }

    fn record(&mut self, replay: &mut ReplayBuffer, e: &Experience<'_>) -> Result<()> {
        self.core.record(replay, e, Spede::ID)
    }

    fn after_step(&mut self, _: u64, e: &Experience<'_>) {
        if e.terminated || e.truncated {
            // Thompson sampling: one posterior draw per episode.
            self.draw = None;
        }
    }

    /// `model_updates_per_step` model steps, each on a fresh batch, then TD3's step on the
    /// last of them (the first round standardises the unbounded inputs by the replay).
    fn train(&mut self, replay: &mut ReplayBuffer) -> Result<Vec<Loss>> {
        if self.standardise_from_data {
            self.standardise_unbounded(replay);
        }
        let mut losses = Vec::new();
        let mut batch = None;
        for _ in 0..self.config.model_updates_per_step {
            let b = replay.sample(self.config.batch_size);
            let values = self.model_step(&b);
            losses.extend([("dynamics", values.dynamics), ("reward", values.reward)]);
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
        state.put_value("agent.thompson_draw", &self.draw);
        state.put_value("agent.thompson_rng", &self.thompson_rng);
        state.put_value("agent.standardise_from_data", &self.standardise_from_data);
        state.put_module("model", &self.model)?;
        state.put_module("model_ema", &self.model_ema)?;
        state.put_optimizer("model_optimizer", &self.model_optimizer)?;
        self.core.save_state(state)
    }

    fn load_state(&mut self, state: &TrainingState, _: &ReplayBuffer) -> Result<()> {
        let draw: Option<Vec<f32>> = state.value("agent.thompson_draw")?;
        if let Some(xi) = &draw
            && xi.len() != 2 * self.config.num_frequencies + 1
        {
            return Err(Error::Config(ConfigError::Invalid {
                field: "agent.thompson_draw".into(),
                message: format!(
                    "{} values in the saved posterior draw, the features have {}",
                    xi.len(),
                    2 * self.config.num_frequencies + 1
                ),
            }));
        }
        self.draw = draw;
        self.thompson_rng = state.value("agent.thompson_rng")?;
        self.standardise_from_data = state.value("agent.standardise_from_data")?;
        self.model = state.module("model", self.model.clone())?;
        self.model_ema = state.module("model_ema", self.model_ema.clone())?;
        self.model_optimizer = state.optimizer("model_optimizer", self.model_optimizer.clone())?;
        self.core.load_state(state)
    }
}
