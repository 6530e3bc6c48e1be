//! The linear–quadratic regulator (LQR): optimal control of a linear model under a quadratic
//! cost, as the robotics lecture states it, applied to a linearisation of the env about its
//! upright equilibrium. No learning: the controller is computed from the model (CLI id `lqr`;
//! the training loop calls [`Agent::fit_offline`] once and takes no env steps).
//!
//! ```text
//!   model (deviation x from the equilibrium):   x_{t+1} = A x_t + B u_t
//!   cost:                                       J = Σ_t (x_tᵀ Q x_t + u_tᵀ R u_t)   (+ x_Nᵀ Q_N x_N)
//!
//!   one Riccati step (from the cost-to-go P_{t+1} of the next step):
//!     K_t = (R + Bᵀ P_{t+1} B)⁻¹ Bᵀ P_{t+1} A
//!     P_t = Q + K_tᵀ R K_t + (A − B K_t)ᵀ P_{t+1} (A − B K_t)
//!           (= Q + Aᵀ P_{t+1} A − Aᵀ P_{t+1} B (R + Bᵀ P_{t+1} B)⁻¹ Bᵀ P_{t+1} A)
//!   finite horizon N:   P_N = Q_N, then the step backwards for t = N−1 … 0;  u_t = −K_t x_t
//!   infinite horizon:   iterate the step from P = Q until P stops changing: P solves the
//!                       discrete algebraic Riccati equation (DARE)
//!                         P = Q + AᵀPA − AᵀPB (R + BᵀPB)⁻¹ BᵀPA,
//!                       K = (R + BᵀPB)⁻¹ BᵀPA,   u = −K x,   cost-to-go x₀ᵀ P x₀
//! ```
//!
//! The linearisation ([`Plant`]): `A = ∂f/∂x`, `B = ∂f/∂u` of the env's step `x' = f(x, u)` at
//! the equilibrium, either by central finite differences of the env's own `step` (set the state
//! with [`Env::set_state`], step once, read the next state from the observation) or from the
//! hand-derived formulas next to each env's dynamics
//! ([`CartPole::upright_linearisation`](crate::env::classic::CartPole::upright_linearisation),
//! [`Pendulum::upright_linearisation`](crate::env::classic::Pendulum::upright_linearisation)).
//! The controller acts on the state read from the observation (the pendulum's angle is
//! `atan2(sin θ, cos θ)`, wrapped into `[−π, π]` as the env's cost wraps it) and its action is
//! clipped to the action space, as the env clips it; the LQR itself ignores both clips, so it
//! is optimal only near the equilibrium.

use std::path::Path;

use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor, TensorData};
use faer::prelude::*;
use faer::{Mat, MatRef, Side};
use serde::{Deserialize, Serialize};

use super::{ActInfo, Agent, AgentInfo, Experience, Loss};
use crate::checkpoint::{self, Checkpoint, Layout};
use crate::config::hyperparameters;
use crate::config::{ConfigError, Preset, at_least_one, positive};
use crate::env::classic::{CartPole, Pendulum};
use crate::env::{Action, Env, EnvSpec, Space};
use crate::error::{Error, Result, check_observation};
use crate::nn::to_vec;

/// What can go wrong computing an LQR controller.
#[derive(thiserror::Error, Debug, Clone, PartialEq)]
pub enum LqrError {
    /// The env is not one LQR knows how to linearise.
    #[error("LQR cannot linearise {env}: {reason}")]
    CannotLinearise {
        /// The env id.
        env: String,
        /// Why not.
        reason: String,
    },
    /// Matrices whose shapes do not fit together.
    #[error("{what}: expected a {expected_rows}×{expected_cols} matrix, got {rows}×{cols}")]
    Shape {
        /// Which matrix.
        what: &'static str,
        /// Rows needed.
        expected_rows: usize,
        /// Columns needed.
        expected_cols: usize,
        /// Rows given.
        rows: usize,
        /// Columns given.
        cols: usize,
    },
    /// `R + BᵀPB` is not positive definite (R must be).
    #[error("R + BᵀPB is not positive definite: the action cost R must be")]
    NotPositiveDefinite,
    /// A cost or model with NaN or infinite entries, or a solve that produced one.
    #[error("{what} is not finite")]
    NonFinite {
        /// Which matrix.
        what: &'static str,
    },
    /// The Riccati iteration did not settle: (A, B) is probably not stabilisable.
    #[error(
        "the Riccati iteration did not converge in {iterations} iterations (last relative change {change:e}): is (A, B) stabilisable?"
    )]
    NotConverged {
        /// Iterations run.
        iterations: usize,
        /// The last change of P, relative to its size.
        change: f64,
    },
    /// The eigenvalue solver failed.
    #[error("the eigenvalues of the closed loop could not be computed")]
    Eigenvalues,
}

