//! μLV-Rep with a discrete action space: the same latent-variable representation over L-step
//! windows of (observation, one-hot previous action), trained by the same ELBO
//! ([`repr::elbo`](crate::repr::elbo)), with a DQN head on the latent instead of TD3's actor.
//!
//! For each of the `n` actions the prior `p(z | x, a)` is evaluated at the one-hot `a`, and each
//! of the two critics is the Monte-Carlo average of [`LatentCritics`]:
//!
//! ```text
//!   Q_i(x, a) = (1/K) Σ_k w_i(μ_p(x, a) + σ_p(x, a) ⊙ c ε_k)           for a = 1 … n
//!   y = r + γ (1 − d) min_i Q_i⁻(x′, a*)
//!   a* = argmax_a Q_1(x′, a)           (Double DQN: the online critic picks, the targets value)
//!   a* = argmax_a min_i Q_i⁻(x′, a)    (without `double_q`)
//!   L_Q = Σ_i mean (Q_i(x, a) − y)²
//! ```
//!
//! where `Q⁻` are Polyak copies of the critics (`tau` per update) on the EMA copy of the
//! representation at `x′`; the online critic that picks `a*` reads the representation it is
//! trained on (the EMA copy, or the online model with `critic_trains_representation`). Without `critic_trains_representation` the critics read the
//! EMA representation and the representation learns from the ELBO only; with it, as in the
//! continuous agent, one backward pass of `ELBO + L_Q` through the online encoder and prior
//! trains both. Acting is ε-greedy on `Q_1` with DQN's linear schedule
//! ([`DiscreteHead`]); the first `learning_starts` steps act uniformly.

use std::path::Path;

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use super::actor_critic::critic_td_loss;
use super::mulvrep::{
    DiscreteHead, LatentCritics, MuLvRep, MuLvRepConfig, critic_model, step_representation,
    window_layout,
};
use super::off_policy::{Cadence, OffPolicy, OffPolicyLearner};
use super::{ActInfo, AgentInfo, Experience, Loss};
use crate::agent::LinearSchedule;
use crate::buffer::{Devices, SequenceBatch, SequenceBuffer};
use crate::env::wrappers::HistoryLayout;
use crate::env::{Action, Env, Space, standard_normals};
use crate::error::{Error, Result, check_observation};
use crate::nn::{FusedAdam, build_seeded, frozen_autodiff, hard_update, polyak_update, to_vec};
use crate::repr::elbo::{DiagGaussian, LatentModel, SequenceTensors};
use crate::state::TrainingState;

/// The networks a discrete μLV-Rep checkpoint holds.
#[derive(Module, Debug)]
pub struct MuLvRepDiscreteNetworks {
    /// The representation being trained by the ELBO.
    pub model: LatentModel,
    /// Its EMA copy.
    pub model_ema: LatentModel,
    /// The two critics.
    pub critics: LatentCritics,
}

/// A μLV-Rep agent for a `Discrete` action space; `cinder train --algo mulvrep` builds it for
/// such envs. Its observations are [`HistoryWindow`](crate::env::wrappers::HistoryWindow)
/// windows of length `window_len`. The config is [`MuLvRepConfig`]: the actor's fields are
/// unused, and `discrete` sets the exploration and the target. The [`MuLvRepDiscreteLearner`]
/// on the off-policy runner.
pub type MuLvRepDiscrete = OffPolicy<MuLvRepDiscreteLearner>;

/// The discrete μLV-Rep agent's own part: the latent model, its EMA copy, the Double-DQN critics
/// and ε-greedy exploration.
pub struct MuLvRepDiscreteLearner {
    config: MuLvRepConfig,
    head: DiscreteHead,
    layout: HistoryLayout,
    n_actions: usize,
    devices: Devices,
    model: LatentModel,
    model_ema: LatentModel,
    critics: LatentCritics,
    critics_target: LatentCritics,
    critic_optimizer: ModuleOptimizer,
    repr_optimizer: ModuleOptimizer,
    rng: Xoshiro256PlusPlus,
    schedule: LinearSchedule,
    progress: DiscreteProgress,
    skip_non_finite: bool,
}

