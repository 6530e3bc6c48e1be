//! Continuous actions: the env's Box bounds ↔ the agent's `[-1, 1]`, and exploration noise.

use rand::{Rng, RngExt};

use crate::agent::noise::{ActionNoise, NoiseConfig};
use crate::agent::{ActInfo, AgentInfo, Experience};
use crate::buffer::{ReplayBuffer, Transition};
use crate::env::{Action, Space};
use crate::error::{Error, Result, check_action, check_observation};
use crate::state::TrainingState;

/// Maps between an env's bounded Box actions and the agent's `[-1, 1]` (SB3's scaling).
#[derive(Clone, Debug, PartialEq)]
pub struct ActionScaler {
    low: Vec<f32>,
    high: Vec<f32>,
}

impl ActionScaler {
    /// For a Box space with finite bounds; anything else is an `UnsupportedSpace` error of
    /// `algorithm`.
    pub fn for_space(algorithm: &str, space: &Space) -> Result<Self> {
        let unsupported = |what: String| Error::UnsupportedSpace {
            algorithm: algorithm.into(),
            what,
        };
        match space.bounds() {
            Some((l, h)) if l.iter().chain(h).all(|v| v.is_finite()) => Ok(Self {
                low: l.to_vec(),
                high: h.to_vec(),
            }),
            Some(_) => Err(unsupported("an unbounded Box action space".into())),
            None => Err(unsupported(format!("the discrete action space {space}"))),
        }
    }

    /// `[-1, 1]` → env bounds.
    pub fn unscale(&self, scaled: &[f32]) -> Vec<f32> {
        scaled
            .iter()
            .zip(self.low.iter().zip(&self.high))
            .map(|(a, (lo, hi))| lo + 0.5 * (a + 1.0) * (hi - lo))
            .collect()
    }

    /// Env action (clipped to the bounds first) → `[-1, 1]`.
    pub fn scale(&self, action: &[f32]) -> Vec<f32> {
        action
            .iter()
            .zip(self.low.iter().zip(&self.high))
            .map(|(a, (lo, hi))| 2.0 * (a.clamp(*lo, *hi) - lo) / (hi - lo) - 1.0)
            .collect()
    }
}

/// Checks that `info`'s agent has a bounded Box action space and a Box observation space (an
/// `UnsupportedSpace` error otherwise); returns the action scaler and the observation and
/// action widths. Shared by the continuous-control agents on a replay buffer.
pub fn continuous_spaces(info: &AgentInfo) -> Result<(ActionScaler, usize, usize)> {
    let scaler = ActionScaler::for_space(info.algorithm, &info.action_space)?;
    if info.observation_space.is_discrete() {
        return Err(Error::UnsupportedSpace {
            algorithm: info.algorithm.into(),
            what: format!("the discrete observation space {}", info.observation_space),
        });
    }
    Ok((
        scaler,
        info.observation_space.flat_dim(),
        info.action_space.flat_dim(),
    ))
}

/// How a deterministic continuous-action agent explores and acts: uniform random actions
/// during the warm-up, then the policy's action in `[-1, 1]` plus Gaussian or
/// Ornstein–Uhlenbeck noise, clipped to `[-1, 1]`, and scaled to the env's bounds. Shared by
/// DDPG/TD3, μLV-Rep and Diff-SR; SAC uses it with no noise (it samples its own policy).
#[derive(Clone, Debug)]
pub struct Exploration {
    /// Env bounds ↔ `[-1, 1]`.
    pub scaler: ActionScaler,
    noise: ActionNoise,
    act_dim: usize,
}

impl Exploration {
    /// For actions of `act_dim` components with `noise` seeded by `seed`.
    pub fn new(scaler: ActionScaler, noise: &NoiseConfig, act_dim: usize, seed: u64) -> Self {
        Self {
            scaler,
            noise: ActionNoise::new(noise, act_dim, seed),
            act_dim,
        }
    }

    /// The env action for the policy's scaled action, with exploration noise unless
    /// `deterministic`.
    pub fn action(&mut self, mut scaled: Vec<f32>, deterministic: bool) -> Action {
        if !deterministic {
            for (a, n) in scaled.iter_mut().zip(self.noise.sample(self.act_dim)) {
                *a = (*a + n as f32).clamp(-1.0, 1.0);
            }
        }
        Action::Continuous(self.scaler.unscale(&scaled))
    }

    /// A uniformly random env action (the warm-up), drawn from `rng`.
    pub fn uniform(&self, rng: &mut impl Rng) -> Action {
        let scaled: Vec<f32> = (0..self.act_dim)
            .map(|_| rng.random_range(-1.0..=1.0))
            .collect();
        Action::Continuous(self.scaler.unscale(&scaled))
    }

    /// What `inspect` reports for the policy's scaled action.
    pub fn inspect(&self, scaled: &[f32]) -> ActInfo {
        let action = self.scaler.unscale(scaled);
        ActInfo {
            mean: Some(action.clone()),
            action,
            q_values: None,
        }
    }

    /// Restarts temporally correlated noise at an episode's end.
    pub fn end_episode(&mut self) {
        self.noise.reset();
    }

    /// Adds the noise process (its random stream and, for Ornstein–Uhlenbeck, its state).
    pub fn save_state(&self, state: &mut TrainingState) {
        state.put_value("exploration.noise", &self.noise);
    }

    /// Restores what [`save_state`](Self::save_state) wrote.
    pub fn load_state(&mut self, state: &TrainingState) -> Result<()> {
        self.noise = state.value("exploration.noise")?;
        Ok(())
    }

    /// Checks a transition of `algorithm`'s agent (a continuous action, observations of
    /// `obs_dim` finite numbers), stores it in `replay` with its action scaled to `[-1, 1]`,
    /// and restarts the noise if the episode ended.
    pub fn record(
        &mut self,
        replay: &mut ReplayBuffer,
        e: &Experience<'_>,
        obs_dim: usize,
        algorithm: &str,
    ) -> Result<()> {
        let Action::Continuous(action) = e.action else {
            return Err(Error::UnsupportedSpace {
                algorithm: algorithm.into(),
                what: "a discrete action".into(),
            });
        };
        check_observation(e.observation, obs_dim)?;
        check_observation(e.next_observation, obs_dim)?;
        check_action(action, self.scaler.low.len())?;
        replay.push(Transition {
            observation: e.observation,
            action: &self.scaler.scale(action),
            reward: e.reward as f32,
            next_observation: e.next_observation,
            terminated: e.terminated,
            truncated: e.truncated,
        });
        if e.terminated || e.truncated {
            self.end_episode();
        }
        Ok(())
    }
}
