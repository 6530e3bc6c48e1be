//! The classic-control scenes, line for line as Gymnasium 1.4's `render()` draws them
//! (`gymnasium/envs/classic_control/*.py`): pygame coordinates, then a vertical flip.

use crate::env::render::{BLACK, Canvas, Frame, WHITE, rotate};

/// The box `l..r × b..t` rotated by `angle` about the origin, then moved to `at`: the corners
/// `[(l, b), (l, t), (r, t), (r, b)]` that every classic-control `render` builds this way.
fn placed_box((l, r, t, b): (f64, f64, f64, f64), angle: f64, at: (f64, f64)) -> [(f64, f64); 4] {
    [(l, b), (l, t), (r, t), (r, b)].map(|p| {
        let (x, y) = rotate(p, angle);
        (x + at.0, y + at.1)
    })
}

/// `CartPoleEnv.render`: 600 × 400, the cart at `x`, the pole at angle `theta`.
pub(crate) fn cartpole(x: f64, theta: f64, x_threshold: f64, half_length: f64) -> Frame {
    let width = 600.0;
    let world_width = x_threshold * 2.0;
    let scale = width / world_width;
    let pole_width = 10.0;
    let pole_len = scale * (2.0 * half_length);
    let (cart_width, cart_height) = (50.0, 30.0);
    let mut c = Canvas::new(600, 400, WHITE);
    let (l, r, t, b) = (
        -cart_width / 2.0,
        cart_width / 2.0,
        cart_height / 2.0,
        -cart_height / 2.0,
    );
    let axle_offset = cart_height / 4.0;
    let cart_x = x * scale + width / 2.0;
    let cart_y = 100.0;
    c.polygon(&placed_box((l, r, t, b), 0.0, (cart_x, cart_y)), BLACK);
    let (l, r, t, b) = (
        -pole_width / 2.0,
        pole_width / 2.0,
        pole_len - pole_width / 2.0,
        -pole_width / 2.0,
    );
    let pole = placed_box((l, r, t, b), -theta, (cart_x, cart_y + axle_offset));
    c.polygon(&pole, [202, 152, 101]);
    c.circle(
        cart_x,
        cart_y + axle_offset,
        pole_width / 2.0,
        [129, 132, 203],
    );
    c.line((0.0, cart_y), (width, cart_y), BLACK);
    c.flipped()
}

/// `PendulumEnv.render`: 500 × 500, the rod at angle `theta` (0 upright). Gymnasium also
/// blits an arrow image scaled by the last torque; that image is not drawn here.
pub(crate) fn pendulum(theta: f64) -> Frame {
    let size = 500.0;
    let bound = 2.2;
    let scale = size / (bound * 2.0);
    let offset = size / 2.0;
    let mut c = Canvas::new(500, 500, WHITE);
    let rod_length = scale;
    let rod_width = 0.2 * scale;
    let (l, r, t, b) = (0.0, rod_length, rod_width / 2.0, -rod_width / 2.0);
    let angle = theta + std::f64::consts::FRAC_PI_2;
    let rod = placed_box((l, r, t, b), angle, (offset, offset));
    let red = [204, 77, 77];
    c.polygon(&rod, red);
    c.circle(offset, offset, rod_width / 2.0, red);
    let (ex, ey) = rotate((rod_length, 0.0), angle);
    c.circle(ex + offset, ey + offset, rod_width / 2.0, red);
    c.circle(offset, offset, 0.05 * scale, BLACK);
    c.flipped()
}

fn mountain_height(position: f64) -> f64 {
    (3.0 * position).sin() * 0.45 + 0.55
}

/// `MountainCarEnv.render` (and the continuous version's): 600 × 400, the car at `position`
/// on the hill, the flag at `goal`.
pub(crate) fn mountain_car(
    position: f64,
    min_position: f64,
    max_position: f64,
    goal: f64,
) -> Frame {
    let width = 600.0;
    let world_width = max_position - min_position;
    let scale = width / world_width;
    let (car_width, car_height) = (40.0, 20.0);
    let mut c = Canvas::new(600, 400, WHITE);
    let mut previous = None;
    for i in 0..100 {
        let x = min_position + (max_position - min_position) * i as f64 / 99.0;
        let point = ((x - min_position) * scale, mountain_height(x) * scale);
        if let Some(p) = previous {
            c.line(p, point, BLACK);
        }
        previous = Some(point);
    }
    let clearance = 10.0;
    let (l, r, t, b) = (-car_width / 2.0, car_width / 2.0, car_height, 0.0);
    let angle = (3.0 * position).cos();
    let base = (
        (position - min_position) * scale,
        clearance + mountain_height(position) * scale,
    );
    c.polygon(&placed_box((l, r, t, b), angle, base), BLACK);
    for wheel in [(car_width / 4.0, 0.0), (-car_width / 4.0, 0.0)] {
        let (wx, wy) = rotate(wheel, angle);
        c.circle(wx + base.0, wy + base.1, car_height / 2.5, [128, 128, 128]);
    }
    let flag_x = ((goal - min_position) * scale).floor();
    let flag_y1 = (mountain_height(goal) * scale).floor();
    let flag_y2 = flag_y1 + 50.0;
    c.line((flag_x, flag_y1), (flag_x, flag_y2), BLACK);
    c.polygon(
        &[
            (flag_x, flag_y2),
            (flag_x, flag_y2 - 10.0),
            (flag_x + 25.0, flag_y2 - 5.0),
        ],
        [204, 204, 0],
    );
    c.flipped()
}

/// `AcrobotEnv.render`: 500 × 500, links of lengths `l1`, `l2` at angles `theta1`, `theta2`.
pub(crate) fn acrobot(theta1: f64, theta2: f64, l1: f64, l2: f64) -> Frame {
    let size = 500.0;
    let bound = l1 + l2 + 0.2;
    let scale = size / (bound * 2.0);
    let offset = size / 2.0;
    let mut c = Canvas::new(500, 500, WHITE);
    let p1 = (-l1 * theta1.cos() * scale, l1 * theta1.sin() * scale);
    let p2 = (
        p1.0 - l2 * (theta1 + theta2).cos() * scale,
        p1.1 + l2 * (theta1 + theta2).sin() * scale,
    );
    // Gymnasium's `xys = np.array([[0, 0], p1, p2])[:, ::-1]`: x and y swapped.
    let joints = [(0.0, 0.0), (p1.1, p1.0), (p2.1, p2.0)];
    let half_pi = std::f64::consts::FRAC_PI_2;
    let thetas = [theta1 - half_pi, theta1 + theta2 - half_pi];
    let lengths = [l1 * scale, l2 * scale];
    c.line(
        (-2.2 * scale + offset, scale + offset),
        (2.2 * scale + offset, scale + offset),
        BLACK,
    );
    for ((&(x, y), &th), &length) in joints.iter().zip(&thetas).zip(&lengths) {
        let (x, y) = (x + offset, y + offset);
        let (l, r, t, b) = (0.0, length, 0.1 * scale, -0.1 * scale);
        c.polygon(&placed_box((l, r, t, b), th, (x, y)), [0, 204, 204]);
        c.circle(x, y, 0.1 * scale, [204, 204, 0]);
    }
    c.flipped()
}
