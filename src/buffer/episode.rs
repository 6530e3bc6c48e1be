use serde::{Deserialize, Serialize};

use crate::env::{Action, Space};
use crate::error::check_observation;

/// One step of an on-policy episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStep {
    /// Observation the action was chosen in.
    pub observation: Vec<f32>,
    /// The action as a flat vector (`[index]` for discrete actions; the unclipped sample for
    /// Gaussian policies).
    pub action: Vec<f32>,
    /// Reward received.
    pub reward: f64,
    /// `log μ(u | x)` under the policy that acted, when it may differ from the one being
    /// learned (a stale actor); `None` on-policy.
    #[serde(default)]
    pub behaviour_log_prob: Option<f64>,
}

/// A finished episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// Its steps in order.
    pub steps: Vec<EpisodeStep>,
    /// Whether it ended in a terminal state (else it was truncated and the final observation
    /// still has value).
    pub terminated: bool,
    /// The observation after the last step (the bootstrap state of a truncated episode).
    pub final_observation: Vec<f32>,
}

impl Episode {
    /// The rewards in order.
    pub fn rewards(&self) -> Vec<f64> {
        self.steps.iter().map(|s| s.reward).collect()
    }

    /// Undiscounted return.
    pub fn total_reward(&self) -> f64 {
        self.steps.iter().map(|s| s.reward).sum()
    }
}

/// Collects whole episodes for on-policy updates (REINFORCE and kin).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct EpisodeBuffer {
    episodes: Vec<Episode>,
    current: Vec<EpisodeStep>,
}

impl EpisodeBuffer {
    /// An empty buffer.
    pub fn new() -> Self {
        Self::default()
    }

    /// Records a step of the running episode.
    pub fn push(&mut self, step: EpisodeStep) {
        self.current.push(step);
    }

    /// Closes the running episode.
    pub fn end_episode(&mut self, terminated: bool, final_observation: Vec<f32>) {
        let steps = std::mem::take(&mut self.current);
        self.episodes.push(Episode {
            steps,
            terminated,
            final_observation,
        });
    }

    /// Checks every stored step (finished and running episodes) against the agent's spaces:
    /// observations of `obs_dim` values, actions of the action space's width, a discrete one an
    /// index below `n`, all finite — for a buffer read back from a file. The error says which
    /// step is wrong.
    pub fn check(&self, obs_dim: usize, action_space: &Space) -> Result<(), String> {
        let finished = self.episodes.iter().flat_map(|e| &e.steps);
        for (i, step) in finished.chain(&self.current).enumerate() {
            check_observation(&step.observation, obs_dim).map_err(|e| format!("step {i}: {e}"))?;
            // `from_slice` checks kind, shape and finiteness, not Box bounds: a Gaussian
            // policy stores its unclipped sample.
            Action::from_slice(action_space, &step.action).map_err(|e| {
                format!(
                    "step {i}: the action {:?} is not one of {action_space}: {e}",
                    step.action
                )
            })?;
        }
        match self
            .episodes
            .iter()
            .find(|e| e.final_observation.len() != obs_dim)
        {
            Some(e) => Err(format!(
                "a final observation of {} values, {obs_dim} expected",
                e.final_observation.len()
            )),
            None => Ok(()),
        }
    }

    /// Finished episodes.
    pub fn episodes(&self) -> &[Episode] {
        &self.episodes
    }

    /// Steps over all finished episodes.
    pub fn total_steps(&self) -> usize {
        self.episodes.iter().map(|e| e.steps.len()).sum()
    }

    /// Removes the finished episodes (the running one is kept).
    pub fn drain(&mut self) -> Vec<Episode> {
        std::mem::take(&mut self.episodes)
    }
}

/// `Σ_k γ^k r_k`.
pub fn discounted_return(rewards: &[f64], gamma: f64) -> f64 {
    rewards.iter().rev().fold(0.0, |acc, r| r + gamma * acc)
}

/// Reward-to-go `G_k = Σ_{j≥k} γ^{j−k} r_j + γ^{T−k} · bootstrap`, where `bootstrap` is the
/// value of the state after the last step: `V(s_T)` for a truncated episode, 0 for a
/// terminated one.
pub fn reward_to_go(rewards: &[f64], gamma: f64, bootstrap: f64) -> Vec<f64> {
    let mut out = vec![0.0; rewards.len()];
    let mut acc = bootstrap;
    for k in (0..rewards.len()).rev() {
        acc = rewards[k] + gamma * acc;
        out[k] = acc;
    }
    out
}

/// Generalised advantage estimation (Schulman et al. 2016):
/// `δ_k = r_k + γ V(s_{k+1}) − V(s_k)`, `A_k = Σ_j (γλ)^j δ_{k+j}`, with `V(s_T) = bootstrap`
/// (the value of the final state for a truncated episode, 0 for a terminated one).
/// `λ = 1` gives reward-to-go minus the baseline; `λ = 0` the one-step TD error. Panics if
/// `values` and `rewards` differ in length (a programming error).
pub fn gae(rewards: &[f64], values: &[f64], bootstrap: f64, gamma: f64, lambda: f64) -> Vec<f64> {
    assert_eq!(rewards.len(), values.len(), "one value per step");
    let mut out = vec![0.0; rewards.len()];
    let mut acc = 0.0;
    let mut next_value = bootstrap;
    for k in (0..rewards.len()).rev() {
        let delta = rewards[k] + gamma * next_value - values[k];
        acc = delta + gamma * lambda * acc;
        out[k] = acc;
        next_value = values[k];
    }
    out
}
