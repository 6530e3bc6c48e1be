//! Deep Q-Network (Mnih et al. 2015), as the robotics lecture states it: approximate
//! Q-learning with a replay buffer (decorrelated samples) and a second, target Q-network
//! (suppresses oscillation).
//!
//! Each gradient step samples a minibatch `(x, u, r, x', d)` uniformly from the replay buffer
//! and minimises `L(θ) = mean ℓ(Q_θ(x, u) − y)` with the target
//!
//! ```text
//!   y = r + γ (1 − d) max_u' Q_θ⁻(x', u')                    (DQN)
//!   y = r + γ (1 − d) Q_θ⁻(x', argmax_u' Q_θ(x', u'))        (Double DQN, van Hasselt 2016)
//! ```
//!
//! where `d` is 1 only for *terminated* transitions: a time-limit truncation still bootstraps.
//! `ℓ` is the Huber loss (SB3's default) or the square; gradients are clipped to a global norm.
//! The target network `θ⁻` is refreshed every `target_update_interval` env steps, by a hard copy
//! (`tau = 1`) or Polyak averaging `θ⁻ ← (1 − τ)θ⁻ + τθ`. Exploration is ε-greedy with ε moved
//! linearly from `exploration_initial_eps` to `exploration_final_eps` over the first
//! `exploration_fraction` of training; the first `learning_starts` steps act uniformly.
//!
//! With `recurrent`, a GRU ([`WindowGru`]) reads the observation as a history window of
//! `window_len` tokens and the MLP reads its last state: the recurrent baseline of the memory
//! tasks, on the same windows as μLV-Rep's transformer.

use std::path::Path;

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use super::off_policy::{Cadence, OffPolicy, OffPolicyLearner};
use super::{ActInfo, AgentInfo, Experience, Loss, ObservationEncoder};
use crate::agent::LinearSchedule;
use crate::buffer::{Devices, ReplayBatch, ReplayBuffer, Transition, int_column};
use crate::config::hyperparameters;
use crate::config::{ConfigError, Preset, buffer_size, network_size, positive};
use crate::env::{Action, Env, Space};
use crate::error::{Error, Result};
use crate::nn::{
    Activation, FusedAdam, Mlp, MlpConfig, WindowGru, build_seeded, clip_grad_norm, hard_update,
    polyak_update, to_vec,
};
pub use crate::nn::{TdLoss, td_loss};
use crate::state::TrainingState;

hyperparameters! {
    /// DQN hyperparameters. Defaults are Stable-Baselines3's.
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    pub struct DqnConfig {
        /// Seed of the network initialisation, exploration and replay sampling.
        seed: u64 = 0,
        /// Adam step size.
        learning_rate: f64 = 1e-4 => [positive],
        /// Adam's ε (PyTorch's default 1e-8; Burn's own default is 1e-5).
        adam_epsilon: f64 = 1e-8 => [positive],
        /// Replay capacity in transitions.
        buffer_size: usize = 1_000_000 => [positive],
        /// Env steps of uniform-random acting before learning starts.
        learning_starts: u64 = 100,
        /// Minibatch size.
        batch_size: usize = 32 => [positive],
        /// Target update coefficient: 1 for a hard copy, < 1 for Polyak averaging.
        tau: f64 = 1.0 => [fraction],
        /// Discount γ.
        gamma: f64 = 0.99 => [in_range(0.0, 1.0)],
        /// Train every this many env steps.
        train_freq: u64 = 4 => [positive],
        /// Gradient steps per training round.
        gradient_steps: usize = 1 => [count],
        /// Update the target network every this many env steps.
        target_update_interval: u64 = 10_000 => [positive],
        /// Fraction of training over which ε decays.
        exploration_fraction: f64 = 0.1 => [in_range(0.0, 1.0)],
        /// ε at the start.
        exploration_initial_eps: f64 = 1.0 => [in_range(0.0, 1.0)],
        /// ε after the decay.
        exploration_final_eps: f64 = 0.05 => [in_range(0.0, 1.0)],
        /// Global gradient-norm clip (0 disables it).
        max_grad_norm: f64 = 10.0 => [in_range(0.0, f64::INFINITY)],
        /// Double DQN targets.
        double_dqn: bool = false,
        /// TD loss.
        loss: TdLoss = TdLoss::Huber,
        /// Hidden layer widths of the Q-network.
        net_arch: Vec<usize> = vec![64, 64] => [widths],
        /// Hidden nonlinearity.
        activation: Activation = Activation::Relu,
        /// A GRU over history windows in front of the MLP (the memory tasks' recurrent
        /// baseline); the env is wrapped in a `HistoryWindow` of `window_len` steps.
        #[serde(skip_serializing_if = "Option::is_none")]
        recurrent: Option<RecurrentConfig> = None,
    }
}

