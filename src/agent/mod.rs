//! Agents: one file per algorithm, all behind the object-safe [`Agent`] trait so the CLI (and
//! any program) can drive an agent chosen by id at run time.

pub mod a2c;
pub mod actor_critic;
pub mod bc;
pub mod ctrlsr;
pub mod ddpg;
pub mod diffsr;
pub mod dqn;
pub mod finite_difference;
pub mod irl;
pub mod lqr;
pub mod mulvrep;
pub mod mulvrep_discrete;
pub mod noise;
pub mod normalize;
pub mod off_policy;
pub mod on_policy;
pub mod powr;
pub mod ppo;
mod random;
mod registry;
pub mod reinforce;
pub mod sac;
pub mod schedule;
pub mod spede;
pub mod speder;
pub mod tabular;
pub mod td3;

use std::path::Path;

pub use a2c::{A2c, A2cConfig, A2cLearner};
pub use actor_critic::{ActorCritic, ActorCriticConfig};
pub use bc::{Bc, BcConfig};
pub use ctrlsr::{CtrlSr, CtrlSrConfig};
pub use ddpg::Ddpg;
pub use diffsr::{DiffSr, DiffSrConfig, DiffSrLearner};
pub use dqn::{Dqn, DqnConfig, DqnLearner, RecurrentConfig};
pub use lqr::{Lqr, LqrConfig};
pub use mulvrep::{ActorInput, DiscreteHead, MuLvRep, MuLvRepConfig, MuLvRepLearner};
pub use mulvrep_discrete::{MuLvRepDiscrete, MuLvRepDiscreteLearner};
pub use off_policy::{Cadence, OffPolicy, OffPolicyLearner, ReplayStore};
pub use on_policy::{OnPolicy, OnPolicyLearner};
pub use powr::{Powr, PowrConfig};
pub use ppo::{Ppo, PpoConfig, PpoLearner};
pub use random::{RandomAgent, RandomConfig};
pub use registry::{ALGORITHMS, build, load, required_window};
pub use reinforce::{Reinforce, ReinforceConfig};
pub use sac::{Sac, SacConfig, SacLearner};
pub use schedule::LinearSchedule;
pub use spede::{Spede, SpedeConfig, SpedeLearner};
pub use speder::{Speder, SpederConfig};
pub use tabular::{QLearning, QLearningConfig};
pub use td3::Td3;

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::checkpoint::{Checkpoint, CheckpointError, Layout, Metadata, keys};
use crate::env::{Action, Env, EnvSpec, Space};
use crate::error::{Error, Result, check_observation};
use crate::state::TrainingState;

/// One transition, as the training loop hands it to [`Agent::observe`].
#[derive(Clone, Copy, Debug)]
pub struct Experience<'a> {
    /// Observation the action was chosen in.
    pub observation: &'a [f32],
    /// The action taken.
    pub action: &'a Action,
    /// Reward received.
    pub reward: f64,
    /// Observation after the action (before any reset).
    pub next_observation: &'a [f32],
    /// The episode reached a terminal state.
    pub terminated: bool,
    /// The episode was cut by a time limit.
    pub truncated: bool,
}

/// What [`Agent::inspect`] reports about the deterministic action.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct ActInfo {
    /// The deterministic action, flat (`[index]` for discrete).
    pub action: Vec<f32>,
    /// Q-values of each discrete action, for value-based agents.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub q_values: Option<Vec<f32>>,
    /// The policy's mean action (before clipping), for Gaussian and deterministic policies.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean: Option<Vec<f32>>,
}

