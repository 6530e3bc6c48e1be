//! CTRL-SR's contrastive objective (Zhang et al. 2022, "Making Linear MDPs Practical via
//! Contrastive Representation Learning").
//!
//! With the features `φ(s, a)`, `μ(s')` of [`bilinear`](super::bilinear), a batch of `B`
//! transitions gives the logits matrix `L_ij = φ(s_i, a_i)ᵀ μ(s'_j)`: the diagonal pairs are
//! drawn from the transition, the off-diagonal ones `s'_j` (another row's next state) from the
//! marginal of next states, independently of `(s_i, a_i)`. InfoNCE with in-batch negatives is
//! the cross-entropy of picking the true next state among the `B`:
//!
//! ```text
//!   L_NCE(φ, μ) = −(1/B) Σ_i log( exp(L_ii) / Σ_j exp(L_ij) )
//!               =  (1/B) Σ_i [ logsumexp_j L_ij − L_ii ]
//! ```
//!
//! Its minimiser satisfies `φ(s, a)ᵀμ(s') = log(T(s' | s, a) / ρ'(s')) + c(s, a)`, i.e.
//! `exp(φᵀμ) ∝ T/ρ'` for each `(s, a)` — a log-linear model, not the linear `T = φᵀμ` of
//! [`bilinear`](super::bilinear) (the lecture's "NCE approaches MLE"). The log-sum-exp is computed after subtracting each
//! row's maximum.

use burn::tensor::Tensor;

/// The logits matrix `L = Φ Mᵀ`, `[B, B]`, for features `Φ = [φ(s_i, a_i)]` and `M = [μ(s'_j)]`
/// (`[B, d]` each).
pub fn logits(phi: Tensor<2>, mu: Tensor<2>) -> Tensor<2> {
    phi.matmul(mu.transpose())
}

/// The InfoNCE loss `(1/B) Σ_i [logsumexp_j L_ij − L_ii]` with `L = Φ Mᵀ` (`[1]`).
pub fn info_nce(phi: Tensor<2>, mu: Tensor<2>) -> Tensor<1> {
    let positives = (phi.clone() * mu.clone()).sum_dim(1); // L_ii, [B, 1]
    let l = logits(phi, mu);
    let max = l.clone().max_dim(1).detach(); // [B, 1]
    let lse = (l - max.clone()).exp().sum_dim(1).log() + max;
    (lse - positives).mean()
}
