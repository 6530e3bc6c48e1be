//! SPEDER (Ren et al. 2023, "Spectral Decomposition Representation for Reinforcement
//! Learning"): TD3 on features `φ(s, a)` of the spectral decomposition
//! `T(s' | s, a) / ρ'(s') ≈ φ(s, a)ᵀ μ(s')`, learned by the spectral contrastive loss of
//! [`repr::spectral`](crate::repr::spectral):
//!
//! ```text
//!   L_SPEDER = −2 E_{(s,a,s')}[φ(s, a)ᵀμ(s')] + E_{(s,a)∼ρ, s̃'∼ρ'}[(φ(s, a)ᵀμ(s̃'))²]
//!              + c_r · mean (φ(s, a)ᵀθ_r − r)²
//!   on a batch, G = Φ Mᵀ:   −(2/B) Σ_i G_ii  +  (1/(B(B−1))) Σ_{i≠j} G_ij²
//! ```
//!
//! The second expectation is over **independent** pairs: the off-diagonal entries of the batch,
//! divided by `B(B−1)` — not `mean((Φ̃ Mᵀ)(Φ̃ Mᵀ)ᵀ)` as in the authors' older code (the square of a
//! mean, see [`repr::spectral`](crate::repr::spectral)); `tests/suite/speder.rs` checks both terms on a
//! hand-made batch. The critics read an EMA copy `φ̄` of the features and TD3 runs on top, as
//! [`actor_critic::bilinear`](super::actor_critic::bilinear) describes; no critic gradient
//! reaches `φ`.

use burn::tensor::Tensor;

use super::actor_critic::bilinear::{BilinearObjective, BilinearTd3};
use crate::repr::spectral::spectral_loss;

pub use super::actor_critic::bilinear::BilinearConfig as SpederConfig;

/// The spectral contrastive objective over in-batch off-diagonal pairs.
#[derive(Clone, Copy, Debug, Default)]
pub struct Spectral;

impl BilinearObjective for Spectral {
    const ID: &'static str = "speder";
    const LOSS: &'static str = "spectral";

    fn loss(phi: Tensor<2>, mu: Tensor<2>) -> Tensor<1> {
        spectral_loss(phi, mu).loss
    }
}

/// A SPEDER agent: `Speder::new(Speder::preset("Pendulum-v1")?, &env, &device)`.
pub type Speder = BilinearTd3<Spectral>;
