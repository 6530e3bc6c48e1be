//! Environments with Gymnasium's interface in Rust's types.
//!
//! Every environment implements [`Env`]: spaces, `reset(seed)`, and `step(action)` returning a
//! [`Step`] that keeps `terminated` (a true end of the task: do not bootstrap) apart from
//! `truncated` (a time limit: bootstrap). The built-in environments reproduce Gymnasium 1.4's
//! dynamics to float32 precision; [`make`] builds one by id with its time limit, as
//! `gymnasium.make` does.

/// The `observation_space` and `action_space` methods of an [`Env`] impl whose spaces are its
/// fields `observation_space` and `action_space`, as in most envs: `spaces_in_fields!();`
/// among the impl's items.
macro_rules! spaces_in_fields {
    () => {
        fn observation_space(&self) -> &$crate::env::Space {
            &self.observation_space
        }

        fn action_space(&self) -> &$crate::env::Space {
            &self.action_space
        }
    };
}
pub(crate) use spaces_in_fields;

pub mod burn_adapter;
pub mod classic;
pub mod golden;
// The bridge runs in CPython: embedded (`gymnasium`) or the one that loaded the extension
// module (`python`).
#[cfg(any(feature = "gymnasium", feature = "python"))]
pub mod gymnasium;
pub mod memory;
mod registry;
pub mod render;
mod space;
pub mod toy;
pub mod vector;
pub mod wrappers;

use std::collections::BTreeMap;

use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

pub use registry::{
    EnvInfo, GYM_PREFIX, env_ids, make, make_from_spec, make_tabular, make_with, registered,
};
/// Keyword arguments of an env (Gymnasium's `kwargs`), as JSON values.
pub type Kwargs = BTreeMap<String, serde_json::Value>;

pub use render::Frame;
pub use space::{Action, MAX_SPACE_SIZE, Space, standard_normal, standard_normals};
pub use vector::{VecEnv, VecStep};

/// What one call to [`Env::step`] returns.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// The observation after the action.
    pub observation: Vec<f32>,
    /// The reward for the transition (f64, as Gymnasium's Python float).
    pub reward: f64,
    /// The episode reached a terminal state of the task: the value of what follows is zero.
    pub terminated: bool,
    /// The episode was cut short (time limit): the next state still has value.
    pub truncated: bool,
}

impl Step {
    /// Whether the episode is over for either reason.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// Errors from environments and the registry.
#[derive(thiserror::Error, Debug, Clone, PartialEq)]
pub enum EnvError {
    /// A continuous action of the wrong length.
    #[error("action has {got} components but the action space needs {expected}")]
    ActionShape {
        /// Length the space needs.
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// A continuous action with a NaN or infinite component.
    #[error("action component {index} is not finite ({value})")]
    NonFiniteAction {
        /// Index of the first bad component.
        index: usize,
        /// Its value.
        value: f32,
    },
    /// A discrete action outside `0..n`.
    #[error("discrete action {action} is out of range for Discrete({n})")]
    ActionOutOfRange {
        /// The action given.
        action: usize,
        /// Number of actions.
        n: usize,
    },
    /// A value meant as a discrete action that is negative or not an integer.
    #[error("{value} is not a valid index for Discrete({n})")]
    NotAnIndex {
        /// The value given.
        value: f32,
        /// Number of actions.
        n: usize,
    },
    /// A discrete action for a continuous space or the reverse.
    #[error("a {got} action was given but the action space is {space}")]
    ActionKind {
        /// The env's action space.
        space: String,
        /// Kind of action given.
        got: &'static str,
    },
    /// `step` before the first `reset`, or after the episode ended.
    #[error("step() called before reset() or after the episode ended: call reset() first")]
    NeedsReset,
    /// No environment registered under this id.
    #[error("unknown environment id `{id}`; known ids: {known}")]
    UnknownEnv {
        /// The id asked for.
        id: String,
        /// The ids that exist, comma-separated.
        known: String,
    },
    /// A bad keyword argument or parameter.
    #[error("invalid argument for {env}: {message}")]
    InvalidArgument {
        /// The env id.
        env: String,
        /// What is wrong.
        message: String,
    },
    /// An internal state of the wrong length given to [`Env::set_state`].
    #[error("{env} has a state of {expected} values, {got} were given")]
    StateShape {
        /// The env id.
        env: String,
        /// Values needed.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A Python exception from a Gymnasium env (feature `gymnasium`), with its type and message.
    #[error("{env}: Python raised {message}")]
    Python {
        /// The env id (`gym:<id>`).
        env: String,
        /// `ExceptionType: message`.
        message: String,
    },
    /// A Gymnasium space cinder has no counterpart for (Dict, Tuple, MultiDiscrete, Text, ...).
    #[error("{env}: its {role} space is {space}; cinder supports Box and Discrete spaces")]
    UnsupportedSpace {
        /// The env id.
        env: String,
        /// `"observation"` or `"action"`.
        role: String,
        /// The space as Gymnasium prints it.
        space: String,
    },
    /// The env needs a cargo feature this build does not have.
    #[error(
        "{env} needs cinder built with the `{feature}` feature \
         (cargo build --release --features {feature})"
    )]
    NeedsFeature {
        /// The env id.
        env: String,
        /// The feature.
        feature: &'static str,
    },
    /// A vector env of no copies.
    #[error("a vector env needs at least one copy of the env, 0 were asked for")]
    NoCopies,
    /// The copies of a vector env do not share their spaces.
    #[error("copy {index} of the vector env has the {role} space {other}, copy 0 has {first}")]
    CopiesDiffer {
        /// The first copy that differs.
        index: usize,
        /// `"observation"` or `"action"`.
        role: &'static str,
        /// Copy 0's space.
        first: String,
        /// The other copy's space.
        other: String,
    },
    /// A batch of actions of the wrong size for a vector env.
    #[error("the vector env needs a batch of {expected} action values, {got} were given")]
    BatchSize {
        /// Size needed.
        expected: usize,
        /// Size given.
        got: usize,
    },
    /// The operation is not supported by this environment.
    #[error("{env} does not support {what}")]
    Unsupported {
        /// The env id.
        env: String,
        /// The operation.
        what: &'static str,
    },
}

/// How an environment was made: enough to make it again with [`make_from_spec`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvSpec {
    /// Registry id, e.g. `"CartPole-v1"`.
    pub id: String,
    /// Keyword arguments given beyond the registered defaults (Gymnasium's `kwargs`).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub kwargs: BTreeMap<String, serde_json::Value>,
    /// The time limit, if the env is wrapped in one.
    #[serde(default)]
    pub max_episode_steps: Option<usize>,
    /// The length of the [`HistoryWindow`](wrappers::HistoryWindow) the env is wrapped in, if
    /// any (outermost wrapper).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub history_window: Option<usize>,
    /// The observation components kept by an [`ObservationMask`](wrappers::ObservationMask)
    /// applied on top of the env (inside the history window), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observation_mask: Option<Vec<usize>>,
}

