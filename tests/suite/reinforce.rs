//! REINFORCE: the Gaussian log-density and its gradients against the closed form, the
//! weights of hand-made episodes, bandits where the gradient must point one way, learning,
//! determinism and the shipped models.

use burn::tensor::{Tensor, TensorData};
use cinder::agent::reinforce::{ReturnKind, gaussian_entropy, gaussian_log_prob};
use cinder::agent::{Agent, Reinforce, ReinforceConfig};
use cinder::buffer::{Episode, EpisodeStep};
use cinder::config::Backend;
use cinder::env::{Action, Env, EnvError, EnvSpec, Space, Step, make};
use cinder::nn::to_vec;
use cinder::train::{Learn, evaluate};

#[test]
fn gaussian_log_density_and_its_gradients_match_the_closed_form() {
    let device = Backend::Flex.device().autodiff();
    let (u, mu, log_std) = ([0.3f32, -1.0], [0.1f32, 0.5], [-0.2f32, 0.4]);
    let mean = Tensor::<2>::from_data(TensorData::new(mu.to_vec(), [1, 2]), &device).require_grad();
    let ls = Tensor::<1>::from_data(TensorData::new(log_std.to_vec(), [2]), &device).require_grad();
    let actions = Tensor::<2>::from_data(TensorData::new(u.to_vec(), [1, 2]), &device);
    let lp = gaussian_log_prob(actions, mean.clone(), ls.clone());
    let mut expected = 0.0f64;
    for i in 0..2 {
        let s = (log_std[i] as f64).exp();
        let z = (u[i] - mu[i]) as f64 / s;
        expected += -0.5 * z * z - log_std[i] as f64 - 0.5 * (2.0 * std::f64::consts::PI).ln();
    }
    let got = to_vec(lp.clone())[0] as f64;
    assert!((got - expected).abs() < 1e-5, "{got} vs {expected}");
    let grads = lp.sum().backward();
    let (dmu, dls) = (
        to_vec(mean.grad(&grads).unwrap()),
        to_vec(ls.grad(&grads).unwrap()),
    );
    for i in 0..2 {
        let s2 = (2.0 * log_std[i] as f64).exp();
        let diff = (u[i] - mu[i]) as f64;
        assert!((dmu[i] as f64 - diff / s2).abs() < 1e-5, "∂/∂μ: {dmu:?}");
        assert!(
            (dls[i] as f64 - (diff * diff / s2 - 1.0)).abs() < 1e-5,
            "∂/∂logσ: {dls:?}"
        );
    }
    let h = to_vec(gaussian_entropy(ls))[0] as f64;
    let expected_h: f64 = log_std
        .iter()
        .map(|&l| 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln() + l as f64)
        .sum();
    assert!((h - expected_h).abs() < 1e-5);
}

fn episode(rewards: &[f64], terminated: bool) -> Episode {
    Episode {
        steps: rewards
            .iter()
            .enumerate()
            .map(|(i, &r)| EpisodeStep {
                observation: vec![0.01 * i as f32, 0.0, 0.02, 0.0],
                action: vec![0.0],
                reward: r,
                behaviour_log_prob: None,
            })
            .collect(),
        terminated,
        final_observation: vec![0.5, 0.0, 0.02, 0.0],
    }
}

fn agent(config: ReinforceConfig, env_id: &str) -> Reinforce {
    let env = make(env_id).unwrap();
    Reinforce::new(config, env.as_ref(), &Backend::Flex.device()).unwrap()
}

#[test]
fn weights_are_the_returns_the_config_names() {
    let plain = ReinforceConfig {
        baseline: false,
        normalize_advantages: false,
        gamma: 0.5,
        ..ReinforceConfig::default()
    };
    let eps = [episode(&[1.0, 2.0, 3.0], true)];
    let (w, targets) = agent(plain.clone(), "CartPole-v1").weights(&eps).unwrap();
    assert_eq!(w, vec![2.75, 3.5, 3.0], "reward-to-go");
    assert_eq!(targets, w);
    let whole = ReinforceConfig {
        returns: ReturnKind::Episode,
        ..plain
    };
    let (w, _) = agent(whole, "CartPole-v1").weights(&eps).unwrap();
    assert_eq!(
        w,
        vec![2.75; 3],
        "the whole (discounted) episode return at every step"
    );

    // With a baseline, a truncated episode bootstraps V(x_T); a terminated one does not.
    let base = ReinforceConfig {
        baseline: true,
        normalize_advantages: false,
        gamma: 0.5,
        ..ReinforceConfig::default()
    };
    let a = agent(base, "CartPole-v1");
    let v = |o: &[f32]| a.state_value(o).unwrap().unwrap() as f64;
    for terminated in [true, false] {
        let ep = episode(&[1.0, 2.0, 3.0], terminated);
        let (w, targets) = a.weights(std::slice::from_ref(&ep)).unwrap();
        let boot = if terminated {
            0.0
        } else {
            v(&ep.final_observation)
        };
        let g = [2.75 + 0.125 * boot, 3.5 + 0.25 * boot, 3.0 + 0.5 * boot];
        for k in 0..3 {
            assert!((targets[k] - g[k]).abs() < 1e-9);
            assert!((w[k] - (g[k] - v(&ep.steps[k].observation))).abs() < 1e-6);
        }
    }
    // Standardised weights have mean 0 and unit spread.
    let norm = agent(
        ReinforceConfig {
            baseline: false,
            ..ReinforceConfig::default()
        },
        "CartPole-v1",
    );
    let (w, _) = norm
        .weights(&[episode(&[1.0, 5.0, 0.0, 2.0], true)])
        .unwrap();
    let mean = w.iter().sum::<f64>() / 4.0;
    let var = w.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 4.0;
    assert!(mean.abs() < 1e-9 && (var - 1.0).abs() < 1e-6);
}

