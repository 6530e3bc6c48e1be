//! TD3 (Fujimoto, van Hoof & Meger 2018): DDPG with three fixes against value
//! overestimation, run by the deterministic actor-critic core ([`ActorCritic`]):
//!
//! ```text
//!   twin critics:      y = r + γ (1 − d) min(Q_θ1⁻(x', a'), Q_θ2⁻(x', a'))
//!   target smoothing:  a' = clip(μ_ω⁻(x') + clip(ε, −c, c), −1, 1),   ε ~ N(0, σ²)
//!   delayed updates:   actor and targets every `policy_delay` critic updates
//! ```
//!
//! Both critics regress on the same target; the actor follows the first critic.

use std::path::Path;

use burn::tensor::Device;

use super::actor_critic::{ActorCritic, ActorCriticConfig};
use crate::env::Env;
use crate::error::Result;

/// Algorithm id.
pub const ID: &str = "td3";

/// TD3 with Stable-Baselines3's defaults: two critics, policy delay 2, smoothing noise 0.2
/// clipped at 0.5 (the rest as DDPG's).
pub fn defaults() -> ActorCriticConfig {
    ActorCriticConfig {
        n_critics: 2,
        policy_delay: 2,
        target_policy_noise: 0.2,
        target_noise_clip: 0.5,
        ..ActorCriticConfig::default()
    }
}

/// TD3's constructors.
pub struct Td3;

impl Td3 {
    /// Algorithm id.
    pub const ID: &'static str = ID;

    /// A TD3 agent.
    pub fn agent(config: ActorCriticConfig, env: &dyn Env, device: &Device) -> Result<ActorCritic> {
        ActorCritic::create(ID, config, env, device)
    }

    /// Loads a TD3 checkpoint.
    pub fn load(path: &Path, device: &Device) -> Result<ActorCritic> {
        ActorCritic::load_as(ID, path, device)
    }
}