impl From<LqrError> for Error {
    fn from(e: LqrError) -> Self {
        Error::Algorithm(Box::new(e))
    }
}

/// A discrete-time linear model `x' = A x + B u` (deviations from an equilibrium).
#[derive(Clone, Debug, PartialEq)]
pub struct LinearModel {
    /// `A = ∂f/∂x`, `n × n`.
    pub a: Mat<f64>,
    /// `B = ∂f/∂u`, `n × m`.
    pub b: Mat<f64>,
}

impl LinearModel {
    /// A model from `A` and `B`, checked for shapes and finiteness.
    pub fn new(a: Mat<f64>, b: Mat<f64>) -> Result<Self, LqrError> {
        let n = a.nrows();
        check_shape("A", a.as_ref(), n, n)?;
        check_shape("B", b.as_ref(), n, b.ncols())?;
        check_finite("A", a.as_ref())?;
        check_finite("B", b.as_ref())?;
        Ok(Self { a, b })
    }

    /// State dimension `n`.
    pub fn state_dim(&self) -> usize {
        self.a.nrows()
    }

    /// Action dimension `m`.
    pub fn action_dim(&self) -> usize {
        self.b.ncols()
    }

    /// `A − B K`, the closed loop under `u = −K x`.
    pub fn closed_loop(&self, gain: MatRef<'_, f64>) -> Mat<f64> {
        &self.a - &self.b * gain
    }

    /// The largest absolute entry of `self − other` (both models' `A` and `B`).
    pub fn max_difference(&self, other: &LinearModel) -> f64 {
        max_abs((&self.a - &other.a).as_ref()).max(max_abs((&self.b - &other.b).as_ref()))
    }
}

/// The quadratic cost `Σ xᵀQx + uᵀRu`.
#[derive(Clone, Debug, PartialEq)]
pub struct QuadraticCost {
    /// State cost `Q` (`n × n`, symmetric positive semi-definite).
    pub q: Mat<f64>,
    /// Action cost `R` (`m × m`, symmetric positive definite).
    pub r: Mat<f64>,
}

impl QuadraticCost {
    /// Diagonal `Q` and `R`.
    pub fn diagonal(state_cost: &[f64], action_cost: &[f64]) -> Self {
        Self {
            q: Mat::from_fn(state_cost.len(), state_cost.len(), |i, j| {
                if i == j { state_cost[i] } else { 0.0 }
            }),
            r: Mat::from_fn(action_cost.len(), action_cost.len(), |i, j| {
                if i == j { action_cost[i] } else { 0.0 }
            }),
        }
    }

    fn check(&self, model: &LinearModel) -> Result<(), LqrError> {
        let (n, m) = (model.state_dim(), model.action_dim());
        check_shape("Q", self.q.as_ref(), n, n)?;
        check_shape("R", self.r.as_ref(), m, m)?;
        check_finite("Q", self.q.as_ref())?;
        check_finite("R", self.r.as_ref())
    }
}

/// The infinite-horizon solution: the DARE's `P` and the gain `K`.
#[derive(Clone, Debug, PartialEq)]
pub struct RiccatiSolution {
    /// The cost-to-go matrix `P` (the cost from `x₀` is `x₀ᵀ P x₀`).
    pub cost_to_go: Mat<f64>,
    /// The gain `K` (`m × n`): `u = −K x`.
    pub gain: Mat<f64>,
    /// Riccati steps run until `P` stopped changing.
    pub iterations: usize,
}

/// The finite-horizon solution: time-varying gains.
#[derive(Clone, Debug, PartialEq)]
pub struct FiniteHorizonSolution {
    /// `K_0 … K_{N−1}`: at step `t`, `u_t = −K_t x_t`.
    pub gains: Vec<Mat<f64>>,
    /// `P_0 … P_N` (`P_N = Q_N`); the optimal cost from `x₀` is `x₀ᵀ P_0 x₀`.
    pub cost_to_go: Vec<Mat<f64>>,
}

