//! Algorithm ids → constructors and loaders, for the CLI and other run-time choosers.

use std::path::Path;

use burn::tensor::Device;

use super::{
    ActorCritic, ActorCriticConfig, Agent, Bc, BcConfig, CtrlSr, CtrlSrConfig, Ddpg, DiffSr,
    DiffSrConfig, Dqn, DqnConfig, Lqr, LqrConfig, MuLvRep, MuLvRepConfig, MuLvRepDiscrete, Powr,
    PowrConfig, QLearning, QLearningConfig, RandomAgent, RandomConfig, Reinforce, ReinforceConfig,
    Sac, SacConfig, Spede, SpedeConfig, Speder, SpederConfig, Td3, ddpg, td3,
};
use crate::checkpoint::Checkpoint;
use crate::config::{ConfigError, Preset, merge_onto, parse_table};
use crate::env::{Env, Space};
use crate::error::Result;

/// The algorithm ids `build` and `load` know.
pub const ALGORITHMS: &[&str] = &[
    Bc::ID,
    CtrlSr::ID,
    Ddpg::ID,
    DiffSr::ID,
    Dqn::ID,
    Lqr::ID,
    MuLvRep::ID,
    Powr::ID,
    QLearning::ID,
    RandomAgent::ID,
    Reinforce::ID,
    Sac::ID,
    Spede::ID,
    Speder::ID,
    Td3::ID,
];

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
        Self::load_checkpoint(actor_critic_id(algorithm), path, device)
    }
}

fn unknown(algo: &str) -> ConfigError {
    ConfigError::UnknownAlgorithm {
        algo: algo.to_string(),
        known: ALGORITHMS.join(", "),
    }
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
    let source = format!("[agent] config of {algo}");
    let table = config.clone();
    // The seed is set on the parsed config, not in the table: TOML integers are i64, seeds
    // are u64.
    let seeded = |own: u64| seed.unwrap_or(own);
    match algo {
        Bc::ID => {
            let mut config: BcConfig = parse_table(&table, &source)?;
            config.seed = seeded(config.seed);
            Ok(Box::new(Bc::new(config, env, device)?))
        }
        Dqn::ID => {
            let mut config: DqnConfig = parse_table(&table, &source)?;
            config.seed = seeded(config.seed);
            Ok(Box::new(Dqn::new(config, env, device)?))
        }
        Ddpg::ID | Td3::ID => {
            let mut config: ActorCriticConfig =
                merge_onto(&ActorCriticConfig::defaults(algo), &table, &source)?;
            config.seed = seeded(config.seed);
            Ok(Box::new(ActorCritic::new(algo, config, env, device)?))
        }
        Lqr::ID => {
            let mut config: LqrConfig = parse_table(&table, &source)?;
            config.seed = seeded(config.seed);
            Ok(Box::new(Lqr::new(config, env, device)?))
        }
        DiffSr::ID => {
            let mut config: DiffSrConfig = parse_table(&table, &source)?;
            config.seed = seeded(config.seed);
            Ok(Box::new(DiffSr::new(config, env, device)?))
        }
        CtrlSr::ID => {
            let mut config: CtrlSrConfig = parse_table(&table, &source)?;
            config.seed = seeded(config.seed);
            Ok(Box::new(CtrlSr::new(config, env, device)?))
        }
        Spede::ID => {
            let mut config: SpedeConfig = parse_table(&table, &source)?;
            config.seed = seeded(config.seed);
            Ok(Box::new(Spede::new(config, env, device)?))
        }
        Speder::ID => {
            let mut config: SpederConfig = parse_table(&table, &source)?;
            config.seed = seeded(config.seed);
            Ok(Box::new(Speder::new(config, env, device)?))
        }
        MuLvRep::ID => {
            let mut config: MuLvRepConfig = parse_table(&table, &source)?;
            config.seed = seeded(config.seed);
            if env.action_space().n().is_some() {
                return Ok(Box::new(MuLvRepDiscrete::new(config, env, device)?));
            }
            Ok(Box::new(MuLvRep::new(config, env, device)?))
        }
        Powr::ID => {
            let mut config: PowrConfig = parse_table(&table, &source)?;
            config.seed = seeded(config.seed);
            Ok(Box::new(Powr::new(config, env, device)?))
        }
        QLearning::ID => {
            let mut config: QLearningConfig = parse_table(&table, &source)?;
            config.seed = seeded(config.seed);
            Ok(Box::new(QLearning::new(config, env, device)?))
        }
        Reinforce::ID => {
            let mut config: ReinforceConfig = parse_table(&table, &source)?;
            config.seed = seeded(config.seed);
            Ok(Box::new(Reinforce::new(config, env, device)?))
        }
        Sac::ID => {
            let mut config: SacConfig = parse_table(&table, &source)?;
            config.seed = seeded(config.seed);
            Ok(Box::new(Sac::new(config, env, device)?))
        }
        RandomAgent::ID => {
            let mut config: RandomConfig = parse_table(&table, &source)?;
            config.seed = seeded(config.seed);
            Ok(Box::new(RandomAgent::new(config, env)?))
        }
        other => Err(unknown(other).into()),
    }
}

/// The history-window length an algorithm's config needs its env wrapped in
/// ([`HistoryWindow`](crate::env::wrappers::HistoryWindow)), if any.
pub fn required_window(algo: &str, config: &toml::Table) -> Result<Option<usize>> {
    match algo {
        MuLvRep::ID => {
            let config: MuLvRepConfig = parse_table(config, &format!("[agent] config of {algo}"))?;
            Ok(Some(config.window_len))
        }
        Dqn::ID => {
            let config: DqnConfig = parse_table(config, &format!("[agent] config of {algo}"))?;
            Ok(config.recurrent.map(|r| r.window_len))
        }
        _ => Ok(None),
    }
}

/// Rebuilds the agent saved at `path`, whatever its algorithm.
pub fn load(path: &Path, device: &Device) -> Result<Box<dyn Agent>> {
    // The header names the algorithm; its loader reads and validates the whole file once.
    let metadata = Checkpoint::read_metadata(path)?;
    match metadata.algorithm()? {
        Bc::ID => Ok(Box::new(Bc::load(path, device)?)),
        Dqn::ID => Ok(Box::new(Dqn::load(path, device)?)),
        Reinforce::ID => Ok(Box::new(Reinforce::load(path, device)?)),
        MuLvRep::ID => {
            let actions: Space = metadata.get_json(crate::checkpoint::keys::ACTION_SPACE)?;
            if actions.n().is_some() {
                return Ok(Box::new(MuLvRepDiscrete::load(path, device)?));
            }
            Ok(Box::new(MuLvRep::load(path, device)?))
        }
        DiffSr::ID => Ok(Box::new(DiffSr::load(path, device)?)),
        Lqr::ID => Ok(Box::new(Lqr::load(path, device)?)),
        CtrlSr::ID => Ok(Box::new(CtrlSr::load(path, device)?)),
        Spede::ID => Ok(Box::new(Spede::load(path, device)?)),
        Speder::ID => Ok(Box::new(Speder::load(path, device)?)),
        Powr::ID => Ok(Box::new(Powr::load(path, device)?)),
        QLearning::ID => Ok(Box::new(QLearning::load(path, device)?)),
        Sac::ID => Ok(Box::new(Sac::load(path, device)?)),
        algo @ (Ddpg::ID | Td3::ID) => Ok(Box::new(ActorCritic::load(algo, path, device)?)),
        RandomAgent::ID => Ok(Box::new(RandomAgent::load(path)?)),
        other => Err(unknown(other).into()),
    }
}
