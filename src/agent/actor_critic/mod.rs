//! The actor-critic core that DDPG, TD3, SAC and every representation agent compose: actors,
//! critics and their targets, the TD target, the critics' regression and continuous-action
//! exploration. The agents' own files hold only their equations, defaults and ids.
//!
//! ```text
//!   TD target:   y = r + γ (1 − d) min_i Q_θi⁻(x', a')      (d = 1 only if terminated)
//!   smoothing:   a' = clip(μ_ω⁻(x') + clip(ε, −c, c), −1, 1)  (TD3; ε = 0 for DDPG)
//!   critics:     min_θ  Σ_i mean (Q_θi(x, u) − y)²
//!   targets:     θ⁻ ← (1 − τ) θ⁻ + τ θ   (and ω⁻ for a deterministic actor)
//! ```
//!
//! - [`networks`]: the deterministic [`Actor`], MLP [`Critics`] on `[x, a]`, and
//!   [`ActorAndCritics`], generic over the actor `A`, the critics `C` (whatever features they
//!   read) and the actor's target ([`Actor`] for a Polyak copy, [`NoActorTarget`] for SAC), with
//!   their Adam steps, Polyak updates and training state.
//! - [`td`]: [`critic_target`], [`smoothed_target_action`], [`critic_regression_loss`],
//!   [`critic_td_loss`].
//! - [`exploration`]: [`ActionScaler`] (Box bounds ↔ `[-1, 1]`), [`Exploration`] (warm-up, noise,
//!   recording transitions) and [`continuous_spaces`].
//! - [`bilinear`]: [`BilinearTd3`](bilinear::BilinearTd3), TD3 on the EMA features of a learned
//!   factorisation `φ(s, a)ᵀ μ(s')`, which CTRL-SR and SPEDER run with their own objectives.
//! - [`features`]: [`FeatureTd3`](features::FeatureTd3), TD3 with random-Fourier critics on the
//!   EMA copy of any learned representation `ψ(s, a)` (Diff-SR, CTRL-SR, SPEDER).
//! - [`deterministic`]: [`ActorCritic`], the agent on raw observations that DDPG and TD3 run,
//!   and its [`ActorCriticConfig`].
//!
//! The actor's loss reaches a critic only as a function of its input: agents evaluate the critic
//! through a `no_grad` copy, so its parameters get no gradient from it.

pub mod bilinear;
pub mod deterministic;
pub mod exploration;
pub mod features;
pub mod networks;
pub mod td;

pub use deterministic::{ActorCritic, ActorCriticConfig, ActorCriticLearner, ActorCriticNetworks};
pub use exploration::{ActionScaler, Exploration, continuous_spaces};
pub use networks::{
    Actor, ActorAndCritics, ActorTarget, Critics, FeatureCritics, FourierCritics, LinearCritics,
    NoActorTarget,
};
pub use td::{
    critic_regression_loss, critic_target, critic_td_loss, min_q, smoothed_target_action,
};
