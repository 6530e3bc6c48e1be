//! Gymnasium's classic-control tasks, ported to reproduce Gymnasium 1.4 to float32 precision.

mod acrobot;
mod cartpole;
mod mountain_car;
mod pendulum;
mod render;

pub use acrobot::Acrobot;
pub use cartpole::CartPole;
pub use mountain_car::{MountainCar, MountainCarContinuous};
pub use pendulum::Pendulum;

use super::EnvError;

/// Checks a `set_state` argument's length.
pub(crate) fn check_state_len(env: &str, state: &[f64], expected: usize) -> Result<(), EnvError> {
    if state.len() == expected {
        Ok(())
    } else {
        Err(EnvError::StateShape {
            env: env.to_string(),
            expected,
            got: state.len(),
        })
    }
}
