//! DDPG (Lillicrap et al. 2015) and the deterministic actor-critic core TD3 shares
//! (see [`td3`](super::td3)).
//!
//! As the robotics lecture puts it: approximate Q-learning for the critic, then a policy that
//! maximises the critic, whose gradient is the chain rule through the critic:
//!
//! ```text
//!   critic:  min_θ  mean_i (Q_θ(x_i, u_i) − y_i)²,
//!            y = r + γ (1 − d) Q_θ⁻(x', μ_ω⁻(x'))
//!   actor:   max_ω  mean_i Q_θ(x_i, μ_ω(x_i)),   ∇_ω = Σ ∂Q_θ(x, a)/∂a · ∂μ_ω(x)/∂ω
//!   targets: θ⁻ ← (1 − τ) θ⁻ + τ θ,   ω⁻ ← (1 − τ) ω⁻ + τ ω
//! ```
//!
//! `d` is 1 only for terminated transitions (Pendulum episodes end by truncation and always
//! bootstrap). Actions live in `[-1, 1]` inside the agent (the actor ends in `tanh`) and are
//! scaled to the Box bounds when sent to the env; exploration adds Gaussian or
//! Ornstein–Uhlenbeck noise and clips to `[-1, 1]`; the first `learning_starts` steps act
//! uniformly. The actor's loss reaches the critic only as a function of its input: the critic is
//! evaluated through a `no_grad` copy, so its parameters get no gradient from it.
//!
//! TD3 adds twin critics (the target takes their minimum), target-policy smoothing noise and a
//! delayed actor/target update; with one critic, no smoothing and delay 1 it is DDPG, so both
//! run this one implementation.

use std::path::Path;

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, activation::tanh};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{Rng, RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use super::{ActInfo, Agent, AgentInfo, Experience, Loss};
use crate::buffer::{Devices, ReplayBatch, ReplayBuffer, Transition};
use crate::checkpoint::{self, Checkpoint, Layout};
use crate::config::{
    ConfigError, Preset, buffer_size, fraction, in_range, merge_onto, network_size, positive,
};
use crate::env::{Action, Env, Space, standard_normal};
use crate::error::{Error, Result, check_observation};
use crate::nn::{Activation, FusedAdam, Mlp, MlpConfig, hard_update, polyak_update, to_vec};
use crate::train::TrainingState;
use crate::train::noise::{ActionNoise, NoiseConfig};

/// Hyperparameters of DDPG and TD3 (one struct: TD3 is DDPG plus three options).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActorCriticConfig {
    /// Seed of initialisation, exploration noise, replay sampling and smoothing noise.
    pub seed: u64,
    /// Adam step size of actor and critics.
    pub learning_rate: f64,
    /// Adam's ε (PyTorch's 1e-8).
    pub adam_epsilon: f64,
    /// Replay capacity.
    pub buffer_size: usize,
    /// Uniform-random steps before learning.
    pub learning_starts: u64,
    /// Minibatch size.
    pub batch_size: usize,
    /// Polyak coefficient τ of the target networks.
    pub tau: f64,
    /// Discount γ.
    pub gamma: f64,
    /// Train every this many env steps.
    pub train_freq: u64,
    /// Gradient steps per training round.
    pub gradient_steps: usize,
    /// Exploration noise added to the actor's action.
    pub action_noise: NoiseConfig,
    /// Number of critics (1 for DDPG, 2 for TD3's twin critics).
    pub n_critics: usize,
    /// Actor and target updates every this many critic updates (TD3: 2).
    pub policy_delay: u64,
    /// Standard deviation of the target-policy smoothing noise (TD3: 0.2; 0 disables it).
    pub target_policy_noise: f64,
    /// Clip of the smoothing noise (TD3: 0.5).
    pub target_noise_clip: f64,
    /// Hidden widths of the actor.
    pub actor_arch: Vec<usize>,
    /// Hidden widths of each critic.
    pub critic_arch: Vec<usize>,
    /// Hidden nonlinearity.
    pub activation: Activation,
}

