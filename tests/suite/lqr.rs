//! LQR: the Riccati recursion and the DARE on hand-computed and simulated references, the
//! linearisation (finite differences against the hand-derived Jacobians), the balance targets,
//! and the agent's offline training, checkpoint and errors.

use std::collections::BTreeMap;

use cinder::Error;
use cinder::agent::lqr::{
    LinearModel, Linearisation, Lqr, LqrConfig, LqrError, Plant, QuadraticCost, dare_residual,
    riccati_step, solve_dare, solve_finite_horizon, spectral_radius,
};
use cinder::agent::{self, Agent};
use cinder::config::{Backend, ConfigError};
use cinder::env::{Env, make, make_with};
use cinder::train::{TrainConfig, Trainer, evaluate};
use faer::Mat;

fn scalar(v: f64) -> Mat<f64> {
    Mat::from_fn(1, 1, |_, _| v)
}

fn scalar_problem(a: f64, b: f64, q: f64, r: f64) -> (LinearModel, QuadraticCost) {
    (
        LinearModel::new(scalar(a), scalar(b)).unwrap(),
        QuadraticCost {
            q: scalar(q),
            r: scalar(r),
        },
    )
}

fn cartpole_problem() -> (LinearModel, QuadraticCost) {
    let config = LqrConfig::from_preset("ContinuousCartPole-v0").unwrap();
    (Plant::CartPole.analytic_model(), config.cost(4, 1))
}

fn fitted(env_id: &str) -> (Lqr, Box<dyn Env>) {
    let mut env = make(env_id).unwrap();
    let config = LqrConfig::from_preset(env_id).unwrap();
    let mut agent = Lqr::new(config, env.as_ref(), &Backend::Flex.device()).unwrap();
    agent.fit(env.as_mut()).unwrap();
    (agent, env)
}

/// `x₀ᵀ … ` — the cost of running `u_t = −K_t x_t` on the linear model for `gains.len()` steps
/// from `x0`, plus the terminal cost `x_Nᵀ Q_N x_N`.
fn simulated_cost(
    model: &LinearModel,
    cost: &QuadraticCost,
    terminal: &Mat<f64>,
    gains: &[Mat<f64>],
    x0: &[f64],
) -> f64 {
    let x = |v: &[f64]| Mat::from_fn(v.len(), 1, |i, _| v[i]);
    let mut state = x(x0);
    let mut total = 0.0;
    for k in gains {
        let u = -(k * &state);
        total +=
            (state.transpose() * &cost.q * &state)[(0, 0)] + (u.transpose() * &cost.r * &u)[(0, 0)];
        state = &model.a * &state + &model.b * &u;
    }
    total + (state.transpose() * terminal * &state)[(0, 0)]
}

#[test]
fn scalar_finite_horizon_recursion_matches_the_hand_computation() {
    // a = b = q = r = 1, Q_N = 1: K = P/(1 + P), P ← 1 + P − P²/(1 + P) = 1 + P/(1 + P):
    // P_N = 1, P_{N−1} = 3/2, P_{N−2} = 8/5, P_{N−3} = 21/13; K_{N−1} = 1/2, 3/5, 8/13.
    let (model, cost) = scalar_problem(1.0, 1.0, 1.0, 1.0);
    let fh = solve_finite_horizon(&model, &cost, &scalar(1.0), 3).unwrap();
    let p: Vec<f64> = fh.cost_to_go.iter().map(|m| m[(0, 0)]).collect();
    let k: Vec<f64> = fh.gains.iter().map(|m| m[(0, 0)]).collect();
    let expected_p = [21.0 / 13.0, 8.0 / 5.0, 3.0 / 2.0, 1.0];
    let expected_k = [8.0 / 13.0, 3.0 / 5.0, 1.0 / 2.0];
    for (got, want) in p.iter().zip(expected_p).chain(k.iter().zip(expected_k)) {
        assert!((got - want).abs() < 1e-15, "{p:?} {k:?}");
    }
    // The optimal cost from x₀ is x₀ᵀ P_0 x₀, and running the gains costs exactly that.
    let run = simulated_cost(&model, &cost, &scalar(1.0), &fh.gains, &[2.0]);
    assert!((run - 4.0 * 21.0 / 13.0).abs() < 1e-12, "{run}");
}

