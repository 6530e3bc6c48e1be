//! SPEDE on Pendulum-v1 or MountainCarContinuous-v0 through the library API: TD3 with critics
//! linear in the random-Fourier features of a learned dynamics model, and Thompson sampling of
//! the critic's linear weights once per episode. Prints how often the posterior draw changed
//! the action the actor would have taken, then evaluates the deterministic actor.
//!
//! `cargo run --release --example spede [Pendulum-v1|MountainCarContinuous-v0] [steps]`

use cinder::agent::{Agent, Spede, SpedeConfig};
use cinder::config::Backend;
use cinder::env::make;
use cinder::train::{TrainConfig, Trainer, evaluate};

fn main() -> cinder::Result<()> {
    let mut args = std::env::args().skip(1);
    let env_id = args.next().unwrap_or_else(|| "Pendulum-v1".into());
    let steps = args
        .next()
        .map(|s| s.parse().expect("steps must be a number"))
        .unwrap_or(30_000);
    let device = Backend::Flex.device();
    let mut env = make(&env_id)?;
    // The preset's model, features, posterior and TD3 settings.
    let mut agent = Spede::new(SpedeConfig::from_preset(&env_id)?, env.as_ref(), &device)?;
    let train = TrainConfig {
        total_steps: steps,
        eval_freq: 5_000,
        eval_episodes: 10,
        progress: true,
        ..TrainConfig::default()
    };
    let report = Trainer::new(train)
        .run_dir(format!("runs/example-spede-{env_id}"))
        .run(&mut agent, env.as_mut())?;
    println!("{} steps in {:.0} s", report.steps, report.wall_time_s);

    // Where the Thompson draw leads: over one episode, the share of steps whose explored action
    // (before the action noise) is not the actor's.
    let mut observation = env.reset(Some(0));
    let (mut differ, mut total) = (0, 0);
    loop {
        let actor = agent.act(&observation, true)?.to_vec();
        let explored = agent.explore(&observation)?;
        let step = env.step(&explored)?;
        differ += usize::from(
            explored
                .to_vec()
                .iter()
                .zip(&actor)
                .any(|(a, b)| (a - b).abs() > 0.5),
        );
        total += 1;
        if step.terminated || step.truncated {
            break;
        }
        observation = step.observation;
    }
    println!("one exploring episode: {differ} of {total} actions away from the actor's by > 0.5");
    let result = evaluate(&mut agent, env.as_mut(), 20, 0, true)?;
    println!(
        "final policy: {:.1} ± {:.1} over 20 episodes",
        result.mean, result.std
    );
    Ok(())
}
