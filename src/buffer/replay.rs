use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

use crate::env::Space;
use crate::error::{Error, Result};
use crate::train::TrainingState;
use crate::train::resume::REPLAY_PREFIX;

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
/// Storage is one flat `f32` array per field, so a batch is a gather of contiguous rows.
/// Sampling is uniform with replacement from its own seeded stream, as Stable-Baselines3.
#[derive(Clone, Debug)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    observations: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_observations: Vec<f32>,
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
            observations: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            next_observations: Vec::new(),
            terminated: Vec::new(),
            truncated: Vec::new(),
            len: 0,
            next: 0,
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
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
        if self.len < self.capacity {
            // Not yet full: slots fill in order, so slot `i` is the next row to append.
            self.observations.extend_from_slice(t.observation);
            self.next_observations.extend_from_slice(t.next_observation);
            self.actions.extend_from_slice(t.action);
            self.rewards.push(t.reward);
            self.terminated.push(t.terminated);
            self.truncated.push(t.truncated);
        } else {
            self.observations[i * o..(i + 1) * o].copy_from_slice(t.observation);
            self.next_observations[i * o..(i + 1) * o].copy_from_slice(t.next_observation);
            self.actions[i * a..(i + 1) * a].copy_from_slice(t.action);
            self.rewards[i] = t.reward;
            self.terminated[i] = t.terminated;
            self.truncated[i] = t.truncated;
        }
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// Indices of the `k` most recently pushed transitions (at most `len`), oldest first.
    pub fn latest(&self, k: usize) -> Vec<usize> {
        let k = k.min(self.len);
        (0..k)
            .map(|j| (self.next + self.capacity - k + j) % self.capacity)
            .collect()
    }

    /// The transition in slot `i` (`0..len`, storage order). Panics past `len`, as slice
    /// indexing does.
    pub fn get(&self, i: usize) -> Transition<'_> {
        assert!(i < self.len, "index {i} out of {}", self.len);
        let (o, a) = (self.obs_dim, self.act_dim);
        Transition {
            observation: &self.observations[i * o..(i + 1) * o],
            action: &self.actions[i * a..(i + 1) * a],
            reward: self.rewards[i],
            next_observation: &self.next_observations[i * o..(i + 1) * o],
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
            batch
                .observations
                .extend_from_slice(&self.observations[i * o..(i + 1) * o]);
            batch
                .next_observations
                .extend_from_slice(&self.next_observations[i * o..(i + 1) * o]);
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
        state.put_f32(
            &key("observations"),
            vec![n, o],
            self.observations[..n * o].to_vec(),
        );
        state.put_f32(&key("actions"), vec![n, a], self.actions[..n * a].to_vec());
        state.put_f32(&key("rewards"), vec![n], self.rewards[..n].to_vec());
        state.put_f32(
            &key("next_observations"),
            vec![n, o],
            self.next_observations[..n * o].to_vec(),
        );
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
    /// dimensions. Without saved contents the buffer starts empty (with the saved sampling
    /// stream).
    pub fn load_state(&mut self, state: &TrainingState, name: &str) -> Result<()> {
        self.rng = state.value(&format!("{name}.rng"))?;
        let key = |field: &str| format!("{REPLAY_PREFIX}{name}.{field}");
        if !state.contains(&key("cursor")) {
            *self = Self {
                rng: self.rng.clone(),
                ..Self::new(self.capacity, self.obs_dim, self.act_dim, 0)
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
        let (o, a) = (self.obs_dim, self.act_dim);
        let fields: [(&str, usize, &mut Vec<f32>); 4] = [
            ("observations", o, &mut self.observations),
            ("actions", a, &mut self.actions),
            ("rewards", 1, &mut self.rewards),
            ("next_observations", o, &mut self.next_observations),
        ];
        for (field, width, storage) in fields {
            let (_, data) = state.f32(&key(field))?;
            if data.len() != len * width {
                return Err(Error::Resume(format!(
                    "replay buffer `{name}`: `{field}` holds {} values, {len} rows of {width} \
                     were expected",
                    data.len()
                )));
            }
            *storage = data.to_vec();
        }
        for (field, storage) in [
            ("terminated", &mut self.terminated),
            ("truncated", &mut self.truncated),
        ] {
            let (_, data) = state.f32(&key(field))?;
            if data.len() != len {
                return Err(Error::Resume(format!(
                    "replay buffer `{name}`: `{field}` holds {} flags, {len} were expected",
                    data.len()
                )));
            }
            *storage = data.iter().map(|&v| v != 0.0).collect();
        }
        self.len = len;
        self.next = next;
        Ok(())
    }
}