/// The GRU front of a recurrent DQN ([`WindowGru`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecurrentConfig {
    /// Window length L (tokens the GRU reads).
    pub window_len: usize,
    /// GRU hidden units (the MLP's input).
    pub hidden: usize,
}

impl DqnConfig {
    /// The `[agent]` table of the embedded preset `dqn-<env>`.
    pub fn from_preset(env: &str) -> Result<Self> {
        Ok(Preset::embedded(Dqn::ID, env)?.agent_config()?)
    }

    /// Checks value ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_fields()?;
        if let Some(r) = &self.recurrent {
            positive("recurrent.window_len", r.window_len as f64)?;
            positive("recurrent.hidden", r.hidden as f64)?;
        }
        Ok(())
    }

    /// Checks that the Q-network and replay buffer for these input and action counts fit in
    /// memory (sizes may come from a file).
    pub fn check_sizes(&self, input: usize, n_actions: usize) -> Result<(), ConfigError> {
        let mlp_input = match &self.recurrent {
            Some(r) => {
                // The GRU's three gates: [token + hidden + 1] → hidden each.
                let token = input / r.window_len.max(1);
                network_size("recurrent.hidden", token + r.hidden + 1, &[], 3 * r.hidden)?;
                r.hidden
            }
            None => input,
        };
        network_size("net_arch", mlp_input, &self.net_arch, n_actions)?;
        buffer_size(self.buffer_size, 2 * input + 4, self.batch_size)
    }
}

/// The networks a DQN checkpoint holds (tensor names `q_net.layers.{i}.{weight,bias}`, and
/// `recurrent.gru.…` with a GRU front).
#[derive(Module, Debug)]
pub struct QNetworks {
    /// The Q-network's MLP `x ↦ Q_θ(x, ·)` (on the GRU's state when there is one).
    pub q_net: Mlp,
    /// The GRU over history windows, if the config has one.
    pub recurrent: Option<WindowGru>,
}

impl QNetworks {
    /// `Q(x, ·)` `[batch, actions]` for encoded observations (windows) `[batch, input]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        match &self.recurrent {
            Some(gru) => self.q_net.forward(gru.forward(x)),
            None => self.q_net.forward(x),
        }
    }
}

/// The value of the next state, `[batch, 1]`, from Q-values of the next observations under
/// the target network (`[batch, actions]`): `max_u' Q_θ⁻(x', u')`, or with Double DQN
/// `Q_θ⁻(x', argmax_u' Q_θ(x', u'))` given the online network's Q-values.
pub fn next_state_value(next_q_target: Tensor<2>, next_q_online: Option<Tensor<2>>) -> Tensor<2> {
    match next_q_online {
        Some(online) => next_q_target.gather(1, online.argmax(1)),
        None => next_q_target.max_dim(1),
    }
}

/// The TD target `y = r + γ (1 − d) V(x')`, all `[batch, 1]`; `d` is 1 only for terminated
/// transitions.
pub fn td_target(
    rewards: Tensor<2>,
    terminated: Tensor<2>,
    next_value: Tensor<2>,
    gamma: f64,
) -> Tensor<2> {
    let not_done = terminated.neg().add_scalar(1.0);
    rewards + next_value * not_done.mul_scalar(gamma)
}

