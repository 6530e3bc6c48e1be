//! μLV-Rep (and LV-Rep with `window_len = 1`): TD3 on a latent-variable representation learned
//! by an ELBO, with a transformer over L-step windows for partially observed tasks.
//!
//! The representation lecture's construction: under L-decodability the window
//! `x = (o_{h−L+1}, a_{h−L+1}, …, o_h)` determines the belief, and with the latent-variable
//! model of [`repr::elbo`](crate::repr::elbo) the Q-function is linear in `p(z | x, a)`:
//!
//! ```text
//!   Q(x, a) = ∫ w(z) p(z | x, a) dz ≈ (1/K) Σ_k w(μ_p(x, a) + σ_p(x, a) ⊙ ε_k)
//! ```
//!
//! with K standard-normal draws `ε_k` fixed when the agent is built (saved with it) and `w` an
//! MLP; two such critics and their targets run TD3's update
//! (`y = r + γ(1 − d) min_i Q_i⁻(x', a')`, smoothed `a'`, delayed actor). Each env step after
//! warm-up (every `update_every`-th) runs `repr_updates_per_step` ELBO steps on sampled
//! windows, moves an EMA copy of the
//! representation (`feature_tau`), then the TD3 step. Choices, as in the authors' LV-Rep code
//! (agent/vlsac):
//! - the critics read `p(z | x, a)` from the **EMA** copy, and **no critic gradient reaches the
//!   representation** (it learns from the ELBO only). With `critic_trains_representation` (the
//!   authors' μLV-Rep, agent/mulvdrq, `back_q2feat`) the last ELBO step of each env step and
//!   the critic step are one: the online encoder embeds the batch once, one backward pass of
//!   `ELBO + critic loss` trains the representation and the critics (on the online prior), the
//!   target `y` reads the EMA copy, and the actor reads the online `h(x)`, detached;
//! - `critic_noise_scale` c scales the draws, `μ + c σ ⊙ ε_k` (the authors' μLV-Rep: 0.1);
//! - the actor is TD3's deterministic actor on `h(x)` from the encoder the critics read (the
//!   EMA copy, or the online one with `critic_trains_representation`), detached; its loss
//!   `−mean Q_1(x, μ_ω(h(x)))` reaches the action through a frozen copy of that prior and the
//!   first critic, just updated (as TD3's actor step follows its critic step). The target
//!   actor and critics read the EMA copy at x′ in both modes.
//!   With `actor_layer_norm` its hidden layers are layer-normalised, as the authors' actor; the
//!   LV-Rep and cart-pole presets need that (with a lower lr) to keep its `tanh` off the bounds.
//!   With `actor_input = "window"` the actor reads the flattened window itself instead, as a
//!   frame-stack agent's actor does (the authors' LV-Rep actor reads the raw state); the
//!   critics still read the latent.
//!
//! With a [`UcbConfig`] of `alpha > 0` (Box actions) the TD target carries the representation
//! lecture's optimism bonus on the latent features `φ(x, a) = μ_p(x, a)`, the prior's mean from
//! the EMA copy, with `Σ = λ I + Σ_{replay} φ φᵀ` kept as for the other feature agents
//! ([`ReplayBonus`]):
//!
//! ```text
//!   y = r + α sqrt(φ(x, a)ᵀ Σ⁻¹ φ(x, a)) + γ(1 − d) min_i Q_i⁻(x', a')
//! ```

use std::path::Path;

use burn::module::{Module, Param};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use super::actor_critic::features::{
    BONUS_CHUNK, BonusRows, ReplayBonus, UcbConfig, target_smoothing,
};
use super::actor_critic::{
    ActionScaler, Actor, ActorAndCritics, Exploration, critic_target, critic_td_loss,
    smoothed_target_action,
};
use super::off_policy::{Cadence, OffPolicy, OffPolicyLearner};
use super::{ActInfo, AgentInfo, Experience, Loss};
use crate::agent::noise::NoiseConfig;
use crate::buffer::{Devices, SequenceBatch, SequenceBuffer};
use crate::config::hyperparameters;
use crate::config::{ConfigError, MAX_PARAMETERS, Preset, buffer_size, in_range, positive};
use crate::env::wrappers::{HistoryLayout, encoded_action_dim};
use crate::env::{Action, Env, Space, standard_normals};
use crate::error::{Error, Result, check_action, check_observation};
use crate::nn::{
    Activation, FusedAdam, Mlp, MlpConfig, TdLoss, WindowEncoderConfig, build_seeded,
    frozen_autodiff, polyak_update, to_vec,
};
use crate::repr::elbo::{DiagGaussian, LatentModel, LatentModelConfig, SequenceTensors};
use crate::state::TrainingState;

