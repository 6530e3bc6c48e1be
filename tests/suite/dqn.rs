//! DQN: the TD target and loss against hand computation, update isolation, learning,
//! determinism, both backends, and the shipped model.

use crate::common::t2;
use burn::tensor::Device;
use cinder::Error;
use cinder::agent::dqn::{TdLoss, next_state_value, td_loss, td_target};
use cinder::agent::{Agent, Dqn, DqnConfig};
use cinder::config::Backend;
use cinder::env::make;
use cinder::nn::to_vec;
use cinder::train::{Learn, TrainConfig, Trainer, evaluate};

#[test]
fn td_target_bootstraps_through_truncation_not_termination() {
    let d = Backend::Flex.device();
    let rewards = t2(&[1.0, 2.0, 3.0], 1, &d);
    // Row 2 terminated; row 3 was truncated (stored as not terminated) and bootstraps.
    let terminated = t2(&[0.0, 1.0, 0.0], 1, &d);
    let next_q_target = t2(&[1.0, 5.0, 2.0, 3.0, 4.0, 0.0], 2, &d);
    let next_q_online = t2(&[0.0, 1.0, 1.0, 0.0, 0.0, 1.0], 2, &d);

    let dqn = next_state_value(next_q_target.clone(), None);
    assert_eq!(to_vec(dqn.clone()), vec![5.0, 3.0, 4.0]);
    let y = td_target(rewards.clone(), terminated.clone(), dqn, 0.9);
    let expected = [1.0 + 0.9 * 5.0, 2.0, 3.0 + 0.9 * 4.0];
    for (a, b) in to_vec(y).iter().zip(expected) {
        assert!((a - b).abs() < 1e-6);
    }
    // Double DQN: the online net picks u' = (1, 0, 1), the target net evaluates it.
    let double = next_state_value(next_q_target, Some(next_q_online));
    assert_eq!(to_vec(double.clone()), vec![5.0, 2.0, 0.0]);
    let y = td_target(rewards, terminated, double, 0.9);
    for (a, b) in to_vec(y).iter().zip([5.5, 2.0, 3.0]) {
        assert!((a - b).abs() < 1e-6);
    }
}

#[test]
fn td_losses_equal_their_closed_forms() {
    let d = Backend::Flex.device();
    let e = t2(&[0.5, -2.0, 3.0], 1, &d);
    let huber: f32 = td_loss(e.clone(), TdLoss::Huber).into_scalar();
    assert!((huber - (0.125 + 1.5 + 2.5) / 3.0).abs() < 1e-6);
    let mse: f32 = td_loss(e, TdLoss::Mse).into_scalar();
    assert!((mse - (0.25 + 4.0 + 9.0) / 3.0).abs() < 1e-6);
    // The Huber gradient is the error clipped to [-1, 1].
    let ad = d.autodiff();
    let e = t2(&[0.5, -2.0, 3.0], 1, &ad).require_grad();
    let grads = td_loss(e.clone(), TdLoss::Huber).backward();
    let g = to_vec(e.grad(&grads).unwrap());
    for (a, b) in g.iter().zip([0.5 / 3.0, -1.0 / 3.0, 1.0 / 3.0]) {
        assert!((a - b).abs() < 1e-6, "{g:?}");
    }
}

/// A small, quick config that learns CartPole within a few thousand steps.
fn quick(seed: u64) -> DqnConfig {
    DqnConfig {
        seed,
        learning_rate: 2.3e-3,
        batch_size: 64,
        buffer_size: 20_000,
        learning_starts: 500,
        target_update_interval: 10,
        train_freq: 64,
        gradient_steps: 32,
        exploration_fraction: 0.2,
        exploration_final_eps: 0.04,
        net_arch: vec![64, 64],
        ..DqnConfig::default()
    }
}

fn train(config: DqnConfig, steps: u64, device: &Device) -> Dqn {
    let mut env = make("CartPole-v1").unwrap();
    let mut agent = Dqn::new(config, env.as_ref(), device).unwrap();
    agent.learn(env.as_mut(), steps).unwrap();
    agent
}

#[test]
fn a_short_run_clearly_beats_random() {
    let device = Backend::Flex.device();
    let mut agent = train(quick(0), 12_000, &device);
    let mut env = make("CartPole-v1").unwrap();
    let trained = evaluate(&mut agent, env.as_mut(), 10, 100, true).unwrap();
    let mut random = cinder::agent::RandomAgent::new(Default::default(), env.as_ref()).unwrap();
    let baseline = evaluate(&mut random, env.as_mut(), 10, 100, true).unwrap();
    assert!(baseline.mean < 40.0, "random policy: {}", baseline.mean);
    // Seeds 0-4 reach 110-500 here; 80 is five times the random policy.
    assert!(
        trained.mean > 80.0,
        "trained: {} vs random {}",
        trained.mean,
        baseline.mean
    );
}