impl ActorCriticConfig {
    /// DDPG with Stable-Baselines3's defaults.
    pub fn ddpg() -> Self {
        Self {
            seed: 0,
            learning_rate: 1e-3,
            adam_epsilon: 1e-8,
            buffer_size: 1_000_000,
            learning_starts: 100,
            batch_size: 256,
            tau: 0.005,
            gamma: 0.99,
            train_freq: 1,
            gradient_steps: 1,
            action_noise: NoiseConfig::None,
            n_critics: 1,
            policy_delay: 1,
            target_policy_noise: 0.0,
            target_noise_clip: 0.0,
            actor_arch: vec![400, 300],
            critic_arch: vec![400, 300],
            activation: Activation::Relu,
        }
    }

    /// The defaults of algorithm `algo` (`ddpg` or `td3`).
    pub fn defaults(algo: &str) -> Self {
        if algo == super::td3::ID {
            super::td3::defaults()
        } else {
            Self::ddpg()
        }
    }

    /// The `[agent]` table of the embedded preset `<algo>-<env>` over the algorithm's defaults.
    pub fn from_preset(algo: &str, env: &str) -> Result<Self> {
        let preset = Preset::embedded(algo, env)?;
        Ok(merge_onto(
            &Self::defaults(algo),
            &preset.agent,
            &format!("preset {algo}-{env}"),
        )?)
    }

