//! What PPO and A2C share: an actor and a critic, a rollout of `n_steps` steps from each of
//! `n_envs` env copies, and the advantages of GAE(λ) over it (Schulman et al. 2016).
//!
//! ```text
//!   δ_t = r_t + γ (1 − terminated_t) V(s'_t) − V(s_t)
//!   A_t = δ_t + γ λ (1 − done_t) A_{t+1},        R_t = A_t + V(s_t)
//! ```
//!
//! per env copy, with `s'_t` the true next state: on a truncated step (a time limit) it is the
//! episode's final observation, so a truncated episode bootstraps from `V` of its last state,
//! and `done_t` (terminated or truncated) cuts the trace there. Stable-Baselines3 gets the same
//! numbers by adding `γ V(terminal_observation)` to the reward of a truncated step.
//!
//! The policy is cinder's [`Policy`]: a softmax over logits for Discrete actions, a Gaussian
//! with a state-independent learned `log σ` for Box actions, its samples clipped to the bounds
//! when sent to the env (the unclipped sample is what is trained on). With `ortho_init` the
//! layers are orthogonal with zero biases, gains √2 for hidden layers, 0.01 for the policy's
//! output and 1 for the value's (Huang et al. 2022, "The 37 Implementation Details of PPO",
//! detail 2; SB3's `ortho_init`).

use burn::module::{Module, Param};
use burn::optim::ModuleOptimizer;
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use super::normalize::Normalizer;
use super::{AgentInfo, Experience, Loss, ObservationEncoder};
use crate::buffer::Devices;
use crate::checkpoint::{self, Layout};
use crate::env::{Action, Space};
use crate::error::{Error, Result};
use crate::nn::{Activation, CategoricalPolicy, GaussianPolicy, Mlp, MlpConfig, Policy, to_vec};
use crate::state::TrainingState;

/// The range `log σ` is clamped to. Stable-Baselines3 does not clamp PPO's; this only keeps a
/// diverging `log σ` from overflowing `exp`.
pub const LOG_STD_CLAMP: (f64, f64) = (-20.0, 20.0);

