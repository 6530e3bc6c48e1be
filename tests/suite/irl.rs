//! Apprenticeship learning (max-margin inverse RL): the projection and max-margin steps on
//! hand-made 2-D examples, feature expectations against a hand-computed chain and against
//! rollouts, and the recovered policies on LectureGrid-v0 and FrozenLakeDeterministic-v1.

use std::collections::BTreeMap;

use cinder::Error;
use cinder::agent::irl::{
    FeatureMap, IrlConfig, IrlError, Method, apprenticeship_learning,
    demonstrated_feature_expectations, deterministic_policy, discounted_visits,
    feature_expectations, max_margin_step, min_norm_point, optimal_policy, policy_agent,
    policy_return, projection_step, uniform_policy,
};
use cinder::agent::tabular::{greedy, value_iteration};
use cinder::agent::{RandomAgent, RandomConfig};
use cinder::config::{Backend, ConfigError};
use cinder::data::Demonstrations;
use cinder::env::toy::{TabularEnv, Transition};
use cinder::env::{EnvSpec, make, make_tabular};
use cinder::train::evaluate;
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

fn close(a: &[f64], b: &[f64], tolerance: f64) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tolerance)
}

/// States 0 → 1 → 2 in a line, starting in 0. Action 0 moves right (in 2 it ends the episode,
/// staying in 2), action 1 stays put. Reward 1 for the step that ends the episode.
fn chain() -> TabularEnv {
    let go = |next: usize, terminated: bool| {
        vec![Transition {
            probability: 1.0,
            next_state: next,
            reward: if terminated { 1.0 } else { 0.0 },
            terminated,
        }]
    };
    let table = vec![
        vec![go(1, false), go(0, false)],
        vec![go(2, false), go(1, false)],
        vec![go(2, true), go(2, false)],
    ];
    TabularEnv::new(EnvSpec::new("Chain"), table, vec![1.0, 0.0, 0.0]).expect("a valid chain")
}

#[test]
fn projection_step_on_hand_made_2d_examples() {
    // μ̄ = 0, μ⁽ⁱ⁾ = (2, 0), μ_E = (1, 1): c = (2, 0)·(1, 1) / 4 = 1/2, the foot (1, 0).
    let (c, p) = projection_step(&[0.0, 0.0], &[2.0, 0.0], &[1.0, 1.0]);
    assert_eq!(c, 0.5);
    assert!(close(&p, &[1.0, 0.0], 1e-15));
    // μ⁽ⁱ⁾ = (1, 2): c = 3/5, the foot (0.6, 1.2), margin ‖(0.4, −0.2)‖ = √0.2.
    let (c, p) = projection_step(&[0.0, 0.0], &[1.0, 2.0], &[1.0, 1.0]);
    assert!((c - 0.6).abs() < 1e-15);
    assert!(close(&p, &[0.6, 1.2], 1e-15));
    let margin = ((1.0 - p[0]).powi(2) + (1.0 - p[1]).powi(2)).sqrt();
    assert!((margin - 0.2f64.sqrt()).abs() < 1e-15);
    // The foot beyond μ⁽ⁱ⁾ is clamped to the segment: c = 3/2 → 1.
    let (c, p) = projection_step(&[0.0, 0.0], &[2.0, 0.0], &[3.0, 0.5]);
    assert_eq!(c, 1.0);
    assert!(close(&p, &[2.0, 0.0], 0.0));
    // No new direction: μ̄ stays.
    let (c, p) = projection_step(&[1.0, 1.0], &[1.0, 1.0], &[3.0, 0.5]);
    assert_eq!((c, p), (0.0, vec![1.0, 1.0]));
}

#[test]
fn max_margin_step_on_hand_made_2d_examples() {
    // Found μ⁽⁰⁾ = (2, 0), μ⁽¹⁾ = (0, 0); μ_E = (1, 1): the hull's nearest point is (1, 0),
    // so t = 1 with w = (0, 1), and wᵀ(μ_E − μ⁽ʲ⁾) = 1 = t for both.
    let found = vec![vec![2.0, 0.0], vec![0.0, 0.0]];
    let (t, w, lambda) = max_margin_step(&[1.0, 1.0], &found);
    assert!((t - 1.0).abs() < 1e-12, "{t}");
    assert!(close(&w, &[0.0, 1.0], 1e-12), "{w:?}");
    assert!(close(&lambda, &[0.5, 0.5], 1e-12), "{lambda:?}");
    // A lone point: the margin is the distance, w points from it to the expert.
    let (t, w, _) = max_margin_step(&[1.0, 1.0], &[vec![4.0, 5.0]]);
    assert!((t - 5.0).abs() < 1e-12 && close(&w, &[-0.6, -0.8], 1e-12));
    // μ_E inside the hull of (2, 0) and (0, 2): no margin left.
    let (t, _, lambda) = max_margin_step(&[1.0, 1.0], &[vec![2.0, 0.0], vec![0.0, 2.0]]);
    assert!(t < 1e-12, "{t}");
    assert!(close(&lambda, &[0.5, 0.5], 1e-12));
}

