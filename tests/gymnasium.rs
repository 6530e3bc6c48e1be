//! The Gymnasium bridge (feature `gymnasium`): cinder's classic-control ports against the real
//! Gymnasium envs step by step, space conversions, and bad input. Needs Python with
//! `gymnasium[mujoco]==1.4.*` in the active virtualenv (.ci/run makes one).
#![cfg(feature = "gymnasium")]

use std::path::{Path, PathBuf};
use std::process::Command;

use cinder::env::gymnasium::{self, GymEnv};
use cinder::env::{Action, Env, EnvError, Kwargs, Space, make, make_from_spec};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

mod common;

fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/python")
}

/// A fixture env from tests/fixtures/python/cinder_fixture_envs.py.
fn fixture(name: &str) -> Result<GymEnv, EnvError> {
    gymnasium::prepend_python_path(&fixture_dir()).unwrap();
    gymnasium::make(
        &format!("cinder_fixture_envs:{name}-v0"),
        &Kwargs::new(),
        None,
    )
}

/// Runs `episodes` full episodes of the native env and of `gym:<id>` on the same seeds and
/// random actions, the native one set to the Gymnasium one's initial `unwrapped.state`, and
/// returns the steps compared.
fn assert_same_as_native(id: &str, episodes: u64) -> usize {
    let mut gym = gymnasium::make(id, &Kwargs::new(), None).unwrap();
    let mut native = make(id).unwrap();
    assert_eq!(gym.observation_space(), native.observation_space(), "{id}");
    assert_eq!(gym.action_space(), native.action_space(), "{id}");
    assert_eq!(
        gym.spec().max_episode_steps,
        native.spec().max_episode_steps
    );
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
    let mut compared = 0;
    for seed in 0..episodes {
        let gym_obs = gym.try_reset(Some(seed)).unwrap();
        native.reset(Some(seed));
        let state = gym.unwrapped_attribute("state").unwrap();
        let native_obs = native.set_state(&state).unwrap();
        assert_close(id, compared, &gym_obs, &native_obs);
        loop {
            let action = native.action_space().sample(&mut rng);
            let a = gym.step(&action).unwrap();
            let b = native.step(&action).unwrap();
            assert_close(id, compared, &a.observation, &b.observation);
            assert!(
                (a.reward - b.reward).abs() <= 1e-6,
                "{id} step {compared}: reward {} vs {}",
                a.reward,
                b.reward
            );
            assert_eq!(
                (a.terminated, a.truncated),
                (b.terminated, b.truncated),
                "{id} step {compared}"
            );
            compared += 1;
            if a.done() {
                break;
            }
        }
    }
    compared
}

fn assert_close(id: &str, step: usize, a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= 1e-6,
            "{id} step {step}: component {i} is {x} in Gymnasium, {y} in cinder"
        );
    }
}

#[test]
fn cartpole_through_the_bridge_is_cinders_cartpole() {
    assert!(assert_same_as_native("CartPole-v1", 20) > 200);
}

#[test]
fn pendulum_through_the_bridge_is_cinders_pendulum() {
    // Every episode ends on the 200-step time limit: truncated, not terminated.
    assert_eq!(assert_same_as_native("Pendulum-v1", 3), 600);
}

#[test]
fn mountain_car_continuous_through_the_bridge_is_cinders() {
    assert!(assert_same_as_native("MountainCarContinuous-v0", 2) >= 1000);
}

#[test]
fn acrobot_through_the_bridge_is_cinders_acrobot() {
    assert!(assert_same_as_native("Acrobot-v1", 2) >= 500);
}

#[test]
fn halfcheetah_has_the_mujoco_spaces_and_steps() {
    let mut env = gymnasium::make("HalfCheetah-v5", &Kwargs::new(), None).unwrap();
    assert_eq!(env.observation_space().flat_dim(), 17);
    assert_eq!(env.action_space().flat_dim(), 6);
    assert_eq!(env.spec().max_episode_steps, Some(1000));
    let first = env.try_reset(Some(3)).unwrap();
    assert_eq!(
        env.try_reset(Some(3)).unwrap(),
        first,
        "reset(seed) is reproducible"
    );
    let step = env.step(&Action::Continuous(vec![0.5; 6])).unwrap();
    assert_eq!(step.observation.len(), 17);
    assert!(step.reward.is_finite() && !step.done());
}

