//! TD3 on learned features `ψ(s, a)`: the part Diff-SR, CTRL-SR, SPEDER and SPEDE share. Each
//! agent keeps its representation, its EMA copy and its own loss; [`FeatureTd3`] holds the rest
//! (actor, critics and their targets, replay, exploration, the random stream) and runs
//!
//! ```text
//!   EMA copy:        ψ̄ ← (1 − τ_ψ) ψ̄ + τ_ψ ψ            (after each representation step)
//!   critics:         Q_i(s, a) = w_i([sin, cos](W_i LayerNorm(ψ̄(s, a))))   (FourierCritics)
//!                    or Q_i(s, a) = w_iᵀ ψ̄(s, a) + c_i                    (LinearCritics, SPEDE)
//!                    y = r + γ (1 − d) min_i Q_i⁻(ψ̄(s', a')),   a' = TD3's smoothed μ_ω⁻(s')
//!   actor (delayed): min_ω −mean Q_1(ψ̄(s, μ_ω(s)))
//! ```
//!
//! The critics read the EMA features off the autodiff graph, so **no critic gradient reaches
//! the representation**; the actor reaches the action through frozen copies of `ψ̄` and the
//! first critic.
//!
//! With a [`UcbConfig`] of `alpha > 0`, the TD target carries the representation lecture's
//! optimism bonus on the same features ([`repr::ucb`](crate::repr::ucb)):
//!
//! ```text
//!   y = r + α sqrt(ψ̄(s,a)ᵀ Σ⁻¹ ψ̄(s,a)) + γ (1 − d) min_i Q_i⁻(ψ̄(s', a')),
//!   Σ = λ I + Σ_{replay} ψ̄ ψ̄ᵀ
//! ```
//!
//! Each transition's `ψ̄(s, a)` joins `Σ` (Sherman–Morrison) at the first update after it is
//! stored; every `rebuild_every` updates `Σ` is rebuilt from the current `ψ̄` of the whole replay,
//! since the representation moves.

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use super::{
    Actor, ActorAndCritics, Exploration, FeatureCritics, FourierCritics, continuous_spaces,
    critic_regression_loss, critic_target, smoothed_target_action,
};
use crate::agent::noise::NoiseConfig;
use crate::agent::{ActInfo, AgentInfo, Experience, Loss};
use crate::buffer::{Devices, ReplayBatch, ReplayBuffer};
use crate::config::hyperparameters;
use crate::config::{ConfigError, fraction, in_range, non_negative, positive};
use crate::env::{Action, standard_normals};
use crate::error::{Error, Result, check_action, check_observation};
use crate::nn::{Activation, InitRng, MlpConfig, frozen_autodiff, polyak_update, to_vec};
use crate::repr::kernel::KernelError;
use crate::repr::ucb::UcbBonus;
use crate::state::TrainingState;

/// A representation whose features of `(s, a)` the critics read.
pub trait Features: Module {
    /// `ψ(s, a)`, `[batch, d]`, for states `[batch, |s|]` and scaled actions `[batch, m]`.
    fn features(&self, states: Tensor<2>, actions: Tensor<2>) -> Tensor<2>;
}

/// TD3's settings for [`FeatureTd3::step`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Td3Settings {
    /// Adam step size of actor and critics.
    pub learning_rate: f64,
    /// Discount γ.
    pub gamma: f64,
    /// Polyak τ of actor and critic targets.
    pub tau: f64,
    /// Actor and target updates every this many critic updates.
    pub policy_delay: u64,
    /// Target-policy smoothing noise σ.
    pub target_policy_noise: f64,
    /// Its clip.
    pub target_noise_clip: f64,
}

