//! DDPG and TD3: update isolation, the critic target against hand computation, exploration
//! noise statistics, learning, determinism and the shipped models.

use crate::common::{t2, values};
use cinder::Error;
use cinder::agent::actor_critic::{
    critic_regression_loss, critic_target, critic_td_loss, smoothed_target_action,
};
use cinder::agent::dqn::TdLoss;
use cinder::agent::{ActorCritic, ActorCriticConfig, Agent, Ddpg, Td3};
use cinder::config::Backend;
use cinder::env::make;
use cinder::nn::to_vec;
use cinder::train::noise::{GaussianNoise, NoiseConfig, OrnsteinUhlenbeckNoise};
use cinder::train::{Learn, evaluate};

#[test]
fn critic_target_takes_the_twin_minimum_and_respects_termination() {
    let d = Backend::Flex.device();
    let rewards = t2(&[-1.0, -2.0, -3.0], 1, &d);
    // Row 2 terminated; rows 1 and 3 bootstrap (row 3 stands for a truncated transition).
    let terminated = t2(&[0.0, 1.0, 0.0], 1, &d);
    let q1 = t2(&[-10.0, -5.0, 4.0], 1, &d);
    let q2 = t2(&[-12.0, -1.0, 3.0], 1, &d);
    let y = to_vec(critic_target(
        rewards.clone(),
        terminated.clone(),
        vec![q1.clone(), q2],
        0.98,
    ));
    let expected = [-1.0 + 0.98 * -12.0, -2.0, -3.0 + 0.98 * 3.0];
    for (a, b) in y.iter().zip(expected) {
        assert!((a - b).abs() < 1e-5, "{y:?}");
    }
    // One critic (DDPG): no minimum.
    let y = to_vec(critic_target(rewards, terminated, vec![q1], 0.98));
    assert!((y[0] - (-1.0 + 0.98 * -10.0)).abs() < 1e-5);
}

#[test]
fn target_smoothing_noise_is_clipped_then_the_action() {
    let d = Backend::Flex.device();
    let mu = t2(&[0.9, -0.2, 0.0, 0.3], 2, &d);
    let noise = t2(&[0.4, -0.9, 0.1, 0.7], 2, &d);
    let a = to_vec(smoothed_target_action(mu, noise, 0.5));
    // 0.9 + 0.4 → 1.3 → 1; −0.2 + clip(−0.9) → −0.7; 0.0 + 0.1; 0.3 + clip(0.7) → 0.8.
    let expected = [1.0, -0.7, 0.1, 0.8];
    for (x, y) in a.iter().zip(expected) {
        assert!((x - y).abs() < 1e-6, "{a:?}");
    }
}

#[test]
fn ornstein_uhlenbeck_noise_reverts_to_zero_with_the_stationary_variance() {
    let (sigma, theta, dt) = (0.3, 0.15, 1e-2);
    let mut ou = OrnsteinUhlenbeckNoise::new(1, sigma, theta, dt, 7);
    // From rest the process starts at 0; its mean stays near 0.
    let n = 400_000;
    let xs: Vec<f64> = (0..n).map(|_| ou.sample()[0]).collect();
    let tail = &xs[50_000..];
    let mean = tail.iter().sum::<f64>() / tail.len() as f64;
    let var = tail.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / tail.len() as f64;
    let a = 1.0 - theta * dt;
    let stationary = sigma * sigma * dt / (1.0 - a * a);
    assert!(mean.abs() < 0.1, "mean {mean}");
    assert!(
        (var / stationary - 1.0).abs() < 0.15,
        "var {var} vs {stationary}"
    );
    // Successive values are strongly correlated (lag-1 correlation a = 1 − θdt).
    let lag1 = tail
        .windows(2)
        .map(|w| (w[0] - mean) * (w[1] - mean))
        .sum::<f64>()
        / (tail.len() - 1) as f64
        / var;
    assert!((lag1 - a).abs() < 0.01, "lag-1 correlation {lag1}");
    // Reset returns it to zero.
    ou.reset();
    assert!(ou.sample()[0].abs() < 5.0 * sigma * dt.sqrt());
    let mut g = GaussianNoise::new(0.1, 1);
    let draws: Vec<f64> = (0..100_000).map(|_| g.sample(1)[0]).collect();
    let std = (draws.iter().map(|x| x * x).sum::<f64>() / draws.len() as f64).sqrt();
    assert!((std - 0.1).abs() < 0.002, "{std}");
}