hyperparameters! {
    /// μLV-Rep hyperparameters. The defaults are the values tuned on PendulumNoVel-v1 (see
    /// docs/mulvrep.md); the issue's starting point was K = 20, β = 1, lr 3e-4, batch 256.
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    pub struct MuLvRepConfig {
        /// Seed of every random stream.
        seed: u64 = 0,
        /// Window length L (1: LV-Rep on an MDP).
        window_len: usize = 4 => [positive, width],
        /// Future observations the model predicts (l).
        future_len: usize = 3 => [positive, width],
        /// Transformer width.
        d_model: usize = 64 => [positive, width],
        /// Transformer feed-forward width.
        d_ff: usize = 128 => [positive, width],
        /// Attention heads.
        n_heads: usize = 4 => [positive, width],
        /// Transformer layers.
        n_layers: usize = 2 => [positive, width],
        /// Transformer dropout.
        dropout: f64 = 0.0 => [in_range(0.0, 1.0)],
        /// Latent dimension.
        latent_dim: usize = 64 => [positive, width],
        /// Hidden widths of prior, posterior and decoder.
        repr_hidden: Vec<usize> = vec![128, 128] => [widths],
        /// Monte-Carlo draws K of the critic.
        num_noise: usize = 10 => [positive, width],
        /// Scale c of the critic's draws, `μ + c σ ⊙ ε_k` (the authors' μLV-Rep uses 0.1).
        #[serde(skip_serializing_if = "is_one")]
        critic_noise_scale: f64 = 1.0 => [positive],
        /// Whether the critic loss trains the representation too: one backward pass of
        /// `ELBO + critic loss` through the online encoder and prior, targets from the EMA copy
        /// (the authors' μLV-Rep, `back_q2feat`). Off: the representation learns from the ELBO only
        /// and the critics read its EMA copy (their LV-Rep).
        #[serde(skip_serializing_if = "is_false")]
        critic_trains_representation: bool = false,
        /// β.
        kl_coef: f64 = 0.05 => [in_range(0.0, f64::INFINITY)],
        /// KL balancing weight (None: plain KL).
        kl_balance: Option<f64> = None,
        /// Weight of the reward reconstruction.
        reward_coef: f64 = 1.0,
        /// Adam step size of the representation.
        repr_learning_rate: f64 = 3e-4 => [positive],
        /// ELBO steps per env step.
        repr_updates_per_step: usize = 1 => [repeats],
        /// Env steps per update round (`repr_updates_per_step` ELBO steps and one critic step):
        /// 1 updates on every step; more trades sample efficiency for wall-clock on long windows.
        #[serde(skip_serializing_if = "is_one_step")]
        update_every: u64 = 1 => [positive],
        /// EMA coefficient of the representation copy the critics read.
        feature_tau: f64 = 0.005 => [fraction],
        /// Adam step size of the critics (and of the actor unless `actor_learning_rate` is set).
        learning_rate: f64 = 1e-3 => [positive],
        /// Adam step size of the actor, if not `learning_rate` (DDPG's paper used 1e-4 against
        /// the critic's 1e-3).
        actor_learning_rate: Option<f64> = None,
        /// Hidden widths of the actor.
        actor_arch: Vec<usize> = vec![256, 256] => [widths],
        /// A `LayerNorm` in each of the actor's hidden layers (the authors' actor has one).
        actor_layer_norm: bool = false,
        /// What the actor reads: the window's embedding `h(x)` or the window itself.
        #[serde(skip_serializing_if = "ActorInput::is_embedding")]
        actor_input: ActorInput = ActorInput::Embedding,
        /// Hidden widths of each critic's `w`.
        critic_arch: Vec<usize> = vec![128] => [widths],
        /// The critics' regression loss: the square (default) or Huber's (the authors' μLV-Rep).
        #[serde(skip_serializing_if = "is_mse")]
        critic_loss: TdLoss = TdLoss::Mse,
        /// `LayerNorm`s on the prior's and the posterior's outputs, `tanh` on their means (the
        /// authors' μLV-Rep heads; [`crate::repr::elbo`]).
        #[serde(skip_serializing_if = "is_false")]
        bounded_heads: bool = false,
        /// Replay capacity.
        buffer_size: usize = 1_000_000 => [positive],
        /// Uniform-random steps before learning.
        learning_starts: u64 = 5_000,
        /// Minibatch size.
        batch_size: usize = 128 => [positive],
        /// Discount γ.
        gamma: f64 = 0.99 => [in_range(0.0, 1.0)],
        /// Polyak τ of actor and critic targets.
        tau: f64 = 0.005 => [fraction],
        /// Actor and target updates every this many critic updates.
        policy_delay: u64 = 2 => [positive],
        /// Target-policy smoothing noise σ.
        target_policy_noise: f64 = 0.2,
        /// Its clip.
        target_noise_clip: f64 = 0.5,
        /// Exploration noise.
        action_noise: NoiseConfig = NoiseConfig::Gaussian { sigma: 0.1 },
        /// The UCB exploration bonus on `μ_p(x, a)` in the TD target (`ucb = { alpha = … }`; off by
        /// default; Box actions only).
        #[serde(skip_serializing_if = "UcbConfig::is_default")]
        ucb: UcbConfig = UcbConfig::default(),
        /// ε-greedy exploration and the target of the discrete-action head (see
        /// [`MuLvRepDiscrete`](super::MuLvRepDiscrete); ignored for Box actions, defaults when
        /// absent).
        #[serde(skip_serializing_if = "Option::is_none")]
        discrete: Option<DiscreteHead> = None,
    }
}

hyperparameters! {
    /// The discrete-action head's exploration and target, as DQN's.
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    pub struct DiscreteHead {
        /// Fraction of training over which ε falls from `exploration_initial_eps` to
        /// `exploration_final_eps`.
        exploration_fraction: f64 = 0.1,
        /// ε at the start.
        exploration_initial_eps: f64 = 1.0,
        /// ε from `exploration_fraction` on.
        exploration_final_eps: f64 = 0.05,
        /// Double DQN: the online critic picks the next action, the target critics value it.
        double_q: bool = true,
    }
}

