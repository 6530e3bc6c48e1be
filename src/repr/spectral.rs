//! SPEDER's spectral objective (Ren et al. 2023, "Spectral Decomposition Representation for
//! Reinforcement Learning").
//!
//! The transition's density ratio is approximated by a rank-`d` factorisation,
//! `T(s' | s, a) / ρ'(s') ≈ φ(s, a)ᵀ μ(s')`, fitted by the least-squares (spectral contrastive)
//! loss, which up to a constant is `E_{ρ×ρ'}[(φᵀμ − T/ρ')²]`:
//!
//! ```text
//!   L(φ, μ) = −2 E_{(s,a,s')}[ φ(s, a)ᵀ μ(s') ]  +  E_{(s,a)∼ρ, s̃'∼ρ'}[ (φ(s, a)ᵀ μ(s̃'))² ]
//! ```
//!
//! with `s̃'` drawn **independently** of `(s, a)`. On a batch of `B` transitions
//! (`Φ = [φ(s_i, a_i)]`, `M = [μ(s'_j)]`, `G = Φ Mᵀ`) the first expectation is the mean of the
//! diagonal and the second the mean of the squared off-diagonal entries, whose pairs are
//! independent:
//!
//! ```text
//!   attract = −(2/B) Σ_i G_ii,      repel = (1/(B(B−1))) Σ_{i≠j} G_ij²
//! ```
//!
//! Not `mean((Φ̃ Mᵀ)(Φ̃ Mᵀ)ᵀ)`, the authors' older code: with `G̃ = Φ̃ Mᵀ` that is
//! `(1/B²) Σ_{i,k} Σ_j G̃_ij G̃_kj = Σ_j (mean_i G̃_ij)²`, i.e. `B · E_{s̃'}[(E_{s,a} φᵀμ(s̃'))²]`:
//! the square of a mean instead of the mean of a square, which features can shrink by making
//! the products cancel in sign instead of small (tested against both). The diagonal
//! is excluded from `repel`: its pairs are not independent.

use burn::tensor::Tensor;

/// The spectral loss on one batch, term by term (each `[1]`).
#[derive(Clone, Debug)]
pub struct SpectralTerms {
    /// `attract + repel`, to minimise.
    pub loss: Tensor<1>,
    /// `−(2/B) Σ_i φ(s_i, a_i)ᵀ μ(s'_i)`.
    pub attract: Tensor<1>,
    /// `(1/(B(B−1))) Σ_{i≠j} (φ(s_i, a_i)ᵀ μ(s'_j))²`.
    pub repel: Tensor<1>,
}

/// The spectral loss for features `Φ` and `M` (`[B, d]` each, `B ≥ 2`).
pub fn spectral_loss(phi: Tensor<2>, mu: Tensor<2>) -> SpectralTerms {
    let b = phi.dims()[0] as f64;
    let diagonal = (phi.clone() * mu.clone()).sum_dim(1); // G_ii, [B, 1]
    let attract = diagonal.clone().mean().mul_scalar(-2.0);
    let g = phi.matmul(mu.transpose());
    let off_diagonal = g.powi_scalar(2).sum() - diagonal.powi_scalar(2).sum();
    let repel = off_diagonal.div_scalar(b * (b - 1.0));
    SpectralTerms {
        loss: attract.clone() + repel.clone(),
        attract,
        repel,
    }
}
