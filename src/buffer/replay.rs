use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

use super::window_store::{WindowRef, WindowStore};
use crate::env::Space;
use crate::error::{Error, Result};
use crate::state::REPLAY_PREFIX;
use crate::state::TrainingState;

/// One stored transition `(s, a, r, s', terminated, truncated)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Transition<'a> {
    /// Observation before the action.
    pub observation: &'a [f32],
    /// The action as a flat vector (`[index]` for discrete actions).
    pub action: &'a [f32],
    /// Reward received.
    pub reward: f32,
    /// Observation after the action.
    pub next_observation: &'a [f32],
    /// The episode ended in a terminal state: do not bootstrap from `next_observation`.
    pub terminated: bool,
    /// The episode was cut by a time limit: bootstrap from `next_observation`.
    pub truncated: bool,
}

/// A stored transition, copied out of the buffer ([`ReplayBuffer::get`]).
#[derive(Clone, Debug, PartialEq)]
pub struct StoredTransition {
    /// Observation before the action.
    pub observation: Vec<f32>,
    /// The action as a flat vector.
    pub action: Vec<f32>,
    /// Reward received.
    pub reward: f32,
    /// Observation after the action.
    pub next_observation: Vec<f32>,
    /// The episode ended in a terminal state.
    pub terminated: bool,
    /// The episode was cut by a time limit.
    pub truncated: bool,
}

/// How a buffer keeps its observations.
#[derive(Clone, Debug)]
enum Observations {
    /// Each observation and next observation whole, one flat row each.
    Flat {
        observations: Vec<f32>,
        next_observations: Vec<f32>,
    },
    /// History windows with each token stored once ([`WindowStore`]), a reference per row.
    Windows {
        store: WindowStore,
        observations: Vec<WindowRef>,
        next_observations: Vec<WindowRef>,
    },
}

impl Observations {
    /// Appends row `i`'s observation (`next`: its next observation), `obs_dim` values, to
    /// `out`.
    fn write(&self, i: usize, next: bool, obs_dim: usize, out: &mut Vec<f32>) {
        match self {
            Self::Flat {
                observations,
                next_observations,
            } => {
                let rows = if next {
                    next_observations
                } else {
                    observations
                };
                out.extend_from_slice(&rows[i * obs_dim..(i + 1) * obs_dim]);
            }
            Self::Windows {
                store,
                observations,
                next_observations,
            } => {
                let refs = if next {
                    next_observations
                } else {
                    observations
                };
                store.write(refs[i], out);
            }
        }
    }
}

/// A sampled minibatch on the host, row-major, ready to become tensors.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReplayBatch {
    /// Rows in the batch.
    pub size: usize,
    /// `[size, obs_dim]`.
    pub observations: Vec<f32>,
    /// `[size, act_dim]`.
    pub actions: Vec<f32>,
    /// `[size]`.
    pub rewards: Vec<f32>,
    /// `[size, obs_dim]`.
    pub next_observations: Vec<f32>,
    /// `[size]`, 1.0 where the transition terminated (the TD target's `(1 − done)` mask).
    pub terminated: Vec<f32>,
}

/// A uniform replay ring buffer (Lin 1992; DQN's experience replay) with flat storage.
///
/// Storage is one flat `f32` array per field, so a batch is a gather of contiguous rows; a
/// buffer made [`with_history_window`](Self::with_history_window) keeps windowed observations
/// token by token instead (the same batches, a fraction of the memory). Sampling is uniform
/// with replacement from its own seeded stream, as Stable-Baselines3.
#[derive(Clone, Debug)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    observations: Observations,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    len: usize,
    next: usize,
    rng: Xoshiro256PlusPlus,
}

