//! Algorithm ids → constructors and loaders, for the CLI and other run-time choosers.

use std::path::Path;

use burn::tensor::Device;
use serde::de::DeserializeOwned;

use super::{
    A2c, A2cConfig, ActorCritic, ActorCriticConfig, Agent, Bc, BcConfig, CtrlSr, CtrlSrConfig,
    Ddpg, DiffSr, DiffSrConfig, Dqn, DqnConfig, Lqr, LqrConfig, MuLvRep, MuLvRepConfig,
    MuLvRepDiscrete, Powr, PowrConfig, Ppo, PpoConfig, QLearning, QLearningConfig, RandomAgent,
    RandomConfig, Reinforce, ReinforceConfig, Sac, SacConfig, Spede, SpedeConfig, Speder, Td3,
    ddpg, td3,
};
use crate::checkpoint::Checkpoint;
use crate::config::{ConfigError, Preset, merge_onto, parse_table};
use crate::env::{Env, Space};
use crate::error::Result;

/// The DDPG/TD3 core's id for `algorithm`: `td3` for TD3, `ddpg` for anything else.
fn actor_critic_id(algorithm: &str) -> &'static str {
    match algorithm {
        Td3::ID => Td3::ID,
        _ => Ddpg::ID,
    }
}

// DDPG and TD3 share one agent type and one config type; choosing between them by id belongs
// here, so that the core and the two algorithm files need not know each other.
impl ActorCriticConfig {
    /// The defaults of algorithm `algo` (TD3's for `td3`, DDPG's otherwise).
    pub fn defaults(algo: &str) -> Self {
        match actor_critic_id(algo) {
            Td3::ID => td3::defaults(),
            _ => ddpg::defaults(),
        }
    }

    /// The `[agent]` table of the embedded preset `<algo>-<env>` over the algorithm's defaults.
    pub fn from_preset(algo: &str, env: &str) -> Result<Self> {
        let preset = Preset::embedded(algo, env)?;
        Ok(merge_onto(
            &Self::defaults(algo),
            &preset.agent,
            &format!("preset {algo}-{env}"),
        )?)
    }
}

impl ActorCritic {
    /// A fresh agent running `algorithm` (`"ddpg"` or `"td3"`) for `env`, which must have a
    /// bounded Box action space.
    pub fn new(
        algorithm: &str,
        config: ActorCriticConfig,
        env: &dyn Env,
        device: &Device,
    ) -> Result<Self> {
        Self::create(actor_critic_id(algorithm), config, env, device)
    }

    /// Rebuilds a saved DDPG or TD3 agent (`algorithm` must match the file).
    pub fn load(algorithm: &str, path: &Path, device: &Device) -> Result<Self> {
        Self::load_as(actor_critic_id(algorithm), path, device)
    }
}

/// Builds a fresh agent from an `[agent]` table, the source's name (for errors), a seed
/// override, the env and the device.
type BuildFn = fn(&toml::Table, &str, Option<u64>, &dyn Env, &Device) -> Result<Box<dyn Agent>>;

/// An algorithm the registry knows: its id, a fresh agent from an `[agent]` table (with the
/// seed override), a saved agent from a checkpoint, and the history window its config needs.
struct Algorithm {
    id: &'static str,
    build: BuildFn,
    load: fn(&Path, &Device) -> Result<Box<dyn Agent>>,
    window: fn(&toml::Table, &str) -> Result<Option<usize>>,
}

/// A config with a seed the CLI's `--seed` overrides.
trait Seeded: DeserializeOwned {
    fn seed_mut(&mut self) -> &mut u64;
}

macro_rules! seeded {
    ($($config:ty),*) => {$(
        impl Seeded for $config {
            fn seed_mut(&mut self) -> &mut u64 {
                &mut self.seed
            }
        }
    )*};
}
seeded!(
    A2cConfig,
    BcConfig,
    DqnConfig,
    ActorCriticConfig,
    LqrConfig,
    DiffSrConfig,
    CtrlSrConfig,
    SpedeConfig,
    MuLvRepConfig,
    PowrConfig,
    PpoConfig,
    QLearningConfig,
    ReinforceConfig,
    SacConfig,
    RandomConfig
);

