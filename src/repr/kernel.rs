//! Kernels, the conditional-mean-embedding (CME) world model and the closed-form action-value
//! that POWR ([`crate::agent::powr`]) plans with.
//!
//! Data are `n` transitions `(x_i, a_i, x'_i, r_i)`; identical transitions are merged into one
//! row with a count `w_u` (exact: every sum over transitions becomes a weighted sum over rows,
//! and `n = Σ w_u`). Nyström landmarks are `m` distinct pairs `(x̃_j, ã_j)` drawn from the data.
//!
//! ```text
//!   K_fs[u, j] = k(x_u, x̃_j)·1[a_u = ã_j]      K_ts[u, j] = k(x'_u, x̃_j)
//!   K_ss[i, j] = k(x̃_i, x̃_j)·1[ã_i = ã_j]      W = diag(w)
//!   G = K_fsᵀ W K_fs + nλ K_ss + εI             (Cholesky G = LLᵀ)
//!   [B, b] = G⁻¹ [K_fsᵀ W, K_fsᵀ W y]            transition (m × rows) and reward (m) coefficients
//!   M_π[u, j] = K_ts[u, j]·π(ã_j | x'_u)
//!   V = top-k eigenvectors of K_ss (rows), k = min(m, eigen_cap)
//!   c = Vᵀ (V (I − γ B M_π) Vᵀ)⁻¹ V b           q_π(x, a) = Σ_j k(x, x̃_j)·1[a = ã_j]·c_j
//! ```
//!
//! `c` is `q = (I − γ T_n P_π)⁻¹ r_n` written in the landmarks' span (Novelli et al., NeurIPS
//! 2024, Theorem on the kernel trick for q). When `k = m`, `V` is orthogonal and the projection is
//! the identity, so the eigendecomposition is skipped and `(I − γ B M_π) c = b` is solved by LU.
//!
//! With the Dirac kernel and distinct landmarks the same formulas are evaluated in closed form:
//! `K_fs` picks one landmark per row, `K_fsᵀWK_fs = diag(N_j)` (the counts), `K_ss = I`, so `B`
//! has one entry per row, `w_u / (N_j + nλ + ε)` — no Gram matrix, no Cholesky, and no
//! projection (every eigenvalue of `I` is 1, so a top-k choice would be arbitrary; the authors'
//! code, whose landmarks repeat, projects onto the top 1,000 even under the Dirac kernel). The test
//! `dirac_closed_form_equals_the_dense_fit` checks it against the dense path.
//!
//! All of it runs in `f64` with [`faer`]: the ridge system with `λ = ε = 1e-6` is far too
//! ill-conditioned for `f32`, and Burn has no Cholesky or symmetric eigensolver.

use std::collections::HashMap;

use faer::prelude::*;
use faer::{Mat, MatRef, Side};

/// What can go wrong fitting or querying a kernel model.
#[derive(thiserror::Error, Debug, Clone, PartialEq)]
pub enum KernelError {
    /// No data to fit (`n = 0`) or no landmarks (`m = 0`).
    #[error("{what}: nothing to fit (n = 0)")]
    Empty {
        /// Which input.
        what: &'static str,
    },
    /// A vector of the wrong length.
    #[error("{what}: expected {expected} values, got {got}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// Length expected.
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// A Gaussian bandwidth that is not positive and finite.
    #[error("kernel bandwidth {index} must be positive and finite, got {value}")]
    Bandwidth {
        /// Which dimension.
        index: usize,
        /// The value given.
        value: f64,
    },
    /// A negative or non-finite regulariser.
    #[error("regulariser `{name}` must be ≥ 0 and finite, got {value}")]
    Regulariser {
        /// `lambda` or `jitter`.
        name: &'static str,
        /// The value given.
        value: f64,
    },
    /// An action index out of range.
    #[error("action {action} out of range for {n_actions} actions")]
    Action {
        /// The index.
        action: usize,
        /// Number of actions.
        n_actions: usize,
    },
    /// A matrix that must be positive definite is not (raise `jitter` or `lambda`).
    #[error("{what} is not positive definite (raise jitter or lambda)")]
    NotPositiveDefinite {
        /// Which matrix.
        what: &'static str,
    },
    /// A solve or decomposition produced NaN or infinity.
    #[error("{what} produced a non-finite value")]
    NonFinite {
        /// Which step.
        what: &'static str,
    },
}

