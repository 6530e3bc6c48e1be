//! Recorded demonstrations: an agent's transitions as one table in a `.safetensors` file, for
//! behaviour cloning and inverse RL.
//!
//! One row per transition, one tensor per column, so Python reads it with `safetensors` alone
//! (`safetensors.numpy.load_file`):
//!
//! | tensor | dtype | shape |
//! |---|---|---|
//! | `observation`, `next_observation` | F32 | `[N, obs_dim]` (a Discrete observation: its index) |
//! | `action` | F32 `[N, act_dim]` for Box actions, I64 `[N]` for Discrete ones |
//! | `reward` | F64 | `[N]` |
//! | `terminated`, `truncated` | BOOL | `[N]` |
//! | `episode` | I64 | `[N]` (0, 1, … in recording order) |
//!
//! The header's metadata holds the format tag, the env spec and both spaces (as checkpoints
//! do), the source checkpoint's algorithm and the number of episodes.

use std::collections::HashMap;
use std::path::Path;

use safetensors::SafeTensors;
use safetensors::tensor::{Dtype, TensorView};

use crate::checkpoint::{CheckpointError, atomic_write, keys};
use crate::env::{Action, Env, EnvSpec, Space};
use crate::error::{Error, Result};

/// What [`Demonstrations::record`] rolls out: anything that acts on an observation (every
/// [`Agent`](crate::agent::Agent) is one).
pub trait Demonstrator {
    /// The action for `observation`: the policy's mode if `deterministic`, else a sample.
    fn demonstrate(&mut self, observation: &[f32], deterministic: bool) -> Result<Action>;
    /// The name recorded as the demonstrations' source (an agent's algorithm id).
    fn demonstrator_name(&self) -> &'static str;
}

/// Format tag of a demonstrations file.
pub const FORMAT: &str = "cinder-demonstrations/1";
/// Metadata key: the algorithm of the agent that produced the demonstrations.
pub const SOURCE_KEY: &str = "cinder.source_algorithm";
/// Metadata key: the number of episodes.
pub const EPISODES_KEY: &str = "cinder.episodes";
/// The most transitions a file may claim (2^31: far beyond any demonstration set, and the
/// bound that keeps every size computation in range).
pub const MAX_TRANSITIONS: usize = 1 << 31;

/// A table of demonstrated transitions (see the [module docs](self) for the file format).
#[derive(Clone, Debug, PartialEq)]
pub struct Demonstrations {
    /// The env they were recorded on.
    pub env: EnvSpec,
    /// Its observation space.
    pub observation_space: Space,
    /// Its action space.
    pub action_space: Space,
    /// Algorithm id of the demonstrator.
    pub source: String,
    /// Observations, `len × obs_dim`, row-major.
    pub observations: Vec<f32>,
    /// Actions, `len × act_dim` (a Discrete action: its index).
    pub actions: Vec<f32>,
    /// Rewards.
    pub rewards: Vec<f64>,
    /// Next observations, `len × obs_dim`.
    pub next_observations: Vec<f32>,
    /// The transition ended its episode in a terminal state.
    pub terminated: Vec<bool>,
    /// The transition ended its episode by a time limit.
    pub truncated: Vec<bool>,
    /// Episode index of each transition (0, 1, … in order).
    pub episode: Vec<u64>,
}

