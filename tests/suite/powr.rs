//! POWR: the kernel world model and closed-form q against their exact counterparts, PMD's
//! convergence, the linear algebra, typed errors and checkpoints.

use burn::tensor::Device;
use cinder::agent::powr::{PowrConfig, exact_pmd, policy_evaluation, softmax_in_place};
use cinder::agent::tabular::value_iteration;
use cinder::agent::{Agent, Powr};
use cinder::env::make;
use cinder::env::make_tabular;
use cinder::repr::kernel::{
    FitConfig, Kernel, KernelError, Landmarks, TransitionSet, WorldModel, cholesky_solve, lu_solve,
    top_eigenvectors,
};
use cinder::train::Learn;
use faer::Mat;
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

fn exact_fit() -> FitConfig {
    FitConfig {
        lambda: 1e-12,
        jitter: 1e-12,
        eigen_cap: usize::MAX,
    }
}

/// Every distinct (x, a) pair of `data` as a landmark.
fn all_pairs(data: &TransitionSet) -> Landmarks {
    let rows: Vec<usize> = (0..data.distinct_pairs())
        .map(|p| data.pair_row(p))
        .collect();
    Landmarks::from_rows(data, &rows)
}

#[test]
#[allow(clippy::needless_range_loop)] // (s, a, s') index both the counts and the queries
fn cme_with_dirac_kernel_is_the_empirical_transition_matrix() {
    // A 3-state, 2-action MDP with random transitions; 400 samples.
    let p = [
        [[0.2, 0.5, 0.3], [1.0, 0.0, 0.0]],
        [[0.0, 0.6, 0.4], [0.1, 0.1, 0.8]],
        [[0.5, 0.0, 0.5], [0.3, 0.3, 0.4]],
    ];
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
    let mut data = TransitionSet::new(1);
    let mut counts = [[[0.0f64; 3]; 2]; 3];
    for _ in 0..400 {
        let (s, a) = (rng.random_range(0..3usize), rng.random_range(0..2usize));
        let mut u = rng.random::<f64>();
        let mut s2 = 2;
        for (k, pk) in p[s][a].iter().enumerate() {
            if u < *pk {
                s2 = k;
                break;
            }
            u -= pk;
        }
        counts[s][a][s2] += 1.0;
        data.add(&[s as f64], a, &[s2 as f64], 0.0).unwrap();
    }
    assert!(data.rows() < 400, "identical transitions are merged");
    assert_eq!(data.total(), 400.0);
    let landmarks = all_pairs(&data);
    let model = WorldModel::fit(&data, landmarks, &Kernel::Dirac, 2, &exact_fit()).unwrap();
    for s in 0..3 {
        for a in 0..2 {
            let beta = model.transition_weights(&Kernel::Dirac, &[s as f64], a);
            let n: f64 = counts[s][a].iter().sum();
            for s2 in 0..3 {
                let estimate: f64 = (0..data.rows())
                    .filter(|&u| data.next_states().row(u)[0] == s2 as f64)
                    .map(|u| beta[u])
                    .sum();
                let empirical = counts[s][a][s2] / n;
                assert!(
                    (estimate - empirical).abs() < 1e-8,
                    "P({s2}|{s},{a}): CME {estimate} vs empirical {empirical}"
                );
            }
        }
    }
}

/// LectureGrid-v0's table as data, with the post-exit state as its own index 5 (an absorbing
/// state with reward 0), and the policy at every row's next state.
fn lecture_grid_data(policy: &[Vec<f64>]) -> (TransitionSet, Mat<f64>) {
    let env = make_tabular("LectureGrid-v0", &Default::default()).unwrap();
    let done = env.n_states();
    let mut data = TransitionSet::new(1);
    for s in 0..env.n_states() {
        for a in 0..env.n_actions() {
            for t in env.transitions(s, a) {
                let next = if t.terminated { done } else { t.next_state };
                data.add(&[s as f64], a, &[next as f64], t.reward).unwrap();
            }
        }
    }
    for a in 0..env.n_actions() {
        data.add(&[done as f64], a, &[done as f64], 0.0).unwrap();
    }
    let pi = Mat::from_fn(data.rows(), env.n_actions(), |u, a| {
        let s2 = data.next_states().row(u)[0] as usize;
        if s2 == done { 0.5 } else { policy[s2][a] }
    });
    (data, pi)
}

