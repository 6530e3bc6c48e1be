//! The deterministic actor-critic agent on raw observations that DDPG and TD3 run (see
//! [`ddpg`](crate::agent::ddpg) and [`td3`](crate::agent::td3) for their equations).
//!
//! Per gradient step: the critic regression on `y = r + γ (1 − d) min_i Q_θi⁻(x', a')` with
//! `a' = clip(μ_ω⁻(x') + clip(ε, −c, c), −1, 1)`; every `policy_delay` steps the actor step on
//! `−mean Q_θ1(x, μ_ω(x))` and the Polyak updates of both targets. With one critic, no smoothing
//! (`ε = 0`) and delay 1 this is DDPG; TD3's defaults turn the three options on.

use burn::module::Module;
use burn::tensor::Device;
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use super::features::td3_settings_of;
use super::{
    Actor, ActorAndCritics, Critics, Exploration, continuous_spaces, critic_regression_loss,
    critic_target, smoothed_target_action,
};
use crate::agent::noise::NoiseConfig;
use crate::agent::off_policy::{Cadence, OffPolicy, OffPolicyLearner};
use crate::agent::{ActInfo, AgentInfo, Experience, Loss};
use crate::buffer::{Devices, ReplayBatch, ReplayBuffer};
use crate::config::hyperparameters;
use crate::config::{ConfigError, buffer_size, network_size};
use crate::env::{Action, standard_normal};
use crate::error::{Result, check_observation};
use crate::nn::{Activation, MlpConfig, to_vec};
use crate::state::TrainingState;

hyperparameters! {
    /// Hyperparameters of DDPG and TD3 (one struct: TD3 is DDPG plus three options). The defaults
    /// are Stable-Baselines3's DDPG ones, which TD3 shares but for its three options: one critic,
    /// no delay, no target smoothing.
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct ActorCriticConfig {
        /// Seed of initialisation, exploration noise, replay sampling and smoothing noise.
        seed: u64 = 0,
        /// Adam step size of actor and critics.
        learning_rate: f64 = 1e-3,
        /// Adam's ε (PyTorch's 1e-8).
        adam_epsilon: f64 = 1e-8 => [positive],
        /// Replay capacity.
        buffer_size: usize = 1_000_000 => [positive],
        /// Uniform-random steps before learning.
        learning_starts: u64 = 100,
        /// Minibatch size.
        batch_size: usize = 256 => [positive],
        /// Polyak coefficient τ of the target networks.
        tau: f64 = 0.005,
        /// Discount γ.
        gamma: f64 = 0.99,
        /// Train every this many env steps.
        train_freq: u64 = 1 => [positive],
        /// Gradient steps per training round.
        gradient_steps: usize = 1 => [count],
        /// Exploration noise added to the actor's action.
        action_noise: NoiseConfig = NoiseConfig::None,
        /// Number of critics (1 for DDPG, 2 for TD3's twin critics).
        n_critics: usize = 1 => [in_range(1.0, 8.0)],
        /// Actor and target updates every this many critic updates (TD3: 2).
        policy_delay: u64 = 1,
        /// Standard deviation of the target-policy smoothing noise (TD3: 0.2; 0 disables it).
        target_policy_noise: f64 = 0.0,
        /// Clip of the smoothing noise (TD3: 0.5).
        target_noise_clip: f64 = 0.0,
        /// Hidden widths of the actor.
        actor_arch: Vec<usize> = vec![400, 300] => [widths],
        /// Hidden widths of each critic.
        critic_arch: Vec<usize> = vec![400, 300] => [widths],
        /// Hidden nonlinearity.
        activation: Activation = Activation::Relu,
    }
}

impl ActorCriticConfig {
    /// Checks value ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_fields()?;
        td3_settings_of!(self).validate()?;
        self.action_noise.validate()?;
        Ok(())
    }

    /// Checks that the networks and replay buffer for these observation and action sizes fit
    /// in memory (sizes may come from a file).
    pub fn check_sizes(&self, obs_dim: usize, act_dim: usize) -> Result<(), ConfigError> {
        network_size("actor_arch", obs_dim, &self.actor_arch, 2 * act_dim)?;
        network_size("critic_arch", obs_dim + act_dim, &self.critic_arch, 1)?;
        buffer_size(self.buffer_size, 2 * obs_dim + act_dim + 3, self.batch_size)
    }
}

