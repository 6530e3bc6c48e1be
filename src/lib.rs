//! # cinder — deep reinforcement learning on Burn
//!
//! Agents written as Burn modules, trained on CPU, behind one environment trait whose
//! built-in tasks reproduce Gymnasium 1.4 exactly. Every trained agent saves to a
//! `.safetensors` checkpoint that rebuilds it on its own and opens in Python.
//!
//! ```
//! use cinder::agent::{Agent, Dqn, DqnConfig};
//! use cinder::train::Learn;
//! use cinder::config::Backend;
//!
//! let device = Backend::Flex.device();
//! let mut env = cinder::env::make("CartPole-v1")?;
//! // The zoo preset's hyperparameters; a short budget for the example.
//! let config = DqnConfig { learning_starts: 200, ..DqnConfig::from_preset("CartPole-v1")? };
//! let mut agent = Dqn::new(config, env.as_ref(), &device)?;
//! agent.learn(env.as_mut(), 1_000)?;
//!
//! let obs = env.reset(Some(0));
//! let action = agent.act(&obs, true)?;
//! let path = std::env::temp_dir().join("cinder-doc-dqn.safetensors");
//! agent.save(&path)?;
//! let mut again = Dqn::load(&path, &device)?;
//! assert_eq!(again.act(&obs, true)?, action);
//! # Ok::<(), cinder::Error>(())
//! ```
//!
//! Modules:
//! - [`mod@env`]: the [`Env`](env::Env) trait, the registry ([`env::make`]), the Gymnasium ports,
//!   wrappers for time limits and partial observability, reference-trace replay;
//! - [`agent`]: one file per algorithm behind the object-safe [`Agent`](agent::Agent) trait;
//! - [`buffer`]: replay, episode and sequence buffers;
//! - [`nn`]: MLPs, target-network updates, gradient clipping, the transformer window encoder;
//! - [`repr`]: representation learners (the ELBO latent-variable model of LV-Rep / μLV-Rep,
//!   the score-matching spectral representation of Diff-SR, POWR's kernel world model);
//! - [`train`]: the shared training loop, evaluation, schedules, exploration noise, metrics;
//! - [`estimate`]: tabular value estimation (Monte-Carlo, TD(0), n-step, λ-return, TD(λ));
//! - [`checkpoint`]: safetensors files with self-describing metadata; [`state`]: the training
//!   state a resumable run saves;
//! - [`data`]: recorded demonstrations (`cinder record`) for behaviour cloning and inverse RL;
//! - [`config`]: presets and backend choice; [`plot`]: learning curves;
//!   [`mod@bench`]: benchmarks that print figures.

pub mod agent;
pub mod bench;
#[cfg(feature = "python")]
mod bindings;
pub mod buffer;
pub mod checkpoint;
pub mod config;
pub mod data;
pub mod env;
mod error;
pub mod estimate;
pub mod nn;
pub mod plot;
pub mod report;
pub mod repr;
pub mod state;
pub mod train;
pub mod video;

pub use error::{Error, Result, check_observation};

/// What most programs import: `use cinder::prelude::*;`.
pub mod prelude {
    pub use crate::agent::Agent;
    pub use crate::config::Backend;
    pub use crate::env::{Action, Env, make};
    pub use crate::train::{Learn, TrainConfig, Trainer, evaluate};
    pub use crate::{Error, Result};
}
