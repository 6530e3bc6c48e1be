//! The uniform-random policy: a baseline, and the agent that lets `train`/`eval`/`act` run
//! end to end.

use std::path::Path;

use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use super::{Agent, Experience, Loss};
use crate::checkpoint::{self, Checkpoint, Metadata, keys};
use crate::env::{Action, Env, EnvSpec, Space};
use crate::error::{Result, check_observation};

/// The random agent's config.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RandomConfig {
    /// Seed of the action stream.
    pub seed: u64,
}

/// Samples actions uniformly from the action space (ignores `deterministic`: the uniform
/// policy has no mode).
pub struct RandomAgent {
    config: RandomConfig,
    env: EnvSpec,
    observation_space: Space,
    action_space: Space,
    rng: Xoshiro256PlusPlus,
    steps: u64,
}

impl RandomAgent {
    /// Algorithm id.
    pub const ID: &'static str = "random";

    /// A random agent for `env`'s spaces.
    pub fn new(config: RandomConfig, env: &dyn Env) -> Self {
        Self::from_parts(
            config,
            env.spec(),
            env.observation_space().clone(),
            env.action_space().clone(),
            0,
        )
    }

    fn from_parts(
        config: RandomConfig,
        env: EnvSpec,
        observation_space: Space,
        action_space: Space,
        steps: u64,
    ) -> Self {
        Self {
            rng: Xoshiro256PlusPlus::seed_from_u64(config.seed),
            config,
            env,
            observation_space,
            action_space,
            steps,
        }
    }

    /// Rebuilds a saved random agent.
    pub fn load(path: &Path) -> Result<Self> {
        let ckpt = Checkpoint::read(path)?;
        let meta = &ckpt.metadata;
        meta.expect_algorithm(Self::ID)?;
        Ok(Self::from_parts(
            meta.get_json(keys::CONFIG)?,
            meta.get_json(keys::ENV)?,
            meta.get_json(keys::OBSERVATION_SPACE)?,
            meta.get_json(keys::ACTION_SPACE)?,
            meta.get_json(keys::STEP)?,
        ))
    }

    fn metadata(&self) -> Metadata {
        let mut m = Metadata::new(Self::ID);
        m.insert_json(keys::CONFIG, &self.config);
        m.insert_json(keys::ENV, &self.env);
        m.insert_json(keys::OBSERVATION_SPACE, &self.observation_space);
        m.insert_json(keys::ACTION_SPACE, &self.action_space);
        m.insert_json(keys::STEP, &self.steps);
        m.insert_json(keys::SEED, &self.config.seed);
        m
    }
}

impl Agent for RandomAgent {
    fn algorithm(&self) -> &'static str {
        Self::ID
    }

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn seed(&self) -> u64 {
        self.config.seed
    }

    fn steps_trained(&self) -> u64 {
        self.steps
    }

    fn act(&mut self, observation: &[f32], _deterministic: bool) -> Result<Action> {
        check_observation(observation, self.observation_space.flat_dim())?;
        Ok(self.action_space.sample(&mut self.rng))
    }

    fn observe(&mut self, _experience: &Experience<'_>) -> Result<Vec<Loss>> {
        self.steps += 1;
        Ok(Vec::new())
    }

    fn save(&self, path: &Path) -> Result<()> {
        Ok(checkpoint::save_metadata_only(&self.metadata(), path)?)
    }

    fn save_torch_layout(&self, path: &Path) -> Result<()> {
        let mut meta = self.metadata();
        meta.insert(keys::LAYOUT, "pytorch");
        Ok(checkpoint::save_metadata_only(&meta, path)?)
    }
}
