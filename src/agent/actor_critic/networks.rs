//! The networks an actor-critic agent trains, their targets and optimisers, and the steps that
//! move them.

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, activation::tanh};

use crate::error::Result;
use crate::nn::{Activation, FusedAdam, InitRng, Mlp, MlpConfig, hard_update, polyak_update};
use crate::repr::score::FourierHead;
use crate::state::TrainingState;

/// The deterministic policy `μ_ω(x) = tanh(MLP(x)) ∈ [-1, 1]^m`.
#[derive(Module, Debug)]
pub struct Actor {
    /// The MLP before the `tanh`.
    pub net: Mlp,
}

impl Actor {
    /// Scaled actions `[batch, m]` for features `[batch, n]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        tanh(self.net.forward(x))
    }
}

/// One or more critics `Q_θi(x, a) = MLP_i([x, a])`.
#[derive(Module, Debug)]
pub struct Critics {
    /// One MLP per critic.
    pub nets: Vec<Mlp>,
}

impl Critics {
    /// `n` critics on inputs `[x, a]` of `input_dim` values, drawn in turn from `rng`.
    pub fn init(
        n: usize,
        input_dim: usize,
        hidden: &[usize],
        activation: Activation,
        rng: &mut impl InitRng,
        device: &Device,
    ) -> Self {
        let config = MlpConfig::new(input_dim, hidden, 1, activation);
        Self {
            nets: (0..n).map(|_| config.init(rng, device)).collect(),
        }
    }

    /// Each critic's Q-values `[batch, 1]` for features `[batch, n]` and scaled actions
    /// `[batch, m]`.
    pub fn forward(&self, x: Tensor<2>, a: Tensor<2>) -> Vec<Tensor<2>> {
        let input = Tensor::cat(vec![x, a], 1);
        self.nets.iter().map(|q| q.forward(input.clone())).collect()
    }

    /// The first critic only (the deterministic actor's objective).
    pub fn first(&self, x: Tensor<2>, a: Tensor<2>) -> Tensor<2> {
        self.nets[0].forward(Tensor::cat(vec![x, a], 1))
    }
}

/// Twin critics, each a [`FourierHead`] on learned features `ψ(s, a)` (Diff-SR, CTRL-SR,
/// SPEDER).
#[derive(Module, Debug)]
pub struct FourierCritics {
    /// One head per critic.
    pub nets: Vec<FourierHead>,
}

impl FourierCritics {
    /// `n` heads `d → 2·fourier → hidden → 1`, drawn in turn from `rng`.
    pub fn init(
        n: usize,
        feature_dim: usize,
        fourier: usize,
        hidden: &[usize],
        rng: &mut impl InitRng,
        device: &Device,
    ) -> Self {
        Self {
            nets: (0..n)
                .map(|_| FourierHead::new(feature_dim, fourier, hidden, rng, device))
                .collect(),
        }
    }

    /// Each critic's `[batch, 1]` values for features `ψ`.
    pub fn forward(&self, psi: Tensor<2>) -> Vec<Tensor<2>> {
        self.nets.iter().map(|q| q.forward(psi.clone())).collect()
    }
}

/// Critics that read features `ψ(s, a)` of a representation (what
/// [`FeatureTd3`](super::features::FeatureTd3) trains): random-Fourier heads for Diff-SR,
/// CTRL-SR and SPEDER, linear ones for SPEDE.
pub trait FeatureCritics: Module {
    /// Each critic's `[batch, 1]` values for features `ψ` `[batch, d]`.
    fn values(&self, psi: Tensor<2>) -> Vec<Tensor<2>>;
    /// The first critic only (the deterministic actor's objective).
    fn first(&self, psi: Tensor<2>) -> Tensor<2>;
}

impl FeatureCritics for FourierCritics {
    fn values(&self, psi: Tensor<2>) -> Vec<Tensor<2>> {
        self.forward(psi)
    }

    fn first(&self, psi: Tensor<2>) -> Tensor<2> {
        self.nets[0].forward(psi)
    }
}

/// Critics linear in the features, `Q_i(s, a) = w_iᵀ φ(s, a) + c_i` (SPEDE's `Q`, linear in
/// the random features of its dynamics model).
#[derive(Module, Debug)]
pub struct LinearCritics {
    /// One linear map `d → 1` per critic.
    pub nets: Vec<Mlp>,
}