/// The discrete agent's counters in the training state.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct DiscreteProgress {
    /// The env step at which the run ends (ε's schedule is a fraction of it).
    total_steps: u64,
    /// The current ε.
    epsilon: f64,
    /// Critic updates so far.
    updates: u64,
}

impl MuLvRepDiscrete {
    /// A fresh agent for `env`, whose observations must be windows of `config.window_len` and
    /// whose action space must be `Discrete`.
    pub fn new(config: MuLvRepConfig, env: &dyn Env, device: &Device) -> Result<Self> {
        Self::create(MuLvRep::ID, config, env, device)
    }

    /// Rebuilds a saved agent, transformer included (ε where training left it).
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        Self::load_as(MuLvRep::ID, path, device)
    }

    /// The sequence buffer.
    pub fn buffer(&self) -> &SequenceBuffer {
        self.replay()
    }
}

impl MuLvRepDiscreteLearner {
    /// Loss names reported to the metrics.
    pub const LOSSES: [&'static str; 4] = ["elbo", "recon", "kl", "critic"];

    fn n_actions(action_space: &Space) -> Result<usize> {
        action_space.n().ok_or_else(|| Error::UnsupportedSpace {
            algorithm: MuLvRep::ID.into(),
            what: format!("the continuous action space {action_space} in the discrete agent"),
        })
    }

    fn init_networks(
        config: &MuLvRepConfig,
        layout: HistoryLayout,
        device: &Device,
    ) -> MuLvRepDiscreteNetworks {
        // Callers build these inside `build_seeded` (the transformer draws from the stream).
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.seed);
        let model = LatentModel::new(
            &config.latent_model(),
            layout,
            layout.act_dim,
            &mut rng,
            device,
        );
        MuLvRepDiscreteNetworks {
            model_ema: model.clone(),
            model,
            critics: LatentCritics::new(config, &mut rng, device),
        }
    }

    /// Checks `config` for `info`'s spaces (Discrete actions, no UCB bonus); the window
    /// layout.
    fn check(config: &MuLvRepConfig, info: &AgentInfo) -> Result<HistoryLayout> {
        config.validate()?;
        if config.ucb.alpha > 0.0 {
            return Err(crate::config::ConfigError::Invalid {
                field: "ucb".into(),
                message: "the UCB bonus is implemented for Box actions only".into(),
            }
            .into());
        }
        Self::n_actions(&info.action_space)?;
        window_layout(config, &info.observation_space, &info.action_space)
    }

    /// The config.
    pub fn config(&self) -> &MuLvRepConfig {
        &self.config
    }

    /// The window layout (its `act_dim` is the number of actions: previous actions are
    /// one-hot).
    pub fn layout(&self) -> HistoryLayout {
        self.layout
    }

    /// The representation trained by the ELBO.
    pub fn model(&self) -> &LatentModel {
        &self.model
    }

    /// The online critics.
    pub fn critics(&self) -> &LatentCritics {
        &self.critics
    }

    /// The current ε.
    pub fn epsilon(&self) -> f64 {
        self.progress.epsilon
    }

    /// The representation the critics read.
    fn critic_model(&self) -> LatentModel {
        critic_model(&self.config, &self.model, &self.model_ema)
    }

    /// `Q_1(x, a)` of every action for one window, and each critic's: `[critic][action]`.
    pub fn q_values(&self, window: &[f32]) -> Result<Vec<Vec<f32>>> {
        check_observation(window, self.layout.flat_dim())?;
        let x = self.devices.tensor(window, self.layout.flat_dim(), false);
        let model = self.critic_model();
        Ok(every_action_q(
            &model,
            &self.critics.valid(),
            model.embed(x),
            self.n_actions,
        )
        .into_iter()
        .map(to_vec)
        .collect())
    }

    /// The target critics' values of every action for one window, on the EMA representation
    /// (what the TD target reads at `x′`): `[critic][action]`.
    pub fn target_q_values(&self, window: &[f32]) -> Result<Vec<Vec<f32>>> {
        check_observation(window, self.layout.flat_dim())?;
        let x = self.devices.tensor(window, self.layout.flat_dim(), false);
        let h = self.model_ema.embed(x);
        Ok(
            every_action_q(&self.model_ema, &self.critics_target, h, self.n_actions)
                .into_iter()
                .map(to_vec)
                .collect(),
        )
    }

