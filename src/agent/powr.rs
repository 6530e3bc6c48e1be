//! POWR: policy mirror descent with operator world models (Novelli, Pratticò, Pontil,
//! Ciliberto, NeurIPS 2024, "Operator World Models for Reinforcement Learning"). CLI id `powr`.
//!
//! A world model of the transition operator is learned as a conditional mean embedding (CME)
//! in an RKHS ([`crate::repr::kernel`]); the action-value of any policy then has a closed form,
//! and the policy improves by policy mirror descent (PMD) with a KL Bregman divergence:
//!
//! ```text
//!   data      (x_i, a_i, x'_i, r_i); a terminal transition also adds (x'_i, a, x'_i, 0) for
//!             every action a (an absorbing state with reward 0)
//!   world     [B, b] = (K_fsᵀK_fs + nλK_ss + εI)⁻¹ [K_fsᵀ, K_fsᵀ y]      (Cholesky)
//!   q_π       M[i, j] = K_ts[i, j]·π(ã_j | x'_i),  c = Vᵀ(V(I − γBM)Vᵀ)⁻¹V b,
//!             q_π(x, a) = Σ_j k(x, x̃_j)·1[a = ã_j]·c_j        (= (I − γT_nP_π)⁻¹ r_n)
//!   PMD       π_{t+1}(a|x) ∝ π_t(a|x)·exp(η q_t(x, a)),  i.e.
//!             π_t(·|x) = softmax(η Σ_{s<t} q_s(x, ·))        (π_0 uniform)
//! ```
//!
//! The loop: collect `warmup_episodes` episodes with the uniform policy, then after every
//! `episodes_per_refit` episodes refit the world model on all data (fresh Nyström landmarks)
//! and run `pmd_iterations` PMD steps on it. The policy's exponent `η Σ_t q_t` is kept across
//! refits as a kernel expansion on the landmarks of every refit — the checkpoint holds those
//! centers and weights (`centers [N, d]`, `weights [N, A]`, `bandwidths [d]`), all that acting
//! needs. With the Dirac kernel equal centers are merged, so the expansion is a table over the
//! states seen.

use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor, TensorData};
use faer::Mat;
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use super::{ActInfo, Agent, AgentInfo, Experience, Loss, check_observation_of};
use crate::checkpoint::{self, Checkpoint, CheckpointError, Layout};
use crate::config::hyperparameters;
use crate::config::{ConfigError, Preset};
use crate::env::toy::TabularEnv;
use crate::env::{Action, Env};
use crate::error::{Error, Result, check_observation};
use crate::nn::{first_non_finite, to_vec};
use crate::repr::kernel::{
    FitConfig, Kernel, KernelError, Landmarks, TransitionSet, WorldModel, lu_solve,
};
use crate::state::TrainingState;

/// Which kernel POWR uses on observations.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KernelKind {
    /// `k(x, y) = 1[x = y]`, for `Discrete` observations (FrozenLake, Taxi).
    #[default]
    Dirac,
    /// Gaussian with one bandwidth per observation dimension (`bandwidths`).
    Gaussian,
}

hyperparameters! {
    /// POWR hyperparameters; the defaults are the authors'.
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    pub struct PowrConfig {
        /// Seed of action sampling and landmark choice.
        seed: u64 = 0,
        /// The kernel on observations.
        kernel: KernelKind = KernelKind::Dirac,
        /// Gaussian bandwidths σ_d, one per observation dimension (ignored for Dirac).
        bandwidths: Vec<f64> = Vec::new(),
        /// Ridge regulariser λ of the reward and CME regressions (≥ 0).
        lambda: f64 = 1e-6,
        /// Jitter ε on the ridge system's diagonal (≥ 0).
        jitter: f64 = 1e-6,
        /// PMD step size η.
        eta: f64 = 0.1 => [positive],
        /// Discount γ in [0, 1).
        gamma: f64 = 0.99 => [in_range(0.0, 1.0)],
        /// Nyström landmarks m (at most; fewer if the data have fewer distinct (x, a) pairs).
        landmarks: usize = 10_000,
        /// Most eigenvectors of K_ss kept in the projection V.
        eigen_cap: usize = 1_000,
        /// Episodes collected with the uniform policy before the first fit.
        warmup_episodes: usize = 3,
        /// Episodes collected between refits.
        episodes_per_refit: usize = 3,
        /// PMD iterations on each fitted world model.
        pmd_iterations: usize = 1 => [repeats],
        /// Keep the η Σ q of only the last this many fits in the policy (0 keeps all: plain PMD).
        /// The authors' code calls this the number of Q memories; a window forgets the q-estimates
        /// of early, data-poor world models.
        q_memories: usize = 0,
    }
}

