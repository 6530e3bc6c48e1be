//! PPO and A2C: GAE over a multi-copy rollout against `cinder::buffer::gae`, the clipped
//! surrogate, value clipping and entropy against their closed forms, orthogonal initialisation,
//! learning on CartPole, and bad configs and batches refused.

use burn::tensor::{Tensor, TensorData};
use cinder::Error;
use cinder::agent::on_policy::{RolloutBatch, rollout_advantages};
use cinder::agent::{A2c, A2cConfig, Agent, Experience, Ppo, PpoConfig};
use cinder::buffer::gae;
use cinder::config::Backend;
use cinder::env::{Action, make};
use cinder::nn::{Activation, MlpConfig, to_vec};
use cinder::train::{Learn, evaluate};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

#[test]
fn rollout_advantages_are_gae_of_each_copys_episodes() {
    // Two copies, six steps each, step-major. Copy 0's episode terminates at t = 2 and
    // another starts; copy 1's is truncated at t = 3 and another starts.
    let (n, t) = (2, 6);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
    let rewards: Vec<f64> = (0..n * t).map(|_| rng.random::<f64>() - 0.3).collect();
    let values: Vec<f64> = (0..n * t).map(|_| rng.random::<f64>()).collect();
    let next_values: Vec<f64> = (0..n * t).map(|_| rng.random::<f64>()).collect();
    let mut terminated = vec![false; n * t];
    let mut dones = vec![false; n * t];
    terminated[2 * n] = true;
    dones[2 * n] = true;
    dones[3 * n + 1] = true;
    // Within an episode the next observation is the next row's: so are their values.
    let mut next_values = next_values;
    for k in 0..n * (t - 1) {
        if !dones[k] {
            next_values[k] = values[k + n];
        }
    }
    let (gamma, lambda) = (0.97, 0.9);
    let (adv, ret) = rollout_advantages(
        &rewards,
        &values,
        &next_values,
        &terminated,
        &dones,
        n,
        gamma,
        lambda,
    );
    let column = |v: &[f64], copy: usize, range: std::ops::Range<usize>| -> Vec<f64> {
        range.map(|k| v[k * n + copy]).collect()
    };
    // Each segment is one episode piece: terminated → bootstrap 0; truncated → V of its
    // final observation; cut by the rollout's end → V of the next observation.
    let segments = [
        (0, 0..3, 0.0),
        (0, 3..6, next_values[5 * n]),
        (1, 0..4, next_values[3 * n + 1]),
        (1, 4..6, next_values[5 * n + 1]),
    ];
    for (copy, range, bootstrap) in segments {
        let expected = gae(
            &column(&rewards, copy, range.clone()),
            &column(&values, copy, range.clone()),
            bootstrap,
            gamma,
            lambda,
        );
        let got = column(&adv, copy, range.clone());
        for (e, g) in expected.iter().zip(&got) {
            assert!(
                (e - g).abs() < 1e-12,
                "copy {copy} {range:?}: {expected:?} vs {got:?}"
            );
        }
    }
    for k in 0..n * t {
        assert!((ret[k] - (adv[k] + values[k])).abs() < 1e-12);
    }
}

fn batch_for(agent: &Ppo, rows: usize, dim: usize, discrete: bool) -> RolloutBatch {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(9);
    let inputs: Vec<f32> = (0..rows * dim).map(|_| rng.random::<f32>() - 0.5).collect();
    let actions: Vec<f32> = (0..rows)
        .map(|_| match discrete {
            true => rng.random_range(0..2usize) as f32,
            false => 2.0 * rng.random::<f32>() - 1.0,
        })
        .collect();
    // Old log-probabilities moved from the current ones so that some ratios leave [0.8, 1.2].
    let offsets = [-0.5, -0.05, 0.05, 0.5];
    let current = current_log_probs(agent, &inputs, &actions, dim);
    let log_probs = current
        .iter()
        .enumerate()
        .map(|(i, lp)| lp + offsets[i % 4])
        .collect();
    RolloutBatch {
        input_dim: dim,
        action_dim: 1,
        actions,
        log_probs,
        values: (0..rows).map(|_| rng.random::<f64>() - 0.5).collect(),
        advantages: (0..rows).map(|_| 2.0 * rng.random::<f64>() - 1.0).collect(),
        returns: (0..rows).map(|_| 2.0 * rng.random::<f64>() - 1.0).collect(),
        masks: None,
        inputs,
    }
}

