//! The two mountain cars of Gymnasium 1.4: MountainCarContinuous-v0 (`Continuous_MountainCarEnv`)
//! and MountainCar-v0 (`MountainCarEnv`, three discrete actions). They share the track (bounds,
//! goal, reset range `U(-0.6, -0.4)` at rest, observation space) and the wall rule at the left
//! end; they differ in the push and in float types.
//!
//! MountainCarContinuous: Gymnasium stores the state as float32 after every step but starts from
//! a float64 reset state, and mixes Python floats with NumPy float32 scalars (NumPy 2 promotion:
//! a Python float takes the other operand's type). The step below tracks those types so the
//! trajectory matches Gymnasium's bit for bit.
//!
//! MountainCar-v0 keeps its state in float64 throughout (`np.clip` of float64 scalars), so its
//! step is plain `f64` arithmetic:
//!
//! ```text
//!   v ← clip(v + (a − 1)·0.001 − 0.0025·cos(3x), −0.07, 0.07)
//!   x ← clip(x + v, −1.2, 0.6);   v ← 0 if x = −1.2 and v < 0
//!   terminated = x ≥ 0.5 and v ≥ goal_velocity;   reward = −1 every step
//! ```

use super::check_state_len;
use crate::env::{Action, Env, EnvError, EnvRng, EnvSpec, Space, Step, f32r};

const MIN_ACTION: f32 = -1.0;
const MAX_ACTION: f32 = 1.0;
const MIN_POSITION: f64 = -1.2;
const MAX_POSITION: f64 = 0.6;
const MAX_SPEED: f64 = 0.07;
const GOAL_POSITION: f64 = 0.45;
const POWER: f64 = 0.0015;
/// MountainCar-v0's goal (the continuous car's is 0.45).
const DISCRETE_GOAL_POSITION: f64 = 0.5;
const FORCE: f64 = 0.001;
const GRAVITY: f64 = 0.0025;

/// The observation space both cars share: `[position, velocity]`.
fn track_space() -> Space {
    Space::bounded(
        vec![MIN_POSITION as f32, -MAX_SPEED as f32],
        vec![MAX_POSITION as f32, MAX_SPEED as f32],
    )
}

/// Gymnasium's reset: position `U(-0.6, -0.4)`, velocity 0.
fn reset_position(rng: &mut EnvRng, seed: Option<u64>) -> f64 {
    rng.reseed(seed);
    rng.uniform(-0.6, -0.4)
}

/// A NumPy scalar: its value and whether its dtype is float32 (else float64 or a Python float).
#[derive(Clone, Copy, Debug)]
struct Scalar {
    value: f64,
    is_f32: bool,
}

impl Scalar {
    fn f64(value: f64) -> Self {
        Self {
            value,
            is_f32: false,
        }
    }
    /// Rounds a Python-float operand to this scalar's dtype (NumPy 2's weak promotion).
    fn coerce(self, python_float: f64) -> f64 {
        if self.is_f32 {
            f32r(python_float)
        } else {
            python_float
        }
    }
    fn finish(self, value: f64) -> Self {
        Self {
            value: self.coerce(value),
            is_f32: self.is_f32,
        }
    }
}

/// The continuous mountain car: state `[position, velocity]`.
#[derive(Clone, Debug)]
pub struct MountainCarContinuous {
    position: Scalar,
    velocity: Scalar,
    started: bool,
    terminated: bool,
    goal_velocity: f64,
    rng: EnvRng,
    observation_space: Space,
    action_space: Space,
}

impl MountainCarContinuous {
    /// Gymnasium's default, `goal_velocity = 0`.
    pub fn new() -> Self {
        Self::with_goal_velocity(0.0)
    }

    /// Gymnasium's `goal_velocity` keyword.
    pub fn with_goal_velocity(goal_velocity: f64) -> Self {
        Self {
            position: Scalar::f64(0.0),
            velocity: Scalar::f64(0.0),
            started: false,
            terminated: false,
            goal_velocity,
            rng: EnvRng::default(),
            observation_space: track_space(),
            action_space: Space::bounded(vec![MIN_ACTION], vec![MAX_ACTION]),
        }
    }

    fn observation(&self) -> Vec<f32> {
        vec![self.position.value as f32, self.velocity.value as f32]
    }

    fn start(&mut self, position: f64, velocity: f64) -> Vec<f32> {
        self.position = Scalar::f64(position);
        self.velocity = Scalar::f64(velocity);
        self.started = true;
        self.terminated = false;
        self.observation()
    }
}

impl Default for MountainCarContinuous {
    fn default() -> Self {
        Self::new()
    }
}

impl Env for MountainCarContinuous {
    fn spec(&self) -> EnvSpec {
        let mut spec = EnvSpec::new("MountainCarContinuous-v0");
        if self.goal_velocity != 0.0 {
            spec.kwargs.insert(
                "goal_velocity".into(),
                serde_json::json!(self.goal_velocity),
            );
        }
        spec
    }

    crate::env::spaces_in_fields!();

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        let position = reset_position(&mut self.rng, seed);
        self.start(position, 0.0)
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        self.action_space.validate(action)?;
        if !self.started || self.terminated {
            return Err(EnvError::NeedsReset);
        }
        let Action::Continuous(a) = action else {
            unreachable!("validated as continuous")
        };
        let a = a[0];
        let (position, mut velocity) = (self.position, self.velocity);