impl MuLvRepConfig {
    /// The `[agent]` table of the embedded preset `mulvrep-<env>`.
    pub fn from_preset(env: &str) -> Result<Self> {
        Ok(Preset::embedded(MuLvRep::ID, env)?.agent_config()?)
    }

    /// Checks value ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_fields()?;
        buffer_size(self.buffer_size, 1, self.batch_size)?;
        if !self.d_model.is_multiple_of(self.n_heads) {
            return Err(ConfigError::Invalid {
                field: "n_heads".into(),
                message: format!("must divide d_model = {}", self.d_model),
            });
        }
        // Bounded as a whole, not only field by field: the window encoder's layers hold
        // n_layers · (4 d_model² + 2 d_model d_ff) weights (attention, feed-forward), which
        // sizes that pass one by one can take past memory or hours of initialisation.
        let (d, ff) = (self.d_model as u128, self.d_ff as u128);
        let encoder = self.n_layers as u128 * (4 * d * d + 2 * d * ff);
        if encoder > MAX_PARAMETERS as u128 {
            return Err(ConfigError::Invalid {
                field: "n_layers/d_model/d_ff".into(),
                message: format!(
                    "the window encoder would hold {encoder} weights, more than the \
                     {MAX_PARAMETERS} one network may have"
                ),
            });
        }
        target_smoothing(self.target_policy_noise, self.target_noise_clip)?;
        self.action_noise.validate()?;
        if let Some(lr) = self.actor_learning_rate {
            positive("actor_learning_rate", lr)?;
        }
        if let Some(a) = self.kl_balance {
            in_range("kl_balance", a, 0.0, 1.0)?;
        }
        self.ucb.validate()?;
        if let Some(head) = &self.discrete {
            in_range("exploration_fraction", head.exploration_fraction, 0.0, 1.0)?;
            in_range(
                "exploration_initial_eps",
                head.exploration_initial_eps,
                0.0,
                1.0,
            )?;
            in_range(
                "exploration_final_eps",
                head.exploration_final_eps,
                0.0,
                1.0,
            )?;
        }
        Ok(())
    }

    pub(crate) fn latent_model(&self) -> LatentModelConfig {
        LatentModelConfig {
            encoder: WindowEncoderConfig {
                d_model: self.d_model,
                d_ff: self.d_ff,
                n_heads: self.n_heads,
                n_layers: self.n_layers,
                dropout: self.dropout,
            },
            future_len: self.future_len,
            latent_dim: self.latent_dim,
            hidden: self.repr_hidden.clone(),
            activation: Activation::Relu,
            kl_coef: self.kl_coef,
            kl_balance: self.kl_balance,
            reward_coef: self.reward_coef,
            log_std_min: -10.0,
            log_std_max: 2.0,
            bounded_heads: self.bounded_heads,
        }
    }
}

fn is_one(v: &f64) -> bool {
    *v == 1.0
}

fn is_mse(loss: &TdLoss) -> bool {
    *loss == TdLoss::Mse
}

fn is_false(v: &bool) -> bool {
    !*v
}

fn is_one_step(v: &u64) -> bool {
    *v == 1
}

/// What μLV-Rep's actor reads.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActorInput {
    /// `h(x)`, the transformer's embedding of the window (`d_model` wide, detached): the EMA
    /// copy's, or the online one's with `critic_trains_representation`.
    #[default]
    Embedding,
    /// The flattened window `x` (observations, previous actions and valid flags).
    Window,
}

impl ActorInput {
    fn is_embedding(&self) -> bool {
        *self == Self::Embedding
    }
}

/// Critics `Q_i(x, a) = (1/K) Σ_k w_i(μ + σ ⊙ cε_k)` on the prior `p(z | x, a) = N(μ, σ²)`.
#[derive(Module, Debug)]
pub struct LatentCritics {
    /// One `w` per critic.
    pub nets: Vec<Mlp>,
    /// The K fixed draws `c ε_k`, `[K, latent]` (c = `critic_noise_scale`; not trained).
    pub noise: Param<Tensor<2>>,
}

impl LatentCritics {
    /// Two critics `w: latent → critic_arch → 1` and the K fixed draws, from `rng`.
    pub(crate) fn new(
        config: &MuLvRepConfig,
        rng: &mut Xoshiro256PlusPlus,
        device: &Device,
    ) -> Self {
        let w = MlpConfig::new(config.latent_dim, &config.critic_arch, 1, Activation::Relu);
        let noise: Vec<f32> = standard_normals(rng, config.num_noise * config.latent_dim)
            .into_iter()
            .map(|e| e * config.critic_noise_scale as f32)
            .collect();
        Self {
            nets: (0..2).map(|_| w.init(rng, device)).collect(),
            noise: Param::from_tensor(Tensor::from_data(
                TensorData::new(noise, [config.num_noise, config.latent_dim]),
                device,
            ))
            .set_require_grad(false),
        }
    }

    /// Each critic's `[batch, 1]` values.
    pub fn forward(&self, prior: &DiagGaussian) -> Vec<Tensor<2>> {
        let z = self.samples(prior);
        self.nets
            .iter()
            .map(|w| self.average(w.forward(z.clone()), prior))
            .collect()
    }

