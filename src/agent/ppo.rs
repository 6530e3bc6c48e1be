//! Proximal Policy Optimization (Schulman et al. 2017), with the details that make it work as
//! Huang et al. (2022, "The 37 Implementation Details of PPO") list them and
//! Stable-Baselines3 implements them.
//!
//! Each rollout of `n_steps` steps from each of `n_envs` env copies (see
//! [`on_policy`]: GAE(λ) advantages, truncation bootstrapped from the final
//! observation) is trained on for `n_epochs` epochs of shuffled minibatches of `batch_size`:
//!
//! ```text
//!   r(θ) = π_θ(a|s) / π_old(a|s)          Â = (A − mean A) / (std A + 1e-8)   per minibatch
//!   L_clip  = −mean min(r Â, clip(r, 1 − ε, 1 + ε) Â)
//!   L_value = mean (V(s) − R)²            or, with clip_range_vf = ε_v,
//!             mean max((V − R)², (V_old + clip(V − V_old, −ε_v, ε_v) − R)²)
//!   L = L_clip + c_v L_value − c_e mean H(π(·|s))
//! ```
//!
//! one Adam step (ε = 1e-5) per minibatch on the actor and critic together, their gradient's
//! global norm clipped to `max_grad_norm`. The learning rate and ε can anneal linearly to 0
//! over the run (`learning_rate_schedule`, `clip_range_schedule`: SB3's `progress_remaining`,
//! taken after each rollout). With `target_kl`, the epochs stop at the first minibatch whose
//! approximate KL `mean((r − 1) − log r)` exceeds 1.5 × `target_kl` (before its step, as SB3).
//!
//! Value clipping takes the larger of the clipped and unclipped errors, as OpenAI Baselines'
//! `ppo2` and CleanRL do; Stable-Baselines3 regresses the clipped prediction alone. The value
//! loss is SB3's mean squared error (CleanRL halves it), so the zoo's `vf_coef` carries over.

use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use super::Loss;
pub use super::on_policy::Schedule;
use super::on_policy::{
    self, LOG_STD_CLAMP, OnPolicy, OnPolicyCore, OnPolicyLearner, OnPolicySettings, RolloutBatch,
    on_policy_hyperparameters,
};
use crate::config::{ConfigError, Preset, in_range, positive};
use crate::error::Result;
use crate::nn::{FusedAdam, clip_grad_norm, to_vec};

/// Env copies and rollout rows at most (one rollout is held in memory).
pub const MAX_ROLLOUT_ROWS: usize = 1 << 22;

on_policy_hyperparameters! {
    /// PPO hyperparameters (Stable-Baselines3's defaults).
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    pub struct PpoConfig {
        /// Steps per env copy in one rollout.
        n_steps: usize = 2048 => [at_least_one],
        /// Rows per minibatch.
        batch_size: usize = 64 => [at_least_one],
        /// Passes over each rollout.
        n_epochs: usize = 10 => [count],
        /// Adam step size (its value at the start with a linear schedule).
        learning_rate: f64 = 3e-4 => [positive],
        /// GAE's λ.
        gae_lambda: f64 = 0.95 => [in_range(0.0, 1.0)],
        /// The surrogate's clip ε.
        clip_range: f64 = 0.2 => [positive],
        /// How ε moves over the run.
        clip_range_schedule: Schedule = Schedule::Constant,
        /// Clip of the value prediction's change (none: no value clipping).
        clip_range_vf: Option<f64> = None,
        /// Standardise the advantages in each minibatch.
        normalize_advantage: bool = true,
        /// Stop the epochs when the approximate KL passes 1.5 × this (none: never).
        target_kl: Option<f64> = None,
        /// Adam's ε.
        adam_epsilon: f64 = 1e-5 => [positive],
    }
}

impl PpoConfig {
    /// The `[agent]` table of the embedded preset `ppo-<env>`.
    pub fn from_preset(env: &str) -> Result<Self> {
        Ok(Preset::embedded(Ppo::ID, env)?.agent_config()?)
    }