    fn greedy(&self, window: &[f32]) -> Result<(usize, Vec<f32>)> {
        let q = self.q_values(window)?.swap_remove(0);
        Ok((argmax(&q), q))
    }

    /// One-hot rows of the batch's action indices.
    fn one_hot_actions(&self, batch: &SequenceBatch) -> Vec<f32> {
        let n = self.n_actions;
        let mut out = vec![0.0; batch.size * n];
        for (row, &a) in batch.actions.iter().enumerate() {
            out[row * n + a as usize] = 1.0;
        }
        out
    }

    fn batch_tensors(&self, batch: &SequenceBatch, autodiff: bool) -> SequenceTensors {
        let d = &self.devices;
        SequenceTensors {
            windows: d.tensor(&batch.windows, self.layout.flat_dim(), autodiff),
            actions: d.tensor(&self.one_hot_actions(batch), self.n_actions, autodiff),
            rewards: d.tensor(&batch.rewards, 1, autodiff),
            future: d.tensor(
                &batch.future,
                batch.future_len * self.layout.obs_dim,
                autodiff,
            ),
            future_mask: d.tensor(&batch.future_mask, batch.future_len, autodiff),
        }
    }

    /// The target `y = r + γ(1 − d) min_i Q_i⁻(x′, a*)` `[b, 1]` (off the autodiff graph), the
    /// representation at `x′` the EMA copy's.
    pub fn td_target(&self, batch: &SequenceBatch) -> Tensor<2> {
        let (b, n) = (batch.size, self.n_actions);
        let next = self
            .devices
            .tensor(&batch.next_windows, self.layout.flat_dim(), false);
        let ema_prior = every_action_prior(&self.model_ema, self.model_ema.embed(next.clone()), n);
        let targets = every_action_values(&self.critics_target, &ema_prior, b, n);
        let target_min: Vec<f32> = {
            let (q1, q2) = (to_vec(targets[0].clone()), to_vec(targets[1].clone()));
            q1.iter().zip(&q2).map(|(a, b)| a.min(*b)).collect()
        };
        let chooser = if self.head.double_q {
            // The online critic on the representation it is trained on.
            let prior = if self.config.critic_trains_representation {
                let online = self.model.valid();
                every_action_prior(&online, online.embed(next), n)
            } else {
                ema_prior
            };
            let online = every_action_values(&self.critics.valid(), &prior, b, n);
            to_vec(online[0].clone())
        } else {
            target_min.clone()
        };
        let gamma = self.config.gamma as f32;
        let y: Vec<f32> = (0..b)
            .map(|i| {
                let best = argmax(&chooser[i * n..(i + 1) * n]);
                let bootstrap = (1.0 - batch.terminated[i]) * target_min[i * n + best];
                batch.rewards[i] + gamma * bootstrap
            })
            .collect();
        self.devices.tensor(&y, 1, false)
    }

