//! DDPG (Lillicrap et al. 2015), run by the deterministic actor-critic core
//! ([`ActorCritic`]) with one critic, no target smoothing and no delay.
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
//! TD3 ([`td3`](super::td3)) is the same core with twin critics, target smoothing and a delayed
//! actor.

use std::path::Path;

use burn::tensor::Device;

use super::actor_critic::{ActorCritic, ActorCriticConfig};
use crate::env::Env;
use crate::error::Result;

/// Algorithm id.
pub const ID: &str = "ddpg";

/// DDPG with Stable-Baselines3's defaults: the core's, with one critic, no target smoothing
/// and no delay.
pub fn defaults() -> ActorCriticConfig {
    ActorCriticConfig::default()
}

impl ActorCriticConfig {
    /// DDPG with Stable-Baselines3's defaults (see [`defaults`]).
    pub fn ddpg() -> Self {
        defaults()
    }
}

/// DDPG's algorithm id and constructors.
pub struct Ddpg;

impl Ddpg {
    /// Algorithm id.
    pub const ID: &'static str = ID;

    /// A DDPG agent.
    pub fn agent(config: ActorCriticConfig, env: &dyn Env, device: &Device) -> Result<ActorCritic> {
        ActorCritic::create(ID, config, env, device)
    }

    /// Loads a DDPG checkpoint.
    pub fn load(path: &Path, device: &Device) -> Result<ActorCritic> {
        ActorCritic::load_as(ID, path, device)
    }
}
