//! Stochastic policies shared by the policy-gradient and imitation agents (REINFORCE,
//! behaviour cloning): a Gaussian with a state-dependent mean and a learned state-independent
//! `log σ` for Box actions, a softmax over logits for Discrete ones.
//!
//! ```text
//!   Gaussian:     log π(u|x) = −½ Σ ((u − μ(x))/σ)² − Σ log σ − (m/2) log 2π,   H = Σ (½ log 2πe + log σ)
//!   Categorical:  π(·|x) = softmax(f(x)),  −log π(u|x) = the cross-entropy of u
//! ```

use std::f64::consts::PI;

use burn::module::{Module, Param};
use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::{Rng, RngExt};

use super::{Activation, InitRng, Mlp, MlpConfig, to_vec};
use crate::env::{Space, standard_normal};

/// `log N(u; μ, diag σ²)` per row, `[batch, 1]`, from `[batch, m]` actions and means and the
/// `[m]` log standard deviations.
pub fn gaussian_log_prob(actions: Tensor<2>, mean: Tensor<2>, log_std: Tensor<1>) -> Tensor<2> {
    let m = actions.dims()[1];
    let log_std: Tensor<2> = log_std.unsqueeze();
    let z = (actions - mean) / log_std.clone().exp();
    let log_norm = (m as f64) * 0.5 * (2.0 * PI).ln();
    (z.powi_scalar(2).mul_scalar(-0.5) - log_std)
        .sum_dim(1)
        .sub_scalar(log_norm)
}

/// The entropy of `N(μ, diag σ²)`: `Σ (½ log 2πe + log σ)`, a `[1]` tensor.
pub fn gaussian_entropy(log_std: Tensor<1>) -> Tensor<1> {
    let m = log_std.dims()[0];
    log_std
        .sum()
        .add_scalar(m as f64 * 0.5 * (2.0 * PI * std::f64::consts::E).ln())
}

/// A Gaussian policy: state-dependent mean, state-independent learned log σ.
#[derive(Module, Debug)]
pub struct GaussianPolicy {
    /// `x ↦ μ_θ(x)`.
    pub mean: Mlp,
    /// `log σ`, one per action component (clamped when used).
    pub log_std: Param<Tensor<1>>,
}

/// A softmax policy over discrete actions.
#[derive(Module, Debug)]
pub struct CategoricalPolicy {
    /// `x ↦ logits`.
    pub logits: Mlp,
}

/// The policy network, by action space.
#[derive(Module, Debug)]
pub enum Policy {
    /// For Box actions.
    Gaussian(GaussianPolicy),
    /// For Discrete actions.
    Categorical(CategoricalPolicy),
}

impl Policy {
    /// `log π(u | x)` `[batch, 1]` and the mean entropy `[1]` for observations `[batch, n]` and
    /// actions (`[batch, m]` floats, or `[batch, 1]` indices for Categorical).
    pub fn log_prob_and_entropy(
        &self,
        obs: Tensor<2>,
        actions: &[f32],
        clamp: (f64, f64),
        device: &Device,
    ) -> (Tensor<2>, Tensor<1>) {
        self.log_prob_and_entropy_masked(obs, actions, clamp, None, device)
    }

    /// [`log_prob_and_entropy`](Policy::log_prob_and_entropy) with the invalid actions of a
    /// Categorical policy masked out: `mask` holds `[batch, n]` flags, and an invalid action's
    /// logit gets −1e8 added (sb3-contrib's MaskablePPO), so its probability is exactly 0 and
    /// the entropy stays finite. Gaussian policies ignore the mask.
    pub fn log_prob_and_entropy_masked(
        &self,
        obs: Tensor<2>,
        actions: &[f32],
        clamp: (f64, f64),
        mask: Option<&[bool]>,
        device: &Device,
    ) -> (Tensor<2>, Tensor<1>) {
        let b = obs.dims()[0];
        match self {
            Policy::Gaussian(p) => {
                let m = actions.len() / b;
                let u = Tensor::<2>::from_data(TensorData::new(actions.to_vec(), [b, m]), device);
                let log_std = p.log_std.val().clamp(clamp.0, clamp.1);
                let lp = gaussian_log_prob(u, p.mean.forward(obs), log_std.clone());
                (lp, gaussian_entropy(log_std))
            }
            Policy::Categorical(p) => {
                let idx: Vec<i64> = actions.iter().map(|&a| a as i64).collect();
                let idx = Tensor::<2, Int>::from_data(TensorData::new(idx, [b, 1]), device);
                let mut logits = p.logits.forward(obs);
                if let Some(mask) = mask {
                    let n = logits.dims()[1];
                    let bias: Vec<f32> = mask.iter().map(|&v| if v { 0.0 } else { -1e8 }).collect();
                    logits = logits + Tensor::<2>::from_data(TensorData::new(bias, [b, n]), device);
                }
                let log_p = log_softmax(logits, 1);
                let entropy = (log_p.clone().exp() * log_p.clone())
                    .sum_dim(1)
                    .neg()
                    .mean();
                (log_p.gather(1, idx), entropy)
            }
        }
    }
}

