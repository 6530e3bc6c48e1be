//! Diff-SR on Pendulum-v1: TD3 on a score-matching spectral representation ψ(s, a), through the
//! library API.
//!
//! `cargo run --release --example diffsr_pendulum [steps]`

use cinder::agent::{DiffSr, DiffSrConfig};
use cinder::config::Backend;
use cinder::env::make;
use cinder::train::{TrainConfig, Trainer, evaluate};

fn main() -> cinder::Result<()> {
    let steps = std::env::args()
        .nth(1)
        .map(|s| s.parse().expect("steps must be a number"))
        .unwrap_or(30_000);
    let device = Backend::Flex.device();
    let mut env = make("Pendulum-v1")?;
    // The preset's representation (ψ, score network, noise schedule) and TD3 settings.
    let config = DiffSrConfig::from_preset("Pendulum-v1")?;
    let mut agent = DiffSr::new(config, env.as_ref(), &device)?;
    let train = TrainConfig {
        total_steps: steps,
        eval_freq: 2_500,
        eval_episodes: 10,
        progress: true,
        ..TrainConfig::default()
    };
    let report = Trainer::new(train)
        .run_dir("runs/example-diffsr")
        .run(&mut agent, env.as_mut())?;
    println!("{} steps in {:.0} s", report.steps, report.wall_time_s);

    let obs = env.reset(Some(7));
    let features = agent.features(&obs, &[0.0])?;
    println!(
        "ψ(s, 0) has {} components; Q = {:?}",
        features.len(),
        agent.q_values(&obs, &[0.0])?
    );
    let result = evaluate(&mut agent, env.as_mut(), 20, 0, true)?;
    println!(
        "final policy: {:.1} ± {:.1} over 20 episodes",
        result.mean, result.std
    );
    Ok(())
}
