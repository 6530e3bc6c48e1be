//! PPO on eight CartPole-v1 copies with rl-baselines3-zoo's hyperparameters, through the
//! library API; then A2C on the same copies, stepped on a thread pool.
//!
//! `cargo run --release --example ppo_cartpole [steps]`

use cinder::agent::{A2c, A2cConfig, Agent, Ppo, PpoConfig};
use cinder::config::Backend;
use cinder::env::{VecEnv, make};
use cinder::train::{TrainConfig, Trainer, evaluate};

fn main() -> cinder::Result<()> {
    let steps = std::env::args()
        .nth(1)
        .map(|s| s.parse().expect("steps must be a number"))
        .unwrap_or(100_000);
    let device = Backend::Flex.device();
    let mut env = make("CartPole-v1")?;

    // The preset's [agent] table: 8 copies × 32 steps, 20 epochs of 256, lr and clip annealed.
    let config = PpoConfig::from_preset("CartPole-v1")?;
    let mut agent = Ppo::new(config, env.as_ref(), &device)?;

    // The trainer makes the other seven copies from the env's spec (copy i seeded s + i).
    let train = TrainConfig {
        total_steps: steps,
        eval_freq: 10_000,
        eval_episodes: 10,
        progress: true,
        ..TrainConfig::default()
    };
    let report = Trainer::new(train.clone())
        .run_dir("runs/example-ppo")
        .run(&mut agent, env.as_mut())?;
    println!(
        "PPO: {} steps in {:.1} s ({:.0} steps/s)",
        report.steps, report.wall_time_s, report.steps_per_s
    );
    let obs = env.reset(Some(42));
    println!("V at a start state: {:.2}", agent.state_value(&obs)?);
    let result = evaluate(&mut agent, env.as_mut(), 20, 0, true)?;
    println!(
        "PPO policy: {:.1} ± {:.1} over 20 episodes",
        result.mean, result.std
    );

    // A2C collecting from a vector env of its own, its copies split over two threads.
    let config = A2cConfig::from_preset("CartPole-v1")?;
    let mut copies = VecEnv::make("CartPole-v1", config.n_envs)?.with_threads(2)?;
    let mut a2c = A2c::new(config, env.as_ref(), &device)?;
    Trainer::new(train)
        .run_dir("runs/example-a2c")
        .run_vec(&mut a2c, &mut copies)?;
    let result = evaluate(&mut a2c, env.as_mut(), 20, 0, true)?;
    println!(
        "A2C policy: {:.1} ± {:.1} over 20 episodes",
        result.mean, result.std
    );

    // The checkpoint rebuilds the agent on its own.
    let path = std::path::Path::new("runs/example-ppo/final.safetensors");
    agent.save(path)?;
    let mut reloaded = Ppo::load(path, &device)?;
    assert_eq!(reloaded.act(&obs, true)?, agent.act(&obs, true)?);
    Ok(())
}
