//! Finite-difference policy gradient (the robotics lecture; Peters & Schaal 2008): perturb the
//! policy parameters, measure the change of the return, regress the gradient, step.
//!
//! ```text
//!   ΔΘ = [Δθ_1; …; Δθ_P]          (P random perturbations, rows)
//!   ΔJ_i = J(θ + Δθ_i) − J(θ)
//!   g = (ΔΘᵀ ΔΘ)⁻¹ ΔΘᵀ ΔJ          (least squares: the pseudo-inverse of ΔΘ)
//!   θ ← θ + α g / ‖g‖             (normalised step, since J's scale varies by orders)
//! ```
//!
//! The policy is linear, `u = clip(W [x; 1])`, and `J(θ)` is the mean return of a fixed set of
//! episode seeds (common random numbers), so every J in one iteration sees the same start
//! states.

use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use crate::config::hyperparameters;
use crate::config::{ConfigError, positive};
use crate::env::{Action, Env, Space, standard_normal};
use crate::error::{Error, Result};

/// Solves `A x = b` for a square `A` by Gaussian elimination with partial pivoting; `None` if
/// `A` is singular.
pub fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    for col in 0..n {
        let pivot = (col..n).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        let (upper, lower) = a.split_at_mut(col + 1);
        let pivot_row = &upper[col];
        for (offset, row) in lower.iter_mut().enumerate() {
            let f = row[col] / pivot_row[col];
            for (x, p) in row[col..].iter_mut().zip(&pivot_row[col..]) {
                *x -= f * p;
            }
            b[col + 1 + offset] -= f * b[col];
        }
    }
    let mut x = vec![0.0; n];
    for row in (0..n).rev() {
        let s: f64 = (row + 1..n).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

/// The least-squares gradient `(ΔΘᵀΔΘ)⁻¹ ΔΘᵀ ΔJ` from perturbations (rows of `ΔΘ`) and the
/// return differences they caused; `None` if the perturbations do not span the parameters.
pub fn regress_gradient(perturbations: &[Vec<f64>], differences: &[f64]) -> Option<Vec<f64>> {
    let n = perturbations.first()?.len();
    let mut ata = vec![vec![0.0; n]; n];
    let mut atb = vec![0.0; n];
    for (d, dj) in perturbations.iter().zip(differences) {
        for i in 0..n {
            atb[i] += d[i] * dj;
            for j in 0..n {
                ata[i][j] += d[i] * d[j];
            }
        }
    }
    solve(ata, atb)
}

/// One finite-difference gradient estimate of `objective` at `theta` from `count` Gaussian
/// perturbations of scale `scale`.
pub fn estimate_gradient(
    objective: &mut dyn FnMut(&[f64]) -> Result<f64>,
    theta: &[f64],
    count: usize,
    scale: f64,
    rng: &mut Xoshiro256PlusPlus,
) -> Result<Option<Vec<f64>>> {
    let j0 = objective(theta)?;
    let mut perturbations = Vec::with_capacity(count);
    let mut differences = Vec::with_capacity(count);
    for _ in 0..count {
        let d: Vec<f64> = theta.iter().map(|_| scale * standard_normal(rng)).collect();
        let shifted: Vec<f64> = theta.iter().zip(&d).map(|(t, d)| t + d).collect();
        differences.push(objective(&shifted)? - j0);
        perturbations.push(d);
    }
    Ok(regress_gradient(&perturbations, &differences))
}

/// A linear policy `u = clip(W [x; 1])` for a Box action space, `W` row-major
/// `[actions, observations + 1]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinearPolicy {
    /// Parameters.
    pub weights: Vec<f64>,
    /// Observation length.
    pub obs_dim: usize,
    /// Action bounds.
    pub low: Vec<f32>,
    /// Action bounds.
    pub high: Vec<f32>,
}

impl LinearPolicy {
    /// A zero policy for these spaces (Box observations and bounded Box actions).
    pub fn zeros(observation_space: &Space, action_space: &Space) -> Result<Self> {
        let unsupported = |what: &str| Error::UnsupportedSpace {
            algorithm: "finite-difference policy gradient".into(),
            what: what.into(),
        };
        for (what, space) in [("observation", observation_space), ("action", action_space)] {
            space
                .check()
                .map_err(|message| unsupported(&format!("the {what} space: {message}")))?;
        }
        if observation_space.is_discrete() {
            return Err(unsupported("discrete observations"));
        }
        let (low, high) = action_space
            .bounds()
            .ok_or_else(|| unsupported("discrete actions"))?;
        let obs_dim = observation_space.flat_dim();
        Ok(Self {
            weights: vec![0.0; low.len() * (obs_dim + 1)],
            obs_dim,
            low: low.to_vec(),
            high: high.to_vec(),
        })
    }