    /// The first critic only.
    pub fn first(&self, prior: &DiagGaussian) -> Tensor<2> {
        self.average(self.nets[0].forward(self.samples(prior)), prior)
    }

    /// `[batch · K, latent]` samples `μ + σ ⊙ ε_k`.
    fn samples(&self, prior: &DiagGaussian) -> Tensor<2> {
        let [b, d] = prior.mean.dims();
        let noise = self.noise.val();
        let k = noise.dims()[0];
        let mean: Tensor<3> = prior.mean.clone().unsqueeze_dim(1);
        let std: Tensor<3> = prior.log_std.clone().exp().unsqueeze_dim(1);
        let eps: Tensor<3> = noise.unsqueeze_dim(0);
        (mean + std * eps).reshape([b * k, d])
    }

    fn average(&self, w: Tensor<2>, prior: &DiagGaussian) -> Tensor<2> {
        let b = prior.mean.dims()[0];
        let k = self.noise.dims()[0];
        w.reshape([b, k]).mean_dim(1)
    }
}

/// The layout of `window_len`-step windows of `observation_space`'s flat observations with
/// actions of `action_space` (one-hot if Discrete), or an error if they are not such windows.
pub(crate) fn window_layout(
    config: &MuLvRepConfig,
    observation_space: &Space,
    action_space: &Space,
) -> Result<HistoryLayout> {
    let act_dim = encoded_action_dim(action_space);
    let token = observation_space.flat_dim() / config.window_len.max(1);
    let obs_dim = token.saturating_sub(act_dim + 1);
    let layout = HistoryLayout {
        len: config.window_len,
        obs_dim,
        act_dim,
    };
    if obs_dim == 0 || layout.flat_dim() != observation_space.flat_dim() {
        return Err(Error::UnsupportedSpace {
            algorithm: MuLvRep::ID.into(),
            what: format!(
                "observations of {} values: expected HistoryWindow windows of length {} (wrap the env)",
                observation_space.flat_dim(),
                config.window_len
            ),
        });
    }
    Ok(layout)
}

/// The representation the critics (and the continuous agent's actor) read: the EMA copy, or
/// with `critic_trains_representation` the online model (an inference copy).
pub(crate) fn critic_model(
    config: &MuLvRepConfig,
    model: &LatentModel,
    ema: &LatentModel,
) -> LatentModel {
    if config.critic_trains_representation {
        model.valid()
    } else {
        ema.clone()
    }
}

/// One Adam step of the online representation on `grads` (lr `repr_learning_rate`), then the
/// EMA copy's move `θ̄ ← (1 − τ_f) θ̄ + τ_f θ` (`feature_tau`).
pub(crate) fn step_representation(
    model: &mut LatentModel,
    ema: &mut LatentModel,
    optimizer: &mut ModuleOptimizer,
    grads: GradientsParams,
    config: &MuLvRepConfig,
) {
    let owned = std::mem::replace(model, ema.clone());
    *model = optimizer.step(config.repr_learning_rate, owned, grads);
    let old = std::mem::replace(ema, model.valid());
    *ema = polyak_update(old, model, config.feature_tau);
}

/// The networks a μLV-Rep checkpoint holds.
#[derive(Module, Debug)]
pub struct MuLvRepNetworks {
    /// The representation being trained by the ELBO.
    pub model: LatentModel,
    /// Its EMA copy, which the actor and critics read.
    pub model_ema: LatentModel,
    /// The actor on `h(x)`.
    pub actor: Actor,
    /// The critics.
    pub critics: LatentCritics,
}

/// A μLV-Rep agent. Its observations are [`HistoryWindow`](crate::env::wrappers::HistoryWindow)
/// windows of length `window_len` (the CLI and `agent::build` wrap the env). The
/// [`MuLvRepLearner`] on the off-policy runner, whose buffer keeps whole sequences.
pub type MuLvRep = OffPolicy<MuLvRepLearner>;

/// μLV-Rep's own part of a [`MuLvRep`] agent: the latent model, its EMA copy, actor, critics
/// and the update.
pub struct MuLvRepLearner {
    config: MuLvRepConfig,
    layout: HistoryLayout,
    exploration: Exploration,
    devices: Devices,
    model: LatentModel,
    model_ema: LatentModel,
    heads: ActorAndCritics<Actor, LatentCritics, Actor>,
    repr_optimizer: ModuleOptimizer,
    optimism: ReplayBonus,
    rng: Xoshiro256PlusPlus,
    updates: u64,
}

impl MuLvRep {
    /// Algorithm id.
    pub const ID: &'static str = "mulvrep";

    /// A fresh agent for `env`, whose observations must be windows of `config.window_len`
    /// (wrap it in `HistoryWindow`). Box actions only.
    pub fn new(config: MuLvRepConfig, env: &dyn Env, device: &Device) -> Result<Self> {
        Self::create(Self::ID, config, env, device)
    }

    /// Rebuilds a saved agent, transformer included.
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        Self::load_as(Self::ID, path, device)
    }

    /// The sequence buffer.
    pub fn buffer(&self) -> &SequenceBuffer {
        self.replay()
    }
}