impl PowrConfig {
    /// The `[agent]` table of the embedded preset `powr-<env>`.
    pub fn from_preset(env: &str) -> Result<Self> {
        Ok(Preset::embedded(Powr::ID, env)?.agent_config()?)
    }

    /// The kernel this config names.
    pub fn kernel(&self) -> Result<Kernel, ConfigError> {
        match self.kernel {
            KernelKind::Dirac => Ok(Kernel::Dirac),
            KernelKind::Gaussian => {
                Kernel::gaussian(self.bandwidths.clone()).map_err(|e| ConfigError::Invalid {
                    field: "bandwidths".into(),
                    message: e.to_string(),
                })
            }
        }
    }

    /// Checks value ranges: a bandwidth ≤ 0, λ < 0 or no landmarks are errors.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_fields()?;
        self.kernel()?;
        for (field, value) in [("lambda", self.lambda), ("jitter", self.jitter)] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ConfigError::Invalid {
                    field: field.into(),
                    message: format!("must be ≥ 0 and finite, got {value}"),
                });
            }
        }
        if self.gamma >= 1.0 {
            return Err(ConfigError::Invalid {
                field: "gamma".into(),
                message: "must be below 1 (q = (I − γTP)⁻¹r needs γ < 1)".into(),
            });
        }
        for (field, value) in [
            ("landmarks", self.landmarks),
            ("eigen_cap", self.eigen_cap),
            ("warmup_episodes", self.warmup_episodes),
            ("episodes_per_refit", self.episodes_per_refit),
            ("pmd_iterations", self.pmd_iterations),
        ] {
            if value == 0 {
                return Err(ConfigError::Invalid {
                    field: field.into(),
                    message: "must be at least 1 (n = 0)".into(),
                });
            }
        }
        Ok(())
    }
}

/// `softmax(row)` in place, stable.
pub fn softmax_in_place(row: &mut [f64]) {
    let max = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut sum = 0.0;
    for v in row.iter_mut() {
        *v = (*v - max).exp();
        sum += *v;
    }
    for v in row.iter_mut() {
        *v /= sum;
    }
}

/// The first index of the largest value.
fn argmax(row: &[f64]) -> usize {
    row.iter()
        .enumerate()
        .fold(
            (0, f64::NEG_INFINITY),
            |b, (i, &v)| if v > b.1 { (i, v) } else { b },
        )
        .0
}

/// The policy's exponent `η Σ_t q_t(x, ·)` as a kernel expansion `Σ_j k(x, z_j) W_j`, kept in
/// `f32` (what the checkpoint stores, so a loaded agent acts bit-identically).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct PolicyExpansion {
    kernel: Kernel,
    dim: usize,
    n_actions: usize,
    centers: Vec<f32>,
    weights: Vec<f32>,
    /// Dirac only: center bits → index, to merge equal centers and look them up.
    #[serde(with = "crate::checkpoint::map_as_pairs")]
    index: HashMap<Vec<u32>, usize>,
    /// The fits kept, oldest first: `(centers, weights)` of each (for the q_memories window).
    fits: std::collections::VecDeque<(Vec<f32>, Vec<f32>)>,
}

impl PolicyExpansion {
    fn new(kernel: Kernel, dim: usize, n_actions: usize) -> Self {
        Self {
            kernel,
            dim,
            n_actions,
            centers: Vec::new(),
            weights: Vec::new(),
            index: HashMap::new(),
            fits: std::collections::VecDeque::new(),
        }
    }

    /// Adds one fit's centers and weights; with `window > 0` drops the oldest fits beyond it
    /// and rebuilds the expansion from the fits kept. Returns whether a fit was dropped.
    fn push_fit(&mut self, centers: Vec<f32>, weights: Vec<f32>, window: usize) -> bool {
        let (d, na) = (self.dim, self.n_actions);
        for j in 0..centers.len() / d {
            self.add(&centers[j * d..(j + 1) * d], &weights[j * na..(j + 1) * na]);
        }
        if window == 0 {
            return false;
        }
        self.fits.push_back((centers, weights));
        if self.fits.len() <= window {
            return false;
        }
        self.fits.pop_front();
        self.centers.clear();
        self.weights.clear();
        self.index.clear();
        let fits = std::mem::take(&mut self.fits);
        for (c, w) in &fits {
            for j in 0..c.len() / d {
                self.add(&c[j * d..(j + 1) * d], &w[j * na..(j + 1) * na]);
            }
        }
        self.fits = fits;
        true
    }