    /// The action for an observation.
    pub fn act(&self, observation: &[f32]) -> Action {
        let cols = self.obs_dim + 1;
        Action::Continuous(
            (0..self.low.len())
                .map(|i| {
                    let w = &self.weights[i * cols..(i + 1) * cols];
                    let u: f64 = w[self.obs_dim]
                        + observation
                            .iter()
                            .zip(w)
                            .map(|(x, w)| *x as f64 * w)
                            .sum::<f64>();
                    (u as f32).clamp(self.low[i], self.high[i])
                })
                .collect(),
        )
    }

    /// Mean return of one episode per seed, and the env steps it took.
    pub fn mean_return(&self, env: &mut dyn Env, seeds: &[u64]) -> Result<(f64, u64)> {
        let (mut total, mut steps) = (0.0, 0u64);
        for &seed in seeds {
            let mut obs = env.reset(Some(seed));
            loop {
                let step = env.step(&self.act(&obs))?;
                total += step.reward;
                steps += 1;
                if step.done() {
                    break;
                }
                obs = step.observation;
            }
        }
        Ok((total / seeds.len() as f64, steps))
    }
}

hyperparameters! {
    /// Finite-difference training settings.
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    pub struct FiniteDifferenceConfig {
        /// Seed of the perturbations and episode starts.
        seed: u64 = 0,
        /// Gradient steps.
        iterations: usize = 50,
        /// Perturbations per gradient estimate (≥ the number of parameters).
        perturbations: usize = 10 => [count],
        /// Standard deviation of each perturbation component.
        perturbation_scale: f64 = 0.05 => [positive],
        /// Length of each (normalised) parameter step.
        step_size: f64 = 0.1,
        /// Episodes per evaluation of J.
        episodes: usize = 3 => [count],
    }
}

impl FiniteDifferenceConfig {
    /// Checks value ranges (the error names the config field).
    pub fn validate(&self) -> std::result::Result<(), ConfigError> {
        self.check_fields()?;
        positive("step_size", self.step_size)
    }
}

/// One point of the learning curve: env steps used so far and `J(θ)` at that iteration.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Env steps consumed by all evaluations so far.
    pub steps: u64,
    /// `J(θ)` (mean return over the iteration's seeds).
    pub objective: f64,
}

/// Trains a linear policy on `env` by finite-difference gradient ascent; returns it with the
/// learning curve.
pub fn train(
    env: &mut dyn Env,
    config: &FiniteDifferenceConfig,
) -> Result<(LinearPolicy, Vec<CurvePoint>)> {
    config.validate()?;
    let mut policy = LinearPolicy::zeros(
        &env.observation_space().clone(),
        &env.action_space().clone(),
    )?;
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.seed);
    let mut curve = Vec::new();
    let mut steps = 0u64;
    for it in 0..config.iterations {
        let seeds: Vec<u64> = (0..config.episodes as u64)
            .map(|k| {
                config
                    .seed
                    .wrapping_mul(1_000_003)
                    .wrapping_add(it as u64 * 1000 + k)
            })
            .collect();
        let template = policy.clone();
        let mut j0 = None;
        let mut objective = |theta: &[f64]| -> Result<f64> {
            let candidate = LinearPolicy {
                weights: theta.to_vec(),
                ..template.clone()
            };
            let (j, used) = candidate.mean_return(env, &seeds)?;
            steps += used;
            j0.get_or_insert(j);
            Ok(j)
        };
        let g = estimate_gradient(
            &mut objective,
            &policy.weights,
            config.perturbations,
            config.perturbation_scale,
            &mut rng,
        )?;
        curve.push(CurvePoint {
            steps,
            objective: j0.expect("J(θ) is evaluated first"),
        });
        if let Some(g) = g {
            let norm = g.iter().map(|v| v * v).sum::<f64>().sqrt();
            if norm > 0.0 {
                for (w, gi) in policy.weights.iter_mut().zip(&g) {
                    *w += config.step_size * gi / norm;
                }
            }
        }
    }
    Ok((policy, curve))
}