/// Batches whose target-network values one worker message carries: large enough for
/// efficient GEMMs, small enough that the first gradient step starts early.
const TARGET_CHUNK: usize = 8;

/// `max_u' Q_θ⁻(x', u')` for each of `batches`, in one forward pass per chunk.
fn target_values(
    target: &QNetworks,
    batches: &[ReplayBatch],
    obs_dim: usize,
    device: &Device,
) -> Vec<Vec<f32>> {
    let rows: usize = batches.iter().map(|b| b.size).sum();
    let mut next_obs = Vec::with_capacity(rows * obs_dim);
    for b in batches {
        next_obs.extend_from_slice(&b.next_observations);
    }
    let x = Tensor::<2>::from_data(TensorData::new(next_obs, [rows, obs_dim]), device);
    let values = to_vec(next_state_value(target.forward(x), None));
    let mut out = Vec::with_capacity(batches.len());
    let mut start = 0;
    for b in batches {
        out.push(values[start..start + b.size].to_vec());
        start += b.size;
    }
    out
}

/// A DQN agent for a `Discrete` action space: the [`DqnLearner`] on the off-policy runner.
pub type Dqn = OffPolicy<DqnLearner>;

/// DQN's own part of a [`Dqn`] agent: the online, target and acting Q-networks, Adam, ε-greedy
/// exploration, and the update.
pub struct DqnLearner {
    config: DqnConfig,
    action_space: Space,
    encoder: ObservationEncoder,
    n_actions: usize,
    devices: Devices,
    q_net: QNetworks,
    target: QNetworks,
    acting: QNetworks,
    optimizer: ModuleOptimizer,
    rng: Xoshiro256PlusPlus,
    schedule: LinearSchedule,
    progress: DqnProgress,
    skip_non_finite: bool,
}

/// DQN's counters and random stream in the training state.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct DqnProgress {
    /// The env step at which the run ends (ε's schedule is a fraction of it).
    total_steps: u64,
    /// The current ε.
    epsilon: f64,
}

impl Dqn {
    /// Algorithm id.
    pub const ID: &'static str = "dqn";

    /// A fresh agent for `env` (which must have a `Discrete` action space). `device` is a
    /// plain (non-autodiff) device, e.g. `Backend::Flex.device()`.
    pub fn new(config: DqnConfig, env: &dyn Env, device: &Device) -> Result<Self> {
        Self::create(Self::ID, config, env, device)
    }

    /// A fresh agent for `env` whose online and target networks start as `q_net` instead of
    /// a seeded initialisation (e.g. weights written by another library, to compare updates
    /// from the same start; `tests/suite/dqn_parity.rs` starts from Stable-Baselines3's). `q_net`
    /// must be on `device`'s autodiff device and match the config's `net_arch` and the env's
    /// spaces.
    pub fn with_q_network(
        config: DqnConfig,
        env: &dyn Env,
        device: &Device,
        q_net: Mlp,
    ) -> Result<Self> {
        let info = AgentInfo::new(Self::ID, env, config.seed)?;
        let expected = DqnLearner::network_config(
            &config,
            ObservationEncoder::new(&info.observation_space).dim(),
            DqnLearner::n_actions(&info.action_space)?,
        );
        let widths: Vec<usize> = q_net.layers.iter().map(|l| l.weight.dims()[1]).collect();
        let mut expected_widths = expected.hidden.clone();
        expected_widths.push(expected.output);
        if config.recurrent.is_some() {
            return Err(Error::Config(ConfigError::Invalid {
                field: "recurrent".into(),
                message: "a given q_net is an MLP; a recurrent DQN starts from its seed".into(),
            }));
        }
        if q_net.input_dim() != expected.input || widths != expected_widths {
            return Err(Error::Config(ConfigError::Invalid {
                field: "net_arch".into(),
                message: format!(
                    "the given q_net maps {} inputs through {widths:?}; the config and env need \
                     {} through {expected_widths:?}",
                    q_net.input_dim(),
                    expected.input
                ),
            }));
        }
        let nets = QNetworks {
            q_net,
            recurrent: None,
        };
        Self::from_parts(config, info, device, Some(nets))
    }