fn current_log_probs(agent: &Ppo, inputs: &[f32], actions: &[f32], dim: usize) -> Vec<f64> {
    let policy = &agent.core().acting.policy;
    let log_std = policy.log_std(cinder::agent::on_policy::LOG_STD_CLAMP);
    inputs
        .chunks(dim)
        .zip(actions)
        .map(|(x, &a)| {
            let x = Tensor::<2>::from_data(TensorData::new(x.to_vec(), [1, dim]), &device());
            let out = to_vec(policy.output(x));
            policy.log_prob_of(&out, log_std.as_deref(), &[a])
        })
        .collect()
}

fn device() -> burn::tensor::Device {
    Backend::Flex.device()
}

// Row i of several arrays at once reads clearer indexed.
#[allow(clippy::needless_range_loop)]
fn closed_form_check(env_id: &str, discrete: bool, dim: usize) {
    let env = make(env_id).unwrap();
    let config = PpoConfig {
        clip_range_vf: Some(0.1),
        ..PpoConfig::default()
    };
    let agent = Ppo::new(config, env.as_ref(), &device()).unwrap();
    let rows = 12;
    let batch = batch_for(&agent, rows, dim, discrete);
    let index: Vec<usize> = (0..rows).collect();
    let clip = 0.2;
    let (policy, value, entropy, _) =
        agent
            .learner()
            .minibatch_losses(agent.core(), &batch, &index, clip);
    // Closed forms on the host.
    let current = current_log_probs(&agent, &batch.inputs, &batch.actions, dim);
    let mean = batch.advantages.iter().sum::<f64>() / rows as f64;
    let std = (batch
        .advantages
        .iter()
        .map(|a| (a - mean).powi(2))
        .sum::<f64>()
        / (rows as f64 - 1.0))
        .sqrt();
    let mut surrogate = 0.0;
    let mut outside = 0;
    for i in 0..rows {
        let a = (batch.advantages[i] - mean) / (std + 1e-8);
        let r = (current[i] - batch.log_probs[i]).exp();
        outside += usize::from(!(1.0 - clip..=1.0 + clip).contains(&r));
        surrogate += (r * a).min(r.clamp(1.0 - clip, 1.0 + clip) * a);
    }
    assert!(outside >= rows / 2, "the batch exercises the clip");
    let expected_policy = -surrogate / rows as f64;
    let mut value_error = 0.0;
    for i in 0..rows {
        let x = &batch.inputs[i * dim..(i + 1) * dim];
        let v = agent.state_value(x).unwrap() as f64;
        let (old, ret) = (batch.values[i], batch.returns[i]);
        let clipped = old + (v - old).clamp(-0.1, 0.1);
        value_error += (v - ret).powi(2).max((clipped - ret).powi(2));
    }
    let expected_value = value_error / rows as f64;
    let expected_entropy = match discrete {
        true => {
            let policy = &agent.core().acting.policy;
            let mut h = 0.0;
            for x in batch.inputs.chunks(dim) {
                let x = Tensor::<2>::from_data(TensorData::new(x.to_vec(), [1, dim]), &device());
                h -= to_vec(policy.output(x))
                    .iter()
                    .map(|&p| p as f64 * (p as f64).ln())
                    .sum::<f64>();
            }
            h / rows as f64
        }
        // log σ = 0 at the start: ½ log 2πe per component.
        false => 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln(),
    };
    let close = |got: Tensor<1>, expected: f64, what: &str| {
        let got = got.into_scalar::<f32>() as f64;
        assert!(
            (got - expected).abs() <= 1e-5 * (1.0 + expected.abs()),
            "{env_id} {what}: {got} vs {expected}"
        );
    };
    close(policy, expected_policy, "clipped surrogate");
    close(value, expected_value, "clipped value loss");
    close(entropy, expected_entropy, "entropy");
}

