//! Inverse reinforcement learning by apprenticeship learning (Abbeel & Ng 2004), as the robotics
//! lecture presents it: find reward weights `w` under which the expert's demonstrations beat every
//! other policy, then solve the RL task for that reward. Tabular: the envs' full transition
//! tables ([`TabularEnv`]) give exact feature expectations and the inner RL step (value
//! iteration).
//!
//! ```text
//!   reward:                R_w(s) = wᵀ φ(s),   ‖w‖₂ ≤ 1
//!   feature expectations:  μ(π) = E[Σ_{t=0}^{T} γ^t φ(s_t) | π]     (s_T: the terminal
//!                          observation, counted once; then the episode ends)
//!                          so the discounted return of π under R_w is wᵀ μ(π)
//!   exact, on the model:   x = ρ₀ + γ x P_π  (P_π: the non-terminating transitions under π),
//!                          μ(π) = Φᵀ (x + γ x T_π)  (T_π: the terminating ones)
//!   from demonstrations:   μ̂_E = (1/m) Σ_episodes Σ_t γ^t φ(s_t)
//!
//!   max-margin (the QP):   t⁽ⁱ⁾ = max_{t, ‖w‖₂ ≤ 1} t  s.t.  wᵀ μ_E ≥ wᵀ μ⁽ʲ⁾ + t  for j < i
//!                          (= min ‖w‖² s.t. wᵀ(μ_E − μ⁽ʲ⁾) ≥ 1, scaled: the lecture's form);
//!                          solved as the point of conv{μ_E − μ⁽ʲ⁾} nearest the origin, z:
//!                          t = ‖z‖, w = z / ‖z‖
//!   projection:            μ̄⁽ⁱ⁻¹⁾ = μ̄⁽ⁱ⁻²⁾ + c (μ⁽ⁱ⁻¹⁾ − μ̄⁽ⁱ⁻²⁾),
//!                          c = (μ⁽ⁱ⁻¹⁾ − μ̄)ᵀ(μ_E − μ̄) / ‖μ⁽ⁱ⁻¹⁾ − μ̄‖²   (μ̄⁽⁰⁾ = μ⁽⁰⁾)
//!                          w⁽ⁱ⁾ = μ_E − μ̄⁽ⁱ⁻¹⁾,  t⁽ⁱ⁾ = ‖μ_E − μ̄⁽ⁱ⁻¹⁾‖
//!   each iteration:        stop if t⁽ⁱ⁾ ≤ ε; else π⁽ⁱ⁾ = argmax_π wᵀ μ(π) by value iteration
//!                          with the reward wᵀφ(s) (+ γ wᵀφ(s') on a terminating step), and
//!                          μ⁽ⁱ⁾ = μ(π⁽ⁱ⁾)
//! ```
//!
//! `π⁽⁰⁾` is the uniform-random policy. With an exact inner step the projection's `c` lies in
//! `(0, 1]`, so `μ̄` stays a convex combination of the `μ⁽ʲ⁾`: its weights are the mixture
//! policy's (pick `π⁽ʲ⁾` with probability `λ_j` at the start of an episode), whose feature
//! expectations are within `t` of the expert's. The single policy nearest the expert is
//! reported too; on deterministic tasks it is usually the expert's own.

use faer::Mat;
use faer::prelude::*;

use super::QLearning;
use super::tabular::{QLearningConfig, greedy, value_iteration};
use crate::config::ConfigError;
use crate::config::hyperparameters;
use crate::data::Demonstrations;
use crate::env::Space;
use crate::env::toy::TabularEnv;
use crate::error::{Error, Result};