fn check_shape(
    what: &'static str,
    m: MatRef<'_, f64>,
    rows: usize,
    cols: usize,
) -> Result<(), LqrError> {
    if m.nrows() == rows && m.ncols() == cols && rows > 0 && cols > 0 {
        Ok(())
    } else {
        Err(LqrError::Shape {
            what,
            expected_rows: rows.max(1),
            expected_cols: cols.max(1),
            rows: m.nrows(),
            cols: m.ncols(),
        })
    }
}

fn check_finite(what: &'static str, m: MatRef<'_, f64>) -> Result<(), LqrError> {
    let finite = (0..m.ncols()).all(|j| (0..m.nrows()).all(|i| m[(i, j)].is_finite()));
    if finite {
        Ok(())
    } else {
        Err(LqrError::NonFinite { what })
    }
}

fn max_abs(m: MatRef<'_, f64>) -> f64 {
    (0..m.ncols())
        .flat_map(|j| (0..m.nrows()).map(move |i| m[(i, j)].abs()))
        .fold(0.0, f64::max)
}

fn symmetrised(m: &Mat<f64>) -> Mat<f64> {
    Mat::from_fn(m.nrows(), m.ncols(), |i, j| 0.5 * (m[(i, j)] + m[(j, i)]))
}

/// `(R + BᵀPB)⁻¹ BᵀPA`: the gain that is optimal one step before cost-to-go `P`.
fn gain_for(model: &LinearModel, cost: &QuadraticCost, p: &Mat<f64>) -> Result<Mat<f64>, LqrError> {
    let bt_p = model.b.transpose() * p;
    let s = &cost.r + &bt_p * &model.b;
    let llt = s
        .llt(Side::Lower)
        .map_err(|_| LqrError::NotPositiveDefinite)?;
    let k = llt.solve(&bt_p * &model.a);
    check_finite("the gain K", k.as_ref())?;
    Ok(k)
}

/// One backward Riccati step from the next step's cost-to-go `P_{t+1}`: returns `(K_t, P_t)`
/// (`P_t` in the symmetric form `Q + KᵀRK + (A − BK)ᵀ P_{t+1} (A − BK)`).
pub fn riccati_step(
    model: &LinearModel,
    cost: &QuadraticCost,
    next_cost_to_go: &Mat<f64>,
) -> Result<(Mat<f64>, Mat<f64>), LqrError> {
    cost.check(model)?;
    check_shape(
        "P",
        next_cost_to_go.as_ref(),
        model.state_dim(),
        model.state_dim(),
    )?;
    let k = gain_for(model, cost, next_cost_to_go)?;
    let closed = model.closed_loop(k.as_ref());
    let p = &cost.q + k.transpose() * &cost.r * &k + closed.transpose() * next_cost_to_go * &closed;
    let p = symmetrised(&p);
    check_finite("the cost-to-go P", p.as_ref())?;
    Ok((k, p))
}

/// Finite-horizon LQR over `horizon` steps with terminal cost `Q_N`: the backward recursion.
pub fn solve_finite_horizon(
    model: &LinearModel,
    cost: &QuadraticCost,
    terminal_cost: &Mat<f64>,
    horizon: usize,
) -> Result<FiniteHorizonSolution, LqrError> {
    cost.check(model)?;
    let n = model.state_dim();
    check_shape("Q_N", terminal_cost.as_ref(), n, n)?;
    check_finite("Q_N", terminal_cost.as_ref())?;
    let mut cost_to_go = vec![terminal_cost.clone()];
    let mut gains = Vec::with_capacity(horizon);
    for _ in 0..horizon {
        let next = cost_to_go.last().unwrap_or(terminal_cost);
        let (k, p) = riccati_step(model, cost, next)?;
        gains.push(k);
        cost_to_go.push(p);
    }
    gains.reverse();
    cost_to_go.reverse();
    Ok(FiniteHorizonSolution { gains, cost_to_go })
}