/// A one-step bandit with a constant observation: `reward(a)`.
struct Bandit {
    obs_space: Space,
    act_space: Space,
    reward: fn(&Action) -> f64,
}

impl Env for Bandit {
    fn spec(&self) -> EnvSpec {
        EnvSpec::new("Bandit-v0")
    }
    fn observation_space(&self) -> &Space {
        &self.obs_space
    }
    fn action_space(&self) -> &Space {
        &self.act_space
    }
    fn reset(&mut self, _: Option<u64>) -> Vec<f32> {
        vec![1.0]
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        self.act_space.validate(action)?;
        Ok(Step {
            observation: vec![1.0],
            reward: (self.reward)(action),
            terminated: true,
            truncated: false,
        })
    }
}

#[test]
fn on_a_bandit_the_gradient_points_to_the_better_action() {
    let config = ReinforceConfig {
        baseline: false,
        normalize_advantages: false,
        learning_rate: 1e-2,
        episodes_per_update: 16,
        ..ReinforceConfig::default()
    };
    let mut env = Bandit {
        obs_space: Space::symmetric(&[1.0]),
        act_space: Space::Discrete(2),
        reward: |a| if *a == Action::Discrete(1) { 1.0 } else { 0.0 },
    };
    let mut agent = Reinforce::new(config.clone(), &env, &Backend::Flex.device()).unwrap();
    let before = agent.distribution(&[1.0]).unwrap()[1];
    agent.learn(&mut env, 16).unwrap(); // exactly one update
    let after_one = agent.distribution(&[1.0]).unwrap()[1];
    assert!(
        after_one > before,
        "one update raises P(better arm): {before} → {after_one}"
    );
    agent.learn(&mut env, 16 * 40).unwrap();
    assert!(agent.distribution(&[1.0]).unwrap()[1] > 0.9);

    // Gaussian: reward −(a − 0.5)² pulls the mean to 0.5 and shrinks σ.
    let mut env = Bandit {
        obs_space: Space::symmetric(&[1.0]),
        act_space: Space::symmetric(&[2.0]),
        reward: |a| match a {
            Action::Continuous(v) => -((v[0] - 0.5) as f64).powi(2),
            _ => 0.0,
        },
    };
    let config = ReinforceConfig {
        baseline: true,
        normalize_advantages: true,
        ..config
    };
    let mut agent = Reinforce::new(config, &env, &Backend::Flex.device()).unwrap();
    let sigma0 = agent.log_std().unwrap()[0];
    agent.learn(&mut env, 16 * 60).unwrap();
    let mean = agent.distribution(&[1.0]).unwrap()[0];
    assert!((mean - 0.5).abs() < 0.15, "mean {mean}");
    assert!(agent.log_std().unwrap()[0] < sigma0);
}

#[test]
fn a_short_categorical_run_beats_random_and_repeats_exactly() {
    let config = ReinforceConfig::from_preset("CartPole-v1").unwrap();
    let mut env = make("CartPole-v1").unwrap();
    let mut a = agent(config.clone(), "CartPole-v1");
    a.learn(env.as_mut(), 30_000).unwrap();
    let trained = evaluate(&mut a, env.as_mut(), 10, 100, true).unwrap();
    // Seed 0 reaches about 400 here; random is about 20.
    assert!(trained.mean > 150.0, "{}", trained.mean);
    let mut b = agent(config.clone(), "CartPole-v1");
    b.learn(env.as_mut(), 3_000).unwrap();
    let mut c = agent(config, "CartPole-v1");
    c.learn(env.as_mut(), 3_000).unwrap();
    assert_eq!(
        b.distribution(&[0.0, 0.1, 0.0, -0.1]).unwrap(),
        c.distribution(&[0.0, 0.1, 0.0, -0.1]).unwrap()
    );
}

#[test]
fn gaussian_samples_are_clipped_only_for_the_env() {
    let config = ReinforceConfig {
        log_std_init: 1.5,
        ..ReinforceConfig::default()
    };
    let mut a = agent(config, "ContinuousCartPole-v0");
    let mut outside = 0;
    for _ in 0..200 {
        let Action::Continuous(v) = a.explore(&[0.0; 4]).unwrap() else {
            panic!()
        };
        assert!(v[0].abs() <= 1.0, "sent to the env inside the bounds");
        if v[0].abs() == 1.0 {
            outside += 1;
        }
    }
    assert!(
        outside > 20,
        "σ = e^1.5 puts many samples outside [-1, 1]: {outside}"
    );
    assert!(
        agent(ReinforceConfig::default(), "CartPole-v1")
            .log_std()
            .is_none()
    );
}

#[test]
fn the_shipped_models_balance_the_pole() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    for (file, env_id) in [
        (
            "reinforce-ContinuousCartPole-v0.safetensors",
            "ContinuousCartPole-v0",
        ),
        ("reinforce-CartPole-v1.safetensors", "CartPole-v1"),
    ] {
        let mut agent = Reinforce::load(&root.join(file), &Backend::Flex.device()).unwrap();
        let mut env = make(env_id).unwrap();
        let result = evaluate(&mut agent, env.as_mut(), 10, 0, true).unwrap();
        assert!(result.mean >= 475.0, "{file}: {}", result.mean);
    }
}
