//! Resuming: a run interrupted at step k (stopped at a checkpoint, or crashed between two) and
//! resumed gives bit-identical metrics and final weights to the run that was never
//! interrupted, when the replay buffer is saved.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use cinder::Error;
use cinder::agent::{self, Agent};
use cinder::config::Backend;
use cinder::env::{self, Action, Env, EnvError, EnvSpec, Space, Step};
use cinder::train::{TrainConfig, Trainer};

fn tmp(name: &str) -> PathBuf {
    // A number per call: cases of one algorithm and env run in parallel threads.
    static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let call = CALLS.fetch_add(1, Ordering::SeqCst);
    let d = std::env::temp_dir().join(format!(
        "cinder-resume-{name}-{}-{call}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// What to do to the run at one of its env steps.
#[derive(Clone)]
enum Interruption {
    /// Set the stop flag (as Ctrl-C does): the loop checkpoints and returns `Interrupted`.
    Stop(u64, Arc<AtomicBool>),
    /// Fail the step (as a crash would): nothing more is written.
    Crash(u64),
}

/// Wraps an env and interrupts the run at a chosen step.
struct Interrupting {
    inner: Box<dyn Env>,
    steps: u64,
    when: Interruption,
}

impl Env for Interrupting {
    fn spec(&self) -> EnvSpec {
        self.inner.spec()
    }
    fn observation_space(&self) -> &Space {
        self.inner.observation_space()
    }
    fn action_space(&self) -> &Space {
        self.inner.action_space()
    }
    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        self.inner.reset(seed)
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        self.steps += 1;
        match &self.when {
            Interruption::Stop(at, flag) if *at == self.steps => flag.store(true, Ordering::SeqCst),
            Interruption::Crash(at) if *at == self.steps => {
                return Err(EnvError::InvalidArgument {
                    env: "test".into(),
                    message: "simulated crash".into(),
                });
            }
            _ => {}
        }
        self.inner.step(action)
    }
}

struct Case {
    algo: &'static str,
    env: &'static str,
    window: Option<usize>,
    agent: &'static str,
}

fn build(case: &Case) -> (Box<dyn Agent>, Box<dyn Env>) {
    let mut environment = env::make(case.env).unwrap();
    if let Some(len) = case.window {
        environment = Box::new(env::wrappers::HistoryWindow::new(environment, len).unwrap());
    }
    let table: toml::Table = toml::from_str(case.agent).unwrap();
    let agent = agent::build(
        case.algo,
        &table,
        Some(3),
        environment.as_ref(),
        &Backend::Flex.device(),
    )
    .unwrap();
    (agent, environment)
}

fn train_config(steps: u64, save_replay: bool) -> TrainConfig {
    TrainConfig {
        total_steps: steps,
        eval_freq: 150,
        eval_episodes: 2,
        checkpoint_freq: 200,
        save_replay,
        ..TrainConfig::default()
    }
}

/// metrics.csv without its wall-clock columns.
fn learning_metrics(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    // Wall-clock columns (POWR also reports its refit's seconds as a loss).
    let skip: Vec<usize> = ["time_s", "steps_per_s", "loss_refit_s"]
        .iter()
        .filter_map(|c| header.iter().position(|h| h == c))
        .collect();
    text.lines()
        .map(|line| {
            line.split(',')
                .enumerate()
                .filter(|(i, _)| !skip.contains(i))
                .map(|(_, f)| f)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

fn check_resume_is_exact(case: &Case, steps: u64) {
    let whole = tmp(&format!("{}-whole", case.algo));
    let (mut agent, mut environment) = build(case);
    Trainer::new(train_config(steps, true))
        .run_dir(&whole)
        .run(agent.as_mut(), environment.as_mut())
        .unwrap();
    let reference = learning_metrics(&whole);
    let reference_weights = crate::common::checkpoint_tensors(&whole.join("model.safetensors"));
    #[cfg(unix)]
    {
        // The streamed checkpoint files get the permissions of every other file of the run.
        use std::os::unix::fs::PermissionsExt;
        let mode = |path: &Path| std::fs::metadata(path).unwrap().permissions().mode();
        let latest = cinder::train::resume::latest_checkpoint(&whole)
            .unwrap()
            .unwrap();
        for file in ["state.safetensors", "replay.safetensors"] {
            assert_eq!(
                mode(&whole.join(&latest.dir).join(file)),
                mode(&whole.join("model.safetensors")),
                "{file}"
            );
        }
    }

    let flag = Arc::new(AtomicBool::new(false));
    for (label, when) in [
        ("stop", Interruption::Stop(400, Arc::clone(&flag))),
        ("crash", Interruption::Crash(301)),
    ] {
        flag.store(false, Ordering::SeqCst);
        let dir = tmp(&format!("{}-{label}", case.algo));
        let (mut agent, environment) = build(case);
        let mut interrupting = Interrupting {
            inner: environment,
            steps: 0,
            when,
        };
        let outcome = Trainer::new(train_config(steps, true))
            .run_dir(&dir)
            .stop_flag(Arc::clone(&flag))
            .run(agent.as_mut(), &mut interrupting);
        // The wrapped env is copy 0 of the agent's copies: its step 400 is the loop's 400 · n.
        let copies = agent.num_envs() as u64;
        match (label, outcome) {
            ("stop", Err(Error::Interrupted { step, .. })) => assert_eq!(step, 400 * copies),
            ("crash", Err(Error::Env(_))) => {}
            (_, other) => panic!(
                "{}: unexpected outcome {:?}",
                case.algo,
                other.map(|r| r.steps)
            ),
        }
        // A fresh process would build the agent and env anew from the run's settings.
        let (mut agent, mut environment) = build(case);
        Trainer::new(train_config(steps, true))
            .run_dir(&dir)
            .resume(agent.as_mut(), environment.as_mut())
            .unwrap();
        assert_eq!(
            learning_metrics(&dir),
            reference,
            "{} ({label}): metrics differ after resuming",
            case.algo
        );
        assert!(
            crate::common::checkpoint_tensors(&dir.join("model.safetensors")) == reference_weights,
            "{} ({label}): final weights differ after resuming",
            case.algo
        );
        // A finished run has nothing left to resume.
        let (mut agent, mut environment) = build(case);
        let err = Trainer::new(train_config(steps, true))
            .run_dir(&dir)
            .resume(agent.as_mut(), environment.as_mut())
            .err()
            .unwrap();
        assert!(err.to_string().contains("finished"), "{err}");
    }
}

#[test]
fn ppo_on_four_env_copies_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "ppo",
            env: "CartPole-v1",
            window: None,
            agent: "n_envs = 4\nn_steps = 48\nbatch_size = 64\nn_epochs = 3\n\
                    policy_arch = [16]\nvalue_arch = [16]\nlearning_rate_schedule = \"linear\"",
        },
        2400,
    );
}

#[test]
fn ppo_with_a_gaussian_policy_and_normalisation_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "ppo",
            env: "Pendulum-v1",
            window: None,
            agent: "n_envs = 2\nn_steps = 100\nbatch_size = 50\nn_epochs = 2\n\
                    policy_arch = [16]\nvalue_arch = [16]\nclip_range_vf = 0.2\n\
                    normalize_observations = true\nnormalize_rewards = true",
        },
        1200,
    );
}