    /// Rebuilds a saved agent (ready to act, with ε where training left it; training
    /// continues with a fresh replay buffer and optimizer state).
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        Self::load_as(Self::ID, path, device)
    }
}

impl DqnLearner {
    /// Loss names reported to the metrics.
    pub const LOSSES: [&'static str; 1] = ["td"];

    fn n_actions(action_space: &Space) -> Result<usize> {
        action_space.n().ok_or_else(|| Error::UnsupportedSpace {
            algorithm: Dqn::ID.into(),
            what: format!("the continuous action space {action_space}"),
        })
    }

    /// The MLP's config: on the observation, or on the GRU's state.
    fn network_config(config: &DqnConfig, input: usize, n_actions: usize) -> MlpConfig {
        let input = config.recurrent.as_ref().map_or(input, |r| r.hidden);
        MlpConfig::new(input, &config.net_arch, n_actions, config.activation)
    }

    /// The MLP from `rng` and the GRU (if any) from the device stream seeded with the seed.
    fn init_networks(
        config: &DqnConfig,
        input: usize,
        n_actions: usize,
        rng: &mut Xoshiro256PlusPlus,
        devices: &Devices,
    ) -> QNetworks {
        let q_net = Self::network_config(config, input, n_actions).init(rng, &devices.autodiff);
        let recurrent = config.recurrent.as_ref().map(|r| {
            build_seeded(&devices.autodiff, config.seed, || {
                WindowGru::new(
                    r.window_len,
                    input / r.window_len,
                    r.hidden,
                    &devices.autodiff,
                )
            })
        });
        QNetworks { q_net, recurrent }
    }

    /// Checks `config` for `info`'s spaces; returns the encoded input width and the number of
    /// actions. With a GRU front, the observation must be a window of `window_len` whole
    /// tokens.
    fn check(config: &DqnConfig, info: &AgentInfo) -> Result<(usize, usize)> {
        config.validate()?;
        let n_actions = Self::n_actions(&info.action_space)?;
        let input = ObservationEncoder::new(&info.observation_space).dim();
        config.check_sizes(input, n_actions)?;
        match &config.recurrent {
            Some(r) if !input.is_multiple_of(r.window_len) || input < r.window_len => {
                Err(Error::UnsupportedSpace {
                    algorithm: Dqn::ID.into(),
                    what: format!(
                        "observations of {input} values for a GRU over windows of {} steps (wrap \
                         the env in a HistoryWindow of that length)",
                        r.window_len
                    ),
                })
            }
            _ => Ok((input, n_actions)),
        }
    }

    /// The config.
    pub fn config(&self) -> &DqnConfig {
        &self.config
    }

    /// The current ε.
    pub fn epsilon(&self) -> f64 {
        self.progress.epsilon
    }

    /// The online Q-network's MLP.
    pub fn q_network(&self) -> &Mlp {
        &self.q_net.q_net
    }

    /// Q-values of one observation under the online network.
    pub fn q_values(&self, observation: &[f32]) -> Result<Vec<f32>> {
        let x = self.encoder.encode_one(observation)?;
        let input = self.devices.tensor(&x, self.encoder.dim(), false);
        Ok(to_vec(self.acting.forward(input)))
    }

    /// Q-values of one observation under the target network.
    pub fn target_q_values(&self, observation: &[f32]) -> Result<Vec<f32>> {
        let x = self.encoder.encode_one(observation)?;
        let input = self.devices.tensor(&x, self.encoder.dim(), false);
        Ok(to_vec(self.target.forward(input)))
    }

    fn greedy(&self, observation: &[f32]) -> Result<(usize, Vec<f32>)> {
        let q = self.q_values(observation)?;
        let best = q
            .iter()
            .enumerate()
            .fold((0, f32::NEG_INFINITY), |best, (i, &v)| {
                if v > best.1 { (i, v) } else { best }
            })
            .0;
        Ok((best, q))
    }

    fn uniform(&mut self) -> Action {
        Action::Discrete(self.rng.random_range(0..self.n_actions))
    }

    /// The target network's MLP `θ⁻`.
    pub fn target_network(&self) -> &Mlp {
        &self.target.q_net
    }

    /// The target update the runner's step runs every `target_update_interval` env steps: a
    /// hard copy `θ⁻ ← θ` when `tau = 1`, else `θ⁻ ← (1 − τ) θ⁻ + τ θ`.
    pub fn update_target(&mut self) {
        self.target = if self.config.tau >= 1.0 {
            hard_update(&self.q_net)
        } else {
            polyak_update(
                std::mem::replace(&mut self.target, self.acting.clone()),
                &self.q_net,
                self.config.tau,
            )
        };
    }

    /// One gradient step on each of `batches` in turn, against the current target network,
    /// which stays fixed meanwhile; returns the mean TD loss. This is a training round with
    /// given minibatches instead of sampled ones (a hook to feed two libraries the same data).
    pub fn train_batches(&mut self, batches: &[ReplayBatch]) -> f64 {
        let mut next = batches.iter().cloned();
        self.train_on(batches.len(), || next.next())
    }

    /// `rounds` gradient steps on minibatches drawn one by one from `draw`; returns the mean
    /// TD loss.
    ///
    /// Because the target network is fixed during a round, without Double DQN a worker thread
    /// computes the next-state values of later batches while this thread runs the gradient
    /// steps of earlier ones. At most a few chunks of batches are alive at once (the draws
    /// stay in order, so the batches are the same as drawing each before its step), and the
    /// result is the same as computing the values in turn.
    fn train_on(&mut self, rounds: usize, mut draw: impl FnMut() -> Option<ReplayBatch>) -> f64 {
        let mut total = 0.0;
        if self.config.double_dqn {
            for batch in std::iter::from_fn(&mut draw).take(rounds) {
                let next_obs =
                    self.devices
                        .tensor(&batch.next_observations, self.encoder.dim(), false);
                let online = self.q_net.valid().forward(next_obs.clone());
                let next_value = next_state_value(self.target.forward(next_obs), Some(online));
                total += self.gradient_step(&batch, next_value);
            }
        } else {
            let target = self.target.clone();
            let (device, dim) = (self.devices.plain.clone(), self.encoder.dim());
            let (to_worker, worker_in) = std::sync::mpsc::sync_channel::<Vec<ReplayBatch>>(1);
            let (worker_out, from_worker) =
                std::sync::mpsc::sync_channel::<(Vec<ReplayBatch>, Vec<Vec<f32>>)>(1);
            let mut chunks = (0..rounds).step_by(TARGET_CHUNK).map(|start| {
                let len = TARGET_CHUNK.min(rounds - start);
                std::iter::from_fn(&mut draw).take(len).collect::<Vec<_>>()
            });
            std::thread::scope(|scope| {
                scope.spawn(move || {
                    for chunk in worker_in {
                        let values = target_values(&target, &chunk, dim, &device);
                        if worker_out.send((chunk, values)).is_err() {
                            break;
                        }
                    }
                });
                // Two chunks ahead of the gradient steps: one in the worker, one queued.
                let mut in_flight = 0;
                for chunk in chunks.by_ref().take(2) {
                    in_flight += 1;
                    let _ = to_worker.send(chunk);
                }
                while in_flight > 0 {
                    let Ok((chunk, values)) = from_worker.recv() else {
                        break;
                    };
                    in_flight -= 1;
                    if let Some(next) = chunks.next() {
                        in_flight += 1;
                        let _ = to_worker.send(next);
                    }
                    for (batch, v) in chunk.iter().zip(values) {
                        let next_value = self.devices.tensor(&v, 1, false);
                        total += self.gradient_step(batch, next_value);
                    }
                }
                drop(to_worker);
            });
        }
        self.acting = self.q_net.valid();
        total / rounds.max(1) as f64
    }

    /// One gradient step on `batch` given the next-state values `V(x')` (`[batch, 1]`);
    /// returns the TD loss.
    pub fn gradient_step(&mut self, batch: &ReplayBatch, next_value: Tensor<2>) -> f64 {
        let obs = self
            .devices
            .tensor(&batch.observations, self.encoder.dim(), true);
        let actions = int_column(
            batch.actions.iter().map(|&a| a as i64).collect(),
            &self.devices.autodiff,
        );
        let rewards = self.devices.tensor(&batch.rewards, 1, false);
        let terminated = self.devices.tensor(&batch.terminated, 1, false);
        let target = td_target(rewards, terminated, next_value, self.config.gamma);

        let q = self.q_net.forward(obs).gather(1, actions);
        let loss = td_loss(q - target.autodiff(), self.config.loss);
        let value = loss.clone().into_scalar::<f32>() as f64;
        if self.skip_non_finite && !value.is_finite() {
            return value;
        }
        let mut grads = GradientsParams::from_grads(loss.backward(), &self.q_net);
        if self.config.max_grad_norm > 0.0 {
            grads = clip_grad_norm(&self.q_net, grads, self.config.max_grad_norm);
        }
        let q_net = std::mem::replace(&mut self.q_net, self.target.clone());
        self.q_net = self.optimizer.step(self.config.learning_rate, q_net, grads);
        value
    }
}

impl OffPolicyLearner for DqnLearner {
    type Config = DqnConfig;
    type Networks = QNetworks;
    type Buffer = ReplayBuffer;

