//! Apprenticeship learning (max-margin inverse RL) on LectureGrid-v0 and
//! FrozenLakeDeterministic-v1 with one-hot state features: the expert is value iteration's
//! optimal policy, its feature expectations come from recorded demonstrations, and each
//! iteration's margin, the recovered reward and the returns are printed (docs/imitation.md).
//!
//! `cargo run --release --example irl`

use std::collections::BTreeMap;

use cinder::agent::irl::{
    FeatureMap, IrlConfig, Method, apprenticeship_learning, demonstrated_feature_expectations,
    deterministic_policy, policy_agent, policy_return,
};
use cinder::agent::tabular::{greedy, value_iteration};
use cinder::config::Backend;
use cinder::data::Demonstrations;
use cinder::env::toy::TabularEnv;
use cinder::env::{make, make_tabular};
use cinder::train::evaluate;

/// Prints one value per state in the env's layout (`None`: no cell there).
fn print_grid(layout: &[Vec<Option<usize>>], values: &[f64]) {
    for row in layout {
        let cells: Vec<String> = row
            .iter()
            .map(|c| match c {
                Some(s) => format!("{:>7.3}", values[*s]),
                None => "      ·".into(),
            })
            .collect();
        println!("    {}", cells.join(" "));
    }
}

fn run(id: &str, layout: &[Vec<Option<usize>>], action_names: &[&str]) -> cinder::Result<()> {
    let device = Backend::Flex.device();
    let model: TabularEnv = make_tabular(id, &BTreeMap::new())?;
    let mut env = make(id)?;
    let gamma = 0.9;
    let features = FeatureMap::one_hot(model.n_states());

    // The expert: value iteration's optimal policy, recorded for 10 episodes.
    let q = value_iteration(&model, gamma, 1e-12);
    let expert_actions: Vec<usize> = (0..model.n_states()).map(|s| greedy(&q, s)).collect();
    let mut expert = policy_agent(&model, &expert_actions, &device)?;
    let demos = Demonstrations::record(&mut expert, env.as_mut(), 10, 0, false)?;
    let expert_mu = demonstrated_feature_expectations(&demos, &features, gamma)?;
    let expert_eval = evaluate(&mut expert, env.as_mut(), 20, 0, true)?;
    let expert_value = policy_return(
        &model,
        &deterministic_policy(&expert_actions, model.n_actions()),
        gamma,
    )?;
    println!(
        "== {id}: γ = {gamma}, one-hot features, {} demonstrated transitions in {} episodes",
        demos.len(),
        demos.episodes()
    );
    let names: Vec<&str> = expert_actions.iter().map(|&a| action_names[a]).collect();
    println!("expert policy (one action per state): {}", names.join(""));
    println!("expert μ_E (discounted state visits):");
    print_grid(layout, &expert_mu);

    for method in [Method::Projection, Method::MaxMargin] {
        let config = IrlConfig {
            method,
            gamma,
            ..IrlConfig::default()
        };
        let result = apprenticeship_learning(&model, &features, &expert_mu, &config)?;
        println!("-- {method:?}");
        println!(
            "  t(1) = ‖μ_E − μ(uniform random)‖ = {:.6}",
            (0..expert_mu.len())
                .map(|i| (expert_mu[i] - result.initial_feature_expectations[i]).powi(2))
                .sum::<f64>()
                .sqrt()
        );
        println!("  iter  margin t(i)   ‖μ_E − μ(π(i))‖  π(i)");
        for (i, it) in result.iterations.iter().enumerate() {
            let policy: Vec<&str> = it.policy.iter().map(|&a| action_names[a]).collect();
            println!(
                "  {:>4}  {:<12.6e}  {:<15.6e}  {}",
                i + 1,
                it.margin,
                it.distance_to_expert,
                policy.join("")
            );
        }
        println!(
            "  final margin {:.3e} after {} iterations (converged: {}); mixture λ = {:?}",
            result.margin,
            result.iterations.len(),
            result.converged,
            result
                .mixture
                .iter()
                .map(|l| format!("{l:.4}"))
                .collect::<Vec<_>>()
        );
        let nearest = result.nearest().expect("at least one iteration ran");
        println!("  recovered reward wᵀφ(s) (the reward π nearest the expert is optimal for):");
        print_grid(layout, &nearest.weights);
        let mut recovered = policy_agent(&model, &nearest.policy, &device)?;
        let eval = evaluate(&mut recovered, env.as_mut(), 20, 0, true)?;
        let value = policy_return(
            &model,
            &deterministic_policy(&nearest.policy, model.n_actions()),
            gamma,
        )?;
        println!(
            "  return under the true reward (20 episodes): recovered {:.3} ± {:.3}, expert {:.3} ± {:.3}; \
             discounted (γ = {gamma}, exact): recovered {value:.6}, expert {expert_value:.6}",
            eval.mean, eval.std, expert_eval.mean, expert_eval.std
        );
    }
    Ok(())
}

fn main() -> cinder::Result<()> {
    // a b c over · d e.
    let lecture = vec![
        vec![Some(0), Some(1), Some(2)],
        vec![None, Some(3), Some(4)],
    ];
    run("LectureGrid-v0", &lecture, &["R", "D"])?;
    let lake: Vec<Vec<Option<usize>>> = (0..4)
        .map(|r| (0..4).map(|c| Some(4 * r + c)).collect())
        .collect();
    run("FrozenLakeDeterministic-v1", &lake, &["←", "↓", "→", "↑"])?;
    Ok(())
}
