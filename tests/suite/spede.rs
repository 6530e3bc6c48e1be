//! SPEDE: the random features against the Gaussian kernel they estimate, the dynamics
//! regression and the reward error against their formulas, the posterior draw's covariance
//! against `Λ⁻¹` (and the batched bonus against the per-row one), update isolation, Thompson sampling's per-episode draw, the standardisation of
//! unbounded observations, checkpoints and determinism.

use crate::common::{t2, values};
use cinder::agent::Agent;
use cinder::agent::spede::{Spede, SpedeConfig, ThompsonConfig};
use cinder::config::Backend;
use cinder::env::{Action, make, standard_normal};
use cinder::nn::{Activation, to_vec};
use cinder::repr::dynamics::{RffDynamics, RffDynamicsConfig, column_moments};
use cinder::repr::ucb::UcbBonus;
use cinder::train::Learn;
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

fn quick(seed: u64) -> SpedeConfig {
    SpedeConfig {
        seed,
        num_frequencies: 16,
        model_hidden: vec![32],
        actor_arch: vec![32],
        learning_starts: 200,
        batch_size: 32,
        thompson: ThompsonConfig {
            scale: 1.0,
            candidates: 8,
        },
        ..SpedeConfig::default()
    }
}

fn model(m: usize, bandwidth: f64) -> RffDynamics {
    let config = RffDynamicsConfig {
        state_dim: 2,
        action_dim: 1,
        hidden: vec![8],
        num_frequencies: m,
        bandwidth,
        activation: Activation::Elu,
    };
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
    let device = Backend::Flex.device().autodiff();
    RffDynamics::new(&config, &[0.5, -1.0], &[2.0, 4.0], &mut rng, &device)
}

#[test]
fn random_features_estimate_the_gaussian_kernel() {
    let (m, sigma) = (20_000, 0.7);
    let rff = model(m, sigma);
    let device = Backend::Flex.device().autodiff();
    let points = [[0.0f32, 0.0], [0.3, -0.2], [1.0, 0.5], [-0.9, 1.4]];
    let flat: Vec<f32> = points.iter().flatten().copied().collect();
    let phi = to_vec(rff.random_features(t2(&flat, 2, &device)));
    let row = |i: usize| &phi[i * 2 * m..(i + 1) * 2 * m];
    for i in 0..points.len() {
        // [cos, sin] pairs: ‖φ‖² = m exactly.
        let norm: f64 = row(i).iter().map(|&v| f64::from(v).powi(2)).sum();
        assert!(
            (norm - m as f64).abs() < 1e-2 * m as f64 * 1e-3,
            "‖φ‖² {norm}"
        );
        for j in 0..points.len() {
            let dot: f64 = row(i)
                .iter()
                .zip(row(j))
                .map(|(&a, &b)| f64::from(a) * f64::from(b))
                .sum::<f64>()
                / m as f64;
            let d2: f64 = (0..2)
                .map(|k| f64::from(points[i][k] - points[j][k]).powi(2))
                .sum();
            let kernel = (-d2 / (2.0 * sigma * sigma)).exp();
            // Monte-Carlo error of m cosines: about 1/√m ≈ 0.007.
            assert!((dot - kernel).abs() < 0.03, "k({i},{j}): {dot} vs {kernel}");
        }
    }
    // A narrower bandwidth makes the same pair less similar.
    let narrow = model(m, 0.2);
    let phi = to_vec(narrow.random_features(t2(&flat[..4], 2, &device)));
    let dot: f64 = phi[..2 * m]
        .iter()
        .zip(&phi[2 * m..])
        .map(|(&a, &b)| f64::from(a) * f64::from(b))
        .sum::<f64>()
        / m as f64;
    assert!(
        (dot - (-0.13f64 / (2.0 * 0.04)).exp()).abs() < 0.03,
        "{dot}"
    );
}