    /// Checks value ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_fields()?;
        check_rollout(self.n_envs, self.n_steps, Some(self.batch_size))?;
        if let Some(clip) = self.clip_range_vf {
            positive("clip_range_vf", clip)?;
        }
        if let Some(kl) = self.target_kl {
            positive("target_kl", kl)?;
        }
        Ok(())
    }
}

/// Refuses a rollout past [`MAX_ROLLOUT_ROWS`] and a minibatch larger than the rollout.
pub(crate) fn check_rollout(
    n_envs: usize,
    n_steps: usize,
    batch_size: Option<usize>,
) -> Result<(), ConfigError> {
    let rows = n_envs.saturating_mul(n_steps);
    if rows > MAX_ROLLOUT_ROWS {
        return Err(ConfigError::Invalid {
            field: "n_steps".into(),
            message: format!(
                "a rollout of n_envs × n_steps = {rows} rows is more than {MAX_ROLLOUT_ROWS}"
            ),
        });
    }
    if let Some(batch) = batch_size
        && batch > rows
    {
        return Err(ConfigError::Invalid {
            field: "batch_size".into(),
            message: format!("{batch} is more than the rollout's n_envs × n_steps = {rows} rows"),
        });
    }
    in_range("n_steps", n_steps as f64, 1.0, MAX_ROLLOUT_ROWS as f64)
}

/// PPO's part of the [`OnPolicy`] agent: its config and its optimiser.
pub struct PpoLearner {
    config: PpoConfig,
    optimizer: ModuleOptimizer,
}

/// A PPO agent.
pub type Ppo = OnPolicy<PpoLearner>;

/// What one update measured, summed over its minibatch steps.
#[derive(Default)]
struct UpdateStats {
    policy: f64,
    value: f64,
    entropy: f64,
    approx_kl: f64,
    clip_fraction: f64,
    steps: usize,
}

impl PpoLearner {
    /// The PPO losses of one minibatch under `core`'s current networks, as tensors:
    /// `(L_clip, L_value, mean entropy, log r)`.
    pub fn minibatch_losses(
        &self,
        core: &OnPolicyCore,
        batch: &RolloutBatch,
        index: &[usize],
        clip_range: f64,
    ) -> (Tensor<1>, Tensor<1>, Tensor<1>, Tensor<2>) {
        let device = &core.devices.autodiff;
        let (x, actions) = batch.rows(index, device);
        let (log_prob, entropy) = core.nets.policy.log_prob_and_entropy_masked(
            x.clone(),
            &actions,
            LOG_STD_CLAMP,
            batch.mask_rows(index).as_deref(),
            device,
        );
        let old_log_prob = RolloutBatch::column(&batch.log_probs, index, device);
        let advantages = self.minibatch_advantages(batch, index, device);
        let log_ratio = log_prob - old_log_prob;
        let ratio = log_ratio.clone().exp();
        let unclipped = ratio.clone() * advantages.clone();
        let clipped = ratio.clamp(1.0 - clip_range, 1.0 + clip_range) * advantages;
        let policy_loss = unclipped.min_pair(clipped).mean().neg();
        let values = core.nets.value.forward(x);
        let returns = RolloutBatch::column(&batch.returns, index, device);
        let error = (values.clone() - returns.clone()).powi_scalar(2);
        let value_loss = match self.config.clip_range_vf {
            None => error.mean(),
            Some(clip) => {
                let old = RolloutBatch::column(&batch.values, index, device);
                let clipped = old.clone() + (values - old).clamp(-clip, clip);
                error.max_pair((clipped - returns).powi_scalar(2)).mean()
            }
        };
        (policy_loss, value_loss, entropy, log_ratio)
    }

    /// The minibatch's advantages, standardised with their unbiased std when
    /// `normalize_advantage` (and there are at least two).
    fn minibatch_advantages(
        &self,
        batch: &RolloutBatch,
        index: &[usize],
        device: &Device,
    ) -> Tensor<2> {
        let mut a: Vec<f64> = index.iter().map(|&i| batch.advantages[i]).collect();
        if self.config.normalize_advantage {
            on_policy::standardize(&mut a);
        }
        let a: Vec<f32> = a.into_iter().map(|x| x as f32).collect();
        Tensor::from_data(TensorData::new(a, [index.len(), 1]), device)
    }
}