#[test]
fn the_clipped_surrogate_value_clipping_and_entropy_match_their_closed_forms() {
    closed_form_check("CartPole-v1", true, 4);
    closed_form_check("Pendulum-v1", false, 3);
}

#[test]
fn orthogonal_layers_have_orthonormal_rows_or_columns_times_the_gain() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
    // Wide [4 → 64], square and tall [64 → 2] layers, in Burn's [in, out] layout.
    let net = MlpConfig::new(4, &[64, 64], 2, Activation::Tanh).init_orthogonal(
        std::f64::consts::SQRT_2,
        0.01,
        &mut rng,
        &device(),
    );
    for (layer, gain) in net.layers.iter().zip([2f64.sqrt(), 2f64.sqrt(), 0.01]) {
        let [d_in, d_out] = layer.weight.dims();
        let w = to_vec(layer.weight.val());
        let (k, len) = (d_in.min(d_out), d_in.max(d_out));
        // The shorter side's vectors are orthonormal (times the gain).
        let vector = |v: usize| -> Vec<f64> {
            (0..len)
                .map(|j| match d_in <= d_out {
                    true => w[v * d_out + j] as f64,
                    false => w[j * d_out + v] as f64,
                })
                .collect()
        };
        for a in 0..k {
            for b in 0..k {
                let dot: f64 = vector(a).iter().zip(vector(b)).map(|(x, y)| x * y).sum();
                let expected = if a == b { gain * gain } else { 0.0 };
                assert!(
                    (dot - expected).abs() < 1e-5,
                    "[{d_in}, {d_out}] ({a}, {b}): {dot}"
                );
            }
        }
        let bias = to_vec(layer.bias.as_ref().unwrap().val());
        assert!(bias.iter().all(|&b| b == 0.0));
    }
}

#[test]
fn ppo_balances_cartpole_with_the_zoo_preset_and_repeats_exactly() {
    let config = PpoConfig {
        seed: 1,
        ..PpoConfig::from_preset("CartPole-v1").unwrap()
    };
    let mut env = make("CartPole-v1").unwrap();
    let run = |env: &mut dyn cinder::env::Env, steps| {
        let mut agent = Ppo::new(config.clone(), env, &device()).unwrap();
        agent.learn(env, steps).unwrap();
        agent
    };
    let mut agent = run(env.as_mut(), 40_000);
    let trained = evaluate(&mut agent, env.as_mut(), 10, 100, true).unwrap();
    // Random actions last about 22 steps.
    assert!(trained.mean >= 400.0, "{}", trained.mean);
    let (a, b) = (run(env.as_mut(), 2_048), run(env.as_mut(), 2_048));
    let probe = [0.0, 0.1, 0.0, -0.1];
    assert_eq!(
        a.state_value(&probe).unwrap(),
        b.state_value(&probe).unwrap()
    );
}

#[test]
fn a2c_learns_cartpole_with_eight_copies() {
    let config = A2cConfig::from_preset("CartPole-v1").unwrap();
    let mut env = make("CartPole-v1").unwrap();
    let mut agent = A2c::new(config, env.as_ref(), &device()).unwrap();
    agent.learn(env.as_mut(), 40_000).unwrap();
    let trained = evaluate(&mut agent, env.as_mut(), 10, 100, true).unwrap();
    assert!(trained.mean >= 200.0, "{}", trained.mean);
}

