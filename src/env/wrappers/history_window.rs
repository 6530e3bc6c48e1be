use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::env::{Action, Env, EnvError, EnvSpec, Space, Step};

/// How a [`HistoryWindow`] observation is laid out: `len` tokens, oldest first, each
/// `[observation (obs_dim), previous action (act_dim), valid (1)]`. A discrete previous action
/// is one-hot; the previous action of an episode's first step is all zeros. Slots before the
/// episode start are all zeros with `valid = 0`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct HistoryLayout {
    /// Window length L.
    pub len: usize,
    /// Components of one observation.
    pub obs_dim: usize,
    /// Components of one encoded action.
    pub act_dim: usize,
}

impl HistoryLayout {
    /// For an env with these spaces.
    pub fn new(len: usize, observation_space: &Space, action_space: &Space) -> Self {
        Self {
            len,
            obs_dim: observation_space.flat_dim(),
            act_dim: encoded_action_dim(action_space),
        }
    }

    /// Components of one token.
    pub fn token_dim(&self) -> usize {
        self.obs_dim + self.act_dim + 1
    }

    /// Length of the whole flat window.
    pub fn flat_dim(&self) -> usize {
        self.len * self.token_dim()
    }

    /// Token `i` (0 = oldest) of a flat window.
    pub fn token<'a>(&self, window: &'a [f32], i: usize) -> &'a [f32] {
        let d = self.token_dim();
        &window[i * d..(i + 1) * d]
    }

    /// The validity flag of each token.
    pub fn valid(&self, window: &[f32]) -> Vec<bool> {
        (0..self.len)
            .map(|i| self.token(window, i)[self.token_dim() - 1] > 0.5)
            .collect()
    }

    /// The newest observation (token `len − 1`).
    pub fn current_observation<'a>(&self, window: &'a [f32]) -> &'a [f32] {
        &self.token(window, self.len - 1)[..self.obs_dim]
    }
}

/// Length of an action encoded as a token component (one-hot for Discrete).
pub fn encoded_action_dim(space: &Space) -> usize {
    match space {
        Space::Discrete(n) => *n,
        Space::Box { .. } => space.flat_dim(),
    }
}

/// Writes `action` in the token encoding into `out`: one-hot for Discrete, clipped to the
/// bounds (what the env applies) for Box.
pub fn encode_action(space: &Space, action: &Action, out: &mut [f32]) {
    out.iter_mut().for_each(|v| *v = 0.0);
    match (action, space.bounds()) {
        (Action::Discrete(a), _) => out[*a] = 1.0,
        (Action::Continuous(v), Some((low, high))) => {
            for (o, (x, (lo, hi))) in out.iter_mut().zip(v.iter().zip(low.iter().zip(high))) {
                *o = x.clamp(*lo, *hi);
            }
        }
        (Action::Continuous(v), None) => out.copy_from_slice(v),
    }
}

/// Presents the last L (observation, previous action) pairs as one flat observation — the
/// input of window encoders (μLV-Rep's transformer) and of frame-stack baselines. See
/// [`HistoryLayout`] for the layout.
#[derive(Clone, Debug)]
pub struct HistoryWindow<E> {
    inner: E,
    layout: HistoryLayout,
    tokens: VecDeque<Vec<f32>>,
    observation_space: Space,
}

/// The longest history window (far beyond what attention over windows is used for, and small
/// enough that a window's buffers cannot exhaust memory).
pub const MAX_WINDOW: usize = 4096;

impl<E: Env> HistoryWindow<E> {
    /// Wraps `inner` with a window of `len ≥ 1` steps.
    pub fn new(inner: E, len: usize) -> Result<Self, EnvError> {
        if !(1..=MAX_WINDOW).contains(&len) {
            return Err(EnvError::InvalidArgument {
                env: inner.spec().id,
                message: format!("history window length {len} is not in 1..={MAX_WINDOW}"),
            });
        }
        let layout = HistoryLayout::new(len, inner.observation_space(), inner.action_space());
        let (obs_low, obs_high) = match inner.observation_space() {
            Space::Box { low, high, .. } => (low.clone(), high.clone()),
            Space::Discrete(n) => (vec![0.0], vec![(*n - 1) as f32]),
        };
        let (act_low, act_high) = match inner.action_space() {
            Space::Box { low, high, .. } => (low.clone(), high.clone()),
            Space::Discrete(n) => (vec![0.0; *n], vec![1.0; *n]),
        };
        let token = |bound_obs: &[f32], bound_act: &[f32], flag: f32| {
            let mut t = Vec::with_capacity(layout.token_dim());
            // Padding slots hold zeros, so zero must lie inside the bounds.
            t.extend(
                bound_obs
                    .iter()
                    .map(|&b| if flag > 0.0 { b.max(0.0) } else { b.min(0.0) }),
            );
            t.extend(
                bound_act
                    .iter()
                    .map(|&b| if flag > 0.0 { b.max(0.0) } else { b.min(0.0) }),
            );
            t.push(flag);
            t
        };
        let low: Vec<f32> = (0..len)
            .flat_map(|_| token(&obs_low, &act_low, 0.0))
            .collect();
        let high: Vec<f32> = (0..len)
            .flat_map(|_| token(&obs_high, &act_high, 1.0))
            .collect();
        Ok(Self {
            inner,
            layout,
            tokens: VecDeque::with_capacity(len),
            observation_space: Space::bounded(low, high),
        })
    }

    /// The layout of the observations this wrapper produces.
    pub fn layout(&self) -> HistoryLayout {
        self.layout
    }

    fn push(&mut self, obs: &[f32], previous_action: Option<&Action>) -> Vec<f32> {
        let mut token = vec![0.0; self.layout.token_dim()];
        token[..self.layout.obs_dim].copy_from_slice(obs);
        if let Some(a) = previous_action {
            encode_action(
                self.inner.action_space(),
                a,
                &mut token[self.layout.obs_dim..self.layout.obs_dim + self.layout.act_dim],
            );
        }
        token[self.layout.token_dim() - 1] = 1.0;
        if self.tokens.len() == self.layout.len {
            self.tokens.pop_front();
        }
        self.tokens.push_back(token);
        self.window()
    }

    fn window(&self) -> Vec<f32> {
        let mut out = vec![0.0; self.layout.flat_dim()];
        let pad = self.layout.len - self.tokens.len();
        let d = self.layout.token_dim();
        for (i, t) in self.tokens.iter().enumerate() {
            out[(pad + i) * d..(pad + i + 1) * d].copy_from_slice(t);
        }
        out
    }
}

impl<E: Env> Env for HistoryWindow<E> {
    fn spec(&self) -> EnvSpec {
        EnvSpec {
            history_window: Some(self.layout.len),
            ..self.inner.spec()
        }
    }

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn action_space(&self) -> &Space {
        self.inner.action_space()
    }

    fn action_mask(&self) -> Option<Vec<bool>> {
        self.inner.action_mask()
    }
    fn render(&self) -> Option<crate::env::render::Frame> {
        self.inner.render()
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        let obs = self.inner.reset(seed);
        self.tokens.clear();
        self.push(&obs, None)
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let mut step = self.inner.step(action)?;
        let obs = std::mem::take(&mut step.observation);
        step.observation = self.push(&obs, Some(action));
        Ok(step)
    }

    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        let obs = self.inner.set_state(state)?;
        self.tokens.clear();
        Ok(self.push(&obs, None))
    }
}
