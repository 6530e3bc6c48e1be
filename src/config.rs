//! Presets (TOML files under `models/presets/`, embedded in the binary) and run-time backend
//! choice.
//!
//! A preset names an algorithm and an env and holds two tables: `[train]` for the training
//! loop ([`crate::train::TrainConfig`]) and `[agent]` for the algorithm's own
//! config (network sizes, hyperparameters, seed):
//!
//! ```toml
//! algo = "dqn"
//! env = "CartPole-v1"
//! [train]
//! total_steps = 50000
//! [agent]
//! learning_rate = 2.3e-3
//! ```

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use burn::tensor::Device;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// Errors in configs and presets.
#[derive(thiserror::Error, Debug, Clone, PartialEq)]
pub enum ConfigError {
    /// TOML that does not parse or does not fit the config's fields.
    #[error("invalid config{}: {message}", source_name.as_ref().map(|s| format!(" in {s}")).unwrap_or_default())]
    Parse {
        /// File or preset name, if known.
        source_name: Option<String>,
        /// The parser's message.
        message: String,
    },
    /// A value out of its valid range.
    #[error("invalid value for `{field}`: {message}")]
    Invalid {
        /// The field.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// No algorithm with this id.
    #[error("unknown algorithm `{algo}`; known algorithms: {known}")]
    UnknownAlgorithm {
        /// The id given.
        algo: String,
        /// Valid ids, comma-separated.
        known: String,
    },
    /// No embedded preset for this pair.
    #[error("no preset for {algo} on {env}; presets: {known}")]
    NoPreset {
        /// Algorithm id.
        algo: String,
        /// Env id.
        env: String,
        /// The embedded presets.
        known: String,
    },
    /// An unknown backend name.
    #[error("unknown backend `{0}`; choose flex or ndarray")]
    UnknownBackend(String),
    /// A preset file that cannot be read.
    #[error("cannot read {path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        message: String,
    },
}

/// A CPU backend for Burn, chosen at run time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// burn-flex: pure-Rust gemm and SIMD; the faster one here (docs/performance.md).
    #[default]
    Flex,
    /// burn-ndarray.
    Ndarray,
}

impl Backend {
    /// The backend's (non-autodiff) device; agents derive their autodiff device from it.
    pub fn device(self) -> Device {
        match self {
            Backend::Flex => Device::flex(),
            // Deprecated upstream in favour of flex, but part of the user's stack: kept, tested.
            #[allow(deprecated)]
            Backend::Ndarray => Device::ndarray(),
        }
    }
}

impl FromStr for Backend {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, ConfigError> {
        match s.to_ascii_lowercase().as_str() {
            "flex" => Ok(Backend::Flex),
            "ndarray" => Ok(Backend::Ndarray),
            _ => Err(ConfigError::UnknownBackend(s.to_string())),
        }
    }
}

impl fmt::Display for Backend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Backend::Flex => "flex",
            Backend::Ndarray => "ndarray",
        })
    }
}

/// A parsed preset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Preset {
    /// Algorithm id.
    pub algo: String,
    /// Env id.
    pub env: String,
    /// Keyword arguments for the env (`gymnasium.make(id, **env_kwargs)` for `gym:` ids).
    #[serde(default, skip_serializing_if = "toml::Table::is_empty")]
    pub env_kwargs: toml::Table,
    /// Observation components to keep (an [`ObservationMask`](crate::env::wrappers::ObservationMask)
    /// on the env), e.g. the 8 positions of HalfCheetah's 17 components.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask: Option<Vec<usize>>,
    /// Present the last L (observation, previous action) pairs as the observation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window: Option<usize>,
    /// Training-loop settings.
    #[serde(default)]
    pub train: TrainConfig,
    /// The algorithm's config table (parsed by the algorithm).
    #[serde(default)]
    pub agent: toml::Table,
}

/// The presets shipped in `models/presets/`, embedded at build time by build.rs:
/// (file stem, TOML), sorted by name.
pub const PRESETS: &[(&str, &str)] = include!(concat!(env!("OUT_DIR"), "/presets.rs"));

