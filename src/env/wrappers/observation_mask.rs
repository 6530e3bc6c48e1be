use crate::env::{Action, Env, EnvError, EnvSpec, Space, Step};

/// Keeps only the chosen observation components, making a POMDP out of an MDP
/// (e.g. `PendulumNoVel-v1` keeps `(cos θ, sin θ)` of Pendulum's `(cos θ, sin θ, θ̇)`).
#[derive(Clone, Debug)]
pub struct ObservationMask<E> {
    inner: E,
    keep: Vec<usize>,
    id: Option<String>,
    observation_space: Space,
}

impl<E: Env> ObservationMask<E> {
    /// Keeps the components `keep` (in that order) of `inner`'s Box observations.
    pub fn new(inner: E, keep: Vec<usize>) -> Result<Self, EnvError> {
        let (low, high) =
            inner
                .observation_space()
                .bounds()
                .ok_or_else(|| EnvError::Unsupported {
                    env: inner.spec().id,
                    what: "observation masks on a Discrete observation space",
                })?;
        let repeated = keep.iter().enumerate().any(|(j, i)| keep[..j].contains(i));
        if keep.is_empty() || repeated || keep.iter().any(|&i| i >= low.len()) {
            return Err(EnvError::InvalidArgument {
                env: inner.spec().id,
                message: format!(
                    "mask indices {keep:?} must be a non-empty subset of 0..{}",
                    low.len()
                ),
            });
        }
        let observation_space = Space::bounded(
            keep.iter().map(|&i| low[i]).collect(),
            keep.iter().map(|&i| high[i]).collect(),
        );
        Ok(Self {
            inner,
            keep,
            id: None,
            observation_space,
        })
    }

    /// Gives the masked env its own registry id (its spec then reports that id).
    pub fn with_id(mut self, id: impl Into<String>) -> Self {
        self.id = Some(id.into());
        self
    }

    /// The kept component indices.
    pub fn kept(&self) -> &[usize] {
        &self.keep
    }

    fn mask(&self, obs: Vec<f32>) -> Vec<f32> {
        self.keep.iter().map(|&i| obs[i]).collect()
    }
}

impl<E: Env> Env for ObservationMask<E> {
    fn spec(&self) -> EnvSpec {
        let mut spec = self.inner.spec();
        match &self.id {
            // A registered masked env: its id stands for the mask.
            Some(id) => spec.id = id.clone(),
            // A mask on top of an env: recorded, in terms of the unmasked env's components.
            None => {
                spec.observation_mask = Some(match &spec.observation_mask {
                    Some(inner) => self.keep.iter().map(|&i| inner[i]).collect(),
                    None => self.keep.clone(),
                })
            }
        }
        spec
    }

    fn observation_space(&self) -> &Space {
        &self.observation_space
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
        let obs = self.inner.reset(seed);
        self.mask(obs)
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let mut step = self.inner.step(action)?;
        step.observation = self.mask(std::mem::take(&mut step.observation));
        Ok(step)
    }

    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        let obs = self.inner.set_state(state)?;
        Ok(self.mask(obs))
    }
}