impl MuLvRepLearner {
    /// Loss names reported to the metrics.
    pub const LOSSES: [&'static str; 5] = ["elbo", "recon", "kl", "critic", "actor"];

    fn init_networks(
        config: &MuLvRepConfig,
        layout: HistoryLayout,
        device: &Device,
    ) -> MuLvRepNetworks {
        // The transformer's initialiser draws from the backend's stream: callers build these
        // inside `build_seeded`.
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.seed);
        let model = LatentModel::new(
            &config.latent_model(),
            layout,
            layout.act_dim,
            &mut rng,
            device,
        );
        let model_ema = model.clone();
        let actor_in = match config.actor_input {
            ActorInput::Embedding => config.d_model,
            ActorInput::Window => layout.flat_dim(),
        };
        let actor = Actor {
            net: MlpConfig::new(
                actor_in,
                &config.actor_arch,
                layout.act_dim,
                Activation::Relu,
            )
            .with_layer_norm(config.actor_layer_norm)
            .init(&mut rng, device),
        };
        let critics = LatentCritics::new(config, &mut rng, device);
        MuLvRepNetworks {
            model,
            model_ema,
            actor,
            critics,
        }
    }

    /// The config.
    pub fn config(&self) -> &MuLvRepConfig {
        &self.config
    }

    /// The window layout.
    pub fn layout(&self) -> HistoryLayout {
        self.layout
    }

    /// The representation trained by the ELBO.
    pub fn model(&self) -> &LatentModel {
        &self.model
    }

    /// The actor's scaled action for one window.
    pub fn policy(&self, window: &[f32]) -> Result<Vec<f32>> {
        check_observation(window, self.layout.flat_dim())?;
        let x = self.devices.tensor(window, self.layout.flat_dim(), false);
        let input = match self.config.actor_input {
            ActorInput::Embedding => self.critic_model().embed(x),
            ActorInput::Window => x,
        };
        Ok(to_vec(self.heads.acting.forward(input)))
    }

    /// The representation the critics and the actor read.
    fn critic_model(&self) -> LatentModel {
        critic_model(&self.config, &self.model, &self.model_ema)
    }

    /// The actor's input for a batch of windows whose embedding is `h`.
    fn actor_input(&self, windows: &Tensor<2>, h: &Tensor<2>) -> Tensor<2> {
        match self.config.actor_input {
            ActorInput::Embedding => h.clone(),
            ActorInput::Window => windows.clone(),
        }
    }

    /// The critics' values for one window and env action.
    pub fn q_values(&self, window: &[f32], action: &[f32]) -> Result<Vec<f32>> {
        check_observation(window, self.layout.flat_dim())?;
        let x = self.devices.tensor(window, self.layout.flat_dim(), false);
        let a = self.devices.tensor(
            &self.exploration.scaler.scale(action),
            self.layout.act_dim,
            false,
        );
        let model = self.critic_model();
        let prior = model.prior(model.embed(x), a);
        Ok(self
            .heads
            .critics
            .valid()
            .forward(&prior)
            .into_iter()
            .flat_map(to_vec)
            .collect())
    }

    /// The bonus's features `φ(x, a) = μ_p(x, a)` of the EMA copy for one window and env
    /// action (typed errors for a wrong length or a non-finite value).
    pub fn bonus_features(&self, window: &[f32], action: &[f32]) -> Result<Vec<f32>> {
        check_observation(window, self.layout.flat_dim())?;
        check_action(action, self.layout.act_dim)?;
        Ok(self.ema_features(window, &self.exploration.scaler.scale(action)))
    }

    /// The UCB bonus `α sqrt(φᵀ Σ⁻¹ φ)` of one window and env action, `Σ` as of the last
    /// update (`None` when the bonus is off).
    pub fn exploration_bonus(&self, window: &[f32], action: &[f32]) -> Result<Option<f64>> {
        if !self.optimism.is_on() {
            return Ok(None);
        }
        let phi = self.bonus_features(window, action)?;
        self.optimism.bonus_of(&phi)
    }

    /// `μ_p(x, a)` of the EMA copy for row-major windows and scaled actions.
    fn ema_features(&self, windows: &[f32], scaled_actions: &[f32]) -> Vec<f32> {
        let x = self.devices.tensor(windows, self.layout.flat_dim(), false);
        let a = self
            .devices
            .tensor(scaled_actions, self.layout.act_dim, false);
        to_vec(self.model_ema.prior(self.model_ema.embed(x), a).mean)
    }

    /// `φ` of `buffer`'s stored steps `logical`, in chunks.
    fn stored_features(&self, buffer: &SequenceBuffer, logical: &[u64]) -> Vec<f32> {
        logical
            .chunks(BONUS_CHUNK)
            .flat_map(|chunk| {
                let rows = buffer.gather(chunk, 0);
                self.ema_features(&rows.windows, &self.scaled_actions(&rows))
            })
            .collect()
    }

    /// Brings the bonus's `Σ` up to date before an update (see [`ReplayBonus`]).
    fn update_bonus(&mut self, buffer: &SequenceBuffer) -> Result<()> {
        let stored = buffer.stored_steps();
        let Some(rows) = self.optimism.rows_due(self.updates, stored.clone().count()) else {
            return Ok(());
        };
        let steps: Vec<u64> = match rows {
            BonusRows::All => stored.collect(),
            BonusRows::Newest(n) => (stored.end - n as u64..stored.end).collect(),
        };
        let features = self.stored_features(buffer, &steps);
        self.optimism.absorb(rows, &features)
    }

