//! The crate-wide error type.

use crate::checkpoint::CheckpointError;
use crate::config::ConfigError;
use crate::env::EnvError;

/// Anything that can go wrong building, training, running or saving an agent.
#[derive(thiserror::Error, Debug)]
pub enum Error {
    /// From an environment (bad action, unknown id, …).
    #[error(transparent)]
    Env(#[from] EnvError),
    /// From reading or writing a checkpoint.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// From a config or preset.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// From a kernel model fit or query (POWR's world model).
    #[error(transparent)]
    Kernel(#[from] crate::repr::kernel::KernelError),
    /// An algorithm's own error (LQR's linearisation or Riccati solve, inverse RL's inputs):
    /// its type lives with the algorithm; [`Error::algorithm_error`] gives it back typed.
    #[error(transparent)]
    Algorithm(Box<dyn std::error::Error + Send + Sync + 'static>),
    /// An observation of the wrong length for the agent.
    #[error("observation has {got} values but the agent expects {expected}")]
    ObservationShape {
        /// Length the agent was built for.
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// An observation with NaN or infinite values.
    #[error("observation component {index} is not finite ({value})")]
    NonFiniteObservation {
        /// First bad component.
        index: usize,
        /// Its value.
        value: f32,
    },
    /// The env returned a NaN or infinite reward: training stopped before an agent stored it.
    #[error("the env returned reward {value} at step {step}: training stopped")]
    NonFiniteReward {
        /// The reward.
        value: f64,
        /// The env step.
        step: u64,
    },
    /// A loss became NaN or infinite: training stopped.
    #[error("loss `{name}` became {value} at step {step}: training stopped")]
    NonFiniteLoss {
        /// Which loss.
        name: String,
        /// Its value.
        value: f64,
        /// The env step.
        step: u64,
    },
    /// A learned parameter became NaN, infinite or diverged (of magnitude at least
    /// [`DIVERGED_MAGNITUDE`](crate::nn::DIVERGED_MAGNITUDE)): training stopped.
    #[error(
        "parameter `{name}` holds NaN, infinite or diverged (|x| ≥ 1.8e19) values at step \
         {step}: training stopped"
    )]
    NonFiniteParameter {
        /// Which parameter (its module path).
        name: String,
        /// The env step (the fit round, for offline learners).
        step: u64,
    },
    /// The agent cannot work with the env's spaces.
    #[error("{algorithm} cannot handle {what}")]
    UnsupportedSpace {
        /// Algorithm id.
        algorithm: String,
        /// The space problem.
        what: String,
    },
    /// A demonstrations file that cannot be used (see [`crate::data`]).
    #[error("demonstrations {path}: {message}")]
    Demonstrations {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        message: String,
    },
    /// File I/O outside checkpoints (metrics, plots, configs).
    #[error("I/O on {path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The OS refused to start a thread (an actor of an actor–learner run).
    #[error("could not start a thread: {0}")]
    Spawn(std::io::Error),
    /// A plot could not be drawn.
    #[error("plot: {0}")]
    Plot(String),
    /// A video could not be written (an env that does not render, a format without an
    /// encoder here).
    #[error("video: {0}")]
    Video(String),
    /// A report could not be made (a run without evaluations, a bad option).
    #[error("report: {0}")]
    Report(String),
    /// The agent does not implement resumable checkpoints.
    #[error("`{algorithm}` agents cannot be checkpointed for resuming")]
    ResumeUnsupported {
        /// Algorithm id.
        algorithm: String,
    },
    /// The agent cannot do what the run asks of it.
    #[error("`{algorithm}` agents do not support {what}")]
    NotSupported {
        /// Algorithm id.
        algorithm: String,
        /// The feature.
        what: &'static str,
    },
    /// A run could not be checkpointed or resumed.
    #[error("cannot resume: {0}")]
    Resume(String),
    /// A batch of the wrong size for the agent (one step per env copy, say).
    #[error("{what}: {got} given, {expected} expected")]
    BatchShape {
        /// What is counted.
        what: &'static str,
        /// Count needed.
        expected: usize,
        /// Count given.
        got: usize,
    },
    /// Training was stopped by a signal after writing a checkpoint.
    #[error("interrupted at step {step}{}", match .run_dir {
        Some(dir) => format!("; resume with `cinder train --resume {}`", dir.display()),
        None => String::new(),
    })]
    Interrupted {
        /// The last env step taken.
        step: u64,
        /// The run directory holding the checkpoint, if the run had one.
        run_dir: Option<std::path::PathBuf>,
    },
    /// The env does not have the spaces the agent was built for (a checkpoint whose env
    /// spec names another env, say).
    #[error("the agent was built for the {what} space {agent}, but the env {env_id} has {env}")]
    EnvMismatch {
        /// `observation` or `action`.
        what: &'static str,
        /// The agent's space.
        agent: String,
        /// The env's space.
        env: String,
        /// The env's id.
        env_id: String,
    },
    /// Another process is training in the run directory (it holds the directory's lock).
    #[error(
        "another process is training in {} (it holds {}); wait for it to end or choose \
         another --out",
        run_dir.display(),
        run_dir.join(".lock").display()
    )]
    RunLocked {
        /// The run directory.
        run_dir: std::path::PathBuf,
    },
}

impl Error {
    /// The algorithm's own error of type `E` (e.g. `LqrError`), if this is one.
    pub fn algorithm_error<E: std::error::Error + 'static>(&self) -> Option<&E> {
        match self {
            Self::Algorithm(e) => e.downcast_ref::<E>(),
            _ => None,
        }
    }
}

/// `Result` with the crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Checks a continuous action against the expected length and for finiteness.
pub fn check_action(action: &[f32], expected: usize) -> Result<()> {
    if action.len() != expected {
        return Err(crate::env::EnvError::ActionShape {
            expected,
            got: action.len(),
        }
        .into());
    }
    match action.iter().position(|a| !a.is_finite()) {
        Some(index) => Err(crate::env::EnvError::NonFiniteAction {
            index,
            value: action[index],
        }
        .into()),
        None => Ok(()),
    }
}

/// Checks an observation against the expected length and for finiteness.
pub fn check_observation(observation: &[f32], expected: usize) -> Result<()> {
    if observation.len() != expected {
        return Err(Error::ObservationShape {
            expected,
            got: observation.len(),
        });
    }
    match observation.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(Error::NonFiniteObservation {
            index,
            value: observation[index],
        }),
        None => Ok(()),
    }
}
