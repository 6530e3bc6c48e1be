//! Advantage Actor-Critic (Mnih et al. 2016, synchronous: A2C), as Stable-Baselines3 runs it:
//! a rollout of `n_steps` steps from each of `n_envs` env copies (see
//! [`on_policy`]: GAE(λ) advantages, λ = 1 giving n-step returns
//! bootstrapped at the rollout's end), then one gradient step on all of it:
//!
//! ```text
//!   L = −mean(A · log π(a|s)) + c_v mean (V(s) − R)² − c_e mean H(π(·|s))
//! ```
//!
//! with RMSprop (α = 0.99, ε = 1e-5, PyTorch's form: `θ ← θ − lr g / (√v + ε)`) and the
//! gradient's global norm clipped to `max_grad_norm`.

use burn::optim::{GradientsParams, ModuleOptimizer, RmsPropConfig};
use serde::{Deserialize, Serialize};

use super::Loss;
use super::on_policy::{
    self, LOG_STD_CLAMP, OnPolicy, OnPolicyCore, OnPolicyLearner, OnPolicySettings, RolloutBatch,
    on_policy_hyperparameters,
};
use super::ppo::check_rollout;
use crate::config::{ConfigError, Preset};
use crate::error::Result;
use crate::nn::{FusedAdam, clip_grad_norm};

/// The optimiser of an A2C update.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum A2cOptimizer {
    /// RMSprop (α = 0.99, ε = `optimizer_epsilon`), SB3's default.
    #[default]
    RmsProp,
    /// Adam (ε = `optimizer_epsilon`).
    Adam,
}

on_policy_hyperparameters! {
    /// A2C hyperparameters (Stable-Baselines3's defaults).
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    pub struct A2cConfig {
        /// Steps per env copy in one rollout.
        n_steps: usize = 5 => [at_least_one],
        /// Step size (its value at the start with a linear schedule).
        learning_rate: f64 = 7e-4 => [positive],
        /// GAE's λ (1: n-step returns).
        gae_lambda: f64 = 1.0 => [in_range(0.0, 1.0)],
        /// Standardise the advantages of each rollout.
        normalize_advantage: bool = false,
        /// The optimiser.
        optimizer: A2cOptimizer = A2cOptimizer::RmsProp,
        /// The optimiser's ε.
        optimizer_epsilon: f64 = 1e-5 => [positive],
    }
}

impl A2cConfig {
    /// The `[agent]` table of the embedded preset `a2c-<env>`.
    pub fn from_preset(env: &str) -> Result<Self> {
        Ok(Preset::embedded(A2c::ID, env)?.agent_config()?)
    }

    /// Checks value ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_fields()?;
        check_rollout(self.n_envs, self.n_steps, None)
    }

    fn optimizer(&self) -> ModuleOptimizer {
        let epsilon = self.optimizer_epsilon as f32;
        match self.optimizer {
            A2cOptimizer::RmsProp => RmsPropConfig::new()
                .with_alpha(0.99)
                .with_momentum(0.0)
                .with_epsilon(epsilon)
                .init(),
            A2cOptimizer::Adam => FusedAdam::new(epsilon).init(),
        }
    }
}

/// A2C's part of the [`OnPolicy`] agent: its config and its optimiser.
pub struct A2cLearner {
    config: A2cConfig,
    optimizer: ModuleOptimizer,
}

/// An A2C agent.
pub type A2c = OnPolicy<A2cLearner>;

impl OnPolicyLearner for A2cLearner {
    const ID: &'static str = "a2c";
    const LOSSES: &'static [&'static str] = &[
        "policy",
        "value",
        "entropy",
        "explained_variance",
        "learning_rate",
    ];
    type Config = A2cConfig;

    fn settings(config: &A2cConfig) -> Result<OnPolicySettings> {
        config.validate()?;
        Ok(config.settings())
    }

    fn new(config: A2cConfig) -> Self {
        Self {
            optimizer: config.optimizer(),
            config,
        }
    }

    fn config(&self) -> &A2cConfig {
        &self.config
    }

    fn optimizer(&self) -> &ModuleOptimizer {
        &self.optimizer
    }

    fn set_optimizer(&mut self, optimizer: ModuleOptimizer) {
        self.optimizer = optimizer;
    }

    /// One gradient step on the whole rollout (see the module doc).
    fn update(&mut self, core: &mut OnPolicyCore) -> Result<Vec<Loss>> {
        let mut batch = core.take_batch()?;
        let progress = core.progress_remaining();
        let lr = (self.config.learning_rate_schedule).at(self.config.learning_rate, progress);
        if self.config.normalize_advantage {
            on_policy::standardize(&mut batch.advantages);
        }
        let device = &core.devices.autodiff;
        let all: Vec<usize> = (0..batch.len()).collect();
        let (x, actions) = batch.rows(&all, device);
        let (log_prob, entropy) = core.nets.policy.log_prob_and_entropy_masked(
            x.clone(),
            &actions,
            LOG_STD_CLAMP,
            batch.mask_rows(&all).as_deref(),
            device,
        );
        let advantages = RolloutBatch::column(&batch.advantages, &all, device);
        let policy_loss = (log_prob * advantages).mean().neg();
        let returns = RolloutBatch::column(&batch.returns, &all, device);
        let value_loss = (core.nets.value.forward(x) - returns).powi_scalar(2).mean();
        let loss = policy_loss.clone() + value_loss.clone().mul_scalar(self.config.vf_coef)
            - entropy.clone().mul_scalar(self.config.ent_coef);
        let mut losses = vec![
            ("policy", policy_loss.into_scalar::<f32>() as f64),
            ("value", value_loss.into_scalar::<f32>() as f64),
            ("entropy", entropy.into_scalar::<f32>() as f64),
            ("learning_rate", lr),
        ];
        let grads = GradientsParams::from_grads(loss.backward(), &core.nets);
        let grads = clip_grad_norm(&core.nets, grads, self.config.max_grad_norm);
        let nets = std::mem::replace(&mut core.nets, core.acting.clone());
        core.nets = self.optimizer.step(lr, nets, grads);
        core.refresh_acting();
        // NaN when every return is equal: a diagnostic, not a loss to stop on.
        let explained = on_policy::explained_variance(&batch.values, &batch.returns);
        if explained.is_finite() {
            losses.push(("explained_variance", explained));
        }
        Ok(losses)
    }
}