    fn len(&self) -> usize {
        self.centers.len() / self.dim
    }

    /// Checks that an expansion read back from a file is one [`push_fit`](Self::push_fit)
    /// could have built: whole centers, `n_actions` weights per center (and per center of every
    /// fit kept), Dirac indices in range, finite values. The error says what is wrong.
    fn check(&self) -> std::result::Result<(), String> {
        let (d, na) = (self.dim, self.n_actions);
        let whole = |centers: &[f32], weights: &[f32]| {
            d > 0 && centers.len().is_multiple_of(d) && weights.len() == centers.len() / d * na
        };
        if !whole(&self.centers, &self.weights) || !self.fits.iter().all(|(c, w)| whole(c, w)) {
            return Err(format!(
                "{} center values and {} weights do not make whole centers of {d} values with \
                 {na} weights each",
                self.centers.len(),
                self.weights.len()
            ));
        }
        let n = self.len();
        if self.index.iter().any(|(key, &i)| key.len() != d || i >= n) {
            return Err(format!("a center index out of range of {n} centers"));
        }
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        let fits_finite = self.fits.iter().all(|(c, w)| finite(c) && finite(w));
        if !finite(&self.centers) || !finite(&self.weights) || !fits_finite {
            return Err("non-finite centers or weights".into());
        }
        Ok(())
    }

    /// Adds `w` (length `n_actions`) at center `z`.
    fn add(&mut self, z: &[f32], w: &[f32]) {
        if self.kernel == Kernel::Dirac {
            let key: Vec<u32> = z.iter().map(|v| v.to_bits()).collect();
            if let Some(&i) = self.index.get(&key) {
                let row = &mut self.weights[i * self.n_actions..(i + 1) * self.n_actions];
                // Sum in f64, store in f32 (as the checkpoint does).
                for (r, x) in row.iter_mut().zip(w) {
                    *r = (f64::from(*r) + f64::from(*x)) as f32;
                }
                return;
            }
            self.index.insert(key, self.len());
        }
        self.centers.extend_from_slice(z);
        self.weights.extend_from_slice(w);
    }

    /// `η Σ_t q_t(x, ·)`.
    fn exponent(&self, x: &[f32]) -> Vec<f64> {
        let na = self.n_actions;
        let mut out = vec![0.0; na];
        if self.kernel == Kernel::Dirac {
            let key: Vec<u32> = x.iter().map(|v| v.to_bits()).collect();
            if let Some(&i) = self.index.get(&key) {
                for (o, w) in out.iter_mut().zip(&self.weights[i * na..(i + 1) * na]) {
                    *o = f64::from(*w);
                }
            }
            return out;
        }
        let x64: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let mut z = vec![0.0; self.dim];
        for j in 0..self.len() {
            for (zd, c) in z
                .iter_mut()
                .zip(&self.centers[j * self.dim..(j + 1) * self.dim])
            {
                *zd = f64::from(*c);
            }
            let k = self.kernel.eval(&x64, &z);
            if k == 0.0 {
                continue;
            }
            for (o, w) in out.iter_mut().zip(&self.weights[j * na..(j + 1) * na]) {
                *o += k * f64::from(*w);
            }
        }
        out
    }
}

/// The policy expansion as a Burn module, so it saves like every other checkpoint.
#[derive(Module, Debug)]
pub struct PowrModule {
    /// Kernel centers `[N, d]` (the landmarks of every refit).
    pub centers: Param<Tensor<2>>,
    /// Exponent weights `[N, A]`: `η Σ_t q_t(x, a) = Σ_j k(x, centers_j)·weights[j, a]`.
    pub weights: Param<Tensor<2>>,
    /// Gaussian bandwidths `[d]` (zeros for the Dirac kernel).
    pub bandwidths: Param<Tensor<1>>,
}

/// Checkpoint metadata key: number of centers.
const CENTERS_KEY: &str = "powr.centers";

