//! Wall-clock and memory of one POWR refit (Gaussian-kernel world model fit + one closed-form q)
//! against the number of transitions n and Nyström landmarks m, on MountainCar-like data.
//!
//! `cargo run --release --example powr_refit_cost [n,n,...] [m,m,...]`
//!
//! Peak resident memory is read from `/proc/self/status` (VmHWM) after each size, so the sizes
//! run from small to large.

use std::time::Instant;

use cinder::repr::kernel::{FitConfig, Kernel, Landmarks, TransitionSet, WorldModel};
use faer::Mat;
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

fn list(arg: Option<String>, default: &[usize]) -> Vec<usize> {
    arg.map(|s| s.split(',').map(|v| v.parse().expect("a number")).collect())
        .unwrap_or_else(|| default.to_vec())
}

fn main() -> cinder::Result<()> {
    let mut args = std::env::args().skip(1);
    let ns = list(args.next(), &[2_000, 5_000, 10_000]);
    let ms = list(args.next(), &[500, 1_000, 2_000]);
    let kernel = Kernel::gaussian(vec![0.1, 0.01])?;
    let fit = FitConfig {
        lambda: 1e-6,
        jitter: 1e-6,
        eigen_cap: 1_000,
    };
    println!("| n | m | fit (s) | one q (s) | peak RSS (MiB) |");
    println!("|---|---|---|---|---|");
    for &n in &ns {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
        let mut data = TransitionSet::new(2);
        for _ in 0..n {
            let x = [rng.random_range(-1.2..0.6), rng.random_range(-0.07..0.07)];
            let a = rng.random_range(0..3usize);
            let v =
                (x[1] + (a as f64 - 1.0) * 0.001 - 0.0025 * (3.0 * x[0]).cos()).clamp(-0.07, 0.07);
            let x2 = [(x[0] + v).clamp(-1.2, 0.6), v];
            data.add(&x, a, &x2, -1.0)?;
        }
        for &m in &ms {
            if m > data.distinct_pairs() {
                continue;
            }
            let rows: Vec<usize> = (0..m).map(|p| data.pair_row(p)).collect();
            let landmarks = Landmarks::from_rows(&data, &rows);
            let start = Instant::now();
            let model = WorldModel::fit(&data, landmarks, &kernel, 3, &fit)?;
            let t_fit = start.elapsed().as_secs_f64();
            let pi = Mat::from_fn(data.rows(), 3, |_, _| 1.0 / 3.0);
            let start = Instant::now();
            let c = model.q_coefficients(pi.as_ref(), 0.99)?;
            let t_q = start.elapsed().as_secs_f64();
            assert!(c.iter().all(|v| v.is_finite()));
            println!(
                "| {n} | {m} | {t_fit:.2} | {t_q:.2} | {} |",
                peak_rss_mib().map_or("?".into(), |v| format!("{v:.0}"))
            );
        }
    }
    Ok(())
}
