//! POWR (policy mirror descent with a kernel world model) on Taxi-v4, through the library API.
//!
//! `cargo run --release --example powr_taxi [steps]`

use std::path::Path;

use cinder::agent::{Agent, Powr, PowrConfig};
use cinder::config::Backend;
use cinder::env::make;
use cinder::train::{TrainConfig, Trainer, evaluate};

fn main() -> cinder::Result<()> {
    let steps = std::env::args()
        .nth(1)
        .map(|s| s.parse().expect("steps must be a number"))
        .unwrap_or(30_000);
    let device = Backend::Flex.device();
    let mut env = make("Taxi-v4")?;

    // The preset's [agent] table: Dirac kernel, λ = 1e-6, η, γ = 0.99, refit every few episodes.
    let config = PowrConfig::from_preset("Taxi-v4")?;
    let mut agent = Powr::new(config, env.as_ref(), &device)?;

    // Collect episodes with the current policy; after every `episodes_per_refit` of them the
    // world model is refit on all data and PMD steps improve the policy in closed form.
    let train = TrainConfig {
        total_steps: steps,
        eval_freq: 5_000,
        eval_episodes: 100,
        progress: true,
        ..TrainConfig::default()
    };
    let report = Trainer::new(train)
        .run_dir("runs/example-powr-taxi")
        .run(&mut agent, env.as_mut())?;
    println!(
        "trained {} steps in {:.1} s: {} world-model fits, {} transitions, {} policy centers",
        report.steps,
        report.wall_time_s,
        agent.fits(),
        agent.transitions(),
        agent.centers()
    );

    // The policy is softmax(η Σ_t q_t); inspect shows Σ_t q_t at a start state.
    let obs = env.reset(Some(42));
    println!("Σ q at a start state: {:?}", agent.inspect(&obs)?.q_values);
    let result = evaluate(&mut agent, env.as_mut(), 100, 0, true)?;
    println!(
        "greedy policy: {:.2} ± {:.2} over 100 episodes (the optimum is 7.93)",
        result.mean, result.std
    );

    // The checkpoint (landmarks, coefficients, kernel) rebuilds the policy on its own.
    let path = Path::new("runs/example-powr-taxi/final.safetensors");
    agent.save(path)?;
    let mut reloaded = Powr::load(path, &device)?;
    assert_eq!(reloaded.act(&obs, true)?, agent.act(&obs, true)?);
    Ok(())
}
