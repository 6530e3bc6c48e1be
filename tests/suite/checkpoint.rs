//! Checkpoints: bit-exact round trips, typed errors for bad files, atomic writes, and the
//! PyTorch-layout export.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use cinder::Error;
use cinder::agent::{self, Agent, Dqn, DqnConfig, RandomAgent, RandomConfig};
use cinder::checkpoint::{Checkpoint, CheckpointError, keys};
use cinder::config::Backend;
use cinder::env::make;
use safetensors::SafeTensors;

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cinder-ckpt-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn small_dqn(seed: u64) -> Dqn {
    let env = make("CartPole-v1").unwrap();
    let config = DqnConfig {
        seed,
        net_arch: vec![8, 8],
        ..DqnConfig::default()
    };
    Dqn::new(config, env.as_ref(), &Backend::Flex.device()).unwrap()
}

fn ckpt_err(e: Error) -> CheckpointError {
    match e {
        Error::Checkpoint(c) => c,
        other => panic!("expected a checkpoint error, got {other}"),
    }
}

#[test]
fn dqn_round_trips_bit_exactly() {
    let d = dir("roundtrip");
    let path = d.join("dqn.safetensors");
    let mut agent = small_dqn(3);
    agent.save(&path).unwrap();
    let mut loaded = Dqn::load(&path, &Backend::Flex.device()).unwrap();
    assert_eq!(loaded.config(), agent.config());
    for obs in [[0.0f32, 0.0, 0.0, 0.0], [0.3, -1.0, 0.1, 2.0]] {
        assert_eq!(
            loaded.q_values(&obs).unwrap(),
            agent.q_values(&obs).unwrap()
        );
        assert_eq!(
            loaded.act(&obs, true).unwrap(),
            agent.act(&obs, true).unwrap()
        );
    }
    // Saving the loaded agent gives the same tensors and metadata.
    let again = d.join("again.safetensors");
    loaded.save(&again).unwrap();
    let (a, b) = (
        std::fs::read(&path).unwrap(),
        std::fs::read(&again).unwrap(),
    );
    let (ta, tb) = (
        SafeTensors::deserialize(&a).unwrap(),
        SafeTensors::deserialize(&b).unwrap(),
    );
    let mut names = ta.names();
    names.sort();
    assert_eq!(names, {
        let mut n = tb.names();
        n.sort();
        n
    });
    for name in names {
        assert_eq!(
            ta.tensor(name).unwrap().data(),
            tb.tensor(name).unwrap().data(),
            "{name}"
        );
    }
    // The generic loader finds the algorithm from the metadata.
    let mut any = agent::load(&path, &Backend::Ndarray.device()).unwrap();
    assert_eq!(any.algorithm(), "dqn");
    assert_eq!(
        any.act(&[0.3, -1.0, 0.1, 2.0], true).unwrap(),
        agent.act(&[0.3, -1.0, 0.1, 2.0], true).unwrap()
    );
}

#[test]
fn metadata_rebuilds_the_agent_on_its_own() {
    let d = dir("meta");
    let path = d.join("dqn.safetensors");
    small_dqn(1).save(&path).unwrap();
    let ckpt = Checkpoint::read(&path).unwrap();
    let m = &ckpt.metadata;
    assert_eq!(m.get(keys::FORMAT).unwrap(), cinder::checkpoint::FORMAT);
    assert_eq!(m.get(keys::ALGORITHM).unwrap(), "dqn");
    assert_eq!(m.get(keys::VERSION).unwrap(), env!("CARGO_PKG_VERSION"));
    let env: cinder::env::EnvSpec = m.get_json(keys::ENV).unwrap();
    assert_eq!(env.id, "CartPole-v1");
    assert_eq!(env.max_episode_steps, Some(500));
    let config: DqnConfig = m.get_json(keys::CONFIG).unwrap();
    assert_eq!(config.net_arch, vec![8, 8]);
    let obs_space: cinder::env::Space = m.get_json(keys::OBSERVATION_SPACE).unwrap();
    assert_eq!(obs_space.flat_dim(), 4);
}

#[test]
fn truncated_and_foreign_files_are_corrupt() {
    let d = dir("corrupt");
    let path = d.join("dqn.safetensors");
    small_dqn(0).save(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    for (name, content) in [
        ("truncated", bytes[..bytes.len() - 100].to_vec()),
        ("header-only", bytes[..20].to_vec()),
        ("text", b"this is not a checkpoint".to_vec()),
        ("empty", Vec::new()),
    ] {
        let p = d.join(name);
        std::fs::write(&p, content).unwrap();
        assert!(
            matches!(
                ckpt_err(Dqn::load(&p, &Backend::Flex.device()).err().unwrap()),
                CheckpointError::Corrupt { .. }
            ),
            "{name}"
        );
    }
    assert!(matches!(
        ckpt_err(
            Dqn::load(&d.join("missing"), &Backend::Flex.device())
                .err()
                .unwrap()
        ),
        CheckpointError::Io { .. }
    ));
}

#[test]
fn a_plain_safetensors_file_lacks_cinder_metadata() {
    let d = dir("plain");
    let path = d.join("plain.safetensors");
    let data = vec![0u8; 16];
    let view =
        safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![4], &data).unwrap();
    let meta: HashMap<String, String> = [("format".to_string(), "pt".to_string())].into();
    std::fs::write(
        &path,
        safetensors::serialize([("w", view)], Some(meta)).unwrap(),
    )
    .unwrap();
    match ckpt_err(agent::load(&path, &Backend::Flex.device()).err().unwrap()) {
        CheckpointError::MissingMetadata { key, .. } => assert_eq!(key, keys::FORMAT),
        other => panic!("{other}"),
    }
}

