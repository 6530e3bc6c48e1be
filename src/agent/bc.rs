//! Behaviour cloning, as the robotics lecture states imitation learning: collect expert
//! trajectories τ*, then fit the policy to their state–action pairs by supervised learning,
//!
//! ```text
//!   Box actions (loss = "mse", the lecture's form):  min_θ Σ_{(x_i, u_i) ∈ τ*} ‖μ_θ(x_i) − u_i‖²
//!   Box actions (loss = "gaussian"):                  min_θ,σ −Σ log N(u_i; μ_θ(x_i), diag σ²)
//!   Discrete actions:                                 min_θ −Σ log softmax(f_θ(x_i))[u_i]   (cross-entropy)
//! ```
//!
//! on the shared [`Policy`] network, by minibatch Adam for a number of epochs over the
//! demonstrations ([`Demonstrations`], written by `cinder record`). It never steps the env:
//! the training loop calls [`Agent::fit_offline`] once per epoch. The lecture calls the result
//! "statistically inconsistent": the cloned policy meets states the expert never visited, and
//! its errors compound along the episode — which is why the return grows with the number of
//! demonstrated episodes (docs/imitation.md).
//!
//! Acting: the mode (the mean, clipped to the bounds, or the most probable action), or a
//! sample when stochastic. With `loss = "mse"` the Gaussian's σ is not fitted and stays at
//! `exp(log_std_init)`.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use super::{ActInfo, Agent, AgentInfo, Experience, Loss, ObservationEncoder};
use crate::buffer::Devices;
use crate::checkpoint::{self, Checkpoint, Layout};
use crate::config::hyperparameters;
use crate::config::{ConfigError, MAX_WIDTH, Preset, in_range, positive};
use crate::data::Demonstrations;
use crate::env::{Action, Env, Space};
use crate::error::{Error, Result};
use crate::nn::{Activation, FusedAdam, Policy, first_non_finite, to_vec};

/// The regression loss for Box actions.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ContinuousLoss {
    /// Squared error of the mean, `‖μ_θ(x) − u‖²` (the lecture's).
    #[default]
    Mse,
    /// Negative Gaussian log-likelihood, fitting the mean and a state-independent σ.
    Gaussian,
}

hyperparameters! {
    /// Behaviour-cloning hyperparameters.
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    pub struct BcConfig {
        /// Seed of initialisation, minibatch order and action sampling.
        seed: u64 = 0,
        /// The demonstrations file (`cinder record`); read when the agent is built to train, not
        /// when a saved agent is loaded.
        demos: PathBuf = PathBuf::from("demos.safetensors"),
        /// Use only the first this many demonstrated episodes (all if unset).
        demo_episodes: Option<usize> = None,
        /// Passes over the demonstrations.
        epochs: usize = 50 => [positive, in_range(1.0, 1e6)],
        /// Minibatch size.
        batch_size: usize = 64 => [in_range(1.0, MAX_WIDTH as f64)],
        /// Adam step size.
        learning_rate: f64 = 1e-3 => [positive],
        /// Hidden widths of the policy.
        policy_arch: Vec<usize> = vec![64, 64] => [widths],
        /// Hidden nonlinearity.
        activation: Activation = Activation::Relu,
        /// The loss for Box actions (Discrete ones use the cross-entropy).
        continuous_loss: ContinuousLoss = ContinuousLoss::Mse,
        /// Initial log σ of the Gaussian policy.
        log_std_init: f64 = -1.0,
        /// Lower clamp of log σ.
        log_std_min: f64 = -5.0,
        /// Upper clamp of log σ.
        log_std_max: f64 = 2.0,
    }
}

impl BcConfig {
    /// The `[agent]` table of the embedded preset `bc-<env>`.
    pub fn from_preset(env: &str) -> Result<Self> {
        Ok(Preset::embedded(Bc::ID, env)?.agent_config()?)
    }

    /// Checks value ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_fields()?;
        if let Some(k) = self.demo_episodes {
            positive("demo_episodes", k as f64)?;
        }
        if self.log_std_min >= self.log_std_max {
            return Err(ConfigError::Invalid {
                field: "log_std_min".into(),
                message: "must be below log_std_max".into(),
            });
        }
        in_range(
            "log_std_init",
            self.log_std_init,
            self.log_std_min,
            self.log_std_max,
        )
    }
}

/// The networks a behaviour-cloning checkpoint holds.
#[derive(Module, Debug)]
pub struct BcNetworks {
    /// The cloned policy.
    pub policy: Policy,
}

/// The demonstrations as network inputs and targets.
struct Dataset {
    inputs: Vec<f32>,
    actions: Vec<f32>,
    len: usize,
}

