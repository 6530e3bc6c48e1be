//! TD targets and the critics' regression.

use burn::tensor::Tensor;

use crate::nn::{TdLoss, td_loss};

/// The elementwise minimum `min_i Q_i` of the critics' values (`[batch, 1]` each).
pub fn min_q(q: Vec<Tensor<2>>) -> Tensor<2> {
    q.into_iter()
        .reduce(|a, b| a.min_pair(b))
        .expect("at least one critic")
}

/// The critic target `y = r + γ (1 − d) min_i Q_i⁻(x', a')` from each target critic's values at
/// `a'` (`[batch, 1]` each); `d` is 1 only for terminated transitions.
pub fn critic_target(
    rewards: Tensor<2>,
    terminated: Tensor<2>,
    next_q: Vec<Tensor<2>>,
    gamma: f64,
) -> Tensor<2> {
    let not_done = terminated.neg().add_scalar(1.0);
    rewards + min_q(next_q) * not_done.mul_scalar(gamma)
}

/// TD3's smoothed target action `a' = clip(μ_ω⁻(x') + clip(ε, −c, c), −1, 1)` given the noise
/// draws `ε` (zeros for DDPG).
pub fn smoothed_target_action(
    target_action: Tensor<2>,
    noise: Tensor<2>,
    noise_clip: f64,
) -> Tensor<2> {
    (target_action + noise.clamp(-noise_clip, noise_clip)).clamp(-1.0, 1.0)
}

/// The critics' regression loss `Σ_i mean (Q_i − y)²`.
pub fn critic_regression_loss(q: Vec<Tensor<2>>, y: &Tensor<2>) -> Tensor<1> {
    q.into_iter()
        .map(|q| (q - y.clone()).powi_scalar(2).mean())
        .reduce(|a, b| a + b)
        .expect("at least one critic")
}

/// [`critic_regression_loss`] with the elementwise loss `ℓ` of choice: `Σ_i mean ℓ(Q_i − y)`,
/// the square (the same numbers as `critic_regression_loss`) or Huber's with δ = 1 (which
/// bounds the gradient a large TD error sends into a shared representation).
pub fn critic_td_loss(q: Vec<Tensor<2>>, y: &Tensor<2>, loss: TdLoss) -> Tensor<1> {
    match loss {
        TdLoss::Mse => critic_regression_loss(q, y),
        TdLoss::Huber => q
            .into_iter()
            .map(|q| td_loss(q - y.clone(), TdLoss::Huber))
            .reduce(|a, b| a + b)
            .expect("at least one critic"),
    }
}