/// The POWR agent (Discrete actions; Discrete or Box observations).
pub struct Powr {
    config: PowrConfig,
    info: AgentInfo,
    kernel: Kernel,
    dim: usize,
    n_actions: usize,
    data: TransitionSet,
    policy: PolicyExpansion,
    /// `η Σ_t q_t` at the next state of each data row (valid for the first rows).
    next_exponent: Vec<f64>,
    rng: Xoshiro256PlusPlus,
    episodes_since_fit: usize,
    fits: u64,
    device: Device,
}

impl Powr {
    /// Algorithm id.
    pub const ID: &'static str = "powr";

    /// A fresh agent for an env with `Discrete` actions.
    pub fn new(config: PowrConfig, env: &dyn Env, device: &Device) -> Result<Self> {
        let info = AgentInfo::new(Self::ID, env, config.seed)?;
        Self::build(config, info, device)
    }

    fn build(config: PowrConfig, info: AgentInfo, device: &Device) -> Result<Self> {
        config.validate()?;
        let Some(n_actions) = info.action_space.n() else {
            return Err(Error::UnsupportedSpace {
                algorithm: Self::ID.into(),
                what: format!(
                    "{} actions (POWR needs Discrete actions)",
                    info.action_space
                ),
            });
        };
        let dim = info.observation_space.flat_dim();
        let kernel = config.kernel()?;
        kernel.check_dim(dim).map_err(|e| ConfigError::Invalid {
            field: "bandwidths".into(),
            message: e.to_string(),
        })?;
        Ok(Self {
            rng: Xoshiro256PlusPlus::seed_from_u64(config.seed),
            data: TransitionSet::new(dim),
            policy: PolicyExpansion::new(kernel.clone(), dim, n_actions),
            next_exponent: Vec::new(),
            kernel,
            dim,
            n_actions,
            config,
            info,
            episodes_since_fit: 0,
            fits: 0,
            device: device.clone().inner(),
        })
    }

    /// The config.
    pub fn config(&self) -> &PowrConfig {
        &self.config
    }

    /// Transitions recorded so far (absorbing self-loops included).
    pub fn transitions(&self) -> f64 {
        self.data.total()
    }

    /// World-model fits so far.
    pub fn fits(&self) -> u64 {
        self.fits
    }

    /// Centers in the policy's kernel expansion.
    pub fn centers(&self) -> usize {
        self.policy.len()
    }

    /// The policy `π(·|x) = softmax(η Σ_t q_t(x, ·))`.
    pub fn probabilities(&self, observation: &[f32]) -> Result<Vec<f64>> {
        check_observation(observation, self.dim)?;
        let mut p = self.policy.exponent(observation);
        softmax_in_place(&mut p);
        Ok(p)
    }