/// A loss value reported by an update: `(name, value)`.
pub type Loss = (&'static str, f64);

/// What every agent records about itself and writes into its checkpoints besides its config
/// and networks.
#[derive(Clone, Debug, PartialEq)]
pub struct AgentInfo {
    /// Algorithm id.
    pub algorithm: &'static str,
    /// How the env was made.
    pub env: EnvSpec,
    /// Its observation space.
    pub observation_space: Space,
    /// Its action space.
    pub action_space: Space,
    /// The agent's seed.
    pub seed: u64,
    /// Env steps trained.
    pub steps: u64,
}

impl AgentInfo {
    /// A fresh agent's record for `env`.
    pub fn new(algorithm: &'static str, env: &dyn Env, seed: u64) -> Result<Self> {
        // A user's env may define its spaces by hand: a malformed one (bounds of another
        // length than the shape, low above high) is refused here, before anything is sized.
        for (what, space) in [
            ("observation", env.observation_space()),
            ("action", env.action_space()),
        ] {
            space.check().map_err(|message| Error::UnsupportedSpace {
                algorithm: algorithm.into(),
                what: format!("the env's {what} space: {message}"),
            })?;
        }
        Ok(Self {
            algorithm,
            env: env.spec(),
            observation_space: env.observation_space().clone(),
            action_space: env.action_space().clone(),
            seed,
            steps: 0,
        })
    }

    /// Checks that `env` (the record's env made again, say) has the spaces the agent was built
    /// for: a checkpoint whose env spec names another env is an error, not a silent
    /// evaluation on the wrong task.
    pub fn check_env(&self, env: &dyn Env) -> Result<()> {
        for (what, agent, of_env) in [
            (
                "observation",
                &self.observation_space,
                env.observation_space(),
            ),
            ("action", &self.action_space, env.action_space()),
        ] {
            if agent != of_env {
                return Err(Error::EnvMismatch {
                    what,
                    agent: agent.to_string(),
                    env: of_env.to_string(),
                    env_id: env.spec().id,
                });
            }
        }
        Ok(())
    }

    /// The checkpoint metadata of an agent with this record and `config`.
    pub fn metadata(&self, config: &impl Serialize) -> Metadata {
        let mut m = Metadata::new(self.algorithm);
        m.insert_json(keys::CONFIG, config);
        m.insert_json(keys::ENV, &self.env);
        m.insert_json(keys::OBSERVATION_SPACE, &self.observation_space);
        m.insert_json(keys::ACTION_SPACE, &self.action_space);
        m.insert_json(keys::STEP, &self.steps);
        m.insert_json(keys::SEED, &self.seed);
        m
    }

    /// Reads the record and config of an `algorithm` checkpoint (another algorithm's file is
    /// an error).
    pub fn read<C: DeserializeOwned>(
        ckpt: &Checkpoint,
        algorithm: &'static str,
    ) -> Result<(Self, C)> {
        let meta = &ckpt.metadata;
        meta.expect_algorithm(algorithm)?;
        let info = Self {
            algorithm,
            env: meta.get_json(keys::ENV)?,
            observation_space: meta.get_json(keys::OBSERVATION_SPACE)?,
            action_space: meta.get_json(keys::ACTION_SPACE)?,
            seed: meta.get_json(keys::SEED)?,
            steps: meta.get_json(keys::STEP)?,
        };
        for (key, space) in [
            (keys::OBSERVATION_SPACE, &info.observation_space),
            (keys::ACTION_SPACE, &info.action_space),
        ] {
            space
                .check()
                .map_err(|message| CheckpointError::BadMetadata {
                    path: meta.path().to_path_buf(),
                    key: key.into(),
                    message,
                })?;
        }
        Ok((info, meta.get_json(keys::CONFIG)?))
    }
}

/// The interface every agent implements.
///
/// Acting: [`act`](Agent::act). Training: the shared loop
/// ([`Trainer`](crate::train::Trainer), or [`Learn::learn`](crate::train::Learn::learn)) calls [`explore`](Agent::explore) for each step and
/// [`observe`](Agent::observe) with the outcome; the agent decides when to update.
pub trait Agent: Send {
    /// The agent's record: algorithm, env, spaces, seed, steps trained.
    fn info(&self) -> &AgentInfo;

    /// The algorithm id (`"dqn"`, `"random"`, …).
    fn algorithm(&self) -> &'static str {
        self.info().algorithm
    }
    /// The observation space the agent was built for.
    fn observation_space(&self) -> &Space {
        &self.info().observation_space
    }
    /// The action space the agent acts in.
    fn action_space(&self) -> &Space {
        &self.info().action_space
    }
    /// The seed the agent was built with (the training loop seeds the env with it).
    fn seed(&self) -> u64 {
        self.info().seed
    }
    /// Env steps trained so far.
    fn steps_trained(&self) -> u64 {
        self.info().steps
    }

    /// Called by the training loop before it runs `total_steps` more steps (schedules such
    /// as DQN's ε are fractions of the run).
    fn begin_training(&mut self, total_steps: u64) {
        let _ = total_steps;
    }

    /// An action for `observation`: the policy's mode if `deterministic`, else a sample.
    /// Observations of the wrong length or with NaN are errors.
    fn act(&mut self, observation: &[f32], deterministic: bool) -> Result<Action>;

    /// The deterministic action with what the agent knows about it (Q-values, mean).
    fn inspect(&mut self, observation: &[f32]) -> Result<ActInfo> {
        let action = self.act(observation, true)?;
        Ok(ActInfo {
            action: action.to_vec(),
            ..ActInfo::default()
        })
    }

    /// The action to take while training (with exploration).
    fn explore(&mut self, observation: &[f32]) -> Result<Action> {
        self.act(observation, false)
    }

    /// Records one transition and updates if due; returns the losses of any update run.
    fn observe(&mut self, experience: &Experience<'_>) -> Result<Vec<Loss>>;

    /// The action masks of the observations the next [`act`](Agent::act) or
    /// [`explore_batch`](Agent::explore_batch) answers (one `Discrete(n)` mask of `n` flags per
    /// observation, from [`Env::action_mask`](crate::env::Env::action_mask())); `None` when the
    /// env has none. Agents that do not mask ignore them.
    fn set_action_masks(&mut self, masks: Option<&[bool]>) -> Result<()> {
        let _ = masks;
        Ok(())
    }

    /// How many copies of the env the training loop steps side by side for this agent (a
    /// [`VecEnv`](crate::env::VecEnv); PPO's and A2C's `n_envs`). One for most agents.
    fn num_envs(&self) -> usize {
        1
    }

    /// Exploring actions for one observation of each env copy (`N × obs_dim`, row-major), in
    /// copy order. By default [`explore`](Agent::explore) on each row; batched agents answer
    /// the whole batch with one forward pass.
    fn explore_batch(&mut self, observations: &[f32]) -> Result<Vec<Action>> {
        let d = self.observation_space().flat_dim().max(1);
        observations
            .chunks_exact(d)
            .map(|o| self.explore(o))
            .collect()
    }

    /// Records one step of every env copy, in copy order, and updates if due. By default
    /// [`observe`](Agent::observe) on each, with their losses in order.
    fn observe_batch(&mut self, experiences: &[Experience<'_>]) -> Result<Vec<Loss>> {
        let mut losses = Vec::new();
        for e in experiences {
            losses.extend(self.observe(e)?);
        }
        Ok(losses)
    }

    /// Whether the agent learns without env steps: from recorded demonstrations (behaviour
    /// cloning) or from the env's own model (LQR). The training loop then calls
    /// [`fit_offline`](Agent::fit_offline) instead of stepping the env.
    fn learns_offline(&self) -> bool {
        false
    }

    /// One round (an epoch, a solve) of offline learning: the loop calls it with `round` =
    /// 1, 2, … until it returns `None`, logging each round's losses as a `fit` row of the
    /// metrics. `env` is the training env (its spaces and dynamics; it is not stepped by the
    /// loop). Online agents never get this call.
    fn fit_offline(&mut self, env: &mut dyn Env, round: u64) -> Result<Option<Vec<Loss>>> {
        let _ = (env, round);
        Ok(None)
    }

    /// Names of the losses [`observe`](Agent::observe) reports (the metrics columns).
    fn loss_names(&self) -> Vec<&'static str> {
        Vec::new()
    }

    /// Writes the agent as a checkpoint in `layout`.
    fn write_checkpoint(&self, path: &Path, layout: Layout) -> Result<()>;

    /// From now on, an update whose loss is NaN or infinite leaves the networks and
    /// optimisers as they were (the loop counts it instead of stopping: `--on-nan continue`).
    fn skip_non_finite_updates(&mut self) -> Result<()> {
        Err(Error::NotSupported {
            algorithm: self.algorithm().into(),
            what: "skipping non-finite updates",
        })
    }

    /// The name of the first learned parameter that is NaN or infinite (`None` when all are
    /// finite). The training loop checks it before every checkpoint and evaluation, every
    /// [`PARAMETER_CHECK_INTERVAL`](crate::train::PARAMETER_CHECK_INTERVAL) steps and at the
    /// end; a non-finite gradient shows here too, since one Adam step with it makes the
    /// parameters non-finite.
    fn non_finite_parameter(&self) -> Option<String> {
        None
    }

    /// Adds everything training needs to continue exactly to `state`: networks, target
    /// networks, optimiser moments, random streams, counters, and the replay buffer when
    /// [`TrainingState::includes_replay`]. Agents that cannot resume say so.
    fn save_training_state(&self, state: &mut TrainingState) -> Result<()> {
        let _ = state;
        Err(Error::ResumeUnsupported {
            algorithm: self.algorithm().into(),
        })
    }

    /// Restores what [`save_training_state`](Agent::save_training_state) wrote, into an agent
    /// built with the same config and spaces.
    fn load_training_state(&mut self, state: &TrainingState) -> Result<()> {
        let _ = state;
        Err(Error::ResumeUnsupported {
            algorithm: self.algorithm().into(),
        })
    }

    /// Writes the agent as a checkpoint that rebuilds it on its own.
    fn save(&self, path: &Path) -> Result<()> {
        self.write_checkpoint(path, Layout::Burn)
    }

    /// Writes the networks in PyTorch's layout (Linear weights `[out, in]`) for Python users.
    fn save_torch_layout(&self, path: &Path) -> Result<()> {
        self.write_checkpoint(path, Layout::PyTorch)
    }
}

impl<A: Agent + ?Sized> crate::data::Demonstrator for A {
    fn demonstrate(&mut self, observation: &[f32], deterministic: bool) -> Result<Action> {
        self.act(observation, deterministic)
    }
    fn demonstrator_name(&self) -> &'static str {
        self.algorithm()
    }
}