impl Preset {
    /// Parses preset TOML; `source_name` names it in errors.
    pub fn parse(text: &str, source_name: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse {
            source_name: Some(source_name.to_string()),
            message: e.to_string(),
        })
    }

    /// Reads a preset file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// The embedded preset `<algo>-<env>` (a `gym:` id's colon becomes `-` in the file name:
    /// `sac-gym-HalfCheetah-v5`).
    pub fn embedded(algo: &str, env: &str) -> Result<Self, ConfigError> {
        let name = format!("{algo}-{}", env.replace(':', "-"));
        match PRESETS.iter().find(|(n, _)| *n == name) {
            Some((n, text)) => Self::parse(text, &format!("preset {n}")),
            None => Err(ConfigError::NoPreset {
                algo: algo.to_string(),
                env: env.to_string(),
                known: PRESETS
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", "),
            }),
        }
    }

    /// The `[agent]` table as an algorithm's config type (unknown keys are errors when the
    /// type denies them).
    pub fn agent_config<T: DeserializeOwned>(&self) -> Result<T, ConfigError> {
        parse_table(
            &self.agent,
            &format!("[agent] of {}-{}", self.algo, self.env),
        )
    }
}

/// Parses a TOML table into a config type.
pub fn parse_table<T: DeserializeOwned>(
    table: &toml::Table,
    source_name: &str,
) -> Result<T, ConfigError> {
    toml::Value::Table(table.clone())
        .try_into()
        .map_err(|e: toml::de::Error| ConfigError::Parse {
            source_name: Some(source_name.to_string()),
            message: e.to_string(),
        })
}

/// Checks `value > 0`.
pub fn positive(field: &str, value: f64) -> Result<(), ConfigError> {
    if value > 0.0 && value.is_finite() {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            field: field.into(),
            message: format!("must be positive, got {value}"),
        })
    }
}

/// Checks `value ≥ 0` and finite (a noise scale, where 0 turns the noise off).
pub fn non_negative(field: &str, value: f64) -> Result<(), ConfigError> {
    if value >= 0.0 && value.is_finite() {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            field: field.into(),
            message: format!("must be finite and at least 0, got {value}"),
        })
    }
}

/// Checks that a count is at least 1.
pub fn at_least_one(field: &str, value: usize) -> Result<(), ConfigError> {
    if value >= 1 {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            field: field.into(),
            message: "must be at least 1".into(),
        })
    }
}

/// The most parameters one network may have: 2²⁸ f32 values (1 GiB).
pub const MAX_PARAMETERS: usize = 1 << 28;
/// The most f32 values a replay buffer may hold when full: 2³² (16 GiB).
pub const MAX_BUFFER_VALUES: usize = 1 << 32;
/// The largest minibatch.
pub const MAX_BATCH: usize = 1 << 16;
/// The most evaluation episodes one evaluation may run (each episode's return is kept).
pub const MAX_EVAL_EPISODES: usize = 10_000_000;
/// The most repetitions of one inner step a config may ask for per round (gradient steps per
/// round, representation updates per env step, candidate actions, …): beyond it a run would
/// allocate its minibatches up front past memory, or never finish a round.
pub const MAX_REPEATS: usize = 1 << 16;

/// Checks that a per-round count is at most [`MAX_REPEATS`] (whether 0 is allowed is the
/// caller's check).
pub fn repeats(field: &str, value: usize) -> Result<(), ConfigError> {
    if value <= MAX_REPEATS {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            field: field.into(),
            message: format!("{value} is more than {MAX_REPEATS}"),
        })
    }
}

/// Checks a per-round count that must be at least 1 and at most [`MAX_REPEATS`].
pub fn count(field: &str, value: usize) -> Result<(), ConfigError> {
    at_least_one(field, value)?;
    repeats(field, value)
}

/// Checks that an MLP `input → hidden… → output` has at most [`MAX_PARAMETERS`] parameters and
/// no zero width (a size read from a file must not exhaust memory).
pub fn network_size(
    field: &str,
    input: usize,
    hidden: &[usize],
    output: usize,
) -> Result<(), ConfigError> {
    let invalid = |message: String| ConfigError::Invalid {
        field: field.into(),
        message,
    };
    if hidden.contains(&0) {
        return Err(invalid("layer widths must be positive".into()));
    }
    let mut widths = vec![input];
    widths.extend(hidden);
    widths.push(output);
    let params = widths.windows(2).try_fold(0usize, |total, w| {
        w[0].checked_add(1)
            .and_then(|fan_in| fan_in.checked_mul(w[1]))
            .and_then(|layer| total.checked_add(layer))
    });
    match params {
        Some(n) if n <= MAX_PARAMETERS => Ok(()),
        _ => Err(invalid(format!(
            "{widths:?} has more than the {MAX_PARAMETERS} parameters one network may have"
        ))),
    }
}