/// The networks a DDPG/TD3 checkpoint holds (`actor.net.layers.*`, `critics.nets.{i}.layers.*`).
#[derive(Module, Debug)]
pub struct ActorCriticNetworks {
    /// The actor.
    pub actor: Actor,
    /// The critics.
    pub critics: Critics,
}

/// A DDPG or TD3 agent for a Box action space, built by [`Ddpg`](crate::agent::Ddpg),
/// [`Td3`](crate::agent::Td3) or [`ActorCritic::new`] with the algorithm's id: the
/// [`ActorCriticLearner`] on the off-policy runner.
pub type ActorCritic = OffPolicy<ActorCriticLearner>;

/// The DDPG/TD3 part of an [`ActorCritic`] agent: actor, critics, their targets, the
/// exploration noise and the update.
pub struct ActorCriticLearner {
    /// `ddpg` or `td3`, for messages.
    algorithm: &'static str,
    config: ActorCriticConfig,
    exploration: Exploration,
    obs_dim: usize,
    act_dim: usize,
    devices: Devices,
    heads: ActorAndCritics<Actor, Critics, Actor>,
    rng: Xoshiro256PlusPlus,
    updates: u64,
}

impl ActorCriticLearner {
    /// Loss names reported to the metrics.
    pub const LOSSES: [&'static str; 2] = ["critic", "actor"];

    fn init_networks(
        config: &ActorCriticConfig,
        obs_dim: usize,
        act_dim: usize,
        device: &Device,
    ) -> ActorCriticNetworks {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.seed);
        let actor = Actor {
            net: MlpConfig::new(obs_dim, &config.actor_arch, act_dim, config.activation)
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
        ActorCriticNetworks { actor, critics }
    }

    /// The config.
    pub fn config(&self) -> &ActorCriticConfig {
        &self.config
    }

    /// The actor.
    pub fn actor(&self) -> &Actor {
        &self.heads.actor
    }

    /// The critics.
    pub fn critics(&self) -> &Critics {
        &self.heads.critics
    }

    /// Maps a scaled action in `[-1, 1]` to the env's bounds.
    pub fn unscale(&self, scaled: &[f32]) -> Vec<f32> {
        self.exploration.scaler.unscale(scaled)
    }

    /// Maps an env action to `[-1, 1]` (clipping to the bounds first).
    pub fn scale(&self, action: &[f32]) -> Vec<f32> {
        self.exploration.scaler.scale(action)
    }

    /// The actor's scaled action for one observation.
    pub fn policy(&self, observation: &[f32]) -> Result<Vec<f32>> {
        check_observation(observation, self.obs_dim)?;
        let x = self.devices.tensor(observation, self.obs_dim, false);
        Ok(to_vec(self.heads.acting.forward(x)))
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

    /// The critic update on one batch (scaled actions); returns the loss
    /// `Σ_i mean (Q_i(x, u) − y)²`.
    pub fn critic_step(&mut self, batch: &ReplayBatch) -> f64 {
        let b = batch.size;
        let next_obs = self
            .devices
            .tensor(&batch.next_observations, self.obs_dim, false);
        let smoothing: Vec<f32> = if self.config.target_policy_noise > 0.0 {
            (0..b * self.act_dim)
                .map(|_| (self.config.target_policy_noise * standard_normal(&mut self.rng)) as f32)
                .collect()
        } else {
            vec![0.0; b * self.act_dim]
        };
        let next_action = smoothed_target_action(
            self.heads.actor_target.forward(next_obs.clone()),
            self.devices.tensor(&smoothing, self.act_dim, false),
            self.config.target_noise_clip,
        );
        let next_q = self.heads.critics_target.forward(next_obs, next_action);
        let y = critic_target(
            self.devices.tensor(&batch.rewards, 1, false),
            self.devices.tensor(&batch.terminated, 1, false),
            next_q,
            self.config.gamma,
        )
        .autodiff();

        let obs = self.devices.tensor(&batch.observations, self.obs_dim, true);
        let actions = self.devices.tensor(&batch.actions, self.act_dim, true);
        let loss = critic_regression_loss(self.heads.critics.forward(obs, actions), &y);
        self.heads.step_critics(loss, self.config.learning_rate)
    }

    /// The actor update on one batch: minimises `−mean Q_1(x, μ(x))` through a `no_grad`
    /// copy of the critic, so only the actor's parameters move. Returns the loss.
    pub fn actor_step(&mut self, batch: &ReplayBatch) -> f64 {
        let obs = self.devices.tensor(&batch.observations, self.obs_dim, true);
        let frozen = self.heads.critics.clone().no_grad();
        let loss = frozen
            .first(obs.clone(), self.heads.actor.forward(obs))
            .mean()
            .neg();
        self.heads.step_actor(loss, self.config.learning_rate)
    }

    /// One gradient step: the critic update, and every `policy_delay` updates the actor update
    /// and the Polyak target updates. Returns the losses.
    pub fn gradient_step(&mut self, batch: &ReplayBatch) -> Vec<Loss> {
        self.updates += 1;
        let mut losses = vec![("critic", self.critic_step(batch))];
        if self.updates.is_multiple_of(self.config.policy_delay) {
            losses.push(("actor", self.actor_step(batch)));
            self.heads.update_targets(self.config.tau);
        }
        losses
    }
}

impl OffPolicyLearner for ActorCriticLearner {
    type Config = ActorCriticConfig;
    type Networks = ActorCriticNetworks;
    type Buffer = ReplayBuffer;

    fn seed(config: &ActorCriticConfig) -> u64 {
        config.seed
    }

    fn build(
        config: ActorCriticConfig,
        info: &AgentInfo,
        device: &Device,
        networks: Option<ActorCriticNetworks>,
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
        let exploration = Exploration::new(
            scaler,
            &config.action_noise,
            act_dim,
            config.seed.wrapping_add(2),
        );
        let learner = Self {
            heads: ActorAndCritics::new(networks.actor, networks.critics, config.adam_epsilon),
            rng: Xoshiro256PlusPlus::seed_from_u64(config.seed.wrapping_add(3)),
            algorithm: info.algorithm,
            config,
            exploration,
            obs_dim,
            act_dim,
            devices,
            updates: 0,
        };
        Ok((learner, replay))
    }

    fn skeleton(
        config: &ActorCriticConfig,
        info: &AgentInfo,
        autodiff: &Device,
    ) -> Result<ActorCriticNetworks> {
        config.validate()?;
        let (_, obs_dim, act_dim) = continuous_spaces(info)?;
        config.check_sizes(obs_dim, act_dim)?;
        Ok(Self::init_networks(config, obs_dim, act_dim, autodiff))
    }

    fn config(&self) -> &ActorCriticConfig {
        &self.config
    }

    fn networks(&self) -> ActorCriticNetworks {
        ActorCriticNetworks {
            actor: self.heads.actor.clone(),
            critics: self.heads.critics.clone(),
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
        let scaled = self.policy(observation)?;
        Ok(self.exploration.action(scaled, deterministic))
    }

    fn inspect(&mut self, observation: &[f32]) -> Result<ActInfo> {
        Ok(self.exploration.inspect(&self.policy(observation)?))
    }

    fn warmup_action(&mut self, observation: &[f32]) -> Result<Action> {
        check_observation(observation, self.obs_dim)?;
        Ok(self.exploration.uniform(&mut self.rng))
    }

    fn record(&mut self, replay: &mut ReplayBuffer, e: &Experience<'_>) -> Result<()> {
        self.exploration
            .record(replay, e, self.obs_dim, self.algorithm)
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
        self.exploration.save_state(state);
        self.heads.save_state(state)
    }

    fn load_state(&mut self, state: &TrainingState, _: &ReplayBuffer) -> Result<()> {
        self.updates = state.value("agent.updates")?;
        self.rng = state.value("agent.rng")?;
        self.exploration.load_state(state)?;
        self.heads.load_state(state)
    }
}
