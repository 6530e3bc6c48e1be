//! Windowed observations stored once per token.
//!
//! A [`HistoryWindow`](crate::env::wrappers::HistoryWindow) observation is the last L tokens of
//! its episode, and the next observation is the same window shifted by one token. A replay
//! buffer that stores both windows whole keeps every token 2L times (CountRecall's 52-step
//! windows: 12.9 KB a transition, 12.9 GB at 1M). [`WindowStore`] appends each new token once
//! to a token log and describes a window by where its newest token is and how many tokens it
//! takes from the log, the rest being the all-zero padding before an episode's start — as DQN
//! Zoo and Dopamine keep single Atari frames and rebuild the stacks.
//!
//! Nothing is assumed about what the tokens mean: a pushed window that is not the previous
//! next window, or a next window that is not its observation shifted by one, is appended whole
//! (a "key frame"), so every window reads back bit for bit.

/// Where a stored window's tokens are: `valid` tokens of the log ending before token `end`
/// (global token numbers), preceded by `len − valid` all-zero tokens.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WindowRef {
    /// One past the global number of the window's newest token.
    pub end: u64,
    /// Tokens taken from the log (the rest are leading zeros).
    pub valid: u32,
}

impl WindowRef {
    /// The global number of the window's oldest logged token.
    pub fn start(&self) -> u64 {
        self.end - u64::from(self.valid)
    }
}

/// A log of tokens from which windows of `len` tokens of `token_dim` values are rebuilt.
#[derive(Clone, Debug)]
pub struct WindowStore {
    len: usize,
    token_dim: usize,
    /// Logged tokens, `token_dim` values each; those before `front` are released, and the
    /// first one from `front` on is global token number `base`.
    log: Vec<f32>,
    front: usize,
    base: u64,
    /// The last next-observation window pushed (the usual next observation window).
    last_next: Option<WindowRef>,
}

impl WindowStore {
    /// An empty log for windows of `len` tokens of `token_dim` values.
    pub fn new(len: usize, token_dim: usize) -> Self {
        assert!(
            len > 0 && token_dim > 0,
            "window and token sizes must be positive"
        );
        Self {
            len,
            token_dim,
            log: Vec::new(),
            front: 0,
            base: 0,
            last_next: None,
        }
    }

    /// The retained tokens, flat (global token `base` first).
    fn tokens(&self) -> &[f32] {
        &self.log[self.front..]
    }

    /// The values of the `count` tokens from global number `start`.
    fn span(&self, start: u64, count: usize) -> &[f32] {
        let from = (start - self.base) as usize * self.token_dim;
        &self.tokens()[from..from + count * self.token_dim]
    }

    /// Tokens per window.
    pub fn window_len(&self) -> usize {
        self.len
    }

    /// Values per token.
    pub fn token_dim(&self) -> usize {
        self.token_dim
    }

    /// Values per window.
    pub fn window_dim(&self) -> usize {
        self.len * self.token_dim
    }

    /// Global number of the next token to be logged.
    pub fn head(&self) -> u64 {
        self.base + (self.tokens().len() / self.token_dim) as u64
    }

    /// Global number of the oldest logged token.
    pub fn base(&self) -> u64 {
        self.base
    }

    /// Values held in memory, released ones that are not compacted away yet included.
    pub fn logged_values(&self) -> usize {
        self.log.len()
    }

    /// Stores one transition's observation and next observation windows and says where they
    /// are. Panics if a window is not `window_dim` long (a programming error).
    pub fn push(
        &mut self,
        observation: &[f32],
        next_observation: &[f32],
    ) -> (WindowRef, WindowRef) {
        assert_eq!(
            observation.len(),
            self.window_dim(),
            "observation window length"
        );
        assert_eq!(
            next_observation.len(),
            self.window_dim(),
            "next window length"
        );
        let obs_ref = match self.last_next {
            Some(r) if self.holds(r, observation) => r,
            _ => self.append_window(observation),
        };
        let d = self.token_dim;
        let shifted = bits_equal(
            &next_observation[..self.window_dim() - d],
            &observation[d..],
        );
        let next_ref = if shifted && obs_ref.end == self.head() {
            let valid = self.len - leading_zero_tokens(next_observation, d);
            // Shifted by one, the next window takes at most one token more than `obs_ref`.
            debug_assert!(valid <= obs_ref.valid as usize + 1);
            self.log
                .extend_from_slice(&next_observation[self.window_dim() - d..]);
            WindowRef {
                end: self.head(),
                valid: valid as u32,
            }
        } else {
            self.append_window(next_observation)
        };
        self.last_next = Some(next_ref);
        (obs_ref, next_ref)
    }