/// The widest layer (and largest latent, feature or window dimension) a config may ask for.
pub const MAX_WIDTH: usize = 1 << 14;

/// Checks that each of `sizes` is in `1..=`[`MAX_WIDTH`] and that, as the hidden widths of one
/// network, they hold at most [`MAX_PARAMETERS`] parameters between them (a size read from a
/// file must not exhaust memory: many layers of the largest width would).
pub fn widths(field: &str, sizes: &[usize]) -> Result<(), ConfigError> {
    match sizes.iter().find(|&&w| !(1..=MAX_WIDTH).contains(&w)) {
        Some(w) => Err(ConfigError::Invalid {
            field: field.into(),
            message: format!("{w} is not in 1..={MAX_WIDTH}"),
        }),
        None => network_size(field, 1, sizes, 1),
    }
}

/// Checks a replay capacity of `capacity` rows of `row_values` f32 values against
/// [`MAX_BUFFER_VALUES`], and that a minibatch of `batch_size` fits it.
pub fn buffer_size(
    capacity: usize,
    row_values: usize,
    batch_size: usize,
) -> Result<(), ConfigError> {
    if capacity
        .checked_mul(row_values)
        .is_none_or(|n| n > MAX_BUFFER_VALUES)
    {
        return Err(ConfigError::Invalid {
            field: "buffer_size".into(),
            message: format!(
                "{capacity} transitions of {row_values} values exceed the {MAX_BUFFER_VALUES} \
                 values (16 GiB) a replay buffer may hold"
            ),
        });
    }
    if batch_size > capacity || batch_size > MAX_BATCH {
        return Err(ConfigError::Invalid {
            field: "batch_size".into(),
            message: format!(
                "{batch_size} must be at most buffer_size ({capacity}) and at most {MAX_BATCH}"
            ),
        });
    }
    Ok(())
}

/// Checks `0 < value ≤ 1` (an averaging coefficient such as τ).
pub fn fraction(field: &str, value: f64) -> Result<(), ConfigError> {
    if value > 0.0 && value <= 1.0 {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            field: field.into(),
            message: format!("must be in (0, 1], got {value}"),
        })
    }
}

/// Checks `low ≤ value ≤ high`.
pub fn in_range(field: &str, value: f64, low: f64, high: f64) -> Result<(), ConfigError> {
    if (low..=high).contains(&value) {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            field: field.into(),
            message: format!("must be in [{low}, {high}], got {value}"),
        })
    }
}

/// Parses `overrides` over `defaults`: every key must be a field of `T` (a typo is an error
/// naming the known fields), and missing keys keep the default. Used where an algorithm's
/// defaults depend on the algorithm (DDPG vs TD3 share one config type).
pub fn merge_onto<T: Serialize + DeserializeOwned>(
    defaults: &T,
    overrides: &toml::Table,
    source_name: &str,
) -> Result<T, ConfigError> {
    let mut base = toml::Table::try_from(defaults).map_err(|e| ConfigError::Parse {
        source_name: Some(source_name.to_string()),
        message: e.to_string(),
    })?;
    for (key, value) in overrides {
        if !base.contains_key(key) {
            let known: Vec<&str> = base.keys().map(String::as_str).collect();
            return Err(ConfigError::Parse {
                source_name: Some(source_name.to_string()),
                message: format!("unknown field `{key}`; known fields: {}", known.join(", ")),
            });
        }
        base.insert(key.clone(), value.clone());
    }
    parse_table(&base, source_name)
}

/// Parses a comma-separated list of numbers (as `cinder act --obs 0.1,0.2` takes); `field`
/// names the option in errors.
pub fn parse_floats(text: &str, field: &str) -> Result<Vec<f32>, ConfigError> {
    text.split(',')
        .map(|s| {
            s.trim().parse::<f32>().map_err(|_| ConfigError::Invalid {
                field: field.into(),
                message: format!("`{s}` is not a number"),
            })
        })
        .collect()
}