#[test]
fn bad_configs_and_batches_are_refused() {
    let env = make("CartPole-v1").unwrap();
    for (config, field) in [
        (
            PpoConfig {
                n_envs: 0,
                ..PpoConfig::default()
            },
            "n_envs",
        ),
        (
            PpoConfig {
                batch_size: 5000,
                ..PpoConfig::default()
            },
            "batch_size",
        ),
        (
            PpoConfig {
                n_steps: 1 << 30,
                ..PpoConfig::default()
            },
            "n_steps",
        ),
        (
            PpoConfig {
                target_kl: Some(-1.0),
                ..PpoConfig::default()
            },
            "target_kl",
        ),
        (
            PpoConfig {
                clip_range_vf: Some(0.0),
                ..PpoConfig::default()
            },
            "clip_range_vf",
        ),
    ] {
        let err = Ppo::new(config, env.as_ref(), &device()).err().unwrap();
        assert!(err.to_string().contains(field), "{field}: {err}");
    }
    let config = PpoConfig {
        n_envs: 2,
        n_steps: 4,
        batch_size: 4,
        ..PpoConfig::default()
    };
    let mut agent = Ppo::new(config, env.as_ref(), &device()).unwrap();
    let obs = [0.0f32; 4];
    let action = Action::Discrete(0);
    let one = Experience {
        observation: &obs,
        action: &action,
        reward: 1.0,
        next_observation: &obs,
        terminated: false,
        truncated: false,
    };
    let err = agent.observe_batch(&[one]).err().unwrap();
    assert!(
        matches!(
            err,
            Error::BatchShape {
                expected: 2,
                got: 1,
                ..
            }
        ),
        "{err}"
    );
    let err = agent.explore_batch(&[0.0; 7]).err().unwrap();
    assert!(matches!(err, Error::ObservationShape { .. }), "{err}");
    let err = agent
        .explore_batch(&[0.0, f32::NAN, 0.0, 0.0])
        .err()
        .unwrap();
    assert!(matches!(err, Error::NonFiniteObservation { .. }), "{err}");
    let bad = Action::Discrete(9);
    let wrong = Experience {
        action: &bad,
        ..one
    };
    assert!(agent.observe_batch(&[wrong, one]).is_err());
}

/// The shipped models score what models/README.md says (`cinder eval MODEL --episodes 20
/// --seed 0`: CartPole 500.0 ± 0.0, Pendulum −215.3 ± 105.1).
#[test]
fn the_shipped_models_balance_and_swing_up() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    for (file, env_id, floor) in [
        ("ppo-CartPole-v1.safetensors", "CartPole-v1", 475.0),
        ("ppo-Pendulum-v1.safetensors", "Pendulum-v1", -250.0),
    ] {
        let mut agent = Ppo::load(&dir.join(file), &device()).unwrap();
        assert!(agent.num_envs() > 1, "{file} was trained on several copies");
        let mut env = make(env_id).unwrap();
        let result = evaluate(&mut agent, env.as_mut(), 20, 0, true).unwrap();
        assert!(result.mean >= floor, "{file}: {}", result.mean);
    }
}

#[test]
fn running_statistics_equal_those_of_all_the_data_seen() {
    use cinder::agent::normalize::RunningMeanStd;
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
    let data: Vec<f64> = (0..3 * 500)
        .map(|_| 5.0 * rng.random::<f64>() - 1.0)
        .collect();
    let mut stats = RunningMeanStd::new(3);
    for batch in data.chunks(3 * 37) {
        stats.update(batch);
    }
    for j in 0..3 {
        let column: Vec<f64> = data.iter().skip(j).step_by(3).copied().collect();
        let n = column.len() as f64;
        let mean = column.iter().sum::<f64>() / n;
        let var = column.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        // The prior's count of 1e-4 (SB3's) moves them by about 1e-4 / 500 relative.
        assert!(
            (stats.mean[j] - mean).abs() < 1e-6,
            "{} vs {mean}",
            stats.mean[j]
        );
        assert!(
            (stats.var[j] - var).abs() < 1e-5,
            "{} vs {var}",
            stats.var[j]
        );
    }
}

