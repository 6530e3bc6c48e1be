//! POPGym's card games on `popgym/core/deck.py`'s deck: card `i` of a deck of `n · 52` has
//! suit `i mod 4` (spades, diamonds, clubs, hearts), rank `(i / 4) mod 13` and colour `i mod 2`;
//! a shuffle permutes the card indices, and dealing takes them from the **end** of the
//! permutation.

use crate::env::{Action, Env, EnvError, EnvRng, EnvSpec, Space, Step};

/// Cards in one deck.
pub const DECK_SIZE: usize = 52;

/// A shuffled multi-deck and the cards dealt from it.
#[derive(Clone, Debug)]
struct Deck {
    order: Vec<usize>,
    /// Cards still in the deck (`order[..remaining]`).
    remaining: usize,
}

impl Deck {
    fn new(decks: usize) -> Self {
        Self {
            order: (0..decks * DECK_SIZE).collect(),
            remaining: decks * DECK_SIZE,
        }
    }

    fn len(&self) -> usize {
        self.order.len()
    }

    /// Shuffles (Fisher–Yates on the env's stream) and puts every card back.
    fn shuffle(&mut self, rng: &mut EnvRng) {
        let n = self.order.len();
        self.order = (0..n).collect();
        for i in (1..n).rev() {
            let j = ((rng.unit() * (i + 1) as f64) as usize).min(i);
            self.order.swap(i, j);
        }
        self.remaining = n;
    }

    /// Sets the permutation (a golden trace's deck), checking it is one.
    fn set(&mut self, env: &str, order: &[f64]) -> Result<(), EnvError> {
        let n = self.order.len();
        let invalid = || EnvError::InvalidArgument {
            env: env.to_string(),
            message: format!("a deck state must be a permutation of 0..{n}"),
        };
        if order.len() != n {
            return Err(invalid());
        }
        let mut seen = vec![false; n];
        let mut cards = Vec::with_capacity(n);
        for &v in order {
            if !(v >= 0.0 && v.fract() == 0.0 && (v as usize) < n && !seen[v as usize]) {
                return Err(invalid());
            }
            seen[v as usize] = true;
            cards.push(v as usize);
        }
        self.order = cards;
        self.remaining = n;
        Ok(())
    }

    /// Deals the next card.
    fn deal(&mut self) -> usize {
        self.remaining -= 1;
        self.order[self.remaining]
    }
}

fn suit(card: usize) -> usize {
    card % 4
}

fn colour(card: usize) -> usize {
    card % 2
}

fn one_hot(index: usize, n: usize) -> Vec<f32> {
    (0..n).map(|i| f32::from(u8::from(i == index))).collect()
}

/// RepeatPrevious: each step shows a card's suit; from the `k`-th step on, the agent is paid
/// `±1/(N − k)` for naming the suit of the card shown `k − 1` steps before the current one
/// (POPGym's `hand[-k]`, the current card being `hand[-1]`). `N = 52 · decks`; an episode deals
/// every card, `N − 1` steps, so returns lie in `[−1, 1]`.
///
/// | id | k | decks | steps |
/// |---|---|---|---|
/// | `RepeatPreviousEasy-v0` | 4 | 1 | 51 |
/// | `RepeatPreviousMedium-v0` | 32 | 2 | 103 |
/// | `RepeatPreviousHard-v0` | 64 | 3 | 155 |
#[derive(Clone, Debug)]
pub struct RepeatPrevious {
    id: &'static str,
    k: usize,
    deck: Deck,
    shown: Vec<usize>,
    rng: EnvRng,
    started: bool,
    observation_space: Space,
    action_space: Space,
}

impl RepeatPrevious {
    /// The variant `id` with memory `k` over `decks` decks.
    pub fn new(id: &'static str, decks: usize, k: usize) -> Self {
        assert!(decks * DECK_SIZE > k && k >= 1, "k must be in 1..52·decks");
        Self {
            id,
            k,
            deck: Deck::new(decks),
            shown: Vec::new(),
            rng: EnvRng::default(),
            started: false,
            observation_space: Space::bounded(vec![0.0; 4], vec![1.0; 4]),
            action_space: Space::Discrete(4),
        }
    }

    fn first_card(&mut self) -> Vec<f32> {
        self.shown.clear();
        let card = self.deck.deal();
        self.shown.push(card);
        self.started = true;
        one_hot(suit(card), 4)
    }
}

impl Env for RepeatPrevious {
    fn spec(&self) -> EnvSpec {
        EnvSpec::new(self.id)
    }