/// Declares an on-policy config (`hyperparameters!`) with the fields PPO and A2C share, same
/// defaults and checks, after its own (which must include `n_steps` and `gae_lambda`), and its
/// `settings()`: each shared field written once.
macro_rules! on_policy_hyperparameters {
    ($(#[$meta:meta])* pub struct $name:ident { $($own:tt)* }) => {
        $crate::config::hyperparameters! {
            $(#[$meta])*
            pub struct $name {
                $($own)*
                /// Seed of initialisation, action sampling (and PPO's minibatch order).
                seed: u64 = 0,
                /// Env copies collected from side by side.
                n_envs: usize = 1 => [in_range(1.0, 4096.0)],
                /// How the learning rate moves over the run.
                learning_rate_schedule: $crate::agent::on_policy::Schedule =
                    $crate::agent::on_policy::Schedule::Constant,
                /// Discount γ.
                gamma: f64 = 0.99 => [in_range(0.0, 1.0)],
                /// Entropy bonus coefficient.
                ent_coef: f64 = 0.0 => [in_range(0.0, 1e6)],
                /// Value loss coefficient.
                vf_coef: f64 = 0.5 => [in_range(0.0, 1e6)],
                /// Global gradient-norm clip.
                max_grad_norm: f64 = 0.5 => [positive],
                /// Hidden widths of the policy.
                policy_arch: Vec<usize> = vec![64, 64] => [widths],
                /// Hidden widths of the value net.
                value_arch: Vec<usize> = vec![64, 64] => [widths],
                /// Hidden nonlinearity.
                activation: $crate::nn::Activation = $crate::nn::Activation::Tanh,
                /// Initial `log σ` of a Gaussian policy.
                log_std_init: f64 = 0.0 => [in_range(-20.0, 20.0)],
                /// Orthogonal initialisation with PPO's gains (else PyTorch's default).
                ortho_init: bool = true,
                /// Normalise observations by their running mean and variance (SB3's
                /// `VecNormalize`; the statistics are saved in the checkpoint and frozen when
                /// evaluating).
                normalize_observations: bool = false,
                /// Scale rewards by the running standard deviation of the discounted return.
                normalize_rewards: bool = false,
                /// Normalised observations are clipped to ± this.
                clip_observations: f64 = 10.0 => [positive],
                /// Scaled rewards are clipped to ± this.
                clip_rewards: f64 = 10.0 => [positive],
                /// Where the env gives action masks (`Env::action_mask`), sample and train on
                /// the valid actions only (sb3-contrib's MaskablePPO).
                use_action_masks: bool = true,
            }
        }

        impl $name {
            /// The sizes of the shared core.
            fn settings(&self) -> $crate::agent::on_policy::OnPolicySettings {
                $crate::agent::on_policy::OnPolicySettings {
                    seed: self.seed,
                    n_envs: self.n_envs,
                    n_steps: self.n_steps,
                    gamma: self.gamma,
                    gae_lambda: self.gae_lambda,
                    policy_arch: self.policy_arch.clone(),
                    value_arch: self.value_arch.clone(),
                    activation: self.activation,
                    log_std_init: self.log_std_init,
                    ortho_init: self.ortho_init,
                    normalize_observations: self.normalize_observations,
                    normalize_rewards: self.normalize_rewards,
                    normalize_clips: (self.clip_observations, self.clip_rewards),
                    use_action_masks: self.use_action_masks,
                }
            }
        }
    };
}
pub(crate) use on_policy_hyperparameters;

/// How a coefficient moves over the run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Schedule {
    /// It stays at its value.
    #[default]
    Constant,
    /// It falls linearly from its value to 0 at the end of the run (the zoo's `lin_<value>`).
    Linear,
}

impl Schedule {
    /// The coefficient `value` with `progress_remaining` (1 → 0) of the run to go.
    pub fn at(self, value: f64, progress_remaining: f64) -> f64 {
        match self {
            Schedule::Constant => value,
            Schedule::Linear => value * progress_remaining,
        }
    }
}

/// The actor and the critic.
#[derive(Module, Debug)]
pub struct ActorCriticNets {
    /// The policy π(·|s).
    pub policy: Policy,
    /// The state value V(s).
    pub value: Mlp,
}

/// How the rollout and the networks are sized: the settings PPO's and A2C's configs share.
#[derive(Clone, Debug)]
pub struct OnPolicySettings {
    /// Seed of initialisation, action sampling and minibatch order.
    pub seed: u64,
    /// Env copies collected from side by side.
    pub n_envs: usize,
    /// Steps per copy in one rollout.
    pub n_steps: usize,
    /// Discount γ.
    pub gamma: f64,
    /// GAE's λ (1: Monte-Carlo returns bootstrapped at the rollout's end).
    pub gae_lambda: f64,
    /// Hidden widths of the policy.
    pub policy_arch: Vec<usize>,
    /// Hidden widths of the value net.
    pub value_arch: Vec<usize>,
    /// Hidden nonlinearity.
    pub activation: Activation,
    /// Initial `log σ` of a Gaussian policy.
    pub log_std_init: f64,
    /// Orthogonal initialisation with PPO's gains (else PyTorch's default).
    pub ortho_init: bool,
    /// Normalise observations by running statistics ([`Normalizer`]).
    pub normalize_observations: bool,
    /// Scale rewards by the running discounted return's spread.
    pub normalize_rewards: bool,
    /// The clips of normalised observations and scaled rewards.
    pub normalize_clips: (f64, f64),
    /// Sample and train on the valid actions only, where the env gives action masks.
    pub use_action_masks: bool,
}

/// The steps collected since the last update, step-major: row `t · n_envs + i` is copy `i`'s
/// step `t`.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Rollout {
    /// Observations as the env gave them, `rows × obs_dim`.
    pub observations: Vec<f32>,
    /// The unclipped sampled actions (`[index]` for Discrete), `rows × action_dim`.
    pub actions: Vec<f32>,
    /// `log π_old(a|s)` of each sampled action.
    pub log_probs: Vec<f64>,
    /// Rewards.
    pub rewards: Vec<f64>,
    /// The step ended the episode in a terminal state.
    pub terminated: Vec<bool>,
    /// The step ended the episode (terminated or truncated).
    pub dones: Vec<bool>,
    /// The true next observations (the final one where an episode ended), `rows × obs_dim`.
    pub next_observations: Vec<f32>,
    /// The action masks the actions were sampled under, `rows × n` (empty: no masks).
    #[serde(default)]
    pub masks: Vec<bool>,
}

impl Rollout {
    /// Rows stored (env steps over all copies).
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    fn check(&self, obs_dim: usize, action_dim: usize, actions: usize) -> Result<()> {
        let n = self.len();
        let consistent = self.observations.len() == n * obs_dim
            && self.next_observations.len() == n * obs_dim
            && self.actions.len() == n * action_dim
            && self.log_probs.len() == n
            && self.terminated.len() == n
            && self.dones.len() == n
            && (self.masks.is_empty() || self.masks.len() == n * actions);
        match consistent {
            true => Ok(()),
            false => Err(Error::Resume(
                "the saved rollout's arrays do not have one row per step".into(),
            )),
        }
    }
}

