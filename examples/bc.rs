//! Behaviour cloning against the number of demonstrated episodes: the shipped expert
//! (DQN on CartPole-v1, SAC on Pendulum-v1) is recorded for 20 episodes, BC is fitted on the
//! first 1, 2, 5, 10 and 20 of them with seeds 0–2, and each clone is evaluated over 20
//! episodes. Prints a Markdown table and draws docs/img/bc-<env>.svg.
//!
//! `cargo run --release --example bc -- CartPole-v1` (or `Pendulum-v1`).

use cinder::agent::{Bc, BcConfig, load};
use cinder::config::Backend;
use cinder::data::Demonstrations;
use cinder::env::make;
use cinder::plot::{PlotOptions, Series, plot};
use cinder::train::{TrainConfig, Trainer, evaluate};

const DEMO_EPISODES: [usize; 5] = [1, 2, 5, 10, 20];
const SEEDS: [u64; 3] = [0, 1, 2];

fn main() -> cinder::Result<()> {
    let env_id = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "CartPole-v1".into());
    let expert_path = match env_id.as_str() {
        "CartPole-v1" => "models/dqn-CartPole-v1.safetensors",
        "Pendulum-v1" => "models/sac-Pendulum-v1.safetensors",
        other => {
            return Err(cinder::config::ConfigError::Invalid {
                field: "env".into(),
                message: format!("no shipped expert for {other}; use CartPole-v1 or Pendulum-v1"),
            }
            .into());
        }
    };
    let device = Backend::Flex.device();
    let mut expert = load(expert_path.as_ref(), &device)?;
    let mut env = make(&env_id)?;
    let all = Demonstrations::record(expert.as_mut(), env.as_mut(), 20, 0, false)?;
    let expert_returns = all.episode_returns();
    let expert_mean = expert_returns.iter().sum::<f64>() / expert_returns.len() as f64;
    // The evaluation starts differ from the recorded ones (seeds 0–19).
    let expert_eval = evaluate(expert.as_mut(), env.as_mut(), 20, 1_000_000, true)?;
    println!(
        "expert {expert_path}: {expert_mean:.1} on the recorded episodes, {:.1} ± {:.1} on the evaluation starts",
        expert_eval.mean, expert_eval.std
    );

    let base = BcConfig::from_preset(&env_id)?;
    println!(
        "\n| demo episodes | transitions | seed 0 | seed 1 | seed 2 | mean |\n|---|---|---|---|---|---|"
    );
    let mut per_seed: Vec<Series> = SEEDS
        .iter()
        .map(|s| Series {
            label: format!("BC seed {s}"),
            points: Vec::new(),
        })
        .collect();
    let mut mean_series = Series {
        label: "BC mean".into(),
        points: Vec::new(),
    };
    for k in DEMO_EPISODES {
        let demos = all.first_episodes(k);
        let mut row = Vec::new();
        for (i, &seed) in SEEDS.iter().enumerate() {
            let config = BcConfig {
                seed,
                demo_episodes: Some(k),
                ..base.clone()
            };
            let mut agent = Bc::from_demonstrations(config, &demos, env.as_ref(), &device)?;
            let report = Trainer::new(TrainConfig {
                eval_episodes: 20,
                ..TrainConfig::steps(1)
            })
            .run(&mut agent, env.as_mut())?;
            let mean = report.final_eval.map_or(f64::NAN, |e| e.mean);
            per_seed[i].points.push((k as u64, mean));
            row.push(mean);
        }
        let mean = row.iter().sum::<f64>() / row.len() as f64;
        mean_series.points.push((k as u64, mean));
        println!(
            "| {k} | {} | {:.1} | {:.1} | {:.1} | {mean:.1} |",
            demos.len(),
            row[0],
            row[1],
            row[2]
        );
    }
    per_seed.push(mean_series);
    let out = format!("docs/img/bc-{env_id}.svg");
    plot(
        &per_seed,
        out.as_ref(),
        &PlotOptions {
            title: format!("behaviour cloning on {env_id}: return vs demonstrations"),
            x_label: "demonstrated episodes".into(),
            reference: Some((expert_eval.mean, "expert".into())),
            ..PlotOptions::default()
        },
    )?;
    println!("\nwrote {out}");
    Ok(())
}