impl ReplayBuffer {
    /// An empty buffer holding at most `capacity` transitions; sampling is seeded by `seed`.
    /// Panics if `capacity` is 0 (a programming error: configs check `buffer_size` first).
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize, seed: u64) -> Self {
        assert!(capacity > 0, "replay capacity must be positive");
        Self {
            capacity,
            obs_dim,
            act_dim,
            // Storage grows as transitions arrive: an agent loaded to act or evaluate never
            // allocates its training buffer.
            observations: Observations::Flat {
                observations: Vec::new(),
                next_observations: Vec::new(),
            },
            actions: Vec::new(),
            rewards: Vec::new(),
            terminated: Vec::new(),
            truncated: Vec::new(),
            len: 0,
            next: 0,
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
        }
    }

    /// The same empty buffer keeping observations that are [`HistoryWindow`]s of
    /// `window_len` tokens (an env's [`EnvSpec::history_window`]) token by token: each new
    /// token once instead of 2L times, the batches bit for bit the same. `None`, a window of
    /// one, or an observation length that is not a whole number of tokens keeps flat rows.
    ///
    /// [`HistoryWindow`]: crate::env::wrappers::HistoryWindow
    /// [`EnvSpec::history_window`]: crate::env::EnvSpec::history_window
    pub fn with_history_window(mut self, window_len: Option<usize>) -> Self {
        let whole_tokens = |l: usize| l > 1 && self.obs_dim >= l && self.obs_dim.is_multiple_of(l);
        if let Some(len) = window_len.filter(|&l| whole_tokens(l)) {
            self.observations = Observations::Windows {
                store: WindowStore::new(len, self.obs_dim / len),
                observations: Vec::new(),
                next_observations: Vec::new(),
            };
        }
        self
    }

    /// Whether observations are kept token by token
    /// ([`with_history_window`](Self::with_history_window)).
    pub fn stores_windows(&self) -> bool {
        matches!(self.observations, Observations::Windows { .. })
    }

    /// `f32` values held for observations (both windows of every row, or the token log):
    /// what the storage costs, for benchmarks.
    pub fn observation_values(&self) -> usize {
        match &self.observations {
            Observations::Flat {
                observations,
                next_observations,
            } => observations.len() + next_observations.len(),
            Observations::Windows { store, .. } => store.logged_values(),
        }
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is stored yet.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Maximum transitions held; the oldest is overwritten beyond it.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Length of one observation.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Length of one action.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Stores a transition, overwriting the oldest when full. Panics if a slice length does
    /// not match the buffer's dimensions (a programming error, not bad user input).
    pub fn push(&mut self, t: Transition<'_>) {
        assert_eq!(t.observation.len(), self.obs_dim, "observation length");
        assert_eq!(
            t.next_observation.len(),
            self.obs_dim,
            "next observation length"
        );
        assert_eq!(t.action.len(), self.act_dim, "action length");
        let i = self.next;
        let (o, a) = (self.obs_dim, self.act_dim);
        let appending = self.len < self.capacity;
        match &mut self.observations {
            Observations::Flat {
                observations,
                next_observations,
            } => {
                if appending {
                    observations.extend_from_slice(t.observation);
                    next_observations.extend_from_slice(t.next_observation);
                } else {
                    observations[i * o..(i + 1) * o].copy_from_slice(t.observation);
                    next_observations[i * o..(i + 1) * o].copy_from_slice(t.next_observation);
                }
            }
            Observations::Windows {
                store,
                observations,
                next_observations,
            } => {
                let (obs_ref, next_ref) = store.push(t.observation, t.next_observation);
                if appending {
                    observations.push(obs_ref);
                    next_observations.push(next_ref);
                } else {
                    observations[i] = obs_ref;
                    next_observations[i] = next_ref;
                    // The oldest row left holds the oldest token any row needs (the rows'
                    // first tokens never decrease in push order).
                    store.release_before(observations[(i + 1) % self.capacity].start());
                }
            }
        }
        if appending {
            // Not yet full: slots fill in order, so slot `i` is the next row to append.
            self.actions.extend_from_slice(t.action);
            self.rewards.push(t.reward);
            self.terminated.push(t.terminated);
            self.truncated.push(t.truncated);
        } else {
            self.actions[i * a..(i + 1) * a].copy_from_slice(t.action);
            self.rewards[i] = t.reward;
            self.terminated[i] = t.terminated;
            self.truncated[i] = t.truncated;
        }
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// Appends row `i`'s observation (or next observation) to `out`.
    fn write_observation(&self, i: usize, next: bool, out: &mut Vec<f32>) {
        self.observations.write(i, next, self.obs_dim, out);
    }

    /// Indices of the `k` most recently pushed transitions (at most `len`), oldest first.
    pub fn latest(&self, k: usize) -> Vec<usize> {
        let k = k.min(self.len);
        (0..k)
            .map(|j| (self.next + self.capacity - k + j) % self.capacity)
            .collect()
    }

    /// A copy of the transition in slot `i` (`0..len`, storage order). Panics past `len`, as
    /// slice indexing does.
    pub fn get(&self, i: usize) -> StoredTransition {
        assert!(i < self.len, "index {i} out of {}", self.len);
        let a = self.act_dim;
        let (mut observation, mut next_observation) = (Vec::new(), Vec::new());
        self.write_observation(i, false, &mut observation);
        self.write_observation(i, true, &mut next_observation);
        StoredTransition {
            observation,
            action: self.actions[i * a..(i + 1) * a].to_vec(),
            reward: self.rewards[i],
            next_observation,
            terminated: self.terminated[i],
            truncated: self.truncated[i],
        }
    }

    /// `size` slot indices drawn uniformly with replacement. Panics on an empty buffer (the
    /// agents sample only after `learning_starts` transitions).
    pub fn sample_indices(&mut self, size: usize) -> Vec<usize> {
        assert!(self.len > 0, "cannot sample from an empty replay buffer");
        (0..size)
            .map(|_| self.rng.random_range(0..self.len))
            .collect()
    }

    /// Gathers the given slots into a batch.
    pub fn gather(&self, indices: &[usize]) -> ReplayBatch {
        let (o, a) = (self.obs_dim, self.act_dim);
        let mut batch = ReplayBatch {
            size: indices.len(),
            observations: Vec::with_capacity(indices.len() * o),
            actions: Vec::with_capacity(indices.len() * a),
            rewards: Vec::with_capacity(indices.len()),
            next_observations: Vec::with_capacity(indices.len() * o),
            terminated: Vec::with_capacity(indices.len()),
        };
        for &i in indices {
            self.write_observation(i, false, &mut batch.observations);
            self.write_observation(i, true, &mut batch.next_observations);
            batch
                .actions
                .extend_from_slice(&self.actions[i * a..(i + 1) * a]);
            batch.rewards.push(self.rewards[i]);
            batch
                .terminated
                .push(if self.terminated[i] { 1.0 } else { 0.0 });
        }
        batch
    }

    /// A uniformly sampled minibatch of `size` transitions.
    pub fn sample(&mut self, size: usize) -> ReplayBatch {
        let idx = self.sample_indices(size);
        self.gather(&idx)
    }

    /// Adds the buffer to `state` under `name`: its sampling stream always, its contents
    /// (only the filled rows) when the state includes replay buffers.
    pub fn save_state(&self, state: &mut TrainingState, name: &str) {
        state.put_value(&format!("{name}.rng"), &self.rng);
        if !state.includes_replay() {
            return;
        }
        let (n, o, a) = (self.len, self.obs_dim, self.act_dim);
        let key = |field: &str| format!("{REPLAY_PREFIX}{name}.{field}");
        state.put_value(&key("cursor"), &(self.len, self.next, self.capacity));
        match &self.observations {
            Observations::Flat {
                observations,
                next_observations,
            } => {
                state.put_f32(
                    &key("observations"),
                    vec![n, o],
                    observations[..n * o].to_vec(),
                );
                state.put_f32(
                    &key("next_observations"),
                    vec![n, o],
                    next_observations[..n * o].to_vec(),
                );
            }
            Observations::Windows {
                store,
                observations,
                next_observations,
            } => {
                let d = store.token_dim();
                let tokens = store.logged();
                state.put_f32(&key("window_tokens"), vec![tokens.len() / d, d], tokens);
                let last = store.last_next().map(|r| (r.end, r.valid));
                state.put_value(&key("window"), &(store.window_len(), store.base(), last));
                state.put_bytes(&key("observation_refs"), refs_to_bytes(&observations[..n]));
                state.put_bytes(
                    &key("next_observation_refs"),
                    refs_to_bytes(&next_observations[..n]),
                );
            }
        }
        state.put_f32(&key("actions"), vec![n, a], self.actions[..n * a].to_vec());
        state.put_f32(&key("rewards"), vec![n], self.rewards[..n].to_vec());
        let flags = |v: &[bool]| v[..n].iter().map(|&b| f32::from(u8::from(b))).collect();
        state.put_f32(&key("terminated"), vec![n], flags(&self.terminated));
        state.put_f32(&key("truncated"), vec![n], flags(&self.truncated));
    }

    /// Checks that every stored action is an index below `n` (a discrete agent gathers its
    /// Q-values by them): for a buffer restored from a file.
    pub fn check_discrete_actions(&self, name: &str, n: usize) -> Result<()> {
        let space = Space::Discrete(n);
        let bad = self.actions.iter().find(|&&a| !space.contains(&[a]));
        match bad {
            Some(a) => Err(Error::Resume(format!(
                "replay buffer `{name}` holds the action {a}, not an index below {n}"
            ))),
            None => Ok(()),
        }
    }

    /// Restores what [`save_state`](Self::save_state) wrote into a buffer of the same
    /// dimensions, whichever way either keeps its observations (a flat checkpoint read into a
    /// windowed buffer is stored token by token, and the other way round; a saved token log is
    /// checked and re-pushed, not trusted). Without saved contents the buffer starts empty
    /// (with the saved sampling stream).
    pub fn load_state(&mut self, state: &TrainingState, name: &str) -> Result<()> {
        self.rng = state.value(&format!("{name}.rng"))?;
        let key = |field: &str| format!("{REPLAY_PREFIX}{name}.{field}");
        let window_len = match &self.observations {
            Observations::Flat { .. } => None,
            Observations::Windows { store, .. } => Some(store.window_len()),
        };
        if !state.contains(&key("cursor")) {
            *self = Self {
                rng: self.rng.clone(),
                ..Self::new(self.capacity, self.obs_dim, self.act_dim, 0)
                    .with_history_window(window_len)
            };
            return Ok(());
        }
        let (len, next, capacity): (usize, usize, usize) = state.value(&key("cursor"))?;
        let consistent = len == capacity || next == len;
        if capacity != self.capacity || len > capacity || next >= capacity || !consistent {
            return Err(Error::Resume(format!(
                "replay buffer `{name}`: saved cursor ({len}, {next}) of capacity {capacity} \
                 does not fit a buffer of capacity {}",
                self.capacity
            )));
        }
        let bad = |message: String| Error::Resume(format!("replay buffer `{name}`: {message}"));
        let rows = |field: &str, width: usize| -> Result<&[f32]> {
            let (_, data) = state.f32(&key(field))?;
            if data.len() != len * width {
                return Err(bad(format!(
                    "`{field}` holds {} values, {len} rows of {width} were expected",
                    data.len()
                )));
            }
            Ok(data)
        };
        let (o, a) = (self.obs_dim, self.act_dim);
        let saved = if state.contains(&key("window_tokens")) {
            let (window_len, base, last): (usize, u64, Option<(u64, u32)>) =
                state.value(&key("window"))?;
            let (shape, tokens) = state.f32(&key("window_tokens"))?;
            let token_dim = shape.get(1).copied().unwrap_or(0);
            if window_len.checked_mul(token_dim) != Some(o) {
                return Err(bad(format!(
                    "its windows of {window_len} tokens of {token_dim} values are not the \
                     observations of {o} values this buffer holds"
                )));
            }
            let last = last.map(|(end, valid)| WindowRef { end, valid });
            let store = WindowStore::from_parts(window_len, token_dim, tokens, base, last)
                .ok_or_else(|| bad("its token log is inconsistent".into()))?;
            let refs = |field: &str| -> Result<Vec<WindowRef>> {
                let refs = refs_from_bytes(state.stored_bytes(&key(field))?)
                    .filter(|refs| refs.len() == len && refs.iter().all(|&r| store.covers(r)))
                    .ok_or_else(|| bad(format!("`{field}` does not fit its token log")))?;
                Ok(refs)
            };
            let (observations, next_observations) =
                (refs("observation_refs")?, refs("next_observation_refs")?);
            Observations::Windows {
                store,
                observations,
                next_observations,
            }
        } else {
            Observations::Flat {
                observations: rows("observations", o)?.to_vec(),
                next_observations: rows("next_observations", o)?.to_vec(),
            }
        };
        // A saved token log is only read, never adopted: re-pushing its rows (oldest first)
        // rebuilds a log in this buffer's window length whose rows' first tokens never
        // decrease, which releasing old tokens relies on and a file cannot be trusted to keep.
        self.observations = match (saved, window_len) {
            (saved @ Observations::Flat { .. }, None) => saved,
            (saved, _) => convert(&saved, window_len, len, next, o),
        };
        self.actions = rows("actions", a)?.to_vec();
        self.rewards = rows("rewards", 1)?.to_vec();
        for (field, storage) in [
            ("terminated", &mut self.terminated),
            ("truncated", &mut self.truncated),
        ] {
            *storage = rows(field, 1)?.iter().map(|&v| v != 0.0).collect();
        }
        self.len = len;
        self.next = next;
        Ok(())
    }
}

/// The rows of `saved` (`len` rows, the oldest in slot `next` when full) kept the other way:
/// token by token in windows of `window_len` (re-pushed oldest first, each into its own slot)
/// or, for `None`, whole.
fn convert(
    saved: &Observations,
    window_len: Option<usize>,
    len: usize,
    next: usize,
    obs_dim: usize,
) -> Observations {
    let row = |i: usize, next_row: bool| -> Vec<f32> {
        let mut out = Vec::with_capacity(obs_dim);
        saved.write(i, next_row, obs_dim, &mut out);
        out
    };
    match window_len {
        None => Observations::Flat {
            observations: (0..len).flat_map(|i| row(i, false)).collect(),
            next_observations: (0..len).flat_map(|i| row(i, true)).collect(),
        },
        Some(window_len) => {
            let mut store = WindowStore::new(window_len, obs_dim / window_len);
            let empty = WindowRef { end: 0, valid: 0 };
            let (mut observations, mut next_observations) = (vec![empty; len], vec![empty; len]);
            // Oldest first: from slot `next` round when full, from slot 0 otherwise.
            let oldest = if next < len { next } else { 0 };
            for slot in (0..len).map(|k| (oldest + k) % len) {
                let (obs_ref, next_ref) = store.push(&row(slot, false), &row(slot, true));
                observations[slot] = obs_ref;
                next_observations[slot] = next_ref;
            }
            Observations::Windows {
                store,
                observations,
                next_observations,
            }
        }
    }
}

/// Window references as bytes: per row the end (u64) and the count (u32), little-endian.
fn refs_to_bytes(refs: &[WindowRef]) -> Vec<u8> {
    refs.iter()
        .flat_map(|r| r.end.to_le_bytes().into_iter().chain(r.valid.to_le_bytes()))
        .collect()
}

/// The inverse of [`refs_to_bytes`]; `None` for a length that is not whole rows.
fn refs_from_bytes(bytes: &[u8]) -> Option<Vec<WindowRef>> {
    if !bytes.len().is_multiple_of(12) {
        return None;
    }
    let refs = bytes
        .chunks_exact(12)
        .map(|c| WindowRef {
            end: u64::from_le_bytes(c[..8].try_into().expect("8 bytes")),
            valid: u32::from_le_bytes(c[8..].try_into().expect("4 bytes")),
        })
        .collect();
    Some(refs)
}
