//! Vectorised environments: N copies of one env stepped as a batch (Gymnasium's `VectorEnv`,
//! Stable-Baselines3's `VecEnv`).
//!
//! Observations come back as one flat row-major array (`N × obs_dim`), rewards, `terminated`
//! and `truncated` as arrays of N.
//!
//! **Autoreset** is Gymnasium 1.x's *same-step* mode (and SB3's): when copy `i` ends its
//! episode on a step, it is reset within that step, row `i` of the returned observations is
//! the first observation of its new episode, and the last observation of the finished one is
//! kept in [`VecStep::final_observations`]`[i]` (SB3's `infos[i]["terminal_observation"]`).
//! A learner bootstraps a truncated episode from that final observation, never from the reset
//! one. A reset after the end draws from the copy's own random stream (`reset(None)`).
//!
//! **Seeds**: `reset(Some(s))` seeds copy `i` with `s + i`, as Gymnasium's `reset(seed=s)` on
//! a vector env does.
//!
//! **Threads**: [`VecEnv::with_threads`] splits the copies into one contiguous block per
//! thread, each block stepped in one tight loop; the results are the same arrays as the
//! single-thread mode's, since every copy only touches its own state.

use rayon::prelude::*;

use super::{Action, Env, EnvError, EnvSpec, Space, Step, make_from_spec};

/// What one batched [`VecEnv::step`] returns.
#[derive(Clone, Debug, PartialEq)]
pub struct VecStep {
    /// `N × obs_dim`, row-major: each copy's observation after the step (after its reset for
    /// a copy whose episode ended).
    pub observations: Vec<f32>,
    /// Each copy's reward.
    pub rewards: Vec<f64>,
    /// Each copy reached a terminal state.
    pub terminated: Vec<bool>,
    /// Each copy hit a time limit.
    pub truncated: Vec<bool>,
    /// For each copy whose episode ended on this step, its last observation (before the
    /// reset); `None` for the others.
    pub final_observations: Vec<Option<Vec<f32>>>,
}

impl VecStep {
    /// Whether copy `i`'s episode ended on this step.
    pub fn done(&self, i: usize) -> bool {
        self.terminated[i] || self.truncated[i]
    }

    /// The true next observation of copy `i`: its final observation if its episode ended,
    /// else its row of [`observations`](VecStep::observations).
    pub fn next_observation(&self, i: usize) -> &[f32] {
        match &self.final_observations[i] {
            Some(last) => last,
            None => {
                let d = self.observations.len() / self.rewards.len();
                &self.observations[i * d..(i + 1) * d]
            }
        }
    }
}

/// One copy of the env: the caller's own (borrowed) or one the vector env made.
enum Copy<'a> {
    Borrowed(&'a mut dyn Env),
    Owned(Box<dyn Env>),
}

impl Copy<'_> {
    fn env(&mut self) -> &mut dyn Env {
        match self {
            Copy::Borrowed(env) => &mut **env,
            Copy::Owned(env) => env.as_mut(),
        }
    }

    fn env_ref(&self) -> &dyn Env {
        match self {
            Copy::Borrowed(env) => &**env,
            Copy::Owned(env) => env.as_ref(),
        }
    }
}

/// One copy's outcome of a step, autoreset applied.
struct CopyStep {
    step: Step,
    /// The reset observation when the episode ended (then `step.observation` is the final one).
    reset_observation: Option<Vec<f32>>,
}

fn step_copy(env: &mut dyn Env, action: &Action) -> Result<CopyStep, EnvError> {
    let step = env.step(action)?;
    let reset_observation = step.done().then(|| env.reset(None));
    Ok(CopyStep {
        step,
        reset_observation,
    })
}

/// N copies of an env with one observation and action space, stepped as a batch.
pub struct VecEnv<'a> {
    copies: Vec<Copy<'a>>,
    observation_space: Space,
    action_space: Space,
    pool: Option<rayon::ThreadPool>,
}