/// Infinite-horizon LQR: Riccati steps from `P = Q` until the largest change of `P` is at
/// most `tolerance` times its largest entry (or 1, if smaller), at most `max_iterations` steps.
pub fn solve_dare(
    model: &LinearModel,
    cost: &QuadraticCost,
    tolerance: f64,
    max_iterations: usize,
) -> Result<RiccatiSolution, LqrError> {
    cost.check(model)?;
    let mut p = symmetrised(&cost.q);
    let mut change = f64::INFINITY;
    for iteration in 1..=max_iterations {
        let (_, next) = riccati_step(model, cost, &p)?;
        change = max_abs((&next - &p).as_ref()) / max_abs(next.as_ref()).max(1.0);
        p = next;
        if change <= tolerance {
            let gain = gain_for(model, cost, &p)?;
            return Ok(RiccatiSolution {
                cost_to_go: p,
                gain,
                iterations: iteration,
            });
        }
    }
    Err(LqrError::NotConverged {
        iterations: max_iterations,
        change,
    })
}

/// The largest absolute entry of the DARE's residual
/// `Q + AᵀPA − AᵀPB (R + BᵀPB)⁻¹ BᵀPA − P` (evaluated in this form, not the one the
/// iteration uses).
pub fn dare_residual(
    model: &LinearModel,
    cost: &QuadraticCost,
    cost_to_go: &Mat<f64>,
) -> Result<f64, LqrError> {
    cost.check(model)?;
    let p = cost_to_go;
    let (a, b) = (&model.a, &model.b);
    let at_p = a.transpose() * p;
    let s = &cost.r + b.transpose() * p * b;
    let llt = s
        .llt(Side::Lower)
        .map_err(|_| LqrError::NotPositiveDefinite)?;
    let correction = &at_p * b * llt.solve(b.transpose() * p * a);
    let residual = &cost.q + &at_p * a - correction - p;
    Ok(max_abs(residual.as_ref()))
}

/// The spectral radius `max |λ|` of a square matrix (below 1: the closed loop is stable).
pub fn spectral_radius(m: MatRef<'_, f64>) -> Result<f64, LqrError> {
    let eigenvalues = m.eigenvalues().map_err(|_| LqrError::Eigenvalues)?;
    Ok(eigenvalues.iter().map(|z| z.norm()).fold(0.0, f64::max))
}

/// The envs LQR can linearise, with what it needs to know of each: how to read the state from
/// an observation and the hand-derived Jacobians. Both equilibria are the origin of the state
/// with zero action.
#[derive(Clone, Debug, PartialEq)]
pub enum Plant {
    /// `ContinuousCartPole-v0`: state `[x, ẋ, θ, θ̇]` (the observation), action `a` (force `10·a`).
    CartPole,
    /// `Pendulum-v1` with gravity `g`: state `[θ, θ̇]` from the observation
    /// `[cos θ, sin θ, θ̇]`, action the torque.
    Pendulum {
        /// The env's `g`.
        gravity: f64,
    },
}

impl Plant {
    /// The plant of the env made by `spec`, or why LQR cannot linearise it.
    pub fn of(spec: &EnvSpec) -> Result<Self, LqrError> {
        let cannot = |reason: &str| LqrError::CannotLinearise {
            env: spec.id.clone(),
            reason: reason.into(),
        };
        if spec.history_window.is_some() {
            return Err(cannot(
                "it is wrapped in a history window; LQR needs the state in each observation",
            ));
        }
        match spec.id.as_str() {
            "ContinuousCartPole-v0" => Ok(Plant::CartPole),
            "Pendulum-v1" => {
                let gravity = match spec.kwargs.get("g") {
                    None => Pendulum::new().gravity(),
                    Some(g) => g
                        .as_f64()
                        .ok_or_else(|| cannot("its `g` keyword is not a number"))?,
                };
                Ok(Plant::Pendulum { gravity })
            }
            "CartPole-v1" => Err(cannot(
                "its actions are discrete (±10 N); use ContinuousCartPole-v0",
            )),
            _ => Err(cannot(
                "LQR knows the upright equilibria of ContinuousCartPole-v0 and Pendulum-v1 only \
                 (the velocity-masked variants do not observe the state)",
            )),
        }
    }

    /// State dimension `n`.
    pub fn state_dim(&self) -> usize {
        match self {
            Plant::CartPole => 4,
            Plant::Pendulum { .. } => 2,
        }
    }