    fn seed(config: &DqnConfig) -> u64 {
        config.seed
    }

    fn build(
        config: DqnConfig,
        info: &AgentInfo,
        device: &Device,
        q_net: Option<QNetworks>,
    ) -> Result<(Self, ReplayBuffer)> {
        let (input, n_actions) = Self::check(&config, info)?;
        let devices = Devices::new(device);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.seed);
        let q_net = match q_net {
            Some(net) => net,
            None => Self::init_networks(&config, input, n_actions, &mut rng, &devices),
        };
        let replay = ReplayBuffer::new(config.buffer_size, input, 1, config.seed.wrapping_add(1))
            .with_history_window(info.env.history_window);
        let schedule = LinearSchedule::new(
            config.exploration_initial_eps,
            config.exploration_final_eps,
            config.exploration_fraction,
        );
        // A trained agent's schedule ended at its last step: a loaded one explores with the
        // final ε, not the first (a resumed run restores its own ε).
        let epsilon = if info.steps > 0 {
            config.exploration_final_eps
        } else {
            config.exploration_initial_eps
        };
        let learner = Self {
            progress: DqnProgress {
                total_steps: 0,
                epsilon,
            },
            action_space: info.action_space.clone(),
            encoder: ObservationEncoder::new(&info.observation_space),
            n_actions,
            devices,
            target: hard_update(&q_net),
            acting: q_net.valid(),
            q_net,
            optimizer: FusedAdam::new(config.adam_epsilon as f32).init(),
            rng,
            schedule,
            config,
            skip_non_finite: false,
        };
        Ok((learner, replay))
    }

