//! The environment registry: ids → constructors with Gymnasium's time limits and kwargs.

use serde::Serialize;
use serde_json::Value;

use super::classic::{Acrobot, CartPole, MountainCar, MountainCarContinuous, Pendulum};
use super::memory::{CountRecall, RepeatPrevious, TMazePassive};
use super::toy::{FrozenLakeConfig, TabularEnv, TaxiConfig, frozen_lake, lecture_grid, taxi};
use super::wrappers::{HistoryWindow, ObservationMask, TimeLimit};
use super::{Env, EnvError, EnvSpec, Space};

use super::Kwargs;
type Builder = fn(&str, &Kwargs) -> Result<Box<dyn Env>, EnvError>;

/// A registered environment id and what it is.
#[derive(Clone, Debug, Serialize)]
pub struct EnvInfo {
    /// The id given to [`make`].
    pub id: &'static str,
    /// The time limit `make` applies.
    pub max_episode_steps: usize,
    /// Gymnasium's "solved" threshold, where it has one.
    pub reward_threshold: Option<f64>,
    /// One line on what it is.
    pub description: &'static str,
    /// Its observation space.
    pub observation_space: Space,
    /// Its action space.
    pub action_space: Space,
}

struct Entry {
    id: &'static str,
    max_episode_steps: usize,
    reward_threshold: Option<f64>,
    description: &'static str,
    build: Builder,
}