    /// The batch's actions scaled to `[-1, 1]`.
    fn scaled_actions(&self, batch: &SequenceBatch) -> Vec<f32> {
        batch
            .actions
            .chunks(self.layout.act_dim)
            .flat_map(|a| self.exploration.scaler.scale(a))
            .collect()
    }

    fn batch_tensors(&self, batch: &SequenceBatch, autodiff: bool) -> SequenceTensors {
        SequenceTensors {
            windows: self
                .devices
                .tensor(&batch.windows, self.layout.flat_dim(), autodiff),
            actions: self.devices.tensor(
                &self.scaled_actions(batch),
                self.layout.act_dim,
                autodiff,
            ),
            rewards: self.devices.tensor(&batch.rewards, 1, autodiff),
            future: self.devices.tensor(
                &batch.future,
                batch.future_len * self.layout.obs_dim,
                autodiff,
            ),
            future_mask: self
                .devices
                .tensor(&batch.future_mask, batch.future_len, autodiff),
        }
    }

    /// One ELBO step on a batch; returns (loss, reconstruction, KL).
    pub fn representation_step(&mut self, batch: &SequenceBatch) -> (f64, f64, f64) {
        let tensors = self.batch_tensors(batch, true);
        let eps = standard_normals(&mut self.rng, batch.size * self.config.latent_dim);
        let eps = self.devices.tensor(&eps, self.config.latent_dim, true);
        let terms = self.model.elbo(&tensors, eps);
        let values = (
            terms.loss.clone().into_scalar::<f32>() as f64,
            terms.recon.into_scalar::<f32>() as f64,
            terms.kl.into_scalar::<f32>() as f64,
        );
        if self.heads.skips(values.0) {
            return values;
        }
        let grads = GradientsParams::from_grads(terms.loss.backward(), &self.model);
        step_representation(
            &mut self.model,
            &mut self.model_ema,
            &mut self.repr_optimizer,
            grads,
            &self.config,
        );
        values
    }

    /// TD3's target `y = r + γ(1 − d) min_i Q_i⁻(x′, ã′)` from the EMA representation, the
    /// target actor and smoothed target actions (off the autodiff graph), with the UCB bonus
    /// added to `r` when it is on (on `ema_phi`, the EMA prior's mean of the batch, when the
    /// caller has it); also the batch's mean bonus.
    fn td_target(
        &mut self,
        buffer: &SequenceBuffer,
        batch: &SequenceBatch,
        ema_phi: Option<&Tensor<2>>,
    ) -> Result<(Tensor<2>, Option<f64>)> {
        let m = self.layout.act_dim;
        let next_windows = self
            .devices
            .tensor(&batch.next_windows, self.layout.flat_dim(), false);
        let h_next = self.model_ema.embed(next_windows.clone());
        let actor_in_next = self.actor_input(&next_windows, &h_next);
        let smoothing: Vec<f32> = standard_normals(&mut self.rng, batch.size * m)
            .into_iter()
            .map(|e| e * self.config.target_policy_noise as f32)
            .collect();
        let next_action = smoothed_target_action(
            self.heads.actor_target.forward(actor_in_next),
            self.devices.tensor(&smoothing, m, false),
            self.config.target_noise_clip,
        );
        let next_q = self
            .heads
            .critics_target
            .forward(&self.model_ema.prior(h_next, next_action));
        self.update_bonus(buffer)?;
        let (rewards, mean_bonus) =
            self.optimism
                .optimistic_rewards(&batch.rewards, || match ema_phi {
                    Some(phi) => to_vec(phi.clone()),
                    None => self.ema_features(&batch.windows, &self.scaled_actions(batch)),
                })?;
        let y = critic_target(
            self.devices.tensor(&rewards, 1, false),
            self.devices.tensor(&batch.terminated, 1, false),
            next_q,
            self.config.gamma,
        );
        Ok((y, mean_bonus))
    }

    /// The delayed actor step `−mean Q_1(x, μ_ω(·))` through a frozen copy of `model`'s prior
    /// and the first critic, on the embedding `h` (detached) or the windows; then the targets.
    fn actor_step(&mut self, model: &LatentModel, windows: Tensor<2>, h: Tensor<2>) -> Loss {
        let frozen_model = frozen_autodiff(model);
        let frozen_critics = self.heads.critics.clone().no_grad();
        let action = self.heads.actor.forward(self.actor_input(&windows, &h));
        let prior = frozen_model.prior(h, action);
        let actor_loss = frozen_critics.first(&prior).mean().neg();
        let actor_lr = self
            .config
            .actor_learning_rate
            .unwrap_or(self.config.learning_rate);
        let actor_loss = self.heads.step_actor(actor_loss, actor_lr);
        self.heads.update_targets(self.config.tau);
        ("actor", actor_loss)
    }

