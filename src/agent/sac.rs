//! Soft Actor-Critic (Haarnoja et al. 2018, with the learned temperature of "Soft Actor-Critic
//! Algorithms and Applications", 2018): off-policy actor-critic for the maximum-entropy
//! objective `E[Σ γᵗ (r_t + α H(π(·|x_t)))]`, as Stable-Baselines3 implements it.
//!
//! ```text
//!   policy:   a = tanh(u),   u = μ_ω(x) + σ_ω(x) ⊙ ε,   ε ~ N(0, I)
//!             log π_ω(a|x) = Σ_j [log N(u_j; μ_j, σ_j²) − log(1 − a_j² + 10⁻⁶)]
//!   critics:  min_θ  Σ_i ½ mean (Q_θi(x, a) − y)²,
//!             y = r + γ (1 − d) (min_i Q_θi⁻(x', a') − α log π_ω(a'|x')),   a' ~ π_ω(·|x')
//!   actor:    min_ω  mean (α log π_ω(ã|x) − min_i Q_θi(x, ã)),   ã ~ π_ω(·|x) reparameterised
//!   α:        min_{log α}  −mean log α · (log π_ω(ã|x) + H̄),   H̄ = −dim A by default
//!   targets:  θ⁻ ← (1 − τ) θ⁻ + τ θ   (critics only: there is no target actor)
//! ```
//!
//! Each gradient step runs, in SB3's order: the temperature step (the α the losses use is the
//! value before it), the critic step, then the actor step against the just-updated critics.
//! `σ_ω(x)` is state-dependent: one MLP outputs `[μ, log σ]`, with `log σ` clamped to
//! `[−20, 2]`. The actor's loss reaches the critics only through a `no_grad` copy, so their
//! parameters get no gradient from it. `d` is 1 only for terminated transitions. Actions live in
//! `[-1, 1]` inside the agent and are scaled to the Box bounds for the env; the first
//! `learning_starts` steps act uniformly, later ones sample the policy; the deterministic action
//! is `tanh(μ_ω(x))`.

use std::path::Path;

use burn::module::{Module, Param};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData, activation::tanh};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use super::actor_critic::{
    ActorAndCritics, Critics, Exploration, NoActorTarget, continuous_spaces,
    critic_regression_loss, critic_target, min_q,
};
use super::off_policy::{Cadence, OffPolicy, OffPolicyLearner};
use super::{ActInfo, AgentInfo, Experience, Loss};
use crate::agent::noise::NoiseConfig;
use crate::buffer::{Devices, ReplayBatch, ReplayBuffer};
use crate::config::hyperparameters;
use crate::config::{ConfigError, Preset, buffer_size, network_size};
use crate::env::{Action, Env, standard_normal, standard_normals};
use crate::error::{Result, check_observation};
use crate::nn::{Activation, FusedAdam, Mlp, MlpConfig, to_vec};
use crate::state::TrainingState;

/// Lower clamp of `log σ` (SB3's `LOG_STD_MIN`).
pub const LOG_STD_MIN: f64 = -20.0;
/// Upper clamp of `log σ` (SB3's `LOG_STD_MAX`).
pub const LOG_STD_MAX: f64 = 2.0;
/// The ε in the tanh correction `log(1 − a² + ε)`, as SB3 (keeps it finite at `|a| = 1`).
pub const TANH_EPSILON: f64 = 1e-6;