impl<'a> VecEnv<'a> {
    /// A vector env over `envs` (at least one; all with the same spaces).
    pub fn new(envs: Vec<Box<dyn Env>>) -> Result<VecEnv<'static>, EnvError> {
        VecEnv::from_copies(envs.into_iter().map(Copy::Owned).collect())
    }

    /// `n` copies of the env `spec` describes ([`make_from_spec`]).
    pub fn from_spec(spec: &EnvSpec, n: usize) -> Result<VecEnv<'static>, EnvError> {
        check_count(n, &spec.id)?;
        let envs = (0..n)
            .map(|_| make_from_spec(spec))
            .collect::<Result<Vec<_>, _>>()?;
        VecEnv::new(envs)
    }

    /// `n` copies of the registered env `id` (with its time limit, as [`super::make`]).
    pub fn make(id: &str, n: usize) -> Result<VecEnv<'static>, EnvError> {
        check_count(n, id)?;
        let envs = (0..n)
            .map(|_| super::make(id))
            .collect::<Result<Vec<_>, _>>()?;
        VecEnv::new(envs)
    }

    /// `env` as copy 0 and `n − 1` more made from its spec: what the training loop steps when
    /// an agent collects from `n` envs. An env the registry cannot make again (a user's own)
    /// works for `n = 1` only; build a [`VecEnv::new`] of its copies instead.
    pub fn around(env: &'a mut dyn Env, n: usize) -> Result<VecEnv<'a>, EnvError> {
        let spec = env.spec();
        check_count(n, &spec.id)?;
        let mut copies = vec![Copy::Borrowed(env)];
        for _ in 1..n {
            copies.push(Copy::Owned(make_from_spec(&spec).map_err(|e| {
                EnvError::InvalidArgument {
                    env: spec.id.clone(),
                    message: format!(
                        "{n} copies were asked for and this env cannot be made again from its \
                         spec ({e}); give the loop a VecEnv of your own copies"
                    ),
                }
            })?));
        }
        VecEnv::from_copies(copies)
    }

    fn from_copies(copies: Vec<Copy<'a>>) -> Result<Self, EnvError> {
        let Some(first) = copies.first() else {
            return Err(EnvError::NoCopies);
        };
        let observation_space = first.env_ref().observation_space().clone();
        let action_space = first.env_ref().action_space().clone();
        for (index, copy) in copies.iter().enumerate().skip(1) {
            let env = copy.env_ref();
            for (role, ours, theirs) in [
                ("observation", &observation_space, env.observation_space()),
                ("action", &action_space, env.action_space()),
            ] {
                if ours != theirs {
                    return Err(EnvError::CopiesDiffer {
                        index,
                        role,
                        first: ours.to_string(),
                        other: theirs.to_string(),
                    });
                }
            }
        }
        Ok(Self {
            copies,
            observation_space,
            action_space,
            pool: None,
        })
    }

    /// Steps the copies on `threads` threads (1: on the caller's thread, the default). The
    /// arrays are the same in both modes.
    pub fn with_threads(mut self, threads: usize) -> Result<Self, EnvError> {
        if !(1..=1024).contains(&threads) {
            return Err(EnvError::InvalidArgument {
                env: self.spec().id,
                message: format!("threads must be in 1..=1024, got {threads}"),
            });
        }
        self.pool = match threads {
            1 => None,
            _ => Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .map_err(|e| EnvError::InvalidArgument {
                        env: self.spec().id,
                        message: format!("cannot start {threads} threads: {e}"),
                    })?,
            ),
        };
        Ok(self)
    }

    /// Number of copies N.
    pub fn len(&self) -> usize {
        self.copies.len()
    }

    /// Always false: a vector env has at least one copy.
    pub fn is_empty(&self) -> bool {
        self.copies.is_empty()
    }

    /// Threads the copies are stepped on.
    pub fn threads(&self) -> usize {
        self.pool.as_ref().map_or(1, |p| p.current_num_threads())
    }

    /// The spec of copy 0.
    pub fn spec(&self) -> EnvSpec {
        self.copies[0].env_ref().spec()
    }

    /// The observation space of every copy.
    pub fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    /// The action space of every copy.
    pub fn action_space(&self) -> &Space {
        &self.action_space
    }

    /// Copy `i` (for evaluation or inspection; stepping it by hand desynchronises the batch).
    pub fn copy_mut(&mut self, i: usize) -> &mut dyn Env {
        self.copies[i].env()
    }

    /// Every copy's [`Env::action_mask`] for its current state, `N × n` flags, or `None` if
    /// the env has no masks. A copy with a mask of another length, or none where the others
    /// have one, is an error.
    pub fn action_masks(&self) -> Result<Option<Vec<bool>>, EnvError> {
        let n = self.action_space.n().unwrap_or(0);
        let mut masks = Vec::new();
        let mut any = false;
        for (i, copy) in self.copies.iter().enumerate() {
            match copy.env_ref().action_mask() {
                Some(mask) if mask.len() == n => {
                    any = true;
                    masks.extend(mask);
                }
                None if !any && i == 0 => return Ok(None),
                other => {
                    return Err(EnvError::InvalidArgument {
                        env: self.spec().id,
                        message: format!(
                            "copy {i} gave an action mask of {:?} flags where {} were expected",
                            other.map(|m| m.len()),
                            n
                        ),
                    });
                }
            }
        }
        Ok(Some(masks))
    }

    /// Resets every copy: `Some(s)` seeds copy `i` with `s + i`. Returns `N × obs_dim`
    /// observations.
    pub fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        let mut observations = Vec::new();
        for (i, copy) in self.copies.iter_mut().enumerate() {
            observations.extend(copy.env().reset(seed.map(|s| s.wrapping_add(i as u64))));
        }
        observations
    }

    /// One action per copy; copies whose episode ends are reset in the same step (see the
    /// module doc). A batch of the wrong size, or an invalid action for any copy, is an error.
    pub fn step(&mut self, actions: &[Action]) -> Result<VecStep, EnvError> {
        let n = self.copies.len();
        if actions.len() != n {
            return Err(EnvError::BatchSize {
                expected: n,
                got: actions.len(),
            });
        }
        let outcomes: Vec<Result<CopyStep, EnvError>> = match &self.pool {
            None => self
                .copies
                .iter_mut()
                .zip(actions)
                .map(|(copy, action)| step_copy(copy.env(), action))
                .collect(),
            Some(pool) => {
                // One contiguous block of copies per thread, stepped in one loop.
                let block = n.div_ceil(pool.current_num_threads());
                let copies = &mut self.copies;
                pool.install(|| {
                    copies
                        .par_chunks_mut(block)
                        .zip(actions.par_chunks(block))
                        .flat_map_iter(|(copies, actions)| {
                            copies
                                .iter_mut()
                                .zip(actions)
                                .map(|(copy, action)| step_copy(copy.env(), action))
                                .collect::<Vec<_>>()
                        })
                        .collect()
                })
            }
        };
        let d = self.observation_space.flat_dim();
        let mut out = VecStep {
            observations: Vec::with_capacity(n * d),
            rewards: Vec::with_capacity(n),
            terminated: Vec::with_capacity(n),
            truncated: Vec::with_capacity(n),
            final_observations: Vec::with_capacity(n),
        };
        for outcome in outcomes {
            let CopyStep {
                step,
                reset_observation,
            } = outcome?;
            out.rewards.push(step.reward);
            out.terminated.push(step.terminated);
            out.truncated.push(step.truncated);
            match reset_observation {
                Some(reset) => {
                    out.observations.extend(reset);
                    out.final_observations.push(Some(step.observation));
                }
                None => {
                    out.observations.extend(step.observation);
                    out.final_observations.push(None);
                }
            }
        }
        Ok(out)
    }

    /// [`step`](VecEnv::step) with the actions as one flat array (`N × action_dim`; one index
    /// per copy for a Discrete space).
    pub fn step_flat(&mut self, actions: &[f32]) -> Result<VecStep, EnvError> {
        let n = self.copies.len();
        let d = self.action_space.flat_dim();
        if actions.len() != n * d {
            return Err(EnvError::BatchSize {
                expected: n * d,
                got: actions.len(),
            });
        }
        let actions = actions
            .chunks_exact(d)
            .map(|a| Action::from_slice(&self.action_space, a))
            .collect::<Result<Vec<_>, _>>()?;
        self.step(&actions)
    }
}

fn check_count(n: usize, id: &str) -> Result<(), EnvError> {
    match n {
        0 => Err(EnvError::NoCopies),
        n if n > MAX_COPIES => Err(EnvError::InvalidArgument {
            env: id.into(),
            message: format!("{n} copies is more than {MAX_COPIES}"),
        }),
        _ => Ok(()),
    }
}

/// The most copies a vector env is made with (EnvPool's largest batches are in the
/// thousands; beyond this a count is a typo).
pub const MAX_COPIES: usize = 65_536;