    /// The TD3 step on a batch of `buffer`, critics on the EMA representation; returns the
    /// losses.
    pub fn actor_critic_step(
        &mut self,
        buffer: &SequenceBuffer,
        batch: &SequenceBatch,
    ) -> Result<Vec<Loss>> {
        self.updates += 1;
        let m = self.layout.act_dim;
        let windows = self
            .devices
            .tensor(&batch.windows, self.layout.flat_dim(), false);
        let h = self.model_ema.embed(windows.clone());
        let actions = self.devices.tensor(&self.scaled_actions(batch), m, false);
        let prior = self.model_ema.prior(h.clone(), actions);
        let (y, mean_bonus) = self.td_target(buffer, batch, Some(&prior.mean))?;
        let y = y.autodiff();
        let prior = DiagGaussian {
            mean: prior.mean.autodiff(),
            log_std: prior.log_std.autodiff(),
        };
        let critic_loss = critic_td_loss(
            self.heads.critics.forward(&prior),
            &y,
            self.config.critic_loss,
        );
        let critic_loss = self
            .heads
            .step_critics(critic_loss, self.config.learning_rate);
        let mut losses = vec![("critic", critic_loss)];
        losses.extend(mean_bonus.map(|b| ("ucb_bonus", b)));

        if self.updates.is_multiple_of(self.config.policy_delay) {
            let model = self.model_ema.clone();
            losses.push(self.actor_step(&model, windows.autodiff(), h.autodiff()));
        }
        self.heads.refresh_acting();
        Ok(losses)
    }

    /// With `critic_trains_representation`, the ELBO step and TD3's critic step as one: the
    /// online encoder embeds the batch once, and one backward pass of `ELBO + critic loss`
    /// (critics on the online prior `p(z | x, a)`, target `y` from the EMA copy) gives the
    /// representation's gradients and the critics'. Then the EMA copy moves and, every
    /// `policy_delay` steps, the actor (on that embedding, detached). Returns the losses (the
    /// actor's only on its steps; none of the updates when a loss is not finite and skipping
    /// is on).
    pub fn joint_step(
        &mut self,
        buffer: &SequenceBuffer,
        batch: &SequenceBatch,
    ) -> Result<Vec<Loss>> {
        self.updates += 1;
        let tensors = self.batch_tensors(batch, true);
        let eps = standard_normals(&mut self.rng, batch.size * self.config.latent_dim);
        let eps = self.devices.tensor(&eps, self.config.latent_dim, true);
        let h = self.model.embed(tensors.windows.clone());
        let terms = self.model.elbo_of_embedding(h.clone(), &tensors, eps);
        let (y, mean_bonus) = self.td_target(buffer, batch, None)?;
        let y = y.autodiff();
        let prior = self.model.prior(h.clone(), tensors.actions.clone());
        let critic_loss = critic_td_loss(
            self.heads.critics.forward(&prior),
            &y,
            self.config.critic_loss,
        );
        let scalar = |t: &Tensor<1>| t.clone().into_scalar::<f32>() as f64;
        let (elbo, critic) = (scalar(&terms.loss), scalar(&critic_loss));
        let mut losses = vec![
            ("elbo", elbo),
            ("recon", scalar(&terms.recon)),
            ("kl", scalar(&terms.kl)),
            ("critic", critic),
        ];
        losses.extend(mean_bonus.map(|b| ("ucb_bonus", b)));
        if self.heads.skips(elbo + critic) {
            return Ok(losses);
        }
        let mut grads = (terms.loss + critic_loss).backward();
        let critic_grads = GradientsParams::from_module(&mut grads, &self.heads.critics);
        let model_grads = GradientsParams::from_grads(grads, &self.model);
        self.heads
            .step_critics_on(critic_grads, self.config.learning_rate);
        step_representation(
            &mut self.model,
            &mut self.model_ema,
            &mut self.repr_optimizer,
            model_grads,
            &self.config,
        );

        if self.updates.is_multiple_of(self.config.policy_delay) {
            let model = self.model.valid();
            losses.push(self.actor_step(&model, tensors.windows, h.detach()));
        }
        self.heads.refresh_acting();
        Ok(losses)
    }
}

impl OffPolicyLearner for MuLvRepLearner {
    type Config = MuLvRepConfig;
    type Networks = MuLvRepNetworks;
    type Buffer = SequenceBuffer;

    fn seed(config: &MuLvRepConfig) -> u64 {
        config.seed
    }

    fn build(
        config: MuLvRepConfig,
        info: &AgentInfo,
        device: &Device,
        networks: Option<MuLvRepNetworks>,
    ) -> Result<(Self, SequenceBuffer)> {
        config.validate()?;
        let scaler = ActionScaler::for_space(MuLvRep::ID, &info.action_space)?;
        let layout = window_layout(&config, &info.observation_space, &info.action_space)?;
        let devices = Devices::new(device);
        let n = match networks {
            Some(n) => n,
            // Burn's transformer initialiser draws lazily from the device's global stream.
            None => build_seeded(&devices.autodiff, config.seed, || {
                Self::init_networks(&config, layout, &devices.autodiff)
            }),
        };
        let buffer = SequenceBuffer::new(
            config.buffer_size,
            config.window_len,
            &Space::bounded(
                vec![f32::NEG_INFINITY; layout.obs_dim],
                vec![f32::INFINITY; layout.obs_dim],
            ),
            &info.action_space,
            config.seed.wrapping_add(1),
        );
        let learner = Self {
            optimism: ReplayBonus::new(&config.ucb, config.latent_dim)?,
            model_ema: n.model_ema.valid(),
            model: n.model,
            heads: ActorAndCritics::new(n.actor, n.critics, 1e-8),
            repr_optimizer: FusedAdam::new(1e-8).init(),
            exploration: Exploration::new(
                scaler,
                &config.action_noise,
                layout.act_dim,
                config.seed.wrapping_add(2),
            ),
            rng: Xoshiro256PlusPlus::seed_from_u64(config.seed.wrapping_add(3)),
            config,
            layout,
            devices,
            updates: 0,
        };
        Ok((learner, buffer))
    }

