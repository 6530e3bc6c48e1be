//! RGB frames of an env's state ([`Env::render`](super::Env::render)), drawn as Gymnasium's
//! `render_mode="rgb_array"` draws them: the same size, layout, colours and shapes, on a small
//! rasteriser of filled polygons, circles and lines.
//!
//! Gymnasium draws with pygame in a y-down surface and flips it vertically at the end; the
//! classic-control envs here draw in the same coordinates on a [`Canvas`] and flip it the same
//! way, so their geometry reads line by line as Gymnasium's `render`. Gymnasium anti-aliases the
//! edges (pygame's `gfxdraw.aapolygon`); the rasteriser does not, so frames differ from
//! Gymnasium's only along edges (measured in `tests/python/test_render.py`).

/// One RGB frame, row-major from the top-left, 3 bytes per pixel (Gymnasium's
/// `(height, width, 3)` uint8 array).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Frame {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `height × width × 3` bytes.
    pub pixels: Vec<u8>,
}

impl Frame {
    /// The colour of pixel `(x, y)`.
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = (y * self.width + x) * 3;
        [self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]]
    }
}

/// An RGB colour.
pub type Rgb = [u8; 3];

/// White, the classic-control background.
pub const WHITE: Rgb = [255, 255, 255];
/// Black.
pub const BLACK: Rgb = [0, 0, 0];

/// A drawing surface in pygame's coordinates (x right, y down, pixel `(i, j)` covering
/// `[i, i+1) × [j, j+1)`), turned into a [`Frame`] by [`Canvas::frame`] or, for Gymnasium's
/// y-up scenes, [`Canvas::flipped`].
#[derive(Clone, Debug)]
pub struct Canvas {
    width: usize,
    height: usize,
    pixels: Vec<u8>,
}

impl Canvas {
    /// A `width × height` surface filled with `background`.
    pub fn new(width: usize, height: usize, background: Rgb) -> Self {
        let mut pixels = Vec::with_capacity(width * height * 3);
        for _ in 0..width * height {
            pixels.extend_from_slice(&background);
        }
        Self {
            width,
            height,
            pixels,
        }
    }

    fn set(&mut self, x: i64, y: i64, color: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            self.pixels[i..i + 3].copy_from_slice(&color);
        }
    }

    /// Fills the polygon through `points` (any simple or self-intersecting outline, even-odd
    /// rule): every pixel whose centre lies inside.
    pub fn polygon(&mut self, points: &[(f64, f64)], color: Rgb) {
        if points.len() < 3 {
            return;
        }
        let (mut top, mut bottom) = (f64::INFINITY, f64::NEG_INFINITY);
        for &(_, y) in points {
            top = top.min(y);
            bottom = bottom.max(y);
        }
        let first = (top - 0.5).ceil().max(0.0) as i64;
        let last = ((bottom - 0.5).floor() as i64).min(self.height as i64 - 1);
        let mut crossings = Vec::with_capacity(points.len());
        for row in first..=last {
            let y = row as f64 + 0.5;
            crossings.clear();
            for (i, &(x0, y0)) in points.iter().enumerate() {
                let (x1, y1) = points[(i + 1) % points.len()];
                if (y0 <= y) != (y1 <= y) {
                    crossings.push(x0 + (y - y0) / (y1 - y0) * (x1 - x0));
                }
            }
            crossings.sort_by(f64::total_cmp);
            for pair in crossings.chunks_exact(2) {
                let from = (pair[0] - 0.5).ceil() as i64;
                let to = (pair[1] - 0.5).floor() as i64;
                for x in from.max(0)..=to.min(self.width as i64 - 1) {
                    self.set(x, row, color);
                }
            }
        }
    }

    /// Fills the disc of `radius` around `(cx, cy)` as pygame's `gfxdraw.filled_circle` does:
    /// centre and radius truncated to whole pixels (Python's `int`), then every pixel within
    /// the radius of the centre pixel.
    pub fn circle(&mut self, cx: f64, cy: f64, radius: f64, color: Rgb) {
        let (cx, cy, r) = (cx.trunc() as i64, cy.trunc() as i64, radius.trunc() as i64);
        for y in cy - r..=cy + r {
            for x in cx - r..=cx + r {
                if (x - cx).pow(2) + (y - cy).pow(2) <= r * r {
                    self.set(x, y, color);
                }
            }
        }
    }

    /// A one-pixel line from `a` to `b` (pygame's `draw.line` / `gfxdraw.hline` / `vline`).
    pub fn line(&mut self, a: (f64, f64), b: (f64, f64), color: Rgb) {
        let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()) * 2.0)
            .ceil()
            .max(1.0) as usize;
        for i in 0..=steps {
            let t = i as f64 / steps as f64;
            let x = a.0 + t * (b.0 - a.0);
            let y = a.1 + t * (b.1 - a.1);
            self.set(x.floor() as i64, y.floor() as i64, color);
        }
    }

    /// A line `width` pixels wide (a filled quadrilateral around the segment).
    pub fn thick_line(&mut self, a: (f64, f64), b: (f64, f64), width: f64, color: Rgb) {
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let length = (dx * dx + dy * dy).sqrt();
        if length == 0.0 {
            return;
        }
        let (nx, ny) = (-dy / length * width / 2.0, dx / length * width / 2.0);
        self.polygon(
            &[
                (a.0 + nx, a.1 + ny),
                (b.0 + nx, b.1 + ny),
                (b.0 - nx, b.1 - ny),
                (a.0 - nx, a.1 - ny),
            ],
            color,
        );
    }

    /// Fills the axis-aligned rectangle `[x, x + w) × [y, y + h)`.
    pub fn rect(&mut self, x: f64, y: f64, w: f64, h: f64, color: Rgb) {
        self.polygon(&[(x, y), (x + w, y), (x + w, y + h), (x, y + h)], color);
    }

    /// The surface as a frame, as drawn.
    pub fn frame(self) -> Frame {
        Frame {
            width: self.width,
            height: self.height,
            pixels: self.pixels,
        }
    }

    /// The surface flipped top to bottom (pygame's `transform.flip(surf, False, True)`, which
    /// every classic-control `render` ends with).
    pub fn flipped(self) -> Frame {
        let row = self.width * 3;
        let mut pixels = Vec::with_capacity(self.pixels.len());
        for r in (0..self.height).rev() {
            pixels.extend_from_slice(&self.pixels[r * row..(r + 1) * row]);
        }
        Frame {
            width: self.width,
            height: self.height,
            pixels,
        }
    }
}

