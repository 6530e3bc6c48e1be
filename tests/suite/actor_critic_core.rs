//! The shared actor-critic core behaves bit for bit as it did before it left `ddpg.rs`.
//!
//! Seeded short runs of every agent on the core (DDPG, TD3, SAC twice, Diff-SR, μLV-Rep and
//! LV-Rep) are recorded as text — every update's losses, the final deterministic evaluation, a
//! few exploring actions, the checkpoint's tensor names, shapes and value hashes and its
//! metadata, and the training state's keys — and compared line by line with
//! `tests/fixtures/actor_critic_core.txt`, which the ignored test `generate_fixture` wrote from
//! the code before the refactor:
//!
//! ```text
//! cargo test --release --test suite actor_critic_core::generate_fixture -- --ignored
//! ```
//!
//! Bit-exact results hold only between machines whose kernels take the same SIMD path (GEMM and
//! reductions sum in another order with AVX-512 than with AVX2), so the fixture records its
//! machine's level and the comparison is skipped, saying so, on a machine of another level.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use cinder::agent::{
    ActorCriticConfig, Agent, Ddpg, DiffSr, DiffSrConfig, Experience, MuLvRep, MuLvRepConfig, Sac,
    SacConfig, Td3,
};
use cinder::config::Backend;
use cinder::env::wrappers::HistoryWindow;
use cinder::env::{Env, make};
use cinder::train::TrainingState;
use cinder::train::evaluate;
use cinder::train::noise::NoiseConfig;
use safetensors::SafeTensors;

const FIXTURE: &str = "tests/fixtures/actor_critic_core.txt";

