//! SPEDE's representation (Ren et al. 2022, "A Free Lunch from the Noise"): for dynamics with
//! Gaussian noise, `s' = f(s, a) + ε`, `ε ~ N(0, σ²I)`, the transition kernel is a Gaussian
//! kernel between `f(s, a)` and `s'`, which random Fourier features factorise:
//!
//! ```text
//!   T(s' | s, a) ∝ exp(−‖s' − f(s, a)‖² / 2σ²) = E_ω[ φ_ω(f(s, a))ᵀ φ_ω(s') ],  ω ~ N(0, σ⁻² I)
//!   φ(s, a) = [cos(Ωᵀ f(s, a)), sin(Ωᵀ f(s, a))] ∈ ℝ^{2m},   Ω ∈ ℝ^{n × m} fixed
//! ```
//!
//! so `E[V(s') | s, a]`, and with it `Q`, is linear in `φ(s, a)`. `f` is learned by regression
//! (the Gaussian likelihood's maximiser), on states standardised per component (`s̃ = (s − c) /
//! h`, so one isotropic bandwidth σ fits every component), as `f̃(s, a) = s̃ + Δ(s̃, a)`:
//!
//! ```text
//!   L_f = (1 / (B n)) Σ_i ‖f̃(s_i, a_i) − s̃'_i‖²         L_r = (1 / B) Σ_i (r̂(s_i, a_i) − r_i)²
//! ```
//!
//! A reward head `r̂(s, a)` joins the features, `ψ(s, a) = [φ(s, a), r̂(s, a)]`, so the reward —
//! linear in the features in a linear MDP — is exactly representable and `Q = wᵀψ` needs
//! nothing else. With `m` frequencies, `φ(x)ᵀφ(y) / m = (1/m) Σ_j cos(ω_jᵀ(x − y))`, the
//! Monte-Carlo estimate of `exp(−‖x − y‖² / 2σ²)`, and `‖φ‖² = m` exactly.

use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor, TensorData};

use crate::env::standard_normals;
use crate::nn::{Activation, InitRng, Mlp, MlpConfig};

/// Sizes of an [`RffDynamics`].
#[derive(Clone, Debug, PartialEq)]
pub struct RffDynamicsConfig {
    /// State dimension `n`.
    pub state_dim: usize,
    /// Action dimension.
    pub action_dim: usize,
    /// Hidden widths of the dynamics network `Δ` and of the reward head.
    pub hidden: Vec<usize>,
    /// Number of random frequencies `m` (the features have `2m + 1` components).
    pub num_frequencies: usize,
    /// Kernel bandwidth σ, in standardised state units: `ω ~ N(0, σ⁻² I)`.
    pub bandwidth: f64,
    /// Nonlinearity of the hidden layers.
    pub activation: Activation,
}

impl RffDynamicsConfig {
    /// Width of `ψ = [cos, sin, r̂]`.
    pub fn feature_dim(&self) -> usize {
        2 * self.num_frequencies + 1
    }
}

/// The learned dynamics `f̃`, the reward head and the fixed random features of `f̃(s, a)`.
#[derive(Module, Debug)]
pub struct RffDynamics {
    /// `[s̃, a] ↦ Δ`, the standardised change of state.
    pub dynamics: Mlp,
    /// `[s̃, a] ↦ r̂`.
    pub reward: Mlp,
    /// The frequencies `Ω`, `[n, m]`, never trained.
    pub omega: Param<Tensor<2>>,
    /// The standardisation's centre `c`, `[1, n]`, never trained.
    pub center: Param<Tensor<2>>,
    /// Its scale `h`, `[1, n]`, never trained.
    pub scale: Param<Tensor<2>>,
}

/// A fixed (never trained) parameter of `shape` holding `values`.
fn frozen(values: Vec<f32>, shape: [usize; 2], device: &Device) -> Param<Tensor<2>> {
    Param::from_tensor(Tensor::from_data(TensorData::new(values, shape), device))
        .set_require_grad(false)
}

impl RffDynamics {
    /// A model with networks and frequencies drawn from `rng`, standardising by `center` and
    /// `scale` (one value per state component; `scale` positive).
    pub fn new(
        config: &RffDynamicsConfig,
        center: &[f32],
        scale: &[f32],
        rng: &mut impl InitRng,
        device: &Device,
    ) -> Self {
        let (n, m) = (config.state_dim, config.num_frequencies);
        let input = n + config.action_dim;
        let dynamics =
            MlpConfig::new(input, &config.hidden, n, config.activation).init(rng, device);
        let reward = MlpConfig::new(input, &config.hidden, 1, config.activation).init(rng, device);
        let omega: Vec<f32> = standard_normals(rng, n * m)
            .into_iter()
            .map(|e| e / config.bandwidth as f32)
            .collect();
        Self {
            dynamics,
            reward,
            omega: frozen(omega, [n, m], device),
            center: frozen(center.to_vec(), [1, n], device),
            scale: frozen(scale.to_vec(), [1, n], device),
        }
    }

