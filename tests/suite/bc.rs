//! Behaviour cloning and demonstrations: the file format (what Python sees, what is refused),
//! the three losses against their closed forms, cloning the shipped DQN expert on CartPole-v1,
//! the offline loop, save/load.

use std::path::{Path, PathBuf};

use cinder::agent::bc::ContinuousLoss;
use cinder::agent::{Agent, Bc, BcConfig, load};
use cinder::config::Backend;
use cinder::data::Demonstrations;
use cinder::env::{Action, Space, make};
use cinder::train::{TrainConfig, Trainer, evaluate};

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cinder-bc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models")
}

fn expert_demos(episodes: usize) -> Demonstrations {
    let device = Backend::Flex.device();
    let mut expert = load(&models().join("dqn-CartPole-v1.safetensors"), &device).unwrap();
    let mut env = make("CartPole-v1").unwrap();
    Demonstrations::record(expert.as_mut(), env.as_mut(), episodes, 0, false).unwrap()
}

#[test]
fn demonstrations_round_trip_and_read_as_one_table() {
    let demos = expert_demos(2);
    assert_eq!(demos.episodes(), 2);
    assert_eq!(demos.len(), demos.episode.len());
    assert!(
        demos
            .terminated
            .iter()
            .chain(&demos.truncated)
            .filter(|&&d| d)
            .count()
            == 2
    );
    let path = tmp("roundtrip.safetensors");
    demos.write(&path).unwrap();
    let back = Demonstrations::read(&path).unwrap();
    assert_eq!(back, demos);
    // What Python's safetensors sees: one row per transition in every tensor.
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let n = demos.len();
    for (name, dtype, shape) in [
        ("observation", safetensors::Dtype::F32, vec![n, 4]),
        ("next_observation", safetensors::Dtype::F32, vec![n, 4]),
        ("action", safetensors::Dtype::I64, vec![n]),
        ("reward", safetensors::Dtype::F64, vec![n]),
        ("terminated", safetensors::Dtype::BOOL, vec![n]),
        ("truncated", safetensors::Dtype::BOOL, vec![n]),
        ("episode", safetensors::Dtype::I64, vec![n]),
    ] {
        let t = st.tensor(name).unwrap();
        assert_eq!((t.dtype(), t.shape().to_vec()), (dtype, shape), "{name}");
    }
    // Rows chain within an episode.
    for i in 0..n - 1 {
        if demos.episode[i] == demos.episode[i + 1] {
            assert_eq!(
                demos.next_observations[i * 4..i * 4 + 4],
                demos.observations[(i + 1) * 4..(i + 2) * 4]
            );
        }
    }
    let first = demos.first_episodes(1);
    assert_eq!(first.episodes(), 1);
    assert_eq!(
        first.len(),
        demos.episode.iter().filter(|&&e| e == 0).count()
    );
}