    /// Refits the world model on all data and runs the PMD iterations on it; returns
    /// `(seconds, landmarks)`.
    pub fn refit(&mut self) -> Result<(f64, usize)> {
        let start = Instant::now();
        let pairs = self.data.distinct_pairs();
        let m = self.config.landmarks.min(pairs);
        if m == 0 {
            return Err(Error::from(KernelError::Empty {
                what: "transitions",
            }));
        }
        // Nyström: m distinct (x, a) pairs uniformly without replacement (partial Fisher–Yates).
        let mut order: Vec<usize> = (0..pairs).collect();
        for i in 0..m {
            let j = self.rng.random_range(i..pairs);
            order.swap(i, j);
        }
        let rows: Vec<usize> = order[..m].iter().map(|&p| self.data.pair_row(p)).collect();
        let landmarks = Landmarks::from_rows(&self.data, &rows);
        let fit = FitConfig {
            lambda: self.config.lambda,
            jitter: self.config.jitter,
            eigen_cap: self.config.eigen_cap,
        };
        let model = WorldModel::fit(&self.data, landmarks, &self.kernel, self.n_actions, &fit)?;

        // η Σ q of the earlier fits at every next state (cached for rows seen at earlier fits).
        let (na, n_rows) = (self.n_actions, self.data.rows());
        for u in self.next_exponent.len() / na..n_rows {
            let x: Vec<f32> = self
                .data
                .next_states()
                .row(u)
                .iter()
                .map(|&v| v as f32)
                .collect();
            self.next_exponent.extend(self.policy.exponent(&x));
        }
        let k_ts = model.next_state_kernel();
        let acts = model.landmarks().actions.clone();
        let mut cumulative = Mat::<f64>::zeros(m, na);
        for _ in 0..self.config.pmd_iterations {
            let step = k_ts * &cumulative;
            let mut policy = Mat::<f64>::zeros(n_rows, na);
            let mut row = vec![0.0; na];
            for u in 0..n_rows {
                for (a, r) in row.iter_mut().enumerate() {
                    *r = self.next_exponent[u * na + a] + self.config.eta * step[(u, a)];
                }
                softmax_in_place(&mut row);
                for (a, p) in row.iter().enumerate() {
                    policy[(u, a)] = *p;
                }
            }
            let c = model.q_coefficients(policy.as_ref(), self.config.gamma)?;
            for (j, cj) in c.iter().enumerate() {
                cumulative[(j, acts[j])] += cj;
            }
        }
        // Fold this fit's η Σ q into the policy (in f32) and into the next-state cache.
        let weights = Mat::<f64>::from_fn(m, na, |j, a| {
            f64::from((self.config.eta * cumulative[(j, a)]) as f32)
        });
        let states = &model.landmarks().states;
        let z: Vec<f32> = states.values().iter().map(|&v| v as f32).collect();
        let w: Vec<f32> = (0..m)
            .flat_map(|j| (0..na).map(move |a| (j, a)))
            .map(|(j, a)| weights[(j, a)] as f32)
            .collect();
        let dropped = self.policy.push_fit(z, w, self.config.q_memories);
        if self.kernel == Kernel::Dirac || dropped {
            // Merged centers sum in f32, and a dropped fit leaves the window: recompute.
            self.next_exponent.clear();
        } else {
            let step = k_ts * &weights;
            for u in 0..n_rows {
                for a in 0..na {
                    self.next_exponent[u * na + a] += step[(u, a)];
                }
            }
        }
        self.fits += 1;
        Ok((start.elapsed().as_secs_f64(), m))
    }

    fn module(&self) -> PowrModule {
        // An untrained policy is stored as one center with zero weights (the same uniform π).
        let (centers, weights, n) = if self.policy.len() == 0 {
            (vec![0.0; self.dim], vec![0.0; self.n_actions], 1)
        } else {
            (
                self.policy.centers.clone(),
                self.policy.weights.clone(),
                self.policy.len(),
            )
        };
        let bandwidths: Vec<f32> = match &self.kernel {
            Kernel::Dirac => vec![0.0; self.dim],
            Kernel::Gaussian { bandwidths } => bandwidths.iter().map(|&b| b as f32).collect(),
        };
        let t2 = |v: Vec<f32>, cols: usize| {
            Param::from_tensor(Tensor::from_data(
                TensorData::new(v, [n, cols]),
                &self.device,
            ))
        };
        PowrModule {
            centers: t2(centers, self.dim),
            weights: t2(weights, self.n_actions),
            bandwidths: Param::from_tensor(Tensor::from_data(
                TensorData::new(bandwidths, [self.dim]),
                &self.device,
            )),
        }
    }

    /// Rebuilds a saved agent with its policy (the data and world model are not saved: a
    /// loaded agent acts as the saved one did and, trained further, starts a new dataset).
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        let ckpt = Checkpoint::read(path)?;
        let (info, config) = AgentInfo::read(&ckpt, Self::ID)?;
        let n: usize = ckpt.metadata.get_json(CENTERS_KEY)?;
        let stored = ckpt
            .shape("centers")
            .and_then(|shape| shape.first().copied());
        if stored != Some(n) {
            return Err(Error::Checkpoint(CheckpointError::BadMetadata {
                path: path.to_path_buf(),
                key: CENTERS_KEY.into(),
                message: match stored {
                    Some(rows) => format!("{n} centers, but the `centers` tensor has {rows} rows"),
                    None => format!("{n} centers, but the file has no `centers` tensor"),
                },
            }));
        }
        let mut agent = Self::build(config, info, device)?;
        let template = {
            let dev = agent.device.clone();
            let z = |r: usize, c: usize| {
                Param::from_tensor(Tensor::from_data(
                    TensorData::new(vec![0.0f32; r * c], [r, c]),
                    &dev,
                ))
            };
            PowrModule {
                centers: z(n, agent.dim),
                weights: z(n, agent.n_actions),
                bandwidths: Param::from_tensor(Tensor::from_data(
                    TensorData::new(vec![0.0f32; agent.dim], [agent.dim]),
                    &dev,
                )),
            }
        };
        let loaded = ckpt.load_into(template)?;
        let centers = to_vec(loaded.centers.val());
        let weights = to_vec(loaded.weights.val());
        let (d, na) = (agent.dim, agent.n_actions);
        if centers.iter().chain(&weights).any(|v| !v.is_finite()) {
            return Err(Error::Checkpoint(CheckpointError::Architecture {
                path: path.to_path_buf(),
                message: "non-finite centers or weights".into(),
            }));
        }
        for j in 0..n {
            agent
                .policy
                .add(&centers[j * d..(j + 1) * d], &weights[j * na..(j + 1) * na]);
        }
        Ok(agent)
    }
}