/// A [`hyperparameters!`](crate::config) struct of a feature-TD3 agent (Diff-SR, CTRL-SR and
/// SPEDER, SPEDE): its own fields as written, then the TD3 fields the three share, declared
/// here once with their defaults (TD3's on Pendulum-v1, docs/diffsr.md): the actor, the replay,
/// the discount and targets, the delay and smoothing, the exploration noise. Their ranges are
/// checked by [`Td3Settings::validate`] and the config's own `validate`.
macro_rules! feature_td3_hyperparameters {
    ($(#[$meta:meta])* pub struct $name:ident { $($own:tt)* }) => {
        $crate::config::hyperparameters! {
            $(#[$meta])*
            pub struct $name {
                $($own)*
                /// Adam step size of actor and critics.
                learning_rate: f64 = 1e-3,
                /// Hidden widths of the actor.
                actor_arch: Vec<usize> = vec![256, 256] => [widths],
                /// Replay capacity.
                buffer_size: usize = 1_000_000 => [positive],
                /// Uniform-random steps before learning.
                learning_starts: u64 = 5_000,
                /// Minibatch size (for CTRL-SR and SPEDER also the number of in-batch samples of
                /// their objectives: at least 2).
                batch_size: usize = 256 => [positive],
                /// Discount γ.
                gamma: f64 = 0.98,
                /// Polyak τ of actor and critic targets.
                tau: f64 = 0.005,
                /// Actor and target updates every this many critic updates.
                policy_delay: u64 = 2,
                /// Target-policy smoothing noise σ.
                target_policy_noise: f64 = 0.2,
                /// Its clip.
                target_noise_clip: f64 = 0.5,
                /// Exploration noise.
                action_noise: $crate::agent::noise::NoiseConfig =
                    $crate::agent::noise::NoiseConfig::Gaussian { sigma: 0.1 },
            }
        }
    };
}
pub(crate) use feature_td3_hyperparameters;

/// [`Td3Settings`] read from a config that names these fields the same way (the feature
/// agents' configs and [`ActorCriticConfig`](super::ActorCriticConfig)), so that no config
/// repeats the mapping.
macro_rules! td3_settings_of {
    ($config:expr) => {
        $crate::agent::actor_critic::features::Td3Settings {
            learning_rate: $config.learning_rate,
            gamma: $config.gamma,
            tau: $config.tau,
            policy_delay: $config.policy_delay,
            target_policy_noise: $config.target_policy_noise,
            target_noise_clip: $config.target_noise_clip,
        }
    };
}
pub(crate) use td3_settings_of;

impl Td3Settings {
    /// Checks value ranges (the error names the config field).
    pub fn validate(&self) -> Result<(), ConfigError> {
        positive("policy_delay", self.policy_delay as f64)?;
        positive("learning_rate", self.learning_rate)?;
        in_range("gamma", self.gamma, 0.0, 1.0)?;
        fraction("tau", self.tau)?;
        target_smoothing(self.target_policy_noise, self.target_noise_clip)
    }
}

/// Checks TD3's target policy smoothing: the noise scale and its clip, both `≥ 0`.
pub(crate) fn target_smoothing(noise: f64, clip: f64) -> Result<(), ConfigError> {
    non_negative("target_policy_noise", noise)?;
    non_negative("target_noise_clip", clip)
}

hyperparameters! {
    /// The UCB exploration bonus of a feature agent (the `ucb` table of its config; `alpha = 0`,
    /// the default, turns it off and leaves the agent exactly as without it).
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    pub struct UcbConfig {
        /// Bonus scale α.
        alpha: f64 = 0.0,
        /// Ridge λ of `Σ = λ I + Σ ψ̄ψ̄ᵀ`.
        lambda: f64 = 1.0,
        /// Exact Cholesky inverse every this many rank-one updates (0: never).
        refresh: u64 = 1000,
        /// Rebuild `Σ` from the current features of the whole replay every this many TD3 updates
        /// (0: never).
        rebuild_every: u64 = 5000,
    }
}

impl UcbConfig {
    /// Whether these are the defaults (the bonus off).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// Checks value ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_fields()?;
        in_range("ucb.alpha", self.alpha, 0.0, 1e6)?;
        positive("ucb.lambda", self.lambda)
    }
}

/// Replay rows whose features one batched forward computes when `Σ` is rebuilt.
pub const BONUS_CHUNK: usize = 4096;

/// The UCB bonus's `Σ = λ I + Σ_{replay} φ φᵀ` kept up to date with a replay buffer: each
/// stored transition's features join `Σ` (Sherman–Morrison) at the first update after it is
/// stored, and every `rebuild_every` updates `Σ` is rebuilt from the current features of the
/// whole replay, since the representation moves. The agent computes the features (from its
/// own buffer and EMA model) of the rows [`rows_due`](Self::rows_due) names and hands them to
/// [`absorb`](Self::absorb); this keeps the counts, the schedule and the state.
#[derive(Clone, Debug)]
pub struct ReplayBonus {
    bonus: Option<UcbBonus>,
    ucb: UcbConfig,
    /// Transitions stored so far, and how many of them are in `Σ`.
    recorded: u64,
    in_bonus: u64,
}

/// The stored transitions whose features an update of `Σ` needs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BonusRows {
    /// Every stored transition: `Σ` is rebuilt from them.
    All,
    /// The newest `n` stored transitions (those stored since the last update, at most all
    /// of them): they join `Σ`.
    Newest(usize),
}