    /// Action dimension `m`.
    pub fn action_dim(&self) -> usize {
        1
    }

    /// Observation length.
    pub fn observation_dim(&self) -> usize {
        match self {
            Plant::CartPole => 4,
            Plant::Pendulum { .. } => 3,
        }
    }

    /// The state (deviation from the equilibrium) an observation shows.
    pub fn state_of(&self, observation: &[f32]) -> Result<Vec<f64>> {
        check_observation(observation, self.observation_dim())?;
        Ok(match self {
            Plant::CartPole => observation.iter().map(|&v| f64::from(v)).collect(),
            Plant::Pendulum { .. } => {
                let (cos, sin) = (f64::from(observation[0]), f64::from(observation[1]));
                vec![sin.atan2(cos), f64::from(observation[2])]
            }
        })
    }

    /// The hand-derived Jacobians at the equilibrium.
    pub fn analytic_model(&self) -> LinearModel {
        match self {
            Plant::CartPole => {
                let (a, b) = CartPole::upright_linearisation();
                LinearModel {
                    a: Mat::from_fn(4, 4, |i, j| a[i][j]),
                    b: Mat::from_fn(4, 1, |i, _| b[i]),
                }
            }
            Plant::Pendulum { gravity } => {
                let (a, b) = Pendulum::with_gravity(*gravity).upright_linearisation();
                LinearModel {
                    a: Mat::from_fn(2, 2, |i, j| a[i][j]),
                    b: Mat::from_fn(2, 1, |i, _| b[i]),
                }
            }
        }
    }

    /// The Jacobians by central finite differences of `env`'s own step at the equilibrium:
    /// column `i` of `A` is `(f(h eᵢ, 0) − f(−h eᵢ, 0)) / 2h`, column `j` of `B` is
    /// `(f(0, h eⱼ) − f(0, −h eⱼ)) / 2h` (with `h` the f32 action actually applied). Each
    /// probe resets `env` with `seed`, sets the state and steps once.
    pub fn finite_difference_model(
        &self,
        env: &mut dyn Env,
        step: f64,
        seed: u64,
    ) -> Result<LinearModel> {
        let (n, m) = (self.state_dim(), self.action_dim());
        let mut probe = |state: &[f64], action: &[f32]| -> Result<Vec<f64>> {
            env.reset(Some(seed));
            env.set_state(state)?;
            let next = env.step(&Action::Continuous(action.to_vec()))?;
            self.state_of(&next.observation)
        };
        let rest = vec![0.0f32; m];
        let mut a = Mat::zeros(n, n);
        for i in 0..n {
            let mut x = vec![0.0; n];
            x[i] = step;
            let plus = probe(&x, &rest)?;
            x[i] = -step;
            let minus = probe(&x, &rest)?;
            for r in 0..n {
                a[(r, i)] = (plus[r] - minus[r]) / (2.0 * step);
            }
        }
        let mut b = Mat::zeros(n, m);
        let h = step as f32;
        for j in 0..m {
            let mut u = rest.clone();
            u[j] = h;
            let plus = probe(&vec![0.0; n], &u)?;
            u[j] = -h;
            let minus = probe(&vec![0.0; n], &u)?;
            for r in 0..n {
                b[(r, j)] = (plus[r] - minus[r]) / (2.0 * f64::from(h));
            }
        }
        Ok(LinearModel::new(a, b)?)
    }
}

/// How [`Lqr`] gets its linear model.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Linearisation {
    /// Central finite differences of the env's own step.
    #[default]
    FiniteDifference,
    /// The hand-derived Jacobians.
    Analytic,
}

hyperparameters! {
    /// LQR settings.
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    pub struct LqrConfig {
        /// The agent's seed (LQR is deterministic; the seed picks the evaluation episodes).
        seed: u64 = 0,
        /// The diagonal of the state cost `Q` (empty: the identity).
        state_cost: Vec<f64> = Vec::new(),
        /// The diagonal of the action cost `R` (empty: the identity).
        action_cost: Vec<f64> = Vec::new(),
        /// Where `A` and `B` come from.
        linearisation: Linearisation = Linearisation::FiniteDifference,
        /// The finite-difference step `h`.
        finite_difference_step: f64 = 1e-4,
        /// The Riccati iteration stops when `P` changes by at most this, relative to its size.
        tolerance: f64 = 1e-13,
        /// The most Riccati steps.
        max_iterations: usize = 1_000_000,
    }
}

