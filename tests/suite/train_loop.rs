//! The shared training loop: metrics, evaluation rows, checkpoints, and stopping on a
//! non-finite loss.

use cinder::Error;
use cinder::agent::{Agent, RandomAgent, RandomConfig};
use cinder::config::Backend;
use cinder::env::{Action, Env, EnvError, EnvSpec, Space, Step, make};
use cinder::train::{Learn, MetricsTable, TrainConfig, Trainer, evaluate};

/// A one-step env whose reward, 10³⁰, is finite in f32 but whose square is not: a value-based
/// learner's squared TD loss overflows to infinity on every update. (A NaN reward itself is
/// refused by the loop before any agent sees it: tests/suite/bad_input.rs.)
struct OverflowingReward {
    obs_space: Space,
    act_space: Space,
}

impl Env for OverflowingReward {
    fn spec(&self) -> EnvSpec {
        EnvSpec::new("OverflowingReward-v0")
    }
    fn observation_space(&self) -> &Space {
        &self.obs_space
    }
    fn action_space(&self) -> &Space {
        &self.act_space
    }
    fn reset(&mut self, _seed: Option<u64>) -> Vec<f32> {
        vec![0.0, 0.0]
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        self.act_space.validate(action)?;
        Ok(Step {
            observation: vec![0.0, 0.0],
            reward: 1e30,
            terminated: true,
            truncated: false,
        })
    }
}

#[test]
fn a_non_finite_loss_stops_training_and_names_the_loss() {
    let mut env = OverflowingReward {
        obs_space: Space::symmetric(&[1.0, 1.0]),
        act_space: Space::Discrete(2),
    };
    let config = cinder::agent::DqnConfig {
        learning_starts: 10,
        train_freq: 1,
        batch_size: 4,
        net_arch: vec![8],
        loss: cinder::agent::dqn::TdLoss::Mse,
        ..Default::default()
    };
    let mut agent = cinder::agent::Dqn::new(config, &env, &Backend::Flex.device()).unwrap();
    match agent.learn(&mut env, 100) {
        Err(Error::NonFiniteLoss { name, step, .. }) => {
            assert_eq!(name, "td");
            assert_eq!(step, 11, "the first update, right after learning_starts");
        }
        other => panic!("expected NonFiniteLoss, got {:?}", other.map(|r| r.steps)),
    }
}

