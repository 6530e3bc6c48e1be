//! SPEDER: both terms of the spectral loss against hand computation on a hand-made batch (the
//! second over independent off-diagonal pairs, not the authors' mean((ΦMᵀ)(ΦMᵀ)ᵀ)), the EMA
//! features that follow the online ones, update isolation, checkpoints and determinism.

use crate::common::{bilinear, t2};
use cinder::agent::ctrlsr::InfoNce;
use cinder::agent::speder::Spectral;
use cinder::config::Backend;
use cinder::repr::spectral::spectral_loss;

/// φ(s_i, a_i) and μ(s'_j) of a hand-made batch of B = 4, d = 2.
const PHI: [[f64; 2]; 4] = [[1.0, 0.5], [-0.3, 2.0], [0.8, -1.2], [0.1, 0.4]];
const MU: [[f64; 2]; 4] = [[0.7, -0.1], [1.5, 0.4], [-0.2, -0.9], [0.6, 1.1]];

fn flat(m: &[[f64; 2]; 4]) -> Vec<f32> {
    m.iter().flatten().map(|&v| v as f32).collect()
}

fn dot(a: &[f64; 2], b: &[f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

#[test]
fn both_terms_equal_their_formulas_on_a_hand_made_batch() {
    let device = Backend::Flex.device().autodiff();
    let b = 4.0;
    // −2 E[φ(s,a)ᵀμ(s')]: the matched pairs.
    let attract = -2.0 * (0..4).map(|i| dot(&PHI[i], &MU[i])).sum::<f64>() / b;
    // E[(φ(s,a)ᵀμ(s̃'))²] over the 12 independent pairs i ≠ j.
    let mut repel = 0.0;
    for (i, phi) in PHI.iter().enumerate() {
        for (j, mu) in MU.iter().enumerate() {
            if i != j {
                repel += dot(phi, mu).powi(2);
            }
        }
    }
    repel /= b * (b - 1.0);
    let terms = spectral_loss(t2(&flat(&PHI), 2, &device), t2(&flat(&MU), 2, &device));
    let got = |t: burn::tensor::Tensor<1>| t.into_scalar::<f32>() as f64;
    let (a, r, l) = (got(terms.attract), got(terms.repel), got(terms.loss));
    assert!((a - attract).abs() < 1e-5, "attract {a} != {attract}");
    assert!((r - repel).abs() < 1e-5, "repel {r} != {repel}");
    assert!((l - (attract + repel)).abs() < 1e-5);

    // The authors' older second term, mean((ΦMᵀ)(ΦMᵀ)ᵀ) = Σ_j (mean_i G_ij)², is a different
    // number on this batch (and the square of a mean, not the mean of a square).
    let g = |i: usize, j: usize| dot(&PHI[i], &MU[j]);
    let mut buggy = 0.0;
    for i in 0..4 {
        for k in 0..4 {
            buggy += (0..4).map(|j| g(i, j) * g(k, j)).sum::<f64>();
        }
    }
    buggy /= b * b;
    let square_of_mean: f64 = (0..4)
        .map(|j| ((0..4).map(|i| g(i, j)).sum::<f64>() / b).powi(2))
        .sum();
    assert!((buggy - square_of_mean).abs() < 1e-9);
    assert!((buggy - repel).abs() > 0.1, "{buggy} vs {repel}");
    // Including the diagonal (dependent pairs) would also differ.
    let with_diagonal: f64 = (0..4)
        .flat_map(|i| (0..4).map(move |j| g(i, j).powi(2)))
        .sum::<f64>()
        / (b * b);
    assert!((with_diagonal - repel).abs() > 1e-3);
}

#[test]
fn the_spectral_gradient_is_the_formulas() {
    // ∂L/∂φ_i = −(2/B) μ_i + (2/(B(B−1))) Σ_{j≠i} (φ_iᵀμ_j) μ_j.
    let device = Backend::Flex.device().autodiff();
    let phi = t2(&flat(&PHI), 2, &device).require_grad();
    let grads = spectral_loss(phi.clone(), t2(&flat(&MU), 2, &device))
        .loss
        .backward();
    let got = phi
        .grad(&grads)
        .unwrap()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    let b = 4.0;
    for i in 0..4 {
        for k in 0..2 {
            let mut e = -2.0 / b * MU[i][k];
            for j in (0..4).filter(|&j| j != i) {
                e += 2.0 / (b * (b - 1.0)) * dot(&PHI[i], &MU[j]) * MU[j][k];
            }
            assert!((got[i * 2 + k] as f64 - e).abs() < 1e-5, "∂/∂φ[{i}][{k}]");
        }
    }
}

#[test]
fn the_ema_features_follow_the_online_ones() {
    bilinear::ema_features_follow_the_online_ones::<Spectral>(&Backend::Flex.device());
}

#[test]
fn representation_steps_leave_the_critics_alone_and_td3_steps_leave_phi_alone() {
    bilinear::steps_are_isolated::<Spectral>(&Backend::Flex.device());
}

#[test]
fn checkpoints_round_trip_and_seeds_repeat() {
    bilinear::round_trips_and_repeats::<Spectral, InfoNce>(&Backend::Flex.device());
}

#[test]
fn the_shipped_model_swings_up_the_pendulum() {
    bilinear::shipped_model_swings_up_the_pendulum::<Spectral>();
}

/// The shipped MountainCarContinuous-v0 model (UCB bonus α 1; 94.5 ± 0.4 on 20 episodes in
/// models/README.md) still reaches the flag, and its config records the bonus.
#[test]
fn the_shipped_bonus_model_reaches_the_mountain_car_flag() {
    use cinder::agent::actor_critic::bilinear::BilinearTd3;
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models/speder-MountainCarContinuous-v0.safetensors");
    let mut agent = BilinearTd3::<Spectral>::load(&path, &Backend::Flex.device()).unwrap();
    assert_eq!(agent.config().ucb.alpha, 1.0);
    let mut env = cinder::env::make("MountainCarContinuous-v0").unwrap();
    let result = cinder::train::evaluate(&mut agent, env.as_mut(), 5, 0, true).unwrap();
    assert!(result.mean >= 90.0, "{}", result.mean);
}