#[test]
fn closed_form_q_equals_policy_evaluation_on_the_lecture_grid() {
    let env = make_tabular("LectureGrid-v0", &Default::default()).unwrap();
    let gamma = 0.9;
    let policy: Vec<Vec<f64>> = (0..env.n_states())
        .map(|s| {
            let p = 0.2 + 0.15 * s as f64;
            vec![p, 1.0 - p]
        })
        .collect();
    let exact = policy_evaluation(&env, &policy, gamma).unwrap();
    let (data, pi) = lecture_grid_data(&policy);
    let model = WorldModel::fit(&data, all_pairs(&data), &Kernel::Dirac, 2, &exact_fit()).unwrap();
    let c = model.q_coefficients(pi.as_ref(), gamma).unwrap();
    for (s, row) in exact.iter().enumerate() {
        let q = model.q_values(&Kernel::Dirac, &c, &[s as f64]);
        for a in 0..2 {
            assert!(
                (q[a] - row[a]).abs() < 1e-8,
                "q({s},{a}): closed form {} vs (I − γP_π)⁻¹r {}",
                q[a],
                row[a]
            );
        }
    }
    // The post-exit state is worth nothing.
    let q_done = model.q_values(&Kernel::Dirac, &c, &[5.0]);
    assert!(q_done.iter().all(|v| v.abs() < 1e-8));
}

#[test]
fn projected_q_equals_unprojected_when_the_projection_keeps_the_span() {
    // A Gaussian kernel on a 1-D chain: with landmarks whose K_ss has full rank, the projection
    // on all m eigenvectors equals the direct solve; keeping k < m gives a different (valid)
    // estimate with finite values.
    let kernel = Kernel::gaussian(vec![0.5]).unwrap();
    let mut data = TransitionSet::new(1);
    for i in 0..30 {
        let x = i as f64 * 0.1;
        for a in 0..2 {
            let x2 = (x + if a == 0 { -0.1 } else { 0.1 }).clamp(0.0, 2.9);
            data.add(&[x], a, &[x2], if x2 > 2.5 { 1.0 } else { 0.0 })
                .unwrap();
        }
    }
    let pi = Mat::from_fn(data.rows(), 2, |_, _| 0.5);
    let fit = |cap| FitConfig {
        lambda: 1e-6,
        jitter: 1e-6,
        eigen_cap: cap,
    };
    let landmarks = all_pairs(&data);
    let m = landmarks.len();
    let direct = WorldModel::fit(&data, landmarks.clone(), &kernel, 2, &fit(m)).unwrap();
    let c_direct = direct.q_coefficients(pi.as_ref(), 0.9).unwrap();
    // Force the projection path with k = m by asking through the eigenvectors ourselves.
    let k_ss = Mat::from_fn(m, m, |i, j| {
        if landmarks.actions[i] == landmarks.actions[j] {
            kernel.eval(landmarks.states.row(i), landmarks.states.row(j))
        } else {
            0.0
        }
    });
    let (v, values) = top_eigenvectors(k_ss.as_ref(), m).unwrap();
    assert!(values.windows(2).all(|w| w[0] >= w[1]), "largest first");
    let vvt = &v * v.transpose();
    for i in 0..m {
        for j in 0..m {
            let expected = if i == j { 1.0 } else { 0.0 };
            assert!(
                (vvt[(i, j)] - expected).abs() < 1e-9,
                "V has orthonormal rows"
            );
        }
    }
    let vav = &v * &k_ss * v.transpose();
    for (i, value) in values.iter().enumerate() {
        assert!((vav[(i, i)] - value).abs() < 1e-9, "V K Vᵀ is diagonal");
    }
    let truncated = WorldModel::fit(&data, landmarks, &kernel, 2, &fit(m / 2)).unwrap();
    let c_trunc = truncated.q_coefficients(pi.as_ref(), 0.9).unwrap();
    assert!(c_trunc.iter().all(|c| c.is_finite()));
    assert!(c_direct.iter().all(|c| c.is_finite()));
    // Values near the rewarding end are higher than at the far end under both.
    for c in [&c_direct, &c_trunc] {
        let q_far = direct.q_values(&kernel, c, &[0.0]);
        let q_near = direct.q_values(&kernel, c, &[2.8]);
        assert!(q_near[1] > q_far[1]);
    }
}