impl ReplayBonus {
    /// The bonus on `feature_dim`-dimensional features when `ucb.alpha > 0`, else nothing.
    pub fn new(ucb: &UcbConfig, feature_dim: usize) -> Result<Self> {
        ucb.validate()?;
        let bonus = (ucb.alpha > 0.0)
            .then(|| UcbBonus::new(feature_dim, ucb.lambda, ucb.alpha, ucb.refresh))
            .transpose()
            .map_err(Error::Kernel)?;
        Ok(Self {
            bonus,
            ucb: ucb.clone(),
            recorded: 0,
            in_bonus: 0,
        })
    }

    /// Keeps `Σ` even when the bonus is off (`α = 0`), for an agent that uses it otherwise.
    pub fn track(&mut self, feature_dim: usize) -> Result<()> {
        if self.bonus.is_none() {
            let ucb = &self.ucb;
            self.bonus = Some(
                UcbBonus::new(feature_dim, ucb.lambda, ucb.alpha, ucb.refresh)
                    .map_err(Error::Kernel)?,
            );
        }
        Ok(())
    }

    /// `Σ` and its inverse as of the last update, when kept.
    pub fn precision(&self) -> Option<&UcbBonus> {
        self.bonus.as_ref()
    }

    /// The settings.
    pub fn config(&self) -> &UcbConfig {
        &self.ucb
    }

    /// Whether the TD target carries the bonus (`α > 0`).
    pub fn is_on(&self) -> bool {
        self.bonus.is_some() && self.ucb.alpha > 0.0
    }

    /// Counts one stored transition.
    pub fn record(&mut self) {
        self.recorded += 1;
    }

    /// The rows whose features the update numbered `updates` needs, with `stored` transitions
    /// in the replay (`None` when `Σ` is not kept): all of them when a rebuild is due, else the
    /// newest ones not yet in `Σ`.
    pub fn rows_due(&self, updates: u64, stored: usize) -> Option<BonusRows> {
        self.bonus.as_ref()?;
        if self.ucb.rebuild_every > 0 && updates.is_multiple_of(self.ucb.rebuild_every) {
            return Some(BonusRows::All);
        }
        let pending = (self.recorded - self.in_bonus) as usize;
        Some(BonusRows::Newest(pending.min(stored)))
    }

