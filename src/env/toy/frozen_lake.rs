//! FrozenLake-v1 (Gymnasium 1.4 `FrozenLakeEnv`): cross a frozen lake from S to G without
//! falling into a hole H. Actions: 0 left, 1 down, 2 right, 3 up. Reward 1 on reaching G.

use super::{Drawing, TabularEnv, Transition};
use crate::env::render::{GridDrawing, palette};
use crate::env::{EnvError, EnvSpec};

const MAP_4X4: [&str; 4] = ["SFFF", "FHFH", "FFFH", "HFFG"];
const MAP_8X8: [&str; 8] = [
    "SFFFFFFF", "FFFFFFFF", "FFFHFFFF", "FFFFFHFF", "FFFHFFFF", "FHHFFFHF", "FHFFHFHF", "FFFHFFFG",
];

/// FrozenLake's keyword arguments.
#[derive(Clone, Debug, PartialEq)]
pub struct FrozenLakeConfig {
    /// Rows of the map (`S` start, `F` frozen, `H` hole, `G` goal).
    pub desc: Vec<String>,
    /// With probability `1 − success_rate` the agent slips to one of the two perpendicular moves.
    pub is_slippery: bool,
    /// Probability of the intended move when slippery (Gymnasium: 1/3).
    pub success_rate: f64,
    /// Rewards for reaching (G, H, F).
    pub reward_schedule: [f64; 3],
}

impl FrozenLakeConfig {
    /// Gymnasium's map `"4x4"` or `"8x8"`.
    pub fn map(name: &str, is_slippery: bool) -> Result<Self, EnvError> {
        let rows: &[&str] = match name {
            "4x4" => &MAP_4X4,
            "8x8" => &MAP_8X8,
            other => {
                return Err(EnvError::InvalidArgument {
                    env: "FrozenLake-v1".into(),
                    message: format!("unknown map_name `{other}` (4x4 or 8x8)"),
                });
            }
        };
        Ok(Self {
            desc: rows.iter().map(|r| r.to_string()).collect(),
            is_slippery,
            success_rate: 1.0 / 3.0,
            reward_schedule: [1.0, 0.0, 0.0],
        })
    }
}

/// Builds FrozenLake with the given id (`FrozenLake-v1` or `FrozenLakeDeterministic-v1`).
pub fn frozen_lake(spec: EnvSpec, config: &FrozenLakeConfig) -> Result<TabularEnv, EnvError> {
    super::check_probability(&spec, "success_rate", config.success_rate)?;
    let grid: Vec<&[u8]> = config.desc.iter().map(|r| r.as_bytes()).collect();
    let nrow = grid.len();
    let ncol = grid.first().map_or(0, |r| r.len());
    if nrow == 0 || grid.iter().any(|r| r.len() != ncol) {
        return Err(EnvError::InvalidArgument {
            env: spec.id,
            message: "desc must be non-empty rows of equal length".into(),
        });
    }
    let to_s = |row: usize, col: usize| row * ncol + col;
    let inc = |row: usize, col: usize, a: usize| match a {
        0 => (row, col.saturating_sub(1)),
        1 => ((row + 1).min(nrow - 1), col),
        2 => (row, (col + 1).min(ncol - 1)),
        _ => (row.saturating_sub(1), col),
    };
    let [r_goal, r_hole, r_frozen] = config.reward_schedule;
    let outcome = |row: usize, col: usize, a: usize, p: f64| {
        let (nr, nc) = inc(row, col, a);
        let letter = grid[nr][nc];
        Transition {
            probability: p,
            next_state: to_s(nr, nc),
            reward: match letter {
                b'G' => r_goal,
                b'H' => r_hole,
                _ => r_frozen,
            },
            terminated: letter == b'G' || letter == b'H',
        }
    };
    let fail_rate = (1.0 - config.success_rate) / 2.0;
    let mut table = Vec::with_capacity(nrow * ncol);
    for (row, line) in grid.iter().enumerate() {
        for (col, &letter) in line.iter().enumerate() {
            let s = to_s(row, col);
            table.push(
                (0..4)
                    .map(|a| {
                        if letter == b'G' || letter == b'H' {
                            vec![Transition {
                                probability: 1.0,
                                next_state: s,
                                reward: 0.0,
                                terminated: true,
                            }]
                        } else if config.is_slippery {
                            [(a + 3) % 4, a, (a + 1) % 4]
                                .into_iter()
                                .map(|b| {
                                    let p = if b == a {
                                        config.success_rate
                                    } else {
                                        fail_rate
                                    };
                                    outcome(row, col, b, p)
                                })
                                .collect()
                        } else {
                            vec![outcome(row, col, a, 1.0)]
                        }
                    })
                    .collect(),
            );
        }
    }
    let starts = grid
        .iter()
        .flat_map(|r| r.iter())
        .filter(|&&c| c == b'S')
        .count();
    if starts == 0 {
        return Err(EnvError::InvalidArgument {
            env: spec.id,
            message: "desc has no start cell S".into(),
        });
    }
    let initial = grid
        .iter()
        .flat_map(|r| r.iter())
        .map(|&c| if c == b'S' { 1.0 / starts as f64 } else { 0.0 })
        .collect();
    // Gymnasium's board: min(64·cols, 512) × min(64·rows, 512) pixels.
    let (rows, cols) = (grid.len(), grid[0].len());
    let cell = ((64 * cols).min(512) / cols, (64 * rows).min(512) / rows);
    let drawing = GridDrawing {
        rows,
        cols,
        cell,
        colors: grid
            .iter()
            .flat_map(|r| r.iter())
            .map(|&c| match c {
                b'S' => palette::START,
                b'H' => palette::HOLE,
                b'G' => palette::GOAL,
                _ => palette::FLOOR,
            })
            .collect(),
        cell_of_state: (0..rows * cols).map(Some).collect(),
    };
    Ok(TabularEnv::new(spec, table, initial)?.with_drawing(Drawing::Grid(drawing)))
}