/// Rewrites a checkpoint's metadata value for `key` through `edit`, keeping the tensors.
fn rewrite_metadata(from: &Path, to: &Path, key: &str, edit: impl Fn(&str) -> String) {
    let bytes = std::fs::read(from).unwrap();
    let tensors = SafeTensors::deserialize(&bytes).unwrap();
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let mut meta = header.metadata().clone().unwrap();
    let value = edit(&meta[key]);
    meta.insert(key.to_string(), value);
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> =
        tensors.tensors().into_iter().collect();
    std::fs::write(to, safetensors::serialize(views, Some(meta)).unwrap()).unwrap();
}

#[test]
fn another_architecture_or_algorithm_is_refused() {
    let d = dir("arch");
    let path = d.join("dqn.safetensors");
    small_dqn(0).save(&path).unwrap();
    let wider = d.join("wider.safetensors");
    rewrite_metadata(&path, &wider, keys::CONFIG, |c| {
        c.replace("[8,8]", "[16,8]")
    });
    assert!(matches!(
        ckpt_err(Dqn::load(&wider, &Backend::Flex.device()).err().unwrap()),
        CheckpointError::Architecture { .. }
    ));
    let deeper = d.join("deeper.safetensors");
    rewrite_metadata(&path, &deeper, keys::CONFIG, |c| {
        c.replace("[8,8]", "[8,8,8]")
    });
    assert!(matches!(
        ckpt_err(Dqn::load(&deeper, &Backend::Flex.device()).err().unwrap()),
        CheckpointError::Architecture { .. }
    ));
    match ckpt_err(RandomAgent::load(&path).err().unwrap()) {
        CheckpointError::WrongAlgorithm {
            expected, found, ..
        } => {
            assert_eq!((expected.as_str(), found.as_str()), ("random", "dqn"));
        }
        other => panic!("{other}"),
    }
    let unknown = d.join("unknown.safetensors");
    rewrite_metadata(&path, &unknown, keys::ALGORITHM, |_| "trpo".into());
    assert!(matches!(
        agent::load(&unknown, &Backend::Flex.device()),
        Err(Error::Config(
            cinder::config::ConfigError::UnknownAlgorithm { .. }
        ))
    ));
    let garbled = d.join("garbled.safetensors");
    rewrite_metadata(&path, &garbled, keys::CONFIG, |_| "{not json".into());
    assert!(matches!(
        ckpt_err(Dqn::load(&garbled, &Backend::Flex.device()).err().unwrap()),
        CheckpointError::BadMetadata { .. }
    ));
}

#[test]
fn writes_are_atomic() {
    let d = dir("atomic");
    let path = d.join("model.safetensors");
    let agent = small_dqn(0);
    agent.save(&path).unwrap();
    let original = std::fs::read(&path).unwrap();
    // Overwriting replaces the file whole and leaves no temporary behind.
    small_dqn(1).save(&path).unwrap();
    assert_ne!(std::fs::read(&path).unwrap(), original);
    let leftovers: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(leftovers.len(), 1, "{leftovers:?}");
    // A save that cannot complete (the target is a non-empty directory) fails with an I/O
    // error and leaves what was there untouched.
    let blocked = d.join("blocked");
    std::fs::create_dir_all(blocked.join("inner")).unwrap();
    assert!(matches!(
        ckpt_err(agent.save(&blocked).err().unwrap()),
        CheckpointError::Io { .. }
    ));
    assert!(blocked.join("inner").is_dir());
    let leftovers = std::fs::read_dir(&d).unwrap().count();
    assert_eq!(leftovers, 2, "no temporary file survives a failed save");
}

