//! IMPALA's setting on CartPole-v1: the actor runs a copy of the policy that is `lag` updates
//! old, and the learner either uses its data as if on-policy or corrects it with V-trace.
//! Three rows — on-policy (lag 0), stale without correction, stale with V-trace — on seeds
//! 0–2 with the REINFORCE preset; prints the evaluation returns and the first step each run's
//! evaluation reached 475, and draws docs/img/vtrace-CartPole-v1-lag<lag>.svg (mean over seeds).
//!
//! `cargo run --release --example vtrace_stale_actor -- [lag] [steps] [normalize]` (defaults 3,
//! 200000, 1: the preset's standardised weights; 0 turns the standardisation off).

use cinder::agent::reinforce::OffPolicyCorrection;
use cinder::agent::{Reinforce, ReinforceConfig};
use cinder::config::Backend;
use cinder::env::make;
use cinder::plot::{PlotOptions, Series, plot, series_from_metrics};
use cinder::train::{TrainConfig, Trainer};

const SEEDS: [u64; 3] = [0, 1, 2];

fn main() -> cinder::Result<()> {
    let mut args = std::env::args().skip(1);
    let lag: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(3);
    let steps: u64 = args.next().and_then(|a| a.parse().ok()).unwrap_or(200_000);
    let normalize: bool = args.next().is_none_or(|a| a != "0");
    let device = Backend::Flex.device();
    let base = ReinforceConfig {
        normalize_advantages: normalize,
        ..ReinforceConfig::from_preset("CartPole-v1")?
    };
    let rows = [
        ("on-policy (lag 0)", 0, OffPolicyCorrection::None),
        ("stale, uncorrected", lag, OffPolicyCorrection::None),
        ("stale, V-trace", lag, OffPolicyCorrection::Vtrace),
    ];
    let root = std::env::temp_dir().join(format!("cinder-vtrace-{}", std::process::id()));
    let mut curves = Vec::new();
    println!(
        "lag {lag} updates, {steps} env steps, REINFORCE preset on CartPole-v1, weights standardised: {normalize}\n"
    );
    println!(
        "| run | seed | final eval | best eval | first eval ≥ 475 at | wall s |\n|---|---|---|---|---|---|"
    );
    for (label, policy_lag, correction) in rows {
        let mut mean_points: Vec<(u64, f64)> = Vec::new();
        for seed in SEEDS {
            let config = ReinforceConfig {
                seed,
                policy_lag,
                off_policy_correction: correction,
                ..base.clone()
            };
            let mut env = make("CartPole-v1")?;
            let mut agent = Reinforce::new(config, env.as_ref(), &device)?;
            let dir = root.join(format!("{policy_lag}-{correction:?}-{seed}"));
            let report = Trainer::new(TrainConfig {
                total_steps: steps,
                eval_freq: 10_000,
                eval_episodes: 10,
                ..TrainConfig::default()
            })
            .run_dir(&dir)
            .run(&mut agent, env.as_mut())?;
            let curve = series_from_metrics(
                &dir.join("metrics.csv"),
                label,
                cinder::plot::CurveKind::Eval,
                1,
            )?;
            let solved = curve
                .points
                .iter()
                .find(|(_, r)| *r >= 475.0)
                .map_or("never".to_string(), |(s, _)| s.to_string());
            println!(
                "| {label} | {seed} | {:.1} | {:.1} | {solved} | {:.0} |",
                report.final_eval.map_or(f64::NAN, |e| e.mean),
                report.best_eval.map_or(f64::NAN, |e| e.mean),
                report.wall_time_s
            );
            if mean_points.is_empty() {
                mean_points = curve.points.iter().map(|&(s, r)| (s, r / 3.0)).collect();
            } else {
                for (m, (_, r)) in mean_points.iter_mut().zip(&curve.points) {
                    m.1 += r / 3.0;
                }
            }
        }
        curves.push(Series {
            label: format!("{label}, mean of 3 seeds"),
            points: mean_points,
        });
    }
    let out = format!("docs/img/vtrace-CartPole-v1-lag{lag}.svg");
    plot(
        &curves,
        out.as_ref(),
        &PlotOptions {
            title: format!("REINFORCE on CartPole-v1 with an actor {lag} updates behind"),
            y_label: "evaluation return".into(),
            reference: Some((475.0, "solved".into())),
            ..PlotOptions::default()
        },
    )?;
    println!("\nwrote {out}");
    Ok(())
}
