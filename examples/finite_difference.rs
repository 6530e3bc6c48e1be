//! Finite-difference policy gradient on a linear policy for ContinuousCartPole-v0, printing
//! the learning curve (env steps, J) as CSV.
//!
//! `cargo run --release --example finite_difference [seed]`

use cinder::agent::finite_difference::{FiniteDifferenceConfig, train};
use cinder::env::make;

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
    println!("steps,objective");
    for p in &curve {
        println!("{},{}", p.steps, p.objective);
    }
    let (j, _) = policy.mean_return(env.as_mut(), &(10_000..10_020).collect::<Vec<u64>>())?;
    eprintln!(
        "final linear policy {:?}: {j:.1} mean return over 20 fresh episodes",
        policy.weights
    );
    Ok(())
}