    /// Appends the window `r` describes to `out`.
    pub fn write(&self, r: WindowRef, out: &mut Vec<f32>) {
        let d = self.token_dim;
        let zeros = self.len - r.valid as usize;
        out.resize(out.len() + zeros * d, 0.0);
        out.extend_from_slice(self.span(r.start(), r.valid as usize));
    }

    /// Forgets the tokens before global number `token`, which no stored window needs any more.
    pub fn release_before(&mut self, token: u64) {
        if token <= self.base {
            return;
        }
        let released = ((token - self.base) as usize).min(self.tokens().len() / self.token_dim);
        self.front += released * self.token_dim;
        self.base += released as u64;
        // Compact once the released prefix is half the log: amortised O(1) per token.
        if self.front > self.log.len() / 2 {
            self.log.drain(..self.front);
            self.front = 0;
        }
    }

    /// The log's tokens (from [`base`](Self::base) on), flat.
    pub fn logged(&self) -> Vec<f32> {
        self.tokens().to_vec()
    }

    /// The last next window pushed.
    pub fn last_next(&self) -> Option<WindowRef> {
        self.last_next
    }

    /// A store rebuilt from [`logged`](Self::logged), [`base`](Self::base) and
    /// [`last_next`](Self::last_next) to read windows from; `None` if `tokens` is not whole
    /// tokens, the token numbers would not fit in `u64` with room to spare, or `last_next`
    /// points outside them.
    pub fn from_parts(
        len: usize,
        token_dim: usize,
        tokens: &[f32],
        base: u64,
        last_next: Option<WindowRef>,
    ) -> Option<Self> {
        let store = Self {
            len,
            token_dim,
            log: tokens.to_vec(),
            front: 0,
            base,
            last_next,
        };
        let whole = len > 0 && token_dim > 0 && tokens.len().is_multiple_of(token_dim);
        // An honest run appends at most 2L tokens a push: 2^62 is out of reach.
        let numbered = whole
            && base
                .checked_add((tokens.len() / token_dim) as u64)
                .is_some_and(|head| head <= 1 << 62);
        (numbered && last_next.is_none_or(|r| store.covers(r))).then_some(store)
    }

    /// Whether `r` lies inside the log.
    pub fn covers(&self, r: WindowRef) -> bool {
        r.valid as usize <= self.len
            && r.end >= u64::from(r.valid)
            && r.start() >= self.base
            && r.end <= self.head()
    }

    /// Whether `window` is exactly (bit for bit) the window `r` describes.
    fn holds(&self, r: WindowRef, window: &[f32]) -> bool {
        let d = self.token_dim;
        let zeros = self.len - r.valid as usize;
        if leading_zero_tokens(window, d) != zeros {
            return false;
        }
        bits_equal(self.span(r.start(), r.valid as usize), &window[zeros * d..])
    }

    /// Logs the tokens of `window` after its leading zeros.
    fn append_window(&mut self, window: &[f32]) -> WindowRef {
        let zeros = leading_zero_tokens(window, self.token_dim);
        self.log
            .extend_from_slice(&window[zeros * self.token_dim..]);
        WindowRef {
            end: self.head(),
            valid: (self.len - zeros) as u32,
        }
    }
}

/// Tokens at the start of `window` whose values are all +0.0 (bit for bit).
fn leading_zero_tokens(window: &[f32], token_dim: usize) -> usize {
    window
        .chunks_exact(token_dim)
        .take_while(|token| token.iter().all(|v| v.to_bits() == 0))
        .count()
}

/// Whether two slices hold the same values bit for bit (NaN payloads and signed zeros
/// included).
pub fn bits_equal(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}