#[test]
fn the_model_losses_are_the_regression_and_reward_errors() {
    let rff = model(4, 1.0);
    let device = Backend::Flex.device().autodiff();
    let s = [1.0f32, 3.0, -0.5, -1.0, 2.5, 7.0];
    let a = [0.2f32, -0.7, 1.0];
    let s2 = [1.5f32, 2.0, 0.0, -3.0, 2.0, 5.0];
    let r = [-1.0f32, 0.5, 2.0];
    let (dynamics, reward) = rff.losses(
        t2(&s, 2, &device),
        t2(&a, 1, &device),
        t2(&s2, 2, &device),
        t2(&r, 1, &device),
    );
    let predicted = to_vec(rff.predict(t2(&s, 2, &device), t2(&a, 1, &device)));
    // The same predictions from the networks by hand: f̃ = s̃ + Δ([s̃, a]).
    let (center, scale) = ([0.5f32, -1.0], [2.0f32, 4.0]);
    let standardised: Vec<f32> = s
        .iter()
        .enumerate()
        .map(|(i, v)| (v - center[i % 2]) / scale[i % 2])
        .collect();
    let input: Vec<f32> = (0..3)
        .flat_map(|i| [standardised[2 * i], standardised[2 * i + 1], a[i]])
        .collect();
    let delta = to_vec(rff.dynamics.forward(t2(&input, 3, &device)));
    for k in 0..6 {
        assert!((predicted[k] - (standardised[k] + delta[k])).abs() < 1e-6);
    }
    // L_f = (1/(B n)) Σ ‖f̃ − s̃'‖², the target standardised like the input.
    let expected: f64 = (0..6)
        .map(|k| {
            let target = (s2[k] - center[k % 2]) / scale[k % 2];
            f64::from(predicted[k] - target).powi(2)
        })
        .sum::<f64>()
        / 6.0;
    let got = dynamics.into_scalar::<f32>() as f64;
    assert!(
        (got - expected).abs() < 1e-5 * (1.0 + expected),
        "{got} vs {expected}"
    );
    let r_hat = to_vec(rff.reward.forward(t2(&input, 3, &device)));
    let expected: f64 = (0..3)
        .map(|i| f64::from(r_hat[i] - r[i]).powi(2))
        .sum::<f64>()
        / 3.0;
    let got = reward.into_scalar::<f32>() as f64;
    assert!(
        (got - expected).abs() < 1e-5 * (1.0 + expected),
        "{got} vs {expected}"
    );
    // The features are [φ(f̃), r̂].
    let psi = to_vec(rff.features(t2(&s, 2, &device), t2(&a, 1, &device)));
    assert_eq!(psi.len(), 3 * 9);
    for i in 0..3 {
        assert!((psi[i * 9 + 8] - r_hat[i]).abs() < 1e-6);
    }
    let phi = to_vec(rff.random_features(t2(&predicted, 2, &device)));
    for i in 0..3 {
        for j in 0..8 {
            assert!((psi[i * 9 + j] - phi[i * 8 + j]).abs() < 1e-6);
        }
    }
}

#[test]
fn posterior_draws_have_the_inverse_precision_as_covariance() {
    let mut precision = UcbBonus::new(3, 0.5, 1.0, 0).unwrap();
    for phi in [
        [1.0f32, 0.2, -0.3],
        [0.1, 2.0, 0.4],
        [-0.5, 0.3, 1.5],
        [0.7, 0.7, 0.0],
    ] {
        precision.add(&phi).unwrap();
    }
    // Λ⁻¹ from Λ itself (Gauss–Jordan in f64), independent of the incremental inverse.
    let gram = precision.gram().to_vec();
    let mut m: Vec<Vec<f64>> = (0..3)
        .map(|i| {
            let mut row = gram[i * 3..i * 3 + 3].to_vec();
            row.extend((0..3).map(|j| f64::from(u8::from(i == j))));
            row
        })
        .collect();
    for c in 0..3 {
        let pivot = m[c][c];
        for v in m[c].iter_mut() {
            *v /= pivot;
        }
        let pivot_row = m[c].clone();
        for (r, row) in m.iter_mut().enumerate() {
            if r != c {
                let f = row[c];
                for (x, p) in row.iter_mut().zip(&pivot_row) {
                    *x -= f * p;
                }
            }
        }
    }
    let inverse: Vec<f64> = m.iter().flat_map(|row| row[3..].to_vec()).collect();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
    let n = 100_000;
    let mut second = [0.0f64; 9];
    let mut first = [0.0f64; 3];
    for _ in 0..n {
        let g: Vec<f64> = (0..3).map(|_| standard_normal(&mut rng)).collect();
        let xi = precision.posterior_draw(&g).unwrap();
        for i in 0..3 {
            first[i] += xi[i] / n as f64;
            for j in 0..3 {
                second[i * 3 + j] += xi[i] * xi[j] / n as f64;
            }
        }
    }
    let largest = inverse.iter().cloned().fold(0.0f64, |a, b| a.max(b.abs()));
    for k in 0..9 {
        assert!(
            (second[k] - inverse[k]).abs() < 0.02 * largest,
            "cov[{k}] {} vs Λ⁻¹ {}",
            second[k],
            inverse[k]
        );
    }
    assert!(first.iter().all(|m| m.abs() < 0.02 * largest.sqrt()));
    assert!(
        precision.posterior_draw(&[0.0, 1.0]).is_err(),
        "two normals for d = 3"
    );
}