    fn skeleton(config: &DqnConfig, info: &AgentInfo, autodiff: &Device) -> Result<QNetworks> {
        let (input, n_actions) = Self::check(config, info)?;
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.seed);
        let devices = Devices::new(autodiff);
        Ok(Self::init_networks(
            config, input, n_actions, &mut rng, &devices,
        ))
    }

    fn config(&self) -> &DqnConfig {
        &self.config
    }

    fn networks(&self) -> QNetworks {
        self.q_net.clone()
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
        if !deterministic && self.rng.random::<f64>() < self.progress.epsilon {
            self.encoder.check(observation)?;
            return Ok(self.uniform());
        }
        Ok(Action::Discrete(self.greedy(observation)?.0))
    }

    fn inspect(&mut self, observation: &[f32]) -> Result<ActInfo> {
        let (best, q) = self.greedy(observation)?;
        Ok(ActInfo {
            action: vec![best as f32],
            q_values: Some(q),
            mean: None,
        })
    }

    fn warmup_action(&mut self, observation: &[f32]) -> Result<Action> {
        self.encoder.check(observation)?;
        Ok(self.uniform())
    }

    fn begin_training(&mut self, steps_done: u64, total_steps: u64) {
        self.progress.total_steps = steps_done + total_steps;
    }

    fn record(&mut self, replay: &mut ReplayBuffer, e: &Experience<'_>) -> Result<()> {
        let Action::Discrete(a) = e.action else {
            return Err(Error::UnsupportedSpace {
                algorithm: Dqn::ID.into(),
                what: "a continuous action".into(),
            });
        };
        // An index past the Q-head would be stored, then gathered by (a Burn panic).
        self.action_space.validate(e.action)?;
        let observation = self.encoder.encode_one(e.observation)?;
        let next_observation = self.encoder.encode_one(e.next_observation)?;
        replay.push(Transition {
            observation: &observation,
            action: &[*a as f32],
            reward: e.reward as f32,
            next_observation: &next_observation,
            terminated: e.terminated,
            truncated: e.truncated,
        });
        Ok(())
    }

    /// ε moves along its schedule; every `target_update_interval` steps the target update.
    fn after_step(&mut self, steps: u64, _: &Experience<'_>) {
        let total = self.progress.total_steps.max(steps);
        self.progress.epsilon = self.schedule.value(steps, total);
        if steps.is_multiple_of(self.config.target_update_interval) {
            self.update_target();
        }
    }

    /// `gradient_steps` gradient steps, each on a minibatch drawn just before it (see
    /// [`DqnLearner::train_batches`]); the mean TD loss.
    fn train(&mut self, replay: &mut ReplayBuffer) -> Result<Vec<Loss>> {
        let (rounds, size) = (self.config.gradient_steps, self.config.batch_size);
        Ok(vec![(
            "td",
            self.train_on(rounds, || Some(replay.sample(size))),
        )])
    }

    fn skip_non_finite_updates(&mut self) {
        self.skip_non_finite = true;
    }

    fn save_state(&self, state: &mut TrainingState) -> Result<()> {
        state.put_value("agent.progress", &self.progress);
        state.put_value("agent.rng", &self.rng);
        // The MLPs under the names they had before the GRU front existed.
        state.put_module("q_net", &self.q_net.q_net)?;
        state.put_module("target", &self.target.q_net)?;
        if let (Some(online), Some(target)) = (&self.q_net.recurrent, &self.target.recurrent) {
            state.put_module("q_net_recurrent", online)?;
            state.put_module("target_recurrent", target)?;
        }
        state.put_optimizer("optimizer", &self.optimizer)
    }

    fn load_state(&mut self, state: &TrainingState, replay: &ReplayBuffer) -> Result<()> {
        self.progress = state.value("agent.progress")?;
        self.rng = state.value("agent.rng")?;
        self.q_net.q_net = state.module("q_net", self.q_net.q_net.clone())?;
        self.target.q_net = state.module("target", self.target.q_net.clone())?;
        if let Some(online) = &self.q_net.recurrent {
            self.q_net.recurrent = Some(state.module("q_net_recurrent", online.clone())?);
        }
        if let Some(target) = &self.target.recurrent {
            self.target.recurrent = Some(state.module("target_recurrent", target.clone())?);
        }
        self.optimizer = state.optimizer("optimizer", self.optimizer.clone())?;
        self.acting = self.q_net.valid();
        replay.check_discrete_actions("replay", self.n_actions)
    }
}
