//! REINFORCE with a softmax policy on CartPole-v1: the lecture's "cross-entropy weighted by
//! the sum of rewards", with reward-to-go and a learned baseline.
//!
//! `cargo run --release --example reinforce_categorical [steps]`

use cinder::agent::{Reinforce, ReinforceConfig};
use cinder::config::Backend;
use cinder::env::make;
use cinder::train::{TrainConfig, Trainer, evaluate};

fn main() -> cinder::Result<()> {
    let steps = std::env::args()
        .nth(1)
        .map_or(200_000, |s| s.parse().expect("steps must be a number"));
    let mut env = make("CartPole-v1")?;
    let config = ReinforceConfig::from_preset("CartPole-v1")?;
    let mut agent = Reinforce::new(config, env.as_ref(), &Backend::Flex.device())?;
    let train = TrainConfig {
        total_steps: steps,
        eval_freq: 10_000,
        eval_episodes: 10,
        progress: true,
        ..TrainConfig::default()
    };
    Trainer::new(train)
        .run_dir("runs/example-reinforce-categorical")
        .run(&mut agent, env.as_mut())?;

    let obs = env.reset(Some(3));
    println!(
        "action probabilities at a start state: {:?}",
        agent.distribution(&obs)?
    );
    let result = evaluate(&mut agent, env.as_mut(), 20, 0, true)?;
    println!(
        "greedy policy: {:.1} ± {:.1} over 20 episodes",
        result.mean, result.std
    );
    Ok(())
}