    fn skeleton(
        config: &MuLvRepConfig,
        info: &AgentInfo,
        autodiff: &Device,
    ) -> Result<MuLvRepNetworks> {
        config.validate()?;
        let layout = window_layout(config, &info.observation_space, &info.action_space)?;
        Ok(build_seeded(autodiff, config.seed, || {
            Self::init_networks(config, layout, autodiff)
        }))
    }

    fn config(&self) -> &MuLvRepConfig {
        &self.config
    }

    fn networks(&self) -> MuLvRepNetworks {
        MuLvRepNetworks {
            model: self.model.clone(),
            model_ema: frozen_autodiff(&self.model_ema),
            actor: self.heads.actor.clone(),
            critics: self.heads.critics.clone(),
        }
    }

    fn cadence(&self) -> Cadence {
        Cadence {
            learning_starts: self.config.learning_starts,
            train_freq: self.config.update_every,
        }
    }

    fn loss_names(&self) -> Vec<&'static str> {
        let mut names = Self::LOSSES.to_vec();
        if self.optimism.is_on() {
            names.push("ucb_bonus");
        }
        names
    }

    fn act(&mut self, observation: &[f32], deterministic: bool) -> Result<Action> {
        let scaled = self.policy(observation)?;
        Ok(self.exploration.action(scaled, deterministic))
    }

    fn inspect(&mut self, observation: &[f32]) -> Result<ActInfo> {
        Ok(self.exploration.inspect(&self.policy(observation)?))
    }

    fn warmup_action(&mut self, observation: &[f32]) -> Result<Action> {
        check_observation(observation, self.layout.flat_dim())?;
        Ok(self.exploration.uniform(&mut self.rng))
    }

    fn record(&mut self, buffer: &mut SequenceBuffer, e: &Experience<'_>) -> Result<()> {
        let Action::Continuous(action) = e.action else {
            return Err(Error::UnsupportedSpace {
                algorithm: MuLvRep::ID.into(),
                what: "a discrete action".into(),
            });
        };
        check_observation(e.observation, self.layout.flat_dim())?;
        check_observation(e.next_observation, self.layout.flat_dim())?;
        check_action(action, self.layout.act_dim)?;
        let obs = self.layout.current_observation(e.observation).to_vec();
        let next = self.layout.current_observation(e.next_observation).to_vec();
        // The buffer keeps the env's action, so the windows it cuts carry the same previous
        // actions as the HistoryWindow the agent acts on; batches are scaled to [-1, 1].
        buffer.push(
            &obs,
            e.action,
            e.reward as f32,
            &next,
            e.terminated,
            e.truncated,
        );
        self.optimism.record();
        Ok(())
    }

    fn after_step(&mut self, _: u64, e: &Experience<'_>) {
        if e.terminated || e.truncated {
            self.exploration.end_episode();
        }
    }

    /// `repr_updates_per_step` ELBO steps, each on a fresh batch, then TD3's step on the last
    /// of them; with `critic_trains_representation` the last ELBO step is the joint one.
    fn train(&mut self, buffer: &mut SequenceBuffer) -> Result<Vec<Loss>> {
        let (size, future) = (self.config.batch_size, self.config.future_len);
        let mut losses = Vec::new();
        if self.config.critic_trains_representation {
            // All but the last ELBO step alone, the last one with the critic's.
            for _ in 1..self.config.repr_updates_per_step {
                let b = buffer.sample(size, future);
                let (elbo, recon, kl) = self.representation_step(&b);
                losses.extend([("elbo", elbo), ("recon", recon), ("kl", kl)]);
            }
            let b = buffer.sample(size, future);
            losses.extend(self.joint_step(buffer, &b)?);
            return Ok(losses);
        }
        let mut batch = None;
        for _ in 0..self.config.repr_updates_per_step {
            let b = buffer.sample(size, future);
            let (elbo, recon, kl) = self.representation_step(&b);
            losses.extend([("elbo", elbo), ("recon", recon), ("kl", kl)]);
            batch = Some(b);
        }
        let batch = match batch {
            Some(b) => b,
            None => buffer.sample(size, future),
        };
        losses.extend(self.actor_critic_step(buffer, &batch)?);
        Ok(losses)
    }

    fn skip_non_finite_updates(&mut self) {
        self.heads.skip_non_finite = true;
    }

    fn save_state(&self, state: &mut TrainingState) -> Result<()> {
        state.put_value("agent.updates", &self.updates);
        state.put_value("agent.rng", &self.rng);
        state.put_module("model", &self.model)?;
        state.put_module("model_ema", &self.model_ema)?;
        state.put_optimizer("repr_optimizer", &self.repr_optimizer)?;
        self.optimism.save_state(state);
        self.exploration.save_state(state);
        self.heads.save_state(state)
    }

    fn load_state(&mut self, state: &TrainingState, _: &SequenceBuffer) -> Result<()> {
        self.updates = state.value("agent.updates")?;
        self.rng = state.value("agent.rng")?;
        self.model = state.module("model", self.model.clone())?;
        self.model_ema = state.module("model_ema", self.model_ema.clone())?;
        self.repr_optimizer = state.optimizer("repr_optimizer", self.repr_optimizer.clone())?;
        self.optimism.load_state(state)?;
        self.exploration.load_state(state)?;
        self.heads.load_state(state)
    }
}