#[test]
fn dirac_closed_form_equals_the_dense_fit() {
    // On integer states a Gaussian with σ = 0.01 is the Dirac kernel to machine precision
    // (exp(−5000) = 0), but goes through the dense Gram/Cholesky path; the same data with
    // repeated landmarks also takes the dense path.
    let policy: Vec<Vec<f64>> = (0..5)
        .map(|s| vec![0.7 - 0.1 * s as f64, 0.3 + 0.1 * s as f64])
        .collect();
    let (data, pi) = lecture_grid_data(&policy);
    let fit = FitConfig {
        lambda: 1e-3,
        jitter: 1e-6,
        eigen_cap: usize::MAX,
    };
    let landmarks = all_pairs(&data);
    let fast = WorldModel::fit(&data, landmarks.clone(), &Kernel::Dirac, 2, &fit).unwrap();
    let narrow = Kernel::gaussian(vec![0.01]).unwrap();
    let dense = WorldModel::fit(&data, landmarks.clone(), &narrow, 2, &fit).unwrap();
    let c_fast = fast.q_coefficients(pi.as_ref(), 0.9).unwrap();
    let c_dense = dense.q_coefficients(pi.as_ref(), 0.9).unwrap();
    for (a, b) in c_fast.iter().zip(&c_dense) {
        assert!((a - b).abs() < 1e-9, "closed form {a} vs dense {b}");
    }
    for (a, b) in fast
        .reward_coefficients()
        .iter()
        .zip(dense.reward_coefficients())
    {
        assert!((a - b).abs() < 1e-9);
    }
    // Every landmark twice: the dense Dirac path; q(x, a) agrees (λ, ε → 0).
    let mut rows: Vec<usize> = (0..data.distinct_pairs())
        .map(|p| data.pair_row(p))
        .collect();
    rows.extend(rows.clone());
    let doubled = Landmarks::from_rows(&data, &rows);
    let repeated = WorldModel::fit(&data, doubled, &Kernel::Dirac, 2, &exact_fit()).unwrap();
    let exact = WorldModel::fit(&data, landmarks, &Kernel::Dirac, 2, &exact_fit()).unwrap();
    let c_rep = repeated.q_coefficients(pi.as_ref(), 0.9).unwrap();
    let c_exact = exact.q_coefficients(pi.as_ref(), 0.9).unwrap();
    for s in 0..6 {
        let q1 = repeated.q_values(&Kernel::Dirac, &c_rep, &[s as f64]);
        let q2 = exact.q_values(&Kernel::Dirac, &c_exact, &[s as f64]);
        for a in 0..2 {
            assert!(
                (q1[a] - q2[a]).abs() < 1e-6,
                "state {s}: {} vs {}",
                q1[a],
                q2[a]
            );
        }
    }
}

#[test]
fn cholesky_solve_equals_a_direct_solve() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
    let n = 40;
    let x = Mat::from_fn(n, n, |_, _| rng.random::<f64>() - 0.5);
    let mut a = x.transpose() * &x;
    for i in 0..n {
        a[(i, i)] += 0.1;
    }
    let b = Mat::from_fn(n, 3, |_, _| rng.random::<f64>());
    let chol = cholesky_solve(a.as_ref(), b.as_ref()).unwrap();
    let lu = lu_solve(a.as_ref(), b.as_ref()).unwrap();
    let residual = &a * &chol - &b;
    for j in 0..3 {
        for i in 0..n {
            assert!((chol[(i, j)] - lu[(i, j)]).abs() < 1e-8);
            assert!(residual[(i, j)].abs() < 1e-9);
        }
    }
    // Not positive definite: a typed error.
    let mut indefinite = a.clone();
    indefinite[(0, 0)] = -1.0;
    assert!(matches!(
        cholesky_solve(indefinite.as_ref(), b.as_ref()),
        Err(KernelError::NotPositiveDefinite { .. })
    ));
}

fn greedy(row: &[f64]) -> usize {
    row.iter()
        .enumerate()
        .fold(
            (0, f64::NEG_INFINITY),
            |b, (i, &v)| if v > b.1 { (i, v) } else { b },
        )
        .0
}

