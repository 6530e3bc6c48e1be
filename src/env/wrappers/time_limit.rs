use crate::env::{Action, Env, EnvError, EnvSpec, Space, Step};

/// Truncates episodes after `max_episode_steps` steps (Gymnasium's `TimeLimit`): the step that
/// reaches the limit has `truncated = true` (and may also be `terminated`).
#[derive(Clone, Debug)]
pub struct TimeLimit<E> {
    inner: E,
    max_episode_steps: usize,
    elapsed: usize,
    ended: bool,
}

impl<E: Env> TimeLimit<E> {
    /// Wraps `inner` with a limit of `max_episode_steps` steps per episode.
    pub fn new(inner: E, max_episode_steps: usize) -> Self {
        Self {
            inner,
            max_episode_steps,
            elapsed: 0,
            ended: true,
        }
    }

    /// Steps taken in the current episode.
    pub fn elapsed_steps(&self) -> usize {
        self.elapsed
    }

    /// The wrapped env.
    pub fn inner(&self) -> &E {
        &self.inner
    }
}

impl<E: Env> Env for TimeLimit<E> {
    fn spec(&self) -> EnvSpec {
        EnvSpec {
            max_episode_steps: Some(self.max_episode_steps),
            ..self.inner.spec()
        }
    }

    fn observation_space(&self) -> &Space {
        self.inner.observation_space()
    }

    fn action_space(&self) -> &Space {
        self.inner.action_space()
    }

    fn action_mask(&self) -> Option<Vec<bool>> {
        self.inner.action_mask()
    }
    fn render(&self) -> Option<crate::env::render::Frame> {
        self.inner.render()
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        self.elapsed = 0;
        self.ended = false;
        self.inner.reset(seed)
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        if self.ended {
            // Validate first so a bad action is reported as such even after an episode end.
            self.inner.action_space().validate(action)?;
            return Err(EnvError::NeedsReset);
        }
        let mut step = self.inner.step(action)?;
        self.elapsed += 1;
        if self.elapsed >= self.max_episode_steps {
            step.truncated = true;
        }
        self.ended = step.done();
        Ok(step)
    }

    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        let obs = self.inner.set_state(state)?;
        self.ended = false;
        Ok(obs)
    }
}