#[test]
fn torch_layout_transposes_linear_weights() {
    let d = dir("torch");
    let (burn_path, torch_path) = (d.join("burn.safetensors"), d.join("torch.safetensors"));
    let agent = small_dqn(0);
    agent.save(&burn_path).unwrap();
    agent.save_torch_layout(&torch_path).unwrap();
    let (a, b) = (
        std::fs::read(&burn_path).unwrap(),
        std::fs::read(&torch_path).unwrap(),
    );
    let (burn, torch) = (
        SafeTensors::deserialize(&a).unwrap(),
        SafeTensors::deserialize(&b).unwrap(),
    );
    let w = burn.tensor("q_net.layers.0.weight").unwrap();
    let wt = torch.tensor("q_net.layers.0.weight").unwrap();
    assert_eq!(w.shape(), &[4, 8]);
    assert_eq!(wt.shape(), &[8, 4], "torch.nn.Linear stores [out, in]");
    let f = |bytes: &[u8]| -> Vec<f32> {
        bytes
            .chunks(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    };
    let (w, wt) = (f(w.data()), f(wt.data()));
    for i in 0..4 {
        for o in 0..8 {
            assert_eq!(w[i * 8 + o], wt[o * 4 + i]);
        }
    }
    assert_eq!(
        burn.tensor("q_net.layers.2.bias").unwrap().data(),
        torch.tensor("q_net.layers.2.bias").unwrap().data()
    );
    // The export is for Python; loading it back as an agent is refused with a clear error.
    assert!(matches!(
        ckpt_err(
            Dqn::load(&torch_path, &Backend::Flex.device())
                .err()
                .unwrap()
        ),
        CheckpointError::BadMetadata { .. }
    ));
}

#[test]
fn random_agent_checkpoint_round_trips() {
    let d = dir("random");
    let path = d.join("random.safetensors");
    let env = make("Pendulum-v1").unwrap();
    let mut agent = RandomAgent::new(RandomConfig { seed: 5 }, env.as_ref()).unwrap();
    agent.save(&path).unwrap();
    let mut loaded = RandomAgent::load(&path).unwrap();
    assert_eq!(loaded.action_space(), agent.action_space());
    assert_eq!(loaded.seed(), 5);
    let obs = [1.0, 0.0, 0.0];
    assert_eq!(
        loaded.act(&obs, true).unwrap(),
        agent.act(&obs, true).unwrap()
    );
}

#[test]
fn every_shipped_model_loads_and_is_named_after_its_algorithm_and_env() {
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let device = Backend::Flex.device();
    let mut count = 0;
    for entry in std::fs::read_dir(&models).unwrap().flatten() {
        let path = entry.path();
        if path.extension().is_none_or(|e| e != "safetensors") {
            continue;
        }
        let agent =
            agent::load(&path, &device).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let stem = path.file_stem().unwrap().to_string_lossy().into_owned();
        // A Gymnasium env's model is named without the `gym:` prefix (sac-HalfCheetah-v5); an
        // env with an observation mask names what the mask makes of it between the env's name
        // and version (mulvrep-HalfCheetahNoVel-v5 for gym:HalfCheetah-v5 without velocities).
        let spec = &agent.info().env;
        let env = spec.id.trim_start_matches(cinder::env::GYM_PREFIX);
        let plain = format!("{}-{env}", agent.algorithm());
        if spec.observation_mask.is_some() {
            let (name, version) = plain.rsplit_once('-').unwrap();
            assert!(
                stem.starts_with(name)
                    && stem.ends_with(&format!("-{version}"))
                    && stem.len() > plain.len(),
                "{}: a masked {env} model is named {name}<what the mask keeps>-{version}",
                path.display()
            );
        } else {
            assert_eq!(stem, plain, "{}", path.display());
        }
        count += 1;
    }
    assert!(count >= 12, "only {count} shipped models");
}

/// A checkpoint whose env spec names another env (RepeatPreviousEasy-v0's Discrete(4)
/// actions, for a CartPole DQN's 2): `eval` refuses it instead of evaluating on the wrong task,
/// and an env spec with an unknown key is a metadata error.
#[test]
fn a_checkpoint_whose_env_has_other_spaces_is_refused() {
    let d = dir("wrong-env");
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/dqn-CartPole-v1.safetensors");
    let agent = Dqn::load(&shipped, &Backend::Flex.device()).unwrap();
    let env = cinder::env::make("RepeatPreviousEasy-v0").unwrap();
    let err = agent.info().check_env(env.as_ref()).unwrap_err();
    assert!(matches!(err, cinder::Error::EnvMismatch { .. }), "{err}");
    let same = cinder::env::make("CartPole-v1").unwrap();
    agent.info().check_env(same.as_ref()).unwrap();
    // The same through the CLI, on a file whose `cinder.env` was rewritten.
    let bytes = std::fs::read(&shipped).unwrap();
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let mut meta = header.metadata().clone().unwrap();
    let rewrite = |meta: &HashMap<String, String>, out: &Path| {
        let tensors = SafeTensors::deserialize(&bytes).unwrap();
        let views: Vec<(String, safetensors::tensor::TensorView)> = tensors.tensors();
        std::fs::write(
            out,
            safetensors::serialize(views, Some(meta.clone())).unwrap(),
        )
        .unwrap();
    };
    meta.insert(keys::ENV.into(), r#"{"id":"RepeatPreviousEasy-v0"}"#.into());
    let wrong = d.join("wrong.safetensors");
    rewrite(&meta, &wrong);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_cinder"))
        .args(["eval", wrong.to_str().unwrap(), "--episodes", "1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("the agent was built for the"), "{stderr}");
    meta.insert(
        keys::ENV.into(),
        r#"{"id":"CartPole-v1","max_episode_steps":500,"seed_offset":3}"#.into(),
    );
    let unknown = d.join("unknown.safetensors");
    rewrite(&meta, &unknown);
    let err = ckpt_err(Dqn::load(&unknown, &Backend::Flex.device()).err().unwrap());
    assert!(err.to_string().contains("seed_offset"), "{err}");
}