#[test]
fn the_same_seed_gives_the_same_agent() {
    let device = Backend::Flex.device();
    let obs = [0.01, -0.2, 0.03, 0.1];
    let run = |seed| {
        let mut env = make("CartPole-v1").unwrap();
        let mut agent = Dqn::new(quick(seed), env.as_ref(), &device).unwrap();
        let report = agent.learn(env.as_mut(), 3_000).unwrap();
        let returns = evaluate(&mut agent, env.as_mut(), 3, 7, true)
            .unwrap()
            .returns;
        (
            report.last_returns_mean,
            returns,
            agent.q_values(&obs).unwrap(),
        )
    };
    let a = run(3);
    assert_eq!(
        a,
        run(3),
        "training returns, evaluation returns and Q-values repeat"
    );
    assert_ne!(a.2, run(4).2);
}

#[test]
fn epsilon_follows_the_linear_schedule() {
    let schedule = cinder::train::LinearSchedule::new(1.0, 0.04, 0.16);
    assert_eq!(schedule.value(0, 50_000), 1.0);
    assert!(
        (schedule.value(4_000, 50_000) - 0.52).abs() < 1e-12,
        "halfway through the decay"
    );
    assert_eq!(schedule.value(8_000, 50_000), 0.04);
    assert_eq!(schedule.value(40_000, 50_000), 0.04);
    let device = Backend::Flex.device();
    let mut env = make("CartPole-v1").unwrap();
    let config = DqnConfig {
        exploration_fraction: 0.5,
        exploration_final_eps: 0.1,
        learning_starts: 10_000,
        ..quick(0)
    };
    let mut agent = Dqn::new(config, env.as_ref(), &device).unwrap();
    assert_eq!(agent.epsilon(), 1.0);
    agent.learn(env.as_mut(), 1_000).unwrap();
    // After 500 of the 1000 steps the decay is over; at the end ε = 0.1.
    assert!((agent.epsilon() - 0.1).abs() < 1e-12, "{}", agent.epsilon());
}

#[test]
fn double_dqn_and_polyak_targets_train_on_both_backends() {
    for backend in [Backend::Flex, Backend::Ndarray] {
        let device = backend.device();
        let config = DqnConfig {
            double_dqn: true,
            tau: 0.1,
            target_update_interval: 4,
            loss: TdLoss::Mse,
            ..quick(1)
        };
        let mut env = make("CartPole-v1").unwrap();
        let mut agent = Dqn::new(config, env.as_ref(), &device).unwrap();
        let before = agent.q_values(&[0.0; 4]).unwrap();
        let report = Trainer::new(TrainConfig::steps(1_500))
            .run(&mut agent, env.as_mut())
            .unwrap();
        assert_eq!(report.steps, 1_500);
        let after = agent.q_values(&[0.0; 4]).unwrap();
        assert_ne!(before, after, "{backend}: training changed the network");
        assert!(after.iter().all(|v| v.is_finite()));
    }
}

#[test]
fn a_gradient_step_leaves_the_target_network_alone() {
    let device = Backend::Flex.device();
    let mut agent = train(
        DqnConfig {
            target_update_interval: 1_000_000,
            ..quick(2)
        },
        600,
        &device,
    );
    let replay_len = agent.replay().len();
    assert_eq!(replay_len, 600);
    let obs = [0.05, 0.1, -0.02, 0.3];
    let target_before = agent.target_q_values(&obs).unwrap();
    let online_before = agent.q_values(&obs).unwrap();
    agent.train_round().unwrap();
    assert_eq!(agent.target_q_values(&obs).unwrap(), target_before);
    assert_ne!(agent.q_values(&obs).unwrap(), online_before);
}

#[test]
fn bad_inputs_are_typed_errors() {
    let device = Backend::Flex.device();
    let env = make("Pendulum-v1").unwrap();
    assert!(matches!(
        Dqn::new(DqnConfig::default(), env.as_ref(), &device),
        Err(Error::UnsupportedSpace { .. })
    ));
    let env = make("CartPole-v1").unwrap();
    let mut agent = Dqn::new(DqnConfig::default(), env.as_ref(), &device).unwrap();
    assert!(matches!(
        agent.act(&[0.0; 3], true),
        Err(Error::ObservationShape {
            expected: 4,
            got: 3
        })
    ));
    assert!(matches!(
        agent.act(&[0.0, f32::NAN, 0.0, 0.0], false),
        Err(Error::NonFiniteObservation { index: 1, .. })
    ));
    let bad = DqnConfig {
        gamma: 1.5,
        ..DqnConfig::default()
    };
    assert!(matches!(
        Dqn::new(bad, env.as_ref(), &device),
        Err(Error::Config(_))
    ));
}