/// `(x, y)` rotated by `angle` radians (pygame's `Vector2.rotate_rad`: counter-clockwise in a
/// y-up frame).
pub fn rotate((x, y): (f64, f64), angle: f64) -> (f64, f64) {
    let (s, c) = angle.sin_cos();
    (x * c - y * s, x * s + y * c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_filled_square_covers_exactly_its_pixels() {
        let mut c = Canvas::new(10, 10, WHITE);
        c.rect(2.0, 3.0, 4.0, 2.0, BLACK);
        let f = c.frame();
        let black: usize = (0..10)
            .flat_map(|y| (0..10).map(move |x| (x, y)))
            .filter(|&(x, y)| f.pixel(x, y) == BLACK)
            .count();
        assert_eq!(black, 8);
        assert_eq!(f.pixel(2, 3), BLACK);
        assert_eq!(f.pixel(5, 4), BLACK);
        assert_eq!(f.pixel(6, 4), WHITE);
        assert_eq!(f.pixel(2, 5), WHITE);
    }

    #[test]
    fn flipping_moves_the_bottom_row_to_the_top() {
        let mut c = Canvas::new(3, 2, WHITE);
        c.rect(0.0, 0.0, 3.0, 1.0, BLACK);
        let f = c.flipped();
        assert_eq!(f.pixel(0, 1), BLACK);
        assert_eq!(f.pixel(0, 0), WHITE);
    }
}

/// How a grid task draws itself: a `rows × cols` board of coloured cells, each
/// `cell.0 × cell.1` pixels with a thin border, and the agent as a disc on its cell.
/// Gymnasium's toy-text envs blit sprite images on the same boards; the boards here have
/// their size and layout, with flat colours in place of the sprites.
#[derive(Clone, Debug, PartialEq)]
pub struct GridDrawing {
    /// Rows of cells.
    pub rows: usize,
    /// Columns of cells.
    pub cols: usize,
    /// Cell width and height in pixels.
    pub cell: (usize, usize),
    /// Each cell's colour, row-major.
    pub colors: Vec<Rgb>,
    /// The cell the agent is drawn on in each state (`None`: not drawn).
    pub cell_of_state: Vec<Option<usize>>,
}

/// Grid-cell colours: open floor, a hole or wall, the goal, the start, a penalty cell.
pub mod palette {
    use super::Rgb;
    /// Frozen or open floor.
    pub const FLOOR: Rgb = [204, 230, 255];
    /// A hole, a wall, a cell off the board.
    pub const HOLE: Rgb = [40, 60, 90];
    /// The goal.
    pub const GOAL: Rgb = [240, 200, 60];
    /// The start.
    pub const START: Rgb = [170, 130, 90];
    /// A cell with a penalty.
    pub const PENALTY: Rgb = [220, 90, 80];
    /// The cell borders (Gymnasium's FrozenLake draws them in this colour).
    pub const BORDER: Rgb = [180, 200, 230];
    /// The agent.
    pub const AGENT: Rgb = [200, 40, 40];
}

impl GridDrawing {
    /// The board with the agent in `state`.
    pub fn draw(&self, state: usize) -> Frame {
        let (w, h) = self.cell;
        let mut c = Canvas::new(self.cols * w, self.rows * h, WHITE);
        for (i, color) in self.colors.iter().enumerate() {
            let (x, y) = ((i % self.cols * w) as f64, (i / self.cols * h) as f64);
            c.rect(x, y, w as f64, h as f64, palette::BORDER);
            c.rect(x + 1.0, y + 1.0, w as f64 - 2.0, h as f64 - 2.0, *color);
        }
        if let Some(Some(cell)) = self.cell_of_state.get(state) {
            let (x, y) = ((cell % self.cols * w) as f64, (cell / self.cols * h) as f64);
            let radius = w.min(h) as f64 * 0.3;
            c.circle(
                x + w as f64 / 2.0,
                y + h as f64 / 2.0,
                radius,
                palette::AGENT,
            );
        }
        c.frame()
    }
}