/// What can go wrong in inverse RL.
#[derive(thiserror::Error, Debug, Clone, PartialEq)]
pub enum IrlError {
    /// A feature map whose rows do not fit the env.
    #[error("the feature map has {rows} rows of {dim} features; the env has {states} states")]
    FeatureShape {
        /// Rows given.
        rows: usize,
        /// Features per row.
        dim: usize,
        /// States of the env.
        states: usize,
    },
    /// Feature rows of different lengths, none, or non-finite entries.
    #[error("feature rows must be non-empty, of one length and finite")]
    BadFeatures,
    /// A policy table that does not fit the env.
    #[error(
        "the policy must give {actions} action probabilities (≥ 0, summing to 1) for each of {states} states"
    )]
    PolicyShape {
        /// States of the env.
        states: usize,
        /// Actions of the env.
        actions: usize,
    },
    /// Demonstrations whose observations are not tabular states.
    #[error("demonstrations must be recorded on a Discrete observation space, not {space}")]
    NotTabular {
        /// The demonstrations' observation space.
        space: String,
    },
    /// A demonstrated observation that is not a state index.
    #[error("demonstrated observation {value} is not a state index in 0..{states}")]
    StateOutOfRange {
        /// The value.
        value: f32,
        /// Number of states.
        states: usize,
    },
    /// An empty demonstrations table.
    #[error("no demonstrations to learn from")]
    NoDemonstrations,
    /// An expert feature-expectation vector of the wrong length.
    #[error("the expert's feature expectations have {got} entries; the features have {expected}")]
    ExpertShape {
        /// Feature dimension.
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// The discounted occupancy system could not be solved.
    #[error("the discounted occupancy (I − γP_π) system is singular")]
    Singular,
}

impl From<IrlError> for Error {
    fn from(e: IrlError) -> Self {
        Error::Algorithm(Box::new(e))
    }
}

/// `π[s][a]`: the probability of action `a` in state `s`.
pub type PolicyTable = Vec<Vec<f64>>;

/// The uniform-random policy.
pub fn uniform_policy(n_states: usize, n_actions: usize) -> PolicyTable {
    vec![vec![1.0 / n_actions as f64; n_actions]; n_states]
}

/// The deterministic policy taking `actions[s]` in state `s`.
pub fn deterministic_policy(actions: &[usize], n_actions: usize) -> PolicyTable {
    actions
        .iter()
        .map(|&a| {
            (0..n_actions)
                .map(|b| f64::from(u8::from(a == b)))
                .collect()
        })
        .collect()
}

/// A feature map `φ(s)` on the states of a tabular env: one row per state.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureMap {
    rows: Vec<Vec<f64>>,
}

impl FeatureMap {
    /// One-hot state features: `φ(s) = e_s` (`μ(π)` is then the discounted state visitation).
    pub fn one_hot(n_states: usize) -> Self {
        Self {
            rows: (0..n_states)
                .map(|s| (0..n_states).map(|j| f64::from(u8::from(s == j))).collect())
                .collect(),
        }
    }

    /// Features given row by row (row `s` is `φ(s)`).
    pub fn from_rows(rows: Vec<Vec<f64>>) -> Result<Self, IrlError> {
        let dim = rows.first().map_or(0, Vec::len);
        let ok = dim > 0
            && rows
                .iter()
                .all(|r| r.len() == dim && r.iter().all(|v| v.is_finite()));
        if ok {
            Ok(Self { rows })
        } else {
            Err(IrlError::BadFeatures)
        }
    }

    /// Number of features.
    pub fn dim(&self) -> usize {
        self.rows.first().map_or(0, Vec::len)
    }

    /// Number of states.
    pub fn n_states(&self) -> usize {
        self.rows.len()
    }

    /// `φ(s)`.
    pub fn of(&self, state: usize) -> &[f64] {
        &self.rows[state]
    }

    /// `wᵀ φ(s)` for every state.
    pub fn reward(&self, weights: &[f64]) -> Vec<f64> {
        self.rows.iter().map(|r| dot(r, weights)).collect()
    }

