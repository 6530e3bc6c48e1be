//! CTRL-SR (Zhang et al. 2022, "Making Linear MDPs Practical via Contrastive Representation
//! Learning"): TD3 on features `φ(s, a)` of the linear-MDP factorisation
//! `T(s' | s, a) = φ(s, a)ᵀ μ(s')`, learned by the contrastive InfoNCE objective of
//! [`repr::contrastive`](crate::repr::contrastive) with in-batch negatives:
//!
//! ```text
//!   L_ij = φ(s_i, a_i)ᵀ μ(s'_j)                                   (B × B logits)
//!   L_CTRL = (1/B) Σ_i [ logsumexp_j L_ij − L_ii ]  +  c_r · mean (φ(s_i, a_i)ᵀθ_r − r_i)²
//! ```
//!
//! so that `φᵀμ` learns `log T(s' | s, a) / ρ'(s')` up to a term in `(s, a)` (a log-linear model:
//! `Q` is not linear in `φ` in general), and the reward stays in the span of `φ`. The critics
//! `Q_i = w_i([sin, cos](W_i LayerNorm(φ̄)))` read an **EMA copy** `φ̄ ← (1 − τ_φ) φ̄ + τ_φ φ` of
//! the features (`tests/suite/ctrlsr.rs` checks it moves by exactly that formula). This deviates from
//! the authors' code (haotiansun14/rl-rep, `agent/ctrlsac/ctrlsac_agent.py`), whose critics and
//! actor read a copy of the current `φ` reloaded at every update (lines 343–346); their EMA copy
//! is updated but never read. TD3 on top, as
//! [`actor_critic::bilinear`](super::actor_critic::bilinear) describes; no critic gradient
//! reaches `φ`.

use burn::tensor::Tensor;

use super::actor_critic::bilinear::{BilinearObjective, BilinearTd3};
use crate::repr::contrastive::info_nce;

pub use super::actor_critic::bilinear::BilinearConfig as CtrlSrConfig;

/// The InfoNCE objective with in-batch negatives.
#[derive(Clone, Copy, Debug, Default)]
pub struct InfoNce;

impl BilinearObjective for InfoNce {
    const ID: &'static str = "ctrlsr";
    const LOSS: &'static str = "nce";

    fn loss(phi: Tensor<2>, mu: Tensor<2>) -> Tensor<1> {
        info_nce(phi, mu)
    }
}

/// A CTRL-SR agent: `CtrlSr::new(CtrlSr::preset("Pendulum-v1")?, &env, &device)`.
pub type CtrlSr = BilinearTd3<InfoNce>;