/// The `[agent]` table parsed as `C` (defaults for missing keys), with `seed` overriding the
/// table's. The seed is set on the parsed config, not in the table: TOML integers are i64,
/// seeds are u64.
fn config<C: Seeded>(table: &toml::Table, algo: &str, seed: Option<u64>) -> Result<C> {
    let mut config: C = parse_table(table, &format!("[agent] config of {algo}"))?;
    if let Some(seed) = seed {
        *config.seed_mut() = seed;
    }
    Ok(config)
}

/// No history window.
fn no_window(_: &toml::Table, _: &str) -> Result<Option<usize>> {
    Ok(None)
}

/// The registry: one row per algorithm id.
const REGISTRY: [Algorithm; 17] = [
    Algorithm {
        id: A2c::ID,
        build: |t, a, s, env, d| Ok(Box::new(A2c::new(config(t, a, s)?, env, d)?)),
        load: |path, d| Ok(Box::new(A2c::load(path, d)?)),
        window: no_window,
    },
    Algorithm {
        id: Bc::ID,
        build: |t, a, s, env, d| Ok(Box::new(Bc::new(config(t, a, s)?, env, d)?)),
        load: |path, d| Ok(Box::new(Bc::load(path, d)?)),
        window: no_window,
    },
    Algorithm {
        id: CtrlSr::ID,
        build: |t, a, s, env, d| Ok(Box::new(CtrlSr::new(config(t, a, s)?, env, d)?)),
        load: |path, d| Ok(Box::new(CtrlSr::load(path, d)?)),
        window: no_window,
    },
    Algorithm {
        id: Ddpg::ID,
        build: build_actor_critic,
        load: |path, d| Ok(Box::new(Ddpg::load(path, d)?)),
        window: no_window,
    },
    Algorithm {
        id: DiffSr::ID,
        build: |t, a, s, env, d| Ok(Box::new(DiffSr::new(config(t, a, s)?, env, d)?)),
        load: |path, d| Ok(Box::new(DiffSr::load(path, d)?)),
        window: no_window,
    },
    Algorithm {
        id: Dqn::ID,
        build: |t, a, s, env, d| Ok(Box::new(Dqn::new(config(t, a, s)?, env, d)?)),
        load: |path, d| Ok(Box::new(Dqn::load(path, d)?)),
        window: |t, a| {
            Ok(config::<DqnConfig>(t, a, None)?
                .recurrent
                .map(|r| r.window_len))
        },
    },
    Algorithm {
        id: Lqr::ID,
        build: |t, a, s, env, d| Ok(Box::new(Lqr::new(config(t, a, s)?, env, d)?)),
        load: |path, d| Ok(Box::new(Lqr::load(path, d)?)),
        window: no_window,
    },
    Algorithm {
        id: MuLvRep::ID,
        build: build_mulvrep,
        load: load_mulvrep,
        window: |t, a| Ok(Some(config::<MuLvRepConfig>(t, a, None)?.window_len)),
    },
    Algorithm {
        id: Powr::ID,
        build: |t, a, s, env, d| Ok(Box::new(Powr::new(config(t, a, s)?, env, d)?)),
        load: |path, d| Ok(Box::new(Powr::load(path, d)?)),
        window: no_window,
    },
    Algorithm {
        id: Ppo::ID,
        build: |t, a, s, env, d| Ok(Box::new(Ppo::new(config(t, a, s)?, env, d)?)),
        load: |path, d| Ok(Box::new(Ppo::load(path, d)?)),
        window: no_window,
    },
    Algorithm {
        id: QLearning::ID,
        build: |t, a, s, env, d| Ok(Box::new(QLearning::new(config(t, a, s)?, env, d)?)),
        load: |path, d| Ok(Box::new(QLearning::load(path, d)?)),
        window: no_window,
    },
    Algorithm {
        id: RandomAgent::ID,
        build: |t, a, s, env, _| Ok(Box::new(RandomAgent::new(config(t, a, s)?, env)?)),
        load: |path, _| Ok(Box::new(RandomAgent::load(path)?)),
        window: no_window,
    },
    Algorithm {
        id: Reinforce::ID,
        build: |t, a, s, env, d| Ok(Box::new(Reinforce::new(config(t, a, s)?, env, d)?)),
        load: |path, d| Ok(Box::new(Reinforce::load(path, d)?)),
        window: no_window,
    },
    Algorithm {
        id: Sac::ID,
        build: |t, a, s, env, d| Ok(Box::new(Sac::new(config(t, a, s)?, env, d)?)),
        load: |path, d| Ok(Box::new(Sac::load(path, d)?)),
        window: no_window,
    },
    Algorithm {
        id: Spede::ID,
        build: |t, a, s, env, d| Ok(Box::new(Spede::new(config(t, a, s)?, env, d)?)),
        load: |path, d| Ok(Box::new(Spede::load(path, d)?)),
        window: no_window,
    },
    Algorithm {
        id: Speder::ID,
        build: |t, a, s, env, d| Ok(Box::new(Speder::new(config(t, a, s)?, env, d)?)),
        load: |path, d| Ok(Box::new(Speder::load(path, d)?)),
        window: no_window,
    },
    Algorithm {
        id: Td3::ID,
        build: build_actor_critic,
        load: |path, d| Ok(Box::new(Td3::load(path, d)?)),
        window: no_window,
    },
];