    fn check(&self, env: &TabularEnv) -> Result<(), IrlError> {
        if self.n_states() == env.n_states() {
            Ok(())
        } else {
            Err(IrlError::FeatureShape {
                rows: self.n_states(),
                dim: self.dim(),
                states: env.n_states(),
            })
        }
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

fn difference(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x - y).collect()
}

fn check_policy(env: &TabularEnv, policy: &PolicyTable) -> Result<(), IrlError> {
    let (ns, na) = (env.n_states(), env.n_actions());
    let ok = policy.len() == ns
        && policy.iter().all(|row| {
            row.len() == na
                && row.iter().all(|&p| p >= 0.0 && p.is_finite())
                && (row.iter().sum::<f64>() - 1.0).abs() < 1e-9
        });
    if ok {
        Ok(())
    } else {
        Err(IrlError::PolicyShape {
            states: ns,
            actions: na,
        })
    }
}

/// The discounted visits of `π`'s live states, `x = ρ₀ (I − γ P_π)⁻¹`, and the terminating
/// transition matrix `T_π[s][s']`.
fn live_occupancy(
    env: &TabularEnv,
    policy: &PolicyTable,
    gamma: f64,
) -> Result<(Vec<f64>, Vec<Vec<f64>>), IrlError> {
    check_policy(env, policy)?;
    let n = env.n_states();
    // (I − γ P_πᵀ) xᵀ = ρ₀ᵀ.
    let mut system = Mat::<f64>::identity(n, n);
    let mut terminating = vec![vec![0.0; n]; n];
    for (s, row) in policy.iter().enumerate() {
        for (a, &p_action) in row.iter().enumerate().filter(|(_, p)| **p > 0.0) {
            for t in env.transitions(s, a) {
                let p = p_action * t.probability;
                if t.terminated {
                    terminating[s][t.next_state] += p;
                } else {
                    system[(t.next_state, s)] -= gamma * p;
                }
            }
        }
    }
    let initial = env.initial_distribution();
    let rhs = Mat::from_fn(n, 1, |i, _| initial[i]);
    let x = system.partial_piv_lu().solve(&rhs);
    let visits: Vec<f64> = (0..n).map(|i| x[(i, 0)]).collect();
    if visits.iter().all(|v| v.is_finite()) {
        Ok((visits, terminating))
    } else {
        Err(IrlError::Singular)
    }
}

/// The discounted visitation `Σ_t γ^t P(s_t = s | π)` of every state, the terminal
/// observation included (`μ(π)` for one-hot features), exactly from the model.
pub fn discounted_visits(env: &TabularEnv, policy: &PolicyTable, gamma: f64) -> Result<Vec<f64>> {
    let (live, terminating) = live_occupancy(env, policy, gamma)?;
    let mut visits = live.clone();
    for (s, row) in terminating.iter().enumerate() {
        for (next, &p) in row.iter().enumerate() {
            visits[next] += gamma * live[s] * p;
        }
    }
    Ok(visits)
}

/// `μ(π) = E[Σ_{t≤T} γ^t φ(s_t) | π]`, exactly from the model.
pub fn feature_expectations(
    env: &TabularEnv,
    policy: &PolicyTable,
    features: &FeatureMap,
    gamma: f64,
) -> Result<Vec<f64>> {
    features.check(env)?;
    let visits = discounted_visits(env, policy, gamma)?;
    let mut mu = vec![0.0; features.dim()];
    for (s, &v) in visits.iter().enumerate() {
        for (m, f) in mu.iter_mut().zip(features.of(s)) {
            *m += v * f;
        }
    }
    Ok(mu)
}

/// The expected discounted return of `π` under the env's own rewards, from its initial
/// distribution: `Σ_s x(s) Σ_a π(a|s) Σ_s' p(s'|s, a) r`.
pub fn policy_return(env: &TabularEnv, policy: &PolicyTable, gamma: f64) -> Result<f64> {
    let (live, _) = live_occupancy(env, policy, gamma)?;
    Ok(live
        .iter()
        .zip(policy)
        .enumerate()
        .map(|(s, (&x, row))| {
            x * row
                .iter()
                .enumerate()
                .map(|(a, &p)| {
                    p * env
                        .transitions(s, a)
                        .iter()
                        .map(|t| t.probability * t.reward)
                        .sum::<f64>()
                })
                .sum::<f64>()
        })
        .sum())
}

/// The empirical feature expectations of recorded demonstrations:
/// `(1/m) Σ_episodes (Σ_{t<T} γ^t φ(s_t) + γ^T φ(s_T))`, the last term only for episodes that
/// terminated (a time limit cuts the sum off).
pub fn demonstrated_feature_expectations(
    demos: &Demonstrations,
    features: &FeatureMap,
    gamma: f64,
) -> Result<Vec<f64>> {
    let Space::Discrete(n) = demos.observation_space else {
        return Err(IrlError::NotTabular {
            space: demos.observation_space.to_string(),
        }
        .into());
    };
    if n != features.n_states() {
        return Err(IrlError::FeatureShape {
            rows: features.n_states(),
            dim: features.dim(),
            states: n,
        }
        .into());
    }
    if demos.is_empty() {
        return Err(IrlError::NoDemonstrations.into());
    }
    let state = |v: f32| {
        if v >= 0.0 && v.fract() == 0.0 && (v as usize) < n {
            Ok(v as usize)
        } else {
            Err(IrlError::StateOutOfRange {
                value: v,
                states: n,
            })
        }
    };
    let mut mu = vec![0.0; features.dim()];
    let mut add = |s: usize, weight: f64| {
        for (m, f) in mu.iter_mut().zip(features.of(s)) {
            *m += weight * f;
        }
    };
    let (mut episode, mut t) = (None, 0i32);
    for k in 0..demos.len() {
        if episode != Some(demos.episode[k]) {
            episode = Some(demos.episode[k]);
            t = 0;
        }
        add(state(demos.observations[k])?, gamma.powi(t));
        t += 1;
        if demos.terminated[k] {
            add(state(demos.next_observations[k])?, gamma.powi(t));
        }
    }
    let episodes = demos.episodes() as f64;
    Ok(mu.into_iter().map(|m| m / episodes).collect())
}

/// The point of the convex hull of `points` nearest the origin and its convex weights (one per
/// point), by Wolfe's (1976) minimum-norm-point algorithm: exact up to round-off.
pub fn min_norm_point(points: &[Vec<f64>]) -> (Vec<f64>, Vec<f64>) {
    let m = points.len();
    if m == 0 {
        return (Vec::new(), Vec::new());
    }
    let scale = points
        .iter()
        .map(|p| dot(p, p))
        .fold(0.0, f64::max)
        .max(f64::MIN_POSITIVE);
    let tolerance = 1e-12 * scale;
    let combine = |active: &[usize], weights: &[f64]| -> Vec<f64> {
        let mut x = vec![0.0; points[0].len()];
        for (&i, &w) in active.iter().zip(weights) {
            for (xi, pi) in x.iter_mut().zip(&points[i]) {
                *xi += w * pi;
            }
        }
        x
    };
    let nearest = (0..m)
        .min_by(|&i, &j| dot(&points[i], &points[i]).total_cmp(&dot(&points[j], &points[j])))
        .unwrap_or(0);
    let (mut active, mut weights) = (vec![nearest], vec![1.0]);
    let mut x = points[nearest].clone();
    for _ in 0..100 * (m + points[0].len()) {
        let (j, xp) = (0..m)
            .map(|k| (k, dot(&x, &points[k])))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap_or((nearest, 0.0));
        if dot(&x, &x) - xp <= tolerance || active.contains(&j) {
            break;
        }
        active.push(j);
        weights.push(0.0);
        loop {
            let Some(alpha) = affine_minimiser(points, &active) else {
                // Numerically dependent: the point added brings nothing.
                active.pop();
                weights.pop();
                break;
            };
            if alpha.iter().all(|&a| a > 1e-12) {
                weights = alpha;
                break;
            }
            let theta = active
                .iter()
                .enumerate()
                .filter(|&(i, _)| alpha[i] <= 1e-12)
                .map(|(i, _)| weights[i] / (weights[i] - alpha[i]))
                .fold(1.0, f64::min)
                .clamp(0.0, 1.0);
            for (w, a) in weights.iter_mut().zip(&alpha) {
                *w = (1.0 - theta) * *w + theta * a;
            }
            let keep: Vec<bool> = weights.iter().map(|&w| w > 1e-12).collect();
            if keep.iter().all(|&k| !k) {
                break;
            }
            let mut index = 0;
            active.retain(|_| {
                index += 1;
                keep[index - 1]
            });
            weights.retain(|&w| w > 1e-12);
            let total: f64 = weights.iter().sum();
            weights.iter_mut().for_each(|w| *w /= total);
        }
        x = combine(&active, &weights);
    }
    let mut lambda = vec![0.0; m];
    for (&i, &w) in active.iter().zip(&weights) {
        lambda[i] += w;
    }
    (x, lambda)
}

/// `argmin ‖Σ αᵢ pᵢ‖` over `Σ αᵢ = 1` (the nearest point of the affine hull), from the KKT
/// system `[G 1; 1ᵀ 0] [α; ν] = [0; 1]`, `G = PᵀP`; `None` if it is singular.
fn affine_minimiser(points: &[Vec<f64>], active: &[usize]) -> Option<Vec<f64>> {
    let k = active.len();
    let system = Mat::from_fn(k + 1, k + 1, |i, j| match (i < k, j < k) {
        (true, true) => dot(&points[active[i]], &points[active[j]]),
        (false, false) => 0.0,
        _ => 1.0,
    });
    let rhs = Mat::from_fn(k + 1, 1, |i, _| f64::from(u8::from(i == k)));
    let solution = system.partial_piv_lu().solve(&rhs);
    let alpha: Vec<f64> = (0..k).map(|i| solution[(i, 0)]).collect();
    let sums_to_one = (alpha.iter().sum::<f64>() - 1.0).abs() < 1e-6;
    (alpha.iter().all(|a| a.is_finite()) && sums_to_one).then_some(alpha)
}

/// One projection step: the orthogonal projection of `expert` onto the line through `mean`
/// and `new`, as `(c, (1 − c)·mean + c·new)` with `c` clamped to `[0, 1]` (it never needs
/// clamping when `new` is optimal for the reward `expert − mean`).
pub fn projection_step(mean: &[f64], new: &[f64], expert: &[f64]) -> (f64, Vec<f64>) {
    let direction = difference(new, mean);
    let length = dot(&direction, &direction);
    if length == 0.0 {
        return (0.0, mean.to_vec());
    }
    let c = (dot(&direction, &difference(expert, mean)) / length).clamp(0.0, 1.0);
    let projected = mean
        .iter()
        .zip(&direction)
        .map(|(m, d)| m + c * d)
        .collect();
    (c, projected)
}

/// The max-margin step: `(t, w)` with `‖w‖₂ = 1` maximising `min_j wᵀ(μ_E − μ⁽ʲ⁾)`, and the
/// convex weights of the nearest point of `conv{μ⁽ʲ⁾}` to `μ_E` (`t = 0`, `w = 0` when
/// `μ_E` is in the hull).
pub fn max_margin_step(expert: &[f64], found: &[Vec<f64>]) -> (f64, Vec<f64>, Vec<f64>) {
    let gaps: Vec<Vec<f64>> = found.iter().map(|mu| difference(expert, mu)).collect();
    let (z, lambda) = min_norm_point(&gaps);
    let t = norm(&z);
    let w = if t > 0.0 {
        z.iter().map(|v| v / t).collect()
    } else {
        z
    };
    (t, w, lambda)
}

/// The inner RL step: a deterministic policy optimal for the reward `wᵀφ(s)` (with
/// `γ wᵀφ(s')` added on a terminating step, so its return is `wᵀ μ(π)`), by value iteration.
pub fn optimal_policy(
    env: &TabularEnv,
    features: &FeatureMap,
    weights: &[f64],
    gamma: f64,
    tolerance: f64,
) -> Result<Vec<usize>> {
    features.check(env)?;
    let reward = features.reward(weights);
    let shaped = env.with_rewards(|s, _, t| {
        reward[s]
            + if t.terminated {
                gamma * reward[t.next_state]
            } else {
                0.0
            }
    });
    let q = value_iteration(&shaped, gamma, tolerance);
    Ok((0..env.n_states()).map(|s| greedy(&q, s)).collect())
}

/// A Q-learning agent whose greedy policy is `actions` (a table with 1 at the chosen action),
/// to roll out, evaluate or record a tabular policy like any agent.
pub fn policy_agent(
    env: &TabularEnv,
    actions: &[usize],
    device: &burn::tensor::Device,
) -> Result<QLearning> {
    let mut agent = QLearning::new(QLearningConfig::default(), env, device)?;
    agent.set_table(deterministic_policy(actions, env.n_actions()))?;
    Ok(agent)
}

/// Which apprenticeship-learning iteration to run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Method {
    /// The projection method.
    #[default]
    Projection,
    /// The max-margin QP.
    MaxMargin,
}