/// A positive-definite kernel on observation vectors.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Kernel {
    /// `k(x, y) = 1[x = y]`: the tabular kernel (each state its own feature).
    Dirac,
    /// `k(x, y) = exp(−Σ_d (x_d − y_d)² / (2σ_d²))`, one bandwidth per dimension.
    Gaussian {
        /// `σ_d`, one per observation dimension.
        bandwidths: Vec<f64>,
    },
}

impl Kernel {
    /// A Gaussian kernel; every bandwidth must be positive and finite.
    pub fn gaussian(bandwidths: Vec<f64>) -> Result<Self, KernelError> {
        let k = Self::Gaussian { bandwidths };
        k.validate()?;
        Ok(k)
    }

    /// Checks the bandwidths.
    pub fn validate(&self) -> Result<(), KernelError> {
        if let Self::Gaussian { bandwidths } = self {
            if bandwidths.is_empty() {
                return Err(KernelError::Empty {
                    what: "Gaussian bandwidths",
                });
            }
            if let Some((index, &value)) = bandwidths
                .iter()
                .enumerate()
                .find(|(_, s)| !(s.is_finite() && **s > 0.0))
            {
                return Err(KernelError::Bandwidth { index, value });
            }
        }
        Ok(())
    }

    /// Checks that the kernel fits observations of `dim` values.
    pub fn check_dim(&self, dim: usize) -> Result<(), KernelError> {
        match self {
            Self::Gaussian { bandwidths } if bandwidths.len() != dim => Err(KernelError::Shape {
                what: "Gaussian bandwidths (one per observation dimension)",
                expected: dim,
                got: bandwidths.len(),
            }),
            _ => Ok(()),
        }
    }

    /// `k(x, y)`.
    pub fn eval(&self, x: &[f64], y: &[f64]) -> f64 {
        match self {
            Self::Dirac => f64::from(u8::from(x == y)),
            Self::Gaussian { bandwidths } => {
                let s: f64 = x
                    .iter()
                    .zip(y)
                    .zip(bandwidths)
                    .map(|((a, b), sigma)| {
                        let d = (a - b) / sigma;
                        d * d
                    })
                    .sum();
                (-0.5 * s).exp()
            }
        }
    }

    /// The kernel matrix `[k(x_i, y_j)]` of two point sets.
    pub fn matrix(&self, xs: &Points, ys: &Points) -> Mat<f64> {
        Mat::from_fn(xs.len(), ys.len(), |i, j| self.eval(xs.row(i), ys.row(j)))
    }
}

/// `len` points of `dim` values each, stored row-major.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Points {
    dim: usize,
    data: Vec<f64>,
}

impl Points {
    /// No points of dimension `dim`.
    pub fn new(dim: usize) -> Self {
        Self {
            dim,
            data: Vec::new(),
        }
    }

    /// Points from row-major values (`values.len()` must be a multiple of `dim`).
    pub fn from_rows(dim: usize, values: Vec<f64>) -> Result<Self, KernelError> {
        if dim == 0 || !values.len().is_multiple_of(dim) {
            return Err(KernelError::Shape {
                what: "point rows",
                expected: dim.max(1) * (values.len() / dim.max(1) + 1),
                got: values.len(),
            });
        }
        Ok(Self { dim, data: values })
    }