#[test]
fn bad_demonstration_files_are_refused_with_a_reason() {
    let demos = expert_demos(1);
    let path = tmp("good.safetensors");
    demos.write(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();

    let truncated = tmp("truncated.safetensors");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let e = Demonstrations::read(&truncated).unwrap_err().to_string();
    assert!(e.contains("not a valid safetensors"), "{e}");

    // Spaces of another env.
    let acrobot = make("Acrobot-v1").unwrap();
    let e = Demonstrations::read_for(&path, acrobot.as_ref())
        .unwrap_err()
        .to_string();
    assert!(e.contains("observation space"), "{e}");

    // A checkpoint is not a demonstrations file.
    let e = Demonstrations::read(&models().join("dqn-CartPole-v1.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("not a demonstrations file") || e.contains("format"),
        "{e}"
    );

    // Out-of-space actions, non-finite observations, broken episode numbering.
    let mut bad = demos.clone();
    bad.actions[3] = 7.0;
    bad.write(&tmp("action.safetensors")).unwrap();
    let e = Demonstrations::read(&tmp("action.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("action of row 3"), "{e}");
    let mut bad = demos.clone();
    bad.observations[5] = f32::NAN;
    bad.write(&tmp("nan.safetensors")).unwrap();
    let e = Demonstrations::read(&tmp("nan.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("not finite"), "{e}");
    let mut bad = demos.clone();
    bad.episode[2] = 4;
    bad.write(&tmp("episodes.safetensors")).unwrap();
    let e = Demonstrations::read(&tmp("episodes.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("row 2"), "{e}");

    // A hand-built table whose columns disagree is refused, not sliced out of bounds.
    let mut short = demos.clone();
    short.actions.pop();
    let e = short
        .write(&tmp("short.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("`actions`"), "{e}");
    let env = make("CartPole-v1").unwrap();
    let e = Bc::from_demonstrations(
        BcConfig::default(),
        &short,
        env.as_ref(),
        &Backend::Flex.device(),
    )
    .err()
    .expect("refused")
    .to_string();
    assert!(e.contains("`actions`"), "{e}");

    // Building a BC agent on a missing file is an error, not a panic.
    let env = make("CartPole-v1").unwrap();
    let config = BcConfig {
        demos: tmp("missing.safetensors"),
        ..BcConfig::default()
    };
    assert!(Bc::new(config, env.as_ref(), &Backend::Flex.device()).is_err());
}

fn agent_for(env_id: &str, demos: &Demonstrations, loss: ContinuousLoss) -> Bc {
    let env = make(env_id).unwrap();
    let config = BcConfig {
        continuous_loss: loss,
        ..BcConfig::default()
    };
    Bc::from_demonstrations(config, demos, env.as_ref(), &Backend::Flex.device()).unwrap()
}

/// A tiny hand-made table on `env_id` with the given actions.
fn hand_demos(env_id: &str, observations: Vec<f32>, actions: Vec<f32>) -> Demonstrations {
    let env = make(env_id).unwrap();
    let mut demos = Demonstrations::empty(env.as_ref(), "hand");
    let rows = actions.len() / env.action_space().flat_dim();
    demos.next_observations = observations.clone();
    demos.observations = observations;
    demos.actions = actions;
    demos.rewards = vec![0.0; rows];
    demos.terminated = (0..rows).map(|i| i + 1 == rows).collect();
    demos.truncated = vec![false; rows];
    demos.episode = vec![0; rows];
    demos
}

#[test]
fn the_losses_equal_their_closed_forms() {
    // Cross-entropy on CartPole: −mean log π(u|x).
    let obs = vec![0.1, -0.2, 0.03, 0.4, -0.5, 0.1, 0.2, -0.3];
    let demos = hand_demos("CartPole-v1", obs.clone(), vec![1.0, 0.0]);
    let agent = agent_for("CartPole-v1", &demos, ContinuousLoss::Mse);
    let got = agent.loss(&obs, &[1.0, 0.0]).into_scalar::<f32>() as f64;
    let p0 = agent.distribution(&obs[..4]).unwrap();
    let p1 = agent.distribution(&obs[4..]).unwrap();
    let expected = -((p0[1] as f64).ln() + (p1[0] as f64).ln()) / 2.0;
    assert!((got - expected).abs() < 1e-5, "{got} vs {expected}");

    // Pendulum (1-D action): MSE = mean ‖μ(x) − u‖², Gaussian NLL = −mean log N(u; μ, σ²).
    let obs = vec![1.0, 0.0, 0.5, 0.6, 0.8, -1.0];
    let u = [1.5f32, -0.7];
    let demos = hand_demos("Pendulum-v1", obs.clone(), u.to_vec());
    for loss in [ContinuousLoss::Mse, ContinuousLoss::Gaussian] {
        let agent = agent_for("Pendulum-v1", &demos, loss);
        let got = agent.loss(&obs, &u).into_scalar::<f32>() as f64;
        let ls = agent.log_std().unwrap()[0] as f64;
        let mut expected = 0.0;
        for (i, &ui) in u.iter().enumerate() {
            let mu = agent.distribution(&obs[i * 3..i * 3 + 3]).unwrap()[0] as f64;
            let d = ui as f64 - mu;
            expected += match loss {
                ContinuousLoss::Mse => d * d,
                ContinuousLoss::Gaussian => {
                    0.5 * (d / ls.exp()).powi(2) + ls + 0.5 * (2.0 * std::f64::consts::PI).ln()
                }
            } / 2.0;
        }
        assert!(
            (got - expected).abs() < 1e-5,
            "{loss:?}: {got} vs {expected}"
        );
    }
}

#[test]
fn cloning_ten_expert_episodes_solves_cartpole_and_survives_save_and_load() {
    let demos = expert_demos(10);
    assert!(
        demos.episode_returns().iter().all(|&r| r >= 475.0),
        "the expert is not one"
    );
    let mut env = make("CartPole-v1").unwrap();
    let config = BcConfig {
        demo_episodes: Some(10),
        ..BcConfig::default()
    };
    let mut agent =
        Bc::from_demonstrations(config, &demos, env.as_ref(), &Backend::Flex.device()).unwrap();
    let run = tmp("run");
    let report = Trainer::new(TrainConfig {
        eval_episodes: 20,
        ..TrainConfig::steps(1)
    })
    .run_dir(&run)
    .run(&mut agent, env.as_mut())
    .unwrap();
    assert_eq!(report.steps, 0, "BC takes no env steps");
    let eval = report.final_eval.unwrap();
    assert!(
        eval.mean >= 475.0,
        "BC from 10 expert episodes: {}",
        eval.mean
    );
    let metrics = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    assert_eq!(
        metrics.lines().filter(|l| l.starts_with("fit,")).count(),
        50
    );

    let mut loaded = load(&run.join("model.safetensors"), &Backend::Flex.device()).unwrap();
    assert_eq!(loaded.algorithm(), "bc");
    let mut env2 = make("CartPole-v1").unwrap();
    for seed in 0..3 {
        let obs = env2.reset(Some(seed));
        assert_eq!(
            agent.act(&obs, true).unwrap(),
            loaded.act(&obs, true).unwrap()
        );
    }
    let again = evaluate(loaded.as_mut(), env2.as_mut(), 5, 1_000_000, true).unwrap();
    assert!(again.mean >= 475.0);
}

#[test]
fn bc_acts_inside_a_box_action_space() {
    let obs = vec![1.0, 0.0, 0.5, 0.6, 0.8, -1.0];
    let demos = hand_demos("Pendulum-v1", obs, vec![2.0, -2.0]);
    let mut agent = agent_for("Pendulum-v1", &demos, ContinuousLoss::Gaussian);
    for _ in 0..100 {
        let Action::Continuous(a) = agent.act(&[0.0, 1.0, 8.0], false).unwrap() else {
            panic!("Box action expected")
        };
        assert!(Space::symmetric(&[2.0]).contains(&a), "{a:?}");
    }
}

#[test]
fn the_shipped_clone_balances_the_pole_on_its_card_episodes() {
    let path = models().join("bc-CartPole-v1.safetensors");
    let mut agent = load(&path, &Backend::Flex.device()).unwrap();
    assert_eq!(agent.algorithm(), "bc");
    let mut env = make("CartPole-v1").unwrap();
    // models/README.md: `cinder eval MODEL --episodes 20 --seed 0`.
    let eval = evaluate(agent.as_mut(), env.as_mut(), 20, 0, true).unwrap();
    assert!(eval.mean >= 475.0, "{}", eval.mean);
    let ckpt = cinder::checkpoint::Checkpoint::read(&path).unwrap();
    let config: BcConfig = ckpt
        .metadata
        .get_json(cinder::checkpoint::keys::CONFIG)
        .unwrap();
    assert_eq!(
        config.demo_episodes,
        Some(10),
        "the card says 10 demonstrated episodes"
    );
}

#[test]
fn a_clone_from_the_file_equals_the_clone_from_memory() {
    let device = Backend::Flex.device();
    let mut expert = load(&models().join("sac-Pendulum-v1.safetensors"), &device).unwrap();
    let mut env = make("Pendulum-v1").unwrap();
    let demos = Demonstrations::record(expert.as_mut(), env.as_mut(), 3, 0, false).unwrap();
    let path = tmp("pendulum-demos.safetensors");
    demos.write(&path).unwrap();
    let config = BcConfig {
        demos: path,
        epochs: 3,
        ..BcConfig::default()
    };
    let mut from_memory =
        Bc::from_demonstrations(config.clone(), &demos, env.as_ref(), &device).unwrap();
    let mut from_file = Bc::new(config, env.as_ref(), &device).unwrap();
    for round in 1..=3 {
        let a = from_memory.fit_offline(env.as_mut(), round).unwrap();
        let b = from_file.fit_offline(env.as_mut(), round).unwrap();
        assert_eq!(a, b, "round {round}");
    }
    let obs = env.reset(Some(5));
    assert_eq!(
        from_memory.act(&obs, true).unwrap(),
        from_file.act(&obs, true).unwrap()
    );
}

#[test]
fn the_shipped_pendulum_clone_swings_up_like_its_expert() {
    let path = models().join("bc-Pendulum-v1.safetensors");
    let mut agent = load(&path, &Backend::Flex.device()).unwrap();
    let mut env = make("Pendulum-v1").unwrap();
    let eval = evaluate(agent.as_mut(), env.as_mut(), 20, 0, true).unwrap();
    // The card's −170.9; the bar is −200 (random play scores about −1250).
    assert!(eval.mean >= -200.0, "{}", eval.mean);
}

#[test]
fn asking_for_more_episodes_than_the_file_holds_says_how_to_fix_it() {
    let demos = expert_demos(2);
    let path = tmp("two-episodes.safetensors");
    demos.write(&path).unwrap();
    let env = make("CartPole-v1").unwrap();
    let config = BcConfig {
        demos: path,
        demo_episodes: Some(5),
        ..BcConfig::default()
    };
    let err = Bc::new(config, env.as_ref(), &Backend::Flex.device())
        .err()
        .expect("5 of 2 episodes is refused")
        .to_string();
    assert!(err.contains("holds 2 episodes"), "{err}");
    assert!(
        err.contains("at most 2") && err.contains("cinder record"),
        "{err}"
    );
}