#[test]
fn kwargs_reach_gymnasium_make() {
    let action = Action::Continuous(vec![1.0; 6]);
    let reward = |kwargs: &str| {
        let kwargs: Kwargs = serde_json::from_str(kwargs).unwrap();
        let mut env = gymnasium::make("HalfCheetah-v5", &kwargs, None).unwrap();
        env.try_reset(Some(0)).unwrap();
        env.step(&action).unwrap().reward
    };
    // Control cost is ctrl_cost_weight · |a|² = 0.1 · 6 by default.
    let default = reward("{}");
    let doubled = reward(r#"{"ctrl_cost_weight": 0.2}"#);
    assert!(
        (default - doubled - 0.6).abs() < 1e-6,
        "{default} vs {doubled}"
    );
}

#[test]
fn spec_rebuilds_the_env_with_its_kwargs_mask_and_limit() {
    let kwargs: Kwargs = serde_json::from_str(r#"{"g": 9.81}"#).unwrap();
    let mut spec = cinder::env::EnvSpec::new("gym:Pendulum-v1");
    spec.kwargs = kwargs;
    spec.max_episode_steps = Some(7);
    spec.observation_mask = Some(vec![0, 1]);
    let mut env = make_from_spec(&spec).unwrap();
    assert_eq!(env.spec(), spec, "the spec records what was made");
    assert_eq!(env.observation_space().flat_dim(), 2);
    env.reset(Some(0));
    let mut steps = 0;
    loop {
        steps += 1;
        let step = env.step(&Action::Continuous(vec![0.0])).unwrap();
        assert_eq!(step.observation.len(), 2);
        if step.done() {
            assert!(step.truncated && !step.terminated);
            break;
        }
    }
    assert_eq!(steps, 7);
}

#[test]
fn shaped_float64_boxes_are_flattened_in_row_major_order() {
    let mut env = fixture("Shaped").unwrap();
    match env.observation_space() {
        Space::Box { shape, .. } => assert_eq!(shape, &vec![2, 3]),
        other => panic!("{other}"),
    }
    assert_eq!(env.action_space().flat_dim(), 4);
    let obs = env.try_reset(Some(0)).unwrap();
    assert_eq!(obs, vec![0.0, 0.1, 0.2, 0.3, 0.4, 0.5]);
    let step = env
        .step(&Action::Continuous(vec![1.0, 0.0, 0.0, 0.0]))
        .unwrap();
    assert_eq!(step.reward, 1.0);
    let step = env
        .step(&Action::Continuous(vec![0.0, 0.0, 0.0, 1.0]))
        .unwrap();
    assert_eq!(step.reward, 4.0, "the last component is the (1, 1) entry");
    assert_eq!(step.observation[0], 2.0);
    let step = env.step(&Action::Continuous(vec![0.0; 4])).unwrap();
    assert!(step.terminated);
    assert_eq!(
        env.step(&Action::Continuous(vec![0.0; 4])),
        Err(EnvError::NeedsReset)
    );
}

#[test]
fn discrete_spaces_are_shifted_to_start_at_zero() {
    let mut env = fixture("Shifted").unwrap();
    assert_eq!(env.observation_space(), &Space::Discrete(5));
    assert_eq!(env.action_space(), &Space::Discrete(3));
    assert_eq!(env.try_reset(Some(0)).unwrap(), vec![0.0]);
    // Index 0 is Gymnasium's action -1; index 2 is +1.
    let step = env.step(&Action::Discrete(0)).unwrap();
    assert_eq!((step.observation, step.reward), (vec![0.0], -1.0));
    let step = env.step(&Action::Discrete(2)).unwrap();
    assert_eq!((step.observation, step.reward), (vec![2.0], 1.0));
}

#[test]
fn unsupported_spaces_are_errors_that_name_the_space() {
    match fixture("DictObservation") {
        Err(EnvError::UnsupportedSpace { role, space, .. }) => {
            assert_eq!(role, "observation");
            assert!(space.starts_with("Dict"), "{space}");
        }
        Err(other) => panic!("{other}"),
        Ok(_) => panic!("a Dict observation space was accepted"),
    }
    // Blackjack's observation is a Tuple.
    let error = gymnasium::make("Blackjack-v1", &Kwargs::new(), None)
        .err()
        .unwrap();
    assert!(error.to_string().contains("Tuple"), "{error}");
}

#[test]
fn an_env_without_a_time_limit_is_refused_unless_given_one() {
    match fixture("Unlimited") {
        Err(EnvError::InvalidArgument { message, .. }) => {
            assert!(message.contains("max_episode_steps"), "{message}");
        }
        Err(other) => panic!("{other}"),
        Ok(_) => panic!("an env that may never end was accepted"),
    }
    let mut kwargs = Kwargs::new();
    kwargs.insert("max_episode_steps".into(), serde_json::json!(7));
    gymnasium::prepend_python_path(&fixture_dir()).unwrap();
    let mut env = gymnasium::make("cinder_fixture_envs:Unlimited-v0", &kwargs, None).unwrap();
    env.reset(Some(0));
    let steps = (0..20)
        .take_while(|_| !env.step(&Action::Discrete(0)).unwrap().done())
        .count();
    assert_eq!(steps, 6, "the given limit truncates the seventh step");
}

#[test]
fn python_exceptions_become_typed_errors() {
    let unknown = gymnasium::make("NoSuchEnv-v0", &Kwargs::new(), None)
        .err()
        .unwrap();
    match &unknown {
        EnvError::Python { env, message } => {
            assert_eq!(env, "gym:NoSuchEnv-v0");
            assert!(message.contains("NoSuchEnv"), "{message}");
        }
        other => panic!("{other}"),
    }
    let bad_kwarg: Kwargs = serde_json::from_str(r#"{"no_such_argument": 1}"#).unwrap();
    let error = gymnasium::make("Pendulum-v1", &bad_kwarg, None)
        .err()
        .unwrap();
    assert!(error.to_string().contains("no_such_argument"), "{error}");

    let mut env = fixture("RaisingStep").unwrap();
    env.try_reset(Some(0)).unwrap();
    let error = env.step(&Action::Discrete(0)).unwrap_err();
    assert!(
        error
            .to_string()
            .contains("RuntimeError: the fixture env's step failed"),
        "{error}"
    );

    // reset cannot fail in the trait: its exception comes back from the next step.
    let mut env = fixture("RaisingReset").unwrap();
    assert!(matches!(
        env.try_reset(Some(0)),
        Err(EnvError::Python { .. })
    ));
    assert_eq!(env.reset(Some(0)), vec![0.0]);
    let error = env.step(&Action::Discrete(0)).unwrap_err();
    assert!(
        error
            .to_string()
            .contains("ValueError: the fixture env's reset failed"),
        "{error}"
    );
}

#[test]
fn bad_actions_are_refused_before_python() {
    let mut env = gymnasium::make("Pendulum-v1", &Kwargs::new(), None).unwrap();
    env.try_reset(Some(0)).unwrap();
    assert_eq!(
        env.step(&Action::Continuous(vec![0.0, 0.0])),
        Err(EnvError::ActionShape {
            expected: 1,
            got: 2
        })
    );
    assert!(matches!(
        env.step(&Action::Continuous(vec![f32::NAN])),
        Err(EnvError::NonFiniteAction { .. })
    ));
    assert!(matches!(
        env.step(&Action::Discrete(0)),
        Err(EnvError::ActionKind { .. })
    ));
    // Still usable after the refusals.
    assert!(env.step(&Action::Continuous(vec![0.0])).is_ok());
}

fn cinder() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cinder"))
}

/// Runs `command`, asserts that it succeeded (showing its stderr, after `what`), and returns
/// its stdout.
fn succeed(what: &str, command: &mut Command) -> String {
    let out = command.output().unwrap();
    assert!(
        out.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// `cinder train --algo sac --env ENV --steps STEPS --out OUT`, for more options to be added.
fn train_sac(env: &str, steps: u64, out: &Path) -> Command {
    let mut command = cinder();
    command
        .args([
            "train",
            "--algo",
            "sac",
            "--env",
            env,
            "--steps",
            &steps.to_string(),
        ])
        .arg("--out")
        .arg(out);
    command
}

#[test]
fn cli_trains_on_a_gym_env_and_eval_rebuilds_it_from_the_checkpoint() {
    let dir = tempdir("train");
    succeed(
        "train",
        train_sac("gym:Pendulum-v1", 300, &dir).args([
            "--eval-freq",
            "0",
            "--no-progress",
            "--mask",
            "0,1",
            "--env-kwargs",
            r#"{"g": 9.0}"#,
        ]),
    );
    let line = succeed(
        "eval",
        cinder()
            .args(["eval", "--episodes", "1"])
            .arg(dir.join("model.safetensors")),
    );
    assert!(line.contains("gym:Pendulum-v1"), "{line}");
    let settings = std::fs::read_to_string(dir.join("run.toml")).unwrap();
    assert!(
        settings.contains("mask = [0, 1]") && settings.contains("g = 9.0"),
        "{settings}"
    );
}

#[test]
fn a_missing_mujoco_is_a_clear_error_and_leaves_no_run_directory() {
    // A virtualenv whose site-packages shadow `mujoco` with a module that fails to import,
    // then reach the real packages through a .pth file.
    let venv = tempdir("no-mujoco-venv");
    let python = format!("python{}", python_version());
    let site = venv.join("lib").join(python).join("site-packages");
    std::fs::create_dir_all(site.join("mujoco")).unwrap();
    std::fs::write(
        site.join("mujoco/__init__.py"),
        "raise ImportError(\"No module named 'mujoco'\")\n",
    )
    .unwrap();
    std::fs::write(
        site.join("real.pth"),
        format!("{}\n", real_site_packages().display()),
    )
    .unwrap();
    let out_dir = tempdir("no-mujoco-run").join("run");
    let out = train_sac("gym:HalfCheetah-v5", 10, &out_dir)
        .env("VIRTUAL_ENV", &venv)
        .arg("--no-progress")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("mujoco"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!out_dir.exists(), "a run directory was written");
}

#[test]
fn a_missing_gymnasium_names_the_pip_line() {
    let venv = tempdir("empty-venv");
    // Off PATH too: an embedded interpreter also finds a virtualenv through a `python3` there.
    let active = std::env::var_os("VIRTUAL_ENV").map(PathBuf::from);
    let path: Vec<PathBuf> = std::env::split_paths(&std::env::var_os("PATH").unwrap_or_default())
        .filter(|p| active.as_ref().is_none_or(|v| !p.starts_with(v)))
        .collect();
    let out = train_sac(
        "gym:Pendulum-v1",
        10,
        &tempdir("empty-venv-run").join("run"),
    )
    .env("VIRTUAL_ENV", &venv)
    .env("PATH", std::env::join_paths(path).unwrap())
    .env("PYTHONNOUSERSITE", "1")
    .arg("--no-progress")
    .output()
    .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    if base_has_gymnasium() {
        return; // Gymnasium is installed outside any virtualenv: nothing is missing.
    }
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("pip install"), "{stderr}");
}

fn python_version() -> String {
    let v = Command::new(python_executable())
        .args([
            "-c",
            "import sys; print(f'{sys.version_info.major}.{sys.version_info.minor}')",
        ])
        .output()
        .unwrap();
    String::from_utf8_lossy(&v.stdout).trim().to_string()
}

fn python_executable() -> PathBuf {
    match std::env::var_os("VIRTUAL_ENV") {
        Some(v) => PathBuf::from(v).join("bin/python"),
        None => PathBuf::from("python3"),
    }
}

/// Where the running tests' Gymnasium is installed.
fn real_site_packages() -> PathBuf {
    let out = Command::new(python_executable())
        .args([
            "-c",
            "import gymnasium, os; print(os.path.dirname(os.path.dirname(gymnasium.__file__)))",
        ])
        .output()
        .unwrap();
    PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
}

/// Whether the interpreter under the virtualenv (its `sys.base_prefix`) has Gymnasium itself.
fn base_has_gymnasium() -> bool {
    let out = Command::new(python_executable())
        .args(["-c", "import sys; print(sys.base_prefix)"])
        .output()
        .unwrap();
    let base = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim()).join("bin/python3");
    Command::new(base)
        .env_remove("VIRTUAL_ENV")
        .args(["-I", "-c", "import gymnasium"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

fn tempdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cinder-gym-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn the_shipped_halfcheetah_models_rebuild_their_env_and_run() {
    // Scores over these 20 episodes in models/README.md: SAC 7,055.5 ± 82.8, Diff-SR
    // 8,969.1 ± 54.3, μLV-Rep on the 8 positions (its checkpoint re-applies the mask and the
    // 4-step window) 4,257.2 ± 772.7 (on an AMD EPYC 4,297.9 ± 813.1, and 4,417.0 ± 229.2 since the
    // attention's softmax moved to the vectorised exp, 2026-12-17). μLV-Rep's policy
    // sometimes flips the cheetah, and which episodes flip changes with the CPU's rounding, so
    // the test takes all 20 (a few seconds): a 2-episode mean fell to 2,731 on the AMD machine.
    for (name, file, at_least) in [
        ("sac", "sac-HalfCheetah-v5", 6500.0),
        ("diffsr", "diffsr-HalfCheetah-v5", 6300.0),
        ("mulvrep", "mulvrep-HalfCheetahNoVel-v5", 3500.0),
    ] {
        let model =
            Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("models/{file}.safetensors"));
        let stdout = succeed(
            name,
            cinder()
                .args(["eval", "--episodes", "20", "--seed", "0"])
                .arg(&model),
        );
        let result: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
        assert_eq!(result["env"], "gym:HalfCheetah-v5");
        assert_eq!(result["algo"], name);
        assert!(
            result["mean"].as_f64().unwrap() > at_least,
            "{name}: {result}"
        );
    }
}

/// The representation agents run on a `gym:` env unchanged: each trains through the CLI on
/// `gym:Pendulum-v1` (learning from step 100), reports finite critic losses, and its
/// checkpoint rebuilds the Gymnasium env for `cinder eval`.
#[test]
fn the_representation_agents_train_on_a_gym_env() {
    const BILINEAR: &str = concat!(small_bilinear!(), "ucb = { alpha = 0.5, refresh = 50 }");
    for (algo, agent) in [
        ("ctrlsr", BILINEAR),
        ("speder", BILINEAR),
        ("spede", small_spede!()),
        ("diffsr", small_diffsr!()),
        // LV-Rep: μLV-Rep with a one-step window.
        ("mulvrep", concat!(small_mulvrep!(), "window_len = 1")),
    ] {
        let dir = tempdir(&format!("repr-{algo}"));
        let preset = dir.join("preset.toml");
        std::fs::write(
            &preset,
            format!(
                "algo = \"{algo}\"\nenv = \"gym:Pendulum-v1\"\n\n[agent]\nlearning_starts = 100\n\
                 {agent}\n"
            ),
        )
        .unwrap();
        let out = dir.join("run");
        succeed(
            algo,
            cinder()
                .args([
                    "train",
                    "--steps",
                    "400",
                    "--eval-freq",
                    "0",
                    "--no-progress",
                ])
                .arg("--preset")
                .arg(&preset)
                .arg("--out")
                .arg(&out),
        );
        let metrics = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
        let mut lines = metrics.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let critic = header
            .iter()
            .position(|c| *c == "loss_critic")
            .unwrap_or_else(|| panic!("{algo}: no critic loss in {header:?}"));
        let losses: Vec<f64> = lines
            .filter(|l| l.starts_with("train,"))
            .filter_map(|l| l.split(',').nth(critic)?.parse().ok())
            .collect();
        assert!(
            !losses.is_empty() && losses.iter().all(|l| l.is_finite()),
            "{algo}: critic losses {losses:?}"
        );
        let line = succeed(
            algo,
            cinder()
                .args(["eval", "--episodes", "1"])
                .arg(out.join("model.safetensors")),
        );
        let result: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
        assert_eq!(result["env"], "gym:Pendulum-v1", "{algo}");
        assert_eq!(result["algo"], algo);
    }
}

/// `gym:` envs made with `render_mode="rgb_array"` render Gymnasium's own frames (pygame, from
/// `gymnasium[classic-control]`, where it is installed), and those made without draw nothing.
#[test]
fn gym_envs_render_gymnasiums_own_frames_when_made_to() {
    let mut plain = cinder::env::make("gym:CartPole-v1").expect("gym:CartPole-v1");
    plain.reset(Some(0));
    assert!(plain.render().is_none());
    let mut kwargs = Kwargs::new();
    kwargs.insert("render_mode".into(), "rgb_array".into());
    let mut drawn = gymnasium::make("CartPole-v1", &kwargs, None).expect("made");
    drawn.reset(Some(0));
    match drawn.render() {
        Some(frame) => {
            assert_eq!((frame.width, frame.height), (600, 400));
            // Gymnasium's frame of a state is cinder's own of it, but for anti-aliasing.
            let state = drawn.unwrapped_attribute("state").expect("state");
            let mut native = make("CartPole-v1").expect("native");
            native.reset(Some(0));
            native.set_state(&state).expect("set_state");
            let ours = native.render().expect("cinder draws CartPole");
            let differing = frame
                .pixels
                .chunks_exact(3)
                .zip(ours.pixels.chunks_exact(3))
                .filter(|(a, b)| a.iter().zip(*b).any(|(x, y)| x.abs_diff(*y) > 48))
                .count();
            assert!(
                (differing as f64) < 0.01 * 600.0 * 400.0,
                "{differing} pixels differ"
            );
        }
        None => eprintln!("skipped: pygame is not installed (gymnasium[classic-control])"),
    }
}