impl EnvSpec {
    /// A spec with no kwargs and no time limit.
    pub fn new(id: impl Into<String>) -> Self {
        Self {
            id: id.into(),
            kwargs: BTreeMap::new(),
            max_episode_steps: None,
            history_window: None,
            observation_mask: None,
        }
    }
}

/// The interface every environment implements (Gymnasium's `Env`).
pub trait Env: Send {
    /// How this env was made (id, kwargs, time limit).
    fn spec(&self) -> EnvSpec;
    /// The space observations live in.
    fn observation_space(&self) -> &Space;
    /// The space actions must come from.
    fn action_space(&self) -> &Space;
    /// Starts a new episode. `Some(seed)` reseeds the env's random stream (as Gymnasium's
    /// `reset(seed=...)`); `None` continues it.
    fn reset(&mut self, seed: Option<u64>) -> Vec<f32>;
    /// Applies one action. Invalid actions (wrong kind or length, non-finite, out of range)
    /// are errors, as is stepping an episode that has ended.
    fn step(&mut self, action: &Action) -> Result<Step, EnvError>;
    /// Overwrites the internal physical state (Gymnasium's `env.unwrapped.state`) and returns
    /// the matching observation; used to replay reference traces. Call after `reset`.
    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        let _ = state;
        Err(EnvError::Unsupported {
            env: self.spec().id,
            what: "set_state",
        })
    }
    /// Which actions of a `Discrete(n)` space are valid in the current state (`n` flags), for
    /// envs that have invalid actions (sb3-contrib's `action_masks()`); `None` when every
    /// action is valid. Agents that mask (PPO, A2C) sample and train on the valid ones only.
    fn action_mask(&self) -> Option<Vec<bool>> {
        None
    }
    /// An RGB picture of the current state, as Gymnasium's `render_mode="rgb_array"` draws it
    /// (same size and layout; [`render`](mod@render)); `None` for envs that do not draw
    /// themselves or before the first `reset`.
    fn render(&self) -> Option<Frame> {
        None
    }
}

impl<E: Env + ?Sized> Env for Box<E> {
    fn spec(&self) -> EnvSpec {
        (**self).spec()
    }
    fn observation_space(&self) -> &Space {
        (**self).observation_space()
    }
    fn action_space(&self) -> &Space {
        (**self).action_space()
    }
    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        (**self).reset(seed)
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        (**self).step(action)
    }
    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        (**self).set_state(state)
    }
    fn action_mask(&self) -> Option<Vec<bool>> {
        (**self).action_mask()
    }
    fn render(&self) -> Option<Frame> {
        (**self).render()
    }
}

/// An environment's random stream, reseeded by `reset(Some(seed))` as Gymnasium's `np_random`.
/// Unseeded, it starts from OS entropy, as Gymnasium does.
#[derive(Clone, Debug)]
pub struct EnvRng(Xoshiro256PlusPlus);

impl Default for EnvRng {
    fn default() -> Self {
        Self(Xoshiro256PlusPlus::seed_from_u64(rand::random()))
    }
}

impl EnvRng {
    /// Reseeds if a seed is given.
    pub fn reseed(&mut self, seed: Option<u64>) {
        if let Some(seed) = seed {
            self.0 = Xoshiro256PlusPlus::seed_from_u64(seed);
        }
    }

    /// A uniform draw in `[low, high)`.
    pub fn uniform(&mut self, low: f64, high: f64) -> f64 {
        use rand::RngExt;
        low + (high - low) * self.0.random::<f64>()
    }

    /// A uniform draw in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        use rand::RngExt;
        self.0.random::<f64>()
    }
}

/// Rounds to the nearest `f32`, returned as `f64`: used where Gymnasium's NumPy arithmetic runs
/// in float32.
#[inline]
pub(crate) fn f32r(x: f64) -> f64 {
    x as f32 as f64
}