/// A behaviour-cloning agent.
pub struct Bc {
    config: BcConfig,
    info: AgentInfo,
    encoder: ObservationEncoder,
    devices: Devices,
    policy: Policy,
    acting: Policy,
    optimizer: ModuleOptimizer,
    data: Option<Dataset>,
    rng: Xoshiro256PlusPlus,
}

impl Bc {
    /// Algorithm id.
    pub const ID: &'static str = "bc";
    /// Loss names reported to the metrics.
    pub const LOSSES: [&'static str; 1] = ["bc"];

    /// A fresh agent for `env`, with the demonstrations of `config.demos` read and checked
    /// against the env's spaces.
    pub fn new(config: BcConfig, env: &dyn Env, device: &Device) -> Result<Self> {
        config.validate()?;
        let mut demos = Demonstrations::read_for(&config.demos, env)?;
        if let Some(k) = config.demo_episodes {
            if k > demos.episodes() {
                return Err(Error::Demonstrations {
                    path: config.demos.clone(),
                    message: format!(
                        "demo_episodes = {k}, but the file holds {n} episodes: set \
                         `demo_episodes` in the preset's [agent] table to at most {n}, leave it \
                         out to clone them all, or record more (`cinder record CKPT --episodes \
                         {k} --out FILE`)",
                        n = demos.episodes()
                    ),
                });
            }
            demos = demos.first_episodes(k);
        }
        Self::from_demonstrations(config, &demos, env, device)
    }

    /// A fresh agent for `env` that clones `demos` (already read; `config.demos` and
    /// `config.demo_episodes` are only recorded).
    pub fn from_demonstrations(
        config: BcConfig,
        demos: &Demonstrations,
        env: &dyn Env,
        device: &Device,
    ) -> Result<Self> {
        demos.check_env(env, &config.demos)?;
        demos.check_shapes(&config.demos)?;
        if demos.is_empty() {
            return Err(Error::Demonstrations {
                path: config.demos.clone(),
                message: "no transitions to clone".into(),
            });
        }
        let info = AgentInfo::new(Self::ID, env, config.seed)?;
        let mut agent = Self::build(config, info, device, None)?;
        let inputs = demos
            .observations
            .chunks_exact(demos.obs_dim())
            .map(|o| agent.encoder.encode_one(o))
            .collect::<Result<Vec<_>>>()?
            .concat();
        agent.data = Some(Dataset {
            inputs,
            actions: demos.actions.clone(),
            len: demos.len(),
        });
        Ok(agent)
    }

    fn init_policy(
        config: &BcConfig,
        input: usize,
        action_space: &Space,
        device: &Device,
    ) -> Policy {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.seed);
        Policy::init(
            input,
            &config.policy_arch,
            config.activation,
            action_space,
            config.log_std_init,
            &mut rng,
            device,
        )
    }

    fn build(
        config: BcConfig,
        info: AgentInfo,
        device: &Device,
        policy: Option<Policy>,
    ) -> Result<Self> {
        config.validate()?;
        Policy::check_action_space(Self::ID, &info.action_space)?;
        let encoder = ObservationEncoder::new(&info.observation_space);
        let devices = Devices::new(device);
        let policy = match policy {
            Some(p) => p,
            None => Self::init_policy(
                &config,
                encoder.dim(),
                &info.action_space,
                &devices.autodiff,
            ),
        };
        Ok(Self {
            acting: policy.valid(),
            policy,
            optimizer: FusedAdam::new(1e-8).init(),
            data: None,
            rng: Xoshiro256PlusPlus::seed_from_u64(config.seed.wrapping_add(1)),
            config,
            info,
            encoder,
            devices,
        })
    }

    /// The config.
    pub fn config(&self) -> &BcConfig {
        &self.config
    }

    fn clamp(&self) -> (f64, f64) {
        (self.config.log_std_min, self.config.log_std_max)
    }

    /// The loss of the current policy on a batch of encoded inputs and actions, as a `[1]`
    /// tensor on the autodiff device (see the module docs for the three forms).
    pub fn loss(&self, inputs: &[f32], actions: &[f32]) -> Tensor<1> {
        let d = self.encoder.dim();
        let b = inputs.len() / d;
        let x = self.devices.tensor(inputs, d, true);
        match (&self.policy, self.config.continuous_loss) {
            (Policy::Gaussian(p), ContinuousLoss::Mse) => {
                let m = actions.len() / b;
                let u = Tensor::<2>::from_data(
                    TensorData::new(actions.to_vec(), [b, m]),
                    &self.devices.autodiff,
                );
                (p.mean.forward(x) - u).powi_scalar(2).sum_dim(1).mean()
            }
            _ => {
                let (log_prob, _) = self.policy.log_prob_and_entropy(
                    x,
                    actions,
                    self.clamp(),
                    &self.devices.autodiff,
                );
                log_prob.mean().neg()
            }
        }
    }