    /// Brings `Σ` up to date with the features (row-major) of `rows`.
    pub fn absorb(&mut self, rows: BonusRows, features: &[f32]) -> Result<()> {
        if let Some(bonus) = self.bonus.as_mut() {
            match rows {
                BonusRows::All => bonus.rebuild(features).map_err(Error::Kernel)?,
                BonusRows::Newest(_) => {
                    let d = bonus.dim();
                    if !features.len().is_multiple_of(d) {
                        return Err(Error::Kernel(KernelError::Shape {
                            what: "UCB features (a multiple of the dimension)",
                            expected: features.len().div_ceil(d) * d,
                            got: features.len(),
                        }));
                    }
                    for phi in features.chunks_exact(bonus.dim()) {
                        bonus.add(phi).map_err(Error::Kernel)?;
                    }
                }
            }
        }
        self.in_bonus = self.recorded;
        Ok(())
    }

    /// `α sqrt(φᵀ Σ⁻¹ φ)` of one feature vector, or `None` when the bonus is off.
    pub fn bonus_of(&self, phi: &[f32]) -> Result<Option<f64>> {
        match self.bonus.as_ref().filter(|_| self.is_on()) {
            None => Ok(None),
            Some(bonus) => Ok(Some(bonus.bonus(phi).map_err(Error::Kernel)?)),
        }
    }

    /// `rewards + α sqrt(φᵀ Σ⁻¹ φ)` for the rows of `features` (computed only when the bonus
    /// is on) and the bonuses' mean, or the rewards unchanged.
    pub fn optimistic_rewards(
        &self,
        rewards: &[f32],
        features: impl FnOnce() -> Vec<f32>,
    ) -> Result<(Vec<f32>, Option<f64>)> {
        let Some(bonus) = self.bonus.as_ref().filter(|_| self.is_on()) else {
            return Ok((rewards.to_vec(), None));
        };
        let bonuses = bonus.bonuses(&features()).map_err(Error::Kernel)?;
        let mean = bonuses.iter().sum::<f64>() / bonuses.len().max(1) as f64;
        let rewards = rewards
            .iter()
            .zip(&bonuses)
            .map(|(&r, &b)| r + b as f32)
            .collect();
        Ok((rewards, Some(mean)))
    }

    /// Adds `Σ` and the counts to `state` (nothing when `Σ` is not kept).
    pub fn save_state(&self, state: &mut TrainingState) {
        if let Some(bonus) = &self.bonus {
            state.put_value("agent.ucb", bonus);
            state.put_value("agent.ucb_counts", &(self.recorded, self.in_bonus));
        }
    }

    /// Restores what [`save_state`](Self::save_state) wrote.
    pub fn load_state(&mut self, state: &TrainingState) -> Result<()> {
        if let Some(current) = &self.bonus {
            let saved: UcbBonus = state.value("agent.ucb")?;
            let d = current.dim();
            if saved.dim() != d || saved.gram().len() != d * d || saved.inverse().len() != d * d {
                return Err(Error::Resume(format!(
                    "the saved UCB bonus is not over the agent's {d} features \
                     (dimension {}, {} and {} matrix entries)",
                    saved.dim(),
                    saved.gram().len(),
                    saved.inverse().len()
                )));
            }
            self.bonus = Some(saved);
            (self.recorded, self.in_bonus) = state.value("agent.ucb_counts")?;
        }
        Ok(())
    }
}

/// Sizes of the actor `|s| → actor_arch → m` (ReLU) and the two random-Fourier critics on
/// `d` features.
#[derive(Clone, Copy, Debug)]
pub struct HeadSizes<'a> {
    /// Observation width `|s|`.
    pub obs_dim: usize,
    /// Action width `m`.
    pub act_dim: usize,
    /// Hidden widths of the actor.
    pub actor_arch: &'a [usize],
    /// Feature dimension `d`.
    pub feature_dim: usize,
    /// Fourier width of each critic.
    pub critic_fourier: usize,
    /// Hidden widths of each critic's head.
    pub critic_hidden: &'a [usize],
}

