//! Small discrete tasks defined by a full transition table: FrozenLake, Taxi and the robotics
//! lecture's grid world. All are one [`TabularEnv`], so tabular methods (value iteration,
//! Q-learning) can read the model directly through [`TabularEnv::transitions`].

mod frozen_lake;
mod lecture_grid;
mod taxi;

pub use frozen_lake::{FrozenLakeConfig, frozen_lake};
pub use lecture_grid::{LectureCell, lecture_grid};
pub use taxi::{TaxiConfig, decode as taxi_decode, taxi};

use super::render::GridDrawing;
use super::{Action, Env, EnvError, EnvRng, EnvSpec, Space, Step};

/// One possible outcome of taking an action in a state (an entry of Gymnasium's `env.P`).
#[derive(Clone, Debug, PartialEq)]
pub struct Transition {
    /// Probability of this outcome.
    pub probability: f64,
    /// The next state.
    pub next_state: usize,
    /// The reward received.
    pub reward: f64,
    /// Whether the episode ends there.
    pub terminated: bool,
}

/// How far a distribution's sum may be from 1 (FrozenLake's slips are thirds).
pub const PROBABILITY_TOLERANCE: f64 = 1e-6;

/// Checks probabilities in `[0, 1]` summing to 1 (within [`PROBABILITY_TOLERANCE`]); the error
/// says what is wrong.
fn check_distribution(probabilities: impl Iterator<Item = f64>) -> Result<(), String> {
    let mut sum = 0.0;
    let mut count = 0;
    for p in probabilities {
        if !(0.0..=1.0).contains(&p) {
            return Err(format!("has a probability {p} outside [0, 1]"));
        }
        sum += p;
        count += 1;
    }
    if count == 0 {
        return Err("is empty".into());
    }
    if (sum - 1.0).abs() > PROBABILITY_TOLERANCE {
        return Err(format!("sums to {sum}, not 1"));
    }
    Ok(())
}

/// Checks a probability parameter of a tabular env (`field` names it in the error).
fn check_probability(spec: &EnvSpec, field: &str, value: f64) -> Result<(), EnvError> {
    if (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(EnvError::InvalidArgument {
            env: spec.id.clone(),
            message: format!("{field} must be in [0, 1], got {value}"),
        })
    }
}

/// A finite MDP given by its transition table: `table[s][a]` lists the outcomes in Gymnasium's
/// order, and sampling follows Gymnasium's `categorical_sample` (cumulative sum > u).
#[derive(Clone, Debug)]
pub struct TabularEnv {
    spec: EnvSpec,
    drawing: Option<Drawing>,
    table: Vec<Vec<Vec<Transition>>>,
    initial: Vec<f64>,
    state: Option<usize>,
    ended: bool,
    rng: EnvRng,
    observation_space: Space,
    action_space: Space,
}

impl TabularEnv {
    /// Builds an env from its table and initial-state distribution, checked: at least one state
    /// and one action, the same actions in every state, at least one outcome per action, every
    /// next state in range, finite rewards, and probabilities in `[0, 1]` that sum to 1 (within
    /// [`PROBABILITY_TOLERANCE`]) for the initial distribution and every `(state, action)`.
    pub fn new(
        spec: EnvSpec,
        table: Vec<Vec<Vec<Transition>>>,
        initial: Vec<f64>,
    ) -> Result<Self, EnvError> {
        let invalid = |message: String| EnvError::InvalidArgument {
            env: spec.id.clone(),
            message,
        };
        let n_states = table.len();
        let n_actions = table.first().map_or(0, Vec::len);
        if n_states == 0 || n_actions == 0 {
            return Err(invalid(format!(
                "a tabular env needs at least one state and one action, got {n_states} and {n_actions}"
            )));
        }
        if initial.len() != n_states {
            return Err(invalid(format!(
                "{} initial probabilities for {n_states} states",
                initial.len()
            )));
        }
        check_distribution(initial.iter().copied())
            .map_err(|why| invalid(format!("the initial distribution {why}")))?;
        for (s, actions) in table.iter().enumerate() {
            if actions.len() != n_actions {
                return Err(invalid(format!(
                    "state {s} has {} actions, state 0 has {n_actions}",
                    actions.len()
                )));
            }
            for (a, outcomes) in actions.iter().enumerate() {
                if let Some(t) = outcomes
                    .iter()
                    .find(|t| t.next_state >= n_states || !t.reward.is_finite())
                {
                    return Err(invalid(format!(
                        "state {s}, action {a}: next state {} of {n_states} with reward {}",
                        t.next_state, t.reward
                    )));
                }
                check_distribution(outcomes.iter().map(|t| t.probability)).map_err(|why| {
                    invalid(format!("state {s}, action {a}: the outcome list {why}"))
                })?;
            }
        }
        Ok(Self {
            drawing: None,
            spec,
            table,
            initial,
            state: None,
            ended: false,
            rng: EnvRng::default(),
            observation_space: Space::Discrete(n_states),
            action_space: Space::Discrete(n_actions),
        })
    }

