//! Exploration noise for deterministic continuous-action policies, drawn from a seeded stream.

use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use crate::config::{ConfigError, in_range, non_negative, positive};
use crate::env::standard_normal;

/// Which action noise to add while training (SB3's `action_noise`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum NoiseConfig {
    /// No noise.
    None,
    /// Independent `N(0, σ²)` per step.
    Gaussian {
        /// Standard deviation, in units of the (scaled, `[-1, 1]`) action.
        sigma: f64,
    },
    /// Ornstein–Uhlenbeck: temporally correlated noise (Lillicrap et al. 2015).
    OrnsteinUhlenbeck {
        /// Standard deviation scale σ.
        sigma: f64,
        /// Mean-reversion rate θ (SB3: 0.15).
        #[serde(default = "default_theta")]
        theta: f64,
        /// Time step (SB3: 1e-2).
        #[serde(default = "default_dt")]
        dt: f64,
    },
}

impl NoiseConfig {
    /// Checks the noise parameters: σ ≥ 0, and for Ornstein–Uhlenbeck θ > 0, dt > 0 and
    /// θ·dt ≤ 1 (beyond it the discretised process overshoots its mean each step, and beyond
    /// 2 it diverges). The error names the `action_noise` field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        match *self {
            NoiseConfig::None => Ok(()),
            NoiseConfig::Gaussian { sigma } => non_negative("action_noise.sigma", sigma),
            NoiseConfig::OrnsteinUhlenbeck { sigma, theta, dt } => {
                non_negative("action_noise.sigma", sigma)?;
                positive("action_noise.theta", theta)?;
                positive("action_noise.dt", dt)?;
                in_range("action_noise.theta·dt", theta * dt, 0.0, 1.0)
            }
        }
    }
}

fn default_theta() -> f64 {
    0.15
}

fn default_dt() -> f64 {
    1e-2
}

/// Gaussian action noise: `ε ~ N(0, σ²)` per component.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GaussianNoise {
    sigma: f64,
    rng: Xoshiro256PlusPlus,
}

impl GaussianNoise {
    /// Noise with standard deviation `sigma`, seeded.
    pub fn new(sigma: f64, seed: u64) -> Self {
        Self {
            sigma,
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
        }
    }

    /// One draw of `dim` components.
    pub fn sample(&mut self, dim: usize) -> Vec<f64> {
        (0..dim)
            .map(|_| self.sigma * standard_normal(&mut self.rng))
            .collect()
    }
}

/// Ornstein–Uhlenbeck noise, discretised as SB3 does:
/// `x ← x + θ(μ − x)dt + σ√dt·ε`, `ε ~ N(0, 1)`, with μ = 0. Its stationary variance is
/// `σ²dt / (1 − (1 − θdt)²) ≈ σ²/(2θ)`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct OrnsteinUhlenbeckNoise {
    sigma: f64,
    theta: f64,
    dt: f64,
    state: Vec<f64>,
    rng: Xoshiro256PlusPlus,
}

impl OrnsteinUhlenbeckNoise {
    /// A process of `dim` components starting at 0, seeded.
    pub fn new(dim: usize, sigma: f64, theta: f64, dt: f64, seed: u64) -> Self {
        Self {
            sigma,
            theta,
            dt,
            state: vec![0.0; dim],
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
        }
    }

    /// Advances the process one step and returns it.
    pub fn sample(&mut self) -> Vec<f64> {
        let (theta, dt, sigma) = (self.theta, self.dt, self.sigma);
        for x in &mut self.state {
            *x += theta * (0.0 - *x) * dt + sigma * dt.sqrt() * standard_normal(&mut self.rng);
        }
        self.state.clone()
    }

    /// Sets the process back to 0 (at episode starts, as SB3).
    pub fn reset(&mut self) {
        self.state.iter_mut().for_each(|x| *x = 0.0);
    }
}

/// Noise chosen by a [`NoiseConfig`].
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum ActionNoise {
    /// No noise.
    None,
    /// Gaussian.
    Gaussian(GaussianNoise),
    /// Ornstein–Uhlenbeck.
    OrnsteinUhlenbeck(OrnsteinUhlenbeckNoise),
}

impl ActionNoise {
    /// Builds the noise for actions of `dim` components.
    pub fn new(config: &NoiseConfig, dim: usize, seed: u64) -> Self {
        match *config {
            NoiseConfig::None => ActionNoise::None,
            NoiseConfig::Gaussian { sigma } => {
                ActionNoise::Gaussian(GaussianNoise::new(sigma, seed))
            }
            NoiseConfig::OrnsteinUhlenbeck { sigma, theta, dt } => ActionNoise::OrnsteinUhlenbeck(
                OrnsteinUhlenbeckNoise::new(dim, sigma, theta, dt, seed),
            ),
        }
    }

    /// One draw of `dim` components (zeros for `None`).
    pub fn sample(&mut self, dim: usize) -> Vec<f64> {
        match self {
            ActionNoise::None => vec![0.0; dim],
            ActionNoise::Gaussian(n) => n.sample(dim),
            ActionNoise::OrnsteinUhlenbeck(n) => n.sample(),
        }
    }

    /// Resets a stateful process at an episode start.
    pub fn reset(&mut self) {
        if let ActionNoise::OrnsteinUhlenbeck(n) = self {
            n.reset();
        }
    }
}