    /// Replaces the standardisation (the same values in the model and its copies).
    pub fn set_standardisation(&mut self, center: &[f32], scale: &[f32]) {
        let device = self.center.val().device();
        let n = center.len();
        self.center = frozen(center.to_vec(), [1, n], &device);
        self.scale = frozen(scale.to_vec(), [1, n], &device);
    }

    /// `s̃ = (s − c) / h`.
    pub fn standardise(&self, states: Tensor<2>) -> Tensor<2> {
        (states - self.center.val()) / self.scale.val()
    }

    /// The predicted standardised next state `f̃(s, a) = s̃ + Δ(s̃, a)`, `[batch, n]`, and the
    /// reward head's input `[s̃, a]`.
    fn predict_with_input(&self, states: Tensor<2>, actions: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let standardised = self.standardise(states);
        let input = Tensor::cat(vec![standardised.clone(), actions], 1);
        (standardised + self.dynamics.forward(input.clone()), input)
    }

    /// The predicted standardised next state `f̃(s, a)`, `[batch, n]`.
    pub fn predict(&self, states: Tensor<2>, actions: Tensor<2>) -> Tensor<2> {
        self.predict_with_input(states, actions).0
    }

    /// The random features `[cos(Ωᵀx), sin(Ωᵀx)]`, `[batch, 2m]`, of standardised states `x`.
    pub fn random_features(&self, x: Tensor<2>) -> Tensor<2> {
        let (sin, cos) = crate::nn::elementwise::sin_cos(x.matmul(self.omega.val()));
        Tensor::cat(vec![cos, sin], 1)
    }

    /// `ψ(s, a) = [φ(f̃(s, a)), r̂(s, a)]`, `[batch, 2m + 1]`.
    pub fn features(&self, states: Tensor<2>, actions: Tensor<2>) -> Tensor<2> {
        let (next, input) = self.predict_with_input(states, actions);
        Tensor::cat(
            vec![self.random_features(next), self.reward.forward(input)],
            1,
        )
    }

    /// The dynamics regression `L_f` and the reward error `L_r` on a batch (`[1]` each).
    pub fn losses(
        &self,
        states: Tensor<2>,
        actions: Tensor<2>,
        next_states: Tensor<2>,
        rewards: Tensor<2>,
    ) -> (Tensor<1>, Tensor<1>) {
        let (predicted, input) = self.predict_with_input(states, actions);
        let target = self.standardise(next_states);
        let dynamics = (predicted - target).square().mean();
        let reward = (self.reward.forward(input) - rewards).square().mean();
        (dynamics, reward)
    }
}

/// Half-widths beyond this are not real bounds (Gymnasium writes `±f32::MAX` for "unbounded").
const MAX_HALF_WIDTH: f32 = 1e4;

/// The standardisation of a Box of bounds `low, high`: the centre and half-width of each
/// bounded component, and `None` for a component without real bounds (infinite, or wider than
/// `2·10⁴`: to be taken from data).
pub fn box_standardisation(low: &[f32], high: &[f32]) -> Vec<Option<(f32, f32)>> {
    low.iter()
        .zip(high)
        .map(|(&lo, &hi)| {
            // In f32: ±f32::MAX bounds overflow to an infinite width, which is refused.
            let half = (hi - lo) / 2.0;
            (half > 0.0 && half <= MAX_HALF_WIDTH).then_some(((lo + hi) / 2.0, half))
        })
        .collect()
}

/// Mean and standard deviation of each column of `rows` (row-major, `n` per row); a column
/// that does not vary (or a single row) gets scale 1, not a division by almost nothing.
pub fn column_moments(rows: &[f32], n: usize) -> (Vec<f32>, Vec<f32>) {
    let count = (rows.len() / n.max(1)).max(1) as f64;
    let mut mean = vec![0.0f64; n];
    for row in rows.chunks_exact(n) {
        for (m, &v) in mean.iter_mut().zip(row) {
            *m += f64::from(v) / count;
        }
    }
    let mut var = vec![0.0f64; n];
    for row in rows.chunks_exact(n) {
        for ((s, &v), m) in var.iter_mut().zip(row).zip(&mean) {
            *s += (f64::from(v) - m).powi(2) / count;
        }
    }
    (
        mean.iter().map(|&m| m as f32).collect(),
        var.iter()
            .map(|&v| {
                if v.sqrt() > 1e-6 {
                    v.sqrt() as f32
                } else {
                    1.0
                }
            })
            .collect(),
    )
}
