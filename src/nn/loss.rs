//! The TD losses `ℓ` of value regression (DQN, μLV-Rep's critics).

use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

/// The TD loss `ℓ`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TdLoss {
    /// Huber loss with δ = 1 (PyTorch's `smooth_l1_loss`, SB3's default).
    #[default]
    Huber,
    /// Squared error.
    Mse,
}

/// The elementwise TD loss `ℓ(x)`; Huber written as `½q² + δ(|x| − q)`, `q = min(|x|, δ)`,
/// which equals `½x²` for `|x| ≤ δ` and `δ(|x| − ½δ)` beyond, with the same gradient.
pub fn td_loss(error: Tensor<2>, loss: TdLoss) -> Tensor<1> {
    match loss {
        TdLoss::Mse => error.powi_scalar(2).mean(),
        TdLoss::Huber => {
            let abs = error.abs();
            let quad = abs.clone().clamp_max(1.0);
            (quad.clone().powi_scalar(2).mul_scalar(0.5) + (abs - quad)).mean()
        }
    }
}