impl LqrConfig {
    /// The `[agent]` table of the embedded preset `lqr-<env>`.
    pub fn from_preset(env: &str) -> Result<Self> {
        Ok(Preset::embedded(Lqr::ID, env)?.agent_config()?)
    }

    /// Checks value ranges and that the cost diagonals fit a plant with `state_dim` states and
    /// `action_dim` actions.
    pub fn validate(&self, state_dim: usize, action_dim: usize) -> Result<(), ConfigError> {
        positive("finite_difference_step", self.finite_difference_step)?;
        positive("tolerance", self.tolerance)?;
        at_least_one("max_iterations", self.max_iterations)?;
        for (field, diagonal, dim, strict) in [
            ("state_cost", &self.state_cost, state_dim, false),
            ("action_cost", &self.action_cost, action_dim, true),
        ] {
            if !diagonal.is_empty() && diagonal.len() != dim {
                return Err(ConfigError::Invalid {
                    field: field.into(),
                    message: format!("has {} entries; the plant needs {dim}", diagonal.len()),
                });
            }
            let bad = |v: f64| !v.is_finite() || v < 0.0 || (strict && v == 0.0);
            if let Some(v) = diagonal.iter().copied().find(|&v| bad(v)) {
                return Err(ConfigError::Invalid {
                    field: field.into(),
                    message: format!(
                        "entries must be finite and {}, got {v}",
                        if strict { "positive" } else { "≥ 0" }
                    ),
                });
            }
        }
        Ok(())
    }

    /// The cost matrices for a plant with `state_dim` states and `action_dim` actions.
    pub fn cost(&self, state_dim: usize, action_dim: usize) -> QuadraticCost {
        let or_ones = |d: &[f64], n: usize| {
            if d.is_empty() {
                vec![1.0; n]
            } else {
                d.to_vec()
            }
        };
        QuadraticCost::diagonal(
            &or_ones(&self.state_cost, state_dim),
            &or_ones(&self.action_cost, action_dim),
        )
    }
}

/// The controller as a Burn module, so it saves like every checkpoint: `gain` `K` `[m, n]`,
/// `cost_to_go` `P` `[n, n]` and the model `state_jacobian` `A` `[n, n]`,
/// `action_jacobian` `B` `[n, m]` (all f32).
#[derive(Module, Debug)]
pub struct LqrModule {
    /// `K`: `u = −K x`.
    pub gain: Param<Tensor<2>>,
    /// `P`: the cost-to-go `xᵀPx`.
    pub cost_to_go: Param<Tensor<2>>,
    /// `A`.
    pub state_jacobian: Param<Tensor<2>>,
    /// `B`.
    pub action_jacobian: Param<Tensor<2>>,
}

/// The computed controller: the model, the Riccati solution, and the gain as the checkpoint
/// stores it (f32), which is what acting uses.
#[derive(Clone, Debug, PartialEq)]
pub struct Controller {
    /// The linear model.
    pub model: LinearModel,
    /// `P` (f64, as solved; after loading, the checkpoint's f32 values).
    pub cost_to_go: Mat<f64>,
    /// `K` rounded to f32, as saved: `u = −K x`.
    pub gain: Mat<f64>,
}

/// Statistics of one LQR solve.
#[derive(Clone, Debug, PartialEq)]
pub struct SolveReport {
    /// Largest absolute entry of the DARE residual at the solved `P`.
    pub dare_residual: f64,
    /// Riccati steps run.
    pub iterations: usize,
    /// Spectral radius of the closed loop `A − BK` (with the f32 gain).
    pub closed_loop_spectral_radius: f64,
    /// Largest absolute difference between the finite-difference and hand-derived Jacobians.
    pub linearisation_gap: f64,
}

/// The LQR agent: a fixed linear state feedback `u = clip(−K x)` computed from the env's
/// linearisation.
pub struct Lqr {
    config: LqrConfig,
    info: AgentInfo,
    plant: Plant,
    controller: Option<Controller>,
    report: Option<SolveReport>,
    device: Device,
}

fn round_to_f32(m: &Mat<f64>) -> Mat<f64> {
    Mat::from_fn(m.nrows(), m.ncols(), |i, j| f64::from(m[(i, j)] as f32))
}