impl LinearCritics {
    /// `n` linear critics on `d`-dimensional features, drawn in turn from `rng`.
    pub fn init(n: usize, feature_dim: usize, rng: &mut impl InitRng, device: &Device) -> Self {
        let config = MlpConfig::new(feature_dim, &[], 1, Activation::Relu);
        Self {
            nets: (0..n).map(|_| config.init(rng, device)).collect(),
        }
    }
}

impl FeatureCritics for LinearCritics {
    fn values(&self, psi: Tensor<2>) -> Vec<Tensor<2>> {
        self.nets.iter().map(|q| q.forward(psi.clone())).collect()
    }

    fn first(&self, psi: Tensor<2>) -> Tensor<2> {
        self.nets[0].forward(psi)
    }
}

/// What the TD target keeps of an actor `A`: a deterministic actor's Polyak copy `μ_ω⁻`
/// ([`Actor`] is its own target), or nothing ([`NoActorTarget`]: SAC samples its online actor at
/// `x'`).
pub trait ActorTarget<A>: Sized {
    /// The target of a fresh actor.
    fn init(actor: &A) -> Self;
    /// The Polyak update `ω⁻ ← (1 − τ) ω⁻ + τ ω`.
    fn update(&mut self, actor: &A, tau: f64);
    /// Adds the target to `state`.
    fn save_state(&self, state: &mut TrainingState) -> Result<()>;
    /// Restores what [`save_state`](Self::save_state) wrote.
    fn load_state(&mut self, state: &TrainingState) -> Result<()>;
}

impl ActorTarget<Actor> for Actor {
    fn init(actor: &Actor) -> Self {
        hard_update(actor)
    }

    fn update(&mut self, actor: &Actor, tau: f64) {
        let target = std::mem::replace(self, actor.valid());
        *self = polyak_update(target, actor, tau);
    }

    fn save_state(&self, state: &mut TrainingState) -> Result<()> {
        state.put_module("actor_target", self)
    }

    fn load_state(&mut self, state: &TrainingState) -> Result<()> {
        *self = state.module("actor_target", self.clone())?;
        Ok(())
    }
}

/// No actor target (SAC's target action is a fresh sample of the online policy).
#[derive(Clone, Copy, Debug, Default)]
pub struct NoActorTarget;

impl<A> ActorTarget<A> for NoActorTarget {
    fn init(_: &A) -> Self {
        Self
    }

    fn update(&mut self, _: &A, _: f64) {}

    fn save_state(&self, _: &mut TrainingState) -> Result<()> {
        Ok(())
    }

    fn load_state(&mut self, _: &TrainingState) -> Result<()> {
        Ok(())
    }
}

/// The trained networks of an actor-critic agent: an actor of any form `A` with the
/// no-autodiff copy that acts and its target `T` (see [`ActorTarget`]), critics of any form `C`
/// and their Polyak targets, and one Adam optimiser for the actor and one for the critics.
/// DDPG/TD3, μLV-Rep and Diff-SR (`ActorAndCritics<Actor, _, Actor>`) differ only in what their
/// critics read; SAC (`ActorAndCritics<SquashedGaussianActor, Critics, NoActorTarget>`) in its
/// actor. All share these steps.
pub struct ActorAndCritics<A: Module, C: Module, T: ActorTarget<A>> {
    /// The actor being trained.
    pub actor: A,
    /// Its target, if it has one.
    pub actor_target: T,
    /// A copy of the actor off the autodiff graph, refreshed after updates, for acting.
    pub acting: A,
    /// The critics being trained.
    pub critics: C,
    /// Their Polyak targets.
    pub critics_target: C,
    actor_optimizer: ModuleOptimizer,
    critic_optimizer: ModuleOptimizer,
    /// Leave the networks alone when a loss is not finite (`--on-nan continue`).
    pub skip_non_finite: bool,
}

