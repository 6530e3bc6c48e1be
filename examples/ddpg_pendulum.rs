//! DDPG on Pendulum-v1 with rl-baselines3-zoo's hyperparameters, through the library API.
//!
//! `cargo run --release --example ddpg_pendulum [steps]`

use cinder::agent::{ActorCriticConfig, Agent, Ddpg};
use cinder::config::Backend;
use cinder::env::make;
use cinder::train::{TrainConfig, Trainer, evaluate};

fn main() -> cinder::Result<()> {
    let steps = std::env::args()
        .nth(1)
        .map(|s| s.parse().expect("steps must be a number"))
        .unwrap_or(20_000);
    let device = Backend::Flex.device();
    let mut env = make("Pendulum-v1")?;
    // gamma 0.98, 10k warm-up steps, Gaussian noise 0.1, [400, 300] networks, tau 0.005 …
    let config = ActorCriticConfig::from_preset("ddpg", "Pendulum-v1")?;
    let mut agent = Ddpg::agent(config, env.as_ref(), &device)?;
    let train = TrainConfig {
        total_steps: steps,
        eval_freq: 2_000,
        eval_episodes: 10,
        progress: true,
        ..TrainConfig::default()
    };
    let report = Trainer::new(train)
        .run_dir("runs/example-ddpg")
        .run(&mut agent, env.as_mut())?;
    println!("{} steps in {:.0} s", report.steps, report.wall_time_s);

    let obs = env.reset(Some(7));
    println!("torque at a start state: {:?}", agent.act(&obs, true)?);
    let result = evaluate(&mut agent, env.as_mut(), 20, 0, true)?;
    println!(
        "final policy: {:.1} ± {:.1} over 20 episodes",
        result.mean, result.std
    );
    Ok(())
}