hyperparameters! {
    /// SAC hyperparameters. Defaults are Stable-Baselines3's (`ent_coef = "auto"`).
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    pub struct SacConfig {
        /// Seed of initialisation, replay sampling and the policy's noise.
        seed: u64 = 0,
        /// Adam step size of actor, critics and temperature.
        learning_rate: f64 = 3e-4 => [positive],
        /// Adam's ε (PyTorch's 1e-8).
        adam_epsilon: f64 = 1e-8 => [positive],
        /// Replay capacity.
        buffer_size: usize = 1_000_000 => [positive],
        /// Uniform-random steps before learning.
        learning_starts: u64 = 100,
        /// Minibatch size.
        batch_size: usize = 256 => [positive],
        /// Polyak coefficient τ of the target critics.
        tau: f64 = 0.005 => [fraction],
        /// Discount γ.
        gamma: f64 = 0.99 => [in_range(0.0, 1.0)],
        /// Train every this many env steps.
        train_freq: u64 = 1 => [positive],
        /// Gradient steps per training round.
        gradient_steps: usize = 1 => [count],
        /// Polyak-update the target critics every this many gradient steps.
        target_update_interval: u64 = 1 => [positive],
        /// The temperature α at the start (SB3's `"auto"` starts at 1).
        ent_coef_init: f64 = 1.0 => [positive],
        /// Learn α towards the target entropy (`false`: α stays at `ent_coef_init`).
        learn_ent_coef: bool = true,
        /// The target entropy H̄; `None` is `−dim A`.
        target_entropy: Option<f64> = None,
        /// Number of critics (2: the minimum of a pair).
        n_critics: usize = 2 => [in_range(1.0, 8.0)],
        /// Hidden widths of the actor.
        actor_arch: Vec<usize> = vec![256, 256] => [widths],
        /// Hidden widths of each critic.
        critic_arch: Vec<usize> = vec![256, 256] => [widths],
        /// Hidden nonlinearity.
        activation: Activation = Activation::Relu,
    }
}

impl SacConfig {
    /// The `[agent]` table of the embedded preset `sac-<env>`.
    pub fn from_preset(env: &str) -> Result<Self> {
        Ok(Preset::embedded(Sac::ID, env)?.agent_config()?)
    }

    /// Checks value ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_fields()?;
        if let Some(h) = self.target_entropy
            && !h.is_finite()
        {
            return Err(ConfigError::Invalid {
                field: "target_entropy".into(),
                message: format!("must be finite, got {h}"),
            });
        }
        Ok(())
    }

    /// Checks that the networks and replay buffer for these observation and action sizes fit
    /// in memory (sizes may come from a file).
    pub fn check_sizes(&self, obs_dim: usize, act_dim: usize) -> Result<(), ConfigError> {
        network_size("actor_arch", obs_dim, &self.actor_arch, 2 * act_dim)?;
        network_size("critic_arch", obs_dim + act_dim, &self.critic_arch, 1)?;
        buffer_size(self.buffer_size, 2 * obs_dim + act_dim + 3, self.batch_size)
    }

    /// The target entropy H̄ for `act_dim` action components.
    pub fn target_entropy_for(&self, act_dim: usize) -> f64 {
        self.target_entropy.unwrap_or(-(act_dim as f64))
    }
}

/// The squashed Gaussian policy: one MLP `x ↦ [μ_ω(x), log σ_ω(x)]`, then `a = tanh(u)`,
/// `u ~ N(μ, diag σ²)`.
#[derive(Module, Debug)]
pub struct SquashedGaussianActor {
    /// The MLP; its output is `2m` wide, means first.
    pub net: Mlp,
}

impl SquashedGaussianActor {
    /// `μ` and the clamped `log σ`, each `[batch, m]`, for observations `[batch, n]`.
    pub fn distribution(&self, x: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let out = self.net.forward(x);
        let [b, width] = out.dims();
        let m = width / 2;
        let mean = out.clone().slice([0..b, 0..m]);
        let log_std = out.slice([0..b, m..width]).clamp(LOG_STD_MIN, LOG_STD_MAX);
        (mean, log_std)
    }

    /// The deterministic action `tanh(μ_ω(x))`.
    pub fn mode(&self, x: Tensor<2>) -> Tensor<2> {
        tanh(self.distribution(x).0)
    }

    /// A reparameterised sample `a = tanh(μ + σ ⊙ ε)` `[batch, m]` and its `log π(a|x)`
    /// `[batch, 1]`, for the standard-normal draws `noise` `[batch, m]`.
    pub fn sample(&self, x: Tensor<2>, noise: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let (mean, log_std) = self.distribution(x);
        let u = mean + log_std.clone().exp() * noise.clone();
        let action = tanh(u);
        let log_prob = squashed_log_prob(action.clone(), noise, log_std);
        (action, log_prob)
    }
}