#[test]
fn scalar_dare_solution_is_the_golden_ratio() {
    // P = 1 + P − P²/(1 + P)  ⇔  P² = P + 1:  P = φ, K = P/(1 + P) = 1/φ.
    let (model, cost) = scalar_problem(1.0, 1.0, 1.0, 1.0);
    let s = solve_dare(&model, &cost, 1e-14, 10_000).unwrap();
    let phi = (1.0 + 5f64.sqrt()) / 2.0;
    assert!((s.cost_to_go[(0, 0)] - phi).abs() < 1e-13);
    assert!((s.gain[(0, 0)] - 1.0 / phi).abs() < 1e-13);
    assert!(s.iterations > 5, "{}", s.iterations);
}

#[test]
fn cartpole_dare_residual_is_below_1e_8_and_the_closed_loop_is_stable() {
    let (model, cost) = cartpole_problem();
    let s = solve_dare(&model, &cost, 1e-13, 1_000_000).unwrap();
    let residual = dare_residual(&model, &cost, &s.cost_to_go).unwrap();
    assert!(residual < 1e-8, "DARE residual {residual:e}");
    // The open loop is unstable (the pole falls); the closed loop is not.
    assert!(spectral_radius(model.a.as_ref()).unwrap() > 1.0);
    let radius = spectral_radius(model.closed_loop(s.gain.as_ref()).as_ref()).unwrap();
    assert!(radius < 1.0, "{radius}");
    // P is the cost-to-go: running u = −Kx on the linear model from x₀ costs x₀ᵀ P x₀.
    let x0 = [0.03, -0.02, 0.04, 0.01];
    let gains = vec![s.gain.clone(); 5000];
    let run = simulated_cost(&model, &cost, &Mat::zeros(4, 4), &gains, &x0);
    let x = Mat::from_fn(4, 1, |i, _| x0[i]);
    let predicted = (x.transpose() * &s.cost_to_go * &x)[(0, 0)];
    assert!(
        ((run - predicted) / predicted).abs() < 1e-10,
        "{run} vs {predicted}"
    );
    // A Riccati step from P gives P back.
    let (_, again) = riccati_step(&model, &cost, &s.cost_to_go).unwrap();
    let change = (0..4)
        .flat_map(|i| (0..4).map(move |j| (i, j)))
        .map(|(i, j)| (again[(i, j)] - s.cost_to_go[(i, j)]).abs())
        .fold(0.0, f64::max);
    assert!(change < 1e-8, "{change:e}");
}

#[test]
fn long_finite_horizons_converge_to_the_infinite_horizon_gain() {
    let (model, cost) = cartpole_problem();
    let k = solve_dare(&model, &cost, 1e-13, 1_000_000).unwrap().gain;
    let gap = |horizon: usize| {
        let fh = solve_finite_horizon(&model, &cost, &cost.q, horizon).unwrap();
        assert_eq!(fh.gains.len(), horizon);
        assert_eq!(fh.cost_to_go.len(), horizon + 1);
        (0..4)
            .map(|j| (fh.gains[0][(0, j)] - k[(0, j)]).abs())
            .fold(0.0, f64::max)
    };
    let (short, long) = (gap(20), gap(1500));
    assert!(short > 0.1, "a 20-step horizon still differs: {short}");
    assert!(long < 1e-9, "K_0 of a 1500-step horizon: {long:e}");
    // The time-varying gains are optimal: their cost on the linear model is x₀ᵀ P_0 x₀.
    let fh = solve_finite_horizon(&model, &cost, &cost.q, 100).unwrap();
    let x0 = [0.1, 0.0, -0.05, 0.2];
    let run = simulated_cost(&model, &cost, &cost.q, &fh.gains, &x0);
    let x = Mat::from_fn(4, 1, |i, _| x0[i]);
    let predicted = (x.transpose() * &fh.cost_to_go[0] * &x)[(0, 0)];
    assert!(((run - predicted) / predicted).abs() < 1e-12);
    // … and cost less than the stationary gain over the same horizon.
    let stationary = simulated_cost(&model, &cost, &cost.q, &vec![k; 100], &x0);
    assert!(run <= stationary, "{run} > {stationary}");
}

