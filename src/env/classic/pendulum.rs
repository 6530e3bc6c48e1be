//! Pendulum-v1, Gymnasium 1.4's `PendulumEnv`: swing a pendulum up and hold it.
//!
//! Episodes never terminate; the registry's 200-step time limit truncates them, so agents must
//! bootstrap at the end of every episode.

use std::f64::consts::PI;

use super::check_state_len;
use crate::env::{Action, Env, EnvError, EnvRng, EnvSpec, Space, Step};

const MAX_SPEED: f64 = 8.0;
const MAX_TORQUE: f32 = 2.0;
const DT: f64 = 0.05;
const MASS: f64 = 1.0;
const LENGTH: f64 = 1.0;

/// The inverted pendulum. State `[θ, θ̇]` (f64); observation `[cos θ, sin θ, θ̇]` (f32).
#[derive(Clone, Debug)]
pub struct Pendulum {
    state: Option<[f64; 2]>,
    g: f64,
    rng: EnvRng,
    observation_space: Space,
    action_space: Space,
}

impl Pendulum {
    /// Gymnasium's default, `g = 10.0`.
    pub fn new() -> Self {
        Self::with_gravity(10.0)
    }

    /// Gymnasium's `g` keyword.
    pub fn with_gravity(g: f64) -> Self {
        Self {
            state: None,
            g,
            rng: EnvRng::default(),
            observation_space: Space::symmetric(&[1.0, 1.0, MAX_SPEED as f32]),
            action_space: Space::symmetric(&[MAX_TORQUE]),
        }
    }

    fn observation(state: &[f64; 2]) -> Vec<f32> {
        let [theta, theta_dot] = *state;
        vec![theta.cos() as f32, theta.sin() as f32, theta_dot as f32]
    }

    /// The gravity `g` the pendulum was made with.
    pub fn gravity(&self) -> f64 {
        self.g
    }

    /// The Jacobians `(A, B)` of one step at the upright equilibrium (θ = 0, θ̇ = 0, torque 0),
    /// derived by hand from [`step`](Env::step)'s semi-implicit Euler update:
    /// `[θ', θ̇']ᵀ ≈ A [θ, θ̇]ᵀ + B u` for small angles and torques (inside both clips).
    ///
    /// ```text
    ///   θ̇' = θ̇ + (3g/(2l) sin θ + 3/(m l²) u) dt       θ' = θ + θ̇' dt
    ///   A = [[1 + 3g/(2l) dt², dt], [3g/(2l) dt, 1]]    B = [3/(m l²) dt², 3/(m l²) dt]
    /// ```
    pub fn upright_linearisation(&self) -> ([[f64; 2]; 2], [f64; 2]) {
        let gravity_gain = 3.0 * self.g / (2.0 * LENGTH) * DT;
        let torque_gain = 3.0 / (MASS * LENGTH * LENGTH) * DT;
        let a = [[1.0 + gravity_gain * DT, DT], [gravity_gain, 1.0]];
        let b = [torque_gain * DT, torque_gain];
        (a, b)
    }
}

impl Default for Pendulum {
    fn default() -> Self {
        Self::new()
    }
}

/// Wraps an angle into `[-π, π)` exactly as NumPy's `(x + π) % 2π − π`.
fn angle_normalize(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

impl Env for Pendulum {
    fn spec(&self) -> EnvSpec {
        let mut spec = EnvSpec::new("Pendulum-v1");
        if self.g != 10.0 {
            spec.kwargs.insert("g".into(), serde_json::json!(self.g));
        }
        spec
    }

    crate::env::spaces_in_fields!();

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        self.rng.reseed(seed);
        let state = [self.rng.uniform(-PI, PI), self.rng.uniform(-1.0, 1.0)];
        self.state = Some(state);
        Self::observation(&state)
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        self.action_space.validate(action)?;
        let [th, thdot] = self.state.ok_or(EnvError::NeedsReset)?;
        let Action::Continuous(a) = action else {
            unreachable!("validated as continuous")
        };
        // Gymnasium clips the float32 torque and then mixes float32 and float64 arithmetic
        // (NumPy 2 promotion rules); the casts below reproduce it bit for bit.
        let u: f32 = a[0].clamp(-MAX_TORQUE, MAX_TORQUE);
        let torque_cost = (0.001f32 * (u * u)) as f64;
        let costs = angle_normalize(th).powi(2) + 0.1 * (thdot * thdot) + torque_cost;
        let torque_term = ((3.0 / (MASS * LENGTH * LENGTH)) as f32 * u) as f64;
        let mut new_thdot = thdot + (3.0 * self.g / (2.0 * LENGTH) * th.sin() + torque_term) * DT;
        new_thdot = new_thdot.clamp(-MAX_SPEED, MAX_SPEED);
        let new_th = th + new_thdot * DT;
        let state = [new_th, new_thdot];
        self.state = Some(state);
        Ok(Step {
            observation: Self::observation(&state),
            reward: -costs,
            terminated: false,
            truncated: false,
        })
    }

    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        check_state_len("Pendulum-v1", state, 2)?;
        let s = [state[0], state[1]];
        self.state = Some(s);
        Ok(Self::observation(&s))
    }
    fn render(&self) -> Option<crate::env::Frame> {
        Some(super::render::pendulum(self.state?[0]))
    }
}
