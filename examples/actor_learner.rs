//! IMPALA's actor–learner split on CartPole-v1 with real threads: `actors` actor threads roll
//! out episodes with a copy of the policy `lag` updates old while the learner updates, and the
//! learner either uses the stale data as if on-policy or corrects it with V-trace. Three rows —
//! on-policy (lag 0), stale uncorrected, stale with V-trace — on seeds 0–2 with the REINFORCE
//! preset; prints the evaluations and draws docs/img/actor-learner-CartPole-v1-lag<lag>.svg.
//!
//! `cargo run --release --example actor_learner -- [lag] [actors] [steps]` (defaults 3, 2,
//! 200000).

use cinder::agent::reinforce::OffPolicyCorrection;
use cinder::agent::{Reinforce, ReinforceConfig};
use cinder::config::Backend;
use cinder::env::make;
use cinder::plot::{PlotOptions, Series, plot};
use cinder::train::actor_learner::{ActorLearnerConfig, run};

const SEEDS: [u64; 3] = [0, 1, 2];

fn main() -> cinder::Result<()> {
    let mut args = std::env::args().skip(1);
    let lag: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(3);
    let actors: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(2);
    let steps: u64 = args.next().and_then(|a| a.parse().ok()).unwrap_or(200_000);
    let device = Backend::Flex.device();
    let base = ReinforceConfig::from_preset("CartPole-v1")?;
    let rows = [
        ("on-policy (lag 0)", 0, OffPolicyCorrection::None),
        ("stale, uncorrected", lag, OffPolicyCorrection::None),
        ("stale, V-trace", lag, OffPolicyCorrection::Vtrace),
    ];
    println!(
        "{actors} actor threads, lag {lag} updates, {steps} env steps, REINFORCE preset on CartPole-v1\n"
    );
    println!(
        "| run | seed | final eval | best eval | first eval ≥ 475 at | wall s |\n|---|---|---|---|---|---|"
    );
    let mut curves = Vec::new();
    for (label, policy_lag, correction) in rows {
        let mut mean: Vec<(u64, f64)> = Vec::new();
        for seed in SEEDS {
            let config = ReinforceConfig {
                seed,
                policy_lag,
                off_policy_correction: correction,
                ..base.clone()
            };
            let env = make("CartPole-v1")?;
            let mut agent = Reinforce::new(config, env.as_ref(), &device)?;
            let mut eval_env = make("CartPole-v1")?;
            let report = run(
                &mut agent,
                &|| make("CartPole-v1").map_err(Into::into),
                eval_env.as_mut(),
                &ActorLearnerConfig {
                    actors,
                    lag: policy_lag,
                    total_steps: steps,
                    eval_freq: 10_000,
                    eval_episodes: 10,
                },
            )?;
            let evals: Vec<(u64, f64)> = report
                .evaluations
                .iter()
                .map(|(s, e)| (*s, e.mean))
                .collect();
            let solved = evals
                .iter()
                .find(|(_, r)| *r >= 475.0)
                .map_or("never".to_string(), |(s, _)| s.to_string());
            let best = evals.iter().map(|e| e.1).fold(f64::NEG_INFINITY, f64::max);
            println!(
                "| {label} | {seed} | {:.1} | {best:.1} | {solved} | {:.0} |",
                evals.last().map_or(f64::NAN, |e| e.1),
                report.wall_time_s
            );
            // Evaluations fall at slightly different step counts per seed (whole batches):
            // average them by their index.
            if mean.is_empty() {
                mean = evals.iter().map(|&(s, r)| (s, r / 3.0)).collect();
            } else {
                for (m, (_, r)) in mean.iter_mut().zip(&evals) {
                    m.1 += r / 3.0;
                }
            }
        }
        curves.push(Series {
            label: format!("{label}, mean of 3 seeds"),
            points: mean,
        });
    }
    let out = format!("docs/img/actor-learner-CartPole-v1-lag{lag}.svg");
    plot(
        &curves,
        out.as_ref(),
        &PlotOptions {
            title: format!("REINFORCE on CartPole-v1: {actors} actor threads {lag} updates behind"),
            y_label: "evaluation return".into(),
            reference: Some((475.0, "solved".into())),
            ..PlotOptions::default()
        },
    )?;
    println!("\nwrote {out}");
    Ok(())
}
