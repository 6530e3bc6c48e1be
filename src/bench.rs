//! Benchmarks that print figures (`cinder bench …`); results are recorded in
//! docs/performance.md, never asserted in tests.

use std::time::Instant;

use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use serde::Serialize;

use crate::env::{make, registered};
use crate::error::Result;

/// Steps per second of one env under uniformly random actions.
#[derive(Clone, Debug, Serialize)]
pub struct EnvBenchResult {
    /// Env id.
    pub env: String,
    /// Steps run (resets included in the timing).
    pub steps: u64,
    /// Wall seconds.
    pub seconds: f64,
    /// Steps per second.
    pub steps_per_s: f64,
}

/// Steps `env_id` (made by the registry, time limit included) `steps` times with random
/// actions, resetting at episode ends, and times it.
pub fn bench_env(env_id: &str, steps: u64, seed: u64) -> Result<EnvBenchResult> {
    let mut env = make(env_id)?;
    let space = env.action_space().clone();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    env.reset(Some(seed));
    let start = Instant::now();
    for _ in 0..steps {
        let action = space.sample(&mut rng);
        let step = env.step(&action)?;
        if step.done() {
            env.reset(None);
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    Ok(EnvBenchResult {
        env: env_id.to_string(),
        steps,
        seconds,
        steps_per_s: steps as f64 / seconds.max(1e-12),
    })
}

/// [`bench_env`] for every registered env.
pub fn bench_all_envs(steps: u64, seed: u64) -> Result<Vec<EnvBenchResult>> {
    registered()
        .iter()
        .map(|info| bench_env(info.id, steps, seed))
        .collect()
}