impl Agent for Powr {
    fn info(&self) -> &AgentInfo {
        &self.info
    }

    fn act(&mut self, observation: &[f32], deterministic: bool) -> Result<Action> {
        // A discrete state that is no index lies outside every center's support and would act
        // on all-zero scores.
        check_observation_of(&self.info.observation_space, observation)?;
        let exponent = self.policy.exponent(observation);
        if deterministic {
            return Ok(Action::Discrete(argmax(&exponent)));
        }
        let mut p = exponent;
        softmax_in_place(&mut p);
        let mut u = self.rng.random::<f64>();
        for (a, pa) in p.iter().enumerate() {
            if u < *pa {
                return Ok(Action::Discrete(a));
            }
            u -= pa;
        }
        Ok(Action::Discrete(self.n_actions - 1))
    }

    fn inspect(&mut self, observation: &[f32]) -> Result<ActInfo> {
        check_observation_of(&self.info.observation_space, observation)?;
        let exponent = self.policy.exponent(observation);
        Ok(ActInfo {
            action: vec![argmax(&exponent) as f32],
            // Σ_t q_t(x, ·): the PMD's summed action values.
            q_values: Some(
                exponent
                    .iter()
                    .map(|e| (e / self.config.eta) as f32)
                    .collect(),
            ),
            mean: None,
        })
    }

    fn observe(&mut self, e: &Experience<'_>) -> Result<Vec<Loss>> {
        check_observation(e.observation, self.dim)?;
        check_observation(e.next_observation, self.dim)?;
        let Action::Discrete(a) = *e.action else {
            return Err(Error::UnsupportedSpace {
                algorithm: Self::ID.into(),
                what: "a continuous action".into(),
            });
        };
        let x: Vec<f64> = e.observation.iter().map(|&v| f64::from(v)).collect();
        let x2: Vec<f64> = e.next_observation.iter().map(|&v| f64::from(v)).collect();
        self.data.add(&x, a, &x2, e.reward)?;
        if e.terminated {
            for b in 0..self.n_actions {
                self.data.add(&x2, b, &x2, 0.0)?;
            }
        }
        self.info.steps += 1;
        if !(e.terminated || e.truncated) {
            return Ok(Vec::new());
        }
        self.episodes_since_fit += 1;
        let due = if self.fits == 0 {
            self.config.warmup_episodes
        } else {
            self.config.episodes_per_refit
        };
        if self.episodes_since_fit < due {
            return Ok(Vec::new());
        }
        self.episodes_since_fit = 0;
        let (seconds, m) = self.refit()?;
        Ok(vec![
            ("refit_s", seconds),
            ("landmarks", m as f64),
            ("transitions", self.data.total()),
        ])
    }