fn filled(config: SpedeConfig) -> Spede {
    let device = Backend::Flex.device();
    let mut env = make("Pendulum-v1").unwrap();
    let mut agent = Spede::new(config, env.as_ref(), &device).unwrap();
    agent.learn(env.as_mut(), 200).unwrap(); // fills the buffer, no updates yet
    agent
}

#[test]
fn model_steps_leave_the_critics_alone_and_td3_steps_leave_the_model_alone() {
    let mut agent = filled(quick(0));
    let mut replay = agent.replay().clone();
    let batch = replay.sample(32);
    let (model, critics) = (values(agent.model()), values(agent.critics()));
    let obs = [0.3, -0.9, 1.5];
    let policy = agent.policy(&obs).unwrap();
    let losses = agent.model_step(&batch);
    assert!(losses.dynamics > 0.0 && losses.reward > 0.0);
    assert_eq!(
        values(agent.critics()),
        critics,
        "a model step moved a critic"
    );
    assert_eq!(agent.policy(&obs).unwrap(), policy);
    let moved = values(agent.model());
    assert_ne!(moved, model);
    // The frequencies and the standardisation are never trained.
    for k in [1, 2, 3] {
        assert_eq!(moved[moved.len() - k], model[model.len() - k]);
    }
    let (model, ema) = (values(agent.model()), values(agent.model_ema()));
    for _ in 0..2 {
        assert!(
            agent
                .actor_critic_step(&replay, &batch)
                .unwrap()
                .iter()
                .all(|(_, v)| v.is_finite())
        );
    }
    assert_eq!(
        values(agent.model()),
        model,
        "a critic step moved the model"
    );
    assert_eq!(values(agent.model_ema()), ema);
    assert_ne!(values(agent.critics()), critics);
    assert_ne!(agent.policy(&obs).unwrap(), policy);
}

#[test]
fn thompson_sampling_draws_once_per_episode_from_the_current_precision() {
    let device = Backend::Flex.device();
    let mut env = make("Pendulum-v1").unwrap();
    let mut agent = Spede::new(quick(0), env.as_ref(), &device).unwrap();
    agent.learn(env.as_mut(), 300).unwrap(); // 100 updates, half-way through an episode
    let obs = env.reset(Some(5));
    let first = agent.explore(&obs).unwrap();
    let draw = agent.posterior_draw().unwrap().to_vec();
    assert_eq!(draw.len(), 33);
    let step = |agent: &mut Spede, obs: &[f32], action: &Action, end: bool| {
        agent
            .observe(&cinder::agent::Experience {
                observation: obs,
                action,
                reward: -1.0,
                next_observation: obs,
                terminated: false,
                truncated: end,
            })
            .unwrap();
    };
    step(&mut agent, &obs, &first, false);
    agent.explore(&obs).unwrap();
    assert_eq!(
        agent.posterior_draw().unwrap(),
        &draw[..],
        "redrawn mid-episode"
    );
    step(&mut agent, &obs, &first, true);
    assert!(
        agent.posterior_draw().is_none(),
        "an episode's end keeps the draw"
    );
    agent.explore(&obs).unwrap();
    let fresh = agent.posterior_draw().unwrap().to_vec();
    assert_ne!(fresh, draw);
    // The new draw follows the current Λ (301 transitions in it): ξᵀΛξ / β² is χ² with d = 33
    // degrees of freedom (mean 33, sd 8). A draw from the prior λ I would give ≈ tr(Λ)/λ, in
    // the thousands.
    let gram = agent.precision().gram();
    let quadratic: f64 = (0..33)
        .map(|i| {
            (0..33)
                .map(|j| f64::from(fresh[i]) * gram[i * 33 + j] * f64::from(fresh[j]))
                .sum::<f64>()
        })
        .sum();
    assert!((5.0..100.0).contains(&quadratic), "ξᵀΛξ = {quadratic}");
    // Off (β = 0), exploring is the actor plus noise: no draw is made.
    let mut off = Spede::new(
        SpedeConfig {
            thompson: ThompsonConfig {
                scale: 0.0,
                candidates: 8,
            },
            ..quick(0)
        },
        env.as_ref(),
        &device,
    )
    .unwrap();
    off.learn(env.as_mut(), 300).unwrap();
    off.explore(&obs).unwrap();
    assert!(off.posterior_draw().is_none());
}

