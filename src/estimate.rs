//! Value estimation from trajectories, as in the robotics lecture: Monte-Carlo returns,
//! TD(0), n-step returns, the λ-return and TD(λ) with eligibility traces, for tabular state
//! values `V[s]`; and IMPALA's importance-weighted V-trace targets ([`vtrace`]) for
//! trajectories collected by another (older) policy than the one being learned.
//!
//! An episode is a list of [`Visit`]s `(s_k, r_k)` (the reward received on leaving `s_k`)
//! that ends in a terminal state (value 0). For an episode of `T` steps:
//!
//! ```text
//!   G_k       = Σ_{j=k}^{T−1} γ^{j−k} r_j                                   (Monte-Carlo)
//!   G_k^(n)   = Σ_{j=0}^{n−1} γ^j r_{k+j} + γ^n V(s_{k+n})   (G_k itself if k+n ≥ T)
//!   G_k^λ     = (1 − λ) Σ_{n=1}^{T−k−1} λ^{n−1} G_k^(n) + λ^{T−k−1} G_k
//! ```
//!
//! The last λ-return weight `λ^{T−k−1}` goes to the full return, so the weights sum to one on
//! a finite episode. TD(λ) (accumulating traces) applies the same correction online:
//! `δ_k = r_k + γ V(s_{k+1}) − V(s_k)`, `e ← γλ e + 1_{s_k}`, `V ← V + α δ_k e`.

/// One step of an episode: the state and the reward received on leaving it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Visit {
    /// State index.
    pub state: usize,
    /// Reward of the step taken from it.
    pub reward: f64,
}

/// Monte-Carlo returns `G_k` of every step.
pub fn monte_carlo_returns(episode: &[Visit], gamma: f64) -> Vec<f64> {
    let rewards: Vec<f64> = episode.iter().map(|v| v.reward).collect();
    crate::buffer::reward_to_go(&rewards, gamma, 0.0)
}

/// The n-step return `G_k^(n)` bootstrapped from `values`. Panics if `n` is 0 (a programming
/// error, like a zero step of `chunks`).
pub fn n_step_return(episode: &[Visit], values: &[f64], k: usize, n: usize, gamma: f64) -> f64 {
    assert!(n >= 1, "n-step returns need n ≥ 1");
    let t = episode.len();
    let end = (k + n).min(t);
    let mut g = 0.0;
    let mut discount = 1.0;
    for visit in &episode[k..end] {
        g += discount * visit.reward;
        discount *= gamma;
    }
    if k + n < t {
        g += discount * values[episode[k + n].state];
    }
    g
}

/// The λ-return `G_k^λ` with the remaining weight on the full return.
pub fn lambda_return(episode: &[Visit], values: &[f64], k: usize, gamma: f64, lambda: f64) -> f64 {
    let remaining = episode.len() - k;
    let mut g = 0.0;
    for n in 1..remaining {
        g += (1.0 - lambda)
            * lambda.powi(n as i32 - 1)
            * n_step_return(episode, values, k, n, gamma);
    }
    g + lambda.powi(remaining as i32 - 1) * n_step_return(episode, values, k, remaining, gamma)
}

/// Every-visit Monte-Carlo update `V(s_k) ← V(s_k) + α (G_k − V(s_k))`, in step order.
pub fn monte_carlo_update(values: &mut [f64], episode: &[Visit], gamma: f64, alpha: f64) {
    for (visit, g) in episode.iter().zip(monte_carlo_returns(episode, gamma)) {
        values[visit.state] += alpha * (g - values[visit.state]);
    }
}

/// TD(0) along the episode: `V(s_k) ← V(s_k) + α (r_k + γ V(s_{k+1}) − V(s_k))`, with
/// `V(s_T) = 0` after the last step.
pub fn td0_update(values: &mut [f64], episode: &[Visit], gamma: f64, alpha: f64) {
    for k in 0..episode.len() {
        let next = episode.get(k + 1).map_or(0.0, |v| values[v.state]);
        let s = episode[k].state;
        values[s] += alpha * (episode[k].reward + gamma * next - values[s]);
    }
}

/// Offline λ-return update: every `V(s_k)` moves towards `G_k^λ` computed with the values
/// before the episode.
pub fn lambda_return_update(
    values: &mut [f64],
    episode: &[Visit],
    gamma: f64,
    lambda: f64,
    alpha: f64,
) {
    let before = values.to_vec();
    for k in 0..episode.len() {
        let s = episode[k].state;
        values[s] += alpha * (lambda_return(episode, &before, k, gamma, lambda) - before[s]);
    }
}