    /// Checks value ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        positive("learning_rate", self.learning_rate)?;
        positive("adam_epsilon", self.adam_epsilon)?;
        positive("buffer_size", self.buffer_size as f64)?;
        positive("batch_size", self.batch_size as f64)?;
        positive("train_freq", self.train_freq as f64)?;
        positive("policy_delay", self.policy_delay as f64)?;
        in_range("n_critics", self.n_critics as f64, 1.0, 8.0)?;
        fraction("tau", self.tau)?;
        in_range("gamma", self.gamma, 0.0, 1.0)?;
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
        if self.actor_arch.contains(&0) || self.critic_arch.contains(&0) {
            return Err(ConfigError::Invalid {
                field: "actor_arch/critic_arch".into(),
                message: "layer widths must be positive".into(),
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
}

/// The deterministic policy `μ_ω(x) = tanh(MLP(x)) ∈ [-1, 1]^m`.
#[derive(Module, Debug)]
pub struct Actor {
    /// The MLP before the `tanh`.
    pub net: Mlp,
}

impl Actor {
    /// Scaled actions `[batch, m]` for features `[batch, n]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        tanh(self.net.forward(x))
    }
}

/// One or more critics `Q_θi(x, a) = MLP_i([x, a])`.
#[derive(Module, Debug)]
pub struct Critics {
    /// One MLP per critic.
    pub nets: Vec<Mlp>,
}

impl Critics {
    /// Each critic's Q-values `[batch, 1]` for features `[batch, n]` and scaled actions
    /// `[batch, m]`.
    pub fn forward(&self, x: Tensor<2>, a: Tensor<2>) -> Vec<Tensor<2>> {
        let input = Tensor::cat(vec![x, a], 1);
        self.nets.iter().map(|q| q.forward(input.clone())).collect()
    }

    /// The first critic only (the actor's objective).
    pub fn first(&self, x: Tensor<2>, a: Tensor<2>) -> Tensor<2> {
        self.nets[0].forward(Tensor::cat(vec![x, a], 1))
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

/// The critic target `y = r + γ (1 − d) min_i Q_θi⁻(x', a')` from each target critic's values at
/// `a'` (`[batch, 1]` each); `d` is 1 only for terminated transitions.
pub fn critic_target(
    rewards: Tensor<2>,
    terminated: Tensor<2>,
    next_q: Vec<Tensor<2>>,
    gamma: f64,
) -> Tensor<2> {
    let min_q = next_q
        .into_iter()
        .reduce(|a, b| a.min_pair(b))
        .expect("at least one critic");
    let not_done = terminated.neg().add_scalar(1.0);
    rewards + min_q * not_done.mul_scalar(gamma)
}

/// TD3's smoothed target action `a' = clip(μ_ω⁻(x') + clip(ε, −c, c), −1, 1)` given the noise
/// draws `ε` (zeros for DDPG).
pub fn smoothed_target_action(
    target_action: Tensor<2>,
    noise: Tensor<2>,
    noise_clip: f64,
) -> Tensor<2> {
    (target_action + noise.clamp(-noise_clip, noise_clip)).clamp(-1.0, 1.0)
}

/// Maps between an env's bounded Box actions and the agent's `[-1, 1]` (SB3's scaling).
#[derive(Clone, Debug, PartialEq)]
pub struct ActionScaler {
    low: Vec<f32>,
    high: Vec<f32>,
}

impl ActionScaler {
    /// For a Box space with finite bounds; anything else is an `UnsupportedSpace` error of
    /// `algorithm`.
    pub fn for_space(algorithm: &str, space: &Space) -> Result<Self> {
        let unsupported = |what: String| Error::UnsupportedSpace {
            algorithm: algorithm.into(),
            what,
        };
        match space.bounds() {
            Some((l, h)) if l.iter().chain(h).all(|v| v.is_finite()) => Ok(Self {
                low: l.to_vec(),
                high: h.to_vec(),
            }),
            Some(_) => Err(unsupported("an unbounded Box action space".into())),
            None => Err(unsupported(format!("the discrete action space {space}"))),
        }
    }

    /// `[-1, 1]` → env bounds.
    pub fn unscale(&self, scaled: &[f32]) -> Vec<f32> {
        scaled
            .iter()
            .zip(self.low.iter().zip(&self.high))
            .map(|(a, (lo, hi))| lo + 0.5 * (a + 1.0) * (hi - lo))
            .collect()
    }

    /// Env action (clipped to the bounds first) → `[-1, 1]`.
    pub fn scale(&self, action: &[f32]) -> Vec<f32> {
        action
            .iter()
            .zip(self.low.iter().zip(&self.high))
            .map(|(a, (lo, hi))| 2.0 * (a.clamp(*lo, *hi) - lo) / (hi - lo) - 1.0)
            .collect()
    }
}

/// Checks that `info`'s agent has a bounded Box action space and a Box observation space (an
/// `UnsupportedSpace` error otherwise); returns the action scaler and the observation and
/// action widths. Shared by the continuous-control agents on a replay buffer.
pub fn continuous_spaces(info: &AgentInfo) -> Result<(ActionScaler, usize, usize)> {
    let scaler = ActionScaler::for_space(info.algorithm, &info.action_space)?;
    if info.observation_space.is_discrete() {
        return Err(Error::UnsupportedSpace {
            algorithm: info.algorithm.into(),
            what: format!("the discrete observation space {}", info.observation_space),
        });
    }
    Ok((
        scaler,
        info.observation_space.flat_dim(),
        info.action_space.flat_dim(),
    ))
}

/// How a deterministic continuous-action agent explores and acts: uniform random actions
/// during the warm-up, then the policy's action in `[-1, 1]` plus Gaussian or
/// Ornstein–Uhlenbeck noise, clipped to `[-1, 1]`, and scaled to the env's bounds. Shared by
/// DDPG/TD3, μLV-Rep and Diff-SR.
#[derive(Clone, Debug)]
pub struct Exploration {
    /// Env bounds ↔ `[-1, 1]`.
    pub scaler: ActionScaler,
    noise: ActionNoise,
    act_dim: usize,
}

impl Exploration {
    /// For actions of `act_dim` components with `noise` seeded by `seed`.
    pub fn new(scaler: ActionScaler, noise: &NoiseConfig, act_dim: usize, seed: u64) -> Self {
        Self {
            scaler,
            noise: ActionNoise::new(noise, act_dim, seed),
            act_dim,
        }
    }

    /// The env action for the policy's scaled action, with exploration noise unless
    /// `deterministic`.
    pub fn action(&mut self, mut scaled: Vec<f32>, deterministic: bool) -> Action {
        if !deterministic {
            for (a, n) in scaled.iter_mut().zip(self.noise.sample(self.act_dim)) {
                *a = (*a + n as f32).clamp(-1.0, 1.0);
            }
        }
        Action::Continuous(self.scaler.unscale(&scaled))
    }

    /// A uniformly random env action (the warm-up), drawn from `rng`.
    pub fn uniform(&self, rng: &mut impl Rng) -> Action {
        let scaled: Vec<f32> = (0..self.act_dim)
            .map(|_| rng.random_range(-1.0..=1.0))
            .collect();
        Action::Continuous(self.scaler.unscale(&scaled))
    }

    /// What `inspect` reports for the policy's scaled action.
    pub fn inspect(&self, scaled: &[f32]) -> ActInfo {
        let action = self.scaler.unscale(scaled);
        ActInfo {
            mean: Some(action.clone()),
            action,
            q_values: None,
        }
    }

    /// Restarts temporally correlated noise at an episode's end.
    pub fn end_episode(&mut self) {
        self.noise.reset();
    }

    /// Adds the noise process (its random stream and, for Ornstein–Uhlenbeck, its state).
    pub fn save_state(&self, state: &mut TrainingState) {
        state.put_value("exploration.noise", &self.noise);
    }

    /// Restores what [`save_state`](Self::save_state) wrote.
    pub fn load_state(&mut self, state: &TrainingState) -> Result<()> {
        self.noise = state.value("exploration.noise")?;
        Ok(())
    }

    /// Checks a transition of `algorithm`'s agent (a continuous action, observations of
    /// `obs_dim` finite numbers), stores it in `replay` with its action scaled to `[-1, 1]`,
    /// and restarts the noise if the episode ended.
    pub fn record(
        &mut self,
        replay: &mut ReplayBuffer,
        e: &Experience<'_>,
        obs_dim: usize,
        algorithm: &str,
    ) -> Result<()> {
        let Action::Continuous(action) = e.action else {
            return Err(Error::UnsupportedSpace {
                algorithm: algorithm.into(),
                what: "a discrete action".into(),
            });
        };
        check_observation(e.observation, obs_dim)?;
        check_observation(e.next_observation, obs_dim)?;
        replay.push(Transition {
            observation: e.observation,
            action: &self.scaler.scale(action),
            reward: e.reward as f32,
            next_observation: e.next_observation,
            terminated: e.terminated,
            truncated: e.truncated,
        });
        if e.terminated || e.truncated {
            self.end_episode();
        }
        Ok(())
    }
}

/// The trained networks of a deterministic actor-critic agent over critics of any form `C`:
/// the actor, its Polyak target and the no-autodiff copy that acts, the critics and their
/// targets, and one Adam optimiser each. DDPG/TD3, μLV-Rep and Diff-SR differ only in what
/// their critics read, so they share these steps.
pub struct ActorAndCritics<C: Module> {
    /// The actor being trained.
    pub actor: Actor,
    /// Its Polyak target.
    pub actor_target: Actor,
    /// A copy of the actor off the autodiff graph, refreshed after updates, for acting.
    pub acting: Actor,
    /// The critics being trained.
    pub critics: C,
    /// Their Polyak targets.
    pub critics_target: C,
    actor_optimizer: ModuleOptimizer,
    critic_optimizer: ModuleOptimizer,
    /// Leave the networks alone when a loss is not finite (`--on-nan continue`).
    pub skip_non_finite: bool,
}

impl<C: Module> ActorAndCritics<C> {
    /// Targets start as copies; the optimisers are Adam with `epsilon`.
    pub fn new(actor: Actor, critics: C, epsilon: f64) -> Self {
        let adam = FusedAdam::new(epsilon as f32);
        Self {
            actor_target: hard_update(&actor),
            acting: actor.valid(),
            actor,
            critics_target: hard_update(&critics),
            critics,
            actor_optimizer: adam.init(),
            critic_optimizer: adam.init(),
            skip_non_finite: false,
        }
    }

    /// One Adam step of the critics on `loss`; returns its value.
    pub fn step_critics(&mut self, loss: Tensor<1>, learning_rate: f64) -> f64 {
        let value = loss.clone().into_scalar::<f32>() as f64;
        if self.skip_non_finite && !value.is_finite() {
            return value;
        }
        let grads = GradientsParams::from_grads(loss.backward(), &self.critics);
        let critics = std::mem::replace(&mut self.critics, self.critics_target.clone());
        self.critics = self.critic_optimizer.step(learning_rate, critics, grads);
        value
    }

    /// One Adam step of the actor on `loss` (only the actor's parameters move); returns its
    /// value.
    pub fn step_actor(&mut self, loss: Tensor<1>, learning_rate: f64) -> f64 {
        let value = loss.clone().into_scalar::<f32>() as f64;
        if self.skip_non_finite && !value.is_finite() {
            return value;
        }
        let grads = GradientsParams::from_grads(loss.backward(), &self.actor);
        let actor = std::mem::replace(&mut self.actor, self.actor_target.clone());
        self.actor = self.actor_optimizer.step(learning_rate, actor, grads);
        value
    }

    /// The Polyak updates `θ⁻ ← (1 − τ) θ⁻ + τ θ` of both targets.
    pub fn update_targets(&mut self, tau: f64) {
        let critics_target = std::mem::replace(&mut self.critics_target, self.critics.valid());
        self.critics_target = polyak_update(critics_target, &self.critics, tau);
        let actor_target = std::mem::replace(&mut self.actor_target, self.acting.clone());
        self.actor_target = polyak_update(actor_target, &self.actor, tau);
    }

    /// Refreshes the acting copy after the actor moved.
    pub fn refresh_acting(&mut self) {
        self.acting = self.actor.valid();
    }

    /// Adds the actor, critics, both targets and both optimisers' moments.
    pub fn save_state(&self, state: &mut TrainingState) -> Result<()> {
        state.put_module("actor", &self.actor)?;
        state.put_module("actor_target", &self.actor_target)?;
        state.put_module("critics", &self.critics)?;
        state.put_module("critics_target", &self.critics_target)?;
        state.put_optimizer("actor_optimizer", &self.actor_optimizer)?;
        state.put_optimizer("critic_optimizer", &self.critic_optimizer)
    }

    /// Restores what [`save_state`](Self::save_state) wrote, into heads of the same
    /// architecture.
    pub fn load_state(&mut self, state: &TrainingState) -> Result<()> {
        self.actor = state.module("actor", self.actor.clone())?;
        self.actor_target = state.module("actor_target", self.actor_target.clone())?;
        self.critics = state.module("critics", self.critics.clone())?;
        self.critics_target = state.module("critics_target", self.critics_target.clone())?;
        self.actor_optimizer = state.optimizer("actor_optimizer", self.actor_optimizer.clone())?;
        self.critic_optimizer =
            state.optimizer("critic_optimizer", self.critic_optimizer.clone())?;
        self.refresh_acting();
        Ok(())
    }
}

/// The critics' regression loss `Σ_i mean (Q_i − y)²`.
pub fn critic_regression_loss(q: Vec<Tensor<2>>, y: &Tensor<2>) -> Tensor<1> {
    q.into_iter()
        .map(|q| (q - y.clone()).powi_scalar(2).mean())
        .reduce(|a, b| a + b)
        .expect("at least one critic")
}

/// A DDPG or TD3 agent for a Box action space.
pub struct ActorCritic {
    config: ActorCriticConfig,
    info: AgentInfo,
    exploration: Exploration,
    obs_dim: usize,
    act_dim: usize,
    devices: Devices,
    heads: ActorAndCritics<Critics>,
    replay: ReplayBuffer,
    rng: Xoshiro256PlusPlus,
    updates: u64,
}

impl ActorCritic {
    /// Loss names reported to the metrics.
    pub const LOSSES: [&'static str; 2] = ["critic", "actor"];

    /// A fresh agent running `algorithm` (`"ddpg"` or `"td3"`) for `env`, which must have a
    /// bounded Box action space.
    pub fn new(
        algorithm: &str,
        config: ActorCriticConfig,
        env: &dyn Env,
        device: &Device,
    ) -> Result<Self> {
        let info = AgentInfo::new(Self::algorithm_id(algorithm), env, config.seed);
        Self::build(config, info, device, None)
    }

    /// `"td3"` for TD3, `"ddpg"` for anything else.
    fn algorithm_id(algorithm: &str) -> &'static str {
        match algorithm {
            super::td3::ID => super::td3::ID,
            _ => Ddpg::ID,
        }
    }

    fn build(
        config: ActorCriticConfig,
        info: AgentInfo,
        device: &Device,
        networks: Option<ActorCriticNetworks>,
    ) -> Result<Self> {
        config.validate()?;
        let (scaler, obs_dim, act_dim) = continuous_spaces(&info)?;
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
        );
        let exploration = Exploration::new(
            scaler,
            &config.action_noise,
            act_dim,
            config.seed.wrapping_add(2),
        );
        Ok(Self {
            heads: ActorAndCritics::new(networks.actor, networks.critics, config.adam_epsilon),
            rng: Xoshiro256PlusPlus::seed_from_u64(config.seed.wrapping_add(3)),
            config,
            info,
            exploration,
            obs_dim,
            act_dim,
            devices,
            replay,
            updates: 0,
        })
    }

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
        let critic_config =
            MlpConfig::new(obs_dim + act_dim, &config.critic_arch, 1, config.activation);
        let critics = Critics {
            nets: (0..config.n_critics)
                .map(|_| critic_config.init(&mut rng, device))
                .collect(),
        };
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

    /// The replay buffer.
    pub fn replay(&self) -> &ReplayBuffer {
        &self.replay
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

    fn networks(&self) -> ActorCriticNetworks {
        ActorCriticNetworks {
            actor: self.heads.actor.clone(),
            critics: self.heads.critics.clone(),
        }
    }

    /// Rebuilds a saved DDPG or TD3 agent (`algorithm` must match the file).
    pub fn load(algorithm: &str, path: &Path, device: &Device) -> Result<Self> {
        let ckpt = Checkpoint::read(path)?;
        let (info, config): (AgentInfo, ActorCriticConfig) =
            AgentInfo::read(&ckpt, Self::algorithm_id(algorithm))?;
        config.validate()?;
        let autodiff = device.clone().inner().autodiff();
        let (obs_dim, act_dim) = (
            info.observation_space.flat_dim(),
            info.action_space.flat_dim(),
        );
        config.check_sizes(obs_dim, act_dim)?;
        let skeleton = Self::init_networks(&config, obs_dim, act_dim, &autodiff);
        let networks = ckpt.load_into(skeleton)?;
        Self::build(config, info, device, Some(networks))
    }
}

/// DDPG's algorithm id and constructors.
pub struct Ddpg;

impl Ddpg {
    /// Algorithm id.
    pub const ID: &'static str = "ddpg";

    /// A DDPG agent.
    pub fn agent(config: ActorCriticConfig, env: &dyn Env, device: &Device) -> Result<ActorCritic> {
        ActorCritic::new(Self::ID, config, env, device)
    }

    /// Loads a DDPG checkpoint.
    pub fn load(path: &Path, device: &Device) -> Result<ActorCritic> {
        ActorCritic::load(Self::ID, path, device)
    }
}

impl Agent for ActorCritic {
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
            .record(&mut self.replay, e, self.obs_dim, self.info.algorithm)?;
        self.info.steps += 1;
        let mut losses = Vec::new();
        if self.info.steps.is_multiple_of(self.config.train_freq)
            && self.info.steps > self.config.learning_starts
        {
            for _ in 0..self.config.gradient_steps {
                let batch = self.replay.sample(self.config.batch_size);
                losses.extend(self.gradient_step(&batch));
            }
            self.heads.refresh_acting();
        }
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
        self.exploration.save_state(state);
        self.replay.save_state(state, "replay");
        self.heads.save_state(state)
    }

    fn load_training_state(&mut self, state: &TrainingState) -> Result<()> {
        self.info.steps = state.value("agent.steps")?;
        self.updates = state.value("agent.updates")?;
        self.rng = state.value("agent.rng")?;
        self.exploration.load_state(state)?;
        self.replay.load_state(state, "replay")?;
        self.heads.load_state(state)
    }
}
