//! The lecture's tabular methods: the batch Bellman iteration on its grid, value iteration,
//! Q-learning on FrozenLake and Taxi, value estimators on a hand-computed chain, and the
//! finite-difference gradient on a quadratic.

use cinder::agent::finite_difference::{estimate_gradient, regress_gradient, solve};
use cinder::agent::tabular::{
    BellmanTransition, bellman_fixed_point, bellman_sweep, value_iteration, zero_table,
};
use cinder::agent::{Agent, QLearning, QLearningConfig};
use cinder::config::Backend;
use cinder::env::{make, make_tabular, toy::lecture_grid};
use cinder::estimate::{
    Visit, lambda_return, lambda_return_update, monte_carlo_returns, monte_carlo_update,
    n_step_return, td_lambda_update, td0_update,
};
use cinder::train::{Learn, evaluate};
use rand::SeedableRng;

const A: usize = 0;
const B: usize = 1;
const C: usize = 2;
const D: usize = 3;
const E: usize = 4;
const RIGHT: usize = 0;
const DOWN: usize = 1;

fn t(state: usize, action: usize, reward: f64, next_state: usize, exit: bool) -> BellmanTransition {
    BellmanTransition {
        state,
        action,
        reward,
        next_state,
        exit,
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

#[test]
fn batch_bellman_iteration_reproduces_the_lecture() {
    // τ2's equations in the lecture's order: Q(e,R), Q(b,D), Q(d,R), Q(a,R).
    let tau2 = [
        t(E, RIGHT, -10.0, E, true),
        t(B, DOWN, -1.0, D, false),
        t(D, RIGHT, -1.0, E, false),
        t(A, RIGHT, -1.0, B, false),
    ];
    let mut q = zero_table(5, 2);
    bellman_sweep(&mut q, &tau2, 1.0);
    assert_eq!(
        (q[E][RIGHT], q[B][DOWN], q[D][RIGHT], q[A][RIGHT]),
        (-10.0, -1.0, -1.0, -1.0)
    );
    assert_eq!(q[C], vec![0.0, 0.0]);

    // Both trajectories, γ = 0.9: Q(c,R) = 10, Q(b,R) = −1 + 0.9·10 = 8, Q(a,R) = −1 + 0.9·8,
    // Q(b,D) = −1 + 0.9·max(Q(d,R) = −1, Q(d,D) = 0) = −1, Q(d,R) = −1 + 0.9·max(−10, 0) = −1.
    let tau1 = [
        t(A, RIGHT, -1.0, B, false),
        t(B, RIGHT, -1.0, C, false),
        t(C, RIGHT, 10.0, C, true),
    ];
    let all: Vec<_> = tau1.iter().chain(&tau2).copied().collect();
    let mut q = zero_table(5, 2);
    let sweeps = bellman_fixed_point(&mut q, &all, 0.9, 1e-12, 100);
    assert!(sweeps < 10);
    let expected = [
        [6.2, 0.0],
        [8.0, -1.0],
        [10.0, 0.0],
        [-1.0, 0.0],
        [-10.0, 0.0],
    ];
    for s in 0..5 {
        for a in 0..2 {
            assert!(close(q[s][a], expected[s][a]), "Q[{s}][{a}] = {}", q[s][a]);
        }
    }
    assert_eq!(bellman_sweep(&mut q, &all, 0.9), 0.0, "a fixed point");
}

#[test]
fn value_iteration_finds_the_lecture_grids_optimum() {
    // V(c) = 10, V(e) = −10; V(d) = −10 (both moves lose); Q(b,R) = 8, Q(b,D) = −10;
    // Q(a,R) = −1 + 0.9·8 = 6.2, Q(a,D) = −1 + 0.9·6.2 = 4.58.
    let q = value_iteration(&lecture_grid(), 0.9, 1e-12);
    let expected = [
        [6.2, 4.58],
        [8.0, -10.0],
        [10.0, 10.0],
        [-10.0, -10.0],
        [-10.0, -10.0],
    ];
    for s in 0..5 {
        for a in 0..2 {
            assert!(
                (q[s][a] - expected[s][a]).abs() < 1e-9,
                "Q[{s}][{a}] = {}",
                q[s][a]
            );
        }
    }
}

fn q_learning(id: &str, steps: u64) -> (f64, f64) {
    let mut env = make(id).unwrap();
    let config = QLearningConfig::from_preset(id).unwrap();
    let gamma = config.gamma;
    let mut agent = QLearning::new(config, env.as_ref(), &Backend::Flex.device()).unwrap();
    agent.learn(env.as_mut(), steps).unwrap();
    let learned = evaluate(&mut agent, env.as_mut(), 1000, 0, true)
        .unwrap()
        .mean;
    agent
        .set_table(value_iteration(
            &make_tabular(id, &Default::default()).unwrap(),
            gamma,
            1e-10,
        ))
        .unwrap();
    let optimal = evaluate(&mut agent, env.as_mut(), 1000, 0, true)
        .unwrap()
        .mean;
    (learned, optimal)
}

#[test]
fn q_learning_matches_value_iteration_on_frozen_lake_and_taxi() {
    let (det, _) = q_learning("FrozenLakeDeterministic-v1", 20_000);
    assert_eq!(det, 1.0);
    let (slippery, optimal) = q_learning("FrozenLake-v1", 1_000_000);
    assert!(
        slippery >= 0.70 && (optimal - slippery) <= 0.03,
        "{slippery} vs optimal {optimal}"
    );
    let (taxi, optimal) = q_learning("Taxi-v4", 300_000);
    assert!(
        (optimal - taxi).abs() <= 0.05,
        "{taxi} vs optimal {optimal}"
    );
}

#[test]
fn q_tables_round_trip_through_checkpoints() {
    let mut env = make("FrozenLakeDeterministic-v1").unwrap();
    let mut agent = QLearning::new(
        QLearningConfig::from_preset("FrozenLakeDeterministic-v1").unwrap(),
        env.as_ref(),
        &Backend::Flex.device(),
    )
    .unwrap();
    agent.learn(env.as_mut(), 5_000).unwrap();
    let path = std::env::temp_dir().join(format!("cinder-q-{}.safetensors", std::process::id()));
    agent.save(&path).unwrap();
    let loaded = QLearning::load(&path, &Backend::Flex.device()).unwrap();
    let f32s = |q: &Vec<Vec<f64>>| q.iter().flatten().map(|&v| v as f32).collect::<Vec<_>>();
    assert_eq!(f32s(loaded.table()), f32s(agent.table()));
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.names(), vec!["q_table"]);
    assert_eq!(st.tensor("q_table").unwrap().shape(), &[16, 4]);
    assert!(matches!(
        QLearning::new(
            QLearningConfig::default(),
            make("CartPole-v1").unwrap().as_ref(),
            &Backend::Flex.device()
        ),
        Err(cinder::Error::UnsupportedSpace { .. })
    ));
}

/// States 0, 1, 2 with rewards 1, 0, 2, then termination; γ = 0.5, V = (0.5, 1, 1.5).
fn chain() -> (Vec<Visit>, Vec<f64>) {
    let ep = vec![
        Visit {
            state: 0,
            reward: 1.0,
        },
        Visit {
            state: 1,
            reward: 0.0,
        },
        Visit {
            state: 2,
            reward: 2.0,
        },
    ];
    (ep, vec![0.5, 1.0, 1.5])
}

#[test]
fn returns_on_a_hand_computed_chain() {
    let (ep, v) = chain();
    assert_eq!(monte_carlo_returns(&ep, 0.5), vec![1.5, 1.0, 2.0]);
    assert!(close(n_step_return(&ep, &v, 0, 1, 0.5), 1.0 + 0.5 * 1.0));
    assert!(close(n_step_return(&ep, &v, 0, 2, 0.5), 1.0 + 0.25 * 1.5));
    assert!(
        close(n_step_return(&ep, &v, 0, 3, 0.5), 1.5),
        "past the end: the full return"
    );
    assert!(close(n_step_return(&ep, &v, 1, 5, 0.5), 1.0));
    // G^λ_0 = (1−λ)(G^(1) + λ G^(2)) + λ² G, λ = 0.5.
    assert!(close(
        lambda_return(&ep, &v, 0, 0.5, 0.5),
        0.5 * (1.5 + 0.5 * 1.375) + 0.25 * 1.5
    ));
    assert!(
        close(lambda_return(&ep, &v, 0, 0.5, 0.0), 1.5),
        "λ = 0: the one-step return"
    );
    assert!(
        close(lambda_return(&ep, &v, 0, 0.5, 1.0), 1.5),
        "λ = 1: Monte-Carlo"
    );
    assert!(
        close(lambda_return(&ep, &v, 2, 0.5, 0.7), 2.0),
        "the last step is its reward"
    );
}

#[test]
fn value_updates_on_a_hand_computed_chain() {
    let (ep, v) = chain();
    let mut td0 = v.clone();
    td0_update(&mut td0, &ep, 0.5, 0.5);
    assert_eq!(td0, vec![1.0, 0.875, 1.75]);
    let mut td_l0 = v.clone();
    td_lambda_update(&mut td_l0, &ep, 0.5, 0.0, 0.5);
    assert_eq!(td_l0, td0, "TD(0) is TD(λ = 0)");
    let mut tdl = v.clone();
    td_lambda_update(&mut tdl, &ep, 0.5, 0.5, 0.5);
    for (a, b) in tdl.iter().zip([0.984375, 0.9375, 1.75]) {
        assert!(close(*a, b), "{tdl:?}");
    }
    let mut mc = v.clone();
    monte_carlo_update(&mut mc, &ep, 0.5, 0.5);
    assert_eq!(mc, vec![1.0, 1.0, 1.75]);
    // The offline λ-return update with λ = 1 is the Monte-Carlo update.
    let mut lr = v.clone();
    lambda_return_update(&mut lr, &ep, 0.5, 1.0, 0.5);
    assert_eq!(lr, mc);
}

#[test]
fn finite_differences_recover_a_quadratics_gradient() {
    assert_eq!(
        solve(vec![vec![2.0, 1.0], vec![1.0, 3.0]], vec![3.0, 5.0]),
        Some(vec![0.8, 1.4])
    );
    assert_eq!(
        solve(vec![vec![1.0, 2.0], vec![2.0, 4.0]], vec![1.0, 2.0]),
        None
    );
    assert_eq!(
        regress_gradient(&[vec![1.0, 0.0], vec![2.0, 0.0]], &[1.0, 2.0]),
        None,
        "perturbations must span"
    );
    // J(θ) = −Σ a_i (θ_i − c_i)², ∇J = −2 a (θ − c).
    let (a, c) = ([1.0, 3.0, 0.5], [0.2, -1.0, 2.0]);
    let theta = [1.0, 0.5, -0.5];
    let mut j = |th: &[f64]| -> cinder::Result<f64> {
        Ok(-(0..3).map(|i| a[i] * (th[i] - c[i]).powi(2)).sum::<f64>())
    };
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(3);
    let g = estimate_gradient(&mut j, &theta, 12, 1e-3, &mut rng)
        .unwrap()
        .unwrap();
    for i in 0..3 {
        let exact = -2.0 * a[i] * (theta[i] - c[i]);
        assert!((g[i] - exact).abs() < 1e-2 * exact.abs().max(1.0), "{g:?}");
    }
}
