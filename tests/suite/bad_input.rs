//! Bad input found by trying the shipped binary and models as a new user would: each class gets
//! a clear typed error before anything large is allocated, never a panic or an abort.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use cinder::config::{Backend, ConfigError};
use cinder::env::{EnvError, Space};
use cinder::train::Learn;
use safetensors::SafeTensors;
use safetensors::tensor::{Dtype, TensorView};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cinder-bad-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn model(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(name)
}

fn cinder(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cinder"))
        .args(args)
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Rewrites a safetensors file: `tensor` maps each (name, dtype, shape, bytes) to a new one (or
/// drops it), `meta` edits the metadata.
fn rewrite(
    from: &Path,
    to: &Path,
    tensor: impl Fn(&str, Dtype, Vec<usize>, Vec<u8>) -> Option<(Dtype, Vec<usize>, Vec<u8>)>,
    meta: impl Fn(&mut HashMap<String, String>),
) {
    let bytes = std::fs::read(from).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let mut metadata = header.metadata().clone().unwrap_or_default();
    meta(&mut metadata);
    let mut owned = Vec::new();
    for (name, view) in st.tensors() {
        if let Some(t) = tensor(
            &name,
            view.dtype(),
            view.shape().to_vec(),
            view.data().to_vec(),
        ) {
            owned.push((name, t));
        }
    }
    let views: Vec<(String, TensorView<'_>)> = owned
        .iter()
        .map(|(n, (d, s, b))| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    std::fs::write(to, safetensors::serialize(views, Some(metadata)).unwrap()).unwrap();
}

fn load_error(path: &Path) -> String {
    match cinder::agent::load(path, &Backend::Flex.device()) {
        Ok(_) => panic!("{} loaded", path.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn a_tensor_of_another_dtype_is_refused() {
    let d = dir("dtype");
    let bad = d.join("f64.safetensors");
    rewrite(
        &model("dqn-CartPole-v1.safetensors"),
        &bad,
        |name, dtype, shape, bytes| {
            if name == "q_net.layers.0.bias" {
                let wide: Vec<u8> = bytes
                    .chunks_exact(4)
                    .flat_map(|c| {
                        f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]])).to_le_bytes()
                    })
                    .collect();
                Some((Dtype::F64, shape, wide))
            } else {
                Some((dtype, shape, bytes))
            }
        },
        |_| {},
    );
    let err = load_error(&bad);
    assert!(
        err.contains("q_net.layers.0.bias") && err.contains("F64"),
        "{err}"
    );
    let out = cinder(&["act", bad.to_str().unwrap(), "--obs", "0,0,0,0"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let out = cinder(&[
        "export",
        bad.to_str().unwrap(),
        "-o",
        d.join("x.safetensors").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        !d.join("x.safetensors").exists(),
        "export wrote the mixed-dtype file"
    );
}

#[test]
fn nan_weights_are_refused() {
    let d = dir("nan");
    let bad = d.join("nan.safetensors");
    rewrite(
        &model("dqn-CartPole-v1.safetensors"),
        &bad,
        |name, dtype, shape, mut bytes| {
            if name == "q_net.layers.2.weight" {
                bytes[..4].copy_from_slice(&f32::NAN.to_le_bytes());
            }
            Some((dtype, shape, bytes))
        },
        |_| {},
    );
    let err = load_error(&bad);
    assert!(
        err.contains("q_net.layers.2.weight") && err.contains("NaN"),
        "{err}"
    );
}

#[test]
fn metadata_that_asks_for_huge_or_empty_sizes_is_refused_before_allocating() {
    let d = dir("sizes");
    type Edit = Box<dyn Fn(&mut HashMap<String, String>)>;
    let cases: Vec<(&str, &str, Edit)> = vec![
        (
            "net_arch",
            "dqn-CartPole-v1.safetensors",
            Box::new(|m| {
                let c = m["cinder.config"]
                    .replace("\"net_arch\":[256,256]", "\"net_arch\":[1000000,1000000]");
                m.insert("cinder.config".into(), c);
            }),
        ),
        (
            "buffer_size",
            "dqn-CartPole-v1.safetensors",
            Box::new(|m| {
                let c = m["cinder.config"]
                    .replace("\"buffer_size\":100000", "\"buffer_size\":1000000000000000");
                m.insert("cinder.config".into(), c);
            }),
        ),
        (
            "Discrete",
            "dqn-CartPole-v1.safetensors",
            Box::new(|m| {
                m.insert(
                    "cinder.action_space".into(),
                    "{\"Discrete\":1000000000000}".into(),
                );
            }),
        ),
        (
            "Discrete(0)",
            "dqn-CartPole-v1.safetensors",
            Box::new(|m| {
                m.insert("cinder.action_space".into(), "{\"Discrete\":0}".into());
            }),
        ),
        (
            "window",
            "mulvrep-PendulumNoVel-v1.safetensors",
            Box::new(|m| {
                let e = m["cinder.env"]
                    .replace("\"history_window\":4", "\"history_window\":1000000000000");
                m.insert("cinder.env".into(), e);
            }),
        ),
        (
            "max_episode_steps",
            "sac-Pendulum-v1.safetensors",
            Box::new(|m| {
                let e = m["cinder.env"].replace(
                    "\"max_episode_steps\":200",
                    "\"max_episode_steps\":18446744073709551615",
                );
                m.insert("cinder.env".into(), e);
            }),
        ),
        (
            "low",
            "sac-Pendulum-v1.safetensors",
            Box::new(|m| {
                let s = "{\"Box\":{\"low\":[3.0],\"high\":[-3.0],\"shape\":[1]}}";
                m.insert("cinder.action_space".into(), s.into());
            }),
        ),
    ];
    for (what, file, edit) in cases {
        let bad = d.join(format!("{}.safetensors", what.replace(['(', ')'], "")));
        let source = model(file);
        let before = std::fs::read(&source).unwrap();
        rewrite(&source, &bad, |_, d, s, b| Some((d, s, b)), |m| edit(m));
        let after = std::fs::read(&bad).unwrap();
        assert_ne!(before, after, "{what}: the edit did not apply");
        // eval rebuilds the env from the spec, so the env-spec cases fail there.
        let out = cinder(&["eval", bad.to_str().unwrap(), "--episodes", "1"]);
        assert_eq!(out.status.code(), Some(1), "{what}: {}", stderr(&out));
        assert!(
            stderr(&out).starts_with("error: "),
            "{what}: {}",
            stderr(&out)
        );
    }
}

#[test]
fn spaces_are_checked() {
    assert!(Space::Discrete(0).check().is_err());
    assert!(Space::Discrete(1 << 30).check().is_err());
    assert!(Space::Discrete(6).check().is_ok());
    let bad_shape = Space::Box {
        low: vec![0.0; 2],
        high: vec![1.0; 2],
        shape: vec![usize::MAX, 3],
    };
    assert!(bad_shape.check().unwrap_err().contains("shape"));
    let short = Space::Box {
        low: vec![0.0],
        high: vec![1.0],
        shape: vec![2],
    };
    assert!(short.check().unwrap_err().contains("needs 2 bounds"));
    assert!(Space::bounded(vec![1.0], vec![0.0]).check().is_err());
    assert!(
        Space::bounded(vec![-1.0, f32::NEG_INFINITY], vec![1.0, f32::INFINITY])
            .check()
            .is_ok()
    );
}

/// TD3's settings are checked the same way by every agent built on the deterministic
/// actor-critic core (one check, shared).
#[test]
fn td3_settings_are_checked_by_every_td3_based_agent() {
    let pendulum = cinder::env::make("Pendulum-v1").unwrap();
    let device = Backend::Flex.device();
    for algo in ["ddpg", "td3", "diffsr", "ctrlsr", "speder", "spede"] {
        for (text, field) in [
            ("learning_rate = 0.0", "learning_rate"),
            ("gamma = 1.5", "gamma"),
            ("tau = 2.0", "tau"),
            ("policy_delay = 0", "policy_delay"),
            ("target_policy_noise = -0.1", "target_policy_noise"),
            ("target_noise_clip = -1.0", "target_noise_clip"),
        ] {
            let table: toml::Table = toml::from_str(text).unwrap();
            match cinder::agent::build(algo, &table, None, pendulum.as_ref(), &device) {
                Err(cinder::Error::Config(ConfigError::Invalid { field: f, .. })) => {
                    assert_eq!(f, field, "{algo}: {text}")
                }
                Err(e) => panic!("{algo} {text}: {e}"),
                Ok(_) => panic!("{algo} {text}: accepted"),
            }
        }
    }
}

#[test]
fn config_sizes_are_bounded() {
    let env = cinder::env::make("CartPole-v1").unwrap();
    let device = Backend::Flex.device();
    let table = |text: &str| -> toml::Table { toml::from_str(text).unwrap() };
    for (text, field) in [
        ("net_arch = [1000000, 1000000]", "net_arch"),
        ("buffer_size = 1000000000000000", "buffer_size"),
        ("batch_size = 1000000", "batch_size"),
        ("buffer_size = 10\nbatch_size = 32", "batch_size"),
    ] {
        match cinder::agent::build("dqn", &table(text), None, env.as_ref(), &device) {
            Err(cinder::Error::Config(ConfigError::Invalid { field: f, .. })) => {
                assert_eq!(f, field, "{text}")
            }
            Err(e) => panic!("{text}: {e}"),
            Ok(_) => panic!("{text}: accepted"),
        }
    }
    // Many layers each within the width limit still hold too many parameters between them.
    let deep = format!("[{}]", ["16384"; 8].join(", "));
    let pendulum = cinder::env::make("Pendulum-v1").unwrap();
    for (algo, text, field, on) in [
        (
            "reinforce",
            format!("policy_arch = {deep}"),
            "policy_arch",
            env.as_ref(),
        ),
        (
            "diffsr",
            format!("psi_hidden = {deep}"),
            "psi_hidden",
            pendulum.as_ref(),
        ),
        (
            "diffsr",
            format!("critic_hidden = {deep}"),
            "critic_hidden",
            pendulum.as_ref(),
        ),
        // Each within the width limit, the window encoder too large as a whole.
        (
            "mulvrep",
            "d_model = 16384\nd_ff = 16384\nn_layers = 16384".into(),
            "n_layers/d_model/d_ff",
            pendulum.as_ref(),
        ),
        (
            "mulvrep",
            "n_layers = 16384".into(),
            "n_layers/d_model/d_ff",
            pendulum.as_ref(),
        ),
    ] {
        match cinder::agent::build(algo, &table(&text), None, on, &device) {
            Err(cinder::Error::Config(ConfigError::Invalid { field: f, .. })) => {
                assert_eq!(f, field, "{algo}: {text}")
            }
            Err(e) => panic!("{algo} {text}: {e}"),
            Ok(_) => panic!("{algo} {text}: accepted"),
        }
    }
    let err = match cinder::agent::build("dqn", &table("tau = 0.0"), None, env.as_ref(), &device) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("tau = 0 accepted"),
    };
    assert!(err.contains("(0, 1], got 0") && err.len() < 100, "{err}");
    // Seeds are u64: one above i64::MAX is a seed like any other.
    let agent =
        cinder::agent::build("dqn", &table(""), Some(1 << 63), env.as_ref(), &device).unwrap();
    assert_eq!(agent.seed(), 1 << 63);
}

#[test]
fn windows_and_time_limits_are_bounded() {
    let env = cinder::env::make("Pendulum-v1").unwrap();
    match cinder::env::wrappers::HistoryWindow::new(env, 100_000) {
        Err(EnvError::InvalidArgument { message, .. }) => assert!(message.contains("4096")),
        other => panic!("{:?}", other.map(|_| ())),
    }
    let mut spec = cinder::env::EnvSpec::new("Pendulum-v1");
    spec.max_episode_steps = Some(usize::MAX);
    assert!(cinder::env::make_from_spec(&spec).is_err());
}

#[test]
fn the_cli_refuses_empty_and_huge_counts_and_self_overwriting_exports() {
    let d = dir("cli");
    let out = cinder(&[
        "train",
        "--steps",
        "0",
        "--out",
        d.join("r").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("at least one env step"));
    assert!(!d.join("r").exists(), "a refused run left a directory");
    let dqn = model("dqn-CartPole-v1.safetensors");
    for episodes in ["0", "100000000000"] {
        let out = cinder(&["eval", dqn.to_str().unwrap(), "--episodes", episodes]);
        assert_eq!(out.status.code(), Some(1), "{episodes}");
        assert!(stderr(&out).contains("episodes"));
    }
    let out = cinder(&[
        "train",
        "--window",
        "100000",
        "--steps",
        "10",
        "--out",
        d.join("w").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let copy = d.join("copy.safetensors");
    std::fs::copy(&dqn, &copy).unwrap();
    let out = cinder(&[
        "export",
        copy.to_str().unwrap(),
        "--torch-layout",
        "-o",
        copy.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(
        std::fs::read(&copy).unwrap(),
        std::fs::read(&dqn).unwrap(),
        "the original was replaced"
    );
}

#[test]
fn plot_skips_non_finite_returns_and_refuses_an_infinite_reference() {
    let d = dir("plot");
    let metrics = d.join("metrics.csv");
    std::fs::write(
        &metrics,
        "kind,step,episode,return,length,eval_std,time_s,steps_per_s\n\
         eval,100,1,NaN,10,0,0.1,1000\neval,200,2,inf,10,0,0.2,1000\n",
    )
    .unwrap();
    let out_svg = d.join("p.svg");
    let out = cinder(&[
        "plot",
        metrics.to_str().unwrap(),
        "-o",
        out_svg.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("no finite returns"));
    std::fs::write(
        &metrics,
        "kind,step,episode,return,length,eval_std,time_s,steps_per_s\n\
         eval,100,1,NaN,10,0,0.1,1000\neval,200,2,-150,10,0,0.2,1000\neval,300,3,-140,10,0,0.3,1000\n",
    )
    .unwrap();
    let out = cinder(&[
        "plot",
        metrics.to_str().unwrap(),
        "-o",
        out_svg.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = cinder(&[
        "plot",
        metrics.to_str().unwrap(),
        "-o",
        out_svg.to_str().unwrap(),
        "--reference",
        "inf",
    ]);
    assert_eq!(out.status.code(), Some(1));
}

#[test]
fn a_missing_tensor_is_named_and_a_huge_header_claim_is_refused_before_allocating() {
    let d = dir("missing");
    let bad = d.join("missing.safetensors");
    rewrite(
        &model("dqn-CartPole-v1.safetensors"),
        &bad,
        |name, dtype, shape, bytes| {
            (name != "q_net.layers.1.bias").then_some((dtype, shape, bytes))
        },
        |_| {},
    );
    let err = load_error(&bad);
    assert!(err.contains("q_net.layers.1.bias"), "{err}");

    // A header that claims a 100 GB tensor in a file of a few hundred bytes.
    let header = r#"{"__metadata__":{"cinder.format":"cinder-checkpoint/1"},"w":{"dtype":"F32","shape":[25000000000],"data_offsets":[0,100000000000]}}"#;
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend(header.as_bytes());
    bytes.extend([0u8; 64]);
    let huge = d.join("huge.safetensors");
    std::fs::write(&huge, bytes).unwrap();
    let err = load_error(&huge);
    assert!(err.contains("not a valid safetensors file"), "{err}");
}

#[test]
fn per_round_counts_and_evaluation_sizes_are_bounded() {
    let device = Backend::Flex.device();
    let cartpole = cinder::env::make("CartPole-v1").unwrap();
    let pendulum = cinder::env::make("Pendulum-v1").unwrap();
    let huge = "4611686018427387904"; // 2⁶²: collected up front, it overflowed capacity
    for (algo, field, on) in [
        ("dqn", "gradient_steps", cartpole.as_ref()),
        ("td3", "gradient_steps", pendulum.as_ref()),
        ("sac", "gradient_steps", pendulum.as_ref()),
        ("diffsr", "repr_updates_per_step", pendulum.as_ref()),
        ("speder", "repr_updates_per_step", pendulum.as_ref()),
        ("spede", "model_updates_per_step", pendulum.as_ref()),
        ("reinforce", "value_steps", cartpole.as_ref()),
    ] {
        let table: toml::Table = toml::from_str(&format!("{field} = {huge}")).unwrap();
        match cinder::agent::build(algo, &table, None, on, &device) {
            Err(cinder::Error::Config(ConfigError::Invalid { field: f, .. })) => {
                assert_eq!(f, field, "{algo}")
            }
            Err(e) => panic!("{algo} {field}: {e}"),
            Ok(_) => panic!("{algo} {field}: accepted"),
        }
    }
    let table: toml::Table = toml::from_str(&format!(
        "thompson = {{ scale = 1.0, candidates = {huge} }}"
    ))
    .unwrap();
    assert!(cinder::agent::build("spede", &table, None, pendulum.as_ref(), &device).is_err());
    // μLV-Rep's TD3 head checks its target smoothing as the other TD3-based agents do.
    for (clip, noise) in [(-1.0, 0.2), (0.5, -0.1), (f64::NAN, 0.2)] {
        let config = cinder::agent::MuLvRepConfig {
            target_noise_clip: clip,
            target_policy_noise: noise,
            ..Default::default()
        };
        assert!(config.validate().is_err(), "clip {clip}, noise {noise}");
    }
    // A preset asking for more evaluation episodes than can be kept is refused before the run
    // directory is made.
    let (out_dir, out) = train_preset(
        "eval-episodes",
        "algo = \"random\"\nenv = \"CartPole-v1\"\n[train]\ntotal_steps = 20\n\
         eval_episodes = 9223372036854775807\n",
    );
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains("eval_episodes"), "{}", stderr(&out));
    assert!(!out_dir.exists(), "a run directory was left behind");
}

#[test]
fn a_powr_checkpoint_whose_center_count_disagrees_with_its_tensor_is_refused() {
    let d = dir("powr-centers");
    let bad = d.join("powr.safetensors");
    rewrite(
        &model("powr-FrozenLakeDeterministic-v1.safetensors"),
        &bad,
        |_, d, s, b| Some((d, s, b)),
        |m| {
            m.insert("powr.centers".into(), "4611686018427387904".into());
        },
    );
    let err = load_error(&bad);
    assert!(
        err.contains("powr.centers") && err.contains("16 rows"),
        "{err}"
    );
}

/// `cinder train` on the preset `text` into a fresh directory: the run directory (`run`,
/// inside it) and the process's output.
fn train_preset(name: &str, text: &str) -> (PathBuf, Output) {
    let d = dir(name);
    let preset = d.join("p.toml");
    std::fs::write(&preset, text).unwrap();
    let run = d.join("run");
    let out = cinder(&[
        "train",
        "--preset",
        preset.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--no-progress",
    ]);
    (run, out)
}

/// A finished 600-step DQN run with a checkpoint at 300 (and its replay), marked unfinished
/// so that `--resume` reads the checkpoint.
fn resumable_dqn_run(name: &str) -> PathBuf {
    let (run, out) = train_preset(
        name,
        "algo = \"dqn\"\nenv = \"CartPole-v1\"\n[train]\ntotal_steps = 600\neval_episodes = 1\n\
         checkpoint_freq = 300\nsave_replay = true\n[agent]\nlearning_starts = 100\n\
         batch_size = 16\nnet_arch = [32]\n",
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let latest = run.join("resume.json");
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&latest).unwrap()).unwrap();
    json["finished"] = false.into();
    std::fs::write(&latest, json.to_string()).unwrap();
    run
}

#[test]
fn a_resume_state_that_disagrees_with_the_agent_is_an_error() {
    // Replay actions that are no index of the action space (Burn's gather would panic).
    let run = resumable_dqn_run("resume-actions");
    let replay = run.join("resume-300").join("replay.safetensors");
    let copy = replay.with_extension("orig");
    std::fs::rename(&replay, &copy).unwrap();
    rewrite(
        &copy,
        &replay,
        |name, d, s, b| {
            let b = if name.ends_with("replay.actions") {
                b.chunks(4).flat_map(|_| 7.0f32.to_le_bytes()).collect()
            } else {
                b
            };
            Some((d, s, b))
        },
        |_| {},
    );
    let out = cinder(&["train", "--resume", run.to_str().unwrap(), "--no-progress"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains("action 7"), "{}", stderr(&out));
    // The loop's per-loss sums of another agent (or none).
    std::fs::rename(&copy, &replay).unwrap();
    let state = run.join("resume-300").join("state.safetensors");
    let copy = state.with_extension("orig");
    std::fs::rename(&state, &copy).unwrap();
    rewrite(
        &copy,
        &state,
        |_, d, s, b| Some((d, s, b)),
        |m| {
            let mut l: serde_json::Value = serde_json::from_str(&m["loop"]).unwrap();
            l["loss_sums"] = serde_json::json!([]);
            l["loss_counts"] = serde_json::json!([]);
            m.insert("loop".into(), l.to_string());
        },
    );
    let out = cinder(&["train", "--resume", run.to_str().unwrap(), "--no-progress"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains("loss sums"), "{}", stderr(&out));
    // Unedited, the same checkpoint resumes.
    std::fs::rename(&copy, &state).unwrap();
    let out = cinder(&["train", "--resume", run.to_str().unwrap(), "--no-progress"]);
    assert!(out.status.success(), "{}", stderr(&out));
}

#[test]
fn saved_episodes_are_checked_against_the_spaces() {
    use cinder::buffer::{EpisodeBuffer, EpisodeStep};
    let step = |observation: Vec<f32>, action: Vec<f32>| EpisodeStep {
        observation,
        action,
        reward: 1.0,
        behaviour_log_prob: None,
    };
    let buffer = |s: EpisodeStep| {
        let mut b = EpisodeBuffer::new();
        b.push(s);
        b.end_episode(true, vec![0.0; 4]);
        b
    };
    let discrete = Space::Discrete(2);
    assert!(
        buffer(step(vec![0.0; 4], vec![1.0]))
            .check(4, &discrete)
            .is_ok()
    );
    for (obs, action) in [
        (vec![0.0; 4], vec![7.0]),
        (vec![0.0; 4], vec![0.5]),
        (vec![0.0; 4], vec![1.0, 0.0]),
        (vec![0.0; 4], vec![]),
        (vec![0.0; 3], vec![1.0]),
        (vec![f32::NAN; 4], vec![1.0]),
    ] {
        let err = buffer(step(obs.clone(), action.clone())).check(4, &discrete);
        assert!(err.is_err(), "{obs:?} {action:?} accepted");
    }
    // A Gaussian policy's unclipped sample may leave the box; only its shape is checked.
    let boxed = Space::symmetric(&[2.0]);
    assert!(
        buffer(step(vec![0.0; 4], vec![5.0]))
            .check(4, &boxed)
            .is_ok()
    );
    assert!(
        buffer(step(vec![0.0; 4], vec![5.0, 1.0]))
            .check(4, &boxed)
            .is_err()
    );
}

#[test]
fn an_observed_action_outside_the_action_space_is_an_error() {
    use cinder::agent::Experience;
    use cinder::env::Action;
    let device = Backend::Flex.device();
    let empty = toml::Table::new();
    for (algo, env_id) in [
        ("dqn", "CartPole-v1"),
        ("reinforce", "CartPole-v1"),
        ("qlearning", "FrozenLake-v1"),
    ] {
        let mut env = cinder::env::make(env_id).unwrap();
        let mut agent = cinder::agent::build(algo, &empty, Some(0), env.as_ref(), &device).unwrap();
        let obs = env.reset(Some(0));
        let observe = |agent: &mut Box<dyn cinder::agent::Agent>, action: &Action| {
            agent.observe(&Experience {
                observation: &obs,
                action,
                reward: 0.0,
                next_observation: &obs,
                terminated: false,
                truncated: false,
            })
        };
        assert!(
            observe(&mut agent, &Action::Discrete(7)).is_err(),
            "{algo}: 7 accepted"
        );
        assert!(
            observe(&mut agent, &Action::Discrete(1)).is_ok(),
            "{algo}: 1 refused"
        );
    }
}

#[test]
fn a_discrete_state_that_is_no_index_is_refused_by_powr() {
    let model = model("powr-FrozenLakeDeterministic-v1.safetensors");
    for obs in ["16", "-1", "3.5"] {
        let out = cinder(&["act", model.to_str().unwrap(), "--obs", obs]);
        assert_eq!(out.status.code(), Some(1), "{obs}: {}", stderr(&out));
        assert!(
            stderr(&out).contains("Discrete(16)"),
            "{obs}: {}",
            stderr(&out)
        );
    }
    let out = cinder(&["act", model.to_str().unwrap(), "--obs", "15"]);
    assert!(out.status.success(), "{}", stderr(&out));
}

/// Action noise is checked by every agent that adds it: a negative or NaN σ, a θ of 0 and an
/// Ornstein–Uhlenbeck step θ·dt past 1 (the process overshoots, and past 2 diverges).
#[test]
fn action_noise_is_checked_by_every_agent_that_adds_it() {
    let pendulum = cinder::env::make("Pendulum-v1").unwrap();
    let device = Backend::Flex.device();
    for algo in [
        "ddpg", "td3", "diffsr", "ctrlsr", "speder", "spede", "mulvrep",
    ] {
        for (text, field) in [
            ("kind = \"gaussian\", sigma = -0.1", "action_noise.sigma"),
            ("kind = \"gaussian\", sigma = nan", "action_noise.sigma"),
            ("kind = \"gaussian\", sigma = inf", "action_noise.sigma"),
            (
                "kind = \"ornstein_uhlenbeck\", sigma = 0.1, dt = -0.01",
                "action_noise.dt",
            ),
            (
                "kind = \"ornstein_uhlenbeck\", sigma = 0.1, theta = 0.0",
                "action_noise.theta",
            ),
            (
                "kind = \"ornstein_uhlenbeck\", sigma = 0.1, theta = 150.0",
                "action_noise.theta·dt",
            ),
        ] {
            let table: toml::Table =
                toml::from_str(&format!("action_noise = {{ {text} }}")).unwrap();
            match cinder::agent::build(algo, &table, None, pendulum.as_ref(), &device) {
                Err(cinder::Error::Config(ConfigError::Invalid { field: f, .. })) => {
                    assert_eq!(f, field, "{algo}: {text}")
                }
                Err(e) => panic!("{algo} {text}: {e}"),
                Ok(_) => panic!("{algo} {text}: accepted"),
            }
        }
        // The same agent with a sound OU noise passes the check.
        let table: toml::Table = toml::from_str(
            "action_noise = { kind = \"ornstein_uhlenbeck\", sigma = 0.1, theta = 0.15 }",
        )
        .unwrap();
        // (μLV-Rep then asks for a history window: past the config check.)
        match cinder::agent::build(algo, &table, None, pendulum.as_ref(), &device) {
            Err(cinder::Error::Config(e)) => panic!("{algo} with OU noise: {e}"),
            Err(e) if algo != "mulvrep" => panic!("{algo} with OU noise: {e}"),
            _ => {}
        }
    }
}

/// A hand-made transition table is checked when the env is built: every way it can be wrong
/// is an error naming the problem, where it used to index out of range or sample nonsense.
#[test]
fn a_tabular_env_checks_its_table() {
    use cinder::env::EnvSpec;
    use cinder::env::toy::{TabularEnv, Transition};
    let go = |next_state: usize, probability: f64| Transition {
        probability,
        next_state,
        reward: 0.0,
        terminated: false,
    };
    let build = |table: Vec<Vec<Vec<Transition>>>, initial: Vec<f64>| {
        TabularEnv::new(EnvSpec::new("Hand-made"), table, initial).map(|_| ())
    };
    let sound = || vec![vec![vec![go(1, 1.0)]], vec![vec![go(0, 0.5), go(1, 0.5)]]];
    assert!(build(sound(), vec![1.0, 0.0]).is_ok());
    let mut out_of_range = sound();
    out_of_range[1][0][1].next_state = 2;
    let mut short = sound();
    short[1][0][1].probability = 0.4;
    let mut negative = sound();
    negative[1][0] = vec![go(0, 1.5), go(1, -0.5)];
    let mut ragged = sound();
    ragged[1].push(vec![go(0, 1.0)]);
    let mut infinite = sound();
    infinite[0][0][0].reward = f64::INFINITY;
    let mut empty = sound();
    empty[0][0].clear();
    for (table, initial, says) in [
        (out_of_range, vec![1.0, 0.0], "next state 2 of 2"),
        (short, vec![1.0, 0.0], "sums to 0.9"),
        (negative, vec![1.0, 0.0], "outside [0, 1]"),
        (ragged, vec![1.0, 0.0], "state 1 has 2 actions"),
        (infinite, vec![1.0, 0.0], "reward inf"),
        (empty, vec![1.0, 0.0], "is empty"),
        (sound(), vec![1.0], "1 initial probabilities for 2 states"),
        (sound(), vec![0.5, 0.2], "initial distribution sums to 0.7"),
        (Vec::new(), Vec::new(), "at least one state"),
    ] {
        let err = build(table, initial).unwrap_err().to_string();
        assert!(err.contains(says), "{says}: {err}");
    }
    // FrozenLake's slip probability is checked by name.
    let kwargs: cinder::env::Kwargs = serde_json::from_str(r#"{"success_rate": 1.5}"#).unwrap();
    let err = cinder::env::make_with("FrozenLake-v1", &kwargs)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("success_rate"), "{err}");
}

/// A Q-learning checkpoint whose header claims spaces other than its table's is refused before
/// the table is allocated (Discrete(2²⁴) states × Discrete(2²⁴) actions would have asked for
/// 2 PiB).
#[test]
fn a_q_learning_checkpoint_whose_spaces_disagree_with_its_table_is_refused() {
    let d = dir("qlearning-spaces");
    let env = cinder::env::make("FrozenLake-v1").unwrap();
    let device = Backend::Flex.device();
    let agent = cinder::agent::build(
        "qlearning",
        &toml::Table::new(),
        None,
        env.as_ref(),
        &device,
    )
    .unwrap();
    let saved = d.join("q.safetensors");
    agent.save(&saved).unwrap();
    assert!(cinder::agent::load(&saved, &device).is_ok());
    let bad = d.join("huge.safetensors");
    rewrite(
        &saved,
        &bad,
        |_, d, s, b| Some((d, s, b)),
        |m| {
            for key in ["cinder.observation_space", "cinder.action_space"] {
                m.insert(key.into(), r#"{"Discrete":16777216}"#.into());
            }
        },
    );
    let err = load_error(&bad);
    assert!(err.contains("q_table") && err.contains("16777216"), "{err}");
}

/// Counts given in code, not presets, are bounded too: finite-difference perturbations and
/// episodes, and the actor–learner's actor threads and lag.
#[test]
fn library_run_counts_are_bounded() {
    use cinder::agent::finite_difference::{FiniteDifferenceConfig, train};
    let mut env = cinder::env::make("Pendulum-v1").unwrap();
    for config in [
        FiniteDifferenceConfig {
            perturbations: usize::MAX,
            ..Default::default()
        },
        FiniteDifferenceConfig {
            episodes: 0,
            ..Default::default()
        },
        FiniteDifferenceConfig {
            perturbation_scale: f64::NAN,
            ..Default::default()
        },
    ] {
        match train(env.as_mut(), &config) {
            Err(cinder::Error::Config(ConfigError::Invalid { .. })) => {}
            Err(e) => panic!("{config:?}: {e}"),
            Ok(_) => panic!("{config:?}: accepted"),
        }
    }
    use cinder::agent::{Reinforce, ReinforceConfig};
    use cinder::train::actor_learner::{ActorLearnerConfig, run};
    let cartpole = cinder::env::make("CartPole-v1").unwrap();
    let mut agent = Reinforce::new(
        ReinforceConfig::default(),
        cartpole.as_ref(),
        &Backend::Flex.device(),
    )
    .unwrap();
    let mut eval_env = cinder::env::make("CartPole-v1").unwrap();
    for (actors, lag, field) in [(1 << 40, 0, "actors"), (2, usize::MAX, "lag")] {
        let result = run(
            &mut agent,
            &|| cinder::env::make("CartPole-v1").map_err(Into::into),
            eval_env.as_mut(),
            &ActorLearnerConfig {
                actors,
                lag,
                total_steps: 100,
                eval_freq: 0,
                eval_episodes: 1,
            },
        );
        match result {
            Err(cinder::Error::Config(ConfigError::Invalid { field: f, .. })) => {
                assert_eq!(f, field)
            }
            Err(e) => panic!("{field}: {e}"),
            Ok(_) => panic!("{field}: accepted"),
        }
    }
}

/// A POWR resume state whose policy expansion or dataset was edited out of shape is an error
/// naming it, where fitting went on to slice past the ends.
#[test]
fn a_powr_resume_state_out_of_shape_is_an_error() {
    let (run, out) = train_preset(
        "resume-powr",
        "algo = \"powr\"\nenv = \"FrozenLakeDeterministic-v1\"\n[train]\ntotal_steps = 600\n\
         eval_episodes = 1\ncheckpoint_freq = 300\n[agent]\nkernel = \"dirac\"\n\
         warmup_episodes = 3\nepisodes_per_refit = 3\n",
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let latest = run.join("resume.json");
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&latest).unwrap()).unwrap();
    json["finished"] = false.into();
    std::fs::write(&latest, json.to_string()).unwrap();
    let state = run.join("resume-300").join("state.safetensors");
    let copy = state.with_extension("orig");
    std::fs::rename(&state, &copy).unwrap();
    type Edit = fn(&mut serde_json::Value, &mut serde_json::Value);
    let edits: [(Edit, &str); 4] = [
        (
            |policy, _| {
                let w = policy["weights"].as_array_mut().unwrap();
                assert!(!w.is_empty(), "no fit before the checkpoint");
                w.pop();
            },
            "saved POWR policy",
        ),
        (|_, data| data["actions"][0] = 99.into(), "action 99 of 4"),
        (
            |_, data| {
                data["rewards"].as_array_mut().unwrap().pop();
            },
            "saved POWR data",
        ),
        (|_, data| data["total"] = (-1.0).into(), "a total of -1"),
    ];
    for (edit, says) in edits {
        rewrite(
            &copy,
            &state,
            |_, d, s, b| Some((d, s, b)),
            |m| {
                let mut policy: serde_json::Value =
                    serde_json::from_str(&m["agent.policy"]).unwrap();
                let mut data: serde_json::Value = serde_json::from_str(&m["agent.data"]).unwrap();
                edit(&mut policy, &mut data);
                m.insert("agent.policy".into(), policy.to_string());
                m.insert("agent.data".into(), data.to_string());
            },
        );
        let out = cinder(&["train", "--resume", run.to_str().unwrap(), "--no-progress"]);
        assert_eq!(out.status.code(), Some(1), "{says}: {}", stderr(&out));
        assert!(stderr(&out).contains(says), "{says}: {}", stderr(&out));
    }
    std::fs::rename(&copy, &state).unwrap();
    let out = cinder(&["train", "--resume", run.to_str().unwrap(), "--no-progress"]);
    assert!(out.status.success(), "{}", stderr(&out));
}

/// A user's env with hand-made spaces whose `k`-th step (from 1) earns `reward(k)`; its
/// observations are zeros.
struct HandMade {
    observation_space: Space,
    action_space: Space,
    steps: u64,
    reward: fn(u64) -> f64,
}

impl HandMade {
    fn new(observation_space: Space, action_space: Space, reward: fn(u64) -> f64) -> Self {
        Self {
            observation_space,
            action_space,
            steps: 0,
            reward,
        }
    }
}

impl cinder::env::Env for HandMade {
    fn spec(&self) -> cinder::env::EnvSpec {
        cinder::env::EnvSpec::new("HandMade-v0")
    }
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }
    fn reset(&mut self, _seed: Option<u64>) -> Vec<f32> {
        vec![0.0; self.observation_space.flat_dim()]
    }
    fn step(&mut self, _action: &cinder::env::Action) -> Result<cinder::env::Step, EnvError> {
        self.steps += 1;
        Ok(cinder::env::Step {
            observation: vec![0.0; self.observation_space.flat_dim()],
            reward: (self.reward)(self.steps),
            terminated: false,
            truncated: false,
        })
    }
}

/// A user's env whose hand-made Box has bounds of unequal length is refused when an agent is
/// built on it (it used to panic inside `Space::bounded`), and by the finite-difference policy.
#[test]
fn an_env_with_a_malformed_space_is_refused_by_the_agents() {
    let device = Backend::Flex.device();
    let sound = Space::symmetric(&[1.0]);
    let uneven = Space::bounded(vec![-1.0, -1.0], vec![1.0]);
    for (obs, act) in [(uneven.clone(), sound.clone()), (sound.clone(), uneven)] {
        let mut env = HandMade::new(obs, act, |_| 0.0);
        for algo in ["td3", "sac", "random", "reinforce"] {
            match cinder::agent::build(algo, &toml::Table::new(), None, &env, &device) {
                Err(cinder::Error::UnsupportedSpace { what, .. }) => {
                    assert!(what.contains("needs 2 bounds"), "{algo}: {what}")
                }
                Err(e) => panic!("{algo}: {e}"),
                Ok(_) => panic!("{algo}: accepted"),
            }
        }
        let config = cinder::agent::finite_difference::FiniteDifferenceConfig::default();
        match cinder::agent::finite_difference::train(&mut env, &config) {
            Err(cinder::Error::UnsupportedSpace { what, .. }) => {
                assert!(what.contains("needs 2 bounds"), "{what}")
            }
            Err(e) => panic!("finite differences: {e}"),
            Ok(_) => panic!("finite differences: accepted"),
        }
    }
}

/// An env that returns a NaN reward stops training with a typed error at that step, before
/// an agent stores it.
#[test]
fn a_non_finite_reward_stops_training() {
    let nan_at_third = |k| if k == 3 { f64::NAN } else { 1.0 };
    let mut env = HandMade::new(
        Space::symmetric(&[1.0]),
        Space::symmetric(&[1.0]),
        nan_at_third,
    );
    let mut agent = cinder::agent::RandomAgent::new(Default::default(), &env).unwrap();
    match agent.learn(&mut env, 10) {
        Err(cinder::Error::NonFiniteReward { step, value }) => {
            assert_eq!(step, 3);
            assert!(value.is_nan());
        }
        Err(e) => panic!("{e}"),
        Ok(_) => panic!("a NaN reward was trained on"),
    }
}

/// A learning rate of 10³⁰ puts REINFORCE's weights near 10³⁰ after one update: every loss
/// stays finite, so only the parameters tell. The run stops as a non-finite one would (it
/// exited 0 with such weights before).
#[test]
fn a_run_whose_weights_diverge_while_finite_is_stopped() {
    let mut env = cinder::env::make("CartPole-v1").unwrap();
    let table: toml::Table = toml::from_str("learning_rate = 1e30").unwrap();
    let device = Backend::Flex.device();
    let mut agent = cinder::agent::build("reinforce", &table, None, env.as_ref(), &device).unwrap();
    let config = cinder::train::TrainConfig::steps(2000);
    match cinder::train::Trainer::new(config).run(agent.as_mut(), env.as_mut()) {
        Err(cinder::Error::NonFiniteParameter { name, .. }) => assert!(!name.is_empty()),
        Err(e) => panic!("another error: {e}"),
        Ok(report) => panic!("trained on to {} steps", report.steps),
    }
    // Learning rates a user would pick train as before.
    let table: toml::Table = toml::from_str("learning_rate = 1e-2").unwrap();
    let mut agent = cinder::agent::build("reinforce", &table, None, env.as_ref(), &device).unwrap();
    let config = cinder::train::TrainConfig::steps(2000);
    assert!(
        cinder::train::Trainer::new(config)
            .run(agent.as_mut(), env.as_mut())
            .is_ok()
    );
}