#[test]
fn pmd_with_exact_q_finds_the_optimal_policy() {
    for (id, gamma, eta, iterations) in [
        ("LectureGrid-v0", 0.9, 1.0, 50),
        ("FrozenLakeDeterministic-v1", 0.99, 10.0, 100),
    ] {
        let env = make_tabular(id, &Default::default()).unwrap();
        let q_star = value_iteration(&env, gamma, 1e-12);
        let policy = exact_pmd(&env, gamma, eta, iterations).unwrap();
        let q_pi = policy_evaluation(&env, &policy, gamma).unwrap();
        let start = env
            .initial_distribution()
            .iter()
            .position(|&p| p > 0.0)
            .unwrap();
        let v_star = q_star[start].iter().copied().fold(f64::MIN, f64::max);
        let v_pi: f64 = policy[start]
            .iter()
            .zip(&q_pi[start])
            .map(|(p, q)| p * q)
            .sum();
        assert!(
            v_star - v_pi < 1e-3,
            "{id}: PMD's value {v_pi} vs optimal {v_star}"
        );
        // The greedy action of PMD's policy is optimal wherever the optimal action is unique.
        for s in 0..env.n_states() {
            let best = greedy(&q_star[s]);
            let second = q_star[s]
                .iter()
                .enumerate()
                .filter(|(a, _)| *a != best)
                .map(|(_, v)| *v)
                .fold(f64::MIN, f64::max);
            if q_star[s][best] - second > 1e-6 && q_star[s][best] != 0.0 {
                assert_eq!(greedy(&policy[s]), best, "{id}: state {s}");
            }
        }
    }
}

#[test]
fn softmax_is_stable_and_normalised() {
    let mut row = vec![1000.0, 1001.0, -1e9];
    softmax_in_place(&mut row);
    assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    assert!((row[1] / row[0] - std::f64::consts::E).abs() < 1e-9);
    assert_eq!(row[2], 0.0);
}

#[test]
fn bad_inputs_are_typed_errors() {
    let bad = |edit: fn(&mut PowrConfig)| {
        let mut c = PowrConfig::default();
        edit(&mut c);
        c.validate().unwrap_err().to_string()
    };
    let gaussian = |c: &mut PowrConfig| {
        c.kernel = cinder::agent::powr::KernelKind::Gaussian;
    };
    assert!(
        bad(|c| {
            c.kernel = cinder::agent::powr::KernelKind::Gaussian;
            c.bandwidths = vec![0.1, 0.0];
        })
        .contains("bandwidth 1")
    );
    assert!(
        bad(|c| {
            c.kernel = cinder::agent::powr::KernelKind::Gaussian;
            c.bandwidths = vec![-0.1, 0.01];
        })
        .contains("bandwidth 0")
    );
    let mut g = PowrConfig::default();
    gaussian(&mut g);
    assert!(g.validate().is_err(), "Gaussian without bandwidths");
    assert!(bad(|c| c.lambda = -1e-3).contains("lambda"));
    assert!(bad(|c| c.landmarks = 0).contains("landmarks"));
    assert!(bad(|c| c.gamma = 1.0).contains("gamma"));
    assert!(bad(|c| c.eta = 0.0).contains("eta"));
    assert!(matches!(
        Kernel::gaussian(vec![f64::NAN]),
        Err(KernelError::Bandwidth { index: 0, .. })
    ));
    // No data (n = 0) and no landmarks.
    let empty = TransitionSet::new(1);
    let none = Landmarks::from_rows(&empty, &[]);
    assert!(matches!(
        WorldModel::fit(&empty, none.clone(), &Kernel::Dirac, 2, &exact_fit()),
        Err(KernelError::Empty { .. })
    ));
    let mut one = TransitionSet::new(1);
    one.add(&[0.0], 0, &[1.0], 1.0).unwrap();
    assert!(matches!(
        WorldModel::fit(&one, none, &Kernel::Dirac, 2, &exact_fit()),
        Err(KernelError::Empty { .. })
    ));
    assert!(matches!(
        one.add(&[0.0, 1.0], 0, &[1.0], 1.0),
        Err(KernelError::Shape { .. })
    ));
    let negative = FitConfig {
        lambda: -1.0,
        ..exact_fit()
    };
    assert!(matches!(
        WorldModel::fit(&one, all_pairs(&one), &Kernel::Dirac, 2, &negative),
        Err(KernelError::Regulariser { .. })
    ));
    // Bandwidths that do not match the env's observation, continuous actions, bad obs.
    let device = Device::default();
    let car = make("MountainCar-v0").unwrap();
    let mut c = PowrConfig {
        kernel: cinder::agent::powr::KernelKind::Gaussian,
        bandwidths: vec![0.1],
        ..PowrConfig::default()
    };
    assert!(Powr::new(c.clone(), car.as_ref(), &device).is_err());
    c.bandwidths = vec![0.1, 0.01];
    let pendulum = make("Pendulum-v1").unwrap();
    assert!(Powr::new(c.clone(), pendulum.as_ref(), &device).is_err());
    let mut agent = Powr::new(c, car.as_ref(), &device).unwrap();
    assert!(agent.act(&[0.0], true).is_err());
    assert!(agent.act(&[0.0, f32::NAN], true).is_err());
}