fn bad(path: &Path, message: impl Into<String>) -> Error {
    Error::Demonstrations {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

impl Demonstrations {
    /// An empty table for `env`'s spaces.
    pub fn empty(env: &dyn Env, source: &str) -> Self {
        Self {
            env: env.spec(),
            observation_space: env.observation_space().clone(),
            action_space: env.action_space().clone(),
            source: source.to_string(),
            observations: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            next_observations: Vec::new(),
            terminated: Vec::new(),
            truncated: Vec::new(),
            episode: Vec::new(),
        }
    }

    /// Rolls out `agent` (deterministic actions unless `stochastic`) for `episodes` episodes,
    /// episode `i` from `reset(Some(seed + i))`, recording every transition.
    pub fn record<D: Demonstrator + ?Sized>(
        agent: &mut D,
        env: &mut dyn Env,
        episodes: usize,
        seed: u64,
        stochastic: bool,
    ) -> Result<Self> {
        let mut demos = Self::empty(env, agent.demonstrator_name());
        for i in 0..episodes {
            let mut obs = env.reset(Some(seed.wrapping_add(i as u64)));
            loop {
                let action = agent.demonstrate(&obs, !stochastic)?;
                let step = env.step(&action)?;
                demos.observations.extend_from_slice(&obs);
                demos.actions.extend(action.to_vec());
                demos.rewards.push(step.reward);
                demos.next_observations.extend_from_slice(&step.observation);
                demos.terminated.push(step.terminated);
                demos.truncated.push(step.truncated);
                demos.episode.push(i as u64);
                if step.done() {
                    break;
                }
                obs = step.observation;
            }
        }
        Ok(demos)
    }

    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether there are no transitions.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Width of an observation row.
    pub fn obs_dim(&self) -> usize {
        self.observation_space.flat_dim()
    }

    /// Width of an action row.
    pub fn act_dim(&self) -> usize {
        self.action_space.flat_dim()
    }

    /// Number of episodes.
    pub fn episodes(&self) -> usize {
        self.episode.last().map_or(0, |&e| e as usize + 1)
    }

    /// Each episode's return.
    pub fn episode_returns(&self) -> Vec<f64> {
        let mut returns = vec![0.0; self.episodes()];
        for (&e, r) in self.episode.iter().zip(&self.rewards) {
            returns[e as usize] += r;
        }
        returns
    }

    /// The first `k` episodes (all of them if there are fewer).
    pub fn first_episodes(&self, k: usize) -> Self {
        let n = self
            .episode
            .iter()
            .take_while(|&&e| (e as usize) < k)
            .count();
        let (o, a) = (self.obs_dim(), self.act_dim());
        // Clamped: the fields are public, so a hand-built table may be inconsistent.
        fn head<T: Clone>(v: &[T], len: usize) -> Vec<T> {
            v[..len.min(v.len())].to_vec()
        }
        Self {
            env: self.env.clone(),
            observation_space: self.observation_space.clone(),
            action_space: self.action_space.clone(),
            source: self.source.clone(),
            observations: head(&self.observations, n * o),
            actions: head(&self.actions, n * a),
            rewards: head(&self.rewards, n),
            next_observations: head(&self.next_observations, n * o),
            terminated: head(&self.terminated, n),
            truncated: head(&self.truncated, n),
            episode: head(&self.episode, n),
        }
    }

    /// Checks that every column has one row per transition (the fields are public, so a
    /// table built by hand may not).
    pub fn check_shapes(&self, path: &Path) -> Result<()> {
        let n = self.len();
        let (o, a) = (self.obs_dim(), self.act_dim());
        for (name, got, expected) in [
            ("observations", self.observations.len(), n * o),
            ("actions", self.actions.len(), n * a),
            ("next_observations", self.next_observations.len(), n * o),
            ("terminated", self.terminated.len(), n),
            ("truncated", self.truncated.len(), n),
            ("episode", self.episode.len(), n),
        ] {
            if got != expected {
                return Err(bad(
                    path,
                    format!("`{name}` holds {got} values; {n} transitions need {expected}"),
                ));
            }
        }
        Ok(())
    }

    /// Checks that the demonstrations were recorded in spaces equal to `env`'s.
    pub fn check_env(&self, env: &dyn Env, path: &Path) -> Result<()> {
        for (what, ours, theirs) in [
            (
                "observation",
                &self.observation_space,
                env.observation_space(),
            ),
            ("action", &self.action_space, env.action_space()),
        ] {
            if ours != theirs {
                return Err(bad(
                    path,
                    format!(
                        "recorded on {} with {what} space {ours}, but the env {} has {theirs}",
                        self.env.id,
                        env.spec().id
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Writes the table to `path` atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        self.check_shapes(path)?;
        let n = self.len();
        let le_f32 = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let le_i64 =
            |v: &mut dyn Iterator<Item = i64>| v.flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let bools = |v: &[bool]| v.iter().map(|&b| u8::from(b)).collect::<Vec<u8>>();
        let (o, a) = (self.obs_dim(), self.act_dim());
        let action = match self.action_space {
            Space::Discrete(_) => (
                Dtype::I64,
                vec![n],
                le_i64(&mut self.actions.iter().map(|&x| x as i64)),
            ),
            Space::Box { .. } => (Dtype::F32, vec![n, a], le_f32(&self.actions)),
        };
        let columns: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
            (
                "observation",
                Dtype::F32,
                vec![n, o],
                le_f32(&self.observations),
            ),
            ("action", action.0, action.1, action.2),
            (
                "reward",
                Dtype::F64,
                vec![n],
                self.rewards.iter().flat_map(|x| x.to_le_bytes()).collect(),
            ),
            (
                "next_observation",
                Dtype::F32,
                vec![n, o],
                le_f32(&self.next_observations),
            ),
            ("terminated", Dtype::BOOL, vec![n], bools(&self.terminated)),
            ("truncated", Dtype::BOOL, vec![n], bools(&self.truncated)),
            (
                "episode",
                Dtype::I64,
                vec![n],
                le_i64(&mut self.episode.iter().map(|&e| e as i64)),
            ),
        ];
        let views: Vec<(&str, TensorView<'_>)> = columns
            .iter()
            .map(|(name, dtype, shape, bytes)| {
                let view = TensorView::new(*dtype, shape.clone(), bytes)
                    .expect("shapes match the column lengths");
                (*name, view)
            })
            .collect();
        let metadata: HashMap<String, String> = [
            (keys::FORMAT, FORMAT.to_string()),
            (keys::VERSION, env!("CARGO_PKG_VERSION").to_string()),
            (keys::ENV, to_json(&self.env)),
            (keys::OBSERVATION_SPACE, to_json(&self.observation_space)),
            (keys::ACTION_SPACE, to_json(&self.action_space)),
            (SOURCE_KEY, self.source.clone()),
            (EPISODES_KEY, self.episodes().to_string()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        let bytes = safetensors::serialize(views, Some(metadata))
            .map_err(|e| CheckpointError::Serialize(e.to_string()))?;
        Ok(atomic_write(path, &bytes)?)
    }

    /// Reads and validates a table written by [`write`](Self::write) (or by Python in the
    /// same format): format tag, spaces, every column's dtype and shape, and that observations
    /// are finite and actions lie in the action space.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let corrupt = |e: safetensors::SafeTensorError| {
            Error::Checkpoint(CheckpointError::Corrupt {
                path: path.to_path_buf(),
                message: e.to_string(),
            })
        };
        let tensors = SafeTensors::deserialize(&bytes).map_err(corrupt)?;
        let (_, header) = SafeTensors::read_metadata(&bytes).map_err(corrupt)?;
        let meta = header.metadata().clone().unwrap_or_default();
        let (env, observation_space, action_space, source) = read_header(&meta, path)?;
        let n = tensors
            .tensor("reward")
            .map_err(|_| bad(path, "no `reward` tensor"))?
            .shape()
            .first()
            .copied()
            .unwrap_or(0);
        if n > MAX_TRANSITIONS {
            return Err(bad(
                path,
                format!("{n} transitions exceed the limit of {MAX_TRANSITIONS}"),
            ));
        }
        let (o, a) = (observation_space.flat_dim(), action_space.flat_dim());
        let column = |name: &str, dtype: Dtype, shape: &[usize]| -> Result<Vec<u8>> {
            let view = tensors
                .tensor(name)
                .map_err(|_| bad(path, format!("no `{name}` tensor")))?;
            if view.dtype() != dtype || view.shape() != shape {
                return Err(bad(
                    path,
                    format!(
                        "tensor `{name}` is {:?} {:?}; expected {dtype:?} {shape:?}",
                        view.dtype(),
                        view.shape()
                    ),
                ));
            }
            Ok(view.data().to_vec())
        };
        let f32s = |b: Vec<u8>| -> Vec<f32> {
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect()
        };
        let i64s = |b: Vec<u8>| -> Vec<i64> {
            b.chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().expect("8-byte chunk")))
                .collect()
        };
        let flags = |name: &str| -> Result<Vec<bool>> {
            Ok(column(name, Dtype::BOOL, &[n])?
                .into_iter()
                .map(|b| b != 0)
                .collect())
        };
        let actions: Vec<f32> = match action_space {
            Space::Discrete(_) => i64s(column("action", Dtype::I64, &[n])?)
                .into_iter()
                .map(|x| x as f32)
                .collect(),
            Space::Box { .. } => f32s(column("action", Dtype::F32, &[n, a])?),
        };
        let (terminated, truncated) = (flags("terminated")?, flags("truncated")?);
        let episode_raw = i64s(column("episode", Dtype::I64, &[n])?);
        let demos = Self {
            episode: episode_numbers(&episode_raw, &terminated, &truncated, path)?,
            observations: f32s(column("observation", Dtype::F32, &[n, o])?),
            next_observations: f32s(column("next_observation", Dtype::F32, &[n, o])?),
            rewards: column("reward", Dtype::F64, &[n])?
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8-byte chunk")))
                .collect(),
            env,
            observation_space,
            action_space,
            source,
            actions,
            terminated,
            truncated,
        };
        demos.check_values(path)?;
        Ok(demos)
    }

    /// Every observation and reward finite, every action in the action space.
    fn check_values(&self, path: &Path) -> Result<()> {
        if let Some(i) = self
            .observations
            .iter()
            .chain(&self.next_observations)
            .position(|v| !v.is_finite())
        {
            return Err(bad(path, format!("observation value {i} is not finite")));
        }
        if let Some(i) = self.rewards.iter().position(|r| !r.is_finite()) {
            return Err(bad(path, format!("reward of row {i} is not finite")));
        }
        if let Some(i) = self
            .actions
            .chunks_exact(self.action_space.flat_dim().max(1))
            .position(|row| Action::from_slice(&self.action_space, row).is_err())
        {
            return Err(bad(
                path,
                format!(
                    "action of row {i} is not in the action space {}",
                    self.action_space
                ),
            ));
        }
        Ok(())
    }

    /// [`read`](Self::read) followed by [`check_env`](Self::check_env).
    pub fn read_for(path: &Path, env: &dyn Env) -> Result<Self> {
        let demos = Self::read(path)?;
        demos.check_env(env, path)?;
        Ok(demos)
    }
}

fn to_json(value: &impl serde::Serialize) -> String {
    serde_json::to_string(value).expect("specs and spaces serialise")
}

/// The header's env spec, spaces and source algorithm (the format tag checked).
fn read_header(
    meta: &HashMap<String, String>,
    path: &Path,
) -> Result<(EnvSpec, Space, Space, String)> {
    let get = |key: &str| {
        meta.get(key).ok_or_else(|| {
            bad(
                path,
                format!("no `{key}` metadata: not a demonstrations file"),
            )
        })
    };
    if get(keys::FORMAT)? != FORMAT {
        return Err(bad(
            path,
            format!("format is `{}`, expected `{FORMAT}`", get(keys::FORMAT)?),
        ));
    }
    let parse = |key: &str| -> Result<serde_json::Value> {
        serde_json::from_str(get(key)?).map_err(|e| bad(path, format!("`{key}`: {e}")))
    };
    let from = |key: &str| -> Result<Space> {
        let space: Space =
            serde_json::from_value(parse(key)?).map_err(|e| bad(path, format!("`{key}`: {e}")))?;
        space
            .check()
            .map_err(|m| bad(path, format!("`{key}`: {m}")))?;
        Ok(space)
    };
    let env: EnvSpec = serde_json::from_value(parse(keys::ENV)?)
        .map_err(|e| bad(path, format!("`{}`: {e}", keys::ENV)))?;
    let observation_space = from(keys::OBSERVATION_SPACE)?;
    let action_space = from(keys::ACTION_SPACE)?;
    let source = get(SOURCE_KEY)?.clone();
    Ok((env, observation_space, action_space, source))
}

/// The rows' episode numbers, checked: 0, 1, … in order, each episode closed by a terminal or
/// truncated transition.
fn episode_numbers(
    raw: &[i64],
    terminated: &[bool],
    truncated: &[bool],
    path: &Path,
) -> Result<Vec<u64>> {
    let n = raw.len();
    // Episodes are numbered 0, 1, … in order, each closed by a terminal or truncated
    // transition; rows of one episode chain (next observation = following observation).
    let mut episode = Vec::with_capacity(n);
    let mut expected = 0i64;
    for (i, &e) in raw.iter().enumerate() {
        if e != expected {
            return Err(bad(
                path,
                format!("row {i} is in episode {e}; episodes must be numbered 0, 1, … in order"),
            ));
        }
        episode.push(e as u64);
        if terminated[i] || truncated[i] {
            expected += 1;
        }
    }
    if n > 0 && !(terminated[n - 1] || truncated[n - 1]) {
        return Err(bad(
            path,
            "the last episode has no end (terminated or truncated)",
        ));
    }
    Ok(episode)
}
