//! Finite-difference policy gradient on a linear policy for ContinuousCartPole-v0. Writes the
//! learning curve (J(θ) per iteration against env steps) to runs/fd-s<seed>/metrics.csv, which
//! `cinder plot` draws.
//!
//! `cargo run --release --example finite_difference [seed]`

use cinder::agent::finite_difference::{FiniteDifferenceConfig, train};
use cinder::env::make;
use cinder::train::{MetricsRow, MetricsWriter};

fn main() -> cinder::Result<()> {
    let seed = std::env::args()
        .nth(1)
        .map_or(0, |s| s.parse().expect("seed must be a number"));
    let mut env = make("ContinuousCartPole-v0")?;
    let config = FiniteDifferenceConfig {
        seed,
        iterations: 100,
        perturbations: 10,
        perturbation_scale: 0.1,
        step_size: 0.2,
        episodes: 3,
    };
    let (policy, curve) = train(env.as_mut(), &config)?;
    let path = std::path::PathBuf::from(format!("runs/fd-s{seed}/metrics.csv"));
    let mut metrics = MetricsWriter::create(&path, &[])?;
    for (i, p) in curve.iter().enumerate() {
        metrics.write(&MetricsRow {
            kind: "eval",
            step: p.steps,
            episode: i as u64,
            episode_return: p.objective,
            length: p.objective,
            eval_std: None,
            time_s: 0.0,
            steps_per_s: 0.0,
            losses: Vec::new(),
        })?;
    }
    println!(
        "{} iterations, {} env steps; curve in {}",
        curve.len(),
        curve.last().map_or(0, |p| p.steps),
        path.display()
    );
    let (j, _) = policy.mean_return(env.as_mut(), &(10_000..10_020).collect::<Vec<u64>>())?;
    eprintln!(
        "final linear policy {:?}: {j:.1} mean return over 20 fresh episodes",
        policy.weights
    );
    Ok(())
}