impl OnPolicyLearner for PpoLearner {
    const ID: &'static str = "ppo";
    const LOSSES: &'static [&'static str] = &[
        "policy",
        "value",
        "entropy",
        "approx_kl",
        "clip_fraction",
        "explained_variance",
        "learning_rate",
    ];
    type Config = PpoConfig;

    fn settings(config: &PpoConfig) -> Result<OnPolicySettings> {
        config.validate()?;
        Ok(config.settings())
    }

    fn new(config: PpoConfig) -> Self {
        Self {
            optimizer: FusedAdam::new(config.adam_epsilon as f32).init(),
            config,
        }
    }

    fn config(&self) -> &PpoConfig {
        &self.config
    }

    fn optimizer(&self) -> &ModuleOptimizer {
        &self.optimizer
    }

    fn set_optimizer(&mut self, optimizer: ModuleOptimizer) {
        self.optimizer = optimizer;
    }

    /// `n_epochs` passes of shuffled minibatches over the rollout (see the module doc).
    fn update(&mut self, core: &mut OnPolicyCore) -> Result<Vec<Loss>> {
        let batch = core.take_batch()?;
        let progress = core.progress_remaining();
        let lr = (self.config.learning_rate_schedule).at(self.config.learning_rate, progress);
        let clip_range = (self.config.clip_range_schedule).at(self.config.clip_range, progress);
        let mut stats = UpdateStats::default();
        'epochs: for _ in 0..self.config.n_epochs {
            let order = on_policy::permutation(batch.len(), &mut core.rng);
            for index in order.chunks(self.config.batch_size) {
                let (policy_loss, value_loss, entropy, log_ratio) =
                    self.minibatch_losses(core, &batch, index, clip_range);
                let log_ratio: Vec<f32> = to_vec(log_ratio);
                let n = log_ratio.len() as f64;
                // The low-variance estimator of KL(π_old ‖ π): mean((r − 1) − log r).
                let approx_kl = log_ratio
                    .iter()
                    .map(|&r| (r as f64).exp_m1() - r as f64)
                    .sum::<f64>()
                    / n;
                if let Some(target) = self.config.target_kl
                    && approx_kl > 1.5 * target
                {
                    break 'epochs;
                }
                let clipped = log_ratio
                    .iter()
                    .filter(|&&r| (r as f64).exp_m1().abs() > clip_range)
                    .count();
                let loss = policy_loss.clone() + value_loss.clone().mul_scalar(self.config.vf_coef)
                    - entropy.clone().mul_scalar(self.config.ent_coef);
                stats.policy += policy_loss.into_scalar::<f32>() as f64;
                stats.value += value_loss.into_scalar::<f32>() as f64;
                stats.entropy += entropy.into_scalar::<f32>() as f64;
                stats.approx_kl += approx_kl;
                stats.clip_fraction += clipped as f64 / n;
                stats.steps += 1;
                let grads = GradientsParams::from_grads(loss.backward(), &core.nets);
                let grads = clip_grad_norm(&core.nets, grads, self.config.max_grad_norm);
                let nets = std::mem::replace(&mut core.nets, core.acting.clone());
                core.nets = self.optimizer.step(lr, nets, grads);
            }
        }
        core.refresh_acting();
        let mut losses = vec![("learning_rate", lr)];
        if stats.steps > 0 {
            let k = stats.steps as f64;
            losses.extend([
                ("policy", stats.policy / k),
                ("value", stats.value / k),
                ("entropy", stats.entropy / k),
                ("approx_kl", stats.approx_kl / k),
                ("clip_fraction", stats.clip_fraction / k),
            ]);
        }
        // NaN when every return is equal: a diagnostic, not a loss to stop on.
        let explained = on_policy::explained_variance(&batch.values, &batch.returns);
        if explained.is_finite() {
            losses.push(("explained_variance", explained));
        }
        Ok(losses)
    }
}