/// `log π(a|x)` per row, `[batch, 1]`, of the squashed action `a = tanh(u)` where
/// `u = μ + σ ⊙ ε`: the Gaussian density of `u` (whose standardised value is `ε`) minus the
/// log-Jacobian of `tanh`, `Σ_j log(1 − a_j² + 10⁻⁶)`.
pub fn squashed_log_prob(action: Tensor<2>, noise: Tensor<2>, log_std: Tensor<2>) -> Tensor<2> {
    let m = action.dims()[1];
    let gaussian = (noise.powi_scalar(2).mul_scalar(-0.5) - log_std)
        .sum_dim(1)
        .sub_scalar(m as f64 * 0.5 * std::f64::consts::TAU.ln());
    let log_jacobian = action
        .powi_scalar(2)
        .neg()
        .add_scalar(1.0 + TANH_EPSILON)
        .log()
        .sum_dim(1);
    gaussian - log_jacobian
}

/// The temperature, stored as `log α` (a `[1]` parameter) so that α stays positive.
#[derive(Module, Debug)]
pub struct Temperature {
    /// `log α`.
    pub log_alpha: Param<Tensor<1>>,
}

impl Temperature {
    fn new(alpha: f64, device: &Device) -> Self {
        Self {
            log_alpha: Param::from_tensor(Tensor::from_data(
                TensorData::new(vec![alpha.ln() as f32], [1]),
                device,
            )),
        }
    }

    /// The current α.
    pub fn alpha(&self) -> f64 {
        (self.log_alpha.val().into_scalar::<f32>() as f64).exp()
    }
}

/// A reparameterised sample of the policy on a batch, with the graph back to the actor.
pub struct PolicySample {
    /// The batch's observations `[batch, n]`.
    pub observations: Tensor<2>,
    /// `ã = tanh(μ + σ ⊙ ε)` `[batch, m]`.
    pub actions: Tensor<2>,
    /// `log π(ã|x)` `[batch, 1]`.
    pub log_prob: Tensor<2>,
}

/// The networks a SAC checkpoint holds (`actor.net.layers.*`, `critics.nets.{i}.layers.*`,
/// `temperature.log_alpha`).
#[derive(Module, Debug)]
pub struct SacNetworks {
    /// The policy.
    pub actor: SquashedGaussianActor,
    /// The critics.
    pub critics: Critics,
    /// The temperature.
    pub temperature: Temperature,
}

/// A SAC agent for a bounded Box action space: the [`SacLearner`] on the off-policy runner.
pub type Sac = OffPolicy<SacLearner>;

/// SAC's own part of a [`Sac`] agent: the policy, critics, temperature and the update.
pub struct SacLearner {
    config: SacConfig,
    /// Scaling to the env's bounds and the warm-up's uniform actions (SAC adds no noise of its
    /// own: it samples its policy).
    exploration: Exploration,
    obs_dim: usize,
    act_dim: usize,
    target_entropy: f64,
    devices: Devices,
    /// The policy, its critics and their targets (no actor target: SAC's `a'` is a fresh
    /// sample of the online policy).
    heads: ActorAndCritics<SquashedGaussianActor, Critics, NoActorTarget>,
    temperature: Temperature,
    temperature_optimizer: ModuleOptimizer,
    rng: Xoshiro256PlusPlus,
    updates: u64,
}

impl Sac {
    /// Algorithm id.
    pub const ID: &'static str = "sac";

    /// A fresh agent for `env`, which must have a bounded Box action space.
    pub fn new(config: SacConfig, env: &dyn Env, device: &Device) -> Result<Self> {
        Self::create(Self::ID, config, env, device)
    }

    /// Rebuilds a saved SAC agent.
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        Self::load_as(Self::ID, path, device)
    }
}

