//! Running normalisation of observations and rewards, as Stable-Baselines3's `VecNormalize`,
//! owned by the agent so that its checkpoint carries the statistics and `cinder eval` of a
//! normalised agent sees what it was trained on.
//!
//! ```text
//!   observation:  clip((x − μ) / √(σ² + 1e-8), ±clip_observations)     μ, σ² over every observation seen
//!   reward:       clip(r / √(Var(G) + 1e-8), ±clip_rewards)             G ← γ G + r per env copy, 0 at episode ends
//! ```
//!
//! The statistics move while training (each batch of observations the agent explores from,
//! each step's rewards) and are frozen when acting for evaluation. Like SB3, rewards are
//! scaled, not centred. The means and variances are the parallel-update estimates of Chan et al.
//! (1979), starting from count 1e-4 as SB3's `RunningMeanStd`.

use serde::{Deserialize, Serialize};

/// Running mean and (population) variance of vectors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunningMeanStd {
    /// Per-component mean.
    pub mean: Vec<f64>,
    /// Per-component variance.
    pub var: Vec<f64>,
    /// Effective number of vectors seen (starts at 1e-4, as SB3's).
    pub count: f64,
}

impl RunningMeanStd {
    /// Zero mean, unit variance, count 1e-4, for `dim`-wide vectors.
    pub fn new(dim: usize) -> Self {
        Self {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 1e-4,
        }
    }

    /// Adds a batch of `rows × dim` values (row-major).
    pub fn update(&mut self, batch: &[f64]) {
        let dim = self.mean.len();
        let rows = batch.len() / dim.max(1);
        if rows == 0 {
            return;
        }
        let n = rows as f64;
        let total = self.count + n;
        for j in 0..dim {
            let column = batch.iter().skip(j).step_by(dim);
            let mean = column.clone().sum::<f64>() / n;
            let var = column.map(|x| (x - mean).powi(2)).sum::<f64>() / n;
            let delta = mean - self.mean[j];
            let m2 = self.var[j] * self.count + var * n + delta * delta * self.count * n / total;
            self.mean[j] += delta * n / total;
            self.var[j] = m2 / total;
        }
        self.count = total;
    }
}

/// What to normalise, with the running statistics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    /// Observation statistics, if observations are normalised.
    pub observations: Option<RunningMeanStd>,
    /// Statistics of the discounted return, if rewards are scaled.
    pub returns: Option<RunningMeanStd>,
    /// Each env copy's running discounted return `G`.
    pub discounted: Vec<f64>,
    /// The discount of `G`.
    pub gamma: f64,
    /// Normalised observations are clipped to ± this.
    pub clip_observations: f64,
    /// Scaled rewards are clipped to ± this.
    pub clip_rewards: f64,
}

const EPSILON: f64 = 1e-8;

impl Normalizer {
    /// A normaliser of `obs_dim`-wide observations from `n_envs` copies, or `None` if it would
    /// do nothing.
    pub fn new(
        observations: bool,
        rewards: bool,
        obs_dim: usize,
        n_envs: usize,
        gamma: f64,
        clips: (f64, f64),
    ) -> Option<Self> {
        (observations || rewards).then(|| Self {
            observations: observations.then(|| RunningMeanStd::new(obs_dim)),
            returns: rewards.then(|| RunningMeanStd::new(1)),
            discounted: vec![0.0; n_envs],
            gamma,
            clip_observations: clips.0,
            clip_rewards: clips.1,
        })
    }

    /// Adds a batch of observations (`rows × obs_dim`) to the statistics.
    pub fn observe(&mut self, observations: &[f32]) {
        if let Some(stats) = &mut self.observations {
            let batch: Vec<f64> = observations.iter().map(|&x| x as f64).collect();
            stats.update(&batch);
        }
    }

    /// Observations normalised with the current statistics (unchanged without them).
    pub fn normalize(&self, observations: &[f32]) -> Vec<f32> {
        let Some(stats) = &self.observations else {
            return observations.to_vec();
        };
        let dim = stats.mean.len();
        let clip = self.clip_observations;
        observations
            .iter()
            .enumerate()
            .map(|(k, &x)| {
                let j = k % dim;
                let z = (x as f64 - stats.mean[j]) / (stats.var[j] + EPSILON).sqrt();
                z.clamp(-clip, clip) as f32
            })
            .collect()
    }

    /// One step's rewards (one per copy) scaled by the discounted return's spread, with the
    /// statistics moved by this step; `dones[i]` restarts copy `i`'s return.
    pub fn scale_rewards(&mut self, rewards: &[f64], dones: &[bool]) -> Vec<f64> {
        let Some(stats) = &mut self.returns else {
            return rewards.to_vec();
        };
        for (g, r) in self.discounted.iter_mut().zip(rewards) {
            *g = *g * self.gamma + r;
        }
        stats.update(&self.discounted);
        let scale = (stats.var[0] + EPSILON).sqrt();
        let clip = self.clip_rewards;
        let scaled = rewards
            .iter()
            .map(|r| (r / scale).clamp(-clip, clip))
            .collect();
        for (g, &done) in self.discounted.iter_mut().zip(dones) {
            if done {
                *g = 0.0;
            }
        }
        scaled
    }

    /// Whether the saved statistics fit `obs_dim`-wide observations and `n_envs` copies.
    pub fn fits(&self, obs_dim: usize, n_envs: usize) -> bool {
        let ok = |s: &RunningMeanStd, dim: usize| {
            s.mean.len() == dim
                && s.var.len() == dim
                && s.count.is_finite()
                && s.count > 0.0
                && s.var.iter().all(|v| v.is_finite() && *v >= 0.0)
                && s.mean.iter().all(|m| m.is_finite())
        };
        self.observations.as_ref().is_none_or(|s| ok(s, obs_dim))
            && self.returns.as_ref().is_none_or(|s| ok(s, 1))
            && self.discounted.len() == n_envs
            && self.clip_observations > 0.0
            && self.clip_rewards > 0.0
    }
}
