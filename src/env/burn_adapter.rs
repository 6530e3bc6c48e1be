//! An adapter implementing `burn::rl::Environment` for cinder environments, so they plug into
//! Burn's RL traits.
//!
//! Burn's trait has no seeding, spaces or fallible step, so actions are validated up front:
//! a [`ValidAction`] can only be made from an action the env's action space accepts, and
//! stepping with it cannot fail for that reason.

use burn::rl::{Environment, StepResult};

use super::{Action, Env, EnvError, Space, make};

/// An action already checked against an action space.
#[derive(Clone, Debug, PartialEq)]
pub struct ValidAction(Action);

impl ValidAction {
    /// Checks `action` against `space`.
    pub fn new(space: &Space, action: Action) -> Result<Self, EnvError> {
        space.validate(&action)?;
        Ok(Self(action))
    }

    /// The checked action.
    pub fn action(&self) -> &Action {
        &self.0
    }
}

/// A registered env seen through `burn::rl::Environment`. `MAX_STEPS` must equal the env's
/// registered time limit (Burn reads it as an associated constant):
///
/// ```
/// use burn::rl::Environment;
/// use cinder::env::{Action, burn_adapter::{BurnEnv, ValidAction}};
/// let mut env = BurnEnv::<500>::new("CartPole-v1", Some(0)).unwrap();
/// let push_right = ValidAction::new(env.action_space(), Action::Discrete(1)).unwrap();
/// let result = env.step(push_right);
/// assert_eq!(result.reward, 1.0);
/// ```
pub struct BurnEnv<const MAX_STEPS: usize> {
    env: Box<dyn Env>,
    state: Vec<f32>,
    seed: Option<u64>,
}

impl<const MAX_STEPS: usize> BurnEnv<MAX_STEPS> {
    /// Makes the registered env `id`; the first episode is seeded with `seed`.
    pub fn new(id: &str, seed: Option<u64>) -> Result<Self, EnvError> {
        let mut env = make(id)?;
        let limit = env.spec().max_episode_steps;
        if limit != Some(MAX_STEPS) {
            return Err(EnvError::InvalidArgument {
                env: id.to_string(),
                message: format!("MAX_STEPS is {MAX_STEPS} but the registered limit is {limit:?}"),
            });
        }
        let state = env.reset(seed);
        Ok(Self { env, state, seed })
    }

    /// The wrapped env's action space, to build [`ValidAction`]s.
    pub fn action_space(&self) -> &Space {
        self.env.action_space()
    }
}

impl<const MAX_STEPS: usize> Environment for BurnEnv<MAX_STEPS> {
    type State = Vec<f32>;
    type Action = ValidAction;
    const MAX_STEPS: usize = MAX_STEPS;

    fn state(&self) -> Vec<f32> {
        self.state.clone()
    }

    fn step(&mut self, action: ValidAction) -> StepResult<Vec<f32>> {
        match self.env.step(&action.0) {
            Ok(step) => {
                self.state = step.observation.clone();
                StepResult {
                    next_state: step.observation,
                    reward: step.reward,
                    done: step.terminated,
                    truncated: step.truncated,
                }
            }
            // The action was validated; the only failure left is stepping an ended episode,
            // which Burn's loop never does. Report it as a truncation rather than panicking.
            Err(_) => StepResult {
                next_state: self.state.clone(),
                reward: 0.0,
                done: false,
                truncated: true,
            },
        }
    }

    fn reset(&mut self) {
        // Later episodes continue the seeded stream, as Gymnasium's reset(seed=None).
        self.state = self.env.reset(self.seed.take());
    }
}