impl Policy {
    /// A freshly initialised policy for `action_space` over `input`-wide observations.
    pub fn init(
        input: usize,
        hidden: &[usize],
        activation: Activation,
        action_space: &Space,
        log_std_init: f64,
        rng: &mut impl InitRng,
        device: &Device,
    ) -> Self {
        match action_space {
            Space::Discrete(n) => Policy::Categorical(CategoricalPolicy {
                logits: MlpConfig::new(input, hidden, *n, activation).init(rng, device),
            }),
            Space::Box { .. } => {
                let m = action_space.flat_dim();
                Policy::Gaussian(GaussianPolicy {
                    mean: MlpConfig::new(input, hidden, m, activation).init(rng, device),
                    log_std: Param::from_tensor(Tensor::from_data(
                        TensorData::new(vec![log_std_init as f32; m], [m]),
                        device,
                    )),
                })
            }
        }
    }

    /// The distribution's parameters for a batch of observations: the Gaussian mean, or the
    /// action probabilities.
    pub fn output(&self, obs: Tensor<2>) -> Tensor<2> {
        match self {
            Policy::Gaussian(p) => p.mean.forward(obs),
            Policy::Categorical(p) => burn::tensor::activation::softmax(p.logits.forward(obs), 1),
        }
    }

    /// `log σ` clamped to `clamp`, for a Gaussian policy.
    pub fn log_std(&self, clamp: (f64, f64)) -> Option<Vec<f32>> {
        match self {
            Policy::Gaussian(p) => Some(to_vec(p.log_std.val().clamp(clamp.0, clamp.1))),
            Policy::Categorical(_) => None,
        }
    }

    /// An action (flat; `[index]` for Categorical) from one observation's
    /// [`output`](Policy::output): the mode if `deterministic`, else a sample — the unclipped Gaussian
    /// `μ + σ ε`, or the first index whose cumulative probability exceeds a uniform draw.
    pub fn choose(
        &self,
        output: Vec<f32>,
        log_std: Option<&[f32]>,
        deterministic: bool,
        rng: &mut impl Rng,
    ) -> Vec<f32> {
        match (self, log_std) {
            (Policy::Gaussian(_), Some(log_std)) if !deterministic => output
                .iter()
                .zip(log_std)
                .map(|(mu, ls)| mu + ls.exp() * standard_normal(rng) as f32)
                .collect(),
            (Policy::Gaussian(_), _) => output,
            (Policy::Categorical(_), _) => {
                let index = if deterministic {
                    output
                        .iter()
                        .enumerate()
                        .fold(
                            (0, f32::NEG_INFINITY),
                            |b, (i, &p)| if p > b.1 { (i, p) } else { b },
                        )
                        .0
                } else {
                    let u: f32 = rng.random();
                    let mut acc = 0.0;
                    output
                        .iter()
                        .position(|&p| {
                            acc += p;
                            acc > u
                        })
                        .unwrap_or(output.len() - 1)
                };
                vec![index as f32]
            }
        }
    }

    /// A sample (unclipped) for one encoded observation `x` (`[1, n]`) with its log-probability
    /// under this policy, `log σ` clamped to `clamp`: what an actor records for an off-policy
    /// learner.
    pub fn sample_with_log_prob(
        &self,
        x: Tensor<2>,
        clamp: (f64, f64),
        rng: &mut impl Rng,
    ) -> (Vec<f32>, f64) {
        let out = to_vec(self.output(x));
        let log_std = self.log_std(clamp);
        let sample = self.choose(out.clone(), log_std.as_deref(), false, rng);
        let log_prob = self.log_prob_of(&out, log_std.as_deref(), &sample);
        (sample, log_prob)
    }

    /// Refuses an action space these policies cannot act in: a Box with an infinite bound
    /// (its samples are clipped to the bounds).
    pub fn check_action_space(algorithm: &str, action_space: &Space) -> crate::Result<()> {
        if let Some((low, high)) = action_space.bounds()
            && low.iter().chain(high).any(|v| !v.is_finite())
        {
            return Err(crate::Error::UnsupportedSpace {
                algorithm: algorithm.into(),
                what: "an unbounded Box action space".into(),
            });
        }
        Ok(())
    }

    /// `log π(u | x)` on the host, from one observation's [`output`](Policy::output) and the
    /// flat action `u` (`[index]` for Categorical).
    pub fn log_prob_of(&self, output: &[f32], log_std: Option<&[f32]>, action: &[f32]) -> f64 {
        match (self, log_std) {
            (Policy::Categorical(_), _) => {
                let p = output.get(action[0] as usize).copied().unwrap_or(0.0);
                (p as f64).ln()
            }
            (Policy::Gaussian(_), log_std) => {
                let log_std = log_std.unwrap_or(&[]);
                output
                    .iter()
                    .zip(action)
                    .zip(log_std)
                    .map(|((&mu, &u), &ls)| {
                        let z = (u as f64 - mu as f64) / (ls as f64).exp();
                        -0.5 * z * z - ls as f64 - 0.5 * (2.0 * PI).ln()
                    })
                    .sum()
            }
        }
    }
}