/// GAE(λ) advantages and the value targets `A + V` of a step-major rollout of `n_envs` copies
/// (see the module doc), from `V(s_t)` and `V(s'_t)` of every row.
#[allow(clippy::too_many_arguments)]
pub fn rollout_advantages(
    rewards: &[f64],
    values: &[f64],
    next_values: &[f64],
    terminated: &[bool],
    dones: &[bool],
    n_envs: usize,
    gamma: f64,
    lambda: f64,
) -> (Vec<f64>, Vec<f64>) {
    let rows = rewards.len();
    let mut advantages = vec![0.0; rows];
    for copy in 0..n_envs {
        let mut next_advantage = 0.0;
        for row in (copy..rows).step_by(n_envs).rev() {
            let bootstrap = if terminated[row] {
                0.0
            } else {
                gamma * next_values[row]
            };
            let delta = rewards[row] + bootstrap - values[row];
            let carried = if dones[row] { 0.0 } else { next_advantage };
            next_advantage = delta + gamma * lambda * carried;
            advantages[row] = next_advantage;
        }
    }
    let returns = advantages.iter().zip(values).map(|(a, v)| a + v).collect();
    (advantages, returns)
}

/// A rollout ready for an update: network inputs, and the advantages and targets under the
/// networks that collected it.
pub struct RolloutBatch {
    /// Encoded observations, `rows × input`.
    pub inputs: Vec<f32>,
    /// Width of an input row.
    pub input_dim: usize,
    /// The sampled actions, `rows × action_dim`.
    pub actions: Vec<f32>,
    /// Width of an action row.
    pub action_dim: usize,
    /// `log π_old(a|s)`.
    pub log_probs: Vec<f64>,
    /// `V_old(s)`.
    pub values: Vec<f64>,
    /// GAE advantages.
    pub advantages: Vec<f64>,
    /// Value targets `A + V_old`.
    pub returns: Vec<f64>,
    /// The action masks, `rows × n`, if the env gave them.
    pub masks: Option<Vec<bool>>,
}

impl RolloutBatch {
    /// Rows.
    pub fn len(&self) -> usize {
        self.log_probs.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.log_probs.is_empty()
    }

    /// The rows `index` as tensors on `device`: inputs `[b, input]` and the actions flat.
    pub fn rows(&self, index: &[usize], device: &Device) -> (Tensor<2>, Vec<f32>) {
        let (d, m) = (self.input_dim, self.action_dim);
        let mut x = Vec::with_capacity(index.len() * d);
        let mut a = Vec::with_capacity(index.len() * m);
        for &i in index {
            x.extend_from_slice(&self.inputs[i * d..(i + 1) * d]);
            a.extend_from_slice(&self.actions[i * m..(i + 1) * m]);
        }
        let x = Tensor::from_data(TensorData::new(x, [index.len(), d]), device);
        (x, a)
    }

    /// The masks of the rows `index`, if there are masks.
    pub fn mask_rows(&self, index: &[usize]) -> Option<Vec<bool>> {
        let masks = self.masks.as_ref()?;
        let n = masks.len() / self.len().max(1);
        Some(
            index
                .iter()
                .flat_map(|&i| masks[i * n..(i + 1) * n].iter().copied())
                .collect(),
        )
    }

    /// `values[index]` as a `[b, 1]` tensor.
    pub fn column(values: &[f64], index: &[usize], device: &Device) -> Tensor<2> {
        let v: Vec<f32> = index.iter().map(|&i| values[i] as f32).collect();
        Tensor::from_data(TensorData::new(v, [index.len(), 1]), device)
    }
}

/// The explained variance `1 − Var(R − V) / Var(R)` of value predictions (SB3's diagnostic;
/// NaN when the targets do not vary).
pub fn explained_variance(predictions: &[f64], targets: &[f64]) -> f64 {
    let var = |x: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = x.collect();
        let n = v.len().max(1) as f64;
        let mean = v.iter().sum::<f64>() / n;
        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n
    };
    let var_targets = var(&mut targets.iter().copied());
    let var_residual = var(&mut targets.iter().zip(predictions).map(|(t, p)| t - p));
    match var_targets {
        0.0 => f64::NAN,
        v => 1.0 - var_residual / v,
    }
}

/// The state PPO and A2C share: the record, the networks and their acting copies, the rollout
/// and the random stream.
pub struct OnPolicyCore {
    /// The agent's record.
    pub info: AgentInfo,
    /// The sizes.
    pub settings: OnPolicySettings,
    /// Observations to network inputs.
    pub encoder: ObservationEncoder,
    /// The autodiff and plain devices.
    pub devices: Devices,
    /// The networks being trained.
    pub nets: ActorCriticNets,
    /// Their copy without autodiff, which acts and computes the advantages.
    pub acting: ActorCriticNets,
    /// Steps since the last update.
    pub rollout: Rollout,
    /// The unclipped samples of the last `explore_batch`, their log-probabilities and the
    /// masks they were sampled under.
    pending: Option<Pending>,
    /// The action masks of the observations the next `act` or `explore_batch` answers.
    masks: Option<Vec<bool>>,
    /// Action sampling and minibatch order.
    pub rng: Xoshiro256PlusPlus,
    /// Env steps of the whole run (the schedules are fractions of it).
    pub total_steps: u64,
    /// Running normalisation of observations and rewards, if the config asks for it.
    pub normalizer: Option<Normalizer>,
}