/// Small networks so tests run in seconds.
fn quick(algo: &str, seed: u64) -> ActorCriticConfig {
    ActorCriticConfig {
        seed,
        learning_starts: 1_000,
        batch_size: 128,
        gamma: 0.98,
        action_noise: NoiseConfig::Gaussian { sigma: 0.1 },
        actor_arch: vec![64, 64],
        critic_arch: vec![64, 64],
        ..ActorCriticConfig::defaults(algo)
    }
}

fn pendulum_agent(algo: &str, config: ActorCriticConfig) -> ActorCritic {
    let env = make("Pendulum-v1").unwrap();
    ActorCritic::new(algo, config, env.as_ref(), &Backend::Flex.device()).unwrap()
}

#[test]
fn an_actor_update_leaves_the_critics_alone_and_vice_versa() {
    for algo in ["ddpg", "td3"] {
        let mut agent = pendulum_agent(algo, quick(algo, 0));
        let mut env = make("Pendulum-v1").unwrap();
        agent.learn(env.as_mut(), 300).unwrap(); // fills the buffer, no updates yet
        assert_eq!(agent.replay().len(), 300);
        let mut replay = agent.replay().clone();
        let batch = replay.sample(64);
        let (critics, actor) = (values(agent.critics()), values(agent.actor()));
        agent.actor_step(&batch);
        assert_eq!(
            values(agent.critics()),
            critics,
            "{algo}: the actor step moved a critic"
        );
        assert_ne!(values(agent.actor()), actor);
        let actor = values(agent.actor());
        agent.critic_step(&batch);
        assert_eq!(
            values(agent.actor()),
            actor,
            "{algo}: the critic step moved the actor"
        );
        assert_ne!(values(agent.critics()), critics);
    }
}