        // force = min(max(a, -1.0), 1.0): a Python float when clipped, float32 otherwise.
        let force = if a < MIN_ACTION {
            Scalar::f64(MIN_ACTION as f64)
        } else if a > MAX_ACTION {
            Scalar::f64(MAX_ACTION as f64)
        } else {
            Scalar {
                value: a as f64,
                is_f32: true,
            }
        };
        let hill = 0.0025 * position.finish(3.0 * position.value).value.cos();
        let push = force.finish(force.value * force.coerce(POWER));
        let delta = push.finish(push.value - push.coerce(hill));
        velocity = velocity.finish(velocity.value + velocity.coerce(delta.value));
        if velocity.value > velocity.coerce(MAX_SPEED) {
            velocity = Scalar::f64(MAX_SPEED);
        }
        if velocity.value < velocity.coerce(-MAX_SPEED) {
            velocity = Scalar::f64(-MAX_SPEED);
        }
        let mut position = position.finish(position.value + position.coerce(velocity.value));
        if position.value > position.coerce(MAX_POSITION) {
            position = Scalar::f64(MAX_POSITION);
        }
        if position.value < position.coerce(MIN_POSITION) {
            position = Scalar::f64(MIN_POSITION);
        }
        if position.value == position.coerce(MIN_POSITION) && velocity.value < 0.0 {
            velocity = Scalar::f64(0.0);
        }
        let terminated = position.value >= position.coerce(GOAL_POSITION)
            && velocity.value >= velocity.coerce(self.goal_velocity);
        let mut reward = if terminated { 100.0 } else { 0.0 };
        reward -= (a as f64).powi(2) * 0.1;

        // self.state = np.array([position, velocity], dtype=np.float32)
        let as_f32 = |s: Scalar| Scalar {
            value: f32r(s.value),
            is_f32: true,
        };
        self.position = as_f32(position);
        self.velocity = as_f32(velocity);
        self.terminated = terminated;
        Ok(Step {
            observation: self.observation(),
            reward,
            terminated,
            truncated: false,
        })
    }

    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        check_state_len("MountainCarContinuous-v0", state, 2)?;
        Ok(self.start(state[0], state[1]))
    }
    fn render(&self) -> Option<crate::env::Frame> {
        self.started.then(|| {
            super::render::mountain_car(
                self.position.value,
                MIN_POSITION,
                MAX_POSITION,
                GOAL_POSITION,
            )
        })
    }
}

/// MountainCar-v0: the car with three actions (0 push left, 1 no push, 2 push right) and a
/// reward of −1 per step; state `[position, velocity]` in float64.
#[derive(Clone, Debug)]
pub struct MountainCar {
    position: f64,
    velocity: f64,
    started: bool,
    terminated: bool,
    goal_velocity: f64,
    rng: EnvRng,
    observation_space: Space,
    action_space: Space,
}

impl MountainCar {
    /// Gymnasium's default, `goal_velocity = 0`.
    pub fn new() -> Self {
        Self::with_goal_velocity(0.0)
    }

    /// Gymnasium's `goal_velocity` keyword.
    pub fn with_goal_velocity(goal_velocity: f64) -> Self {
        Self {
            position: 0.0,
            velocity: 0.0,
            started: false,
            terminated: false,
            goal_velocity,
            rng: EnvRng::default(),
            observation_space: track_space(),
            action_space: Space::Discrete(3),
        }
    }

    fn start(&mut self, position: f64, velocity: f64) -> Vec<f32> {
        self.position = position;
        self.velocity = velocity;
        self.started = true;
        self.terminated = false;
        vec![position as f32, velocity as f32]
    }
}

impl Default for MountainCar {
    fn default() -> Self {
        Self::new()
    }
}

impl Env for MountainCar {
    fn spec(&self) -> EnvSpec {
        let mut spec = EnvSpec::new("MountainCar-v0");
        if self.goal_velocity != 0.0 {
            spec.kwargs.insert(
                "goal_velocity".into(),
                serde_json::json!(self.goal_velocity),
            );
        }
        spec
    }

    crate::env::spaces_in_fields!();

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        let position = reset_position(&mut self.rng, seed);
        self.start(position, 0.0)
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        self.action_space.validate(action)?;
        if !self.started || self.terminated {
            return Err(EnvError::NeedsReset);
        }
        let Action::Discrete(a) = *action else {
            unreachable!("validated as discrete")
        };
        let mut velocity =
            self.velocity + (a as f64 - 1.0) * FORCE + (3.0 * self.position).cos() * (-GRAVITY);
        velocity = velocity.clamp(-MAX_SPEED, MAX_SPEED);
        let position = (self.position + velocity).clamp(MIN_POSITION, MAX_POSITION);
        if position == MIN_POSITION && velocity < 0.0 {
            velocity = 0.0;
        }
        let terminated = position >= DISCRETE_GOAL_POSITION && velocity >= self.goal_velocity;
        self.position = position;
        self.velocity = velocity;
        self.terminated = terminated;
        Ok(Step {
            observation: vec![position as f32, velocity as f32],
            reward: -1.0,
            terminated,
            truncated: false,
        })
    }

    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        check_state_len("MountainCar-v0", state, 2)?;
        Ok(self.start(state[0], state[1]))
    }
    fn render(&self) -> Option<crate::env::Frame> {
        self.started.then(|| {
            super::render::mountain_car(
                self.position,
                MIN_POSITION,
                MAX_POSITION,
                DISCRETE_GOAL_POSITION,
            )
        })
    }
}