/// What `explore_batch` leaves for `record`.
struct Pending {
    samples: Vec<f32>,
    log_probs: Vec<f64>,
    masks: Option<Vec<bool>>,
}

/// The checkpoint metadata key of the normalisation statistics (JSON).
pub const NORMALIZATION_KEY: &str = "cinder.normalization";

impl OnPolicyCore {
    /// A core for `info`'s env, with fresh networks or `networks` (autodiff) from a checkpoint.
    pub fn new(
        algorithm: &'static str,
        settings: OnPolicySettings,
        info: AgentInfo,
        device: &Device,
        networks: Option<ActorCriticNets>,
    ) -> Result<Self> {
        Policy::check_action_space(algorithm, &info.action_space)?;
        if settings.normalize_observations && info.observation_space.is_discrete() {
            return Err(Error::UnsupportedSpace {
                algorithm: algorithm.into(),
                what: "normalize_observations with a Discrete observation space".into(),
            });
        }
        let normalizer = Normalizer::new(
            settings.normalize_observations,
            settings.normalize_rewards,
            info.observation_space.flat_dim(),
            settings.n_envs,
            settings.gamma,
            settings.normalize_clips,
        );
        let encoder = ObservationEncoder::new(&info.observation_space);
        let devices = Devices::new(device);
        let nets = match networks {
            Some(n) => n,
            None => Self::init_networks(
                &settings,
                encoder.dim(),
                &info.action_space,
                &devices.autodiff,
            ),
        };
        Ok(Self {
            acting: nets.valid(),
            nets,
            rng: Xoshiro256PlusPlus::seed_from_u64(settings.seed.wrapping_add(1)),
            settings,
            info,
            encoder,
            devices,
            rollout: Rollout::default(),
            pending: None,
            masks: None,
            total_steps: 0,
            normalizer,
        })
    }

    /// Fresh networks for `input`-wide observations and `action_space`.
    pub fn init_networks(
        settings: &OnPolicySettings,
        input: usize,
        action_space: &Space,
        device: &Device,
    ) -> ActorCriticNets {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(settings.seed);
        let s = settings;
        let outputs = match action_space {
            Space::Discrete(n) => *n,
            Space::Box { .. } => action_space.flat_dim(),
        };
        let policy_net = MlpConfig::new(input, &s.policy_arch, outputs, s.activation);
        let value_net = MlpConfig::new(input, &s.value_arch, 1, s.activation);
        let sqrt2 = std::f64::consts::SQRT_2;
        let (head, value) = match s.ortho_init {
            true => (
                policy_net.init_orthogonal(sqrt2, 0.01, &mut rng, device),
                value_net.init_orthogonal(sqrt2, 1.0, &mut rng, device),
            ),
            false => (
                policy_net.init(&mut rng, device),
                value_net.init(&mut rng, device),
            ),
        };
        let policy = match action_space {
            Space::Discrete(_) => Policy::Categorical(CategoricalPolicy { logits: head }),
            Space::Box { .. } => Policy::Gaussian(GaussianPolicy {
                mean: head,
                log_std: Param::from_tensor(Tensor::from_data(
                    TensorData::new(vec![s.log_std_init as f32; outputs], [outputs]),
                    device,
                )),
            }),
        };
        ActorCriticNets { policy, value }
    }

    /// The inputs of a batch of observations (`rows × obs_dim`), checked.
    fn inputs(&self, observations: &[f32]) -> Result<(Vec<f32>, usize)> {
        let d = self.info.observation_space.flat_dim();
        let rows = observations.len() / d.max(1);
        if rows * d != observations.len() {
            return Err(Error::ObservationShape {
                expected: d,
                got: observations.len(),
            });
        }
        let mut x = Vec::with_capacity(rows * self.encoder.dim());
        for o in observations.chunks_exact(d) {
            x.extend(self.encoder.encode_one(o)?);
        }
        Ok((x, rows))
    }

