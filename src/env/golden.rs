//! Replays Gymnasium reference traces against our environments (`cinder check-env`).
//!
//! Two formats, both written by Gymnasium itself:
//! - trajectories: `{"env", "kwargs"?, "trajectories": [{"seed", "initial_obs",
//!   "initial_state", "actions", "steps": [{"obs", "reward", "terminated", "truncated"}]}]}`.
//!   Each trajectory is replayed from the recorded internal state with the recorded actions.
//! - transition tables: `{"env", "kwargs", "max_episode_steps", "transitions":
//!   {state: {action: [{"p", "next", "reward", "terminated"}]}}}` (Gymnasium's `env.P`),
//!   compared entry by entry.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::{Action, EnvError, make_tabular, make_with};

/// Largest observation error still counted as a match (float32 precision).
pub const OBS_TOLERANCE: f64 = 1e-5;
/// Largest reward error still counted as a match.
pub const REWARD_TOLERANCE: f64 = 1e-6;

/// Errors reading or applying a trace file.
#[derive(thiserror::Error, Debug)]
pub enum TraceError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not JSON in either trace format.
    #[error("{path} is not a trace file: {message}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// The env named in the file could not be made or driven.
    #[error(transparent)]
    Env(#[from] EnvError),
}

/// The result of replaying a trace file: one JSON line of `cinder check-env`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TraceReport {
    /// The env id from the file.
    pub env: String,
    /// Trajectories replayed (0 for a transition table).
    pub trajectories: usize,
    /// Steps compared (for a table: transitions compared).
    pub steps: usize,
    /// Largest |observation difference| over all compared observations.
    pub max_obs_abs_err: f64,
    /// Rewards differing by more than [`REWARD_TOLERANCE`].
    pub reward_mismatches: usize,
    /// `terminated`/`truncated` flags that differ.
    pub flag_mismatches: usize,
    /// Observations differing by more than [`OBS_TOLERANCE`].
    pub obs_mismatches: usize,
    /// Table entries whose outcome list, next state or probability differ (tables only).
    pub transition_mismatches: usize,
}

impl TraceReport {
    fn new(env: &str) -> Self {
        Self {
            env: env.to_string(),
            trajectories: 0,
            steps: 0,
            max_obs_abs_err: 0.0,
            reward_mismatches: 0,
            flag_mismatches: 0,
            obs_mismatches: 0,
            transition_mismatches: 0,
        }
    }

    /// Whether everything matched.
    pub fn passed(&self) -> bool {
        self.obs_mismatches == 0
            && self.reward_mismatches == 0
            && self.flag_mismatches == 0
            && self.transition_mismatches == 0
            && self.steps > 0
    }

    fn compare_obs(&mut self, ours: &[f32], theirs: &[f64]) {
        let err = if ours.len() != theirs.len() {
            f64::INFINITY
        } else {
            ours.iter()
                .zip(theirs)
                .map(|(a, b)| (*a as f64 - b).abs())
                .fold(0.0, f64::max)
        };
        self.max_obs_abs_err = self.max_obs_abs_err.max(err);
        if err > OBS_TOLERANCE {
            self.obs_mismatches += 1;
        }
    }
}

/// Replays the trace file at `path`.
pub fn check_file(path: &Path) -> Result<TraceReport, TraceError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| TraceError::Io {
        path: name.clone(),
        source,
    })?;
    let value: Value = serde_json::from_str(&text).map_err(|e| TraceError::Format {
        path: name.clone(),
        message: e.to_string(),
    })?;
    check_value(&value).map_err(|e| match e {
        TraceError::Format { message, .. } => TraceError::Format {
            path: name,
            message,
        },
        other => other,
    })
}

fn format_err(message: impl Into<String>) -> TraceError {
    TraceError::Format {
        path: String::new(),
        message: message.into(),
    }
}

#[derive(Deserialize)]
struct TrajectoryFile {
    env: String,
    #[serde(default)]
    kwargs: BTreeMap<String, Value>,
    trajectories: Vec<Trajectory>,
}

#[derive(Deserialize)]
struct Trajectory {
    seed: u64,
    initial_obs: Vec<f64>,
    initial_state: Vec<f64>,
    actions: Vec<Value>,
    steps: Vec<RecordedStep>,
}

#[derive(Deserialize)]
struct RecordedStep {
    obs: Vec<f64>,
    reward: f64,
    terminated: bool,
    truncated: bool,
}

