//! Checks shared by tests/suite/ctrlsr.rs and tests/suite/speder.rs: the agent around each objective.

use burn::tensor::Device;
use cinder::agent::Agent;
use cinder::agent::actor_critic::bilinear::{BilinearConfig, BilinearObjective, BilinearTd3};
use cinder::env::make;
use cinder::train::Learn;

use super::values;

/// Small networks for quick runs.
pub fn quick(seed: u64) -> BilinearConfig {
    BilinearConfig {
        seed,
        feature_dim: 16,
        phi_hidden: vec![32],
        mu_hidden: vec![32],
        critic_fourier: 16,
        critic_hidden: vec![16],
        actor_arch: vec![32],
        learning_starts: 200,
        batch_size: 32,
        ..BilinearConfig::default()
    }
}

fn filled<O: BilinearObjective>(device: &Device) -> BilinearTd3<O> {
    let mut env = make("Pendulum-v1").unwrap();
    let mut agent = BilinearTd3::<O>::new(quick(0), env.as_ref(), device).unwrap();
    agent.learn(env.as_mut(), 200).unwrap(); // fills the buffer, no updates yet
    agent
}

/// The EMA copy moves by exactly `φ̄ ← (1 − τ) φ̄ + τ φ` on each representation step (it is never
/// a frozen copy), and the objective's step moves the online representation.
pub fn ema_features_follow_the_online_ones<O: BilinearObjective>(device: &Device) {
    let mut agent = filled::<O>(device);
    let tau = agent.config().feature_tau as f32;
    let mut replay = agent.replay().clone();
    let start = values(agent.model_ema());
    assert_eq!(start, values(agent.model()), "the copy starts equal");
    for _ in 0..3 {
        let before = values(agent.model_ema());
        agent.representation_step(&replay.sample(32));
        let online = values(agent.model());
        let after = values(agent.model_ema());
        for ((b, o), a) in before.iter().zip(&online).zip(&after) {
            for ((b, o), a) in b.iter().zip(o).zip(a) {
                let expected = (1.0 - tau) * b + tau * o;
                assert!(
                    (a - expected).abs() <= 1e-6 * (1.0 + expected.abs()),
                    "EMA {a} != (1 − τ)·{b} + τ·{o}"
                );
            }
        }
    }
    assert_ne!(
        values(agent.model_ema()),
        start,
        "the EMA features never moved"
    );
    assert_ne!(values(agent.model()), start);
    // The features the critics read changed too.
    let fresh = filled::<O>(device);
    let (obs, act) = ([0.3, -0.9, 1.5], [0.5]);
    assert_ne!(
        agent.features(&obs, &act).unwrap(),
        fresh.features(&obs, &act).unwrap()
    );
}

/// A representation step leaves actor and critics alone; a TD3 step leaves `φ, μ` and their
/// EMA copy alone (no critic or actor gradient reaches the representation).
pub fn steps_are_isolated<O: BilinearObjective>(device: &Device) {
    let mut agent = filled::<O>(device);
    let mut replay = agent.replay().clone();
    let batch = replay.sample(32);
    let (model, critics) = (values(agent.model()), values(agent.critics()));
    let policy = agent.policy(&[0.3, -0.9, 1.5]).unwrap();
    agent.representation_step(&batch);
    assert_eq!(
        values(agent.critics()),
        critics,
        "a representation step moved a critic"
    );
    assert_eq!(agent.policy(&[0.3, -0.9, 1.5]).unwrap(), policy);
    assert_ne!(values(agent.model()), model);
    let (model, ema) = (values(agent.model()), values(agent.model_ema()));
    for _ in 0..2 {
        // Two steps: the second one also steps the actor (policy delay 2).
        let losses = agent.actor_critic_step(&replay, &batch).unwrap();
        assert!(losses.iter().all(|(_, v)| v.is_finite()));
    }
    assert_eq!(values(agent.model()), model, "a critic step moved φ or μ");
    assert_eq!(
        values(agent.model_ema()),
        ema,
        "a critic step moved the EMA copy"
    );
    assert_ne!(values(agent.critics()), critics);
    assert_ne!(agent.policy(&[0.3, -0.9, 1.5]).unwrap(), policy);
}

/// Same seed ⇒ same agent; save, load and act the same; wrong inputs are typed errors.
pub fn round_trips_and_repeats<O: BilinearObjective, Other: BilinearObjective>(device: &Device) {
    let run = |seed| {
        let mut env = make("Pendulum-v1").unwrap();
        let mut agent = BilinearTd3::<O>::new(quick(seed), env.as_ref(), device).unwrap();
        let report = agent.learn(env.as_mut(), 400).unwrap();
        (agent, (report.episodes, report.last_returns_mean))
    };
    let obs = [0.3, -0.9, 1.5];
    let (mut agent, report) = run(3);
    let (again, report_again) = run(3);
    assert_eq!(report, report_again, "a seeded run is not deterministic");
    assert_eq!(values(agent.model()), values(again.model()));
    assert_eq!(values(agent.critics()), values(again.critics()));
    assert_eq!(agent.policy(&obs).unwrap(), again.policy(&obs).unwrap());
    assert_ne!(agent.policy(&obs).unwrap(), run(4).0.policy(&obs).unwrap());

    let path = std::env::temp_dir().join(format!(
        "cinder-{}-{}.safetensors",
        O::ID,
        std::process::id()
    ));
    agent.save(&path).unwrap();
    let mut loaded = BilinearTd3::<O>::load(&path, device).unwrap();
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
    let mut any = cinder::agent::load(&path, device).unwrap();
    assert_eq!(any.algorithm(), O::ID);
    assert_eq!(any.act(&obs, true).unwrap(), agent.act(&obs, true).unwrap());
    assert!(
        BilinearTd3::<Other>::load(&path, device).is_err(),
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
    let discrete = make("CartPole-v1").unwrap();
    assert!(BilinearTd3::<O>::new(quick(0), discrete.as_ref(), device).is_err());
    let one_row = BilinearConfig {
        batch_size: 1,
        ..quick(0)
    };
    let pendulum = make("Pendulum-v1").unwrap();
    assert!(
        BilinearTd3::<O>::new(one_row, pendulum.as_ref(), device).is_err(),
        "a batch of one has no negatives"
    );
}

/// The shipped `models/<id>-Pendulum-v1.safetensors` reaches −200 over 10 fresh episodes.
pub fn shipped_model_swings_up_the_pendulum<O: BilinearObjective>() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(format!("{}-Pendulum-v1.safetensors", O::ID));
    let device = cinder::config::Backend::Flex.device();
    let mut agent = BilinearTd3::<O>::load(&path, &device).unwrap();
    let mut env = make("Pendulum-v1").unwrap();
    let result = cinder::train::evaluate(&mut agent, env.as_mut(), 10, 0, true).unwrap();
    assert!(result.mean >= -200.0, "{}", result.mean);
}