    /// Dimension of each point.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.data.len().checked_div(self.dim).unwrap_or(0)
    }

    /// No points.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Point `i`.
    pub fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.dim..(i + 1) * self.dim]
    }

    /// Appends a point (its length must be `dim`).
    pub fn push(&mut self, x: &[f64]) -> Result<(), KernelError> {
        if x.len() != self.dim {
            return Err(KernelError::Shape {
                what: "point",
                expected: self.dim,
                got: x.len(),
            });
        }
        self.data.extend_from_slice(x);
        Ok(())
    }

    /// All values, row-major.
    pub fn values(&self) -> &[f64] {
        &self.data
    }
}

fn bits(x: &[f64]) -> impl Iterator<Item = u64> + '_ {
    x.iter().map(|v| v.to_bits())
}

/// Collected transitions, identical ones merged into weighted rows.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct TransitionSet {
    states: Points,
    actions: Vec<usize>,
    next_states: Points,
    rewards: Vec<f64>,
    weights: Vec<f64>,
    total: f64,
    #[serde(with = "crate::checkpoint::map_as_pairs")]
    rows: HashMap<Vec<u64>, usize>,
    #[serde(with = "crate::checkpoint::map_as_pairs")]
    pairs: HashMap<Vec<u64>, usize>,
    pair_rows: Vec<usize>,
}

impl TransitionSet {
    /// An empty set for observations of `dim` values.
    pub fn new(dim: usize) -> Self {
        Self {
            states: Points::new(dim),
            actions: Vec::new(),
            next_states: Points::new(dim),
            rewards: Vec::new(),
            weights: Vec::new(),
            total: 0.0,
            rows: HashMap::new(),
            pairs: HashMap::new(),
            pair_rows: Vec::new(),
        }
    }

    /// Records one transition `(x, a, x', r)`.
    pub fn add(&mut self, x: &[f64], a: usize, x_next: &[f64], r: f64) -> Result<(), KernelError> {
        let dim = self.states.dim();
        for (what, v) in [("state", x), ("next state", x_next)] {
            if v.len() != dim {
                return Err(KernelError::Shape {
                    what,
                    expected: dim,
                    got: v.len(),
                });
            }
        }
        let mut pair_key: Vec<u64> = bits(x).collect();
        pair_key.push(a as u64);
        let mut key = pair_key.clone();
        key.extend(bits(x_next));
        key.push(r.to_bits());
        self.total += 1.0;
        if let Some(&u) = self.rows.get(&key) {
            self.weights[u] += 1.0;
            return Ok(());
        }
        let u = self.actions.len();
        self.states.push(x)?;
        self.next_states.push(x_next)?;
        self.actions.push(a);
        self.rewards.push(r);
        self.weights.push(1.0);
        self.rows.insert(key, u);
        self.pairs.entry(pair_key).or_insert_with(|| {
            self.pair_rows.push(u);
            self.pair_rows.len() - 1
        });
        Ok(())
    }

    /// Number of transitions recorded, `n`.
    pub fn total(&self) -> f64 {
        self.total
    }

    /// Number of distinct transitions (rows).
    pub fn rows(&self) -> usize {
        self.actions.len()
    }

    /// Number of distinct `(x, a)` pairs (the landmark candidates).
    pub fn distinct_pairs(&self) -> usize {
        self.pair_rows.len()
    }

    /// The row holding the first transition of distinct pair `p`.
    pub fn pair_row(&self, p: usize) -> usize {
        self.pair_rows[p]
    }

    /// States of the rows.
    pub fn states(&self) -> &Points {
        &self.states
    }

    /// Next states of the rows.
    pub fn next_states(&self) -> &Points {
        &self.next_states
    }

    /// Actions of the rows.
    pub fn actions(&self) -> &[usize] {
        &self.actions
    }

    /// Rewards of the rows.
    pub fn rewards(&self) -> &[f64] {
        &self.rewards
    }

