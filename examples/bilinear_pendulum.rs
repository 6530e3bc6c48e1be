//! CTRL-SR or SPEDER on Pendulum-v1: TD3 on features φ(s, a) of the factorisation
//! T(s' | s, a) = φ(s, a)ᵀμ(s'), learned by InfoNCE (CTRL-SR) or the spectral loss (SPEDER),
//! through the library API.
//!
//! `cargo run --release --example bilinear_pendulum [ctrlsr|speder] [steps]`

use cinder::agent::{Agent, CtrlSr, Speder};
use cinder::config::Backend;
use cinder::env::make;
use cinder::train::{TrainConfig, Trainer, evaluate};

fn main() -> cinder::Result<()> {
    let mut args = std::env::args().skip(1);
    let algo = args.next().unwrap_or_else(|| "ctrlsr".into());
    let steps = args
        .next()
        .map(|s| s.parse().expect("steps must be a number"))
        .unwrap_or(30_000);
    let device = Backend::Flex.device();
    let mut env = make("Pendulum-v1")?;
    // The preset's representation and TD3 settings.
    let mut agent: Box<dyn Agent> = match algo.as_str() {
        "speder" => Box::new(Speder::new(
            Speder::preset("Pendulum-v1")?,
            env.as_ref(),
            &device,
        )?),
        _ => Box::new(CtrlSr::new(
            CtrlSr::preset("Pendulum-v1")?,
            env.as_ref(),
            &device,
        )?),
    };
    let train = TrainConfig {
        total_steps: steps,
        eval_freq: 2_500,
        eval_episodes: 10,
        progress: true,
        ..TrainConfig::default()
    };
    let report = Trainer::new(train)
        .run_dir(format!("runs/example-{algo}"))
        .run(agent.as_mut(), env.as_mut())?;
    println!("{} steps in {:.0} s", report.steps, report.wall_time_s);
    let result = evaluate(agent.as_mut(), env.as_mut(), 20, 0, true)?;
    println!(
        "final policy: {:.1} ± {:.1} over 20 episodes",
        result.mean, result.std
    );
    Ok(())
}