impl Lqr {
    /// Algorithm id.
    pub const ID: &'static str = "lqr";

    /// An LQR agent for `env` (ContinuousCartPole-v0 or Pendulum-v1); the controller is
    /// computed by [`fit_offline`](Agent::fit_offline) (or [`Lqr::fit`]).
    pub fn new(config: LqrConfig, env: &dyn Env, device: &Device) -> Result<Self> {
        let info = AgentInfo::new(Self::ID, env, config.seed)?;
        Self::build(config, info, device)
    }

    fn build(config: LqrConfig, info: AgentInfo, device: &Device) -> Result<Self> {
        let plant = Plant::of(&info.env)?;
        config.validate(plant.state_dim(), plant.action_dim())?;
        let fits = matches!(&info.observation_space, Space::Box { .. })
            && info.observation_space.flat_dim() == plant.observation_dim()
            && matches!(&info.action_space, Space::Box { .. })
            && info.action_space.flat_dim() == plant.action_dim();
        if !fits {
            return Err(Error::UnsupportedSpace {
                algorithm: Self::ID.into(),
                what: format!(
                    "{} observations with {} actions for {}",
                    info.observation_space, info.action_space, info.env.id
                ),
            });
        }
        Ok(Self {
            config,
            info,
            plant,
            controller: None,
            report: None,
            device: device.clone().inner(),
        })
    }

    /// The config.
    pub fn config(&self) -> &LqrConfig {
        &self.config
    }

    /// The plant being controlled.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The controller, once computed (or loaded).
    pub fn controller(&self) -> Option<&Controller> {
        self.controller.as_ref()
    }

    /// The statistics of the last solve (not kept in checkpoints).
    pub fn report(&self) -> Option<&SolveReport> {
        self.report.as_ref()
    }

    /// Linearises `env` (as the config says) and solves the DARE.
    pub fn fit(&mut self, env: &mut dyn Env) -> Result<&SolveReport> {
        let plant = Plant::of(&env.spec())?;
        if plant != self.plant {
            return Err(Error::UnsupportedSpace {
                algorithm: Self::ID.into(),
                what: format!(
                    "{}: the agent was built for {}",
                    env.spec().id,
                    self.info.env.id
                ),
            });
        }
        let analytic = plant.analytic_model();
        let numeric =
            plant.finite_difference_model(env, self.config.finite_difference_step, self.seed())?;
        let linearisation_gap = numeric.max_difference(&analytic);
        let model = match self.config.linearisation {
            Linearisation::FiniteDifference => numeric,
            Linearisation::Analytic => analytic,
        };
        let cost = self.config.cost(model.state_dim(), model.action_dim());
        let solve = |model: &LinearModel| -> Result<_, LqrError> {
            let solution = solve_dare(
                model,
                &cost,
                self.config.tolerance,
                self.config.max_iterations,
            )?;
            let residual = dare_residual(model, &cost, &solution.cost_to_go)?;
            let gain = round_to_f32(&solution.gain);
            let radius = spectral_radius(model.closed_loop(gain.as_ref()).as_ref())?;
            Ok((solution, residual, gain, radius))
        };
        let (solution, dare_residual, gain, radius) = solve(&model)?;
        self.controller = Some(Controller {
            model,
            cost_to_go: solution.cost_to_go,
            gain,
        });
        let report = self.report.insert(SolveReport {
            dare_residual,
            iterations: solution.iterations,
            closed_loop_spectral_radius: radius,
            linearisation_gap,
        });
        Ok(report)
    }

    /// The action `−K x` before clipping, for an observation.
    pub fn unclipped_action(&self, observation: &[f32]) -> Result<Vec<f64>> {
        let controller = self.controller.as_ref().ok_or(Error::NotSupported {
            algorithm: Self::ID.into(),
            what: "acting before the controller is computed (train it first)",
        })?;
        let x = self.plant.state_of(observation)?;
        let k = &controller.gain;
        Ok((0..k.nrows())
            .map(|i| -(0..k.ncols()).map(|j| k[(i, j)] * x[j]).sum::<f64>())
            .collect())
    }