const ENTRIES: &[Entry] = &[
    Entry {
        id: "CartPole-v1",
        max_episode_steps: 500,
        reward_threshold: Some(475.0),
        description: "balance a pole on a cart; push left or right",
        build: |id, kw| {
            let sb = take_bool(id, kw, "sutton_barto_reward", false)?;
            no_more(id, kw, &["sutton_barto_reward"])?;
            Ok(Box::new(CartPole::new().with_sutton_barto_reward(sb)))
        },
    },
    Entry {
        id: "ContinuousCartPole-v0",
        max_episode_steps: 500,
        reward_threshold: Some(475.0),
        description: "CartPole driven by a continuous force 10·a, a in [-1, 1]",
        build: |id, kw| {
            no_more(id, kw, &[])?;
            Ok(Box::new(CartPole::continuous()))
        },
    },
    Entry {
        id: "CartPoleNoVel-v1",
        max_episode_steps: 500,
        reward_threshold: Some(475.0),
        description: "CartPole-v1 observing only (x, θ): a POMDP",
        build: |id, kw| {
            no_more(id, kw, &[])?;
            Ok(Box::new(
                ObservationMask::new(CartPole::new(), vec![0, 2])?.with_id(id),
            ))
        },
    },
    Entry {
        id: "ContinuousCartPoleNoVel-v0",
        max_episode_steps: 500,
        reward_threshold: Some(475.0),
        description: "ContinuousCartPole-v0 observing only (x, θ): a POMDP",
        build: |id, kw| {
            no_more(id, kw, &[])?;
            Ok(Box::new(
                ObservationMask::new(CartPole::continuous(), vec![0, 2])?.with_id(id),
            ))
        },
    },
    Entry {
        id: "Pendulum-v1",
        max_episode_steps: 200,
        reward_threshold: None,
        description: "swing up and hold an inverted pendulum; torque in [-2, 2]",
        build: |id, kw| {
            let g = take_f64(id, kw, "g", 10.0)?;
            no_more(id, kw, &["g"])?;
            Ok(Box::new(Pendulum::with_gravity(g)))
        },
    },
    Entry {
        id: "PendulumNoVel-v1",
        max_episode_steps: 200,
        reward_threshold: None,
        description: "Pendulum-v1 observing only (cos θ, sin θ): a POMDP",
        build: |id, kw| {
            let g = take_f64(id, kw, "g", 10.0)?;
            no_more(id, kw, &["g"])?;
            Ok(Box::new(
                ObservationMask::new(Pendulum::with_gravity(g), vec![0, 1])?.with_id(id),
            ))
        },
    },
    Entry {
        id: "MountainCarContinuous-v0",
        max_episode_steps: 999,
        reward_threshold: Some(90.0),
        description: "drive an underpowered car up a hill; force in [-1, 1]",
        build: |id, kw| {
            let gv = take_f64(id, kw, "goal_velocity", 0.0)?;
            no_more(id, kw, &["goal_velocity"])?;
            Ok(Box::new(MountainCarContinuous::with_goal_velocity(gv)))
        },
    },
    Entry {
        id: "MountainCar-v0",
        max_episode_steps: 200,
        reward_threshold: Some(-110.0),
        description: "drive an underpowered car up a hill; push left, none or right",
        build: |id, kw| {
            let gv = take_f64(id, kw, "goal_velocity", 0.0)?;
            no_more(id, kw, &["goal_velocity"])?;
            Ok(Box::new(MountainCar::with_goal_velocity(gv)))
        },
    },
    Entry {
        id: "Acrobot-v1",
        max_episode_steps: 500,
        reward_threshold: Some(-100.0),
        description: "swing a two-link arm's tip above a line; torque -1, 0 or +1",
        build: |id, kw| {
            no_more(id, kw, &[])?;
            Ok(Box::new(Acrobot::new()))
        },
    },
    Entry {
        id: "FrozenLake-v1",
        max_episode_steps: 100,
        reward_threshold: Some(0.70),
        description: "cross a slippery 4x4 frozen lake to the goal (Gymnasium's default)",
        build: |id, kw| Ok(Box::new(make_tabular(id, kw)?)),
    },
    Entry {
        id: "FrozenLakeDeterministic-v1",
        max_episode_steps: 100,
        reward_threshold: Some(1.0),
        description: "FrozenLake-v1 with is_slippery=False",
        build: |id, kw| Ok(Box::new(make_tabular(id, kw)?)),
    },
    Entry {
        id: "FrozenLake8x8-v1",
        max_episode_steps: 200,
        reward_threshold: Some(0.85),
        description: "the slippery 8x8 frozen lake",
        build: |id, kw| Ok(Box::new(make_tabular(id, kw)?)),
    },
    Entry {
        id: "Taxi-v4",
        max_episode_steps: 200,
        reward_threshold: Some(8.0),
        description: "pick up and drop off a passenger on a 5x5 grid",
        build: |id, kw| Ok(Box::new(make_tabular(id, kw)?)),
    },
    Entry {
        id: "LectureGrid-v0",
        max_episode_steps: 100,
        reward_threshold: Some(8.0),
        description: "the robotics lecture's 5-cell grid world (a b c / d e)",
        build: |id, kw| Ok(Box::new(make_tabular(id, kw)?)),
    },
    Entry {
        id: "RepeatPreviousEasy-v0",
        max_episode_steps: 52,
        reward_threshold: None,
        description: "POPGym: name the suit shown 3 steps ago (k 4, 1 deck, 51 steps; the env ends itself)",
        build: |id, kw| {
            no_more(id, kw, &[])?;
            Ok(Box::new(RepeatPrevious::new("RepeatPreviousEasy-v0", 1, 4)))
        },
    },
    Entry {
        id: "RepeatPreviousMedium-v0",
        max_episode_steps: 104,
        reward_threshold: None,
        description: "POPGym: name the suit shown 31 steps ago (k 32, 2 decks, 103 steps)",
        build: |id, kw| {
            no_more(id, kw, &[])?;
            Ok(Box::new(RepeatPrevious::new(
                "RepeatPreviousMedium-v0",
                2,
                32,
            )))
        },
    },
    Entry {
        id: "RepeatPreviousHard-v0",
        max_episode_steps: 156,
        reward_threshold: None,
        description: "POPGym: name the suit shown 63 steps ago (k 64, 3 decks, 155 steps)",
        build: |id, kw| {
            no_more(id, kw, &[])?;
            Ok(Box::new(RepeatPrevious::new(
                "RepeatPreviousHard-v0",
                3,
                64,
            )))
        },
    },
    Entry {
        id: "CountRecallEasy-v0",
        max_episode_steps: 52,
        reward_threshold: None,
        description: "POPGym: count the value cards of the queried colour seen so far (1 deck, 51 steps)",
        build: |id, kw| {
            no_more(id, kw, &[])?;
            Ok(Box::new(CountRecall::easy()))
        },
    },
    Entry {
        id: "TMazePassive-v0",
        // The maze ends its own episodes after corridor_len + 1 steps.
        max_episode_steps: MAX_CORRIDOR + 2,
        reward_threshold: None,
        description: "Memory-RL's passive T-Maze: the goal side is shown at step 0 only; walk corridor_len (50) cells and turn",
        build: |id, kw| {
            let len = take_f64(id, kw, "corridor_len", 50.0)?;
            if !(1.0..=MAX_CORRIDOR as f64).contains(&len) || len.fract() != 0.0 {
                return Err(EnvError::InvalidArgument {
                    env: id.into(),
                    message: format!(
                        "corridor_len must be an integer in 1..={MAX_CORRIDOR}, got {len}"
                    ),
                });
            }
            let penalty = take_f64(id, kw, "penalty", -1.0 / len)?;
            if !(penalty <= 0.0 && penalty.is_finite()) {
                return Err(EnvError::InvalidArgument {
                    env: id.into(),
                    message: format!("penalty must be ≤ 0, got {penalty}"),
                });
            }
            no_more(id, kw, &["corridor_len", "penalty"])?;
            Ok(Box::new(TMazePassive::new(len as usize, penalty)))
        },
    },
];