impl SacLearner {
    /// Loss names reported to the metrics (`ent_coef` is α after the step).
    pub const LOSSES: [&'static str; 4] = ["critic", "actor", "ent_coef_loss", "ent_coef"];

    fn init_networks(
        config: &SacConfig,
        obs_dim: usize,
        act_dim: usize,
        device: &Device,
    ) -> SacNetworks {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.seed);
        let actor = SquashedGaussianActor {
            net: MlpConfig::new(obs_dim, &config.actor_arch, 2 * act_dim, config.activation)
                .init(&mut rng, device),
        };
        let critics = Critics::init(
            config.n_critics,
            obs_dim + act_dim,
            &config.critic_arch,
            config.activation,
            &mut rng,
            device,
        );
        SacNetworks {
            actor,
            critics,
            temperature: Temperature::new(config.ent_coef_init, device),
        }
    }

    /// The config.
    pub fn config(&self) -> &SacConfig {
        &self.config
    }

    /// The actor.
    pub fn actor(&self) -> &SquashedGaussianActor {
        &self.heads.actor
    }

    /// The critics.
    pub fn critics(&self) -> &Critics {
        &self.heads.critics
    }

    /// The current temperature α.
    pub fn alpha(&self) -> f64 {
        self.temperature.alpha()
    }

    /// The target entropy H̄ the temperature is tuned towards.
    pub fn target_entropy(&self) -> f64 {
        self.target_entropy
    }

    /// Maps an env action to `[-1, 1]` (clipping to the bounds first).
    pub fn scale(&self, action: &[f32]) -> Vec<f32> {
        self.exploration.scaler.scale(action)
    }

    /// The policy's `μ` and clamped `log σ` (before the `tanh`) for one observation.
    pub fn distribution(&self, observation: &[f32]) -> Result<(Vec<f32>, Vec<f32>)> {
        check_observation(observation, self.obs_dim)?;
        let x = self.devices.tensor(observation, self.obs_dim, false);
        let (mean, log_std) = self.heads.acting.distribution(x);
        Ok((to_vec(mean), to_vec(log_std)))
    }

    /// The policy's scaled action in `[-1, 1]` for one observation: `tanh(μ)` if
    /// `deterministic`, else a sample.
    pub fn policy(&mut self, observation: &[f32], deterministic: bool) -> Result<Vec<f32>> {
        let (mean, log_std) = self.distribution(observation)?;
        Ok(mean
            .iter()
            .zip(&log_std)
            .map(|(&mu, &log_std)| {
                let u = if deterministic {
                    mu as f64
                } else {
                    mu as f64 + (log_std as f64).exp() * standard_normal(&mut self.rng)
                };
                u.tanh() as f32
            })
            .collect())
    }

    /// The critics' values `Q_i(x, a)` for one observation and env action.
    pub fn q_values(&self, observation: &[f32], action: &[f32]) -> Result<Vec<f32>> {
        check_observation(observation, self.obs_dim)?;
        let x = self.devices.tensor(observation, self.obs_dim, false);
        let a = self
            .devices
            .tensor(&self.scale(action), self.act_dim, false);
        Ok(self
            .heads
            .critics
            .valid()
            .forward(x, a)
            .into_iter()
            .flat_map(to_vec)
            .collect())
    }

    /// Standard-normal draws `[rows, act_dim]` on the autodiff device if `autodiff`.
    fn noise(&mut self, rows: usize, autodiff: bool) -> Tensor<2> {
        let draws = standard_normals(&mut self.rng, rows * self.act_dim);
        self.devices.tensor(&draws, self.act_dim, autodiff)
    }

    /// A reparameterised policy sample for the batch's observations, on the autodiff graph of
    /// the actor: what the temperature and actor steps of one gradient step share.
    pub fn sample_policy(&mut self, batch: &ReplayBatch) -> PolicySample {
        let observations = self.devices.tensor(&batch.observations, self.obs_dim, true);
        let noise = self.noise(batch.size, true);
        let (actions, log_prob) = self.heads.actor.sample(observations.clone(), noise);
        PolicySample {
            observations,
            actions,
            log_prob,
        }
    }