#[test]
fn bounds_standardise_only_real_bounds_and_constant_columns_keep_scale_one() {
    use cinder::repr::dynamics::box_standardisation;
    let got = box_standardisation(
        &[-1.2, -f32::MAX, f32::NEG_INFINITY, -1e5, 3.0],
        &[0.6, f32::MAX, 1.0, 1e5, 3.0],
    );
    let (center, half) = got[0].unwrap();
    assert!(
        (center + 0.3).abs() < 1e-6 && (half - 0.9).abs() < 1e-6,
        "{center}, {half}"
    );
    // Gymnasium's ±f32::MAX, an infinite bound, a 2·10⁵-wide box and an empty one are not
    // bounds to scale by.
    assert!(got[1..].iter().all(Option::is_none), "{got:?}");
    let (mean, std) = column_moments(&[1.0, 5.0, 3.0, 5.0], 2);
    assert_eq!(mean, vec![2.0, 5.0]);
    assert_eq!(std, vec![1.0, 1.0], "a constant column keeps scale 1");
    let (_, std) = column_moments(&[0.0, 2.0, 4.0], 1);
    assert!((std[0] - (8.0f32 / 3.0).sqrt()).abs() < 1e-6);
}

#[test]
fn unbounded_observations_are_standardised_by_the_warm_up_data() {
    let device = Backend::Flex.device();
    // ContinuousCartPole's velocities are unbounded; its position and angle are not.
    let mut env = make("ContinuousCartPole-v0").unwrap();
    let mut agent = Spede::new(quick(0), env.as_ref(), &device).unwrap();
    agent.learn(env.as_mut(), 200).unwrap();
    let before = values(agent.model());
    agent.learn(env.as_mut(), 1).unwrap(); // the first update
    let replay = agent.replay();
    // The first update comes after its own transition is stored: 201 rows.
    assert_eq!(replay.len(), 201);
    let rows: Vec<f32> = (0..replay.len())
        .flat_map(|k| replay.get(k).observation.to_vec())
        .collect();
    let (mean, std) = column_moments(&rows, 4);
    let after = values(agent.model());
    let (center, scale) = (&after[after.len() - 2], &after[after.len() - 1]);
    let (old_center, old_scale) = (&before[before.len() - 2], &before[before.len() - 1]);
    let cinder::env::Space::Box { low, high, .. } = env.observation_space().clone() else {
        unreachable!("ContinuousCartPole observes a Box")
    };
    for i in 0..4 {
        if low[i].is_finite() && high[i].is_finite() {
            assert_eq!((center[i], scale[i]), (old_center[i], old_scale[i]));
            assert!((scale[i] - (high[i] - low[i]) / 2.0).abs() < 1e-6);
        } else {
            assert!((center[i] - mean[i]).abs() < 1e-6, "centre {i}");
            assert!((scale[i] - std[i]).abs() < 1e-6, "scale {i}");
        }
    }
    // The EMA copy reads the same standardisation and frequencies (to rounding: it is blended).
    let ema = values(agent.model_ema());
    for k in 1..=3 {
        for (e, m) in ema[ema.len() - k].iter().zip(&after[after.len() - k]) {
            assert!(
                (e - m).abs() <= 1e-6 * m.abs().max(1.0),
                "EMA {e} vs model {m}"
            );
        }
    }
}