/// The longest T-Maze corridor.
const MAX_CORRIDOR: usize = 1_000_000;

/// Makes a tabular env (FrozenLake*, Taxi-v4, LectureGrid-v0) as the concrete
/// [`TabularEnv`], whose transition table tabular methods read. No time limit is applied.
pub fn make_tabular(id: &str, kw: &Kwargs) -> Result<TabularEnv, EnvError> {
    match id {
        "FrozenLake-v1" => frozen_lake_from(id, kw, "4x4", true),
        "FrozenLakeDeterministic-v1" => frozen_lake_from(id, kw, "4x4", false),
        "FrozenLake8x8-v1" => frozen_lake_from(id, kw, "8x8", true),
        "Taxi-v4" => taxi_from(id, kw),
        "LectureGrid-v0" => {
            no_more(id, kw, &[])?;
            Ok(lecture_grid())
        }
        _ => match entry(id) {
            Ok(_) => Err(EnvError::Unsupported {
                env: id.to_string(),
                what: "a transition table (it is not a tabular env)",
            }),
            Err(e) => Err(e),
        },
    }
}

fn taxi_from(id: &str, kw: &Kwargs) -> Result<TabularEnv, EnvError> {
    let defaults = TaxiConfig::default();
    let config = TaxiConfig {
        is_rainy: take_bool(id, kw, "is_rainy", defaults.is_rainy)?,
        rainy_probability: take_f64(id, kw, "rainy_probability", defaults.rainy_probability)?,
    };
    if take_bool(id, kw, "fickle_passenger", false)? {
        return Err(EnvError::Unsupported {
            env: id.into(),
            what: "fickle_passenger=True",
        });
    }
    no_more(
        id,
        kw,
        &[
            "is_rainy",
            "rainy_probability",
            "fickle_passenger",
            "fickle_probability",
        ],
    )?;
    taxi(spec_with(id, kw), &config)
}

fn frozen_lake_from(
    id: &str,
    kw: &Kwargs,
    default_map: &str,
    default_slippery: bool,
) -> Result<TabularEnv, EnvError> {
    let map = match kw.get("map_name") {
        None => default_map.to_string(),
        Some(Value::String(s)) => s.clone(),
        Some(other) => return Err(bad(id, "map_name", "a string", other)),
    };
    let mut config =
        FrozenLakeConfig::map(&map, take_bool(id, kw, "is_slippery", default_slippery)?)?;
    config.success_rate = take_f64(id, kw, "success_rate", config.success_rate)?;
    if let Some(desc) = kw.get("desc").filter(|v| !v.is_null()) {
        let rows = desc
            .as_array()
            .and_then(|rows| rows.iter().map(|r| r.as_str().map(String::from)).collect())
            .ok_or_else(|| bad(id, "desc", "a list of strings", desc))?;
        config.desc = rows;
    }
    no_more(id, kw, &["map_name", "is_slippery", "success_rate", "desc"])?;
    frozen_lake(spec_with(id, kw), &config)
}

fn spec_with(id: &str, kw: &Kwargs) -> EnvSpec {
    EnvSpec {
        kwargs: kw.clone(),
        ..EnvSpec::new(id)
    }
}

fn bad(id: &str, key: &str, expected: &str, got: &Value) -> EnvError {
    EnvError::InvalidArgument {
        env: id.to_string(),
        message: format!("`{key}` must be {expected}, got {got}"),
    }
}

fn take_bool(id: &str, kw: &Kwargs, key: &str, default: bool) -> Result<bool, EnvError> {
    match kw.get(key) {
        None => Ok(default),
        Some(Value::Bool(b)) => Ok(*b),
        Some(other) => Err(bad(id, key, "a boolean", other)),
    }
}

fn take_f64(id: &str, kw: &Kwargs, key: &str, default: f64) -> Result<f64, EnvError> {
    match kw.get(key) {
        None => Ok(default),
        Some(v) => v
            .as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| bad(id, key, "a finite number", v)),
    }
}

fn no_more(id: &str, kw: &Kwargs, known: &[&str]) -> Result<(), EnvError> {
    match kw.keys().find(|k| !known.contains(&k.as_str())) {
        None => Ok(()),
        Some(k) => Err(EnvError::InvalidArgument {
            env: id.to_string(),
            message: if known.is_empty() {
                format!("unknown keyword `{k}` (this env takes none)")
            } else {
                format!("unknown keyword `{k}` (known: {})", known.join(", "))
            },
        }),
    }
}