#[test]
fn rewards_are_scaled_by_the_discounted_returns_spread_restarting_at_episode_ends() {
    use cinder::agent::normalize::{Normalizer, RunningMeanStd};
    let mut normalizer = Normalizer::new(false, true, 3, 1, 0.9, (10.0, 10.0)).unwrap();
    let rewards = [1.0, -2.0, 0.5, 3.0, 1.5];
    let dones = [false, true, false, false, true];
    let (mut g, mut seen, mut reference) = (0.0, Vec::new(), RunningMeanStd::new(1));
    for (&r, &done) in rewards.iter().zip(&dones) {
        let scaled = normalizer.scale_rewards(&[r], &[done])[0];
        g = 0.9 * g + r;
        seen.push(g);
        reference.update(&[g]);
        let expected = (r / (reference.var[0] + 1e-8).sqrt()).clamp(-10.0, 10.0);
        assert!((scaled - expected).abs() < 1e-12, "{scaled} vs {expected}");
        if done {
            g = 0.0;
        }
    }
    assert_eq!(
        normalizer.discounted,
        vec![0.0],
        "the return restarts after the end"
    );
    assert_eq!(seen.len(), 5);
}

#[test]
fn normalisation_is_saved_in_the_checkpoint_and_frozen_when_evaluating() {
    let mut env = make("Pendulum-v1").unwrap();
    let config = PpoConfig {
        n_envs: 2,
        n_steps: 64,
        batch_size: 64,
        n_epochs: 2,
        normalize_observations: true,
        normalize_rewards: true,
        ..PpoConfig::default()
    };
    let mut agent = Ppo::new(config, env.as_ref(), &device()).unwrap();
    agent.learn(env.as_mut(), 512).unwrap();
    let trained = agent.core().normalizer.clone().unwrap();
    let stats = trained.observations.as_ref().unwrap();
    assert!(
        stats.count > 500.0,
        "every explored observation counted: {}",
        stats.count
    );
    assert!(stats.var.iter().all(|&v| v != 1.0), "the statistics moved");
    // Acting (what an evaluation does) leaves them as they are.
    evaluate(&mut agent, env.as_mut(), 2, 0, true).unwrap();
    assert_eq!(agent.core().normalizer.as_ref(), Some(&trained));
    let path = std::env::temp_dir().join(format!(
        "cinder-ppo-norm-{}.safetensors",
        std::process::id()
    ));
    agent.save(&path).unwrap();
    let mut loaded = Ppo::load(&path, &device()).unwrap();
    assert_eq!(
        loaded.core().normalizer.as_ref(),
        Some(&trained),
        "bit-identical statistics"
    );
    let probe = [0.3, -0.9, 4.0];
    assert_eq!(
        loaded.act(&probe, true).unwrap(),
        agent.act(&probe, true).unwrap()
    );
    assert_eq!(
        loaded.state_value(&probe).unwrap(),
        agent.state_value(&probe).unwrap()
    );
    std::fs::remove_file(&path).ok();
}

/// Four actions, a random non-empty subset valid at each step (shown as the observation); the
/// reward is 1 for the highest valid action. An invalid action is an error: a run that ever
/// sends one fails.
struct MaskedChoice {
    rng: Xoshiro256PlusPlus,
    valid: [bool; 4],
    t: usize,
    observation_space: cinder::env::Space,
    action_space: cinder::env::Space,
}

impl MaskedChoice {
    fn new() -> Self {
        Self {
            rng: Xoshiro256PlusPlus::seed_from_u64(0),
            valid: [true; 4],
            t: 0,
            observation_space: cinder::env::Space::bounded(vec![0.0; 4], vec![1.0; 4]),
            action_space: cinder::env::Space::Discrete(4),
        }
    }

    fn draw(&mut self) -> Vec<f32> {
        loop {
            for v in &mut self.valid {
                *v = self.rng.random::<f64>() < 0.5;
            }
            if self.valid.contains(&true) {
                return self.valid.iter().map(|&v| f32::from(u8::from(v))).collect();
            }
        }
    }
}

