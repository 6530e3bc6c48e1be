//! Taxi-v4 (Gymnasium 1.4 `TaxiEnv`, Dietterich 2000): pick a passenger up at one of four
//! stands and drop them at their destination on a 5×5 grid with walls.
//!
//! State `((row·5 + col)·5 + passenger)·4 + destination`; actions 0 south, 1 north, 2 east,
//! 3 west, 4 pickup, 5 dropoff. Reward −1 per step, +20 for a correct dropoff, −10 for an
//! illegal pickup or dropoff. With `is_rainy`, moves go sideways with probability 0.2.

use super::{Drawing, TabularEnv, Transition};
use crate::env::Frame;
use crate::env::render::{BLACK, Canvas, palette};
use crate::env::{EnvError, EnvSpec};

const MAP: [&[u8]; 7] = [
    b"+---------+",
    b"|R: | : :G|",
    b"| : | : : |",
    b"| : : : : |",
    b"| | : | : |",
    b"|Y| : |B: |",
    b"+---------+",
];
const LOCS: [(usize, usize); 4] = [(0, 0), (0, 4), (4, 0), (4, 3)];
const MAX_ROW: usize = 4;
const MAX_COL: usize = 4;

/// Taxi's keyword arguments (`fickle_passenger` is not supported).
#[derive(Clone, Debug, PartialEq)]
pub struct TaxiConfig {
    /// Moves slip sideways with probability `1 − rainy_probability`.
    pub is_rainy: bool,
    /// Probability of the intended move when rainy.
    pub rainy_probability: f64,
}

impl Default for TaxiConfig {
    fn default() -> Self {
        Self {
            is_rainy: false,
            rainy_probability: 0.8,
        }
    }
}

fn encode(row: usize, col: usize, pass: usize, dest: usize) -> usize {
    ((row * 5 + col) * 5 + pass) * 4 + dest
}

/// Decodes a Taxi state into `(row, col, passenger, destination)`.
pub fn decode(state: usize) -> (usize, usize, usize, usize) {
    (state / 100, (state / 20) % 5, (state / 4) % 5, state % 4)
}

fn open_east(row: usize, col: usize) -> bool {
    MAP[1 + row][2 * col + 2] == b':'
}

fn open_west(row: usize, col: usize) -> bool {
    MAP[1 + row][2 * col] == b':'
}

fn loc_index(loc: (usize, usize)) -> Option<usize> {
    LOCS.iter().position(|&l| l == loc)
}

/// Pickup: (new passenger index, reward).
fn pickup(loc: (usize, usize), pass: usize) -> (usize, f64) {
    if pass < 4 && loc == LOCS[pass] {
        (4, -1.0)
    } else {
        (pass, -10.0)
    }
}

/// Dropoff: (new passenger index, reward, terminated).
fn dropoff(loc: (usize, usize), pass: usize, dest: usize) -> (usize, f64, bool) {
    match loc_index(loc) {
        _ if loc == LOCS[dest] && pass == 4 => (dest, 20.0, true),
        Some(stand) if pass == 4 => (stand, -1.0, false),
        _ => (pass, -10.0, false),
    }
}

/// Gymnasium's `_calc_new_position` for a sideways slip.
fn slip(row: usize, col: usize, (dr, dc): (isize, isize)) -> (usize, usize) {
    let nr = (row as isize + dr).clamp(0, MAX_ROW as isize) as usize;
    let nc = (col as isize + dc).clamp(0, MAX_COL as isize) as usize;
    if dc == 1 && MAP[1 + nr][2 * nc] != b':' {
        return (row, col);
    }
    if dc == -1 && MAP[1 + nr][2 * nc + 2] != b':' {
        return (row, col);
    }
    (nr, nc)
}

fn dry(row: usize, col: usize, pass: usize, dest: usize, action: usize) -> Vec<Transition> {
    let (mut nr, mut nc, mut np) = (row, col, pass);
    let mut reward = -1.0;
    let mut terminated = false;
    match action {
        0 => nr = (row + 1).min(MAX_ROW),
        1 => nr = row.saturating_sub(1),
        2 if open_east(row, col) => nc = (col + 1).min(MAX_COL),
        3 if open_west(row, col) => nc = col.saturating_sub(1),
        4 => (np, reward) = pickup((row, col), pass),
        5 => (np, reward, terminated) = dropoff((row, col), pass, dest),
        _ => {}
    }
    vec![Transition {
        probability: 1.0,
        next_state: encode(nr, nc, np, dest),
        reward,
        terminated,
    }]
}