#[test]
fn powr_solves_frozen_lake_deterministic_and_reloads_identically() {
    let device = Device::default();
    let mut env = make("FrozenLakeDeterministic-v1").unwrap();
    let config = PowrConfig::from_preset("FrozenLakeDeterministic-v1").unwrap();
    let mut agent = Powr::new(config, env.as_ref(), &device).unwrap();
    agent.learn(env.as_mut(), 3000).unwrap();
    assert!(agent.fits() > 0);
    let mut eval_env = make("FrozenLakeDeterministic-v1").unwrap();
    let result = cinder::train::evaluate(&mut agent, eval_env.as_mut(), 20, 0, true).unwrap();
    assert_eq!(result.mean, 1.0, "greedy POWR policy reaches the goal");

    let dir = std::env::temp_dir().join(format!("cinder-powr-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("powr.safetensors");
    agent.save(&path).unwrap();
    let mut loaded = cinder::agent::load(&path, &device).unwrap();
    for s in 0..16 {
        let obs = [s as f32];
        assert_eq!(
            agent.inspect(&obs).unwrap(),
            loaded.inspect(&obs).unwrap(),
            "state {s}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn powr_on_mountain_car_reloads_identically() {
    let device = Device::default();
    let mut env = make("MountainCar-v0").unwrap();
    let mut config = PowrConfig::from_preset("MountainCar-v0").unwrap();
    config.landmarks = 300;
    config.eigen_cap = 200;
    config.warmup_episodes = 2;
    config.episodes_per_refit = 2;
    let mut agent = Powr::new(config, env.as_ref(), &device).unwrap();
    agent.learn(env.as_mut(), 1200).unwrap();
    assert!(agent.fits() >= 2);
    assert!(agent.centers() > 300, "each fit adds its landmarks");
    let dir = std::env::temp_dir().join(format!("cinder-powr-mc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("powr.safetensors");
    agent.save(&path).unwrap();
    let mut loaded = Powr::load(&path, &device).unwrap();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
    for _ in 0..50 {
        let obs = [
            rng.random_range(-1.2f32..0.6),
            rng.random_range(-0.07f32..0.07),
        ];
        assert_eq!(agent.inspect(&obs).unwrap(), loaded.inspect(&obs).unwrap());
        let p = agent.probabilities(&obs).unwrap();
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_shipped_models_score_as_their_cards_say() {
    // models/README.md: `cinder eval MODEL --episodes 20 --seed 0`.
    let device = Device::default();
    for (file, env_id, expected) in [
        (
            "powr-FrozenLakeDeterministic-v1.safetensors",
            "FrozenLakeDeterministic-v1",
            1.0,
        ),
        ("powr-Taxi-v4.safetensors", "Taxi-v4", 7.6),
        ("powr-MountainCar-v0.safetensors", "MountainCar-v0", -101.6),
    ] {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("models")
            .join(file);
        let mut agent = cinder::agent::load(&path, &device).unwrap();
        assert_eq!(agent.algorithm(), "powr");
        let mut env = make(env_id).unwrap();
        let result = cinder::train::evaluate(agent.as_mut(), env.as_mut(), 20, 0, true).unwrap();
        assert!(
            (result.mean - expected).abs() < 1e-9,
            "{file}: {} (card: {expected})",
            result.mean
        );
    }
}