    crate::env::spaces_in_fields!();

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        self.rng.reseed(seed);
        self.deck.shuffle(&mut self.rng);
        self.first_card()
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        self.action_space.validate(action)?;
        if !self.started || self.deck.remaining == 0 {
            return Err(EnvError::NeedsReset);
        }
        let Action::Discrete(a) = *action else {
            unreachable!("validated as discrete")
        };
        let n = self.deck.len();
        let scale = 1.0 / (n - self.k) as f64;
        let terminated = self.deck.remaining == 1;
        let reward = if self.shown.len() >= self.k {
            let target = suit(self.shown[self.shown.len() - self.k]);
            if a == target { scale } else { -scale }
        } else {
            0.0
        };
        let card = self.deck.deal();
        self.shown.push(card);
        Ok(Step {
            observation: one_hot(suit(card), 4),
            reward,
            terminated,
            truncated: false,
        })
    }

    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        self.deck.set(self.id, state)?;
        Ok(self.first_card())
    }
    /// The last 16 cards shown as a row of suit-coloured cells, the newest on the right, the
    /// one whose suit the agent must name (`k − 1` cards back) marked by the agent's disc.
    /// POPGym draws nothing; this is cinder's picture.
    fn render(&self) -> Option<crate::env::Frame> {
        use crate::env::render::GridDrawing;
        if !self.started || self.shown.is_empty() {
            return None;
        }
        const SUITS: [[u8; 3]; 4] = [[220, 80, 80], [80, 170, 80], [230, 200, 50], [80, 120, 220]];
        const SHOWN: usize = 16;
        let recent = &self.shown[self.shown.len().saturating_sub(SHOWN)..];
        let mut colors = vec![[235, 235, 235]; SHOWN];
        let first = SHOWN - recent.len();
        for (i, &card) in recent.iter().enumerate() {
            colors[first + i] = SUITS[suit(card)];
        }
        let target = (self.k <= recent.len()).then(|| SHOWN - self.k);
        Some(
            GridDrawing {
                rows: 1,
                cols: SHOWN,
                cell: (32, 48),
                colors,
                cell_of_state: vec![target],
            }
            .draw(0),
        )
    }
}

/// CountRecall (colours, one deck): each step deals a value card and a query card from two
/// decks; the agent is paid `±1/(N − 1)` for answering how many value cards of the shown query
/// card's colour it has been dealt so far (the value card shown with it included). Observation
/// `[value colour one-hot (2), query colour one-hot (2)]`; `N − 1 = 51` steps. The action space
/// is the paper era's `Discrete(N / 2) = Discrete(26)`: a count of 26 (every card of a colour
/// dealt, possible in the last steps, at the last one about half the time) has no answer, so the
/// best mean return is a little below 1 (about 0.96). Current POPGym has `Discrete(27)`; returns
/// are not comparable between the two.
#[derive(Clone, Debug)]
pub struct CountRecall {
    values: Deck,
    queries: Deck,
    counts: [usize; 2],
    query: usize,
    rng: EnvRng,
    started: bool,
    observation_space: Space,
    action_space: Space,
}

impl CountRecall {
    /// `CountRecallEasy-v0`.
    pub fn easy() -> Self {
        Self {
            values: Deck::new(1),
            queries: Deck::new(1),
            counts: [0; 2],
            query: 0,
            rng: EnvRng::default(),
            started: false,
            observation_space: Space::bounded(vec![0.0; 4], vec![1.0; 4]),
            action_space: Space::Discrete(DECK_SIZE / 2),
        }
    }

    fn deal(&mut self) -> Vec<f32> {
        let value = colour(self.values.deal());
        self.query = colour(self.queries.deal());
        self.counts[value] += 1;
        let mut obs = one_hot(value, 2);
        obs.extend(one_hot(self.query, 2));
        obs
    }

    fn first_deal(&mut self) -> Vec<f32> {
        self.counts = [0; 2];
        self.started = true;
        self.deal()
    }
}

impl Env for CountRecall {
    fn spec(&self) -> EnvSpec {
        EnvSpec::new("CountRecallEasy-v0")
    }

    crate::env::spaces_in_fields!();

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        self.rng.reseed(seed);
        self.values.shuffle(&mut self.rng);
        self.queries.shuffle(&mut self.rng);
        self.first_deal()
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        self.action_space.validate(action)?;
        if !self.started || self.values.remaining == 0 {
            return Err(EnvError::NeedsReset);
        }
        let Action::Discrete(a) = *action else {
            unreachable!("validated as discrete")
        };
        let previous_count = self.counts[self.query];
        let observation = self.deal();
        let scale = 1.0 / (self.values.len() - 1) as f64;
        Ok(Step {
            observation,
            reward: if a == previous_count { scale } else { -scale },
            terminated: self.values.remaining == 0,
            truncated: false,
        })
    }

    /// The value deck's permutation, then the query deck's (104 values).
    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        let n = self.values.len();
        if state.len() != 2 * n {
            return Err(EnvError::StateShape {
                env: "CountRecallEasy-v0".into(),
                expected: 2 * n,
                got: state.len(),
            });
        }
        self.values.set("CountRecallEasy-v0", &state[..n])?;
        self.queries.set("CountRecallEasy-v0", &state[n..])?;
        Ok(self.first_deal())
    }
    /// The two colours' counts of value cards dealt so far as two bars of 26 cells, the
    /// queried colour's bar marked at its end (the answer). POPGym draws nothing; this is
    /// cinder's picture.
    fn render(&self) -> Option<crate::env::Frame> {
        use crate::env::render::GridDrawing;
        if !self.started {
            return None;
        }
        let cols = self.values.len() / 2;
        let mut colors = vec![[235, 235, 235]; 2 * cols];
        let bars = [[200, 60, 60], [60, 60, 60]];
        for (row, (&count, color)) in self.counts.iter().zip(bars).enumerate() {
            for cell in &mut colors[row * cols..row * cols + count.min(cols)] {
                *cell = color;
            }
        }
        let answer = self.counts[self.query].min(cols);
        let marker = (answer > 0).then(|| self.query * cols + answer - 1);
        Some(
            GridDrawing {
                rows: 2,
                cols,
                cell: (20, 20),
                colors,
                cell_of_state: vec![marker],
            }
            .draw(0),
        )
    }
}
