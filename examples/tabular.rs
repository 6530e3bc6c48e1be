//! The robotics lecture's tabular methods: the batch Bellman iteration on its grid world,
//! value iteration as the exact reference, and ε-greedy Q-learning on FrozenLake and Taxi.
//!
//! `cargo run --release --example tabular`

use cinder::agent::tabular::{
    BellmanTransition, bellman_fixed_point, bellman_sweep, value_iteration, zero_table,
};
use cinder::agent::{QLearning, QLearningConfig};
use cinder::config::Backend;
use cinder::env::{make, make_tabular};
use cinder::train::{Learn, evaluate};

fn main() -> cinder::Result<()> {
    // The lecture's two trajectories on the grid  a b c / d e  (0 = right, 1 = down).
    let (a, b, c, d, e) = (0, 1, 2, 3, 4);
    let t = |state, action, reward, next_state, exit| BellmanTransition {
        state,
        action,
        reward,
        next_state,
        exit,
    };
    let tau2 = [
        t(e, 0, -10.0, e, true),
        t(b, 1, -1.0, d, false),
        t(d, 0, -1.0, e, false),
        t(a, 0, -1.0, b, false),
    ];
    let mut q = zero_table(5, 2);
    bellman_sweep(&mut q, &tau2, 1.0);
    println!(
        "after one sweep over tau2: Q(e,R) = {}, Q(b,D) = {}, Q(d,R) = {}, Q(a,R) = {}",
        q[e][0], q[b][1], q[d][0], q[a][0]
    );
    let tau1 = [
        t(a, 0, -1.0, b, false),
        t(b, 0, -1.0, c, false),
        t(c, 0, 10.0, c, true),
    ];
    let all: Vec<_> = tau1.iter().chain(&tau2).copied().collect();
    let sweeps = bellman_fixed_point(&mut q, &all, 0.9, 1e-12, 100);
    println!("fixed point (gamma 0.9) after {sweeps} sweeps: {q:?}");

    let device = Backend::Flex.device();
    for (id, steps) in [
        ("FrozenLakeDeterministic-v1", 20_000),
        ("FrozenLake-v1", 1_000_000),
        ("Taxi-v4", 300_000),
    ] {
        let mut env = make(id)?;
        let preset = QLearningConfig::from_preset(id)?;
        let gamma = preset.gamma;
        let mut scores = Vec::new();
        for seed in 0..3 {
            let mut agent = QLearning::new(
                QLearningConfig {
                    seed,
                    ..preset.clone()
                },
                env.as_ref(),
                &device,
            )?;
            agent.learn(env.as_mut(), steps)?;
            scores.push(evaluate(&mut agent, env.as_mut(), 1000, 0, true)?.mean);
        }
        let mut reference = QLearning::new(preset, env.as_ref(), &device)?;
        reference.set_table(value_iteration(
            &make_tabular(id, &Default::default())?,
            gamma,
            1e-10,
        ))?;
        let optimal = evaluate(&mut reference, env.as_mut(), 1000, 0, true)?;
        println!(
            "{id} ({steps} steps): Q-learning seeds 0-2 {scores:.3?}, value iteration {:.3} (mean return, 1000 episodes)",
            optimal.mean
        );
    }
    Ok(())
}
