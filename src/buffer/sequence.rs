use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

use crate::env::wrappers::{HistoryLayout, encode_action};
use crate::env::{Action, Space};
use crate::error::{Error, Result};
use crate::state::REPLAY_PREFIX;
use crate::state::TrainingState;

/// A sampled batch of windows, row-major on the host.
#[derive(Clone, Debug, PartialEq)]
pub struct SequenceBatch {
    /// Rows in the batch.
    pub size: usize,
    /// Layout of each window (see [`HistoryLayout`]).
    pub layout: HistoryLayout,
    /// Number of future observations per row.
    pub future_len: usize,
    /// `[size, layout.flat_dim()]`: the window ending at time t.
    pub windows: Vec<f32>,
    /// `[size, act_dim]`: the action taken at t (flat; `[index]` for discrete).
    pub actions: Vec<f32>,
    /// `[size]`: the reward of t.
    pub rewards: Vec<f32>,
    /// `[size]`: 1.0 where t's transition terminated.
    pub terminated: Vec<f32>,
    /// `[size, future_len · obs_dim]`: o_{t+1}, …, o_{t+future_len}, zeros past the episode end.
    pub future: Vec<f32>,
    /// `[size, future_len]`: 1.0 for future observations that exist in the episode.
    pub future_mask: Vec<f32>,
    /// `[size, layout.flat_dim()]`: the window ending at t+1.
    pub next_windows: Vec<f32>,
}

/// Stores raw steps of whole episodes and cuts L-step windows, future observations and next
/// windows out of them on sampling, never across an episode boundary: missing steps are
/// zero-padded and flagged invalid, exactly as [`HistoryWindow`](crate::env::wrappers::HistoryWindow)
/// presents them while acting.
#[derive(Clone, Debug)]
pub struct SequenceBuffer {
    capacity: usize,
    layout: HistoryLayout,
    flat_act_dim: usize,
    action_space: Space,
    observations: Vec<f32>,
    previous_action_tokens: Vec<f32>,
    action_tokens: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_observations: Vec<f32>,
    terminated: Vec<bool>,
    episode: Vec<u64>,
    pushed: u64,
    current_episode: u64,
    episode_running: bool,
    rng: Xoshiro256PlusPlus,
}

impl SequenceBuffer {
    /// An empty buffer of `capacity` steps with windows of `window_len` steps.
    pub fn new(
        capacity: usize,
        window_len: usize,
        observation_space: &Space,
        action_space: &Space,
        seed: u64,
    ) -> Self {
        assert!(capacity > 0 && window_len > 0);
        let layout = HistoryLayout::new(window_len, observation_space, action_space);
        let flat_act_dim = action_space.flat_dim();
        Self {
            capacity,
            layout,
            flat_act_dim,
            action_space: action_space.clone(),
            // Storage grows as steps arrive (an agent loaded to act never allocates it).
            observations: Vec::new(),
            previous_action_tokens: Vec::new(),
            action_tokens: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            next_observations: Vec::new(),
            terminated: Vec::new(),
            episode: Vec::new(),
            pushed: 0,
            current_episode: 0,
            episode_running: false,
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
        }
    }

    /// The window layout.
    pub fn layout(&self) -> HistoryLayout {
        self.layout
    }

    /// Steps stored.
    pub fn len(&self) -> usize {
        (self.pushed as usize).min(self.capacity)
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.pushed == 0
    }

    /// The logical numbers of the stored steps (`0` = the first step ever pushed), oldest
    /// first: what [`gather`](Self::gather) accepts.
    pub fn stored_steps(&self) -> std::ops::Range<u64> {
        self.oldest()..self.pushed
    }

    fn oldest(&self) -> u64 {
        self.pushed - self.len() as u64
    }

    fn slot(&self, logical: u64) -> usize {
        (logical % self.capacity as u64) as usize
    }

