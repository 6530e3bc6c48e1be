//! SAC: the squashed-Gaussian density, the temperature's direction, update isolation, learning,
//! determinism, checkpoints and bad input.

use crate::common::{t2, values};
use cinder::Error;
use cinder::agent::sac::squashed_log_prob;
use cinder::agent::{Agent, Sac, SacConfig, Td3};
use cinder::config::Backend;
use cinder::env::make;
use cinder::nn::to_vec;
use cinder::train::{Learn, evaluate};

/// Small networks so tests run in seconds.
fn quick(seed: u64) -> SacConfig {
    SacConfig {
        seed,
        learning_rate: 1e-3,
        learning_starts: 1_000,
        batch_size: 128,
        actor_arch: vec![64, 64],
        critic_arch: vec![64, 64],
        ..SacConfig::default()
    }
}

fn pendulum_agent(config: SacConfig) -> Sac {
    let env = make("Pendulum-v1").unwrap();
    Sac::new(config, env.as_ref(), &Backend::Flex.device()).unwrap()
}

#[test]
fn the_squashed_density_integrates_to_one() {
    // p(a) = N(atanh a; μ, σ²) / (1 − a²) on (−1, 1); the 1e-6 in the Jacobian shifts it
    // by far less than the tolerance.
    let device = Backend::Flex.device();
    for (mu, log_std) in [(0.3f64, -0.5f64), (-1.2, 0.2), (0.0, -2.0)] {
        let n = 20_000;
        let grid: Vec<f64> = (1..n).map(|i| -1.0 + 2.0 * i as f64 / n as f64).collect();
        let actions: Vec<f32> = grid.iter().map(|&a| a as f32).collect();
        let noise: Vec<f32> = grid
            .iter()
            .map(|&a| ((a.atanh() - mu) / log_std.exp()) as f32)
            .collect();
        let log_p = to_vec(squashed_log_prob(
            t2(&actions, 1, &device),
            t2(&noise, 1, &device),
            t2(&vec![log_std as f32; n - 1], 1, &device),
        ));
        let mass: f64 = log_p
            .iter()
            .map(|&l| (l as f64).exp() * 2.0 / n as f64)
            .sum();
        assert!((mass - 1.0).abs() < 2e-3, "μ {mu}, log σ {log_std}: {mass}");
    }
}

#[test]
fn the_temperature_moves_towards_the_target_entropy() {
    // Loss −log α · (log π + H̄): α rises while the policy's entropy is below H̄, falls above.
    for (target_entropy, rises) in [(10.0, true), (-10.0, false)] {
        let mut agent = pendulum_agent(SacConfig {
            target_entropy: Some(target_entropy),
            ..quick(0)
        });
        let mut env = make("Pendulum-v1").unwrap();
        agent.learn(env.as_mut(), 300).unwrap(); // fills the buffer, no updates yet
        let mut replay = agent.replay().clone();
        let before = agent.alpha();
        assert_eq!(before, 1.0);
        for _ in 0..3 {
            agent.gradient_step(&replay.sample(64));
        }
        assert_eq!(agent.alpha() > before, rises, "H̄ {target_entropy}");
    }
    let mut fixed = pendulum_agent(SacConfig {
        learn_ent_coef: false,
        ent_coef_init: 0.2,
        ..quick(0)
    });
    let mut env = make("Pendulum-v1").unwrap();
    fixed.learn(env.as_mut(), 200).unwrap();
    let mut replay = fixed.replay().clone();
    let names: Vec<_> = fixed
        .gradient_step(&replay.sample(64))
        .into_iter()
        .map(|(n, _)| n)
        .collect();
    assert_eq!(names, vec!["critic", "actor", "ent_coef"]);
    assert!((fixed.alpha() - 0.2).abs() < 1e-7);
}

#[test]
fn each_step_moves_only_its_own_parameters() {
    let mut agent = pendulum_agent(quick(0));
    let mut env = make("Pendulum-v1").unwrap();
    agent.learn(env.as_mut(), 300).unwrap(); // fills the buffer, no updates yet
    let mut replay = agent.replay().clone();
    let batch = replay.sample(64);
    let (critics, actor, alpha) = (
        values(agent.critics()),
        values(agent.actor()),
        agent.alpha(),
    );

    let sample = agent.sample_policy(&batch);
    agent.temperature_step(&sample);
    assert_ne!(agent.alpha(), alpha);
    assert_eq!(
        values(agent.critics()),
        critics,
        "the α step moved a critic"
    );
    assert_eq!(values(agent.actor()), actor, "the α step moved the actor");

    agent.actor_step(sample, 0.5);
    assert_eq!(
        values(agent.critics()),
        critics,
        "the actor step moved a critic"
    );
    assert_ne!(values(agent.actor()), actor);

    let actor = values(agent.actor());
    let alpha = agent.alpha();
    let loss = agent.critic_step(&batch, 0.5);
    assert!(loss.is_finite() && loss > 0.0);
    assert_eq!(
        values(agent.actor()),
        actor,
        "the critic step moved the actor"
    );
    assert_eq!(agent.alpha(), alpha, "the critic step moved α");
    assert_ne!(values(agent.critics()), critics);
}