/// `α sqrt(φᵀ Σ⁻¹ φ)` with `Σ = λ I + Σ_i φ_iφ_iᵀ` over the replay's current EMA features,
/// computed directly (Gaussian elimination in f64).
fn direct_bonus<O: BilinearObjective>(
    agent: &BilinearTd3<O>,
    alpha: f64,
    lambda: f64,
    obs: &[f32],
    act: &[f32],
) -> f64 {
    let replay = agent.replay();
    let phi = |o: &[f32], a: &[f32]| -> Vec<f64> {
        agent
            .features(o, a)
            .unwrap()
            .into_iter()
            .map(f64::from)
            .collect()
    };
    let rows: Vec<Vec<f64>> = (0..replay.len())
        .map(|k| {
            let t = replay.get(k);
            // The replay keeps actions scaled to [-1, 1]; Pendulum's bound is 2.
            let env_action: Vec<f32> = t.action.iter().map(|a| 2.0 * a).collect();
            phi(&t.observation, &env_action)
        })
        .collect();
    super::closed_form_bonus(&rows, &phi(obs, act), alpha, lambda)
}

/// With `ucb.alpha > 0` the TD target carries `α sqrt(φ̄ᵀ Σ⁻¹ φ̄)`, `Σ` over the replay's
/// features: equal to the direct formula after the incremental (Sherman–Morrison) updates
/// and after a rebuild; off (α = 0) the agent is exactly the agent without a bonus.
pub fn ucb_bonus_is_the_closed_form<O: BilinearObjective>(device: &Device) {
    use cinder::agent::actor_critic::features::UcbConfig;
    let (alpha, lambda) = (2.0, 0.5);
    let with_bonus = |rebuild_every| BilinearConfig {
        ucb: UcbConfig {
            alpha,
            lambda,
            refresh: 0,
            rebuild_every,
        },
        ..quick(0)
    };
    let (obs, act) = ([0.3, -0.9, 1.5], [0.5]);
    for rebuild_every in [0, 1] {
        let mut env = make("Pendulum-v1").unwrap();
        let mut agent =
            BilinearTd3::<O>::new(with_bonus(rebuild_every), env.as_ref(), device).unwrap();
        agent.learn(env.as_mut(), 200).unwrap();
        let mut replay = agent.replay().clone();
        let batch = replay.sample(32);
        let losses = agent.actor_critic_step(&replay, &batch).unwrap();
        let mean_bonus = losses.iter().find(|(n, _)| *n == "ucb_bonus").unwrap().1;
        assert!(mean_bonus > 0.0 && mean_bonus.is_finite());
        let got = agent.exploration_bonus(&obs, &act).unwrap().unwrap();
        let expected = direct_bonus(&agent, alpha, lambda, &obs, &act);
        assert!(
            (got - expected).abs() <= 1e-5 * expected,
            "rebuild_every {rebuild_every}: bonus {got}, closed form {expected}"
        );
        // A seen state-action has a smaller bonus than one far from the data.
        let far = agent
            .exploration_bonus(&[1.0, 0.0, 8.0], &[-2.0])
            .unwrap()
            .unwrap();
        let seen = replay.get(0);
        let seen_action: Vec<f32> = seen.action.iter().map(|a| 2.0 * a).collect();
        let near = agent
            .exploration_bonus(&seen.observation, &seen_action)
            .unwrap()
            .unwrap();
        assert!(near < far, "seen {near} vs far {far}");
    }
    // Off: no bonus, and the same numbers as the default config.
    let run = |config: BilinearConfig| {
        let mut env = make("Pendulum-v1").unwrap();
        let mut agent = BilinearTd3::<O>::new(config, env.as_ref(), device).unwrap();
        agent.learn(env.as_mut(), 260).unwrap();
        assert_eq!(agent.exploration_bonus(&obs, &act).unwrap(), None);
        values(agent.critics())
    };
    let off = BilinearConfig {
        ucb: UcbConfig {
            alpha: 0.0,
            ..UcbConfig::default()
        },
        ..quick(0)
    };
    assert_eq!(run(off), run(quick(0)));
    // On, the critics learn toward another target.
    assert_ne!(run(quick(0)), {
        let mut env = make("Pendulum-v1").unwrap();
        let mut agent = BilinearTd3::<O>::new(with_bonus(0), env.as_ref(), device).unwrap();
        agent.learn(env.as_mut(), 260).unwrap();
        values(agent.critics())
    });
}