    /// Stores one step `(o_t, a_t, r_t, o_{t+1})` of the running episode; a step with
    /// `terminated` or `truncated` closes it. Observations are the raw (unwindowed) ones.
    pub fn push(
        &mut self,
        observation: &[f32],
        action: &Action,
        reward: f32,
        next_observation: &[f32],
        terminated: bool,
        truncated: bool,
    ) {
        let (o, a) = (self.layout.obs_dim, self.layout.act_dim);
        assert_eq!(observation.len(), o, "observation length");
        assert_eq!(next_observation.len(), o, "next observation length");
        let previous_token: Vec<f32> = if self.episode_running && self.pushed > 0 {
            let prev = self.slot(self.pushed - 1);
            self.action_tokens[prev * a..(prev + 1) * a].to_vec()
        } else {
            self.current_episode += 1;
            vec![0.0; a]
        };
        let i = self.slot(self.pushed);
        let f = self.flat_act_dim;
        if (self.pushed as usize) < self.capacity {
            // Not yet full: slot `i` is the next row to append.
            let rows = i + 1;
            self.observations.resize(rows * o, 0.0);
            self.next_observations.resize(rows * o, 0.0);
            self.previous_action_tokens.resize(rows * a, 0.0);
            self.action_tokens.resize(rows * a, 0.0);
            self.actions.resize(rows * f, 0.0);
            self.rewards.resize(rows, 0.0);
            self.terminated.resize(rows, false);
            self.episode.resize(rows, 0);
        }
        self.observations[i * o..(i + 1) * o].copy_from_slice(observation);
        self.next_observations[i * o..(i + 1) * o].copy_from_slice(next_observation);
        self.previous_action_tokens[i * a..(i + 1) * a].copy_from_slice(&previous_token);
        encode_action(
            &self.action_space,
            action,
            &mut self.action_tokens[i * a..(i + 1) * a],
        );
        let flat = action.to_vec();
        assert_eq!(flat.len(), f, "action length");
        self.actions[i * f..(i + 1) * f].copy_from_slice(&flat);
        self.rewards[i] = reward;
        self.terminated[i] = terminated;
        self.episode[i] = self.current_episode;
        self.pushed += 1;
        self.episode_running = !(terminated || truncated);
    }

    /// Whether logical step `m` is stored and belongs to episode `ep`.
    fn in_episode(&self, m: i64, ep: u64) -> bool {
        m >= self.oldest() as i64
            && m < self.pushed as i64
            && self.episode[self.slot(m as u64)] == ep
    }

    /// Writes the token of stored step `m` (its observation, its previous action, valid).
    fn write_token(&self, m: u64, out: &mut [f32]) {
        let (o, a) = (self.layout.obs_dim, self.layout.act_dim);
        let s = self.slot(m);
        out[..o].copy_from_slice(&self.observations[s * o..(s + 1) * o]);
        out[o..o + a].copy_from_slice(&self.previous_action_tokens[s * a..(s + 1) * a]);
        out[o + a] = 1.0;
    }

    /// Writes the window ending at logical step `n` into `out`.
    fn write_window(&self, n: u64, out: &mut [f32]) {
        let d = self.layout.token_dim();
        let ep = self.episode[self.slot(n)];
        out.iter_mut().for_each(|v| *v = 0.0);
        for j in 0..self.layout.len {
            let m = n as i64 - (self.layout.len - 1 - j) as i64;
            if self.in_episode(m, ep) {
                self.write_token(m as u64, &mut out[j * d..(j + 1) * d]);
            }
        }
    }

    /// Samples `size` steps uniformly (with replacement) with `future_len` future observations.
    pub fn sample(&mut self, size: usize, future_len: usize) -> SequenceBatch {
        assert!(
            !self.is_empty(),
            "cannot sample from an empty sequence buffer"
        );
        let (oldest, pushed) = (self.oldest(), self.pushed);
        let logical: Vec<u64> = (0..size)
            .map(|_| self.rng.random_range(oldest..pushed))
            .collect();
        self.gather(&logical, future_len)
    }

    /// Gathers windows for the given logical step numbers (`0` = the first step ever pushed).
    pub fn gather(&self, logical: &[u64], future_len: usize) -> SequenceBatch {
        let layout = self.layout;
        let (o, a, d) = (layout.obs_dim, layout.act_dim, layout.token_dim());
        let w = layout.flat_dim();
        let size = logical.len();
        let mut batch = SequenceBatch {
            size,
            layout,
            future_len,
            windows: vec![0.0; size * w],
            actions: Vec::with_capacity(size * self.flat_act_dim),
            rewards: Vec::with_capacity(size),
            terminated: Vec::with_capacity(size),
            future: vec![0.0; size * future_len * o],
            future_mask: vec![0.0; size * future_len],
            next_windows: vec![0.0; size * w],
        };
        for (row, &n) in logical.iter().enumerate() {
            assert!(
                n >= self.oldest() && n < self.pushed,
                "step {n} is not stored"
            );
            let s = self.slot(n);
            let ep = self.episode[s];
            let window = &mut batch.windows[row * w..(row + 1) * w];
            self.write_window(n, window);
            // The next window: this window shifted by one, then (o_{t+1}, a_t, valid).
            let next = &mut batch.next_windows[row * w..(row + 1) * w];
            next[..w - d].copy_from_slice(&batch.windows[row * w + d..(row + 1) * w]);
            let last = &mut next[w - d..];
            last[..o].copy_from_slice(&self.next_observations[s * o..(s + 1) * o]);
            last[o..o + a].copy_from_slice(&self.action_tokens[s * a..(s + 1) * a]);
            last[o + a] = 1.0;

            batch.actions.extend_from_slice(
                &self.actions[s * self.flat_act_dim..(s + 1) * self.flat_act_dim],
            );
            batch.rewards.push(self.rewards[s]);
            batch
                .terminated
                .push(if self.terminated[s] { 1.0 } else { 0.0 });
            // o_{t+1+k} is the next observation of step t+k, if that step is in the episode.
            for k in 0..future_len {
                let m = n as i64 + k as i64;
                if self.in_episode(m, ep) {
                    let sm = self.slot(m as u64);
                    let dst = (row * future_len + k) * o;
                    batch.future[dst..dst + o]
                        .copy_from_slice(&self.next_observations[sm * o..(sm + 1) * o]);
                    batch.future_mask[row * future_len + k] = 1.0;
                }
            }
        }
        batch
    }

