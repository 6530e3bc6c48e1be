//! `LectureGrid-v0`: the five-cell grid world of the robotics lecture.
//!
//! ```text
//!   a  b  c
//!      d  e
//! ```
//! Actions 0 = right (R), 1 = down (D); a move off the grid stays put. The reward is that of
//! the cell the action is taken in: −1 in a, b and d; in c any action gives +10 and ends the
//! episode, in e any action gives −10 and ends it. The episode starts in a.

use super::{Drawing, TabularEnv, Transition};
use crate::env::EnvSpec;
use crate::env::render::{GridDrawing, palette};

/// The cells, in state-index order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LectureCell {
    /// Top left, the start.
    A = 0,
    /// Top middle.
    B = 1,
    /// Top right, the +10 exit.
    C = 2,
    /// Bottom middle (under b).
    D = 3,
    /// Bottom right (under c), the −10 exit.
    E = 4,
}

/// Builds the lecture grid.
pub fn lecture_grid() -> TabularEnv {
    use LectureCell::*;
    let step = |next: LectureCell, reward: f64| {
        vec![Transition {
            probability: 1.0,
            next_state: next as usize,
            reward,
            terminated: false,
        }]
    };
    let exit = |cell: LectureCell, reward: f64| {
        vec![Transition {
            probability: 1.0,
            next_state: cell as usize,
            reward,
            terminated: true,
        }]
    };
    // [right, down] for each of a, b, c, d, e.
    let table = vec![
        vec![step(B, -1.0), step(A, -1.0)],
        vec![step(C, -1.0), step(D, -1.0)],
        vec![exit(C, 10.0), exit(C, 10.0)],
        vec![step(E, -1.0), step(D, -1.0)],
        vec![exit(E, -10.0), exit(E, -10.0)],
    ];
    let mut initial = vec![0.0; 5];
    initial[A as usize] = 1.0;
    // Two rows of three 64-pixel cells: a b c over (off the grid) d e.
    let drawing = GridDrawing {
        rows: 2,
        cols: 3,
        cell: (64, 64),
        colors: vec![
            palette::START,
            palette::FLOOR,
            palette::GOAL,
            palette::HOLE,
            palette::FLOOR,
            palette::PENALTY,
        ],
        cell_of_state: vec![Some(0), Some(1), Some(2), Some(4), Some(5)],
    };
    TabularEnv::new(EnvSpec::new("LectureGrid-v0"), table, initial)
        .expect("the lecture grid's fixed table is a valid MDP")
        .with_drawing(Drawing::Grid(drawing))
}