    /// Counts of the rows.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// Checks that a set read back from a file is one [`add`](Self::add) could have built for
    /// points of `dim` values and `n_actions` actions: columns of one length, indices in range,
    /// finite values. The error says what is wrong.
    pub fn check(&self, dim: usize, n_actions: usize) -> Result<(), String> {
        let rows = self.rows();
        for (what, points) in [("states", &self.states), ("next states", &self.next_states)] {
            if points.dim != dim || points.data.len() != rows * dim {
                return Err(format!(
                    "{} {what} values of dimension {} for {rows} rows of dimension {dim}",
                    points.data.len(),
                    points.dim
                ));
            }
        }
        if self.rewards.len() != rows || self.weights.len() != rows {
            return Err(format!(
                "{} rewards and {} weights for {rows} rows",
                self.rewards.len(),
                self.weights.len()
            ));
        }
        if let Some(a) = self.actions.iter().find(|&&a| a >= n_actions) {
            return Err(format!("action {a} of {n_actions}"));
        }
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !finite(&self.states.data)
            || !finite(&self.next_states.data)
            || !finite(&self.rewards)
            || !self.weights.iter().all(|w| w.is_finite() && *w > 0.0)
        {
            return Err("non-finite values or non-positive weights".into());
        }
        // `add` counts every transition into `total` and its row's weight: they agree exactly
        // (integers well below 2⁵³), and a refit's ridge term reads `total`.
        if self.total != self.weights.iter().sum::<f64>() {
            return Err(format!(
                "a total of {} transitions for weights summing to {}",
                self.total,
                self.weights.iter().sum::<f64>()
            ));
        }
        let pairs = self.pair_rows.len();
        if self.rows.len() != rows
            || self.rows.values().any(|&u| u >= rows)
            || self.pairs.values().any(|&p| p >= pairs)
            || self.pair_rows.iter().any(|&u| u >= rows)
        {
            return Err("a row or pair index out of range".into());
        }
        Ok(())
    }
}