#[derive(Deserialize)]
struct TableFile {
    env: String,
    #[serde(default)]
    kwargs: BTreeMap<String, Value>,
    transitions: BTreeMap<String, BTreeMap<String, Vec<RecordedOutcome>>>,
}

#[derive(Deserialize)]
struct RecordedOutcome {
    p: f64,
    next: usize,
    reward: f64,
    terminated: bool,
}

/// Replays an already-parsed trace (either format).
pub fn check_value(value: &Value) -> Result<TraceReport, TraceError> {
    if value.get("transitions").is_some() {
        let file: TableFile =
            serde_json::from_value(value.clone()).map_err(|e| format_err(e.to_string()))?;
        check_table(&file)
    } else if value.get("trajectories").is_some() {
        let file: TrajectoryFile =
            serde_json::from_value(value.clone()).map_err(|e| format_err(e.to_string()))?;
        check_trajectories(&file)
    } else {
        Err(format_err(
            "expected a `trajectories` or a `transitions` field",
        ))
    }
}

fn reward_matches(ours: f64, theirs: f64) -> bool {
    (ours - theirs).abs() <= REWARD_TOLERANCE * theirs.abs().max(1.0)
}

fn check_trajectories(file: &TrajectoryFile) -> Result<TraceReport, TraceError> {
    let mut env = make_with(&file.env, &file.kwargs)?;
    let mut report = TraceReport::new(&file.env);
    for (ti, traj) in file.trajectories.iter().enumerate() {
        if traj.actions.len() != traj.steps.len() {
            return Err(format_err(format!(
                "trajectory {ti} has {} actions but {} steps",
                traj.actions.len(),
                traj.steps.len()
            )));
        }
        report.trajectories += 1;
        env.reset(Some(traj.seed));
        let obs = env.set_state(&traj.initial_state)?;
        report.compare_obs(&obs, &traj.initial_obs);
        for (k, (raw, expected)) in traj.actions.iter().zip(&traj.steps).enumerate() {
            let action = parse_action(raw)
                .ok_or_else(|| format_err(format!("trajectory {ti} step {k}: bad action {raw}")))?;
            let step = env.step(&action)?;
            report.steps += 1;
            report.compare_obs(&step.observation, &expected.obs);
            if !reward_matches(step.reward, expected.reward) {
                report.reward_mismatches += 1;
            }
            if step.terminated != expected.terminated || step.truncated != expected.truncated {
                report.flag_mismatches += 1;
            }
        }
    }
    Ok(report)
}

fn parse_action(raw: &Value) -> Option<Action> {
    match raw {
        Value::Number(n) => n.as_u64().map(|a| Action::Discrete(a as usize)),
        Value::Array(values) => values
            .iter()
            .map(|v| v.as_f64().map(|x| x as f32))
            .collect::<Option<Vec<f32>>>()
            .map(Action::Continuous),
        _ => None,
    }
}

fn check_table(file: &TableFile) -> Result<TraceReport, TraceError> {
    let env = make_tabular(&file.env, &file.kwargs)?;
    let mut report = TraceReport::new(&file.env);
    let parse = |key: &str| {
        key.parse::<usize>()
            .map_err(|_| format_err(format!("`{key}` is not a state or action index")))
    };
    let mut entries = 0;
    for (s_key, actions) in &file.transitions {
        let s = parse(s_key)?;
        for (a_key, outcomes) in actions {
            let a = parse(a_key)?;
            entries += 1;
            if s >= env.n_states() || a >= env.n_actions() {
                report.transition_mismatches += 1;
                continue;
            }
            let ours = env.transitions(s, a);
            if ours.len() != outcomes.len() {
                report.transition_mismatches += 1;
                continue;
            }
            for (o, t) in ours.iter().zip(outcomes) {
                report.steps += 1;
                report.max_obs_abs_err = report
                    .max_obs_abs_err
                    .max((o.next_state as f64 - t.next as f64).abs());
                if o.next_state != t.next || (o.probability - t.p).abs() > 1e-12 {
                    report.transition_mismatches += 1;
                }
                if !reward_matches(o.reward, t.reward) {
                    report.reward_mismatches += 1;
                }
                if o.terminated != t.terminated {
                    report.flag_mismatches += 1;
                }
            }
        }
    }
    // Every (state, action) pair of ours must appear in the file.
    report.transition_mismatches += (env.n_states() * env.n_actions()).saturating_sub(entries);
    Ok(report)
}