    /// The temperature step `min −mean log α · (log π(ã|x) + H̄)` on a policy sample; returns
    /// the loss (0 and no step if α is fixed).
    pub fn temperature_step(&mut self, sample: &PolicySample) -> f64 {
        if !self.config.learn_ent_coef {
            return 0.0;
        }
        let excess = sample
            .log_prob
            .clone()
            .detach()
            .add_scalar(self.target_entropy)
            .mean();
        let loss = (self.temperature.log_alpha.val() * excess).neg();
        let value = loss.clone().into_scalar::<f32>() as f64;
        if self.heads.skips(value) {
            return value;
        }
        let grads = GradientsParams::from_grads(loss.backward(), &self.temperature);
        self.temperature = self.temperature_optimizer.step(
            self.config.learning_rate,
            self.temperature.clone(),
            grads,
        );
        value
    }

    /// The critic step with temperature `alpha` on one batch (scaled actions); returns the
    /// loss `Σ_i ½ mean (Q_i(x, u) − y)²`.
    pub fn critic_step(&mut self, batch: &ReplayBatch, alpha: f64) -> f64 {
        let next_obs = self
            .devices
            .tensor(&batch.next_observations, self.obs_dim, false);
        let noise = self.noise(batch.size, false);
        let (next_action, next_log_prob) = self.heads.actor.valid().sample(next_obs.clone(), noise);
        let soft_next_q = self
            .heads
            .critics_target
            .forward(next_obs, next_action)
            .into_iter()
            .map(|q| q - next_log_prob.clone().mul_scalar(alpha))
            .collect();
        let y = critic_target(
            self.devices.tensor(&batch.rewards, 1, false),
            self.devices.tensor(&batch.terminated, 1, false),
            soft_next_q,
            self.config.gamma,
        )
        .autodiff();

        let obs = self.devices.tensor(&batch.observations, self.obs_dim, true);
        let actions = self.devices.tensor(&batch.actions, self.act_dim, true);
        // SB3's ½ Σ_i mean (Q_i − y)² (halving is exact in floating point).
        let loss =
            critic_regression_loss(self.heads.critics.forward(obs, actions), &y).mul_scalar(0.5);
        self.heads.step_critics(loss, self.config.learning_rate)
    }

    /// The actor step with temperature `alpha` on a policy sample `(ã, log π(ã|x))`: minimises
    /// `mean (α log π − min_i Q_i(x, ã))` through a `no_grad` copy of the critics, so only the
    /// actor moves. Returns the loss.
    pub fn actor_step(&mut self, sample: PolicySample, alpha: f64) -> f64 {
        let frozen = self.heads.critics.clone().no_grad();
        let q = min_q(frozen.forward(sample.observations, sample.actions));
        let loss = (sample.log_prob.mul_scalar(alpha) - q).mean();
        self.heads.step_actor(loss, self.config.learning_rate)
    }

    /// One gradient step on a batch: temperature, critics, actor, and every
    /// `target_update_interval` steps the Polyak update of the target critics. Returns the
    /// losses.
    pub fn gradient_step(&mut self, batch: &ReplayBatch) -> Vec<Loss> {
        self.updates += 1;
        let sample = self.sample_policy(batch);
        let alpha = self.alpha();
        let temperature_loss = self.temperature_step(&sample);
        let critic_loss = self.critic_step(batch, alpha);
        let actor_loss = self.actor_step(sample, alpha);
        if self
            .updates
            .is_multiple_of(self.config.target_update_interval)
        {
            self.heads.update_targets(self.config.tau);
        }
        let mut losses = vec![("critic", critic_loss), ("actor", actor_loss)];
        if self.config.learn_ent_coef {
            losses.push(("ent_coef_loss", temperature_loss));
        }
        losses.push(("ent_coef", self.alpha()));
        losses
    }
}

impl OffPolicyLearner for SacLearner {
    type Config = SacConfig;
    type Networks = SacNetworks;
    type Buffer = ReplayBuffer;

    fn seed(config: &SacConfig) -> u64 {
        config.seed
    }

