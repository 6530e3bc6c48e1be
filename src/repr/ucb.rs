//! The UCB exploration bonus on learned features, as the representation lecture states it for
//! linear MDPs: with features `φ(s, a) ∈ ℝ^d` of the data seen so far,
//!
//! ```text
//!   Σ      = λ I + Σ_i φ_i φ_iᵀ
//!   b(s,a) = α sqrt(φ(s,a)ᵀ Σ⁻¹ φ(s,a))                  (added to the reward in the TD target)
//! ```
//!
//! `Σ⁻¹` is kept by rank-one Sherman–Morrison updates as features arrive,
//!
//! ```text
//!   Σ⁻¹ ← Σ⁻¹ − (Σ⁻¹ φ)(Σ⁻¹ φ)ᵀ / (1 + φᵀ Σ⁻¹ φ)
//! ```
//!
//! (`O(d²)` each), and rebuilt exactly by a Cholesky solve — from `Σ`, which is kept too, every
//! `refresh` updates so rounding cannot accumulate, or from fresh features of the whole replay
//! ([`UcbBonus::rebuild`]) when the representation has moved since the features were added.

use faer::{Mat, Side};
use serde::{Deserialize, Serialize};

use super::kernel::{KernelError, cholesky_solve};

/// `Σ`, `Σ⁻¹` and the bonus scale (see the [module docs](self)).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UcbBonus {
    dim: usize,
    alpha: f64,
    lambda: f64,
    refresh: u64,
    /// `Σ`, row-major `d × d`.
    gram: Vec<f64>,
    /// `Σ⁻¹`, row-major `d × d`.
    inverse: Vec<f64>,
    updates: u64,
}

impl UcbBonus {
    /// `Σ = λ I` for `dim`-dimensional features; the bonus is `alpha · sqrt(φᵀ Σ⁻¹ φ)`, and `Σ⁻¹`
    /// is recomputed exactly every `refresh` rank-one updates (0: never). `λ` must be positive.
    pub fn new(dim: usize, lambda: f64, alpha: f64, refresh: u64) -> Result<Self, KernelError> {
        if !(lambda > 0.0 && lambda.is_finite()) {
            return Err(KernelError::Regulariser {
                name: "lambda",
                value: lambda,
            });
        }
        Ok(Self::identity(dim, lambda, alpha, refresh))
    }

    fn identity(dim: usize, lambda: f64, alpha: f64, refresh: u64) -> Self {
        let mut gram = vec![0.0; dim * dim];
        let mut inverse = vec![0.0; dim * dim];
        for i in 0..dim {
            gram[i * dim + i] = lambda;
            inverse[i * dim + i] = 1.0 / lambda;
        }
        Self {
            dim,
            alpha,
            lambda,
            refresh,
            gram,
            inverse,
            updates: 0,
        }
    }

    /// Feature dimension `d`.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// `Σ⁻¹`, row-major.
    pub fn inverse(&self) -> &[f64] {
        &self.inverse
    }

    /// `Σ`, row-major.
    pub fn gram(&self) -> &[f64] {
        &self.gram
    }

    /// `Σ⁻¹ φ`.
    fn inverse_times(&self, phi: &[f64]) -> Vec<f64> {
        self.inverse
            .chunks_exact(self.dim)
            .map(|row| row.iter().zip(phi).map(|(a, b)| a * b).sum())
            .collect()
    }

    /// Adds one feature vector: `Σ += φφᵀ`, `Σ⁻¹` by Sherman–Morrison (or exactly, when a
    /// refresh is due).
    pub fn add(&mut self, phi: &[f32]) -> Result<(), KernelError> {
        self.check(phi.len(), "UCB feature")?;
        let phi: Vec<f64> = phi.iter().map(|&v| f64::from(v)).collect();
        let d = self.dim;
        for i in 0..d {
            for j in 0..d {
                self.gram[i * d + j] += phi[i] * phi[j];
            }
        }
        self.updates += 1;
        if self.refresh > 0 && self.updates.is_multiple_of(self.refresh) {
            return self.invert();
        }
        let u = self.inverse_times(&phi);
        let denominator = 1.0 + phi.iter().zip(&u).map(|(a, b)| a * b).sum::<f64>();
        for i in 0..d {
            for j in 0..d {
                self.inverse[i * d + j] -= u[i] * u[j] / denominator;
            }
        }
        Ok(())
    }