#[test]
fn short_runs_clearly_beat_random_and_repeat_exactly() {
    // With the AVX-512 kernels and Adam rounded as PyTorch's, seeds 0, 2 and 3 reach -173..-237
    // at 5k steps, but this seed (1) is at -747 there and -168 at 6k: the run is 6k steps.
    let mut env = make("Pendulum-v1").unwrap();
    let mut agent = pendulum_agent(quick(1));
    agent.learn(env.as_mut(), 6_000).unwrap();
    let trained = evaluate(&mut agent, env.as_mut(), 10, 100, true).unwrap();
    assert!(
        trained.mean > -600.0,
        "{} (random is about -1200)",
        trained.mean
    );
    let mut again = pendulum_agent(quick(1));
    again.learn(env.as_mut(), 1_500).unwrap();
    let mut third = pendulum_agent(quick(1));
    third.learn(env.as_mut(), 1_500).unwrap();
    let obs = [0.5, -0.5, 1.0];
    assert_eq!(
        again.distribution(&obs).unwrap(),
        third.distribution(&obs).unwrap()
    );
    assert_eq!(
        again.q_values(&obs, &[0.3]).unwrap(),
        third.q_values(&obs, &[0.3]).unwrap()
    );
    assert_eq!(again.alpha(), third.alpha());
    assert_ne!(again.alpha(), 1.0, "the temperature was never tuned");
}

#[test]
fn bad_input_is_an_error_and_checkpoints_round_trip() {
    let device = Backend::Flex.device();
    let cartpole = make("CartPole-v1").unwrap();
    assert!(matches!(
        Sac::new(SacConfig::default(), cartpole.as_ref(), &device),
        Err(Error::UnsupportedSpace { .. })
    ));
    assert!(
        Sac::new(
            SacConfig {
                ent_coef_init: 0.0,
                ..SacConfig::default()
            },
            make("Pendulum-v1").unwrap().as_ref(),
            &device
        )
        .is_err(),
        "α must be positive"
    );
    let mut agent = pendulum_agent(quick(4));
    assert!(agent.act(&[0.0, 1.0], true).is_err(), "wrong length");
    assert!(agent.act(&[0.0, f32::NAN, 1.0], true).is_err(), "NaN");

    let mut env = make("Pendulum-v1").unwrap();
    agent.learn(env.as_mut(), 1_200).unwrap(); // 200 updates: α and the networks have moved
    let path = std::env::temp_dir().join(format!("cinder-sac-{}.safetensors", std::process::id()));
    agent.save(&path).unwrap();
    let mut loaded = Sac::load(&path, &device).unwrap();
    let obs = [0.1, 0.9, -2.0];
    assert_eq!(
        agent.distribution(&obs).unwrap(),
        loaded.distribution(&obs).unwrap()
    );
    assert_eq!(
        agent.act(&obs, true).unwrap(),
        loaded.act(&obs, true).unwrap()
    );
    assert_eq!(values(loaded.critics()), values(agent.critics()));
    assert_eq!(loaded.alpha(), agent.alpha());
    assert_eq!(loaded.steps_trained(), 1_200);
    assert!(Td3::load(&path, &device).is_err(), "a SAC file is not TD3");
    let td3_path =
        std::env::temp_dir().join(format!("cinder-sac-td3-{}.safetensors", std::process::id()));
    Td3::agent(
        cinder::agent::td3::defaults(),
        make("Pendulum-v1").unwrap().as_ref(),
        &device,
    )
    .unwrap()
    .save(&td3_path)
    .unwrap();
    assert!(
        Sac::load(&td3_path, &device).is_err(),
        "a TD3 file is not SAC"
    );
    std::fs::remove_file(&path).ok();
    std::fs::remove_file(&td3_path).ok();
}

#[test]
fn the_shipped_model_swings_up_the_pendulum() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/sac-Pendulum-v1.safetensors");
    let mut agent = Sac::load(&path, &Backend::Flex.device()).unwrap();
    let mut env = make("Pendulum-v1").unwrap();
    let result = evaluate(&mut agent, env.as_mut(), 10, 0, true).unwrap();
    assert!(result.mean >= -200.0, "{}", result.mean);
    assert!(
        agent.alpha() < 0.1,
        "the temperature was tuned: α = {}",
        agent.alpha()
    );
}