#[test]
fn metrics_and_checkpoints_land_in_the_run_directory() {
    let dir = std::env::temp_dir().join(format!("cinder-loop-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut env = make("CartPole-v1").unwrap();
    let mut agent = RandomAgent::new(RandomConfig { seed: 2 }, env.as_ref()).unwrap();
    let config = TrainConfig {
        total_steps: 3000,
        eval_freq: 1000,
        eval_episodes: 3,
        ..TrainConfig::default()
    };
    let report = Trainer::new(config)
        .run_dir(&dir)
        .run(&mut agent, env.as_mut())
        .unwrap();
    assert_eq!(report.steps, 3000);
    let table = MetricsTable::read(&dir.join("metrics.csv")).unwrap();
    let evals = table.series("eval");
    assert_eq!(
        evals.iter().map(|e| e.0).collect::<Vec<_>>(),
        vec![1000, 2000, 3000]
    );
    let train = table.series("train");
    assert_eq!(train.len() as u64, report.episodes);
    // Training episodes of the random policy last 10-100 steps and sum to the steps taken.
    let lengths: f64 = train.iter().map(|t| t.1).sum();
    assert!(train.iter().all(|t| (8.0..=200.0).contains(&t.1)));
    assert!(lengths <= 3000.0 && lengths > 2800.0, "{lengths}");
    assert!(dir.join("model.safetensors").exists() && dir.join("best.safetensors").exists());
    assert_eq!(report.final_eval.unwrap().returns.len(), 3);
    assert_eq!(agent.steps_trained(), 3000);
}

#[test]
fn evaluation_is_seeded_per_episode() {
    let mut env = make("CartPole-v1").unwrap();
    let mut a = RandomAgent::new(RandomConfig { seed: 1 }, env.as_ref()).unwrap();
    let mut b = RandomAgent::new(RandomConfig { seed: 1 }, env.as_ref()).unwrap();
    let ra = evaluate(&mut a, env.as_mut(), 5, 40, true).unwrap();
    let rb = evaluate(&mut b, env.as_mut(), 5, 40, true).unwrap();
    assert_eq!(ra, rb);
    let n = ra.returns.len() as f64;
    let mean = ra.returns.iter().sum::<f64>() / n;
    let std = (ra.returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
    assert!((ra.mean - mean).abs() < 1e-12 && (ra.std - std).abs() < 1e-12);
    assert_eq!(
        ra.lengths.iter().map(|&l| l as f64).collect::<Vec<_>>(),
        ra.returns
    );
}

#[test]
fn on_nan_continue_skips_the_non_finite_updates_and_counts_them() {
    let mut env = OverflowingReward {
        obs_space: Space::symmetric(&[1.0, 1.0]),
        act_space: Space::Discrete(2),
    };
    let config = cinder::agent::DqnConfig {
        learning_starts: 10,
        train_freq: 1,
        batch_size: 4,
        net_arch: vec![8],
        loss: cinder::agent::dqn::TdLoss::Mse,
        ..Default::default()
    };
    let device = Backend::Flex.device();
    let mut agent = cinder::agent::Dqn::new(config.clone(), &env, &device).unwrap();
    let untouched = cinder::agent::Dqn::new(config, &env, &device).unwrap();
    let train = TrainConfig {
        total_steps: 100,
        on_nan: cinder::train::OnNan::Continue,
        ..TrainConfig::default()
    };
    let report = Trainer::new(train).run(&mut agent, &mut env).unwrap();
    // One gradient step per env step after the first 10; every one has an infinite loss.
    assert_eq!(report.skipped_updates, 90);
    let obs = [0.1, -0.2];
    let q = agent.q_values(&obs).unwrap();
    assert!(q.iter().all(|v| v.is_finite()), "{q:?}");
    assert_eq!(
        q,
        untouched.q_values(&obs).unwrap(),
        "a skipped update moved the network"
    );
}

#[test]
fn a_non_finite_loss_writes_diverged_safetensors_for_inspection() {
    let dir = std::env::temp_dir().join(format!("cinder-diverged-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut env = OverflowingReward {
        obs_space: Space::symmetric(&[1.0, 1.0]),
        act_space: Space::Discrete(2),
    };
    let config = cinder::agent::DqnConfig {
        learning_starts: 10,
        train_freq: 1,
        batch_size: 4,
        net_arch: vec![8],
        loss: cinder::agent::dqn::TdLoss::Mse,
        ..Default::default()
    };
    let mut agent = cinder::agent::Dqn::new(config, &env, &Backend::Flex.device()).unwrap();
    let out = Trainer::new(TrainConfig::steps(100))
        .run_dir(&dir)
        .run(&mut agent, &mut env);
    assert!(matches!(out, Err(Error::NonFiniteLoss { step: 11, .. })));
    let bytes = std::fs::read(dir.join("diverged.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert!(st.names().iter().any(|n| n.starts_with("q_net.layers")));
    assert!(!dir.join("model.safetensors").exists());
}

/// DQN that reports a non-finite parameter from env step `from` on (as if an update had
/// written NaN weights with a finite loss).
struct BrokenAfter {
    inner: cinder::agent::Dqn,
    from: u64,
}

impl Agent for BrokenAfter {
    fn info(&self) -> &cinder::agent::AgentInfo {
        self.inner.info()
    }
    fn act(&mut self, observation: &[f32], deterministic: bool) -> cinder::Result<Action> {
        self.inner.act(observation, deterministic)
    }
    fn observe(
        &mut self,
        experience: &cinder::agent::Experience<'_>,
    ) -> cinder::Result<Vec<cinder::agent::Loss>> {
        self.inner.observe(experience)
    }
    fn loss_names(&self) -> Vec<&'static str> {
        self.inner.loss_names()
    }
    fn write_checkpoint(
        &self,
        path: &std::path::Path,
        layout: cinder::checkpoint::Layout,
    ) -> cinder::Result<()> {
        self.inner.write_checkpoint(path, layout)
    }
    fn save_training_state(&self, state: &mut cinder::train::TrainingState) -> cinder::Result<()> {
        self.inner.save_training_state(state)
    }
    fn non_finite_parameter(&self) -> Option<String> {
        (self.inner.steps_trained() >= self.from).then(|| "q_net.layers.0.weight".to_string())
    }
}

#[test]
fn a_non_finite_parameter_stops_before_the_next_checkpoint_and_keeps_the_last_good_one() {
    let dir = std::env::temp_dir().join(format!("cinder-broken-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut env = make("CartPole-v1").unwrap();
    let config = cinder::agent::DqnConfig {
        learning_starts: 100,
        net_arch: vec![8],
        ..Default::default()
    };
    let inner = cinder::agent::Dqn::new(config, env.as_ref(), &Backend::Flex.device()).unwrap();
    let mut agent = BrokenAfter { inner, from: 2_500 };
    let out = Trainer::new(TrainConfig {
        total_steps: 10_000,
        checkpoint_freq: 2_000,
        ..TrainConfig::default()
    })
    .run_dir(&dir)
    .run(&mut agent, env.as_mut());
    // Found at the first check after step 2,500: the periodic one at step 3,000.
    match out {
        Err(Error::NonFiniteParameter { name, step }) => {
            assert_eq!(name, "q_net.layers.0.weight");
            assert_eq!(step, 3_000);
        }
        other => panic!(
            "expected NonFiniteParameter, got {:?}",
            other.map(|r| r.steps)
        ),
    }
    assert!(dir.join("diverged.safetensors").exists());
    let latest = cinder::train::resume::latest_checkpoint(&dir)
        .unwrap()
        .unwrap();
    assert_eq!(
        latest.step, 2_000,
        "the last good checkpoint stays the latest"
    );
    assert!(!dir.join("model.safetensors").exists());
}

/// A process killed between an atomic write and its rename leaves `.<name>.<pid>.tmp`; the
/// next run in the directory (which holds its lock, so no one else writes there) removes them,
/// in the run directory and in its checkpoint directories. A second trainer on a directory
/// whose lock is held is refused.
#[test]
fn stale_temporaries_are_removed_and_a_locked_directory_is_refused() {
    let dir = std::env::temp_dir().join(format!("cinder-stale-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("resume-5")).unwrap();
    let stale = [
        dir.join(".model.safetensors.999999.tmp"),
        dir.join("resume-5/.state.safetensors.999999.tmp"),
    ];
    for path in &stale {
        std::fs::write(path, b"half a file").unwrap();
    }
    let keep = dir.join("notes.tmp");
    std::fs::write(&keep, b"the user's").unwrap();
    let mut env = make("CartPole-v1").unwrap();
    let mut agent = RandomAgent::new(RandomConfig { seed: 0 }, env.as_ref()).unwrap();
    let run = |agent: &mut RandomAgent, env: &mut dyn Env| {
        Trainer::new(TrainConfig::steps(50))
            .run_dir(&dir)
            .run(agent, env)
    };
    {
        let _held = cinder::train::resume::RunLock::acquire(&dir).unwrap();
        assert!(matches!(
            run(&mut agent, env.as_mut()),
            Err(Error::RunLocked { .. })
        ));
    }
    run(&mut agent, env.as_mut()).unwrap();
    for path in &stale {
        assert!(!path.exists(), "{} is still there", path.display());
    }
    assert!(
        keep.exists(),
        "a file that is not an atomic write's temporary was removed"
    );
}