    /// One ELBO step on a batch (the representation only); returns (loss, reconstruction, KL).
    pub fn representation_step(&mut self, batch: &SequenceBatch) -> (f64, f64, f64) {
        let tensors = self.batch_tensors(batch, true);
        let eps = standard_normals(&mut self.rng, batch.size * self.config.latent_dim);
        let eps = self.devices.tensor(&eps, self.config.latent_dim, true);
        let terms = self.model.elbo(&tensors, eps);
        let scalar = |t: Tensor<1>| t.into_scalar::<f32>() as f64;
        let values = (
            scalar(terms.loss.clone()),
            scalar(terms.recon),
            scalar(terms.kl),
        );
        if self.skips(values.0) {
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

    /// The critic step on the EMA representation (which it does not move); returns `L_Q`.
    pub fn critic_step(&mut self, batch: &SequenceBatch) -> f64 {
        self.progress.updates += 1;
        let y = self.td_target(batch).autodiff();
        let windows = self
            .devices
            .tensor(&batch.windows, self.layout.flat_dim(), false);
        let actions = self
            .devices
            .tensor(&self.one_hot_actions(batch), self.n_actions, false);
        let prior = self.model_ema.prior(self.model_ema.embed(windows), actions);
        let prior = DiagGaussian {
            mean: prior.mean.autodiff(),
            log_std: prior.log_std.autodiff(),
        };
        let loss = critic_td_loss(self.critics.forward(&prior), &y, self.config.critic_loss);
        let value = loss.clone().into_scalar::<f32>() as f64;
        if !self.skips(value) {
            let grads = GradientsParams::from_grads(loss.backward(), &self.critics);
            self.step_critics(grads);
        }
        value
    }

    /// With `critic_trains_representation`: the ELBO step and the critic step as one backward
    /// pass of `ELBO + L_Q` through the online encoder and prior (as
    /// [`MuLvRepLearner::joint_step`](super::MuLvRepLearner::joint_step)); returns the four losses.
    pub fn joint_step(&mut self, batch: &SequenceBatch) -> Vec<Loss> {
        self.progress.updates += 1;
        let tensors = self.batch_tensors(batch, true);
        let eps = standard_normals(&mut self.rng, batch.size * self.config.latent_dim);
        let eps = self.devices.tensor(&eps, self.config.latent_dim, true);
        let h = self.model.embed(tensors.windows.clone());
        let terms = self.model.elbo_of_embedding(h.clone(), &tensors, eps);
        let y = self.td_target(batch).autodiff();
        let prior = self.model.prior(h, tensors.actions.clone());
        let critic_loss = critic_td_loss(self.critics.forward(&prior), &y, self.config.critic_loss);
        let scalar = |t: &Tensor<1>| t.clone().into_scalar::<f32>() as f64;
        let (elbo, critic) = (scalar(&terms.loss), scalar(&critic_loss));
        let losses = vec![
            ("elbo", elbo),
            ("recon", scalar(&terms.recon)),
            ("kl", scalar(&terms.kl)),
            ("critic", critic),
        ];
        if self.skips(elbo + critic) {
            return losses;
        }
        let mut grads = (terms.loss + critic_loss).backward();
        let critic_grads = GradientsParams::from_module(&mut grads, &self.critics);
        let model_grads = GradientsParams::from_grads(grads, &self.model);
        self.step_critics(critic_grads);
        step_representation(
            &mut self.model,
            &mut self.model_ema,
            &mut self.repr_optimizer,
            model_grads,
            &self.config,
        );
        losses
    }

    /// Adam on the critics, then their targets' Polyak move.
    fn step_critics(&mut self, grads: GradientsParams) {
        let owned = std::mem::replace(&mut self.critics, self.critics_target.clone());
        self.critics = self
            .critic_optimizer
            .step(self.config.learning_rate, owned, grads);
        let target = std::mem::replace(&mut self.critics_target, self.critics.valid());
        self.critics_target = polyak_update(target, &self.critics, self.config.tau);
    }

    /// Whether an update with loss `value` is skipped (not finite, and skipping is on).
    fn skips(&self, value: f64) -> bool {
        self.skip_non_finite && !value.is_finite()
    }

    fn uniform(&mut self) -> Action {
        Action::Discrete(self.rng.random_range(0..self.n_actions))
    }
}

/// Each critic's `[b, n]` values of every action for embeddings `h` `[b, d]`.
fn every_action_q(
    model: &LatentModel,
    critics: &LatentCritics,
    h: Tensor<2>,
    n: usize,
) -> Vec<Tensor<2>> {
    let b = h.dims()[0];
    every_action_values(critics, &every_action_prior(model, h, n), b, n)
}

/// The prior `p(z | x, a)` at each of the `n` one-hot actions of every row of `h` `[b, d]`:
/// row `i·n + j` is batch row `i` with action `j`.
fn every_action_prior(model: &LatentModel, h: Tensor<2>, n: usize) -> DiagGaussian {
    let [b, d] = h.dims();
    let device = h.device();
    let repeated: Tensor<2> = h.unsqueeze_dim::<3>(1).repeat_dim(1, n).reshape([b * n, d]);
    let mut one_hot = vec![0.0f32; b * n * n];
    for row in 0..b * n {
        one_hot[row * n + row % n] = 1.0;
    }
    let actions = Tensor::from_data(TensorData::new(one_hot, [b * n, n]), &device);
    model.prior(repeated, actions)
}

/// Each critic's `[b, n]` values on the priors of [`every_action_prior`].
fn every_action_values(
    critics: &LatentCritics,
    prior: &DiagGaussian,
    b: usize,
    n: usize,
) -> Vec<Tensor<2>> {
    critics
        .forward(prior)
        .into_iter()
        .map(|q| q.reshape([b, n]))
        .collect()
}

/// The first index of the largest value.
fn argmax(values: &[f32]) -> usize {
    values
        .iter()
        .enumerate()
        .fold((0, f32::NEG_INFINITY), |best, (i, &v)| {
            if v > best.1 { (i, v) } else { best }
        })
        .0
}

impl OffPolicyLearner for MuLvRepDiscreteLearner {
    type Config = MuLvRepConfig;
    type Networks = MuLvRepDiscreteNetworks;
    type Buffer = SequenceBuffer;

    fn seed(config: &MuLvRepConfig) -> u64 {
        config.seed
    }

    fn build(
        config: MuLvRepConfig,
        info: &AgentInfo,
        device: &Device,
        networks: Option<MuLvRepDiscreteNetworks>,
    ) -> Result<(Self, SequenceBuffer)> {
        let layout = Self::check(&config, info)?;
        let n_actions = Self::n_actions(&info.action_space)?;
        let devices = Devices::new(device);
        let n = match networks {
            Some(n) => n,
            // As the continuous agent: the transformer draws lazily from the device's stream.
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
        let head = config.discrete.clone().unwrap_or_default();
        let adam = FusedAdam::new(1e-8);
        // A trained agent's schedule ended at its last step: a loaded one explores with the
        // final ε (a resumed run restores its own ε).
        let epsilon = if info.steps > 0 {
            head.exploration_final_eps
        } else {
            head.exploration_initial_eps
        };
        let learner = Self {
            schedule: LinearSchedule::new(
                head.exploration_initial_eps,
                head.exploration_final_eps,
                head.exploration_fraction,
            ),
            progress: DiscreteProgress {
                total_steps: 0,
                epsilon,
                updates: 0,
            },
            head,
            model_ema: n.model_ema.valid(),
            model: n.model,
            critics_target: hard_update(&n.critics),
            critics: n.critics,
            critic_optimizer: adam.init(),
            repr_optimizer: adam.init(),
            rng: Xoshiro256PlusPlus::seed_from_u64(config.seed.wrapping_add(3)),
            config,
            layout,
            n_actions,
            devices,
            skip_non_finite: false,
        };
        Ok((learner, buffer))
    }

    fn skeleton(
        config: &MuLvRepConfig,
        info: &AgentInfo,
        autodiff: &Device,
    ) -> Result<MuLvRepDiscreteNetworks> {
        let layout = Self::check(config, info)?;
        Ok(build_seeded(autodiff, config.seed, || {
            Self::init_networks(config, layout, autodiff)
        }))
    }

    fn config(&self) -> &MuLvRepConfig {
        &self.config
    }

    fn networks(&self) -> MuLvRepDiscreteNetworks {
        MuLvRepDiscreteNetworks {
            model: self.model.clone(),
            model_ema: frozen_autodiff(&self.model_ema),
            critics: self.critics.clone(),
        }
    }

    fn cadence(&self) -> Cadence {
        Cadence {
            learning_starts: self.config.learning_starts,
            train_freq: self.config.update_every,
        }
    }

    fn loss_names(&self) -> Vec<&'static str> {
        Self::LOSSES.to_vec()
    }

    fn begin_training(&mut self, steps_done: u64, total_steps: u64) {
        self.progress.total_steps = steps_done + total_steps;
    }

    fn act(&mut self, observation: &[f32], deterministic: bool) -> Result<Action> {
        if !deterministic && self.rng.random::<f64>() < self.progress.epsilon {
            check_observation(observation, self.layout.flat_dim())?;
            return Ok(self.uniform());
        }
        Ok(Action::Discrete(self.greedy(observation)?.0))
    }

    fn inspect(&mut self, observation: &[f32]) -> Result<ActInfo> {
        let (best, q) = self.greedy(observation)?;
        Ok(ActInfo {
            action: vec![best as f32],
            q_values: Some(q),
            mean: None,
        })
    }

    fn warmup_action(&mut self, observation: &[f32]) -> Result<Action> {
        check_observation(observation, self.layout.flat_dim())?;
        Ok(self.uniform())
    }

    fn record(&mut self, buffer: &mut SequenceBuffer, e: &Experience<'_>) -> Result<()> {
        if !matches!(e.action, Action::Discrete(a) if *a < self.n_actions) {
            return Err(Error::UnsupportedSpace {
                algorithm: MuLvRep::ID.into(),
                what: format!("the action {:?} for Discrete({})", e.action, self.n_actions),
            });
        }
        check_observation(e.observation, self.layout.flat_dim())?;
        check_observation(e.next_observation, self.layout.flat_dim())?;
        let obs = self.layout.current_observation(e.observation).to_vec();
        let next = self.layout.current_observation(e.next_observation).to_vec();
        buffer.push(
            &obs,
            e.action,
            e.reward as f32,
            &next,
            e.terminated,
            e.truncated,
        );
        Ok(())
    }

    fn after_step(&mut self, steps: u64, _: &Experience<'_>) {
        let total = self.progress.total_steps.max(steps);
        self.progress.epsilon = self.schedule.value(steps, total);
    }

    /// `repr_updates_per_step` ELBO steps, each on a fresh batch, then the critic step on
    /// another; with `critic_trains_representation` the last ELBO step is the joint one.
    fn train(&mut self, buffer: &mut SequenceBuffer) -> Result<Vec<Loss>> {
        let (size, future) = (self.config.batch_size, self.config.future_len);
        let mut losses = Vec::new();
        let joint = self.config.critic_trains_representation;
        // Without the joint step every ELBO step stands alone; with it, the last one is joint.
        let alone = self
            .config
            .repr_updates_per_step
            .saturating_sub(usize::from(joint));
        for _ in 0..alone {
            let b = buffer.sample(size, future);
            let (elbo, recon, kl) = self.representation_step(&b);
            losses.extend([("elbo", elbo), ("recon", recon), ("kl", kl)]);
        }
        let b = buffer.sample(size, future);
        if joint {
            losses.extend(self.joint_step(&b));
        } else {
            losses.push(("critic", self.critic_step(&b)));
        }
        Ok(losses)
    }

    fn skip_non_finite_updates(&mut self) {
        self.skip_non_finite = true;
    }

    fn save_state(&self, state: &mut TrainingState) -> Result<()> {
        state.put_value("agent.progress", &self.progress);
        state.put_value("agent.rng", &self.rng);
        state.put_module("model", &self.model)?;
        state.put_module("model_ema", &self.model_ema)?;
        state.put_module("critics", &self.critics)?;
        state.put_module("critics_target", &self.critics_target)?;
        state.put_optimizer("repr_optimizer", &self.repr_optimizer)?;
        state.put_optimizer("critic_optimizer", &self.critic_optimizer)
    }

    fn load_state(&mut self, state: &TrainingState, _: &SequenceBuffer) -> Result<()> {
        self.progress = state.value("agent.progress")?;
        self.rng = state.value("agent.rng")?;
        self.model = state.module("model", self.model.clone())?;
        self.model_ema = state.module("model_ema", self.model_ema.clone())?;
        self.critics = state.module("critics", self.critics.clone())?;
        self.critics_target = state.module("critics_target", self.critics_target.clone())?;
        self.repr_optimizer = state.optimizer("repr_optimizer", self.repr_optimizer.clone())?;
        self.critic_optimizer =
            state.optimizer("critic_optimizer", self.critic_optimizer.clone())?;
        Ok(())
    }
}
