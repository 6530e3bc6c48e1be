//! The UCB bonus on learned features: Sherman–Morrison updates against the direct inverse,
//! the bonus against sqrt(φᵀ Σ⁻¹ φ) computed by a solve, refresh and rebuild, bad input.

use cinder::repr::ucb::UcbBonus;
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

/// Solves `A x = b` by Gaussian elimination with partial pivoting (an independent check).
fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Vec<f64> {
    let n = b.len();
    for col in 0..n {
        let pivot = (col..n)
            .max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))
            .unwrap();
        a.swap(col, pivot);
        b.swap(col, pivot);
        let pivot_row = a[col].clone();
        for row in col + 1..n {
            let f = a[row][col] / pivot_row[col];
            for (x, p) in a[row][col..].iter_mut().zip(&pivot_row[col..]) {
                *x -= f * p;
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        x[i] = (b[i] - (i + 1..n).map(|k| a[i][k] * x[k]).sum::<f64>()) / a[i][i];
    }
    x
}

fn features(n: usize, d: usize, seed: u64) -> Vec<f32> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    (0..n * d).map(|_| rng.random_range(-1.0..1.0)).collect()
}

fn direct_bonus(phis: &[f32], d: usize, lambda: f64, alpha: f64, query: &[f32]) -> f64 {
    let mut sigma = vec![vec![0.0; d]; d];
    for (i, row) in sigma.iter_mut().enumerate() {
        row[i] = lambda;
    }
    for phi in phis.chunks(d) {
        for i in 0..d {
            for j in 0..d {
                sigma[i][j] += phi[i] as f64 * phi[j] as f64;
            }
        }
    }
    let q: Vec<f64> = query.iter().map(|&v| v as f64).collect();
    let x = solve(sigma, q.clone());
    alpha * q.iter().zip(&x).map(|(a, b)| a * b).sum::<f64>().sqrt()
}

#[test]
fn sherman_morrison_updates_give_the_direct_bonus() {
    let (d, n, lambda, alpha) = (6, 200, 0.5, 0.3);
    let phis = features(n, d, 1);
    let mut ucb = UcbBonus::new(d, lambda, alpha, 0).unwrap();
    for phi in phis.chunks(d) {
        ucb.add(phi).unwrap();
    }
    for query in features(10, d, 2).chunks(d) {
        let got = ucb.bonus(query).unwrap();
        let expected = direct_bonus(&phis, d, lambda, alpha, query);
        assert!(
            (got - expected).abs() < 1e-9 * (1.0 + expected),
            "{got} vs {expected}"
        );
    }
    // Σ Σ⁻¹ = I.
    let (s, inv) = (ucb.gram(), ucb.inverse());
    for i in 0..d {
        for j in 0..d {
            let v: f64 = (0..d).map(|k| s[i * d + k] * inv[k * d + j]).sum();
            assert!((v - f64::from(i == j)).abs() < 1e-9, "({i},{j}) = {v}");
        }
    }
}

#[test]
fn refresh_and_rebuild_agree_with_the_incremental_inverse() {
    let (d, n) = (5, 120);
    let phis = features(n, d, 3);
    let mut incremental = UcbBonus::new(d, 1.0, 1.0, 0).unwrap();
    let mut refreshed = UcbBonus::new(d, 1.0, 1.0, 7).unwrap();
    for phi in phis.chunks(d) {
        incremental.add(phi).unwrap();
        refreshed.add(phi).unwrap();
    }
    let mut rebuilt = UcbBonus::new(d, 1.0, 1.0, 0).unwrap();
    rebuilt.rebuild(&phis).unwrap();
    for (a, (b, c)) in incremental
        .inverse()
        .iter()
        .zip(refreshed.inverse().iter().zip(rebuilt.inverse()))
    {
        assert!(
            (a - b).abs() < 1e-10 && (a - c).abs() < 1e-10,
            "{a} {b} {c}"
        );
    }
    // Rebuilding from other features forgets the old ones.
    let other = features(50, d, 4);
    rebuilt.rebuild(&other).unwrap();
    let query = &other[..d];
    let expected = direct_bonus(&other, d, 1.0, 1.0, query);
    assert!((rebuilt.bonus(query).unwrap() - expected).abs() < 1e-9);
}

#[test]
fn the_bonus_shrinks_where_data_is_and_not_elsewhere() {
    let mut ucb = UcbBonus::new(2, 1.0, 1.0, 0).unwrap();
    let seen = [1.0f32, 0.0];
    let unseen = [0.0f32, 1.0];
    let before = (ucb.bonus(&seen).unwrap(), ucb.bonus(&unseen).unwrap());
    assert_eq!(before, (1.0, 1.0));
    for _ in 0..99 {
        ucb.add(&seen).unwrap();
    }
    // Σ = diag(100, 1): the bonus of the seen direction is 1/sqrt(100), the other stays 1.
    assert!((ucb.bonus(&seen).unwrap() - 0.1).abs() < 1e-12);
    assert!((ucb.bonus(&unseen).unwrap() - 1.0).abs() < 1e-12);
}

#[test]
fn bad_input_is_an_error() {
    assert!(UcbBonus::new(3, 0.0, 1.0, 0).is_err());
    assert!(UcbBonus::new(3, f64::NAN, 1.0, 0).is_err());
    let mut ucb = UcbBonus::new(3, 1.0, 1.0, 0).unwrap();
    assert!(ucb.add(&[1.0, 2.0]).is_err());
    assert!(ucb.bonus(&[1.0; 4]).is_err());
    assert!(ucb.rebuild(&[1.0; 7]).is_err());
    assert!(ucb.bonuses(&[1.0; 5]).is_err());
}
