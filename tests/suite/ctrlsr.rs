//! CTRL-SR: the InfoNCE loss against the cross-entropy over the logits matrix computed by hand,
//! the EMA features that follow the online ones, update isolation, checkpoints and determinism.

use crate::common::{bilinear, t2};
use cinder::agent::ctrlsr::InfoNce;
use cinder::agent::speder::Spectral;
use cinder::config::Backend;
use cinder::repr::contrastive::{info_nce, logits};

/// φ(s_i, a_i) and μ(s'_j) of a hand-made batch of B = 3, d = 2.
const PHI: [[f64; 2]; 3] = [[1.0, 0.5], [-0.3, 2.0], [0.8, -1.2]];
const MU: [[f64; 2]; 3] = [[0.7, -0.1], [1.5, 0.4], [-0.2, -0.9]];

fn flat(m: &[[f64; 2]; 3]) -> Vec<f32> {
    m.iter().flatten().map(|&v| v as f32).collect()
}

#[test]
fn info_nce_is_the_cross_entropy_over_the_logits_matrix() {
    let device = Backend::Flex.device().autodiff();
    // By hand: L_ij = φ_i · μ_j, loss = mean_i −log softmax_j(L_i·)[i].
    let l: Vec<Vec<f64>> = PHI
        .iter()
        .map(|p| MU.iter().map(|m| p[0] * m[0] + p[1] * m[1]).collect())
        .collect();
    let expected = (0..3)
        .map(|i| {
            let z: f64 = l[i].iter().map(|v| v.exp()).sum();
            -(l[i][i].exp() / z).ln()
        })
        .sum::<f64>()
        / 3.0;
    let (phi, mu) = (t2(&flat(&PHI), 2, &device), t2(&flat(&MU), 2, &device));
    let got = logits(phi.clone(), mu.clone())
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    for (g, e) in got.iter().zip(l.iter().flatten()) {
        assert!((*g as f64 - e).abs() < 1e-6, "logit {g} != {e}");
    }
    let loss = info_nce(phi.clone(), mu.clone()).into_scalar::<f32>() as f64;
    assert!((loss - expected).abs() < 1e-5, "{loss} != {expected}");

    // Large logits do not overflow (the row maximum is subtracted): scaling φ by 100 gives
    // 100·L, whose cross-entropy is computed in f64 the same way.
    let big = info_nce(phi.clone().mul_scalar(100.0), mu.clone()).into_scalar::<f32>() as f64;
    let expected_big = (0..3)
        .map(|i| {
            let m = l[i].iter().cloned().fold(f64::MIN, f64::max) * 100.0;
            let z: f64 = l[i].iter().map(|v| (100.0 * v - m).exp()).sum();
            m + z.ln() - 100.0 * l[i][i]
        })
        .sum::<f64>()
        / 3.0;
    assert!(big.is_finite() && (big - expected_big).abs() < 1e-3 * expected_big.abs().max(1.0));

    // The gradient with respect to φ_i is Σ_j (softmax_ij − δ_ij) μ_j / B.
    let phi = phi.require_grad();
    let grads = info_nce(phi.clone(), mu).backward();
    let g = phi
        .grad(&grads)
        .unwrap()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    for i in 0..3 {
        let z: f64 = l[i].iter().map(|v| v.exp()).sum();
        for k in 0..2 {
            let e: f64 = (0..3)
                .map(|j| (l[i][j].exp() / z - if i == j { 1.0 } else { 0.0 }) * MU[j][k])
                .sum::<f64>()
                / 3.0;
            assert!((g[i * 2 + k] as f64 - e).abs() < 1e-5, "∂/∂φ[{i}][{k}]");
        }
    }
}

#[test]
fn the_ema_features_follow_the_online_ones() {
    bilinear::ema_features_follow_the_online_ones::<InfoNce>(&Backend::Flex.device());
}

#[test]
fn representation_steps_leave_the_critics_alone_and_td3_steps_leave_phi_alone() {
    bilinear::steps_are_isolated::<InfoNce>(&Backend::Flex.device());
}

#[test]
fn checkpoints_round_trip_and_seeds_repeat() {
    bilinear::round_trips_and_repeats::<InfoNce, Spectral>(&Backend::Flex.device());
}

#[test]
fn the_shipped_model_swings_up_the_pendulum() {
    bilinear::shipped_model_swings_up_the_pendulum::<InfoNce>();
}

#[test]
fn ctrlsr_ucb_bonus_is_the_closed_form() {
    bilinear::ucb_bonus_is_the_closed_form::<InfoNce>(&Backend::Flex.device());
}