fn entry(id: &str) -> Result<&'static Entry, EnvError> {
    ENTRIES
        .iter()
        .find(|e| e.id == id)
        .ok_or_else(|| EnvError::UnknownEnv {
            id: id.to_string(),
            known: env_ids().join(", "),
        })
}

/// All registered ids.
pub fn env_ids() -> Vec<&'static str> {
    ENTRIES.iter().map(|e| e.id).collect()
}

/// Every registered env with its spaces, for listings (`cinder envs`).
pub fn registered() -> Vec<EnvInfo> {
    ENTRIES
        .iter()
        .map(|e| {
            let env = (e.build)(e.id, &Kwargs::new()).expect("registered defaults build");
            EnvInfo {
                id: e.id,
                max_episode_steps: e.max_episode_steps,
                reward_threshold: e.reward_threshold,
                description: e.description,
                observation_space: env.observation_space().clone(),
                action_space: env.action_space().clone(),
            }
        })
        .collect()
}

/// Makes a registered env wrapped in its time limit, as `gymnasium.make(id)`.
///
/// ```
/// let mut env = cinder::env::make("CartPole-v1").unwrap();
/// let obs = env.reset(Some(0));
/// assert_eq!(obs.len(), 4);
/// ```
pub fn make(id: &str) -> Result<Box<dyn Env>, EnvError> {
    make_with(id, &Kwargs::new())
}

/// Makes a registered env with keyword arguments (`gymnasium.make(id, **kwargs)`), e.g.
/// `{"is_slippery": false}` for FrozenLake. Unknown keywords are errors.
pub fn make_with(id: &str, kwargs: &Kwargs) -> Result<Box<dyn Env>, EnvError> {
    if let Some(gym_id) = id.strip_prefix(GYM_PREFIX) {
        return make_gymnasium(id, gym_id, kwargs, None);
    }
    let e = entry(id)?;
    let inner = (e.build)(e.id, kwargs)?;
    Ok(Box::new(TimeLimit::new(inner, e.max_episode_steps)))
}

/// The prefix of Gymnasium ids (`gym:HalfCheetah-v5`), made by the `gymnasium` feature's bridge.
pub const GYM_PREFIX: &str = "gym:";

/// `gymnasium.make(gym_id, **kwargs)` through the bridge, or the error saying which feature a
/// build without it needs.
#[cfg(any(feature = "gymnasium", feature = "python"))]
fn make_gymnasium(
    _id: &str,
    gym_id: &str,
    kwargs: &Kwargs,
    max_episode_steps: Option<usize>,
) -> Result<Box<dyn Env>, EnvError> {
    Ok(Box::new(super::gymnasium::make(
        gym_id,
        kwargs,
        max_episode_steps,
    )?))
}

#[cfg(not(any(feature = "gymnasium", feature = "python")))]
fn make_gymnasium(
    id: &str,
    _gym_id: &str,
    _kwargs: &Kwargs,
    _max_episode_steps: Option<usize>,
) -> Result<Box<dyn Env>, EnvError> {
    Err(EnvError::NeedsFeature {
        env: id.to_string(),
        feature: "gymnasium",
    })
}

/// The longest time limit an env spec may ask for (a spec read from a file could otherwise ask
/// for episodes that never end).
pub const MAX_EPISODE_STEPS: usize = 100_000_000;

/// Makes an env from a recorded [`EnvSpec`] (as stored in checkpoints), honouring a time limit
/// that differs from the registered one and re-applying a history window.
pub fn make_from_spec(spec: &EnvSpec) -> Result<Box<dyn Env>, EnvError> {
    if let Some(limit) = spec.max_episode_steps
        && !(1..=MAX_EPISODE_STEPS).contains(&limit)
    {
        return Err(EnvError::InvalidArgument {
            env: spec.id.clone(),
            message: format!("max_episode_steps {limit} is not in 1..={MAX_EPISODE_STEPS}"),
        });
    }
    let mut env: Box<dyn Env> = match spec.id.strip_prefix(GYM_PREFIX) {
        Some(gym_id) => make_gymnasium(&spec.id, gym_id, &spec.kwargs, spec.max_episode_steps)?,
        None => {
            let e = entry(&spec.id)?;
            let inner = (e.build)(e.id, &spec.kwargs)?;
            let limit = spec.max_episode_steps.unwrap_or(e.max_episode_steps);
            Box::new(TimeLimit::new(inner, limit))
        }
    };
    if let Some(keep) = &spec.observation_mask {
        env = Box::new(ObservationMask::new(env, keep.clone())?);
    }
    match spec.history_window {
        Some(len) => Ok(Box::new(HistoryWindow::new(env, len)?)),
        None => Ok(env),
    }
}