    /// Adds the buffer to `state` under `name`: its sampling stream always, its contents
    /// (the filled slots) when the state includes replay buffers.
    pub fn save_state(&self, state: &mut TrainingState, name: &str) {
        state.put_value(&format!("{name}.rng"), &self.rng);
        if !state.includes_replay() {
            return;
        }
        let n = self.len();
        let (o, a, f) = (self.layout.obs_dim, self.layout.act_dim, self.flat_act_dim);
        let key = |field: &str| format!("{REPLAY_PREFIX}{name}.{field}");
        state.put_value(
            &key("cursor"),
            &(
                self.pushed,
                self.current_episode,
                self.episode_running,
                self.capacity,
            ),
        );
        state.put_f32(
            &key("observations"),
            vec![n, o],
            self.observations[..n * o].to_vec(),
        );
        state.put_f32(
            &key("previous_action_tokens"),
            vec![n, a],
            self.previous_action_tokens[..n * a].to_vec(),
        );
        state.put_f32(
            &key("action_tokens"),
            vec![n, a],
            self.action_tokens[..n * a].to_vec(),
        );
        state.put_f32(&key("actions"), vec![n, f], self.actions[..n * f].to_vec());
        state.put_f32(&key("rewards"), vec![n], self.rewards[..n].to_vec());
        state.put_f32(
            &key("next_observations"),
            vec![n, o],
            self.next_observations[..n * o].to_vec(),
        );
        let terminated = self.terminated[..n].iter().map(|&b| f32::from(u8::from(b)));
        state.put_f32(&key("terminated"), vec![n], terminated.collect());
        let episodes = self.episode[..n]
            .iter()
            .flat_map(|e| e.to_le_bytes())
            .collect();
        state.put_bytes(&key("episode"), episodes);
    }

    /// Restores what [`save_state`](Self::save_state) wrote into a buffer of the same layout
    /// and capacity. Without saved contents the buffer starts empty (with the saved sampling
    /// stream); the first stored step then opens a new episode.
    pub fn load_state(&mut self, state: &TrainingState, name: &str) -> Result<()> {
        self.rng = state.value(&format!("{name}.rng"))?;
        let key = |field: &str| format!("{REPLAY_PREFIX}{name}.{field}");
        if !state.contains(&key("cursor")) {
            self.observations.clear();
            self.previous_action_tokens.clear();
            self.action_tokens.clear();
            self.actions.clear();
            self.rewards.clear();
            self.next_observations.clear();
            self.terminated.clear();
            self.episode.clear();
            self.pushed = 0;
            self.current_episode = 0;
            self.episode_running = false;
            return Ok(());
        }
        let (pushed, current_episode, episode_running, capacity): (u64, u64, bool, usize) =
            state.value(&key("cursor"))?;
        if capacity != self.capacity {
            return Err(Error::Resume(format!(
                "sequence buffer `{name}` was saved with capacity {capacity}, not {}",
                self.capacity
            )));
        }
        let n = (pushed as usize).min(capacity);
        let (o, a, f) = (self.layout.obs_dim, self.layout.act_dim, self.flat_act_dim);
        let fields: [(&str, usize, &mut Vec<f32>); 6] = [
            ("observations", o, &mut self.observations),
            (
                "previous_action_tokens",
                a,
                &mut self.previous_action_tokens,
            ),
            ("action_tokens", a, &mut self.action_tokens),
            ("actions", f, &mut self.actions),
            ("rewards", 1, &mut self.rewards),
            ("next_observations", o, &mut self.next_observations),
        ];
        for (field, width, storage) in fields {
            let (_, data) = state.f32(&key(field))?;
            if data.len() != n * width {
                return Err(Error::Resume(format!(
                    "sequence buffer `{name}`: `{field}` holds {} values, {n} rows of {width} \
                     were expected",
                    data.len()
                )));
            }
            *storage = data.to_vec();
        }
        let (_, terminated) = state.f32(&key("terminated"))?;
        let episodes = state.stored_bytes(&key("episode"))?;
        if terminated.len() != n || episodes.len() != n * 8 {
            return Err(Error::Resume(format!(
                "sequence buffer `{name}`: flags or episode ids do not have {n} rows"
            )));
        }
        self.terminated = terminated.iter().map(|&v| v != 0.0).collect();
        self.episode = episodes
            .chunks_exact(8)
            .map(|c| u64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
            .collect();
        self.pushed = pushed;
        self.current_episode = current_episode;
        self.episode_running = episode_running;
        Ok(())
    }
}