    /// Number of states.
    pub fn n_states(&self) -> usize {
        self.table.len()
    }

    /// Number of actions.
    pub fn n_actions(&self) -> usize {
        self.table.first().map_or(0, Vec::len)
    }

    /// The outcomes of `action` in `state`.
    pub fn transitions(&self, state: usize, action: usize) -> &[Transition] {
        &self.table[state][action]
    }

    /// The initial-state distribution.
    pub fn initial_distribution(&self) -> &[f64] {
        &self.initial
    }

    /// The same MDP with every transition's reward replaced by
    /// `reward(state, action, transition)` (e.g. a reward recovered by inverse RL, for value
    /// iteration to optimise).
    pub fn with_rewards(&self, reward: impl Fn(usize, usize, &Transition) -> f64) -> TabularEnv {
        let table = self
            .table
            .iter()
            .enumerate()
            .map(|(s, actions)| {
                actions
                    .iter()
                    .enumerate()
                    .map(|(a, outcomes)| {
                        outcomes
                            .iter()
                            .map(|t| Transition {
                                reward: reward(s, a, t),
                                ..t.clone()
                            })
                            .collect()
                    })
                    .collect()
            })
            .collect();
        // Only the rewards change: the checked structure and probabilities still hold (the new
        // rewards are the caller's). A fresh env, as `new` makes: no episode running.
        TabularEnv {
            table,
            state: None,
            ended: false,
            rng: EnvRng::default(),
            ..self.clone()
        }
    }

    /// The env drawn as `drawing` by [`Env::render`].
    pub(crate) fn with_drawing(mut self, drawing: Drawing) -> Self {
        self.drawing = Some(drawing);
        self
    }

    /// The current state, if an episode is running.
    pub fn state(&self) -> Option<usize> {
        self.state
    }

    fn sample(probabilities: impl Iterator<Item = f64>, u: f64) -> Option<usize> {
        let mut cumulative = 0.0;
        for (i, p) in probabilities.enumerate() {
            cumulative += p;
            if cumulative > u {
                return Some(i);
            }
        }
        None
    }
}

/// How a tabular env draws itself.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Drawing {
    /// A board of cells with the agent on one (FrozenLake, the lecture grid).
    Grid(GridDrawing),
    /// Taxi's map ([`taxi::draw`]).
    Taxi,
}

impl Env for TabularEnv {
    fn render(&self) -> Option<super::Frame> {
        let state = self.state?;
        Some(match self.drawing.as_ref()? {
            Drawing::Grid(grid) => grid.draw(state),
            Drawing::Taxi => taxi::draw(state),
        })
    }

    fn spec(&self) -> EnvSpec {
        self.spec.clone()
    }

    crate::env::spaces_in_fields!();

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        self.rng.reseed(seed);
        let u = self.rng.unit();
        // Floating-point sums can fall a hair short of 1: the last state with mass is the fallback.
        let fallback = self.initial.iter().rposition(|&p| p > 0.0).unwrap_or(0);
        let s = Self::sample(self.initial.iter().copied(), u).unwrap_or(fallback);
        self.state = Some(s);
        self.ended = false;
        vec![s as f32]
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        self.action_space.validate(action)?;
        let s = match self.state {
            Some(s) if !self.ended => s,
            _ => return Err(EnvError::NeedsReset),
        };
        let Action::Discrete(a) = action else {
            unreachable!("validated as discrete")
        };
        let outcomes = &self.table[s][*a];
        let u = self.rng.unit();
        let i =
            Self::sample(outcomes.iter().map(|t| t.probability), u).unwrap_or(outcomes.len() - 1);
        let t = &outcomes[i];
        self.state = Some(t.next_state);
        self.ended = t.terminated;
        Ok(Step {
            observation: vec![t.next_state as f32],
            reward: t.reward,
            terminated: t.terminated,
            truncated: false,
        })
    }

    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        super::classic::check_state_len(&self.spec.id, state, 1)?;
        let s = state[0];
        if s < 0.0 || s.fract() != 0.0 || s as usize >= self.n_states() {
            return Err(EnvError::InvalidArgument {
                env: self.spec.id.clone(),
                message: format!("state {s} is not in 0..{}", self.n_states()),
            });
        }
        self.state = Some(s as usize);
        self.ended = false;
        Ok(vec![s as f32])
    }
}