/// Env keyword arguments from TOML (a preset's `env_kwargs`) as the JSON values an
/// [`EnvSpec`](crate::env::EnvSpec) holds.
pub fn json_kwargs(table: &toml::Table) -> Result<crate::env::Kwargs, ConfigError> {
    table
        .iter()
        .map(|(key, value)| {
            serde_json::to_value(value)
                .map(|v| (key.clone(), v))
                .map_err(|e| ConfigError::Invalid {
                    field: format!("env_kwargs.{key}"),
                    message: e.to_string(),
                })
        })
        .collect()
}

/// Env keyword arguments given as a JSON object (`--env-kwargs '{"ctrl_cost_weight": 0.1}'`)
/// as a TOML table for the run's settings.
pub fn kwargs_from_json(text: &str) -> Result<toml::Table, ConfigError> {
    let invalid = |message: String| ConfigError::Invalid {
        field: "env-kwargs".into(),
        message,
    };
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| invalid(format!("not JSON: {e}")))?;
    if !value.is_object() {
        return Err(invalid(format!("must be a JSON object, got {value}")));
    }
    match toml::Value::try_from(value) {
        Ok(toml::Value::Table(table)) => Ok(table),
        Ok(_) => Err(invalid("must be a JSON object".into())),
        // TOML has no null.
        Err(e) => Err(invalid(format!("cannot be kept in run.toml: {e}"))),
    }
}

/// Training-loop settings (the `[train]` table of a preset).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Env steps to train for.
    pub total_steps: u64,
    /// Run a deterministic evaluation every this many steps (0: only at the end).
    pub eval_freq: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Draw a progress bar on stderr (hidden when stderr is not a terminal).
    pub progress: bool,
    /// Write a resumable checkpoint every this many env steps (0: only when stopped by a
    /// signal). Needs a run directory.
    pub checkpoint_freq: u64,
    /// Include the replay buffer in checkpoints (`replay.safetensors`), which makes a resumed
    /// run bit-identical to an uninterrupted one; without it the buffer refills after a resume.
    pub save_replay: bool,
    /// What a NaN or infinite loss does: stop the run (default) or skip that update.
    pub on_nan: OnNan,
    /// Also write the metrics as TensorBoard event files in this directory.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tensorboard: Option<std::path::PathBuf>,
    /// End the run once an evaluation's mean return reaches this (SB3's
    /// `StopTrainingOnRewardThreshold`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stop_at_return: Option<f64>,
    /// End the run after this many evaluations in a row without a new best (SB3's
    /// `StopTrainingOnNoModelImprovement`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stop_after_no_improvement: Option<usize>,
    /// Film one deterministic evaluation episode whenever the env steps pass a multiple of
    /// this, as `RUN_DIR/videos/step-<N>.gif` (0: never; envs that do not draw are skipped
    /// with a warning).
    #[serde(skip_serializing_if = "is_zero")]
    pub video_every: u64,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

/// What a non-finite loss does to a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnNan {
    /// Stop with [`Error::NonFiniteLoss`](crate::Error::NonFiniteLoss) after writing `diverged.safetensors`.
    #[default]
    Stop,
    /// Leave the networks as they were for that update and go on; the skips are counted
    /// ([`TrainReport::skipped_updates`](crate::train::TrainReport::skipped_updates)).
    Continue,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            total_steps: 10_000,
            eval_freq: 0,
            eval_episodes: 10,
            progress: false,
            checkpoint_freq: 0,
            save_replay: false,
            on_nan: OnNan::Stop,
            tensorboard: None,
            stop_at_return: None,
            stop_after_no_improvement: None,
            video_every: 0,
        }
    }
}

impl TrainConfig {
    /// Defaults with the given budget.
    pub fn steps(total_steps: u64) -> Self {
        Self {
            total_steps,
            ..Self::default()
        }
    }