hyperparameters! {
    /// Apprenticeship-learning settings.
    #[derive(Clone, Debug, PartialEq)]
    pub struct IrlConfig {
        /// The iteration.
        method: Method = Method::Projection,
        /// Discount γ of the feature expectations and the inner RL step.
        gamma: f64 = 0.9 => [in_range(0.0, 1.0)],
        /// Stop once the margin `t ≤ ε`.
        margin_tolerance: f64 = 1e-3 => [positive],
        /// The most iterations (inner RL solves).
        max_iterations: usize = 100 => [at_least_one],
        /// Tolerance of the inner value iteration.
        value_iteration_tolerance: f64 = 1e-12 => [positive],
    }
}

impl IrlConfig {
    /// Checks value ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_fields()?;
        if self.gamma >= 1.0 {
            return Err(ConfigError::Invalid {
                field: "gamma".into(),
                message: "must be below 1 (the feature expectations are discounted sums)".into(),
            });
        }
        Ok(())
    }
}

/// One iteration: the reward it chose and the policy optimal for it.
#[derive(Clone, Debug, PartialEq)]
pub struct IrlIteration {
    /// The margin `t⁽ⁱ⁾` before this iteration's RL step.
    pub margin: f64,
    /// The reward weights `w⁽ⁱ⁾ / ‖w⁽ⁱ⁾‖` of this iteration.
    pub weights: Vec<f64>,
    /// `π⁽ⁱ⁾`, optimal for `w⁽ⁱ⁾` (an action per state).
    pub policy: Vec<usize>,
    /// `μ(π⁽ⁱ⁾)`.
    pub feature_expectations: Vec<f64>,
    /// `‖μ_E − μ(π⁽ⁱ⁾)‖`.
    pub distance_to_expert: f64,
}