#[test]
fn a2c_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "a2c",
            env: "CartPole-v1",
            window: None,
            agent: "n_envs = 2\npolicy_arch = [16]\nvalue_arch = [16]",
        },
        1200,
    );
}

#[test]
fn dqn_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "dqn",
            env: "CartPole-v1",
            window: None,
            agent: "learning_starts = 100\ntrain_freq = 4\ngradient_steps = 2\nbatch_size = 16\n\
                    target_update_interval = 50\nnet_arch = [16, 16]\nexploration_fraction = 0.5",
        },
        600,
    );
}

#[test]
fn dqn_with_a_gru_over_windows_stored_token_by_token_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "dqn",
            env: "RepeatPreviousEasy-v0",
            window: Some(5),
            agent: "learning_starts = 100\ntrain_freq = 4\ngradient_steps = 2\nbatch_size = 16\n\
                    net_arch = [16]\nrecurrent = { window_len = 5, hidden = 8 }",
        },
        600,
    );
}

#[test]
fn td3_on_a_frame_stack_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "td3",
            env: "PendulumNoVel-v1",
            window: Some(3),
            agent: "learning_starts = 100\nbatch_size = 16\nactor_arch = [16]\n\
                    critic_arch = [16]\naction_noise = { kind = \"gaussian\", sigma = 0.1 }",
        },
        600,
    );
}

#[test]
fn td3_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "td3",
            env: "Pendulum-v1",
            window: None,
            agent: "learning_starts = 100\nbatch_size = 16\nactor_arch = [16]\n\
                    critic_arch = [16]\naction_noise = { kind = \"gaussian\", sigma = 0.1 }",
        },
        600,
    );
}

