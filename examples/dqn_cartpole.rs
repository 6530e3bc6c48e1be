//! DQN on CartPole-v1 with rl-baselines3-zoo's hyperparameters, through the library API.
//!
//! `cargo run --release --example dqn_cartpole [steps]`

use cinder::agent::{Agent, Dqn, DqnConfig};
use cinder::config::Backend;
use cinder::env::make;
use cinder::train::{TrainConfig, Trainer, evaluate};

fn main() -> cinder::Result<()> {
    let steps = std::env::args()
        .nth(1)
        .map(|s| s.parse().expect("steps must be a number"))
        .unwrap_or(50_000);
    let device = Backend::Flex.device();
    let mut env = make("CartPole-v1")?;

    // The preset's [agent] table: lr 2.3e-3, batch 64, 256x256 ReLU, Huber, target every 10 steps…
    let config = DqnConfig::from_preset("CartPole-v1")?;
    let mut agent = Dqn::new(config, env.as_ref(), &device)?;

    // Train with a deterministic evaluation every 5k steps; metrics and checkpoints go to runs/.
    let train = TrainConfig {
        total_steps: steps,
        eval_freq: 5_000,
        eval_episodes: 10,
        progress: true,
        ..TrainConfig::default()
    };
    let report = Trainer::new(train)
        .run_dir("runs/example-dqn")
        .run(&mut agent, env.as_mut())?;
    println!(
        "trained {} steps in {:.1} s ({:.0} steps/s)",
        report.steps, report.wall_time_s, report.steps_per_s
    );

    // Act with the trained Q-network and score it on 20 fresh episodes.
    let obs = env.reset(Some(42));
    println!("Q-values at a start state: {:?}", agent.q_values(&obs)?);
    let result = evaluate(&mut agent, env.as_mut(), 20, 0, true)?;
    println!(
        "final policy: {:.1} ± {:.1} over 20 episodes",
        result.mean, result.std
    );

    // The checkpoint rebuilds the agent on its own.
    agent.save(std::path::Path::new("runs/example-dqn/final.safetensors"))?;
    let mut reloaded = Dqn::load(
        std::path::Path::new("runs/example-dqn/final.safetensors"),
        &device,
    )?;
    assert_eq!(reloaded.act(&obs, true)?, agent.act(&obs, true)?);
    Ok(())
}