/// The ids of [`REGISTRY`], in its order.
const fn ids<const N: usize>(table: &[Algorithm; N]) -> [&'static str; N] {
    let mut out = [""; N];
    let mut i = 0;
    while i < N {
        out[i] = table[i].id;
        i += 1;
    }
    out
}

/// The algorithm ids `build` and `load` know.
pub const ALGORITHMS: &[&str] = &ids(&REGISTRY);

/// DDPG or TD3: the `[agent]` table over that algorithm's defaults.
fn build_actor_critic(
    table: &toml::Table,
    algo: &str,
    seed: Option<u64>,
    env: &dyn Env,
    device: &Device,
) -> Result<Box<dyn Agent>> {
    let source = format!("[agent] config of {algo}");
    let mut config: ActorCriticConfig =
        merge_onto(&ActorCriticConfig::defaults(algo), table, &source)?;
    config.seed = seed.unwrap_or(config.seed);
    Ok(Box::new(ActorCritic::new(algo, config, env, device)?))
}

/// μLV-Rep: the discrete agent for a `Discrete` action space, the TD3 one otherwise.
fn build_mulvrep(
    table: &toml::Table,
    algo: &str,
    seed: Option<u64>,
    env: &dyn Env,
    device: &Device,
) -> Result<Box<dyn Agent>> {
    let config: MuLvRepConfig = config(table, algo, seed)?;
    if env.action_space().n().is_some() {
        return Ok(Box::new(MuLvRepDiscrete::new(config, env, device)?));
    }
    Ok(Box::new(MuLvRep::new(config, env, device)?))
}

/// A μLV-Rep checkpoint: discrete or continuous by its action space.
fn load_mulvrep(path: &Path, device: &Device) -> Result<Box<dyn Agent>> {
    let metadata = Checkpoint::read_metadata(path)?;
    let actions: Space = metadata.get_json(crate::checkpoint::keys::ACTION_SPACE)?;
    if actions.n().is_some() {
        return Ok(Box::new(MuLvRepDiscrete::load(path, device)?));
    }
    Ok(Box::new(MuLvRep::load(path, device)?))
}

fn unknown(algo: &str) -> ConfigError {
    ConfigError::UnknownAlgorithm {
        algo: algo.to_string(),
        known: ALGORITHMS.join(", "),
    }
}

fn entry(algo: &str) -> Result<&'static Algorithm> {
    REGISTRY
        .iter()
        .find(|a| a.id == algo)
        .ok_or_else(|| unknown(algo).into())
}

/// Builds a fresh agent of `algo` for `env` from its `[agent]` config table (defaults for
/// missing keys), with `seed` overriding the table's seed when given.
pub fn build(
    algo: &str,
    config: &toml::Table,
    seed: Option<u64>,
    env: &dyn Env,
    device: &Device,
) -> Result<Box<dyn Agent>> {
    (entry(algo)?.build)(config, algo, seed, env, device)
}

/// The history-window length an algorithm's config needs its env wrapped in
/// ([`HistoryWindow`](crate::env::wrappers::HistoryWindow)), if any.
pub fn required_window(algo: &str, config: &toml::Table) -> Result<Option<usize>> {
    match REGISTRY.iter().find(|a| a.id == algo) {
        Some(a) => (a.window)(config, algo),
        None => Ok(None),
    }
}

/// Rebuilds the agent saved at `path`, whatever its algorithm.
pub fn load(path: &Path, device: &Device) -> Result<Box<dyn Agent>> {
    // The header names the algorithm; its loader reads and validates the whole file once.
    let metadata = Checkpoint::read_metadata(path)?;
    (entry(metadata.algorithm()?)?.load)(path, device)
}