#[test]
fn ddpg_with_ou_noise_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "ddpg",
            env: "MountainCarContinuous-v0",
            window: None,
            agent: "learning_starts = 100\nbatch_size = 16\nactor_arch = [16]\n\
                    critic_arch = [16]\naction_noise = { kind = \"ornstein_uhlenbeck\", sigma = 0.5 }",
        },
        600,
    );
}

#[test]
fn sac_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "sac",
            env: "Pendulum-v1",
            window: None,
            agent: "learning_starts = 100\nbatch_size = 16\nactor_arch = [16]\ncritic_arch = [16]",
        },
        600,
    );
}

#[test]
fn diffsr_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "diffsr",
            env: "Pendulum-v1",
            window: None,
            agent: concat!(small_diffsr!(), "learning_starts = 100"),
        },
        600,
    );
}

const BILINEAR_SMALL: &str = concat!(small_bilinear!(), "learning_starts = 100");

#[test]
fn ctrlsr_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "ctrlsr",
            env: "Pendulum-v1",
            window: None,
            agent: BILINEAR_SMALL,
        },
        600,
    );
}

#[test]
fn spede_with_thompson_sampling_and_the_bonus_resumes_bit_identically() {
    // Interrupted mid-episode: the posterior draw and Λ must come back as they were.
    check_resume_is_exact(
        &Case {
            algo: "spede",
            env: "Pendulum-v1",
            window: None,
            agent: concat!(
                small_spede!(),
                "learning_starts = 100\nucb = { alpha = 0.5, refresh = 50, rebuild_every = 100 }"
            ),
        },
        600,
    );
}

#[test]
fn speder_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "speder",
            env: "Pendulum-v1",
            window: None,
            agent: BILINEAR_SMALL,
        },
        600,
    );
}

#[test]
fn mulvrep_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "mulvrep",
            env: "PendulumNoVel-v1",
            window: Some(3),
            agent: concat!(small_mulvrep!(), "window_len = 3\nlearning_starts = 100"),
        },
        600,
    );
}

/// The warm-up outlasts the first checkpoint (200 steps), so the bonus's counts of stored
/// steps not yet in `Σ` must come back with it.
#[test]
fn lvrep_with_the_ucb_bonus_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "mulvrep",
            env: "Pendulum-v1",
            window: Some(1),
            agent: concat!(
                small_mulvrep!(),
                "window_len = 1\nlearning_starts = 250\n\
                 ucb = { alpha = 0.5, refresh = 50, rebuild_every = 100 }"
            ),
        },
        600,
    );
}

#[test]
fn reinforce_with_a_baseline_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "reinforce",
            env: "CartPole-v1",
            window: None,
            agent: "episodes_per_update = 2\nbaseline = true\npolicy_arch = [16]\n\
                    value_arch = [16]",
        },
        600,
    );
}

#[test]
fn powr_with_a_dirac_kernel_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "powr",
            env: "FrozenLakeDeterministic-v1",
            window: None,
            agent: "kernel = \"dirac\"\nwarmup_episodes = 5\nepisodes_per_refit = 5",
        },
        600,
    );
}

#[test]
fn powr_with_a_gaussian_kernel_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "powr",
            env: "MountainCar-v0",
            window: None,
            agent: "kernel = \"gaussian\"\nbandwidths = [0.1, 0.01]\nlandmarks = 200\n\
                    eigen_cap = 100\nwarmup_episodes = 1\nepisodes_per_refit = 1",
        },
        600,
    );
}

#[test]
fn reinforce_with_a_stale_actor_and_v_trace_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "reinforce",
            env: "CartPole-v1",
            window: None,
            agent: "episodes_per_update = 2\nbaseline = true\npolicy_arch = [16]\n\
                    value_arch = [16]\npolicy_lag = 2\noff_policy_correction = \"vtrace\"",
        },
        600,
    );
}

#[test]
fn qlearning_resumes_bit_identically() {
    check_resume_is_exact(
        &Case {
            algo: "qlearning",
            env: "FrozenLake-v1",
            window: None,
            agent: "",
        },
        600,
    );
}