#[test]
fn finite_differences_of_the_env_step_match_the_hand_derived_jacobians() {
    let mut g = BTreeMap::new();
    g.insert("g".to_string(), serde_json::json!(9.81));
    for (mut env, plant) in [
        (make("ContinuousCartPole-v0").unwrap(), Plant::CartPole),
        (
            make("Pendulum-v1").unwrap(),
            Plant::Pendulum { gravity: 10.0 },
        ),
        (
            make_with("Pendulum-v1", &g).unwrap(),
            Plant::Pendulum { gravity: 9.81 },
        ),
    ] {
        assert_eq!(Plant::of(&env.spec()).unwrap(), plant);
        let numeric = plant
            .finite_difference_model(env.as_mut(), 1e-4, 0)
            .unwrap();
        let analytic = plant.analytic_model();
        let gap = numeric.max_difference(&analytic);
        assert!(gap < 1e-6, "{plant:?}: {gap:e}");
        // Not trivially equal: the unstable entry is there in both.
        let unstable = match plant {
            Plant::CartPole => analytic.a[(3, 2)],
            Plant::Pendulum { gravity } => {
                assert!((analytic.a[(1, 0)] - 1.5 * gravity * 0.05).abs() < 1e-15);
                analytic.a[(1, 0)]
            }
        };
        assert!(unstable > 0.3, "{plant:?}: {unstable}");
    }
}

#[test]
fn lqr_balances_continuous_cartpole_for_500_steps_from_20_seeds() {
    let (mut agent, mut env) = fitted("ContinuousCartPole-v0");
    let report = agent.report().unwrap();
    assert!(report.dare_residual < 1e-8, "{report:?}");
    assert!(report.closed_loop_spectral_radius < 1.0);
    for seed in 0..20 {
        let mut obs = env.reset(Some(seed));
        for t in 0..500 {
            let step = env.step(&agent.act(&obs, true).unwrap()).unwrap();
            assert!(!step.terminated, "seed {seed} fell at step {t}");
            obs = step.observation;
            if t == 499 {
                assert!(step.truncated, "the time limit is 500 steps");
            }
        }
        // And it has come to rest at the upright equilibrium.
        assert!(obs.iter().all(|v| v.abs() < 1e-3), "seed {seed}: {obs:?}");
    }
}

#[test]
fn lqr_stabilises_the_pendulum_from_rest_within_0_3_rad() {
    let (mut agent, mut env) = fitted("Pendulum-v1");
    for i in 0..=12 {
        let theta0 = -0.3 + 0.05 * f64::from(i);
        env.reset(Some(0));
        let mut obs = env.set_state(&[theta0, 0.0]).unwrap();
        for _ in 0..200 {
            let action = agent.act(&obs, true).unwrap();
            // The torque is clipped to ±2 (it saturates at the start beyond |θ₀| ≈ 0.1).
            assert!(action.to_vec()[0].abs() <= 2.0);
            obs = env.step(&action).unwrap().observation;
        }
        let state = agent.plant().state_of(&obs).unwrap();
        assert!(
            state[0].abs() < 1e-6 && state[1].abs() < 1e-6,
            "θ₀ = {theta0}: {state:?}"
        );
    }
    // The linear controller cannot swing up from hanging down.
    env.reset(Some(0));
    let mut obs = env.set_state(&[std::f64::consts::PI - 0.01, 0.0]).unwrap();
    for _ in 0..200 {
        obs = env
            .step(&agent.act(&obs, true).unwrap())
            .unwrap()
            .observation;
    }
    assert!(agent.plant().state_of(&obs).unwrap()[0].abs() > 1.0);
}