impl HeadSizes<'_> {
    /// The actor, then the two critics, drawn in turn from `rng`.
    pub fn init(&self, rng: &mut impl InitRng, device: &Device) -> (Actor, FourierCritics) {
        let actor = Actor {
            net: MlpConfig::new(
                self.obs_dim,
                self.actor_arch,
                self.act_dim,
                Activation::Relu,
            )
            .init(rng, device),
        };
        let critics = FourierCritics::init(
            2,
            self.feature_dim,
            self.critic_fourier,
            self.critic_hidden,
            rng,
            device,
        );
        (actor, critics)
    }
}

/// Actor, critics on features (random-Fourier heads unless `C` says otherwise), exploration
/// and the agent's random stream; the replay buffer is the runner's, passed in where read.
pub struct FeatureTd3<C: FeatureCritics = FourierCritics> {
    /// Env bounds ↔ `[-1, 1]` and exploration noise.
    pub exploration: Exploration,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// The autodiff and plain devices.
    pub devices: Devices,
    /// Actor, critics, their targets and optimisers.
    pub heads: ActorAndCritics<Actor, C, Actor>,
    /// Warm-up actions, smoothing noise (and whatever else the agent draws).
    pub rng: Xoshiro256PlusPlus,
    /// TD3 updates so far.
    pub updates: u64,
    /// The UCB bonus on the EMA features, when on (or `Σ` alone, when an agent tracks it for
    /// its own use: [`track_features`](Self::track_features)).
    pub optimism: ReplayBonus,
}