    fn module(&self, controller: &Controller) -> LqrModule {
        let param = |m: &Mat<f64>| {
            let values: Vec<f32> = (0..m.nrows())
                .flat_map(|i| (0..m.ncols()).map(move |j| m[(i, j)] as f32))
                .collect();
            Param::from_tensor(Tensor::from_data(
                TensorData::new(values, [m.nrows(), m.ncols()]),
                &self.device,
            ))
        };
        LqrModule {
            gain: param(&controller.gain),
            cost_to_go: param(&controller.cost_to_go),
            state_jacobian: param(&controller.model.a),
            action_jacobian: param(&controller.model.b),
        }
    }

    /// Rebuilds a saved controller.
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        let ckpt = Checkpoint::read(path)?;
        let (info, config) = AgentInfo::read(&ckpt, Self::ID)?;
        let mut agent = Self::build(config, info, device)?;
        let (n, m) = (agent.plant.state_dim(), agent.plant.action_dim());
        let zeros = Controller {
            model: LinearModel {
                a: Mat::zeros(n, n),
                b: Mat::zeros(n, m),
            },
            cost_to_go: Mat::zeros(n, n),
            gain: Mat::zeros(m, n),
        };
        let loaded = ckpt.load_into(agent.module(&zeros))?;
        let matrix = |t: Tensor<2>, rows: usize, cols: usize| {
            let values = to_vec(t);
            Mat::from_fn(rows, cols, |i, j| f64::from(values[i * cols + j]))
        };
        agent.controller = Some(Controller {
            model: LinearModel {
                a: matrix(loaded.state_jacobian.val(), n, n),
                b: matrix(loaded.action_jacobian.val(), n, m),
            },
            cost_to_go: matrix(loaded.cost_to_go.val(), n, n),
            gain: matrix(loaded.gain.val(), m, n),
        });
        Ok(agent)
    }
}

impl Agent for Lqr {
    fn info(&self) -> &AgentInfo {
        &self.info
    }

    /// `clip(−K x)`; the controller is deterministic, so `deterministic` changes nothing.
    fn act(&mut self, observation: &[f32], _deterministic: bool) -> Result<Action> {
        let u = self.unclipped_action(observation)?;
        let clipped = match self.info.action_space.bounds() {
            Some((low, high)) => u
                .iter()
                .zip(low.iter().zip(high))
                .map(|(&v, (&lo, &hi))| (v as f32).clamp(lo, hi))
                .collect(),
            None => u.iter().map(|&v| v as f32).collect(),
        };
        Ok(Action::Continuous(clipped))
    }

    fn inspect(&mut self, observation: &[f32]) -> Result<ActInfo> {
        let mean = self
            .unclipped_action(observation)?
            .iter()
            .map(|&v| v as f32)
            .collect();
        Ok(ActInfo {
            action: self.act(observation, true)?.to_vec(),
            q_values: None,
            mean: Some(mean),
        })
    }

    fn observe(&mut self, _experience: &Experience<'_>) -> Result<Vec<Loss>> {
        Err(Error::NotSupported {
            algorithm: Self::ID.into(),
            what: "learning from env steps (the controller is computed from the model)",
        })
    }

    fn learns_offline(&self) -> bool {
        true
    }

    /// Round 1 linearises and solves; there is no round 2.
    fn fit_offline(&mut self, env: &mut dyn Env, round: u64) -> Result<Option<Vec<Loss>>> {
        if round > 1 {
            return Ok(None);
        }
        let r = self.fit(env)?;
        Ok(Some(vec![
            ("dare_residual", r.dare_residual),
            ("riccati_iterations", r.iterations as f64),
            ("closed_loop_spectral_radius", r.closed_loop_spectral_radius),
            ("linearisation_gap", r.linearisation_gap),
        ]))
    }

    fn loss_names(&self) -> Vec<&'static str> {
        vec![
            "dare_residual",
            "riccati_iterations",
            "closed_loop_spectral_radius",
            "linearisation_gap",
        ]
    }

    fn write_checkpoint(&self, path: &Path, layout: Layout) -> Result<()> {
        let controller = self.controller.as_ref().ok_or(Error::NotSupported {
            algorithm: Self::ID.into(),
            what: "saving before the controller is computed (train it first)",
        })?;
        let metadata = self.info.metadata(&self.config);
        Ok(checkpoint::write(
            &self.module(controller),
            &metadata,
            path,
            layout,
        )?)
    }
}
