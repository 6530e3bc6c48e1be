//! The factored transition model of CTRL-SR and SPEDER: a feature map of the state-action
//! pair, one of the next state, and a linear reward read-out,
//!
//! ```text
//!   T(s' | s, a) = φ(s, a)ᵀ μ(s'),      r(s, a) = φ(s, a)ᵀ θ_r
//! ```
//!
//! (the linear / low-rank MDP the lecture starts from). Under it every Q-function is linear in
//! `φ`: `Q(s, a) = r(s, a) + γ φ(s, a)ᵀ ∫ μ(s') V(s') ds'`. SPEDER's loss fits `T / ρ' ≈ φᵀμ`,
//! which keeps that linearity; CTRL-SR's InfoNCE fits `log(T / ρ') ≈ φᵀμ + c(s, a)`, a
//! log-linear model for which it does not hold. The two agents differ only in the
//! loss that fits `φ, μ`: [`contrastive`](super::contrastive) (InfoNCE, CTRL-SR) and
//! [`spectral`](super::spectral) (SPEDER). Both take the features of one batch,
//! `Φ = [φ(s_i, a_i)]_i` and `M = [μ(s'_i)]_i`, and use the other rows as samples independent
//! of row `i`.

use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::nn::{Activation, InitRng, Mlp, MlpConfig, linear};

/// Sizes of a [`BilinearModel`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BilinearModelConfig {
    /// State dimension `|s|`.
    pub state_dim: usize,
    /// Action dimension.
    pub action_dim: usize,
    /// Feature dimension `d` of `φ` and `μ`.
    pub feature_dim: usize,
    /// Hidden widths of the `φ` network.
    pub phi_hidden: Vec<usize>,
    /// Hidden widths of the `μ` network.
    pub mu_hidden: Vec<usize>,
    /// Nonlinearity of the hidden layers.
    pub activation: Activation,
}

/// `φ(s, a)`, `μ(s')` and the reward weights `θ_r`.
#[derive(Module, Debug)]
pub struct BilinearModel {
    /// `[s, a] ↦ φ ∈ R^d`.
    pub phi: Mlp,
    /// `s' ↦ μ ∈ R^d`.
    pub mu: Mlp,
    /// `φ ↦ φᵀ θ_r + b` (keeps the reward in the span of `φ`).
    pub reward: Linear,
}

impl BilinearModel {
    /// A model with weights drawn from `rng` (`φ`, then `μ`, then `θ_r`).
    pub fn new(config: &BilinearModelConfig, rng: &mut impl InitRng, device: &Device) -> Self {
        let (n, d) = (config.state_dim, config.feature_dim);
        Self {
            phi: MlpConfig::new(
                n + config.action_dim,
                &config.phi_hidden,
                d,
                config.activation,
            )
            .init(rng, device),
            mu: MlpConfig::new(n, &config.mu_hidden, d, config.activation).init(rng, device),
            reward: linear(d, 1, rng, device),
        }
    }

    /// `φ(s, a)`, `[batch, d]`.
    pub fn features(&self, states: Tensor<2>, actions: Tensor<2>) -> Tensor<2> {
        self.phi.forward(Tensor::cat(vec![states, actions], 1))
    }

    /// `μ(s')`, `[batch, d]`.
    pub fn next_features(&self, next_states: Tensor<2>) -> Tensor<2> {
        self.mu.forward(next_states)
    }

    /// The reward head's mean squared error `mean (φᵀθ_r + b − r)²` (`[1]`) for features `φ`
    /// `[batch, d]` and rewards `[batch, 1]`.
    pub fn reward_error(&self, phi: Tensor<2>, rewards: Tensor<2>) -> Tensor<1> {
        (self.reward.forward(phi) - rewards).powi_scalar(2).mean()
    }
}