    /// Observations as the networks see them: normalised with the current statistics when
    /// the config asks for it (checked first: the statistics must not see a NaN).
    fn normalized<'a>(&self, observations: &'a [f32]) -> Result<std::borrow::Cow<'a, [f32]>> {
        match &self.normalizer {
            None => Ok(observations.into()),
            Some(n) => {
                self.inputs(observations)?;
                Ok(n.normalize(observations).into())
            }
        }
    }

    /// The policy's output rows for a batch of raw observations (normalised first).
    fn outputs(&self, observations: &[f32]) -> Result<(Vec<f32>, usize)> {
        let observations = self.normalized(observations)?;
        self.network_outputs(&observations)
    }

    /// The policy's output rows for a batch of observations as the networks see them.
    fn network_outputs(&self, observations: &[f32]) -> Result<(Vec<f32>, usize)> {
        let (x, rows) = self.inputs(observations)?;
        let x = self.devices.tensor(&x, self.encoder.dim(), false);
        Ok((to_vec(self.acting.policy.output(x)), rows))
    }

    /// The deterministic (modal) or a sampled action for one observation, clipped to the
    /// action bounds.
    pub fn act(&mut self, observation: &[f32], deterministic: bool) -> Result<Action> {
        let (mut out, _) = self.outputs(observation)?;
        let masks = self.masks.take();
        self.apply_masks(&mut out, 1, masks.as_deref())?;
        let log_std = self.acting.policy.log_std(LOG_STD_CLAMP);
        let a = self
            .acting
            .policy
            .choose(out, log_std.as_deref(), deterministic, &mut self.rng);
        Ok(self.info.action_space.clip(&a))
    }

    /// The policy's mean action (Gaussian) for one observation.
    pub fn mean(&self, observation: &[f32]) -> Result<Option<Vec<f32>>> {
        match self.acting.policy {
            Policy::Gaussian(_) => Ok(Some(self.outputs(observation)?.0)),
            Policy::Categorical(_) => Ok(None),
        }
    }

    /// `V(s)` for one observation.
    pub fn state_value(&self, observation: &[f32]) -> Result<f32> {
        let observation = self.normalized(observation)?;
        Ok(self.values(&observation)?[0] as f32)
    }

    /// `V(s)` of a batch of observations as the networks see them (`rows × obs_dim`).
    fn values(&self, observations: &[f32]) -> Result<Vec<f64>> {
        let (x, _) = self.inputs(observations)?;
        let x = self.devices.tensor(&x, self.encoder.dim(), false);
        Ok(to_vec(self.acting.value.forward(x))
            .into_iter()
            .map(f64::from)
            .collect())
    }

    /// Sampled actions for one observation of each copy, in one forward pass; the unclipped
    /// samples and their log-probabilities wait for [`record`](OnPolicyCore::record).
    pub fn explore_batch(&mut self, observations: &[f32]) -> Result<Vec<Action>> {
        if let Some(normalizer) = &mut self.normalizer {
            // Checked before the statistics take it in.
            let d = self.info.observation_space.flat_dim();
            for o in observations.chunks(d.max(1)) {
                self.encoder.check(o)?;
            }
            normalizer.observe(observations);
        }
        let (mut out, rows) = self.outputs(observations)?;
        let width = out.len() / rows.max(1);
        let masks = self.masks.take().filter(|_| self.settings.use_action_masks);
        self.apply_masks(&mut out, rows, masks.as_deref())?;
        let log_std = self.acting.policy.log_std(LOG_STD_CLAMP);
        let mut samples = Vec::new();
        let mut log_probs = Vec::with_capacity(rows);
        let mut actions = Vec::with_capacity(rows);
        for row in out.chunks_exact(width.max(1)) {
            let policy = &self.acting.policy;
            let sample = policy.choose(row.to_vec(), log_std.as_deref(), false, &mut self.rng);
            log_probs.push(policy.log_prob_of(row, log_std.as_deref(), &sample));
            actions.push(self.info.action_space.clip(&sample));
            samples.extend(sample);
        }
        self.pending = Some(Pending {
            samples,
            log_probs,
            masks,
        });
        Ok(actions)
    }

    /// Sets the masks the next `act` or `explore_batch` samples under (see
    /// [`Agent::set_action_masks`](super::Agent::set_action_masks)).
    pub fn set_action_masks(&mut self, masks: Option<&[bool]>) {
        self.masks = masks
            .filter(|_| self.settings.use_action_masks && self.info.action_space.is_discrete())
            .map(<[bool]>::to_vec);
    }

    /// Zeroes the probabilities of invalid actions in each of `rows` output rows and
    /// renormalises (a softmax of the logits with the invalid ones at −∞). A mask of the wrong
    /// size, or one with no valid action, is an error.
    fn apply_masks(&self, out: &mut [f32], rows: usize, masks: Option<&[bool]>) -> Result<()> {
        let Some(masks) = masks else {
            return Ok(());
        };
        if masks.len() != out.len() {
            return Err(Error::BatchShape {
                what: "action-mask flags (one per action of each observation)",
                expected: out.len(),
                got: masks.len(),
            });
        }
        let width = out.len() / rows.max(1);
        for (row, (p, valid)) in out.chunks_mut(width).zip(masks.chunks(width)).enumerate() {
            if !valid.contains(&true) {
                return Err(Error::Env(crate::env::EnvError::InvalidArgument {
                    env: self.info.env.id.clone(),
                    message: format!("the action mask of observation {row} allows no action"),
                }));
            }
            let total: f32 = p
                .iter()
                .zip(valid)
                .filter(|(_, v)| **v)
                .map(|(p, _)| p)
                .sum();
            for (p, &v) in p.iter_mut().zip(valid) {
                *p = if v { *p / total } else { 0.0 };
            }
        }
        Ok(())
    }

    /// Stores one step of every copy; true when the rollout is full. Actions the agent did
    /// not sample itself (`pending` empty, or another count) are scored under the current
    /// policy.
    pub fn record(&mut self, experiences: &[Experience<'_>]) -> Result<bool> {
        let n = self.settings.n_envs;
        if experiences.len() != n {
            return Err(Error::BatchShape {
                what: "steps per call (one per env copy)",
                expected: n,
                got: experiences.len(),
            });
        }
        let d = self.info.observation_space.flat_dim();
        let (samples, log_probs, masks) = match self.pending.take() {
            Some(p) if p.log_probs.len() == n => (p.samples, p.log_probs, p.masks),
            _ => {
                let (s, lp) = self.score(experiences)?;
                (s, lp, None)
            }
        };
        for e in experiences {
            self.info.action_space.validate(e.action)?;
            self.encoder.check(e.observation)?;
            self.encoder.check(e.next_observation)?;
            if !e.reward.is_finite() {
                return Err(Error::NonFiniteReward {
                    value: e.reward,
                    step: self.info.steps + 1,
                });
            }
        }
        let rewards: Vec<f64> = experiences.iter().map(|e| e.reward).collect();
        let dones: Vec<bool> = experiences
            .iter()
            .map(|e| e.terminated || e.truncated)
            .collect();
        let rewards = match &mut self.normalizer {
            Some(n) => n.scale_rewards(&rewards, &dones),
            None => rewards,
        };
        for (k, e) in experiences.iter().enumerate() {
            let observation = self.normalized(&e.observation[..d])?.into_owned();
            let next = self.normalized(&e.next_observation[..d])?.into_owned();
            let r = &mut self.rollout;
            r.observations.extend(observation);
            r.next_observations.extend(next);
            r.rewards.push(rewards[k]);
            r.terminated.push(e.terminated);
            r.dones.push(dones[k]);
        }
        // Rows sampled without a mask count as all actions valid once any row has one.
        let width = self.info.action_space.n().unwrap_or(0);
        let r = &mut self.rollout;
        match masks {
            Some(masks) => {
                if r.masks.is_empty() {
                    r.masks = vec![true; r.log_probs.len() * width];
                }
                r.masks.extend(masks);
            }
            None if !r.masks.is_empty() => r.masks.extend(std::iter::repeat_n(true, n * width)),
            None => {}
        }
        r.actions.extend(samples);
        r.log_probs.extend(log_probs);
        self.info.steps += n as u64;
        Ok(self.rollout.len() >= n * self.settings.n_steps)
    }

    /// The taken actions of `experiences` as samples with their log-probabilities under the
    /// acting policy (for steps the agent did not explore itself).
    fn score(&self, experiences: &[Experience<'_>]) -> Result<(Vec<f32>, Vec<f64>)> {
        let log_std = self.acting.policy.log_std(LOG_STD_CLAMP);
        let mut samples = Vec::new();
        let mut log_probs = Vec::new();
        for e in experiences {
            let (out, _) = self.outputs(e.observation)?;
            let a = e.action.to_vec();
            log_probs.push(self.acting.policy.log_prob_of(&out, log_std.as_deref(), &a));
            samples.extend(a);
        }
        Ok((samples, log_probs))
    }

    /// Empties the rollout (observations as the networks see them) into a batch with its
    /// advantages under the acting networks.
    pub fn take_batch(&mut self) -> Result<RolloutBatch> {
        let rollout = std::mem::take(&mut self.rollout);
        let values = self.values(&rollout.observations)?;
        let next_values = self.values(&rollout.next_observations)?;
        let (advantages, returns) = rollout_advantages(
            &rollout.rewards,
            &values,
            &next_values,
            &rollout.terminated,
            &rollout.dones,
            self.settings.n_envs,
            self.settings.gamma,
            self.settings.gae_lambda,
        );
        let (inputs, _) = self.inputs(&rollout.observations)?;
        Ok(RolloutBatch {
            inputs,
            input_dim: self.encoder.dim(),
            action_dim: self.info.action_space.flat_dim(),
            actions: rollout.actions,
            log_probs: rollout.log_probs,
            values,
            advantages,
            returns,
            masks: (!rollout.masks.is_empty()).then_some(rollout.masks),
        })
    }

    /// Replaces the normalisation statistics (from a checkpoint): they must be of the kind
    /// the config asks for and fit the spaces and copies.
    pub fn set_normalizer(&mut self, normalizer: Option<Normalizer>) -> Result<()> {
        let s = &self.settings;
        let kinds = match &normalizer {
            None => (false, false),
            Some(n) => (n.observations.is_some(), n.returns.is_some()),
        };
        let fits = normalizer
            .as_ref()
            .is_none_or(|n| n.fits(self.info.observation_space.flat_dim(), s.n_envs));
        if kinds != (s.normalize_observations, s.normalize_rewards) || !fits {
            return Err(Error::Algorithm(
                format!(
                    "normalisation statistics that do not match the config (observations {}, \
                     rewards {}) or the spaces",
                    s.normalize_observations, s.normalize_rewards
                )
                .into(),
            ));
        }
        self.normalizer = normalizer;
        Ok(())
    }

    /// The fraction of the run still to go, 1 → 0 (Stable-Baselines3's
    /// `progress_remaining`, taken after the rollout that is about to be trained on).
    pub fn progress_remaining(&self) -> f64 {
        match self.total_steps {
            0 => 1.0,
            total => (1.0 - self.info.steps as f64 / total as f64).max(0.0),
        }
    }

    /// The acting copy made again from the trained networks.
    pub fn refresh_acting(&mut self) {
        self.acting = self.nets.valid();
    }

    /// Writes the networks as a checkpoint with `config` in its metadata.
    pub fn write_checkpoint(
        &self,
        config: &impl Serialize,
        path: &std::path::Path,
        layout: Layout,
    ) -> Result<()> {
        let mut metadata = self.info.metadata(config);
        if let Some(normalizer) = &self.normalizer {
            metadata.insert_json(NORMALIZATION_KEY, normalizer);
        }
        Ok(checkpoint::write(&self.nets, &metadata, path, layout)?)
    }

    /// Saves what training needs to continue exactly, with the agent's `optimizer`.
    pub fn save_state(&self, state: &mut TrainingState, optimizer: &ModuleOptimizer) -> Result<()> {
        state.put_value("agent.steps", &self.info.steps);
        state.put_value("agent.rng", &self.rng);
        state.put_value("agent.rollout", &self.rollout);
        state.put_value("agent.normalizer", &self.normalizer);
        state.put_module("networks", &self.nets)?;
        state.put_optimizer("optimizer", optimizer)
    }

    /// Restores what [`save_state`](OnPolicyCore::save_state) wrote; returns the optimizer.
    pub fn load_state(
        &mut self,
        state: &TrainingState,
        optimizer: &ModuleOptimizer,
    ) -> Result<ModuleOptimizer> {
        self.info.steps = state.value("agent.steps")?;
        self.rng = state.value("agent.rng")?;
        let rollout: Rollout = state.value("agent.rollout")?;
        rollout.check(
            self.info.observation_space.flat_dim(),
            self.info.action_space.flat_dim(),
            self.info.action_space.n().unwrap_or(0),
        )?;
        self.rollout = rollout;
        self.pending = None;
        let normalizer: Option<Normalizer> = state.value("agent.normalizer")?;
        self.set_normalizer(normalizer)
            .map_err(|e| Error::Resume(format!("the saved normalisation: {e}")))?;
        self.nets = state.module("networks", self.nets.clone())?;
        self.refresh_acting();
        state.optimizer("optimizer", optimizer.clone())
    }
}

/// Standardises `values` in place with their unbiased std, as PyTorch's `std()` (nothing for
/// fewer than two).
pub fn standardize(values: &mut [f64]) {
    if values.len() < 2 {
        return;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let std = (values.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    values
        .iter_mut()
        .for_each(|x| *x = (*x - mean) / (std + 1e-8));
}

/// `n` indices `0..n` in a random order (Fisher–Yates), as SB3's rollout buffer shuffles.
pub fn permutation(n: usize, rng: &mut impl rand::Rng) -> Vec<usize> {
    use rand::RngExt;
    let mut index: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = rng.random_range(0..=i);
        index.swap(i, j);
    }
    index
}

/// What makes an on-policy algorithm of the [`OnPolicy`] agent: its config and its update
/// on a full rollout (everything else — acting, the rollout, GAE, checkpoints, resume — is
/// the core's).
pub trait OnPolicyLearner: Send + Sized {
    /// Algorithm id.
    const ID: &'static str;
    /// Loss and diagnostic names reported to the metrics.
    const LOSSES: &'static [&'static str];
    /// The hyperparameters.
    type Config: Clone + Serialize + serde::de::DeserializeOwned + Send;

    /// Checks the config and sizes the core from it.
    fn settings(config: &Self::Config) -> Result<OnPolicySettings>;
    /// A learner with a fresh optimiser.
    fn new(config: Self::Config) -> Self;
    /// The config.
    fn config(&self) -> &Self::Config;
    /// The optimiser (saved in resumable checkpoints).
    fn optimizer(&self) -> &ModuleOptimizer;
    /// Replaces the optimiser (from a resumable checkpoint).
    fn set_optimizer(&mut self, optimizer: ModuleOptimizer);
    /// Trains on the core's full rollout ([`OnPolicyCore::take_batch`]) and refreshes its
    /// acting copy; returns the losses.
    fn update(&mut self, core: &mut OnPolicyCore) -> Result<Vec<Loss>>;
}

/// An on-policy agent: the shared core driven by algorithm `L` (PPO, A2C).
pub struct OnPolicy<L: OnPolicyLearner> {
    core: OnPolicyCore,
    learner: L,
}

impl<L: OnPolicyLearner> OnPolicy<L> {
    /// Algorithm id.
    pub const ID: &'static str = L::ID;

    /// A fresh agent for `env` (categorical policy for Discrete actions, Gaussian for Box).
    pub fn new(config: L::Config, env: &dyn crate::env::Env, device: &Device) -> Result<Self> {
        let settings = L::settings(&config)?;
        let info = AgentInfo::new(L::ID, env, settings.seed)?;
        Self::build(config, info, device, None)
    }

    fn build(
        config: L::Config,
        info: AgentInfo,
        device: &Device,
        networks: Option<ActorCriticNets>,
    ) -> Result<Self> {
        let settings = L::settings(&config)?;
        Ok(Self {
            core: OnPolicyCore::new(L::ID, settings, info, device, networks)?,
            learner: L::new(config),
        })
    }

    /// Rebuilds a saved agent.
    pub fn load(path: &std::path::Path, device: &Device) -> Result<Self> {
        let ckpt = checkpoint::Checkpoint::read(path)?;
        let (info, config): (AgentInfo, L::Config) = AgentInfo::read(&ckpt, L::ID)?;
        let settings = L::settings(&config)?;
        let autodiff = device.clone().inner().autodiff();
        let input = ObservationEncoder::new(&info.observation_space).dim();
        let skeleton = OnPolicyCore::init_networks(&settings, input, &info.action_space, &autodiff);
        let normalizer: Option<Normalizer> = match ckpt.metadata.get(NORMALIZATION_KEY) {
            Ok(_) => Some(ckpt.metadata.get_json(NORMALIZATION_KEY)?),
            Err(_) => None,
        };
        let networks = ckpt.load_into(skeleton)?;
        let mut agent = Self::build(config, info, device, Some(networks))?;
        agent.core.set_normalizer(normalizer)?;
        Ok(agent)
    }

    /// The config.
    pub fn config(&self) -> &L::Config {
        self.learner.config()
    }

    /// The shared state: networks, rollout.
    pub fn core(&self) -> &OnPolicyCore {
        &self.core
    }

    /// The algorithm's own part.
    pub fn learner(&self) -> &L {
        &self.learner
    }

    /// `V(s)` of one observation.
    pub fn state_value(&self, observation: &[f32]) -> Result<f32> {
        self.core.state_value(observation)
    }
}

impl<L: OnPolicyLearner> super::Agent for OnPolicy<L> {
    fn info(&self) -> &AgentInfo {
        &self.core.info
    }

    fn begin_training(&mut self, total_steps: u64) {
        self.core.total_steps = self.core.info.steps + total_steps;
    }

    fn act(&mut self, observation: &[f32], deterministic: bool) -> Result<Action> {
        self.core.act(observation, deterministic)
    }

    fn inspect(&mut self, observation: &[f32]) -> Result<super::ActInfo> {
        let action = self.core.act(observation, true)?.to_vec();
        Ok(super::ActInfo {
            action,
            q_values: None,
            mean: self.core.mean(observation)?,
        })
    }

    fn explore(&mut self, observation: &[f32]) -> Result<Action> {
        let mut actions = self.core.explore_batch(observation)?;
        Ok(actions.remove(0))
    }

    fn observe(&mut self, experience: &Experience<'_>) -> Result<Vec<Loss>> {
        self.observe_batch(std::slice::from_ref(experience))
    }

    fn num_envs(&self) -> usize {
        self.core.settings.n_envs
    }

    fn set_action_masks(&mut self, masks: Option<&[bool]>) -> Result<()> {
        self.core.set_action_masks(masks);
        Ok(())
    }

    fn explore_batch(&mut self, observations: &[f32]) -> Result<Vec<Action>> {
        self.core.explore_batch(observations)
    }

    fn observe_batch(&mut self, experiences: &[Experience<'_>]) -> Result<Vec<Loss>> {
        match self.core.record(experiences)? {
            true => self.learner.update(&mut self.core),
            false => Ok(Vec::new()),
        }
    }

    fn loss_names(&self) -> Vec<&'static str> {
        L::LOSSES.to_vec()
    }

    fn write_checkpoint(&self, path: &std::path::Path, layout: Layout) -> Result<()> {
        self.core
            .write_checkpoint(self.learner.config(), path, layout)
    }

    fn non_finite_parameter(&self) -> Option<String> {
        crate::nn::first_non_finite(&self.core.nets)
    }

    fn save_training_state(&self, state: &mut TrainingState) -> Result<()> {
        self.core.save_state(state, self.learner.optimizer())
    }

    fn load_training_state(&mut self, state: &TrainingState) -> Result<()> {
        let optimizer = self.core.load_state(state, self.learner.optimizer())?;
        self.learner.set_optimizer(optimizer);
        Ok(())
    }
}
