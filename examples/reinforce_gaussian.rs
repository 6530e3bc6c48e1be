//! REINFORCE with a Gaussian policy on ContinuousCartPole-v0 (force 10·a, a ∈ [-1, 1]).
//!
//! `cargo run --release --example reinforce_gaussian [steps]`

use cinder::agent::{Reinforce, ReinforceConfig};
use cinder::config::Backend;
use cinder::env::make;
use cinder::train::{TrainConfig, Trainer, evaluate};

fn main() -> cinder::Result<()> {
    let steps = std::env::args()
        .nth(1)
        .map_or(300_000, |s| s.parse().expect("steps must be a number"));
    let mut env = make("ContinuousCartPole-v0")?;
    // Reward-to-go minus a learned baseline, standardised; 8 episodes per update.
    let config = ReinforceConfig::from_preset("ContinuousCartPole-v0")?;
    let mut agent = Reinforce::new(config, env.as_ref(), &Backend::Flex.device())?;
    let train = TrainConfig {
        total_steps: steps,
        eval_freq: 10_000,
        eval_episodes: 10,
        progress: true,
        ..TrainConfig::default()
    };
    Trainer::new(train)
        .run_dir("runs/example-reinforce-gaussian")
        .run(&mut agent, env.as_mut())?;

    let obs = env.reset(Some(3));
    println!(
        "policy mean {:?}, sigma {:?}",
        agent.distribution(&obs)?,
        agent
            .log_std()
            .map(|l| l.iter().map(|v| v.exp()).collect::<Vec<_>>())
    );
    let result = evaluate(&mut agent, env.as_mut(), 20, 0, true)?;
    println!(
        "deterministic (mean action): {:.1} ± {:.1} over 20 episodes",
        result.mean, result.std
    );
    Ok(())
}