impl cinder::env::Env for MaskedChoice {
    fn spec(&self) -> cinder::env::EnvSpec {
        cinder::env::EnvSpec::new("MaskedChoice")
    }
    fn observation_space(&self) -> &cinder::env::Space {
        &self.observation_space
    }
    fn action_space(&self) -> &cinder::env::Space {
        &self.action_space
    }
    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        if let Some(seed) = seed {
            self.rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        }
        self.t = 0;
        self.draw()
    }
    fn step(&mut self, action: &Action) -> Result<cinder::env::Step, cinder::env::EnvError> {
        let Action::Discrete(a) = *action else {
            unreachable!()
        };
        if !self.valid[a] {
            return Err(cinder::env::EnvError::InvalidArgument {
                env: "MaskedChoice".into(),
                message: format!("action {a} is masked out"),
            });
        }
        let best = (0..4).rev().find(|&i| self.valid[i]).unwrap();
        self.t += 1;
        let observation = self.draw();
        Ok(cinder::env::Step {
            observation,
            reward: f64::from(u8::from(a == best)),
            terminated: false,
            truncated: self.t == 20,
        })
    }
    fn action_mask(&self) -> Option<Vec<bool>> {
        Some(self.valid.to_vec())
    }
}

fn masked_run(use_action_masks: bool, steps: u64) -> cinder::Result<cinder::train::TrainReport> {
    let config = PpoConfig {
        n_envs: 4,
        n_steps: 64,
        batch_size: 64,
        n_epochs: 4,
        learning_rate: 1e-3,
        use_action_masks,
        ..PpoConfig::default()
    };
    let mut eval_env = MaskedChoice::new();
    let mut agent = Ppo::new(config, &eval_env, &device())?;
    let mut copies = cinder::env::VecEnv::new(
        (0..4)
            .map(|_| Box::new(MaskedChoice::new()) as Box<dyn cinder::env::Env>)
            .collect(),
    )?;
    let train = cinder::train::TrainConfig {
        total_steps: steps,
        eval_freq: 0,
        eval_episodes: 10,
        ..cinder::train::TrainConfig::default()
    };
    cinder::train::Trainer::new(train)
        .eval_env(&mut eval_env)
        .run_vec(&mut agent, &mut copies)
}

#[test]
fn masked_ppo_never_samples_an_invalid_action_and_learns_among_the_valid_ones() {
    // Training and the final evaluation would fail at the first invalid action.
    let report = masked_run(true, 12_000).unwrap();
    let eval = report.final_eval.unwrap();
    // Uniform among the valid actions scores about 10 of 20; the best valid action 20.
    assert!(eval.mean >= 17.0, "{}", eval.mean);
    // Without the masks the same run sends an invalid action.
    let err = masked_run(false, 2_000).err().unwrap();
    assert!(err.to_string().contains("masked out"), "{err}");
}

#[test]
fn a_mask_with_no_valid_action_or_of_the_wrong_size_is_refused() {
    let env = MaskedChoice::new();
    let mut agent = Ppo::new(
        PpoConfig {
            n_envs: 2,
            ..PpoConfig::default()
        },
        &env,
        &device(),
    )
    .unwrap();
    let obs = [1.0f32, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0];
    agent
        .set_action_masks(Some(&[
            true, false, false, false, false, false, false, false,
        ]))
        .unwrap();
    let err = agent.explore_batch(&obs).err().unwrap();
    assert!(err.to_string().contains("allows no action"), "{err}");
    agent.set_action_masks(Some(&[true, false, false])).unwrap();
    let err = agent.explore_batch(&obs).err().unwrap();
    assert!(
        matches!(
            err,
            Error::BatchShape {
                expected: 8,
                got: 3,
                ..
            }
        ),
        "{err}"
    );
    // A valid mask is obeyed by acting too.
    agent
        .set_action_masks(Some(&[false, false, true, false]))
        .unwrap();
    assert_eq!(agent.act(&obs[..4], true).unwrap(), Action::Discrete(2));
}