/// Solves `A X = B` for symmetric positive-definite `A` by Cholesky (`A = LLᵀ`).
pub fn cholesky_solve(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Result<Mat<f64>, KernelError> {
    let llt = a
        .llt(Side::Lower)
        .map_err(|_| KernelError::NotPositiveDefinite {
            what: "the ridge system",
        })?;
    finite(llt.solve(b), "Cholesky solve")
}

/// Solves `A X = B` for a general square `A` by LU with partial pivoting.
pub fn lu_solve(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Result<Mat<f64>, KernelError> {
    finite(a.partial_piv_lu().solve(b), "LU solve")
}

/// The `k` eigenvectors of symmetric `a` with the largest eigenvalues, as the rows of a
/// `k × n` matrix (largest first), with their eigenvalues.
pub fn top_eigenvectors(a: MatRef<'_, f64>, k: usize) -> Result<(Mat<f64>, Vec<f64>), KernelError> {
    let n = a.nrows();
    let k = k.min(n);
    let evd = a
        .self_adjoint_eigen(Side::Lower)
        .map_err(|_| KernelError::NonFinite {
            what: "symmetric eigendecomposition",
        })?;
    let (u, s) = (evd.U(), evd.S().column_vector());
    // Eigenvalues come in nondecreasing order: take the last k, largest first.
    let vectors = Mat::from_fn(k, n, |r, c| u[(c, n - 1 - r)]);
    let values = (0..k).map(|r| s[n - 1 - r]).collect();
    Ok((finite(vectors, "symmetric eigendecomposition")?, values))
}

/// `I − γ A` for square `A`.
fn identity_minus(a: &Mat<f64>, gamma: f64) -> Mat<f64> {
    Mat::from_fn(a.nrows(), a.ncols(), |i, j| {
        f64::from(u8::from(i == j)) - gamma * a[(i, j)]
    })
}

fn finite(m: Mat<f64>, what: &'static str) -> Result<Mat<f64>, KernelError> {
    let ok = (0..m.ncols()).all(|j| (0..m.nrows()).all(|i| m[(i, j)].is_finite()));
    if ok {
        Ok(m)
    } else {
        Err(KernelError::NonFinite { what })
    }
}

/// Hyperparameters of a [`WorldModel`] fit.
#[derive(Clone, Debug, PartialEq)]
pub struct FitConfig {
    /// Ridge regulariser λ (≥ 0).
    pub lambda: f64,
    /// Jitter ε added to the diagonal of the ridge system (≥ 0).
    pub jitter: f64,
    /// Most eigenvectors of `K_ss` kept in the projection `V`.
    pub eigen_cap: usize,
}

/// The landmarks of a fit: `(x̃_j, ã_j)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Landmarks {
    /// `x̃_j`.
    pub states: Points,
    /// `ã_j`.
    pub actions: Vec<usize>,
}

impl Landmarks {
    /// The landmarks at the given rows of `data`.
    pub fn from_rows(data: &TransitionSet, rows: &[usize]) -> Self {
        let mut states = Points::new(data.states().dim());
        for &u in rows {
            states
                .push(data.states().row(u))
                .expect("rows of one set share a dimension");
        }
        Self {
            states,
            actions: rows.iter().map(|&u| data.actions()[u]).collect(),
        }
    }

    /// Number of landmarks `m`.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// No landmarks.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// `ψ(x, a)_j = k(x, x̃_j)·1[a = ã_j]` for every landmark.
    pub fn features(&self, kernel: &Kernel, x: &[f64], a: usize) -> Vec<f64> {
        (0..self.len())
            .map(|j| {
                if self.actions[j] == a {
                    kernel.eval(x, self.states.row(j))
                } else {
                    0.0
                }
            })
            .collect()
    }
}

/// The CME's transition coefficients `B` (m × rows).
#[derive(Clone, Debug)]
enum Transition {
    /// Any kernel: `B` dense.
    Dense(Mat<f64>),
    /// Dirac kernel on distinct landmarks: `K_fs` selects one landmark per row, so
    /// `K_fsᵀWK_fs = diag(N_j)`, `K_ss = I`, and `B[j, u] = w_u / (N_j + nλ + ε)` for the row's
    /// landmark `j` (zero elsewhere): stored as `(j, B[j, u])` per row.
    Selection(Vec<Option<(usize, f64)>>),
}

/// The fitted world model: reward and transition (CME) coefficients on the landmarks, the
/// next-state kernel `K_ts` and the eigen-projection, ready to evaluate `q_π` for any policy.
#[derive(Clone, Debug)]
pub struct WorldModel {
    landmarks: Landmarks,
    n_actions: usize,
    /// `K_ts`, rows × m.
    k_ts: Mat<f64>,
    /// `B`, m × rows.
    b: Transition,
    /// `b`, m × 1.
    r: Mat<f64>,
    /// `V`, k × m (`None` when `k = m`: the projection is the identity).
    v: Option<Mat<f64>>,
    /// `V B`, k × rows (when projected).
    vb: Option<Mat<f64>>,
    /// `V b`, k × 1 (when projected).
    vr: Option<Mat<f64>>,
}

impl WorldModel {
    /// Fits reward and transition coefficients by regularised least squares on `landmarks`.
    pub fn fit(
        data: &TransitionSet,
        landmarks: Landmarks,
        kernel: &Kernel,
        n_actions: usize,
        config: &FitConfig,
    ) -> Result<Self, KernelError> {
        kernel.validate()?;
        kernel.check_dim(data.states().dim())?;
        for (name, value) in [("lambda", config.lambda), ("jitter", config.jitter)] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(KernelError::Regulariser { name, value });
            }
        }
        if data.rows() == 0 {
            return Err(KernelError::Empty {
                what: "transitions",
            });
        }
        if landmarks.is_empty() {
            return Err(KernelError::Empty { what: "landmarks" });
        }
        if let Some(&action) = data
            .actions()
            .iter()
            .chain(&landmarks.actions)
            .find(|&&a| a >= n_actions)
        {
            return Err(KernelError::Action { action, n_actions });
        }
        let (rows, m) = (data.rows(), landmarks.len());
        let k_ts = kernel.matrix(data.next_states(), &landmarks.states);
        if *kernel == Kernel::Dirac
            && let Some(select) = Self::dirac_selection(data, &landmarks, config)
        {
            let mut r = Mat::zeros(m, 1);
            for (u, sel) in select.iter().enumerate() {
                if let Some((j, bju)) = sel {
                    r[(*j, 0)] += bju * data.rewards()[u];
                }
            }
            return Ok(Self {
                landmarks,
                n_actions,
                k_ts,
                b: Transition::Selection(select),
                r,
                v: None,
                vb: None,
                vr: None,
            });
        }
        let k_fs = {
            let mut k = kernel.matrix(data.states(), &landmarks.states);
            for u in 0..rows {
                for j in 0..m {
                    if data.actions()[u] != landmarks.actions[j] {
                        k[(u, j)] = 0.0;
                    }
                }
            }
            k
        };
        let k_ss = Mat::from_fn(m, m, |i, j| {
            if landmarks.actions[i] == landmarks.actions[j] {
                kernel.eval(landmarks.states.row(i), landmarks.states.row(j))
            } else {
                0.0
            }
        });
        // K_fsᵀ W, m × rows.
        let kt_w = Mat::from_fn(m, rows, |j, u| k_fs[(u, j)] * data.weights()[u]);
        let y = Mat::from_fn(rows, 1, |u, _| data.rewards()[u]);
        let n = data.total();
        let mut g = &kt_w * &k_fs;
        for i in 0..m {
            for j in 0..m {
                g[(i, j)] += n * config.lambda * k_ss[(i, j)];
            }
            g[(i, i)] += config.jitter;
        }
        let mut rhs = Mat::zeros(m, rows + 1);
        rhs.as_mut()
            .submatrix_mut(0, 0, m, rows)
            .copy_from(kt_w.as_ref());
        let kty = &kt_w * &y;
        for j in 0..m {
            rhs[(j, rows)] = kty[(j, 0)];
        }
        let w = cholesky_solve(g.as_ref(), rhs.as_ref())?;
        let b = w.as_ref().submatrix(0, 0, m, rows).to_owned();
        let r = w.as_ref().submatrix(0, rows, m, 1).to_owned();
        let k = config.eigen_cap.max(1).min(m);
        let (v, vb, vr) = if k < m {
            let (v, _) = top_eigenvectors(k_ss.as_ref(), k)?;
            let vb = &v * &b;
            let vr = &v * &r;
            (Some(v), Some(vb), Some(vr))
        } else {
            (None, None, None)
        };
        Ok(Self {
            landmarks,
            n_actions,
            k_ts,
            b: Transition::Dense(b),
            r,
            v,
            vb,
            vr,
        })
    }

    /// The Dirac kernel's `B` in closed form, if the landmarks are distinct (else `None`: the
    /// dense path handles repeated landmarks). With `K_ss = I` every eigenvalue is 1, so the
    /// eigen-projection is not applied (its top-k eigenvectors would be arbitrary).
    fn dirac_selection(
        data: &TransitionSet,
        landmarks: &Landmarks,
        config: &FitConfig,
    ) -> Option<Vec<Option<(usize, f64)>>> {
        let mut index: HashMap<Vec<u64>, usize> = HashMap::new();
        for j in 0..landmarks.len() {
            let mut key: Vec<u64> = bits(landmarks.states.row(j)).collect();
            key.push(landmarks.actions[j] as u64);
            if index.insert(key, j).is_some() {
                return None;
            }
        }
        let landmark_of: Vec<Option<usize>> = (0..data.rows())
            .map(|u| {
                let mut key: Vec<u64> = bits(data.states().row(u)).collect();
                key.push(data.actions()[u] as u64);
                index.get(&key).copied()
            })
            .collect();
        let mut counts = vec![0.0; landmarks.len()];
        for (u, j) in landmark_of.iter().enumerate() {
            if let Some(j) = j {
                counts[*j] += data.weights()[u];
            }
        }
        let ridge = data.total() * config.lambda + config.jitter;
        if counts.iter().any(|n| n + ridge <= 0.0) {
            return None;
        }
        Some(
            landmark_of
                .iter()
                .enumerate()
                .map(|(u, j)| j.map(|j| (j, data.weights()[u] / (counts[j] + ridge))))
                .collect(),
        )
    }

    /// The landmarks.
    pub fn landmarks(&self) -> &Landmarks {
        &self.landmarks
    }

    /// `K_ts[u, j] = k(x'_u, x̃_j)`.
    pub fn next_state_kernel(&self) -> MatRef<'_, f64> {
        self.k_ts.as_ref()
    }

    /// Reward coefficients `b`: `r_n(x, a) = ψ(x, a)ᵀ b`.
    pub fn reward_coefficients(&self) -> Vec<f64> {
        (0..self.r.nrows()).map(|j| self.r[(j, 0)]).collect()
    }

    /// The CME's weights on the data rows for `(x, a)`: `E[f(X') | x, a] ≈ Σ_u β_u f(x'_u)`
    /// with `β = ψ(x, a)ᵀ B`.
    pub fn transition_weights(&self, kernel: &Kernel, x: &[f64], a: usize) -> Vec<f64> {
        let psi = self.landmarks.features(kernel, x, a);
        match &self.b {
            Transition::Dense(b) => (0..b.ncols())
                .map(|u| psi.iter().enumerate().map(|(j, p)| p * b[(j, u)]).sum())
                .collect(),
            Transition::Selection(select) => select
                .iter()
                .map(|sel| sel.map_or(0.0, |(j, bju)| psi[j] * bju))
                .collect(),
        }
    }

    /// The coefficients `c` of `q_π` on the landmarks, for the policy given at each data row's
    /// next state (`policy_next[u][a] = π(a | x'_u)`, rows × actions).
    pub fn q_coefficients(
        &self,
        policy_next: MatRef<'_, f64>,
        gamma: f64,
    ) -> Result<Vec<f64>, KernelError> {
        let (rows, m) = (self.k_ts.nrows(), self.landmarks.len());
        if policy_next.nrows() != rows || policy_next.ncols() != self.n_actions {
            return Err(KernelError::Shape {
                what: "policy at the next states (rows × actions)",
                expected: rows * self.n_actions,
                got: policy_next.nrows() * policy_next.ncols(),
            });
        }
        let acts = &self.landmarks.actions;
        let m_pi = Mat::from_fn(rows, m, |u, j| {
            self.k_ts[(u, j)] * policy_next[(u, acts[j])]
        });
        let c = match (&self.v, &self.vb, &self.vr) {
            (Some(v), Some(vb), Some(vr)) => {
                // V (I − γBM) Vᵀ = I_k − γ (VB)(M Vᵀ), since V has orthonormal rows.
                let mvt = &m_pi * v.transpose();
                let bm = vb * &mvt;
                let a = identity_minus(&bm, gamma);
                let z = lu_solve(a.as_ref(), vr.as_ref())?;
                v.transpose() * &z
            }
            _ => {
                let bm = match &self.b {
                    Transition::Dense(b) => b * &m_pi,
                    Transition::Selection(select) => {
                        let mut bm = Mat::<f64>::zeros(m, m);
                        for (u, sel) in select.iter().enumerate() {
                            if let Some((j, bju)) = *sel {
                                for jj in 0..m {
                                    bm[(j, jj)] += bju * m_pi[(u, jj)];
                                }
                            }
                        }
                        bm
                    }
                };
                let a = identity_minus(&bm, gamma);
                lu_solve(a.as_ref(), self.r.as_ref())?
            }
        };
        Ok((0..m).map(|j| c[(j, 0)]).collect())
    }

    /// `q(x, ·)` from coefficients `c` on the landmarks.
    pub fn q_values(&self, kernel: &Kernel, c: &[f64], x: &[f64]) -> Vec<f64> {
        let mut q = vec![0.0; self.n_actions];
        for (j, cj) in c.iter().enumerate() {
            q[self.landmarks.actions[j]] += kernel.eval(x, self.landmarks.states.row(j)) * cj;
        }
        q
    }
}
