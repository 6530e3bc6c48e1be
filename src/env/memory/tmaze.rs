//! Memory-RL's passive T-Maze (`TMazeClassicPassive`, Ni et al. 2023, after Bakker 2001): a
//! corridor of `corridor_len` cells ending in a junction with goals up and down. The goal's side
//! is shown only at the first step; the agent must walk right to the junction and turn to the
//! shown side on the last of its `corridor_len + 1` steps.
//!
//! ```text
//!   observation  [1, y] at the junction and the goal cells, [0, ±1] at the start on the
//!                first step only (the cue), [0, 0] everywhere else
//!   actions      right, up, left, down (moves off the maze are no-ops)
//!   reward       goal_reward if y = goal at the last step; penalty (−1/corridor_len by
//!                default, as Memory-RL's config) on earlier steps where x < t
//! ```
//!
//! The optimal return is 1; a memoryless policy guesses the side and scores 0.5 on average.

use crate::env::{Action, Env, EnvError, EnvRng, EnvSpec, Space, Step};

/// The passive T-Maze of the module docs: a cue at the first step, a choice at the last.
#[derive(Clone, Debug)]
pub struct TMazePassive {
    corridor_len: usize,
    penalty: f64,
    goal_reward: f64,
    x: i64,
    y: i64,
    goal: i64,
    t: usize,
    cue_shown: bool,
    started: bool,
    rng: EnvRng,
    observation_space: Space,
    action_space: Space,
}

impl TMazePassive {
    /// A corridor of `corridor_len ≥ 1` cells, the per-step `penalty` (≤ 0).
    pub fn new(corridor_len: usize, penalty: f64) -> Self {
        assert!(corridor_len >= 1 && penalty <= 0.0);
        Self {
            corridor_len,
            penalty,
            goal_reward: 1.0,
            x: 0,
            y: 0,
            goal: 1,
            t: 0,
            cue_shown: false,
            started: false,
            rng: EnvRng::default(),
            observation_space: Space::bounded(vec![-1.0; 2], vec![1.0; 2]),
            action_space: Space::Discrete(4),
        }
    }

    /// Steps per episode.
    pub fn episode_len(&self) -> usize {
        self.corridor_len + 1
    }

    fn junction(&self) -> i64 {
        self.corridor_len as i64
    }

    fn observation(&mut self) -> Vec<f32> {
        if self.x == 0 {
            let cue = if self.cue_shown { 0 } else { self.goal };
            self.cue_shown = true;
            vec![0.0, cue as f32]
        } else if self.x < self.junction() {
            vec![0.0, 0.0]
        } else {
            vec![1.0, self.y as f32]
        }
    }

    fn start(&mut self) -> Vec<f32> {
        self.x = 0;
        self.y = 0;
        self.t = 0;
        self.cue_shown = false;
        self.started = true;
        self.observation()
    }

    /// Whether `(x, y)` is on the maze: the corridor `y = 0, 0 ≤ x ≤ junction`, and the two
    /// goal cells above and below the junction.
    fn open(&self, x: i64, y: i64) -> bool {
        (y == 0 && (0..=self.junction()).contains(&x)) || (y.abs() == 1 && x == self.junction())
    }
}

impl Env for TMazePassive {
    fn spec(&self) -> EnvSpec {
        let mut spec = EnvSpec::new("TMazePassive-v0");
        if self.corridor_len != 50 {
            spec.kwargs
                .insert("corridor_len".into(), self.corridor_len.into());
        }
        if self.penalty != -1.0 / self.corridor_len as f64 {
            spec.kwargs.insert("penalty".into(), self.penalty.into());
        }
        spec
    }

    crate::env::spaces_in_fields!();

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        self.rng.reseed(seed);
        self.goal = if self.rng.unit() < 0.5 { -1 } else { 1 };
        self.start()
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        self.action_space.validate(action)?;
        if !self.started || self.t >= self.episode_len() {
            return Err(EnvError::NeedsReset);
        }
        let (dx, dy) = match action {
            Action::Discrete(0) => (1, 0),
            Action::Discrete(1) => (0, 1),
            Action::Discrete(2) => (-1, 0),
            _ => (0, -1),
        };
        self.t += 1;
        if self.open(self.x + dx, self.y + dy) {
            self.x += dx;
            self.y += dy;
        }
        let done = self.t >= self.episode_len();
        let reward = if done {
            if self.y == self.goal {
                self.goal_reward
            } else {
                0.0
            }
        } else if self.x < self.t as i64 {
            self.penalty
        } else {
            0.0
        };
        Ok(Step {
            observation: self.observation(),
            reward,
            terminated: done,
            truncated: false,
        })
    }

    /// `[goal]`, the goal's side (−1 down, 1 up).
    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        match state {
            [g] if *g == 1.0 || *g == -1.0 => {
                self.goal = *g as i64;
                Ok(self.start())
            }
            _ => Err(EnvError::InvalidArgument {
                env: "TMazePassive-v0".into(),
                message: format!("the state is [goal] with goal ±1, got {state:?}"),
            }),
        }
    }
    /// The maze as a board: the corridor, the junction's two goal cells (the rewarded one in
    /// the goal colour) and the agent. Memory-RL draws nothing; this is cinder's picture.
    fn render(&self) -> Option<crate::env::Frame> {
        use crate::env::render::{GridDrawing, palette};
        if !self.started {
            return None;
        }
        let cols = self.corridor_len + 1;
        let side = (1024 / cols).clamp(8, 32);
        let cell = |x: i64, y: i64| (1 - y) as usize * cols + x as usize;
        let mut colors = vec![palette::HOLE; 3 * cols];
        for x in 0..=self.junction() {
            colors[cell(x, 0)] = palette::FLOOR;
        }
        colors[cell(0, 0)] = palette::START;
        colors[cell(self.junction(), self.goal)] = palette::GOAL;
        colors[cell(self.junction(), -self.goal)] = palette::PENALTY;
        let agent = cell(self.x, self.y);
        Some(
            GridDrawing {
                rows: 3,
                cols,
                cell: (side, side),
                colors,
                cell_of_state: vec![Some(agent)],
            }
            .draw(0),
        )
    }
}
