//! Acrobot-v1, Gymnasium 1.4's `AcrobotEnv` with the "book" dynamics (Sutton & Barto) and
//! one classic RK4 step of `dt = 0.2` per action.

use std::f64::consts::PI;

use super::check_state_len;
use crate::env::{Action, Env, EnvError, EnvRng, EnvSpec, Space, Step, f32r};

const DT: f64 = 0.2;
const LINK_LENGTH_1: f64 = 1.0;
/// The second link's length (only drawn: the dynamics, as Gymnasium's, use the first's).
const LINK_LENGTH_2: f64 = 1.0;
const LINK_MASS_1: f64 = 1.0;
const LINK_MASS_2: f64 = 1.0;
const LINK_COM_POS_1: f64 = 0.5;
const LINK_COM_POS_2: f64 = 0.5;
const LINK_MOI: f64 = 1.0;
const MAX_VEL_1: f64 = 4.0 * PI;
const MAX_VEL_2: f64 = 9.0 * PI;
const AVAIL_TORQUE: [f64; 3] = [-1.0, 0.0, 1.0];

/// The two-link acrobot. State `[θ1, θ2, θ̇1, θ̇2]` (f64); observation
/// `[cos θ1, sin θ1, cos θ2, sin θ2, θ̇1, θ̇2]` (f32).
#[derive(Clone, Debug)]
pub struct Acrobot {
    state: Option<[f64; 4]>,
    terminated: bool,
    rng: EnvRng,
    observation_space: Space,
    action_space: Space,
}

impl Acrobot {
    /// Gymnasium's `Acrobot-v1` (no torque noise).
    pub fn new() -> Self {
        Self {
            state: None,
            terminated: false,
            rng: EnvRng::default(),
            observation_space: Space::symmetric(&[
                1.0,
                1.0,
                1.0,
                1.0,
                MAX_VEL_1 as f32,
                MAX_VEL_2 as f32,
            ]),
            action_space: Space::Discrete(3),
        }
    }

    fn observation(s: &[f64; 4]) -> Vec<f32> {
        vec![
            s[0].cos() as f32,
            s[0].sin() as f32,
            s[1].cos() as f32,
            s[1].sin() as f32,
            s[2] as f32,
            s[3] as f32,
        ]
    }

    fn is_terminal(s: &[f64; 4]) -> bool {
        -s[0].cos() - (s[1] + s[0]).cos() > 1.0
    }
}

impl Default for Acrobot {
    fn default() -> Self {
        Self::new()
    }
}

/// Time derivative of `[θ1, θ2, θ̇1, θ̇2, torque]` (the torque is held constant), written in
/// Gymnasium's operation order.
fn dsdt(s: &[f64; 5]) -> [f64; 5] {
    let (m1, m2, l1, lc1, lc2) = (
        LINK_MASS_1,
        LINK_MASS_2,
        LINK_LENGTH_1,
        LINK_COM_POS_1,
        LINK_COM_POS_2,
    );
    let (i1, i2) = (LINK_MOI, LINK_MOI);
    let g = 9.8;
    let [theta1, theta2, dtheta1, dtheta2, a] = *s;
    let d1 =
        m1 * (lc1 * lc1) + m2 * ((l1 * l1) + (lc2 * lc2) + 2.0 * l1 * lc2 * theta2.cos()) + i1 + i2;
    let d2 = m2 * ((lc2 * lc2) + l1 * lc2 * theta2.cos()) + i2;
    let phi2 = m2 * lc2 * g * (theta1 + theta2 - PI / 2.0).cos();
    let phi1 = -m2 * l1 * lc2 * (dtheta2 * dtheta2) * theta2.sin()
        - 2.0 * m2 * l1 * lc2 * dtheta2 * dtheta1 * theta2.sin()
        + (m1 * lc1 + m2 * l1) * g * (theta1 - PI / 2.0).cos()
        + phi2;
    let ddtheta2 = (a + d2 / d1 * phi1 - m2 * l1 * lc2 * (dtheta1 * dtheta1) * theta2.sin() - phi2)
        / (m2 * (lc2 * lc2) + i2 - (d2 * d2) / d1);
    let ddtheta1 = -(d2 * ddtheta2 + phi1) / d1;
    [dtheta1, dtheta2, ddtheta1, ddtheta2, 0.0]
}

fn axpy(y: &[f64; 5], h: f64, k: &[f64; 5]) -> [f64; 5] {
    std::array::from_fn(|i| y[i] + h * k[i])
}

/// One RK4 step over `[0, DT]`, as Gymnasium's `rk4`.
fn rk4(y0: &[f64; 5]) -> [f64; 4] {
    let dt = DT - 0.0;
    let dt2 = dt / 2.0;
    let k1 = dsdt(y0);
    let k2 = dsdt(&axpy(y0, dt2, &k1));
    let k3 = dsdt(&axpy(y0, dt2, &k2));
    let k4 = dsdt(&axpy(y0, dt, &k3));
    std::array::from_fn(|i| y0[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
}

/// Gymnasium's `wrap`: shifts by whole periods into `[m, M]`.
fn wrap(mut x: f64, m: f64, big_m: f64) -> f64 {
    let diff = big_m - m;
    // Far outside (a state set from a file, say), subtracting one period at a time would take
    // forever or, past 2⁵³ periods, never change x; jump most of the way first. Within a
    // thousand periods the loop below runs exactly as Gymnasium's does.
    if !x.is_finite() {
        return x;
    }
    if (x - m).abs() > 1000.0 * diff {
        x = m + (x - m).rem_euclid(diff);
    }
    while x > big_m {
        x -= diff;
    }
    while x < m {
        x += diff;
    }
    x
}

impl Env for Acrobot {
    fn spec(&self) -> EnvSpec {
        EnvSpec::new("Acrobot-v1")
    }

    crate::env::spaces_in_fields!();

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        self.rng.reseed(seed);
        // Gymnasium draws float64 and casts the state to float32.
        let state = std::array::from_fn(|_| f32r(self.rng.uniform(-0.1, 0.1)));
        self.state = Some(state);
        self.terminated = false;
        Self::observation(&state)
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        self.action_space.validate(action)?;
        let s = match self.state {
            Some(s) if !self.terminated => s,
            _ => return Err(EnvError::NeedsReset),
        };
        let Action::Discrete(a) = action else {
            unreachable!("validated as discrete")
        };
        let augmented = [s[0], s[1], s[2], s[3], AVAIL_TORQUE[*a]];
        let mut ns = rk4(&augmented);
        ns[0] = wrap(ns[0], -PI, PI);
        ns[1] = wrap(ns[1], -PI, PI);
        ns[2] = ns[2].clamp(-MAX_VEL_1, MAX_VEL_1);
        ns[3] = ns[3].clamp(-MAX_VEL_2, MAX_VEL_2);
        self.state = Some(ns);
        let terminated = Self::is_terminal(&ns);
        self.terminated = terminated;
        Ok(Step {
            observation: Self::observation(&ns),
            reward: if terminated { 0.0 } else { -1.0 },
            terminated,
            truncated: false,
        })
    }

    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        check_state_len("Acrobot-v1", state, 4)?;
        let s = [state[0], state[1], state[2], state[3]];
        self.state = Some(s);
        self.terminated = false;
        Ok(Self::observation(&s))
    }
    fn render(&self) -> Option<crate::env::Frame> {
        let s = self.state?;
        Some(super::render::acrobot(
            s[0],
            s[1],
            LINK_LENGTH_1,
            LINK_LENGTH_2,
        ))
    }
}