fn rainy(
    row: usize,
    col: usize,
    pass: usize,
    dest: usize,
    action: usize,
    p: f64,
) -> Vec<Transition> {
    const MOVES: [[(isize, isize); 3]; 4] = [
        [(1, 0), (0, 1), (0, -1)],
        [(-1, 0), (0, -1), (0, 1)],
        [(0, 1), (-1, 0), (1, 0)],
        [(0, -1), (1, 0), (-1, 0)],
    ];
    if action >= 4 {
        return dry(row, col, pass, dest, action);
    }
    let can_move = match action {
        0 => row < MAX_ROW,
        1 => row > 0,
        2 => open_east(row, col),
        _ => open_west(row, col),
    };
    let (mut intended, mut left, mut right) = ((row, col), (row, col), (row, col));
    if can_move {
        let (dr, dc) = MOVES[action][0];
        intended = (
            (row as isize + dr).clamp(0, MAX_ROW as isize) as usize,
            (col as isize + dc).clamp(0, MAX_COL as isize) as usize,
        );
        left = slip(row, col, MOVES[action][1]);
        right = slip(row, col, MOVES[action][2]);
    }
    let lateral = (1.0 - p) / 2.0;
    [(p, intended), (lateral, left), (lateral, right)]
        .into_iter()
        .map(|(probability, (r, c))| Transition {
            probability,
            next_state: encode(r, c, pass, dest),
            reward: -1.0,
            terminated: false,
        })
        .collect()
}

/// Builds Taxi-v4.
pub fn taxi(spec: EnvSpec, config: &TaxiConfig) -> Result<TabularEnv, EnvError> {
    super::check_probability(&spec, "rainy_probability", config.rainy_probability)?;
    let mut table = vec![Vec::new(); 500];
    let mut initial = vec![0.0; 500];
    for row in 0..5 {
        for col in 0..5 {
            for pass in 0..5 {
                for dest in 0..4 {
                    let s = encode(row, col, pass, dest);
                    if pass < 4 && pass != dest {
                        initial[s] += 1.0;
                    }
                    table[s] = (0..6)
                        .map(|a| {
                            if config.is_rainy {
                                rainy(row, col, pass, dest, a, config.rainy_probability)
                            } else {
                                dry(row, col, pass, dest, a)
                            }
                        })
                        .collect();
                }
            }
        }
    }
    let total: f64 = initial.iter().sum();
    initial.iter_mut().for_each(|p| *p /= total);
    Ok(TabularEnv::new(spec, table, initial)?.with_drawing(Drawing::Taxi))
}

/// Taxi's picture of `state` on Gymnasium 1.4's board: a 536 × 456 canvas with the 5 × 5
/// grid of 88 × 56-pixel cells from (48, 128), its walls and four coloured pads, the
/// destination outlined, the passenger where they wait, and the taxi (green with the
/// passenger aboard). Gymnasium blits pixel-art sprites here; these are flat colours.
pub(super) fn draw(state: usize) -> Frame {
    const ORIGIN: (f64, f64) = (48.0, 128.0);
    const CELL: (f64, f64) = (88.0, 56.0);
    let (row, col, passenger, destination) = decode(state);
    let mut c = Canvas::new(536, 456, [250, 250, 246]);
    let at = |(r, k): (usize, usize)| (ORIGIN.0 + k as f64 * CELL.0, ORIGIN.1 + r as f64 * CELL.1);
    let (w, h) = (5.0 * CELL.0, 5.0 * CELL.1);
    c.rect(
        ORIGIN.0 - 8.0,
        ORIGIN.1 - 8.0,
        w + 16.0,
        h + 16.0,
        palette::HOLE,
    );
    c.rect(ORIGIN.0, ORIGIN.1, w, h, palette::FLOOR);
    let pads = [[220, 80, 80], [80, 170, 80], [230, 200, 50], [80, 120, 220]];
    for (loc, color) in LOCS.iter().zip(pads) {
        let (x, y) = at(*loc);
        c.rect(x, y, CELL.0, CELL.1, color);
    }
    // A wall east of (r, k) where the map has `|` between the two cells.
    for r in 0..=MAX_ROW {
        for k in 0..MAX_COL {
            if MAP[1 + r][2 * k + 2] == b'|' {
                let (x, y) = at((r, k + 1));
                c.rect(x - 4.0, y, 8.0, CELL.1, palette::HOLE);
            }
        }
    }
    let (dx, dy) = at(LOCS[destination]);
    for (x, y, rw, rh) in [
        (dx, dy, CELL.0, 4.0),
        (dx, dy + CELL.1 - 4.0, CELL.0, 4.0),
        (dx, dy, 4.0, CELL.1),
        (dx + CELL.0 - 4.0, dy, 4.0, CELL.1),
    ] {
        c.rect(x, y, rw, rh, BLACK);
    }
    if passenger < 4 {
        let (px, py) = at(LOCS[passenger]);
        c.circle(px + CELL.0 / 2.0, py + CELL.1 / 2.0, 12.0, [40, 40, 160]);
    }
    let (tx, ty) = at((row, col));
    let taxi = if passenger == 4 {
        [60, 180, 60]
    } else {
        [250, 180, 0]
    };
    c.rect(tx + 16.0, ty + 12.0, CELL.0 - 32.0, CELL.1 - 24.0, taxi);
    c.frame()
}