/// What apprenticeship learning found.
#[derive(Clone, Debug, PartialEq)]
pub struct IrlResult {
    /// `μ(π⁽⁰⁾)` of the uniform-random start policy.
    pub initial_feature_expectations: Vec<f64>,
    /// The iterations, in order (each ran one RL step).
    pub iterations: Vec<IrlIteration>,
    /// The last margin `t`: at most `ε` when [`converged`](Self::converged).
    pub margin: f64,
    /// Whether `t ≤ ε` was reached within the iteration budget.
    pub converged: bool,
    /// The mixture's weights `λ` over `π⁽⁰⁾, π⁽¹⁾, …` (`Σ λ_j μ⁽ʲ⁾` is within `t` of `μ_E`).
    pub mixture: Vec<f64>,
}

impl IrlResult {
    /// The iteration whose policy's feature expectations are nearest the expert's.
    pub fn nearest(&self) -> Option<&IrlIteration> {
        self.iterations
            .iter()
            .min_by(|a, b| a.distance_to_expert.total_cmp(&b.distance_to_expert))
    }
}

/// Apprenticeship learning on a tabular env: from the expert's feature expectations `μ_E`,
/// iterate (projection or max-margin) until the margin is at most `ε`.
pub fn apprenticeship_learning(
    env: &TabularEnv,
    features: &FeatureMap,
    expert: &[f64],
    config: &IrlConfig,
) -> Result<IrlResult> {
    config.validate()?;
    features.check(env)?;
    if expert.len() != features.dim() {
        return Err(IrlError::ExpertShape {
            expected: features.dim(),
            got: expert.len(),
        }
        .into());
    }
    let gamma = config.gamma;
    let start = uniform_policy(env.n_states(), env.n_actions());
    let initial = feature_expectations(env, &start, features, gamma)?;
    let mut found = vec![initial.clone()];
    // The projection's running point μ̄ and its convex weights.
    let (mut mean, mut mean_weights) = (initial.clone(), vec![1.0]);
    let mut iterations = Vec::new();
    let (margin, mixture) = loop {
        let (t, w, lambda) = match config.method {
            Method::Projection => {
                let w = difference(expert, &mean);
                let t = norm(&w);
                (t, w, mean_weights.clone())
            }
            Method::MaxMargin => max_margin_step(expert, &found),
        };
        if t <= config.margin_tolerance || iterations.len() == config.max_iterations {
            break (t, lambda);
        }
        let policy = optimal_policy(env, features, &w, gamma, config.value_iteration_tolerance)?;
        let table = deterministic_policy(&policy, env.n_actions());
        let mu = feature_expectations(env, &table, features, gamma)?;
        if config.method == Method::Projection {
            let (c, projected) = projection_step(&mean, &mu, expert);
            mean = projected;
            mean_weights.iter_mut().for_each(|l| *l *= 1.0 - c);
            mean_weights.push(c);
        }
        let length = norm(&w);
        iterations.push(IrlIteration {
            margin: t,
            weights: w.iter().map(|v| v / length).collect(),
            policy,
            distance_to_expert: norm(&difference(expert, &mu)),
            feature_expectations: mu.clone(),
        });
        found.push(mu);
    };
    Ok(IrlResult {
        initial_feature_expectations: initial,
        converged: margin <= config.margin_tolerance,
        iterations,
        margin,
        mixture,
    })
}