/// FNV-1a, 64 bits: a stable hash needing no dependency.
fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// The SIMD level the numeric kernels dispatch to at run time.
fn simd_level() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        let v4 = is_x86_feature_detected!("avx512f")
            && is_x86_feature_detected!("avx512bw")
            && is_x86_feature_detected!("avx512cd")
            && is_x86_feature_detected!("avx512dq")
            && is_x86_feature_detected!("avx512vl");
        // Without the crate's `avx512` feature the AVX-512 GEMM kernels are not compiled in.
        if v4 && cfg!(feature = "avx512") {
            return "x86-64-v4";
        }
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            return "x86-64-v3";
        }
    }
    "other"
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cinder-core-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Trains `agent` for `steps` env steps as the training loop does and records what it did.
fn record(name: &str, agent: &mut dyn Agent, env: &mut dyn Env, steps: u64) -> String {
    let mut out = format!("run {name}\n");
    let mut obs = env.reset(Some(agent.seed()));
    for step in 1..=steps {
        let action = agent.explore(&obs).unwrap();
        let outcome = env.step(&action).unwrap();
        let losses = agent
            .observe(&Experience {
                observation: &obs,
                action: &action,
                reward: outcome.reward,
                next_observation: &outcome.observation,
                terminated: outcome.terminated,
                truncated: outcome.truncated,
            })
            .unwrap();
        if !losses.is_empty() {
            write!(out, "{step}").unwrap();
            for (loss, value) in losses {
                write!(out, " {loss}={value:?}").unwrap();
            }
            out.push('\n');
        }
        obs = if outcome.done() {
            env.reset(None)
        } else {
            outcome.observation
        };
    }
    let eval = evaluate(agent, env, 2, 100, true).unwrap();
    writeln!(out, "eval {:?} {:?}", eval.mean, eval.std).unwrap();
    // Exploring actions after training: the noise streams and the policy's own sampling.
    let obs = env.reset(Some(7));
    for _ in 0..3 {
        writeln!(out, "explore {:?}", agent.explore(&obs).unwrap().to_vec()).unwrap();
        writeln!(out, "sample {:?}", agent.act(&obs, false).unwrap().to_vec()).unwrap();
    }

    let dir = tmp(name);
    let path = dir.join("agent.safetensors");
    agent.save(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let tensors = SafeTensors::deserialize(&bytes).unwrap();
    let mut views = tensors.tensors();
    views.sort_by(|a, b| a.0.cmp(&b.0));
    for (tensor, view) in views {
        writeln!(
            out,
            "tensor {tensor} {:?} {:?} {:016x}",
            view.dtype(),
            view.shape(),
            fnv(view.data())
        )
        .unwrap();
    }
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let metadata: BTreeMap<_, _> = header
        .metadata()
        .clone()
        .unwrap_or_default()
        .into_iter()
        .collect();
    for (key, value) in metadata {
        writeln!(out, "meta {key} {value}").unwrap();
    }

    // The training state's keys (module records carry run-dependent parameter ids, so only
    // their names are compared; values such as random streams are compared by hash).
    let mut state = TrainingState::new(false);
    agent.save_training_state(&mut state).unwrap();
    let state_dir = cinder::train::resume::write_checkpoint(&dir, 1, &state).unwrap();
    let bytes = std::fs::read(state_dir.join("state.safetensors")).unwrap();
    let tensors = SafeTensors::deserialize(&bytes).unwrap();
    let mut names = tensors.names();
    names.sort();
    writeln!(out, "state-entries {}", names.join(" ")).unwrap();
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let metadata: BTreeMap<_, _> = header
        .metadata()
        .clone()
        .unwrap_or_default()
        .into_iter()
        .collect();
    for (key, value) in metadata {
        writeln!(out, "state-value {key} {:016x}", fnv(value.as_bytes())).unwrap();
    }
    let _ = std::fs::remove_dir_all(&dir);
    out
}

fn pendulum() -> Box<dyn Env> {
    make("Pendulum-v1").unwrap()
}

fn windowed(id: &str, len: usize) -> Box<dyn Env> {
    Box::new(HistoryWindow::new(make(id).unwrap(), len).unwrap())
}

/// Tiny DDPG/TD3 networks, 200 warm-up steps, batch 32.
fn small(config: ActorCriticConfig) -> ActorCriticConfig {
    ActorCriticConfig {
        learning_starts: 200,
        batch_size: 32,
        gamma: 0.98,
        actor_arch: vec![32, 32],
        critic_arch: vec![32, 32],
        ..config
    }
}

fn small_sac(seed: u64) -> SacConfig {
    SacConfig {
        seed,
        learning_rate: 1e-3,
        learning_starts: 200,
        batch_size: 32,
        actor_arch: vec![32, 32],
        critic_arch: vec![32, 32],
        ..SacConfig::default()
    }
}

fn small_diffsr(seed: u64) -> DiffSrConfig {
    DiffSrConfig {
        seed,
        feature_dim: 16,
        psi_hidden: vec![32],
        score_hidden: vec![32],
        reward_hidden: 16,
        critic_fourier: 16,
        critic_hidden: vec![16],
        actor_arch: vec![32],
        learning_starts: 200,
        batch_size: 32,
        ..DiffSrConfig::default()
    }
}

fn small_mulvrep(seed: u64) -> MuLvRepConfig {
    MuLvRepConfig {
        seed,
        d_model: 16,
        d_ff: 32,
        n_heads: 2,
        latent_dim: 8,
        repr_hidden: vec![32],
        num_noise: 4,
        actor_arch: vec![32],
        critic_arch: vec![32],
        learning_starts: 200,
        batch_size: 32,
        ..MuLvRepConfig::default()
    }
}

/// Every run, in fixture order, after the machine's SIMD level.
fn all_runs() -> String {
    let device = Backend::Flex.device();
    let mut out = format!("simd {}\n", simd_level());

    // DDPG with Ornstein–Uhlenbeck noise, two gradient steps every second env step.
    let config = small(ActorCriticConfig {
        seed: 3,
        action_noise: NoiseConfig::OrnsteinUhlenbeck {
            sigma: 0.5,
            theta: 0.15,
            dt: 1e-2,
        },
        train_freq: 2,
        gradient_steps: 2,
        ..ActorCriticConfig::ddpg()
    });
    let mut env = pendulum();
    let mut agent = Ddpg::agent(config, env.as_ref(), &device).unwrap();
    out += &record("ddpg", &mut agent, env.as_mut(), 600);

    // TD3: twin critics, smoothing, delay 2, Gaussian noise.
    let config = small(ActorCriticConfig {
        seed: 0,
        action_noise: NoiseConfig::Gaussian { sigma: 0.1 },
        ..ActorCriticConfig::defaults(Td3::ID)
    });
    let mut env = pendulum();
    let mut agent = Td3::agent(config, env.as_ref(), &device).unwrap();
    out += &record("td3", &mut agent, env.as_mut(), 600);

    // SAC with the learned temperature.
    let mut env = pendulum();
    let mut agent = Sac::new(small_sac(1), env.as_ref(), &device).unwrap();
    out += &record("sac", &mut agent, env.as_mut(), 600);

    // SAC with a fixed α, three critics, delayed targets, two gradient steps per round.
    let config = SacConfig {
        learn_ent_coef: false,
        ent_coef_init: 0.2,
        n_critics: 3,
        target_update_interval: 2,
        train_freq: 2,
        gradient_steps: 2,
        ..small_sac(2)
    };
    let mut env = pendulum();
    let mut agent = Sac::new(config, env.as_ref(), &device).unwrap();
    out += &record("sac-fixed-alpha", &mut agent, env.as_mut(), 500);

    let mut env = pendulum();
    let mut agent = DiffSr::new(small_diffsr(0), env.as_ref(), &device).unwrap();
    out += &record("diffsr", &mut agent, env.as_mut(), 450);

    let mut env = windowed("PendulumNoVel-v1", 4);
    let mut agent = MuLvRep::new(small_mulvrep(0), env.as_ref(), &device).unwrap();
    out += &record("mulvrep", &mut agent, env.as_mut(), 400);

    // LV-Rep: window 1, the layer-normalised actor with its own step size.
    let config = MuLvRepConfig {
        window_len: 1,
        actor_layer_norm: true,
        actor_learning_rate: Some(3e-4),
        ..small_mulvrep(1)
    };
    let mut env = windowed("Pendulum-v1", 1);
    let mut agent = MuLvRep::new(config, env.as_ref(), &device).unwrap();
    out += &record("lvrep", &mut agent, env.as_mut(), 400);
    out
}

fn fixture_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(FIXTURE)
}