    /// Replaces `Σ` by `λ I + Σ_i φ_iφ_iᵀ` over `features` (row-major, `d` per row) and
    /// inverts it exactly: for when the representation has changed since the features were
    /// added.
    pub fn rebuild(&mut self, features: &[f32]) -> Result<(), KernelError> {
        let d = self.dim;
        if d > 0 && !features.len().is_multiple_of(d) {
            return Err(KernelError::Shape {
                what: "UCB features (a multiple of the dimension)",
                expected: features.len().div_ceil(d) * d,
                got: features.len(),
            });
        }
        *self = Self {
            updates: self.updates,
            ..Self::identity(d, self.lambda, self.alpha, self.refresh)
        };
        // Σ_i φ_iφ_iᵀ = Φᵀ Φ, one matrix product per block of rows.
        for block in features.chunks(d * 4096) {
            let rows = block.len() / d;
            let phi = Mat::from_fn(rows, d, |i, j| f64::from(block[i * d + j]));
            let outer = phi.transpose() * &phi;
            for i in 0..d {
                for j in 0..d {
                    self.gram[i * d + j] += outer[(i, j)];
                }
            }
        }
        self.invert()
    }

    fn check(&self, got: usize, what: &'static str) -> Result<(), KernelError> {
        if got != self.dim {
            return Err(KernelError::Shape {
                what,
                expected: self.dim,
                got,
            });
        }
        Ok(())
    }

    /// `Σ⁻¹` from `Σ` by a Cholesky solve.
    fn invert(&mut self) -> Result<(), KernelError> {
        let d = self.dim;
        let gram = Mat::from_fn(d, d, |i, j| self.gram[i * d + j]);
        let identity = Mat::<f64>::identity(d, d);
        let inverse = cholesky_solve(gram.as_ref(), identity.as_ref())?;
        self.inverse = (0..d * d).map(|k| inverse[(k / d, k % d)]).collect();
        Ok(())
    }

    /// A draw `ξ ~ N(0, Σ⁻¹)` from standard normals `g` (`d` of them): `ξ` solves `Lᵀ ξ = g`
    /// with `Σ = L Lᵀ` (Cholesky of `Σ` itself, not of the incrementally updated inverse), so
    /// its covariance is `L⁻ᵀ L⁻¹ = Σ⁻¹` — the posterior spread of linear weights fitted on
    /// these features, for Thompson sampling.
    pub fn posterior_draw(&self, normals: &[f64]) -> Result<Vec<f64>, KernelError> {
        self.check(normals.len(), "standard normals")?;
        let d = self.dim;
        let gram = Mat::from_fn(d, d, |i, j| self.gram[i * d + j]);
        let llt = gram
            .llt(Side::Lower)
            .map_err(|_| KernelError::NotPositiveDefinite { what: "Σ" })?;
        let lower = llt.L();
        // Back substitution: row i of Lᵀ ξ = g is Σ_{j ≥ i} L[j, i] ξ_j = g_i.
        let mut xi = vec![0.0; d];
        for i in (0..d).rev() {
            let tail: f64 = (i + 1..d).map(|j| lower[(j, i)] * xi[j]).sum();
            xi[i] = (normals[i] - tail) / lower[(i, i)];
        }
        Ok(xi)
    }

    /// The bonus `α sqrt(φᵀ Σ⁻¹ φ)` of one feature vector.
    pub fn bonus(&self, phi: &[f32]) -> Result<f64, KernelError> {
        self.check(phi.len(), "UCB feature")?;
        let phi: Vec<f64> = phi.iter().map(|&v| f64::from(v)).collect();
        let u = self.inverse_times(&phi);
        let quadratic: f64 = phi.iter().zip(&u).map(|(a, b)| a * b).sum();
        // Σ⁻¹ is positive definite; rounding can only make a tiny quadratic form negative.
        Ok(self.alpha * quadratic.max(0.0).sqrt())
    }

    /// The bonus of each row of `features` (row-major, `d` per row): one matrix product
    /// `Φ Σ⁻¹` for the whole batch, then each row's dot product with its `φ`.
    pub fn bonuses(&self, features: &[f32]) -> Result<Vec<f64>, KernelError> {
        let d = self.dim;
        if d == 0 || !features.len().is_multiple_of(d) {
            return features
                .chunks(d.max(1))
                .map(|phi| self.bonus(phi))
                .collect();
        }
        let rows = features.len() / d;
        let phi = Mat::from_fn(rows, d, |i, j| f64::from(features[i * d + j]));
        let inverse = Mat::from_fn(d, d, |i, j| self.inverse[i * d + j]);
        let product = &phi * &inverse;
        Ok((0..rows)
            .map(|i| {
                let quadratic: f64 = (0..d).map(|j| product[(i, j)] * phi[(i, j)]).sum();
                self.alpha * quadratic.max(0.0).sqrt()
            })
            .collect())
    }
}