#[test]
fn training_takes_no_env_steps_and_writes_a_checkpoint_eval_runs() {
    let dir = std::env::temp_dir().join(format!("cinder-lqr-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let device = Backend::Flex.device();
    let mut env = make("ContinuousCartPole-v0").unwrap();
    let config = LqrConfig::from_preset("ContinuousCartPole-v0").unwrap();
    let mut agent = Lqr::new(config, env.as_ref(), &device).unwrap();
    assert!(agent.learns_offline());
    let train = TrainConfig {
        eval_episodes: 5,
        ..TrainConfig::default()
    };
    let report = Trainer::new(train)
        .run_dir(&dir)
        .run(&mut agent, env.as_mut())
        .unwrap();
    assert_eq!(report.steps, 0);
    assert_eq!(report.final_eval.as_ref().unwrap().mean, 500.0);
    let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    assert!(
        metrics.lines().any(|l| l.starts_with("fit,1,")),
        "{metrics}"
    );

    let path = dir.join("model.safetensors");
    let mut loaded = agent::load(&path, &device).unwrap();
    assert_eq!(loaded.algorithm(), "lqr");
    for obs in [[0.01f32, -0.2, 0.03, 0.1], [1.0, 0.5, -0.1, -1.0]] {
        assert_eq!(
            loaded.act(&obs, true).unwrap(),
            agent.act(&obs, true).unwrap()
        );
    }
    let eval = evaluate(loaded.as_mut(), env.as_mut(), 3, 0, true).unwrap();
    assert_eq!(eval.mean, 500.0);

    // The gain opens as a plain tensor: K is [1, 4], u = −K x.
    let bytes = std::fs::read(&path).unwrap();
    let tensors = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let gain = tensors.tensor("gain").unwrap();
    assert_eq!(gain.shape(), &[1, 4]);
    let k: Vec<f32> = gain
        .data()
        .chunks(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let controller = agent.controller().unwrap();
    for (j, &kj) in k.iter().enumerate() {
        assert_eq!(f64::from(kj), controller.gain[(0, j)]);
    }
    for (name, shape) in [
        ("cost_to_go", [4usize, 4]),
        ("state_jacobian", [4, 4]),
        ("action_jacobian", [4, 1]),
    ] {
        assert_eq!(tensors.tensor(name).unwrap().shape(), &shape, "{name}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn analytic_and_finite_difference_controllers_agree() {
    let device = Backend::Flex.device();
    let mut env = make("ContinuousCartPole-v0").unwrap();
    let gains: Vec<Mat<f64>> = [Linearisation::FiniteDifference, Linearisation::Analytic]
        .into_iter()
        .map(|linearisation| {
            let config = LqrConfig {
                linearisation,
                ..LqrConfig::from_preset("ContinuousCartPole-v0").unwrap()
            };
            let mut agent = Lqr::new(config, env.as_ref(), &device).unwrap();
            agent.fit(env.as_mut()).unwrap();
            agent.controller().unwrap().gain.clone()
        })
        .collect();
    for j in 0..4 {
        let (a, b) = (gains[0][(0, j)], gains[1][(0, j)]);
        assert!((a - b).abs() < 1e-5 * b.abs().max(1.0), "{a} vs {b}");
    }
}

#[test]
fn envs_lqr_cannot_linearise_are_typed_errors() {
    let device = Backend::Flex.device();
    for id in [
        "CartPole-v1",
        "PendulumNoVel-v1",
        "MountainCarContinuous-v0",
        "LectureGrid-v0",
    ] {
        let env = make(id).unwrap();
        let err = match Lqr::new(LqrConfig::default(), env.as_ref(), &device) {
            Err(e) => e,
            Ok(_) => panic!("{id}: built an LQR agent"),
        };
        match err.algorithm_error::<LqrError>() {
            Some(LqrError::CannotLinearise { env, .. }) => assert_eq!(env, id),
            _ => panic!("{id}: {err}"),
        }
        assert!(err.to_string().contains(id), "{err}");
    }
    // Through the registry too (what `cinder train --algo lqr` calls).
    let env = make("CartPole-v1").unwrap();
    let err = agent::build("lqr", &toml::Table::new(), None, env.as_ref(), &device)
        .err()
        .unwrap();
    assert!(err.to_string().contains("discrete"), "{err}");
}

#[test]
fn bad_costs_and_an_unfitted_agent_are_errors() {
    let device = Backend::Flex.device();
    let env = make("ContinuousCartPole-v0").unwrap();
    for (config, field) in [
        (
            LqrConfig {
                action_cost: vec![0.0],
                ..LqrConfig::default()
            },
            "action_cost",
        ),
        (
            LqrConfig {
                state_cost: vec![1.0, 1.0],
                ..LqrConfig::default()
            },
            "state_cost",
        ),
        (
            LqrConfig {
                state_cost: vec![1.0, -1.0, 1.0, 1.0],
                ..LqrConfig::default()
            },
            "state_cost",
        ),
        (
            LqrConfig {
                tolerance: 0.0,
                ..LqrConfig::default()
            },
            "tolerance",
        ),
    ] {
        match Lqr::new(config, env.as_ref(), &device) {
            Err(Error::Config(ConfigError::Invalid { field: f, .. })) => assert_eq!(f, field),
            Err(other) => panic!("{field}: {other}"),
            Ok(_) => panic!("{field}: accepted"),
        }
    }
    let mut agent = Lqr::new(LqrConfig::default(), env.as_ref(), &device).unwrap();
    assert!(matches!(
        agent.act(&[0.0; 4], true),
        Err(Error::NotSupported { .. })
    ));
    let path = std::env::temp_dir().join(format!("cinder-lqr-unfitted-{}", std::process::id()));
    assert!(agent.save(&path).is_err());
    assert!(!path.exists());
    // A fitted agent checks its observations.
    let (mut agent, _) = fitted("ContinuousCartPole-v0");
    assert!(matches!(
        agent.act(&[0.0; 3], true),
        Err(Error::ObservationShape {
            expected: 4,
            got: 3
        })
    ));
    assert!(matches!(
        agent.act(&[0.0, f32::NAN, 0.0, 0.0], true),
        Err(Error::NonFiniteObservation { index: 1, .. })
    ));
}

#[test]
fn unstabilisable_and_malformed_problems_are_errors() {
    // x' = 2x with no control: P grows by 4× per step and never settles.
    let (model, cost) = scalar_problem(2.0, 0.0, 1.0, 1.0);
    assert!(matches!(
        solve_dare(&model, &cost, 1e-12, 100),
        Err(LqrError::NotConverged {
            iterations: 100,
            ..
        })
    ));
    // R = 0 with B = 0: R + BᵀPB is singular.
    let (model, cost) = scalar_problem(0.5, 0.0, 1.0, 0.0);
    assert_eq!(
        solve_dare(&model, &cost, 1e-12, 100).unwrap_err(),
        LqrError::NotPositiveDefinite
    );
    // Shapes that do not fit.
    let (model, _) = scalar_problem(1.0, 1.0, 1.0, 1.0);
    let wrong = QuadraticCost::diagonal(&[1.0, 1.0], &[1.0]);
    assert!(matches!(
        solve_dare(&model, &wrong, 1e-12, 100),
        Err(LqrError::Shape { what: "Q", .. })
    ));
    assert!(matches!(
        LinearModel::new(Mat::zeros(2, 2), Mat::zeros(3, 1)),
        Err(LqrError::Shape { what: "B", .. })
    ));
    assert!(matches!(
        LinearModel::new(scalar(f64::NAN), scalar(1.0)),
        Err(LqrError::NonFinite { what: "A" })
    ));
}

#[test]
fn the_shipped_models_score_as_their_cards_say_and_match_their_presets() {
    // models/README.md: `cinder eval MODEL --episodes 20 --seed 0`.
    let device = Backend::Flex.device();
    for (env_id, expected) in [
        ("ContinuousCartPole-v0", 500.0),
        ("Pendulum-v1", -1047.0954229443173),
    ] {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("models")
            .join(format!("lqr-{env_id}.safetensors"));
        let mut shipped = Lqr::load(&path, &device).unwrap();
        let mut env = make(env_id).unwrap();
        let result = evaluate(&mut shipped, env.as_mut(), 20, 0, true).unwrap();
        assert!(
            (result.mean - expected).abs() < 1e-6,
            "{env_id}: {} (card: {expected})",
            result.mean
        );
        // Solving the preset again gives the shipped gain, bit for bit.
        let (fresh, _) = fitted(env_id);
        assert_eq!(
            fresh.controller().unwrap().gain,
            shipped.controller().unwrap().gain,
            "{env_id}"
        );
    }
}