/// The fixture without its comment lines.
fn fixture_body(text: &str) -> Vec<&str> {
    text.lines().filter(|l| !l.starts_with('#')).collect()
}

#[test]
fn seeded_short_runs_match_the_fixture_exactly() {
    let text = std::fs::read_to_string(fixture_path()).unwrap();
    let expected = fixture_body(&text);
    let level = format!("simd {}", simd_level());
    if expected.first() != Some(&level.as_str()) {
        eprintln!(
            "skipped: the fixture was recorded with `{}`, this machine has `{level}`",
            expected.first().unwrap_or(&"nothing")
        );
        return;
    }
    let actual = all_runs();
    let actual: Vec<&str> = actual.lines().collect();
    let mut run = "";
    for (i, (a, e)) in actual.iter().zip(&expected).enumerate() {
        if let Some(name) = e.strip_prefix("run ") {
            run = name;
        }
        assert_eq!(a, e, "{run}: line {i} of the fixture's body differs");
    }
    assert_eq!(actual.len(), expected.len(), "number of lines");
}

/// Writes the fixture from the current code (run on the code before the refactor).
#[test]
#[ignore]
fn generate_fixture() {
    let mut text = String::from(
        "# Seeded short runs of the agents on the shared actor-critic core, recorded by\n\
         # `cargo test --release --test suite actor_critic_core::generate_fixture -- --ignored` on the\n\
         # code before the core moved out of src/agent/ddpg.rs (commit 3206c52); Diff-SR's\n\
         # lines again when its exp, sin and cos moved to vectorised kernels, and μLV-Rep's\n\
         # when its transformer's linear maps became one product over all tokens (the other\n\
         # agents' lines unchanged each time). Re-recorded whole on an AVX2 machine\n\
         # (x86-64-v3) when μLV-Rep's attention softmax moved to the vectorised exp: there\n\
         # every other agent's lines equal the previous code's. Compared line by line by\n\
         # tests/suite/actor_critic_core.rs; lines starting with # are ignored.\n",
    );
    text += &all_runs();
    std::fs::write(fixture_path(), text).unwrap();
}