    /// One epoch of minibatch Adam over the demonstrations; returns the mean loss.
    fn epoch(&mut self) -> Result<f64> {
        let data = self.data.take().ok_or_else(|| Error::NotSupported {
            algorithm: Self::ID.into(),
            what: "training a loaded agent without its demonstrations (build it with Bc::new)",
        })?;
        let (d, m) = (self.encoder.dim(), self.info.action_space.flat_dim());
        let mut order: Vec<usize> = (0..data.len).collect();
        order.shuffle(&mut self.rng);
        let (mut sum, mut batches) = (0.0, 0);
        for chunk in order.chunks(self.config.batch_size) {
            let inputs: Vec<f32> = chunk
                .iter()
                .flat_map(|&i| data.inputs[i * d..(i + 1) * d].iter().copied())
                .collect();
            let actions: Vec<f32> = chunk
                .iter()
                .flat_map(|&i| data.actions[i * m..(i + 1) * m].iter().copied())
                .collect();
            let loss = self.loss(&inputs, &actions);
            let value = loss.clone().into_scalar::<f32>() as f64;
            let grads = GradientsParams::from_grads(loss.backward(), &self.policy);
            let policy = std::mem::replace(&mut self.policy, self.acting.clone());
            self.policy = self
                .optimizer
                .step(self.config.learning_rate, policy, grads);
            sum += value;
            batches += 1;
        }
        self.acting = self.policy.valid();
        self.data = Some(data);
        Ok(sum / batches.max(1) as f64)
    }

    /// The policy's output for one observation: the Gaussian mean, or the action
    /// probabilities.
    pub fn distribution(&self, observation: &[f32]) -> Result<Vec<f32>> {
        let x = self.encoder.encode_one(observation)?;
        let x = self.devices.tensor(&x, self.encoder.dim(), false);
        Ok(to_vec(self.acting.output(x)))
    }

    /// The current log σ of a Gaussian policy (clamped as used).
    pub fn log_std(&self) -> Option<Vec<f32>> {
        self.acting.log_std(self.clamp())
    }

    /// The policy's mode or a sample, unclipped.
    fn sample(&mut self, observation: &[f32], deterministic: bool) -> Result<Vec<f32>> {
        let out = self.distribution(observation)?;
        let log_std = self.log_std();
        Ok(self
            .acting
            .choose(out, log_std.as_deref(), deterministic, &mut self.rng))
    }

    /// Rebuilds a saved agent (its demonstrations are not needed to act).
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        let ckpt = Checkpoint::read(path)?;
        let (info, config): (AgentInfo, BcConfig) = AgentInfo::read(&ckpt, Self::ID)?;
        config.validate()?;
        let autodiff = device.clone().inner().autodiff();
        let input = ObservationEncoder::new(&info.observation_space).dim();
        let skeleton = BcNetworks {
            policy: Self::init_policy(&config, input, &info.action_space, &autodiff),
        };
        let networks = ckpt.load_into(skeleton)?;
        Self::build(config, info, device, Some(networks.policy))
    }
}

impl Agent for Bc {
    fn info(&self) -> &AgentInfo {
        &self.info
    }

    fn act(&mut self, observation: &[f32], deterministic: bool) -> Result<Action> {
        let a = self.sample(observation, deterministic)?;
        Ok(self.info.action_space.clip(&a))
    }

    fn inspect(&mut self, observation: &[f32]) -> Result<ActInfo> {
        let mode = self.sample(observation, true)?;
        Ok(ActInfo {
            action: self.info.action_space.clip(&mode).to_vec(),
            q_values: None,
            mean: matches!(self.acting, Policy::Gaussian(_)).then_some(mode),
        })
    }

    fn observe(&mut self, _experience: &Experience<'_>) -> Result<Vec<Loss>> {
        // Offline: the loop never steps the env for this agent.
        Ok(Vec::new())
    }

    fn learns_offline(&self) -> bool {
        true
    }

    fn fit_offline(&mut self, _env: &mut dyn Env, round: u64) -> Result<Option<Vec<Loss>>> {
        if round > self.config.epochs as u64 {
            return Ok(None);
        }
        Ok(Some(vec![("bc", self.epoch()?)]))
    }

    fn loss_names(&self) -> Vec<&'static str> {
        Self::LOSSES.to_vec()
    }

    fn write_checkpoint(&self, path: &Path, layout: Layout) -> Result<()> {
        let metadata = self.info.metadata(&self.config);
        let networks = BcNetworks {
            policy: self.policy.clone(),
        };
        Ok(checkpoint::write(&networks, &metadata, path, layout)?)
    }

    fn non_finite_parameter(&self) -> Option<String> {
        first_non_finite(&self.policy)
    }
}
