//! The uniform-random policy: a baseline, and the agent that lets `train`/`eval`/`act` run
//! end to end.

use std::path::Path;

use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use super::{Agent, AgentInfo, Experience, Loss};
use crate::checkpoint::{self, Checkpoint, Layout};
use crate::env::{Action, Env};
use crate::error::{Result, check_observation};
use crate::state::TrainingState;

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
    info: AgentInfo,
    rng: Xoshiro256PlusPlus,
}

impl RandomAgent {
    /// Algorithm id.
    pub const ID: &'static str = "random";

    /// A random agent for `env`'s spaces.
    pub fn new(config: RandomConfig, env: &dyn Env) -> Result<Self> {
        let info = AgentInfo::new(Self::ID, env, config.seed)?;
        Ok(Self::from_parts(config, info))
    }

    fn from_parts(config: RandomConfig, info: AgentInfo) -> Self {
        Self {
            rng: Xoshiro256PlusPlus::seed_from_u64(config.seed),
            config,
            info,
        }
    }

    /// Rebuilds a saved random agent.
    pub fn load(path: &Path) -> Result<Self> {
        let (info, config) = AgentInfo::read(&Checkpoint::read(path)?, Self::ID)?;
        Ok(Self::from_parts(config, info))
    }
}

impl Agent for RandomAgent {
    fn info(&self) -> &AgentInfo {
        &self.info
    }

    fn act(&mut self, observation: &[f32], _deterministic: bool) -> Result<Action> {
        check_observation(observation, self.info.observation_space.flat_dim())?;
        Ok(self.info.action_space.sample(&mut self.rng))
    }

    fn observe(&mut self, _experience: &Experience<'_>) -> Result<Vec<Loss>> {
        self.info.steps += 1;
        Ok(Vec::new())
    }

    fn write_checkpoint(&self, path: &Path, layout: Layout) -> Result<()> {
        let metadata = self.info.metadata(&self.config);
        Ok(checkpoint::write_metadata_only(&metadata, path, layout)?)
    }

    fn save_training_state(&self, state: &mut TrainingState) -> Result<()> {
        state.put_value("agent.steps", &self.info.steps);
        state.put_value("agent.rng", &self.rng);
        Ok(())
    }

    fn load_training_state(&mut self, state: &TrainingState) -> Result<()> {
        self.info.steps = state.value("agent.steps")?;
        self.rng = state.value("agent.rng")?;
        Ok(())
    }
}