    fn build(
        config: SacConfig,
        info: &AgentInfo,
        device: &Device,
        networks: Option<SacNetworks>,
    ) -> Result<(Self, ReplayBuffer)> {
        config.validate()?;
        let (scaler, obs_dim, act_dim) = continuous_spaces(info)?;
        config.check_sizes(obs_dim, act_dim)?;
        let devices = Devices::new(device);
        let networks = match networks {
            Some(n) => n,
            None => Self::init_networks(&config, obs_dim, act_dim, &devices.autodiff),
        };
        let replay = ReplayBuffer::new(
            config.buffer_size,
            obs_dim,
            act_dim,
            config.seed.wrapping_add(1),
        )
        .with_history_window(info.env.history_window);
        let learner = Self {
            heads: ActorAndCritics::new(networks.actor, networks.critics, config.adam_epsilon),
            temperature: networks.temperature,
            temperature_optimizer: FusedAdam::new(config.adam_epsilon as f32).init(),
            rng: Xoshiro256PlusPlus::seed_from_u64(config.seed.wrapping_add(3)),
            target_entropy: config.target_entropy_for(act_dim),
            exploration: Exploration::new(scaler, &NoiseConfig::None, act_dim, config.seed),
            config,
            obs_dim,
            act_dim,
            devices,
            updates: 0,
        };
        Ok((learner, replay))
    }

    fn skeleton(config: &SacConfig, info: &AgentInfo, autodiff: &Device) -> Result<SacNetworks> {
        config.validate()?;
        let (_, obs_dim, act_dim) = continuous_spaces(info)?;
        config.check_sizes(obs_dim, act_dim)?;
        Ok(Self::init_networks(config, obs_dim, act_dim, autodiff))
    }

    fn config(&self) -> &SacConfig {
        &self.config
    }

    fn networks(&self) -> SacNetworks {
        SacNetworks {
            actor: self.heads.actor.clone(),
            critics: self.heads.critics.clone(),
            temperature: self.temperature.clone(),
        }
    }

    fn cadence(&self) -> Cadence {
        Cadence {
            learning_starts: self.config.learning_starts,
            train_freq: self.config.train_freq,
        }
    }

    fn loss_names(&self) -> Vec<&'static str> {
        Self::LOSSES.to_vec()
    }

    fn act(&mut self, observation: &[f32], deterministic: bool) -> Result<Action> {
        let scaled = self.policy(observation, deterministic)?;
        // `deterministic` here only means "add no exploration noise": SAC's sample is its own.
        Ok(self.exploration.action(scaled, true))
    }

    fn inspect(&mut self, observation: &[f32]) -> Result<ActInfo> {
        let scaled = self.policy(observation, true)?;
        Ok(self.exploration.inspect(&scaled))
    }

    fn warmup_action(&mut self, observation: &[f32]) -> Result<Action> {
        check_observation(observation, self.obs_dim)?;
        Ok(self.exploration.uniform(&mut self.rng))
    }

    fn record(&mut self, replay: &mut ReplayBuffer, e: &Experience<'_>) -> Result<()> {
        self.exploration.record(replay, e, self.obs_dim, Sac::ID)
    }

    /// `gradient_steps` gradient steps, each on a fresh minibatch.
    fn train(&mut self, replay: &mut ReplayBuffer) -> Result<Vec<Loss>> {
        let mut losses = Vec::new();
        for _ in 0..self.config.gradient_steps {
            let batch = replay.sample(self.config.batch_size);
            losses.extend(self.gradient_step(&batch));
        }
        self.heads.refresh_acting();
        Ok(losses)
    }

    fn skip_non_finite_updates(&mut self) {
        self.heads.skip_non_finite = true;
    }

    fn save_state(&self, state: &mut TrainingState) -> Result<()> {
        state.put_value("agent.updates", &self.updates);
        state.put_value("agent.rng", &self.rng);
        state.put_module("temperature", &self.temperature)?;
        state.put_optimizer("temperature_optimizer", &self.temperature_optimizer)?;
        self.heads.save_state(state)
    }

    fn load_state(&mut self, state: &TrainingState, _: &ReplayBuffer) -> Result<()> {
        self.updates = state.value("agent.updates")?;
        self.rng = state.value("agent.rng")?;
        self.temperature = state.module("temperature", self.temperature.clone())?;
        self.temperature_optimizer =
            state.optimizer("temperature_optimizer", self.temperature_optimizer.clone())?;
        self.heads.load_state(state)
    }
}