#[test]
fn min_norm_point_satisfies_its_optimality_conditions_on_random_hulls() {
    // z = Σ λ p with λ on the simplex is the nearest point iff zᵀp ≥ zᵀz for every p.
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
    for case in 0..200 {
        let dim = 2 + case % 6;
        let count = 1 + case % 9;
        let shift: Vec<f64> = (0..dim).map(|_| rng.random_range(-2.0..2.0)).collect();
        let points: Vec<Vec<f64>> = (0..count)
            .map(|_| {
                shift
                    .iter()
                    .map(|s| s + rng.random_range(-1.0..1.0))
                    .collect()
            })
            .collect();
        let (z, lambda) = min_norm_point(&points);
        assert!(lambda.iter().all(|&l| l >= 0.0), "case {case}: {lambda:?}");
        assert!((lambda.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        let combined: Vec<f64> = (0..dim)
            .map(|k| points.iter().zip(&lambda).map(|(p, l)| l * p[k]).sum())
            .collect();
        assert!(close(&z, &combined, 1e-9), "case {case}");
        let zz: f64 = z.iter().map(|v| v * v).sum();
        for p in &points {
            let zp: f64 = z.iter().zip(p).map(|(a, b)| a * b).sum();
            assert!(zp >= zz - 1e-9, "case {case}: {zp} < {zz}");
        }
    }
}

#[test]
fn feature_expectations_match_the_hand_computed_chain() {
    let env = chain();
    let gamma = 0.5;
    // Always right: s0 at t = 0, s1 at t = 1, s2 at t = 2 and as the terminal observation at
    // t = 3: visits (1, 1/2, 1/4 + 1/8).
    let right = deterministic_policy(&[0, 0, 0], 2);
    let visits = discounted_visits(&env, &right, gamma).unwrap();
    assert!(close(&visits, &[1.0, 0.5, 0.375], 1e-15), "{visits:?}");
    // Uniform: x0 = 1 + x0/4 → 4/3; x1 = x0/4 + x1/4 → 4/9; x2 = x1/4 + x2/4 → 4/27, and the
    // terminal observation γ·x2/2 = 1/27: visits (4/3, 4/9, 5/27).
    let uniform = uniform_policy(3, 2);
    let visits = discounted_visits(&env, &uniform, gamma).unwrap();
    assert!(
        close(&visits, &[4.0 / 3.0, 4.0 / 9.0, 5.0 / 27.0], 1e-15),
        "{visits:?}"
    );
    // Features φ(s) = (1, s): μ = (Σ visits, Σ s·visits).
    let features =
        FeatureMap::from_rows(vec![vec![1.0, 0.0], vec![1.0, 1.0], vec![1.0, 2.0]]).unwrap();
    let mu = feature_expectations(&env, &uniform, &features, gamma).unwrap();
    let expected = [4.0 / 3.0 + 4.0 / 9.0 + 5.0 / 27.0, 4.0 / 9.0 + 10.0 / 27.0];
    assert!(close(&mu, &expected, 1e-15), "{mu:?}");
    // The return: reward 1 on the terminating step, taken from s2 (x2 = 4/27) with
    // probability 1/2: 2/27. Always right: γ² = 1/4.
    assert!((policy_return(&env, &uniform, gamma).unwrap() - 2.0 / 27.0).abs() < 1e-15);
    assert!((policy_return(&env, &right, gamma).unwrap() - 0.25).abs() < 1e-15);
    // Never ending: only s0, for ever: 1/(1 − γ) = 2.
    let stay = deterministic_policy(&[1, 1, 1], 2);
    let visits = discounted_visits(&env, &stay, gamma).unwrap();
    assert!(close(&visits, &[2.0, 0.0, 0.0], 1e-15));
}

#[test]
fn feature_expectations_from_rollouts_match_the_model() {
    let device = Backend::Flex.device();
    let gamma = 0.9;
    // Deterministic lake: one episode is the expectation.
    let model = make_tabular("FrozenLakeDeterministic-v1", &BTreeMap::new()).unwrap();
    let features = FeatureMap::one_hot(16);
    let actions: Vec<usize> = {
        let q = value_iteration(&model, gamma, 1e-12);
        (0..16).map(|s| greedy(&q, s)).collect()
    };
    let mut agent = policy_agent(&model, &actions, &device).unwrap();
    let mut env = make("FrozenLakeDeterministic-v1").unwrap();
    let demos = Demonstrations::record(&mut agent, env.as_mut(), 3, 0, false).unwrap();
    let empirical = demonstrated_feature_expectations(&demos, &features, gamma).unwrap();
    let exact =
        feature_expectations(&model, &deterministic_policy(&actions, 4), &features, gamma).unwrap();
    assert!(
        close(&empirical, &exact, 1e-12),
        "{empirical:?} vs {exact:?}"
    );
    // Slippery lake: the Monte-Carlo mean of 4000 episodes is within a few standard errors.
    let model = make_tabular("FrozenLake-v1", &BTreeMap::new()).unwrap();
    let q = value_iteration(&model, gamma, 1e-12);
    let actions: Vec<usize> = (0..16).map(|s| greedy(&q, s)).collect();
    let mut agent = policy_agent(&model, &actions, &device).unwrap();
    let mut env = make("FrozenLake-v1").unwrap();
    let demos = Demonstrations::record(&mut agent, env.as_mut(), 4000, 0, false).unwrap();
    // Episodes cut by the 100-step limit miss at most Σ_{t≥100} γ^t = γ¹⁰⁰/(1 − γ) ≈ 3e-4 of
    // each visit count.
    assert!(
        demos.truncated.iter().any(|&t| t),
        "some episodes run into the time limit"
    );
    let empirical = demonstrated_feature_expectations(&demos, &features, gamma).unwrap();
    let exact =
        feature_expectations(&model, &deterministic_policy(&actions, 4), &features, gamma).unwrap();
    let worst = empirical
        .iter()
        .zip(&exact)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.05, "{worst}: {empirical:?} vs {exact:?}");
    assert!(exact.iter().any(|&v| v > 0.3 && v < 0.99), "{exact:?}");
}

#[test]
fn apprenticeship_learning_recovers_the_expert_on_both_grids() {
    let device = Backend::Flex.device();
    let gamma = 0.9;
    for id in ["LectureGrid-v0", "FrozenLakeDeterministic-v1"] {
        let model = make_tabular(id, &BTreeMap::new()).unwrap();
        let mut env = make(id).unwrap();
        let n = model.n_states();
        let features = FeatureMap::one_hot(n);
        let q = value_iteration(&model, gamma, 1e-12);
        let expert_actions: Vec<usize> = (0..n).map(|s| greedy(&q, s)).collect();
        let mut expert = policy_agent(&model, &expert_actions, &device).unwrap();
        let demos = Demonstrations::record(&mut expert, env.as_mut(), 5, 0, false).unwrap();
        let expert_mu = demonstrated_feature_expectations(&demos, &features, gamma).unwrap();
        let expert_table = deterministic_policy(&expert_actions, model.n_actions());
        let expert_value = policy_return(&model, &expert_table, gamma).unwrap();
        let expert_return = evaluate(&mut expert, env.as_mut(), 10, 0, true)
            .unwrap()
            .mean;
        for method in [Method::Projection, Method::MaxMargin] {
            let config = IrlConfig {
                method,
                gamma,
                ..IrlConfig::default()
            };
            let result = apprenticeship_learning(&model, &features, &expert_mu, &config).unwrap();
            assert!(result.converged, "{id} {method:?}: {}", result.margin);
            assert!(result.margin < 1e-3, "{id} {method:?}: {}", result.margin);
            // The margin never grows.
            let margins: Vec<f64> = result.iterations.iter().map(|i| i.margin).collect();
            assert!(
                margins.windows(2).all(|w| w[1] <= w[0] + 1e-12),
                "{id} {method:?}: {margins:?}"
            );
            assert!((result.mixture.iter().sum::<f64>() - 1.0).abs() < 1e-9);
            // The nearest policy's return under the true reward equals the expert's.
            let nearest = result.nearest().unwrap();
            let table = deterministic_policy(&nearest.policy, model.n_actions());
            let value = policy_return(&model, &table, gamma).unwrap();
            assert!(
                (value - expert_value).abs() < 1e-12,
                "{id} {method:?}: {value} vs {expert_value}"
            );
            let mut recovered = policy_agent(&model, &nearest.policy, &device).unwrap();
            let ret = evaluate(&mut recovered, env.as_mut(), 10, 0, true)
                .unwrap()
                .mean;
            assert_eq!(ret, expert_return, "{id} {method:?}");
            // Under the recovered reward the expert is optimal: no policy beats wᵀμ_E.
            let w = &nearest.weights;
            assert!((w.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-12);
            let best = optimal_policy(&model, &features, w, gamma, 1e-12).unwrap();
            let best_mu = feature_expectations(
                &model,
                &deterministic_policy(&best, model.n_actions()),
                &features,
                gamma,
            )
            .unwrap();
            let score = |mu: &[f64]| mu.iter().zip(w).map(|(m, w)| m * w).sum::<f64>();
            assert!(
                (score(&best_mu) - score(&expert_mu)).abs() < 1e-9,
                "{id} {method:?}"
            );
            for it in &result.iterations {
                assert!(score(&it.feature_expectations) <= score(&expert_mu) + 1e-9);
            }
        }
    }
}

#[test]
fn mismatched_inputs_are_typed_errors() {
    let model = make_tabular("LectureGrid-v0", &BTreeMap::new()).unwrap();
    let features = FeatureMap::one_hot(5);
    let wrong = FeatureMap::one_hot(4);
    let policy = uniform_policy(5, 2);
    assert!(matches!(
        feature_expectations(&model, &policy, &wrong, 0.9)
            .err()
            .and_then(|e| e.algorithm_error::<IrlError>().cloned()),
        Some(IrlError::FeatureShape { states: 5, .. })
    ));
    assert!(matches!(
        feature_expectations(&model, &uniform_policy(5, 3), &features, 0.9)
            .err()
            .and_then(|e| e.algorithm_error::<IrlError>().cloned()),
        Some(IrlError::PolicyShape { .. })
    ));
    assert!(matches!(
        FeatureMap::from_rows(vec![vec![1.0], vec![1.0, 2.0]]),
        Err(IrlError::BadFeatures)
    ));
    assert!(matches!(
        FeatureMap::from_rows(vec![vec![f64::NAN]]),
        Err(IrlError::BadFeatures)
    ));
    for gamma in [1.0, -0.1] {
        let config = IrlConfig {
            gamma,
            ..IrlConfig::default()
        };
        assert!(matches!(
            apprenticeship_learning(&model, &features, &[0.0; 5], &config),
            Err(Error::Config(ConfigError::Invalid { .. }))
        ));
    }
    assert!(matches!(
        apprenticeship_learning(&model, &features, &[0.0; 3], &IrlConfig::default())
            .err()
            .and_then(|e| e.algorithm_error::<IrlError>().cloned()),
        Some(IrlError::ExpertShape {
            expected: 5,
            got: 3
        })
    ));
    // Demonstrations of a continuous task have no state indices.
    let mut env = make("Pendulum-v1").unwrap();
    let mut random = RandomAgent::new(RandomConfig::default(), env.as_ref()).unwrap();
    let demos = Demonstrations::record(&mut random, env.as_mut(), 1, 0, false).unwrap();
    assert!(matches!(
        demonstrated_feature_expectations(&demos, &features, 0.9)
            .err()
            .and_then(|e| e.algorithm_error::<IrlError>().cloned()),
        Some(IrlError::NotTabular { .. })
    ));
    // Demonstrations of another grid: the feature map does not fit.
    let mut env = make("FrozenLakeDeterministic-v1").unwrap();
    let mut random = RandomAgent::new(RandomConfig::default(), env.as_ref()).unwrap();
    let demos = Demonstrations::record(&mut random, env.as_mut(), 1, 0, false).unwrap();
    assert!(matches!(
        demonstrated_feature_expectations(&demos, &features, 0.9)
            .err()
            .and_then(|e| e.algorithm_error::<IrlError>().cloned()),
        Some(IrlError::FeatureShape { states: 16, .. })
    ));
    let empty = Demonstrations::empty(env.as_ref(), "random");
    assert!(matches!(
        demonstrated_feature_expectations(&empty, &FeatureMap::one_hot(16), 0.9)
            .err()
            .and_then(|e| e.algorithm_error::<IrlError>().cloned()),
        Some(IrlError::NoDemonstrations)
    ));
}