    fn loss_names(&self) -> Vec<&'static str> {
        vec!["refit_s", "landmarks", "transitions"]
    }

    fn write_checkpoint(&self, path: &Path, layout: Layout) -> Result<()> {
        let mut metadata = self.info.metadata(&self.config);
        metadata.insert_json(CENTERS_KEY, &self.policy.len().max(1));
        Ok(checkpoint::write(&self.module(), &metadata, path, layout)?)
    }

    fn non_finite_parameter(&self) -> Option<String> {
        first_non_finite(&self.module())
    }

    fn save_training_state(&self, state: &mut TrainingState) -> Result<()> {
        // Everything is host data: the merged transitions (the world model's training set),
        // the policy's kernel expansion and its cached exponents, counters and the stream.
        state.put_value("agent.steps", &self.info.steps);
        state.put_value("agent.rng", &self.rng);
        state.put_value("agent.data", &self.data);
        state.put_value("agent.policy", &self.policy);
        state.put_value("agent.next_exponent", &self.next_exponent);
        state.put_value("agent.episodes_since_fit", &self.episodes_since_fit);
        state.put_value("agent.fits", &self.fits);
        Ok(())
    }

    fn load_training_state(&mut self, state: &TrainingState) -> Result<()> {
        let data: TransitionSet = state.value("agent.data")?;
        let policy: PolicyExpansion = state.value("agent.policy")?;
        if policy.kernel != self.kernel
            || policy.dim != self.dim
            || policy.n_actions != self.n_actions
        {
            return Err(Error::Resume(
                "the saved POWR policy has another kernel or other spaces than the agent".into(),
            ));
        }
        policy
            .check()
            .map_err(|why| Error::Resume(format!("the saved POWR policy: {why}")))?;
        data.check(self.dim, self.n_actions)
            .map_err(|why| Error::Resume(format!("the saved POWR data: {why}")))?;
        let next_exponent: Vec<f64> = state.value("agent.next_exponent")?;
        // The cache holds whole rows of `n_actions` values for rows of the data.
        if !next_exponent.len().is_multiple_of(self.n_actions)
            || next_exponent.len() > data.rows() * self.n_actions
            || next_exponent.iter().any(|v| !v.is_finite())
        {
            return Err(Error::Resume(format!(
                "the saved POWR next-state cache of {} values does not fit {} rows of {} actions",
                next_exponent.len(),
                data.rows(),
                self.n_actions
            )));
        }
        self.info.steps = state.value("agent.steps")?;
        self.rng = state.value("agent.rng")?;
        self.next_exponent = next_exponent;
        self.episodes_since_fit = state.value("agent.episodes_since_fit")?;
        self.fits = state.value("agent.fits")?;
        self.data = data;
        self.policy = policy;
        Ok(())
    }
}

/// A tabular policy `π[s][a]`.
pub type TabularPolicy = Vec<Vec<f64>>;

/// Exact policy evaluation on a known finite MDP: solves `(I − γP_π) q = r` over all
/// (state, action) pairs, with `r(s, a) = Σ p·r` and `P_π[(s,a), (s',a')] = Σ p·(1 − d)·π(a'|s')`.
pub fn policy_evaluation(
    env: &TabularEnv,
    policy: &TabularPolicy,
    gamma: f64,
) -> Result<Vec<Vec<f64>>, KernelError> {
    let (ns, na) = (env.n_states(), env.n_actions());
    if policy.len() != ns || policy.iter().any(|r| r.len() != na) {
        return Err(KernelError::Shape {
            what: "tabular policy (states × actions)",
            expected: ns * na,
            got: policy.iter().map(Vec::len).sum(),
        });
    }
    let n = ns * na;
    let mut a = Mat::<f64>::identity(n, n);
    let mut r = Mat::<f64>::zeros(n, 1);
    for s in 0..ns {
        for u in 0..na {
            let i = s * na + u;
            for t in env.transitions(s, u) {
                r[(i, 0)] += t.probability * t.reward;
                if !t.terminated {
                    for (u2, p2) in policy[t.next_state].iter().enumerate() {
                        a[(i, t.next_state * na + u2)] -= gamma * t.probability * p2;
                    }
                }
            }
        }
    }
    let q = lu_solve(a.as_ref(), r.as_ref())?;
    Ok((0..ns)
        .map(|s| (0..na).map(|u| q[(s * na + u, 0)]).collect())
        .collect())
}

/// PMD with exact action values on a known finite MDP, from the uniform policy:
/// `π_{t+1} = softmax(η Σ_{s≤t} q_{π_s})`. Returns the policy after `iterations` steps.
pub fn exact_pmd(
    env: &TabularEnv,
    gamma: f64,
    eta: f64,
    iterations: usize,
) -> Result<TabularPolicy, KernelError> {
    let (ns, na) = (env.n_states(), env.n_actions());
    let mut exponent = vec![vec![0.0; na]; ns];
    let mut policy = vec![vec![1.0 / na as f64; na]; ns];
    for _ in 0..iterations {
        let q = policy_evaluation(env, &policy, gamma)?;
        for s in 0..ns {
            for u in 0..na {
                exponent[s][u] += eta * q[s][u];
            }
            policy[s] = exponent[s].clone();
            softmax_in_place(&mut policy[s]);
        }
    }
    Ok(policy)
}