#[test]
fn discrete_observations_are_one_hot() {
    let device = Backend::Flex.device();
    let mut env = make("FrozenLakeDeterministic-v1").unwrap();
    let mut agent = Dqn::new(quick(0), env.as_ref(), &device).unwrap();
    assert_eq!(agent.q_network().input_dim(), 16);
    agent.learn(env.as_mut(), 700).unwrap();
    assert!(agent.act(&[15.0], true).is_ok());
    assert!(agent.act(&[16.0], true).is_err());
}

#[test]
fn the_shipped_model_balances_the_pole() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/dqn-CartPole-v1.safetensors");
    let mut agent = Dqn::load(&path, &Backend::Flex.device()).unwrap();
    let mut env = make("CartPole-v1").unwrap();
    let result = evaluate(&mut agent, env.as_mut(), 10, 0, true).unwrap();
    assert!(result.mean >= 475.0, "shipped model scores {}", result.mean);
}

/// A trained agent's ε schedule ended at its last step: loaded, it explores with the final ε
/// (a fresh agent's initial ε = 1 would make `eval --stochastic` a random policy, ~22 here).
#[test]
fn a_loaded_agent_explores_with_the_final_epsilon() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/dqn-CartPole-v1.safetensors");
    let mut agent = Dqn::load(&path, &Backend::Flex.device()).unwrap();
    assert!(agent.steps_trained() > 0);
    assert_eq!(agent.epsilon(), agent.config().exploration_final_eps);
    let mut env = make("CartPole-v1").unwrap();
    let result = evaluate(&mut agent, env.as_mut(), 5, 0, false).unwrap();
    assert!(result.mean > 200.0, "stochastic return {}", result.mean);
    // A fresh agent starts at the initial ε.
    let fresh = Dqn::new(
        agent.config().clone(),
        env.as_ref(),
        &Backend::Flex.device(),
    )
    .unwrap();
    assert_eq!(fresh.epsilon(), fresh.config().exploration_initial_eps);
}

#[test]
fn a_recurrent_dqn_reads_the_window_through_its_gru_and_round_trips() {
    use cinder::agent::RecurrentConfig;
    use cinder::env::Env;
    use cinder::env::wrappers::HistoryWindow;
    let device = Backend::Flex.device();
    let config = |seed| DqnConfig {
        recurrent: Some(RecurrentConfig {
            window_len: 5,
            hidden: 16,
        }),
        learning_starts: 100,
        train_freq: 4,
        gradient_steps: 2,
        ..quick(seed)
    };
    let windowed = || HistoryWindow::new(make("RepeatPreviousEasy-v0").unwrap(), 5).unwrap();
    let run = |seed| {
        let mut env = windowed();
        let mut agent = Dqn::new(config(seed), &env, &device).unwrap();
        agent.learn(&mut env, 400).unwrap();
        agent
    };
    let agent = run(1);
    let mut env = windowed();
    let mut window = env.reset(Some(2));
    for _ in 0..4 {
        window = env
            .step(&cinder::env::Action::Discrete(1))
            .unwrap()
            .observation;
    }
    let q = agent.q_values(&window).unwrap();
    assert_eq!(q, run(1).q_values(&window).unwrap(), "the seed repeats");
    assert_ne!(q, run(2).q_values(&window).unwrap());
    // The oldest token's observation (a one-hot suit) reaches Q through the GRU.
    let mut older = window.clone();
    older[..4].rotate_left(1);
    assert_ne!(
        agent.q_values(&older).unwrap(),
        q,
        "the GRU reads the oldest step"
    );

    let path =
        std::env::temp_dir().join(format!("cinder-dqn-gru-{}.safetensors", std::process::id()));
    agent.save(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let names: Vec<String> = safetensors::SafeTensors::deserialize(&bytes)
        .unwrap()
        .names()
        .into_iter()
        .map(String::from)
        .collect();
    assert!(
        names.iter().any(|n| n.starts_with("recurrent.gru.")),
        "{names:?}"
    );
    let loaded = Dqn::load(&path, &device).unwrap();
    assert_eq!(loaded.q_values(&window).unwrap(), q);
    std::fs::remove_file(&path).ok();

    // A window of 3 tokens (27 values) cannot be 5 whole tokens: refused.
    let wrong = HistoryWindow::new(make("RepeatPreviousEasy-v0").unwrap(), 3).unwrap();
    assert!(Dqn::new(config(1), &wrong, &device).is_err());
}