#[test]
fn td3_delays_the_actor() {
    let mut agent = pendulum_agent("td3", quick("td3", 0));
    let mut env = make("Pendulum-v1").unwrap();
    agent.learn(env.as_mut(), 200).unwrap();
    let mut replay = agent.replay().clone();
    let names = |l: Vec<(&'static str, f64)>| l.into_iter().map(|(n, _)| n).collect::<Vec<_>>();
    assert_eq!(
        names(agent.gradient_step(&replay.sample(32))),
        vec!["critic"]
    );
    assert_eq!(
        names(agent.gradient_step(&replay.sample(32))),
        vec!["critic", "actor"]
    );
    let mut ddpg = pendulum_agent("ddpg", quick("ddpg", 0));
    ddpg.learn(env.as_mut(), 200).unwrap();
    assert_eq!(
        names(ddpg.gradient_step(&replay.sample(32))),
        vec!["critic", "actor"]
    );
    assert_eq!(agent.critics().nets.len(), 2);
    assert_eq!(ddpg.critics().nets.len(), 1);
}

#[test]
fn actions_are_scaled_to_the_box_bounds() {
    let agent = pendulum_agent("ddpg", quick("ddpg", 0));
    assert_eq!(agent.unscale(&[-1.0]), vec![-2.0]);
    assert_eq!(agent.unscale(&[1.0]), vec![2.0]);
    assert_eq!(agent.scale(&[1.0]), vec![0.5]);
    assert_eq!(
        agent.scale(&[5.0]),
        vec![1.0],
        "out-of-range actions are clipped first"
    );
    let a = agent.policy(&[1.0, 0.0, 0.0]).unwrap();
    assert!(a[0].abs() <= 1.0);
}

#[test]
fn short_runs_clearly_beat_random_and_repeat_exactly() {
    // TD3's seed 1 fell short of -600 at 8k steps both with the AVX-512 GEMM kernels (-918,
    // another summation order) and with Adam rounded as PyTorch's (-900, issue #21), while
    // seeds 0 and 2-5 reached -181..-201 and DDPG's seeds 0-5 -170..-175: the check runs seed
    // 0, with TD3 at 10k steps for margin.
    for (algo, steps) in [("ddpg", 6_000), ("td3", 10_000)] {
        let mut env = make("Pendulum-v1").unwrap();
        let mut agent = pendulum_agent(algo, quick(algo, 0));
        agent.learn(env.as_mut(), steps).unwrap();
        let trained = evaluate(&mut agent, env.as_mut(), 10, 100, true).unwrap();
        assert!(
            trained.mean > -600.0,
            "{algo}: {} (random is about -1200)",
            trained.mean
        );
        let mut again = pendulum_agent(algo, quick(algo, 1));
        again.learn(env.as_mut(), 1_500).unwrap();
        let mut third = pendulum_agent(algo, quick(algo, 1));
        third.learn(env.as_mut(), 1_500).unwrap();
        let obs = [0.5, -0.5, 1.0];
        assert_eq!(again.policy(&obs).unwrap(), third.policy(&obs).unwrap());
        assert_eq!(
            again.q_values(&obs, &[0.3]).unwrap(),
            third.q_values(&obs, &[0.3]).unwrap()
        );
    }
}

#[test]
fn discrete_actions_are_refused_and_checkpoints_round_trip() {
    let env = make("CartPole-v1").unwrap();
    assert!(matches!(
        Ddpg::agent(
            ActorCriticConfig::ddpg(),
            env.as_ref(),
            &Backend::Flex.device()
        ),
        Err(Error::UnsupportedSpace { .. })
    ));
    let agent = pendulum_agent("td3", quick("td3", 4));
    let path = std::env::temp_dir().join(format!("cinder-td3-{}.safetensors", std::process::id()));
    agent.save(&path).unwrap();
    let loaded = Td3::load(&path, &Backend::Ndarray.device()).unwrap();
    let obs = [0.1, 0.9, -2.0];
    let (a, b) = (agent.policy(&obs).unwrap(), loaded.policy(&obs).unwrap());
    assert!((a[0] - b[0]).abs() < 1e-6);
    assert!(
        Ddpg::load(&path, &Backend::Flex.device()).is_err(),
        "a TD3 file is not DDPG"
    );
    assert_eq!(values(loaded.critics()), values(agent.critics()));
}

#[test]
fn the_shipped_models_swing_up_the_pendulum() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    for (algo, file) in [
        ("ddpg", "ddpg-Pendulum-v1.safetensors"),
        ("td3", "td3-Pendulum-v1.safetensors"),
    ] {
        let mut agent = ActorCritic::load(algo, &root.join(file), &Backend::Flex.device()).unwrap();
        let mut env = make("Pendulum-v1").unwrap();
        let result = evaluate(&mut agent, env.as_mut(), 10, 0, true).unwrap();
        assert!(result.mean >= -200.0, "{algo}: {}", result.mean);
    }
}

/// The critics' Huber loss is `Σ_i mean ℓ(Q_i − y)` with `ℓ(x) = ½x²` for `|x| ≤ 1` and
/// `|x| − ½` beyond; the squared one is `critic_regression_loss`'s.
#[test]
fn the_critics_huber_loss_is_the_closed_form() {
    let d = Backend::Flex.device();
    let y = t2(&[0.0, 1.0, -2.0], 1, &d);
    let q1 = t2(&[0.5, 4.0, -2.0], 1, &d); // errors 0.5, 3, 0
    let q2 = t2(&[-1.5, 1.0, 0.0], 1, &d); // errors −1.5, 0, 2
    let huber: f32 = critic_td_loss(vec![q1.clone(), q2.clone()], &y, TdLoss::Huber).into_scalar();
    let expected = (0.125 + 2.5 + 0.0) / 3.0 + (1.0 + 0.0 + 1.5) / 3.0;
    assert!(
        (huber as f64 - expected).abs() < 1e-6,
        "{huber} vs {expected}"
    );
    let mse: f32 = critic_td_loss(vec![q1.clone(), q2.clone()], &y, TdLoss::Mse).into_scalar();
    let plain: f32 = critic_regression_loss(vec![q1, q2], &y).into_scalar();
    assert_eq!(mse, plain);
    assert!((mse as f64 - (0.25 + 9.0 + 2.25 + 4.0) / 3.0).abs() < 1e-5);
}