/// Checks an observation of `space`: its width, finiteness and, for a `Discrete` space, that it
/// is an index of it.
pub(crate) fn check_observation_of(space: &Space, observation: &[f32]) -> Result<()> {
    check_observation(observation, space.flat_dim())?;
    if let Space::Discrete(n) = *space {
        let v = observation[0];
        if v < 0.0 || v.fract() != 0.0 || v as usize >= n {
            return Err(Error::Env(crate::env::EnvError::NotAnIndex { value: v, n }));
        }
    }
    Ok(())
}

/// Turns env observations into network inputs: Box observations pass through (checked for
/// length and finiteness); a `Discrete(n)` observation (one index) becomes a one-hot vector.
#[derive(Clone, Debug, PartialEq)]
pub struct ObservationEncoder {
    space: Space,
}

impl ObservationEncoder {
    /// An encoder for observations of `space`.
    pub fn new(space: &Space) -> Self {
        Self {
            space: space.clone(),
        }
    }

    /// Width of the encoded input.
    pub fn dim(&self) -> usize {
        match self.space {
            Space::Discrete(n) => n,
            Space::Box { .. } => self.space.flat_dim(),
        }
    }

    /// Checks an observation without encoding it.
    pub fn check(&self, observation: &[f32]) -> Result<()> {
        check_observation_of(&self.space, observation)
    }

    /// The network input for one observation.
    pub fn encode_one(&self, observation: &[f32]) -> Result<Vec<f32>> {
        self.check(observation)?;
        Ok(match self.space {
            Space::Discrete(n) => {
                let mut one_hot = vec![0.0; n];
                one_hot[observation[0] as usize] = 1.0;
                one_hot
            }
            Space::Box { .. } => observation.to_vec(),
        })
    }
}
