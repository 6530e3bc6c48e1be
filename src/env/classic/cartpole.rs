//! CartPole-v1 (Barto, Sutton & Anderson 1983), Gymnasium 1.4's `CartPoleEnv`, and
//! `ContinuousCartPole-v0`: the same dynamics driven by a force `10·a`, `a ∈ [-1, 1]`.

use super::check_state_len;
use crate::env::{Action, Env, EnvError, EnvRng, EnvSpec, Space, Step};

const GRAVITY: f64 = 9.8;
const MASS_CART: f64 = 1.0;
const MASS_POLE: f64 = 0.1;
const TOTAL_MASS: f64 = MASS_POLE + MASS_CART;
/// Half the pole's length.
const LENGTH: f64 = 0.5;
const POLE_MASS_LENGTH: f64 = MASS_POLE * LENGTH;
const FORCE_MAG: f64 = 10.0;
/// Seconds between state updates (explicit Euler).
const TAU: f64 = 0.02;
const X_THRESHOLD: f64 = 2.4;

fn theta_threshold() -> f64 {
    12.0 * 2.0 * std::f64::consts::PI / 360.0
}

/// The cart-pole task. The state is `[x, ẋ, θ, θ̇]` in f64; observations are its f32 cast.
#[derive(Clone, Debug)]
pub struct CartPole {
    state: Option<[f64; 4]>,
    terminated: bool,
    continuous: bool,
    sutton_barto_reward: bool,
    rng: EnvRng,
    observation_space: Space,
    action_space: Space,
}

impl CartPole {
    /// `CartPole-v1`: `Discrete(2)` actions (0 pushes left, 1 right).
    pub fn new() -> Self {
        Self::build(false)
    }

    /// `ContinuousCartPole-v0`: a `Box([-1], [1])` action, force `10·clip(a, -1, 1)`.
    pub fn continuous() -> Self {
        Self::build(true)
    }

    /// Gymnasium's `sutton_barto_reward` option: reward 0 per step and −1 on termination.
    pub fn with_sutton_barto_reward(mut self, on: bool) -> Self {
        self.sutton_barto_reward = on;
        self
    }

    fn build(continuous: bool) -> Self {
        let th = theta_threshold();
        let high = [
            (X_THRESHOLD * 2.0) as f32,
            f32::INFINITY,
            (th * 2.0) as f32,
            f32::INFINITY,
        ];
        Self {
            state: None,
            terminated: false,
            continuous,
            sutton_barto_reward: false,
            rng: EnvRng::default(),
            observation_space: Space::symmetric(&high),
            action_space: if continuous {
                Space::symmetric(&[1.0])
            } else {
                Space::Discrete(2)
            },
        }
    }

    fn observation(state: &[f64; 4]) -> Vec<f32> {
        state.iter().map(|&v| v as f32).collect()
    }

    /// The Jacobians `(A, B)` of one step of `ContinuousCartPole-v0` at the upright
    /// equilibrium (state 0, action 0), derived by hand from [`step`](Env::step)'s equations:
    /// `s' ≈ A s + B a` for small `s = [x, ẋ, θ, θ̇]` and action `a` (force `10·a`).
    ///
    /// ```text
    ///   D = l (4/3 − m_p / M)            at θ = 0 (l: half the pole's length, M = m_c + m_p)
    ///   ∂θ̈/∂θ = g / D                    ∂θ̈/∂F = −1 / (M D)
    ///   ∂ẍ/∂θ = −m_p l g / (M D)          ∂ẍ/∂F = 1/M + m_p l / (M² D)
    ///   explicit Euler over τ:  A = I + τ ∂(ẋ, ẍ, θ̇, θ̈)/∂s,  B = 10 τ ∂(ẋ, ẍ, θ̇, θ̈)/∂F
    /// ```
    pub fn upright_linearisation() -> ([[f64; 4]; 4], [f64; 4]) {
        let d = LENGTH * (4.0 / 3.0 - MASS_POLE / TOTAL_MASS);
        let theta_acc_theta = GRAVITY / d;
        let theta_acc_force = -1.0 / (TOTAL_MASS * d);
        let x_acc_theta = -POLE_MASS_LENGTH * theta_acc_theta / TOTAL_MASS;
        let x_acc_force = 1.0 / TOTAL_MASS - POLE_MASS_LENGTH * theta_acc_force / TOTAL_MASS;
        let a = [
            [1.0, TAU, 0.0, 0.0],
            [0.0, 1.0, TAU * x_acc_theta, 0.0],
            [0.0, 0.0, 1.0, TAU],
            [0.0, 0.0, TAU * theta_acc_theta, 1.0],
        ];
        let b = [
            0.0,
            TAU * FORCE_MAG * x_acc_force,
            0.0,
            TAU * FORCE_MAG * theta_acc_force,
        ];
        (a, b)
    }
}

impl Default for CartPole {
    fn default() -> Self {
        Self::new()
    }
}

impl Env for CartPole {
    fn spec(&self) -> EnvSpec {
        let mut spec = EnvSpec::new(if self.continuous {
            "ContinuousCartPole-v0"
        } else {
            "CartPole-v1"
        });
        if self.sutton_barto_reward {
            spec.kwargs
                .insert("sutton_barto_reward".into(), serde_json::Value::Bool(true));
        }
        spec
    }

    crate::env::spaces_in_fields!();

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        self.rng.reseed(seed);
        let state = std::array::from_fn(|_| self.rng.uniform(-0.05, 0.05));
        self.state = Some(state);
        self.terminated = false;
        Self::observation(&state)
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        self.action_space.validate(action)?;
        let [x, x_dot, theta, theta_dot] = match self.state {
            Some(s) if !self.terminated => s,
            _ => return Err(EnvError::NeedsReset),
        };
        let force = match action {
            Action::Discrete(1) => FORCE_MAG,
            Action::Discrete(_) => -FORCE_MAG,
            Action::Continuous(a) => FORCE_MAG * (a[0] as f64).clamp(-1.0, 1.0),
        };
        let costheta = theta.cos();
        let sintheta = theta.sin();
        // Same operation order as Gymnasium, so results agree to the last bit.
        let temp = (force + POLE_MASS_LENGTH * (theta_dot * theta_dot) * sintheta) / TOTAL_MASS;
        let thetaacc = (GRAVITY * sintheta - costheta * temp)
            / (LENGTH * (4.0 / 3.0 - MASS_POLE * (costheta * costheta) / TOTAL_MASS));
        let xacc = temp - POLE_MASS_LENGTH * thetaacc * costheta / TOTAL_MASS;
        let state = [
            x + TAU * x_dot,
            x_dot + TAU * xacc,
            theta + TAU * theta_dot,
            theta_dot + TAU * thetaacc,
        ];
        self.state = Some(state);
        let th = theta_threshold();
        let terminated =
            state[0] < -X_THRESHOLD || state[0] > X_THRESHOLD || state[2] < -th || state[2] > th;
        self.terminated = terminated;
        let reward = match (self.sutton_barto_reward, terminated) {
            (false, _) => 1.0,
            (true, false) => 0.0,
            (true, true) => -1.0,
        };
        Ok(Step {
            observation: Self::observation(&state),
            reward,
            terminated,
            truncated: false,
        })
    }

    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        check_state_len(&self.spec().id, state, 4)?;
        let s = [state[0], state[1], state[2], state[3]];
        self.state = Some(s);
        self.terminated = false;
        Ok(Self::observation(&s))
    }
    fn render(&self) -> Option<crate::env::Frame> {
        let s = self.state?;
        Some(super::render::cartpole(s[0], s[2], X_THRESHOLD, LENGTH))
    }
}