impl<C: FeatureCritics> FeatureTd3<C> {
    /// For `info`'s spaces (a Box observation, a bounded Box action; an `UnsupportedSpace`
    /// error otherwise), with its replay buffer: replay seeded `seed + 1`, noise `seed + 2`, the
    /// stream `seed + 3`; the bonus on `feature_dim`-dimensional features when `ucb.alpha > 0`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        info: &AgentInfo,
        actor: Actor,
        critics: C,
        buffer_size: usize,
        noise: &NoiseConfig,
        seed: u64,
        devices: Devices,
        ucb: &UcbConfig,
        feature_dim: usize,
    ) -> Result<(Self, ReplayBuffer)> {
        let (scaler, obs_dim, act_dim) = continuous_spaces(info)?;
        let replay = ReplayBuffer::new(buffer_size, obs_dim, act_dim, seed.wrapping_add(1))
            .with_history_window(info.env.history_window);
        let core = Self {
            optimism: ReplayBonus::new(ucb, feature_dim)?,
            exploration: Exploration::new(scaler, noise, act_dim, seed.wrapping_add(2)),
            heads: ActorAndCritics::new(actor, critics, 1e-8),
            rng: Xoshiro256PlusPlus::seed_from_u64(seed.wrapping_add(3)),
            obs_dim,
            act_dim,
            devices,
            updates: 0,
        };
        Ok((core, replay))
    }

    /// Keeps `Σ = λ I + Σ ψ̄ψ̄ᵀ` over the replay up to date at every update even when the UCB
    /// bonus is off (`α = 0`: then nothing is added to the TD target), for an agent that uses
    /// `Σ` otherwise (SPEDE's posterior over its linear critic).
    pub fn track_features(&mut self, feature_dim: usize) -> Result<()> {
        self.optimism.track(feature_dim)
    }

    /// The actor's scaled action for one observation.
    pub fn policy(&self, observation: &[f32]) -> Result<Vec<f32>> {
        check_observation(observation, self.obs_dim)?;
        let x = self.devices.tensor(observation, self.obs_dim, false);
        Ok(to_vec(self.heads.acting.forward(x)))
    }

    /// The env action for one observation, with exploration noise unless `deterministic`.
    pub fn act(&mut self, observation: &[f32], deterministic: bool) -> Result<Action> {
        let scaled = self.policy(observation)?;
        Ok(self.exploration.action(scaled, deterministic))
    }

    /// What `Agent::inspect` reports.
    pub fn inspect(&self, observation: &[f32]) -> Result<ActInfo> {
        Ok(self.exploration.inspect(&self.policy(observation)?))
    }

    /// A uniformly random action (the warm-up); the observation is only checked.
    pub fn warmup_action(&mut self, observation: &[f32]) -> Result<Action> {
        check_observation(observation, self.obs_dim)?;
        Ok(self.exploration.uniform(&mut self.rng))
    }

    /// The metrics columns of an agent whose own losses are `agent_losses`: those, and the
    /// batch's mean bonus when the bonus is on (the names [`step`](Self::step) reports).
    pub fn loss_names(&self, agent_losses: &[&'static str]) -> Vec<&'static str> {
        let mut names = agent_losses.to_vec();
        if self.optimism.is_on() {
            names.push("ucb_bonus");
        }
        names
    }

    /// Checks and stores a transition of `algorithm`'s agent in `replay`.
    pub fn record(
        &mut self,
        replay: &mut ReplayBuffer,
        e: &Experience<'_>,
        algorithm: &str,
    ) -> Result<()> {
        self.exploration
            .record(replay, e, self.obs_dim, algorithm)?;
        self.optimism.record();
        Ok(())
    }

    /// `ψ̄(s, a)` of replay rows `indices`, row-major on the host.
    fn replay_features<M: Features>(
        &self,
        replay: &ReplayBuffer,
        model_ema: &M,
        indices: &[usize],
    ) -> Vec<f32> {
        let rows = replay.gather(indices);
        to_vec(model_ema.features(
            self.devices.tensor(&rows.observations, self.obs_dim, false),
            self.devices.tensor(&rows.actions, self.act_dim, false),
        ))
    }

    /// Brings the bonus's `Σ` up to date before an update (see [`ReplayBonus`]).
    fn update_bonus<M: Features>(&mut self, replay: &ReplayBuffer, model_ema: &M) -> Result<()> {
        let Some(rows) = self.optimism.rows_due(self.updates, replay.len()) else {
            return Ok(());
        };
        let indices = match rows {
            BonusRows::All => (0..replay.len()).collect(),
            BonusRows::Newest(n) => replay.latest(n),
        };
        let features: Vec<f32> = indices
            .chunks(BONUS_CHUNK)
            .flat_map(|chunk| self.replay_features(replay, model_ema, chunk))
            .collect();
        self.optimism.absorb(rows, &features)
    }

    /// `ψ(s, a)` of `model` for one observation and env action (typed errors for a wrong
    /// length or a non-finite value).
    pub fn features_of<M: Features>(
        &self,
        model: &M,
        observation: &[f32],
        action: &[f32],
    ) -> Result<Tensor<2>> {
        check_observation(observation, self.obs_dim)?;
        check_action(action, self.act_dim)?;
        let x = self.devices.tensor(observation, self.obs_dim, false);
        let a = self
            .devices
            .tensor(&self.exploration.scaler.scale(action), self.act_dim, false);
        Ok(model.features(x, a))
    }

    /// The UCB bonus of `model`'s features for one observation and env action, `Σ` as of the
    /// last update (`None` when the bonus is off).
    pub fn exploration_bonus<M: Features>(
        &self,
        model: &M,
        observation: &[f32],
        action: &[f32],
    ) -> Result<Option<f64>> {
        if !self.optimism.is_on() {
            return Ok(None);
        }
        let phi = to_vec(self.features_of(model, observation, action)?);
        self.optimism.bonus_of(&phi)
    }

    /// The critics' values on `model`'s features for one observation and env action.
    pub fn q_values<M: Features>(
        &self,
        model: &M,
        observation: &[f32],
        action: &[f32],
    ) -> Result<Vec<f32>> {
        let psi = self.features_of(model, observation, action)?;
        Ok(self
            .heads
            .critics
            .valid()
            .values(psi)
            .into_iter()
            .flat_map(to_vec)
            .collect())
    }

    /// One TD3 step on the features of `model_ema` (off the autodiff graph), with the UCB
    /// bonus (its `Σ` over `replay`) in the target when it is on; returns the losses (and the
    /// batch's mean bonus).
    pub fn step<M: Features>(
        &mut self,
        replay: &ReplayBuffer,
        model_ema: &M,
        batch: &ReplayBatch,
        s: &Td3Settings,
    ) -> Result<Vec<Loss>> {
        self.updates += 1;
        let (b, m) = (batch.size, self.act_dim);
        let next_obs = self
            .devices
            .tensor(&batch.next_observations, self.obs_dim, false);
        let smoothing: Vec<f32> = standard_normals(&mut self.rng, b * m)
            .into_iter()
            .map(|e| e * s.target_policy_noise as f32)
            .collect();
        let next_action = smoothed_target_action(
            self.heads.actor_target.forward(next_obs.clone()),
            self.devices.tensor(&smoothing, m, false),
            s.target_noise_clip,
        );
        let next_q = self
            .heads
            .critics_target
            .values(model_ema.features(next_obs, next_action));
        let psi = model_ema.features(
            self.devices
                .tensor(&batch.observations, self.obs_dim, false),
            self.devices.tensor(&batch.actions, m, false),
        );
        self.update_bonus(replay, model_ema)?;
        let (rewards, mean_bonus) = self
            .optimism
            .optimistic_rewards(&batch.rewards, || to_vec(psi.clone()))?;
        let y = critic_target(
            self.devices.tensor(&rewards, 1, false),
            self.devices.tensor(&batch.terminated, 1, false),
            next_q,
            s.gamma,
        )
        .autodiff();
        let critic_loss = critic_regression_loss(self.heads.critics.values(psi.autodiff()), &y);
        let critic_loss = self.heads.step_critics(critic_loss, s.learning_rate);
        let mut losses = vec![("critic", critic_loss)];
        if let Some(b) = mean_bonus {
            losses.push(("ucb_bonus", b));
        }

        if self.updates.is_multiple_of(s.policy_delay) {
            let obs = self.devices.tensor(&batch.observations, self.obs_dim, true);
            let frozen_model = frozen_autodiff(model_ema);
            let frozen_critics = self.heads.critics.clone().no_grad();
            let psi = frozen_model.features(obs.clone(), self.heads.actor.forward(obs));
            let actor_loss = frozen_critics.first(psi).mean().neg();
            let actor_loss = self.heads.step_actor(actor_loss, s.learning_rate);
            losses.push(("actor", actor_loss));
            self.heads.update_targets(s.tau);
        }
        self.heads.refresh_acting();
        Ok(losses)
    }

    /// One Adam step of `model` on `loss` (unless it is not finite and skipping is on), then
    /// the EMA `ema ← (1 − tau) ema + tau model`.
    pub fn representation_step<M: Module>(
        &self,
        model: &mut M,
        ema: &mut M,
        optimizer: &mut ModuleOptimizer,
        loss: Tensor<1>,
        learning_rate: f64,
        tau: f64,
    ) {
        if self.heads.skips(loss.clone().into_scalar::<f32>() as f64) {
            return;
        }
        let grads = GradientsParams::from_grads(loss.backward(), model);
        let owned = std::mem::replace(model, ema.clone());
        *model = optimizer.step(learning_rate, owned, grads);
        let old = std::mem::replace(ema, model.valid());
        *ema = polyak_update(old, model, tau);
    }

    /// Adds the TD3 counter, the random stream, exploration noise and the heads.
    pub fn save_state(&self, state: &mut TrainingState) -> Result<()> {
        state.put_value("agent.updates", &self.updates);
        state.put_value("agent.rng", &self.rng);
        self.optimism.save_state(state);
        self.exploration.save_state(state);
        self.heads.save_state(state)
    }

    /// Restores what [`save_state`](Self::save_state) wrote.
    pub fn load_state(&mut self, state: &TrainingState) -> Result<()> {
        self.updates = state.value("agent.updates")?;
        self.rng = state.value("agent.rng")?;
        self.optimism.load_state(state)?;
        self.exploration.load_state(state)?;
        self.heads.load_state(state)
    }
}