/// Online TD(λ) with accumulating eligibility traces.
pub fn td_lambda_update(
    values: &mut [f64],
    episode: &[Visit],
    gamma: f64,
    lambda: f64,
    alpha: f64,
) {
    let mut trace = vec![0.0; values.len()];
    for k in 0..episode.len() {
        let s = episode[k].state;
        let next = episode.get(k + 1).map_or(0.0, |v| values[v.state]);
        let delta = episode[k].reward + gamma * next - values[s];
        trace.iter_mut().for_each(|e| *e *= gamma * lambda);
        trace[s] += 1.0;
        for (v, e) in values.iter_mut().zip(&trace) {
            *v += alpha * delta * e;
        }
    }
}

/// V-trace targets and policy-gradient advantages of one off-policy trajectory.
#[derive(Clone, Debug, PartialEq)]
pub struct VTrace {
    /// The value targets `v_s`.
    pub targets: Vec<f64>,
    /// The policy-gradient advantages `ρ_s (r_s + γ_s v_{s+1} − V(x_s))`.
    pub advantages: Vec<f64>,
    /// The truncated importance weights `ρ_s`.
    pub rhos: Vec<f64>,
    /// The action-value estimates `q_s = r_s + γ_s v_{s+1}` (so `A_s = ρ_s (q_s − V(x_s))`).
    pub q_estimates: Vec<f64>,
}

/// IMPALA's V-trace (Espeholt et al. 2018) for a trajectory `x_0, a_0, r_0, …, x_n` collected
/// by a behaviour policy μ and evaluated for a target policy π:
///
/// ```text
///   ρ_t = min(ρ̄, π(a_t|x_t) / μ(a_t|x_t)),   c_t = min(c̄, π(a_t|x_t) / μ(a_t|x_t))
///   δ_t = ρ_t (r_t + γ_t V(x_{t+1}) − V(x_t))
///   v_s = V(x_s) + δ_s + γ_s c_s (v_{s+1} − V(x_{s+1})),          v_n = V(x_n)
///   A_s = ρ_s (r_s + γ_s v_{s+1} − V(x_s))
/// ```
///
/// `values[t] = V(x_t)` for `t < n`, `bootstrap = V(x_n)`, `discounts[t] = γ_t` (γ, or 0
/// where the episode terminated after step t), `log_ratios[t] = log π(a_t|x_t) − log μ(a_t|x_t)`.
/// With π = μ and ρ̄, c̄ ≥ 1 the targets are the n-step returns bootstrapped from `bootstrap`.
/// Panics if the slices differ in length (a programming error).
pub fn vtrace(
    rewards: &[f64],
    values: &[f64],
    bootstrap: f64,
    discounts: &[f64],
    log_ratios: &[f64],
    rho_bar: f64,
    c_bar: f64,
) -> VTrace {
    let n = rewards.len();
    assert!(
        values.len() == n && discounts.len() == n && log_ratios.len() == n,
        "V-trace needs one value, discount and log-ratio per reward"
    );
    let next_value = |t: usize| if t + 1 < n { values[t + 1] } else { bootstrap };
    let mut targets = vec![0.0; n];
    // v_{s+1} − V(x_{s+1}), zero past the end (v_n = V(x_n)).
    let mut correction_next = 0.0;
    for s in (0..n).rev() {
        let ratio = log_ratios[s].exp();
        let rho = ratio.min(rho_bar);
        let c = ratio.min(c_bar);
        let delta = rho * (rewards[s] + discounts[s] * next_value(s) - values[s]);
        let correction = delta + discounts[s] * c * correction_next;
        targets[s] = values[s] + correction;
        correction_next = correction;
    }
    let rhos: Vec<f64> = log_ratios.iter().map(|l| l.exp().min(rho_bar)).collect();
    let q_estimates: Vec<f64> = (0..n)
        .map(|s| {
            let v_next = if s + 1 < n { targets[s + 1] } else { bootstrap };
            rewards[s] + discounts[s] * v_next
        })
        .collect();
    let advantages = (0..n)
        .map(|s| rhos[s] * (q_estimates[s] - values[s]))
        .collect();
    VTrace {
        targets,
        advantages,
        rhos,
        q_estimates,
    }
}