impl<A: Module, C: Module, T: ActorTarget<A>> ActorAndCritics<A, C, T> {
    /// Targets start as copies; the optimisers are Adam with `epsilon`.
    pub fn new(actor: A, critics: C, epsilon: f64) -> Self {
        let adam = FusedAdam::new(epsilon as f32);
        Self {
            actor_target: T::init(&actor),
            acting: actor.valid(),
            actor,
            critics_target: hard_update(&critics),
            critics,
            actor_optimizer: adam.init(),
            critic_optimizer: adam.init(),
            skip_non_finite: false,
        }
    }

    /// Whether an update with loss `value` is skipped (not finite, and skipping is on).
    pub fn skips(&self, value: f64) -> bool {
        self.skip_non_finite && !value.is_finite()
    }

    /// One Adam step of the critics on `loss`; returns its value.
    pub fn step_critics(&mut self, loss: Tensor<1>, learning_rate: f64) -> f64 {
        let value = loss.clone().into_scalar::<f32>() as f64;
        if !self.skips(value) {
            let placeholder = self.critics_target.clone();
            adam_step(
                &mut self.critics,
                placeholder,
                &mut self.critic_optimizer,
                loss,
                learning_rate,
            );
        }
        value
    }

    /// One Adam step of the critics on gradients already taken (by a backward pass that also
    /// reached other modules, as when the critic loss trains a representation too).
    pub fn step_critics_on(&mut self, grads: GradientsParams, learning_rate: f64) {
        let owned = std::mem::replace(&mut self.critics, self.critics_target.clone());
        self.critics = self.critic_optimizer.step(learning_rate, owned, grads);
    }

    /// One Adam step of the actor on `loss` (only the actor's parameters move); returns its
    /// value.
    pub fn step_actor(&mut self, loss: Tensor<1>, learning_rate: f64) -> f64 {
        let value = loss.clone().into_scalar::<f32>() as f64;
        if !self.skips(value) {
            let placeholder = self.acting.clone();
            adam_step(
                &mut self.actor,
                placeholder,
                &mut self.actor_optimizer,
                loss,
                learning_rate,
            );
        }
        value
    }

    /// The Polyak updates `θ⁻ ← (1 − τ) θ⁻ + τ θ` of the critics' targets, then of the actor's
    /// (if it has one).
    pub fn update_targets(&mut self, tau: f64) {
        let critics_target = std::mem::replace(&mut self.critics_target, self.critics.valid());
        self.critics_target = polyak_update(critics_target, &self.critics, tau);
        self.actor_target.update(&self.actor, tau);
    }

    /// Refreshes the acting copy after the actor moved.
    pub fn refresh_acting(&mut self) {
        self.acting = self.actor.valid();
    }

    /// Adds the actor, critics, targets and both optimisers' moments.
    pub fn save_state(&self, state: &mut TrainingState) -> Result<()> {
        state.put_module("actor", &self.actor)?;
        self.actor_target.save_state(state)?;
        state.put_module("critics", &self.critics)?;
        state.put_module("critics_target", &self.critics_target)?;
        state.put_optimizer("actor_optimizer", &self.actor_optimizer)?;
        state.put_optimizer("critic_optimizer", &self.critic_optimizer)
    }

    /// Restores what [`save_state`](Self::save_state) wrote, into networks of the same
    /// architecture.
    pub fn load_state(&mut self, state: &TrainingState) -> Result<()> {
        self.actor = state.module("actor", self.actor.clone())?;
        self.actor_target.load_state(state)?;
        self.critics = state.module("critics", self.critics.clone())?;
        self.critics_target = state.module("critics_target", self.critics_target.clone())?;
        self.actor_optimizer = state.optimizer("actor_optimizer", self.actor_optimizer.clone())?;
        self.critic_optimizer =
            state.optimizer("critic_optimizer", self.critic_optimizer.clone())?;
        self.refresh_acting();
        Ok(())
    }
}

/// One Adam step of `module` on the gradients `loss` gives its own parameters; `placeholder`
/// stands in while the optimiser takes the module by value.
fn adam_step<M: Module>(
    module: &mut M,
    placeholder: M,
    optimizer: &mut ModuleOptimizer,
    loss: Tensor<1>,
    learning_rate: f64,
) {
    let grads = GradientsParams::from_grads(loss.backward(), module);
    let owned = std::mem::replace(module, placeholder);
    *module = optimizer.step(learning_rate, owned, grads);
}