#[test]
fn resuming_without_the_replay_buffer_refills_it_and_still_learns() {
    // DQN on CartPole with the zoo preset for 12k steps, stopped at 6k without its buffer.
    let preset = cinder::config::Preset::embedded("dqn", "CartPole-v1").unwrap();
    let config = |save_replay| TrainConfig {
        total_steps: 12_000,
        eval_freq: 6_000,
        eval_episodes: 5,
        checkpoint_freq: 3_000,
        save_replay,
        ..TrainConfig::default()
    };
    let dir = tmp("dqn-noreplay");
    let flag = Arc::new(AtomicBool::new(false));
    let make = || {
        let e = env::make("CartPole-v1").unwrap();
        let a = agent::build(
            "dqn",
            &preset.agent,
            Some(0),
            e.as_ref(),
            &Backend::Flex.device(),
        )
        .unwrap();
        (a, e)
    };
    let (mut a, e) = make();
    let mut interrupting = Interrupting {
        inner: e,
        steps: 0,
        when: Interruption::Stop(6_000, Arc::clone(&flag)),
    };
    let out = Trainer::new(config(false))
        .run_dir(&dir)
        .stop_flag(flag)
        .run(a.as_mut(), &mut interrupting);
    assert!(matches!(out, Err(Error::Interrupted { step: 6000, .. })));
    assert!(!dir.join("resume-6000").join("replay.safetensors").exists());
    let (mut a, mut e) = make();
    let report = Trainer::new(config(false))
        .run_dir(&dir)
        .resume(a.as_mut(), e.as_mut())
        .unwrap();
    let eval = report.final_eval.unwrap();
    // A random CartPole policy scores about 22.
    assert!(eval.mean > 100.0, "resumed DQN scored {}", eval.mean);
}

#[test]
fn resume_refuses_another_algorithm_and_a_run_without_checkpoint() {
    let case = Case {
        algo: "dqn",
        env: "CartPole-v1",
        window: None,
        agent: "learning_starts = 50\nnet_arch = [8]",
    };
    let dir = tmp("refuse");
    let (mut agent, environment) = build(&case);
    let err = Trainer::new(train_config(300, false))
        .run_dir(&dir)
        .resume(
            agent.as_mut(),
            &mut cinder::env::make("CartPole-v1").unwrap(),
        )
        .err()
        .unwrap();
    assert!(err.to_string().contains("no checkpoint"), "{err}");
    let flag = Arc::new(AtomicBool::new(false));
    let mut interrupting = Interrupting {
        inner: environment,
        steps: 0,
        when: Interruption::Stop(250, Arc::clone(&flag)),
    };
    let stopped = Trainer::new(train_config(300, false))
        .run_dir(&dir)
        .stop_flag(flag)
        .run(agent.as_mut(), &mut interrupting);
    assert!(matches!(stopped, Err(Error::Interrupted { step: 250, .. })));
    let other = Case {
        algo: "random",
        agent: "",
        ..case
    };
    let (mut agent, mut environment) = build(&other);
    let err = Trainer::new(train_config(300, false))
        .run_dir(&dir)
        .resume(agent.as_mut(), environment.as_mut())
        .err()
        .unwrap();
    assert!(err.to_string().contains("`dqn` run"), "{err}");
}

#[test]
fn a_metrics_file_changed_since_the_checkpoint_is_refused_on_resume() {
    let case = Case {
        algo: "qlearning",
        env: "FrozenLake-v1",
        window: None,
        agent: "",
    };
    type Edit = fn(&str) -> String;
    let edits: [(&str, Edit); 3] = [
        ("crlf", |t| t.replace('\n', "\r\n")),
        // A row before the checkpoint, same length, one separator changed.
        ("torn", |t| {
            let mut lines: Vec<String> = t.lines().map(str::to_string).collect();
            lines[1] = lines[1].replacen(',', ";", 1);
            lines.join("\n") + "\n"
        }),
        ("header", |t| t.replacen("kind,step", "kind;step", 1)),
    ];
    for (label, edit) in edits {
        let dir = tmp(&format!("metrics-{label}"));
        let (mut agent, environment) = build(&case);
        let mut crashing = Interrupting {
            inner: environment,
            steps: 0,
            when: Interruption::Crash(450),
        };
        let crashed = Trainer::new(train_config(600, true))
            .run_dir(&dir)
            .run(agent.as_mut(), &mut crashing);
        assert!(matches!(crashed, Err(Error::Env(_))));
        let metrics = dir.join("metrics.csv");
        let text = std::fs::read_to_string(&metrics).unwrap();
        std::fs::write(&metrics, edit(&text)).unwrap();
        let (mut agent, mut environment) = build(&case);
        let err = Trainer::new(train_config(600, true))
            .run_dir(&dir)
            .resume(agent.as_mut(), environment.as_mut())
            .err()
            .unwrap_or_else(|| panic!("{label}: the resume went on"));
        assert!(
            matches!(err, Error::Resume(_)) && err.to_string().contains("read back"),
            "{label}: {err}"
        );
    }
}
