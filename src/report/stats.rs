//! Aggregate statistics over runs, as Agarwal et al. (2021), "Deep Reinforcement Learning at
//! the Edge of the Statistical Precipice", define them and their `rliable` library computes
//! them (`tests/python/test_report_rliable.py` checks these against it).
//!
//! Scores come as one vector of run scores per task (`tasks[t][r]`: run `r` on task `t`; tasks
//! may have different numbers of runs, where `rliable` needs a rectangle).
//!
//! ```text
//!   IQM(x)         = mean of x sorted with ⌊n/4⌋ values cut from each end   (scipy's trim_mean(x, 0.25))
//!   stratified     : each resample draws, for every task on its own, as many runs as it has,
//!   bootstrap        uniformly with replacement; the statistic of the pooled draw is one
//!                    bootstrap value; the CI is the (α/2, 1 − α/2) percentiles of `reps` of them
//!   P(X > Y)       = mean over tasks t of  (1/(n m)) Σ_i Σ_j [x_ti > y_tj] + ½ [x_ti = y_tj]
//!                    (the Mann-Whitney U statistic over n m; rliable's probability_of_improvement)
//! ```

use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

/// The arithmetic mean (NaN for no values).
pub fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len() as f64
}

/// The median (the mean of the two middle values for an even count; NaN for no values).
/// Applied to the pooled runs: rliable's `aggregate_median` is instead the median over tasks of
/// each task's mean, which for one task is the mean.
pub fn median(values: &[f64]) -> f64 {
    let sorted = sorted(values);
    let n = sorted.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => sorted[n / 2],
        _ => 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]),
    }
}

/// The interquartile mean: the mean after cutting `⌊n/4⌋` values from each end of the sorted
/// values (scipy's `trim_mean(x, 0.25)`, which rliable's `aggregate_iqm` calls). With fewer
/// than four values nothing is cut and it is the mean.
pub fn iqm(values: &[f64]) -> f64 {
    let sorted = sorted(values);
    let cut = sorted.len() / 4;
    mean(&sorted[cut..sorted.len() - cut])
}

fn sorted(values: &[f64]) -> Vec<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    v
}

/// The `q`-quantile (0 ≤ q ≤ 1) of sorted values, interpolated linearly between order
/// statistics (numpy's default `percentile`).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let position = q * (sorted.len() - 1) as f64;
    let (low, high) = (position.floor() as usize, position.ceil() as usize);
    sorted[low] + (position - low as f64) * (sorted[high] - sorted[low])
}

/// The pooled scores of every task.
pub fn pooled(tasks: &[Vec<f64>]) -> Vec<f64> {
    tasks.iter().flatten().copied().collect()
}

/// One stratified resample: each task's runs drawn with replacement, as many as it has, task
/// by task in order.
fn resample(tasks: &[Vec<f64>], rng: &mut Xoshiro256PlusPlus) -> Vec<Vec<f64>> {
    tasks
        .iter()
        .map(|runs| {
            (0..runs.len())
                .map(|_| runs[rng.random_range(0..runs.len())])
                .collect()
        })
        .collect()
}

/// The `(α/2, 1 − α/2)` percentiles of bootstrap values, `α = 1 − confidence`.
fn percentile_interval(mut values: Vec<f64>, confidence: f64) -> (f64, f64) {
    values.sort_by(f64::total_cmp);
    let tail = (1.0 - confidence) / 2.0;
    (quantile(&values, tail), quantile(&values, 1.0 - tail))
}

/// The percentile confidence interval (`confidence`, e.g. 0.95) of `statistic` over the pooled
/// scores, from `reps` stratified bootstrap resamples drawn from a stream seeded with `seed`.
pub fn stratified_bootstrap_ci(
    tasks: &[Vec<f64>],
    statistic: fn(&[f64]) -> f64,
    reps: usize,
    confidence: f64,
    seed: u64,
) -> (f64, f64) {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let values = (0..reps)
        .map(|_| statistic(&pooled(&resample(tasks, &mut rng))))
        .collect();
    percentile_interval(values, confidence)
}

/// `P(X > Y)`: the probability that a run of `x` scores above a run of `y` on a task drawn
/// uniformly from their common tasks (`x[t]` and `y[t]` are the same task's runs), ties
/// counting one half.
pub fn probability_of_improvement(x: &[Vec<f64>], y: &[Vec<f64>]) -> f64 {
    let per_task: Vec<f64> = x
        .iter()
        .zip(y)
        .map(|(xs, ys)| {
            let wins: f64 = xs
                .iter()
                .flat_map(|a| ys.iter().map(move |b| a.total_cmp(b)))
                .map(|order| match order {
                    std::cmp::Ordering::Greater => 1.0,
                    std::cmp::Ordering::Equal => 0.5,
                    std::cmp::Ordering::Less => 0.0,
                })
                .sum();
            wins / (xs.len() * ys.len()) as f64
        })
        .collect();
    mean(&per_task)
}

/// The percentile confidence interval of [`probability_of_improvement`] from `reps` resamples
/// that redraw the runs of `x` and of `y` within each task (rliable's two-sample stratified
/// bootstrap).
pub fn improvement_ci(
    x: &[Vec<f64>],
    y: &[Vec<f64>],
    reps: usize,
    confidence: f64,
    seed: u64,
) -> (f64, f64) {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let values = (0..reps)
        .map(|_| {
            let (xs, ys) = (resample(x, &mut rng), resample(y, &mut rng));
            probability_of_improvement(&xs, &ys)
        })
        .collect();
    percentile_interval(values, confidence)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ties_count_one_half_in_the_probability_of_improvement() {
        // (1,2) < , (1,3) < , (2,2) = , (2,3) <  on task 1; every pair > on task 2.
        let x = [vec![1.0, 2.0], vec![5.0]];
        let y = [vec![2.0, 3.0], vec![4.0, 0.0]];
        assert_eq!(probability_of_improvement(&x, &y), (0.5 / 4.0 + 1.0) / 2.0);
    }

    #[test]
    fn the_bootstrap_resamples_within_each_task() {
        // Within a task every run scores the same, so a stratified resample always holds three
        // 0s and three 1000s: the interval has no width. Pooling the tasks would give width.
        let tasks = [vec![0.0; 3], vec![1000.0; 3]];
        let (low, high) = stratified_bootstrap_ci(&tasks, mean, 2000, 0.95, 1);
        assert_eq!((low, high), (500.0, 500.0));
    }

    #[test]
    fn the_iqm_cuts_a_quarter_from_each_end() {
        let v = [100.0, 1.0, 2.0, 3.0, 4.0, 5.0, 20.0, -50.0];
        assert_eq!(iqm(&v), 3.5);
        assert_eq!(iqm(&[1.0, 2.0, 30.0]), 11.0);
    }

    #[test]
    fn quantiles_interpolate_as_numpy() {
        // numpy.percentile([1, 2, 4, 8], [25, 50, 90]) = [1.75, 3.0, 6.8]
        let v = [1.0, 2.0, 4.0, 8.0];
        for (q, want) in [(0.25, 1.75), (0.5, 3.0), (0.9, 6.8)] {
            assert!((quantile(&v, q) - want).abs() < 1e-12, "{q}");
        }
    }
}