    /// Checks value ranges: at most [`MAX_EVAL_EPISODES`] episodes per evaluation (0 turns
    /// the evaluations off).
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.eval_episodes > MAX_EVAL_EPISODES {
            return Err(ConfigError::Invalid {
                field: "eval_episodes".into(),
                message: format!("{} is more than {MAX_EVAL_EPISODES}", self.eval_episodes),
            });
        }
        if let Some(threshold) = self.stop_at_return
            && !threshold.is_finite()
        {
            return Err(ConfigError::Invalid {
                field: "stop_at_return".into(),
                message: format!("must be finite, got {threshold}"),
            });
        }
        if let Some(patience) = self.stop_after_no_improvement {
            at_least_one("stop_after_no_improvement", patience)?;
        }
        Ok(())
    }
}

/// Declares a hyperparameter struct with each field written once: its doc line, name, type,
/// default and range checks, as `name: Type = default => [check, check(args)]`. It expands to
/// the struct (the attributes given, then `pub` fields), its `Default`, and a `check_fields`
/// that runs each field's checks from [`checks`] in declaration order; cross-field rules stay
/// in the struct's own `validate`.
macro_rules! hyperparameters {
    (
        $(#[$meta:meta])*
        pub struct $name:ident {
            $(
                $(#[$field_meta:meta])*
                $field:ident : $ty:ty = $default:expr
                $( => [ $( $check:ident $( ( $($arg:expr),* ) )? ),* ] )?
            ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        pub struct $name {
            $( $(#[$field_meta])* pub $field: $ty, )*
        }

        impl Default for $name {
            fn default() -> Self {
                Self { $( $field: $default, )* }
            }
        }

        impl $name {
            /// Checks each field against the ranges declared with it.
            pub fn check_fields(&self) -> Result<(), $crate::config::ConfigError> {
                $($($(
                    $crate::config::checks::$check(
                        stringify!($field), &self.$field $( $(, $arg)* )?
                    )?;
                )*)?)*
                Ok(())
            }
        }
    };
}
pub(crate) use hyperparameters;

/// The range checks a `hyperparameters!` field may declare: each takes the field's name and a
/// reference to its value (any number type where the check is numeric), then its arguments.
pub mod checks {
    use super::ConfigError;

    /// A numeric field, read as `f64` for a range check.
    pub trait Number: Copy {
        /// The value as `f64` (exact for every count a config may hold).
        fn as_f64(self) -> f64;
    }
    macro_rules! number {
        ($($t:ty),*) => { $(impl Number for $t { fn as_f64(self) -> f64 { self as f64 } })* };
    }
    number!(f64, f32, usize, u64, u32);

    /// `value > 0` and finite.
    pub fn positive<T: Number>(field: &str, value: &T) -> Result<(), ConfigError> {
        super::positive(field, value.as_f64())
    }
    /// `value ≥ 0` and finite.
    pub fn non_negative<T: Number>(field: &str, value: &T) -> Result<(), ConfigError> {
        super::non_negative(field, value.as_f64())
    }
    /// `0 < value ≤ 1`.
    pub fn fraction(field: &str, value: &f64) -> Result<(), ConfigError> {
        super::fraction(field, *value)
    }
    /// `low ≤ value ≤ high`.
    pub fn in_range<T: Number>(
        field: &str,
        value: &T,
        low: f64,
        high: f64,
    ) -> Result<(), ConfigError> {
        super::in_range(field, value.as_f64(), low, high)
    }
    /// A per-round count in `1..=MAX_REPEATS`.
    pub fn count(field: &str, value: &usize) -> Result<(), ConfigError> {
        super::count(field, *value)
    }
    /// A per-round count of at most `MAX_REPEATS` (0 allowed).
    pub fn repeats(field: &str, value: &usize) -> Result<(), ConfigError> {
        super::repeats(field, *value)
    }
    /// A count of at least 1.
    pub fn at_least_one(field: &str, value: &usize) -> Result<(), ConfigError> {
        super::at_least_one(field, *value)
    }
    /// One width, latent or window dimension in `1..=MAX_WIDTH`.
    pub fn width(field: &str, value: &usize) -> Result<(), ConfigError> {
        super::widths(field, &[*value])
    }
    /// Hidden widths, each in `1..=MAX_WIDTH`, within `MAX_PARAMETERS` together.
    pub fn widths(field: &str, value: &[usize]) -> Result<(), ConfigError> {
        super::widths(field, value)
    }
}