#[test]
fn checkpoints_round_trip_and_seeds_repeat() {
    let device = Backend::Flex.device();
    let run = |seed| {
        let mut env = make("Pendulum-v1").unwrap();
        let mut agent = Spede::new(quick(seed), env.as_ref(), &device).unwrap();
        let report = agent.learn(env.as_mut(), 400).unwrap();
        (agent, (report.episodes, report.last_returns_mean))
    };
    let obs = [0.3, -0.9, 1.5];
    let (mut agent, report) = run(3);
    let (again, report_again) = run(3);
    assert_eq!(report, report_again, "a seeded run is not deterministic");
    assert_eq!(values(agent.model()), values(again.model()));
    assert_eq!(values(agent.critics()), values(again.critics()));
    assert_ne!(agent.policy(&obs).unwrap(), run(4).0.policy(&obs).unwrap());

    let path =
        std::env::temp_dir().join(format!("cinder-spede-{}.safetensors", std::process::id()));
    agent.save(&path).unwrap();
    let mut loaded = Spede::load(&path, &device).unwrap();
    assert_eq!(values(loaded.model()), values(agent.model()));
    assert_eq!(values(loaded.model_ema()), values(agent.model_ema()));
    assert_eq!(values(loaded.critics()), values(agent.critics()));
    assert_eq!(
        loaded.q_values(&obs, &[0.5]).unwrap(),
        agent.q_values(&obs, &[0.5]).unwrap()
    );
    for o in [obs, [1.0, 0.0, -3.0], [-0.6, 0.8, 7.9]] {
        assert_eq!(loaded.act(&o, true).unwrap(), agent.act(&o, true).unwrap());
    }
    let mut any = cinder::agent::load(&path, &device).unwrap();
    assert_eq!(any.algorithm(), Spede::ID);
    assert_eq!(any.act(&obs, true).unwrap(), agent.act(&obs, true).unwrap());
    assert!(
        cinder::agent::Speder::load(&path, &device).is_err(),
        "wrong algorithm accepted"
    );
    let _ = std::fs::remove_file(&path);

    assert!(
        agent.features(&obs, &[0.5, 0.1]).is_err(),
        "an action of 2 values"
    );
    assert!(agent.q_values(&obs, &[f32::NAN]).is_err(), "a NaN action");
    assert!(
        agent.act(&[0.0, 1.0], true).is_err(),
        "an observation of 2 values"
    );
    assert!(
        agent.explore(&[0.0, 1.0]).is_err(),
        "an observation of 2 values"
    );
    let discrete = make("CartPole-v1").unwrap();
    assert!(Spede::new(quick(0), discrete.as_ref(), &device).is_err());
    let no_candidates = SpedeConfig {
        thompson: ThompsonConfig {
            scale: 1.0,
            candidates: 0,
        },
        ..quick(0)
    };
    let pendulum = make("Pendulum-v1").unwrap();
    assert!(Spede::new(no_candidates, pendulum.as_ref(), &device).is_err());
}

/// The shipped models: Pendulum-v1 swung up (≥ −200) and MountainCarContinuous-v0 solved (≥ 90)
/// over 10 fresh episodes, rebuilt from the file alone.
#[test]
fn the_shipped_models_solve_their_tasks() {
    let device = Backend::Flex.device();
    for (env_id, threshold) in [("Pendulum-v1", -200.0), ("MountainCarContinuous-v0", 90.0)] {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("models")
            .join(format!("spede-{env_id}.safetensors"));
        let mut agent = Spede::load(&path, &device).unwrap();
        let mut env = make(env_id).unwrap();
        let result = cinder::train::evaluate(&mut agent, env.as_mut(), 10, 0, true).unwrap();
        assert!(result.mean >= threshold, "{env_id}: {}", result.mean);
    }
}
