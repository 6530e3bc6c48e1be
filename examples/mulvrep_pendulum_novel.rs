//! μLV-Rep on PendulumNoVel-v1 (the pendulum with its velocity hidden): a transformer over
//! 4-step windows of (observation, previous action), an ELBO latent-variable representation,
//! and TD3 on top, through the library API.
//!
//! `cargo run --release --example mulvrep_pendulum_novel [steps]`

use cinder::agent::{MuLvRep, MuLvRepConfig};
use cinder::config::Backend;
use cinder::env::wrappers::HistoryWindow;
use cinder::env::{Env, make};
use cinder::train::{TrainConfig, Trainer, evaluate};

fn main() -> cinder::Result<()> {
    let steps = std::env::args()
        .nth(1)
        .map(|s| s.parse().expect("steps must be a number"))
        .unwrap_or(50_000);
    let device = Backend::Flex.device();
    let config = MuLvRepConfig::from_preset("PendulumNoVel-v1")?;
    // The agent reads windows of the last L steps: wrap the env so that it emits them.
    let mut env = HistoryWindow::new(make("PendulumNoVel-v1")?, config.window_len)?;
    let mut agent = MuLvRep::new(config, &env, &device)?;
    let train = TrainConfig {
        total_steps: steps,
        eval_freq: 2_500,
        eval_episodes: 10,
        progress: true,
        ..TrainConfig::default()
    };
    let report = Trainer::new(train)
        .run_dir("runs/example-mulvrep")
        .run(&mut agent, &mut env)?;
    println!("{} steps in {:.0} s", report.steps, report.wall_time_s);

    // A window is L tokens [observation, previous action, valid], oldest first.
    let window = env.reset(Some(7));
    println!(
        "window of {} numbers -> torque {:?}, Q = {:?}",
        window.len(),
        agent.policy(&window)?,
        agent.q_values(&window, &[0.0])?
    );
    let result = evaluate(&mut agent, &mut env, 20, 0, true)?;
    println!(
        "final policy: {:.1} ± {:.1} over 20 episodes",
        result.mean, result.std
    );
    Ok(())
}
