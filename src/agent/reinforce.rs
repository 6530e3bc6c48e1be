//! REINFORCE (Williams 1992), as the robotics lecture derives it: the likelihood-ratio
//! gradient of the expected return,
//!
//! ```text
//!   ∇J(θ) ≈ (1/N) Σ_i Σ_k ∇_θ log π_θ(u_ki | x_ki) · A_ki
//! ```
//!
//! over N sampled episodes, with the weight `A_ki` one of
//! - the whole episode's return `Σ_j r_ji` (`returns = "episode"`, the lecture's first form);
//! - the reward-to-go `G_ki = Σ_{j≥k} γ^{j−k} r_ji` (`"reward_to_go"`, "temporal coherence");
//! - either minus a learned state-value baseline `V_φ(x_ki)` (`baseline = true`), or GAE(λ)
//!   advantages from the same value net (`gae_lambda = λ`, Schulman et al. 2016);
//!
//! optionally standardised over the batch. The value net regresses the reward-to-go with
//! `mean (V_φ(x) − G)²`; a truncated episode bootstraps its last value from `V_φ(x_T)`, a
//! terminated one from 0 (without a value net truncation cannot bootstrap and uses 0).
//!
//! Policies (chosen by the action space):
//! - **Gaussian** (Box): `u ~ N(μ_θ(x), diag σ²)`, mean from an MLP and a learned
//!   state-independent `log σ` clamped to `[log_std_min, log_std_max]`, with the exact
//!   log-density `log π = −½ Σ ((u − μ)/σ)² − Σ log σ − (m/2) log 2π`. Samples are clipped to the
//!   action bounds only when sent to the env; the log-probability is of the unclipped sample.
//! - **Categorical** (Discrete): `π = softmax(f_θ(x))`, so `−log π(u|x)` is the cross-entropy
//!   of the taken action: the lecture's "cross-entropy loss weighted by the sum of rewards".
//!
//! An entropy bonus `+β H(π(·|x))` can be added to the objective.

use std::collections::VecDeque;
use std::path::Path;

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use super::{ActInfo, Agent, AgentInfo, Experience, Loss, ObservationEncoder};
use crate::buffer::{Devices, Episode, EpisodeBuffer, EpisodeStep, gae, reward_to_go};
use crate::checkpoint::{self, Checkpoint, Layout};
use crate::config::hyperparameters;
use crate::config::{ConfigError, Preset, in_range};
use crate::env::{Action, Env, Space};
use crate::error::{Error, Result};
use crate::estimate::{VTrace, vtrace};
use crate::nn::{
    Activation, FusedAdam, Mlp, MlpConfig, Policy, clip_grad_norm, first_non_finite, to_vec,
};
pub use crate::nn::{CategoricalPolicy, GaussianPolicy, gaussian_entropy, gaussian_log_prob};
use crate::state::TrainingState;

/// The return each log-probability is weighted by.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReturnKind {
    /// The whole (undiscounted-by-position) episode return `Σ_j γ^j r_j` for every step.
    Episode,
    /// The reward-to-go `Σ_{j≥k} γ^{j−k} r_j`.
    #[default]
    RewardToGo,
}

hyperparameters! {
    /// REINFORCE hyperparameters.
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    pub struct ReinforceConfig {
        /// Seed of initialisation and action sampling.
        seed: u64 = 0,
        /// Adam step size of the policy.
        learning_rate: f64 = 1e-3 => [positive],
        /// Adam step size of the value net.
        value_learning_rate: f64 = 1e-3 => [positive],
        /// Gradient steps of the value regression per update (Spinning Up's `train_v_iters`).
        value_steps: usize = 1 => [count],
        /// Discount γ.
        gamma: f64 = 0.99 => [in_range(0.0, 1.0)],
        /// Episodes per update (N).
        episodes_per_update: usize = 8 => [count],
        /// Which return weights the log-probabilities.
        returns: ReturnKind = ReturnKind::RewardToGo,
        /// Subtract a learned state-value baseline.
        baseline: bool = true,
        /// Use GAE(λ) advantages from the value net (implies a value net).
        gae_lambda: Option<f64> = None,
        /// Standardise the weights over each batch.
        normalize_advantages: bool = true,
        /// Entropy bonus coefficient β.
        entropy_coef: f64 = 0.0 => [in_range(0.0, f64::INFINITY)],
        /// Global gradient-norm clip of the policy update (0 disables it).
        max_grad_norm: f64 = 0.0 => [in_range(0.0, f64::INFINITY)],
        /// Hidden widths of the policy.
        policy_arch: Vec<usize> = vec![64, 64] => [widths],
        /// Hidden widths of the value net.
        value_arch: Vec<usize> = vec![64, 64] => [widths],
        /// Hidden nonlinearity.
        activation: Activation = Activation::Tanh,
        /// Initial log standard deviation of the Gaussian policy.
        log_std_init: f64 = 0.0,
        /// Lower clamp of log σ.
        log_std_min: f64 = -5.0,
        /// Upper clamp of log σ.
        log_std_max: f64 = 2.0,
        /// Actor–learner lag: the policy that acts is the one of this many updates ago, as with
        /// IMPALA's actors running a stale copy (0: on-policy).
        policy_lag: usize = 0 => [in_range(0.0, 1024.0)],
        /// How the learner corrects for a stale actor.
        off_policy_correction: OffPolicyCorrection = OffPolicyCorrection::None,
        /// V-trace's truncation ρ̄ of the importance weights in the advantage and TD error.
        vtrace_rho_bar: f64 = 1.0 => [positive],
        /// V-trace's truncation c̄ of the traces.
        vtrace_c_bar: f64 = 1.0 => [positive],
    }
}

/// The learner's correction for data from an older policy ([`ReinforceConfig::policy_lag`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OffPolicyCorrection {
    /// None: the stale data is used as if on-policy.
    #[default]
    None,
    /// IMPALA's V-trace ([`crate::estimate::vtrace`]): the value net regresses the V-trace
    /// targets `v_s` and the policy gradient is weighted by `ρ_s (r_s + γ v_{s+1} − V(x_s))`.
    Vtrace,
}

impl ReinforceConfig {
    /// The `[agent]` table of the embedded preset `reinforce-<env>`.
    pub fn from_preset(env: &str) -> Result<Self> {
        Ok(Preset::embedded(Reinforce::ID, env)?.agent_config()?)
    }

    /// Checks value ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_fields()?;
        if let Some(l) = self.gae_lambda {
            in_range("gae_lambda", l, 0.0, 1.0)?;
        }
        if self.log_std_min >= self.log_std_max {
            return Err(ConfigError::Invalid {
                field: "log_std_min".into(),
                message: "must be below log_std_max".into(),
            });
        }
        in_range(
            "log_std_init",
            self.log_std_init,
            self.log_std_min,
            self.log_std_max,
        )?;
        if self.off_policy_correction == OffPolicyCorrection::Vtrace
            && (!self.baseline || self.gae_lambda.is_some())
        {
            return Err(ConfigError::Invalid {
                field: "off_policy_correction".into(),
                message: "V-trace needs the value net (baseline = true) and replaces GAE \
                          (gae_lambda unset)"
                    .into(),
            });
        }
        Ok(())
    }

    fn uses_value(&self) -> bool {
        self.baseline || self.gae_lambda.is_some()
    }
}

/// The networks a REINFORCE checkpoint holds.
#[derive(Module, Debug)]
pub struct ReinforceNetworks {
    /// The policy.
    pub policy: Policy,
    /// The state-value baseline, if used.
    pub value: Option<Mlp>,
}

/// A frozen copy of a REINFORCE policy that samples actions with their log-probabilities: what
/// an actor thread runs.
#[derive(Clone, Debug)]
pub struct ActorPolicy {
    policy: Policy,
    encoder: ObservationEncoder,
    devices: Devices,
    clamp: (f64, f64),
    action_space: Space,
}

impl ActorPolicy {
    /// A sampled action for `observation`: the unclipped sample (what the learner trains on),
    /// its log-probability, and the action sent to the env (clipped to the bounds).
    pub fn sample(
        &self,
        observation: &[f32],
        rng: &mut impl rand::Rng,
    ) -> Result<(Vec<f32>, f64, Action)> {
        let x = self.encoder.encode_one(observation)?;
        let x = self.devices.tensor(&x, self.encoder.dim(), false);
        let (sample, log_prob) = self.policy.sample_with_log_prob(x, self.clamp, rng);
        let action = self.action_space.clip(&sample);
        Ok((sample, log_prob, action))
    }
}

/// A REINFORCE agent.
pub struct Reinforce {
    config: ReinforceConfig,
    info: AgentInfo,
    encoder: ObservationEncoder,
    devices: Devices,
    policy: Policy,
    value: Option<Mlp>,
    acting: Policy,
    acting_value: Option<Mlp>,
    policy_optimizer: ModuleOptimizer,
    value_optimizer: ModuleOptimizer,
    buffer: EpisodeBuffer,
    /// The unclipped sample of the last `explore` and its log-probability under the policy
    /// that acted, stored by the next `observe`.
    pending: Option<(Vec<f32>, f64)>,
    /// The `policy_lag` policies before the current one, oldest first; the oldest acts.
    stale: VecDeque<Policy>,
    rng: Xoshiro256PlusPlus,
}

impl Reinforce {
    /// Algorithm id.
    pub const ID: &'static str = "reinforce";
    /// Loss names reported to the metrics.
    pub const LOSSES: [&'static str; 3] = ["policy", "value", "entropy"];

    /// A fresh agent for `env` (Gaussian policy for Box actions, categorical for Discrete).
    pub fn new(config: ReinforceConfig, env: &dyn Env, device: &Device) -> Result<Self> {
        let info = AgentInfo::new(Self::ID, env, config.seed)?;
        Self::build(config, info, device, None)
    }

    fn init_networks(
        config: &ReinforceConfig,
        input: usize,
        action_space: &Space,
        device: &Device,
    ) -> ReinforceNetworks {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.seed);
        let policy = Policy::init(
            input,
            &config.policy_arch,
            config.activation,
            action_space,
            config.log_std_init,
            &mut rng,
            device,
        );
        let value = config.uses_value().then(|| {
            MlpConfig::new(input, &config.value_arch, 1, config.activation).init(&mut rng, device)
        });
        ReinforceNetworks { policy, value }
    }

    fn build(
        config: ReinforceConfig,
        info: AgentInfo,
        device: &Device,
        networks: Option<ReinforceNetworks>,
    ) -> Result<Self> {
        config.validate()?;
        Policy::check_action_space(Self::ID, &info.action_space)?;
        let encoder = ObservationEncoder::new(&info.observation_space);
        let devices = Devices::new(device);
        let networks = match networks {
            Some(n) => n,
            None => Self::init_networks(
                &config,
                encoder.dim(),
                &info.action_space,
                &devices.autodiff,
            ),
        };
        Ok(Self {
            acting: networks.policy.valid(),
            acting_value: networks.value.as_ref().map(|v| v.valid()),
            policy: networks.policy,
            value: networks.value,
            policy_optimizer: FusedAdam::new(1e-8).init(),
            value_optimizer: FusedAdam::new(1e-8).init(),
            buffer: EpisodeBuffer::new(),
            pending: None,
            stale: VecDeque::new(),
            rng: Xoshiro256PlusPlus::seed_from_u64(config.seed.wrapping_add(1)),
            config,
            info,
            encoder,
            devices,
        })
    }

    /// The config.
    pub fn config(&self) -> &ReinforceConfig {
        &self.config
    }

    /// The current log σ of a Gaussian policy (clamped as used).
    pub fn log_std(&self) -> Option<Vec<f32>> {
        self.acting
            .log_std((self.config.log_std_min, self.config.log_std_max))
    }

    /// The policy's output for one observation: the Gaussian mean, or the action
    /// probabilities.
    pub fn distribution(&self, observation: &[f32]) -> Result<Vec<f32>> {
        let x = self.encoder.encode_one(observation)?;
        let x = self.devices.tensor(&x, self.encoder.dim(), false);
        Ok(to_vec(self.acting.output(x)))
    }

    /// The value baseline's estimate for one observation, if there is one.
    pub fn state_value(&self, observation: &[f32]) -> Result<Option<f32>> {
        let Some(v) = &self.acting_value else {
            return Ok(None);
        };
        let x = self.encoder.encode_one(observation)?;
        let x = self.devices.tensor(&x, self.encoder.dim(), false);
        Ok(Some(to_vec(v.forward(x))[0]))
    }

    fn clip_to_space(&self, action: &[f32]) -> Action {
        self.info.action_space.clip(action)
    }

    /// A sampled (unclipped) or modal action as a flat vector.
    fn sample(&mut self, observation: &[f32], deterministic: bool) -> Result<Vec<f32>> {
        let out = self.distribution(observation)?;
        let log_std = self.log_std();
        Ok(self
            .acting
            .choose(out, log_std.as_deref(), deterministic, &mut self.rng))
    }

    /// The per-step weights `A_ki` (and the value targets `G_ki`) of a batch of episodes.
    pub fn weights(&self, episodes: &[Episode]) -> Result<(Vec<f64>, Vec<f64>)> {
        let gamma = self.config.gamma;
        let (mut weights, mut targets) = (Vec::new(), Vec::new());
        // V-trace's importance weights ρ_s multiply the advantages after the standardisation:
        // standardising ρ_s (q_s − V) would subtract its mean from steps whose ρ is near 0,
        // pushing down actions the current policy has already left.
        let mut rhos: Vec<f64> = Vec::new();
        for ep in episodes {
            let rewards = ep.rewards();
            let values: Option<Vec<f64>> = match self.acting_value {
                Some(_) => Some(
                    ep.steps
                        .iter()
                        .map(|s| {
                            self.state_value(&s.observation)
                                .map(|v| v.unwrap_or(0.0) as f64)
                        })
                        .collect::<Result<_>>()?,
                ),
                None => None,
            };
            let bootstrap = if ep.terminated {
                0.0
            } else {
                self.state_value(&ep.final_observation)?.unwrap_or(0.0) as f64
            };
            let rtg = reward_to_go(&rewards, gamma, bootstrap);
            if let (OffPolicyCorrection::Vtrace, Some(v)) =
                (self.config.off_policy_correction, &values)
            {
                let vt = self.vtrace(ep, v, bootstrap)?;
                weights.extend(vt.q_estimates.iter().zip(v).map(|(q, v)| q - v));
                rhos.extend(vt.rhos);
                targets.extend(vt.targets);
                continue;
            }
            let w: Vec<f64> = match (self.config.gae_lambda, &values) {
                (Some(lambda), Some(v)) => gae(&rewards, v, bootstrap, gamma, lambda),
                _ => {
                    let g: Vec<f64> = match self.config.returns {
                        ReturnKind::RewardToGo => rtg.clone(),
                        ReturnKind::Episode => vec![rtg[0]; rtg.len()],
                    };
                    match (&values, self.config.baseline) {
                        (Some(v), true) => g.iter().zip(v).map(|(g, v)| g - v).collect(),
                        _ => g,
                    }
                }
            };
            rhos.extend(std::iter::repeat_n(1.0, w.len()));
            weights.extend(w);
            targets.extend(rtg);
        }
        if self.config.normalize_advantages && weights.len() > 1 {
            let n = weights.len() as f64;
            let mean = weights.iter().sum::<f64>() / n;
            let std = (weights.iter().map(|w| (w - mean).powi(2)).sum::<f64>() / n).sqrt();
            weights
                .iter_mut()
                .for_each(|w| *w = (*w - mean) / (std + 1e-8));
        }
        for (w, rho) in weights.iter_mut().zip(&rhos) {
            *w *= rho;
        }
        Ok((weights, targets))
    }

    /// A copy of the current policy for an actor on another thread
    /// ([`crate::train::actor_learner`]).
    pub fn actor(&self) -> ActorPolicy {
        ActorPolicy {
            policy: self.acting.clone(),
            encoder: self.encoder.clone(),
            devices: self.devices.clone(),
            clamp: (self.config.log_std_min, self.config.log_std_max),
            action_space: self.info.action_space.clone(),
        }
    }

    /// One learner update from episodes collected elsewhere (by actors running older copies
    /// of the policy, whose log-probabilities the steps carry); counts their env steps.
    pub fn learn_from(&mut self, episodes: &[Episode]) -> Result<Vec<Loss>> {
        self.info.steps += episodes.iter().map(|e| e.steps.len() as u64).sum::<u64>();
        self.update(episodes)
    }

    /// `log π(u|x) − log μ(u|x)` of each step of `episodes` under the policy that acts now,
    /// from the log-probabilities the actors recorded (0 for steps without one): how stale
    /// the data is, before V-trace truncates the ratios.
    pub fn log_importance_ratios(&self, episodes: &[Episode]) -> Result<Vec<f64>> {
        let mut all = Vec::new();
        for ep in episodes {
            all.extend(self.log_ratios(ep)?);
        }
        Ok(all)
    }

    fn log_ratios(&self, ep: &Episode) -> Result<Vec<f64>> {
        let t = ep.steps.len();
        let d = self.encoder.dim();
        let mut obs = Vec::with_capacity(t * d);
        let mut actions = Vec::new();
        for s in &ep.steps {
            obs.extend(self.encoder.encode_one(&s.observation)?);
            actions.extend_from_slice(&s.action);
        }
        let x = Tensor::<2>::from_data(TensorData::new(obs, [t, d]), &self.devices.plain);
        let clamp = (self.config.log_std_min, self.config.log_std_max);
        let (log_pi, _) = self
            .acting
            .log_prob_and_entropy(x, &actions, clamp, &self.devices.plain);
        Ok(to_vec(log_pi)
            .iter()
            .zip(&ep.steps)
            .map(|(&lp, s)| s.behaviour_log_prob.map_or(0.0, |mu| lp as f64 - mu))
            .collect())
    }

    /// V-trace targets and advantages of one episode for the current policy, from the
    /// log-probabilities its actor recorded (on-policy steps count as ratio 1).
    fn vtrace(&self, ep: &Episode, values: &[f64], bootstrap: f64) -> Result<VTrace> {
        let t = ep.steps.len();
        let log_ratios = self.log_ratios(ep)?;
        let gamma = self.config.gamma;
        let mut discounts = vec![gamma; t];
        if ep.terminated {
            discounts[t - 1] = 0.0;
        }
        Ok(vtrace(
            &ep.rewards(),
            values,
            bootstrap,
            &discounts,
            &log_ratios,
            self.config.vtrace_rho_bar,
            self.config.vtrace_c_bar,
        ))
    }

    /// One update from N finished episodes; returns the losses.
    pub fn update(&mut self, episodes: &[Episode]) -> Result<Vec<Loss>> {
        let (weights, targets) = self.weights(episodes)?;
        let steps: Vec<&EpisodeStep> = episodes.iter().flat_map(|e| &e.steps).collect();
        let t = steps.len();
        let d = self.encoder.dim();
        let mut obs = Vec::with_capacity(t * d);
        let mut actions = Vec::new();
        for s in &steps {
            obs.extend(self.encoder.encode_one(&s.observation)?);
            actions.extend_from_slice(&s.action);
        }
        let x =
            Tensor::<2>::from_data(TensorData::new(obs.clone(), [t, d]), &self.devices.autodiff);
        let clamp = (self.config.log_std_min, self.config.log_std_max);
        let (log_prob, entropy) =
            self.policy
                .log_prob_and_entropy(x, &actions, clamp, &self.devices.autodiff);
        let w = Tensor::<2>::from_data(
            TensorData::new(
                weights.iter().map(|&w| w as f32).collect::<Vec<_>>(),
                [t, 1],
            ),
            &self.devices.autodiff,
        );
        // −(1/N) Σ_i Σ_k log π(u_ki|x_ki) A_ki − β H
        let n = episodes.len() as f64;
        let pg = (log_prob * w).sum().div_scalar(n).neg();
        let loss = pg.clone() - entropy.clone().mul_scalar(self.config.entropy_coef);
        let mut losses = vec![
            ("policy", pg.into_scalar::<f32>() as f64),
            ("entropy", entropy.into_scalar::<f32>() as f64),
        ];
        let mut grads = GradientsParams::from_grads(loss.backward(), &self.policy);
        if self.config.max_grad_norm > 0.0 {
            grads = clip_grad_norm(&self.policy, grads, self.config.max_grad_norm);
        }
        let policy = std::mem::replace(&mut self.policy, self.acting.clone());
        self.policy = self
            .policy_optimizer
            .step(self.config.learning_rate, policy, grads);
        if self.config.policy_lag > 0 {
            self.stale.push_back(self.acting.clone());
            if self.stale.len() > self.config.policy_lag {
                self.stale.pop_front();
            }
        }
        self.acting = self.policy.valid();

        if let Some(mut value) = self.value.take() {
            let x = Tensor::<2>::from_data(TensorData::new(obs, [t, d]), &self.devices.autodiff);
            let g = Tensor::<2>::from_data(
                TensorData::new(
                    targets.iter().map(|&g| g as f32).collect::<Vec<_>>(),
                    [t, 1],
                ),
                &self.devices.autodiff,
            );
            let mut last = 0.0;
            for _ in 0..self.config.value_steps {
                let value_loss = (value.forward(x.clone()) - g.clone()).powi_scalar(2).mean();
                last = value_loss.clone().into_scalar::<f32>() as f64;
                let grads = GradientsParams::from_grads(value_loss.backward(), &value);
                value = self
                    .value_optimizer
                    .step(self.config.value_learning_rate, value, grads);
            }
            losses.push(("value", last));
            self.acting_value = Some(value.valid());
            self.value = Some(value);
        }
        Ok(losses)
    }

    fn networks(&self) -> ReinforceNetworks {
        ReinforceNetworks {
            policy: self.policy.clone(),
            value: self.value.clone(),
        }
    }

    /// Rebuilds a saved agent.
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        let ckpt = Checkpoint::read(path)?;
        let (info, config): (AgentInfo, ReinforceConfig) = AgentInfo::read(&ckpt, Self::ID)?;
        config.validate()?;
        let autodiff = device.clone().inner().autodiff();
        let input = ObservationEncoder::new(&info.observation_space).dim();
        let skeleton = Self::init_networks(&config, input, &info.action_space, &autodiff);
        let networks = ckpt.load_into(skeleton)?;
        Self::build(config, info, device, Some(networks))
    }
}

impl Agent for Reinforce {
    fn info(&self) -> &AgentInfo {
        &self.info
    }

    fn act(&mut self, observation: &[f32], deterministic: bool) -> Result<Action> {
        let a = self.sample(observation, deterministic)?;
        Ok(self.clip_to_space(&a))
    }

    fn inspect(&mut self, observation: &[f32]) -> Result<ActInfo> {
        let mode = self.sample(observation, true)?;
        let action = self.clip_to_space(&mode).to_vec();
        Ok(ActInfo {
            action,
            q_values: None,
            mean: match self.acting {
                Policy::Gaussian(_) => Some(mode),
                Policy::Categorical(_) => None,
            },
        })
    }

    fn explore(&mut self, observation: &[f32]) -> Result<Action> {
        // The (possibly stale) actor samples; the unclipped sample and its log-probability go
        // to the buffer in `observe`.
        let actor = self.stale.front().unwrap_or(&self.acting);
        let x = self.encoder.encode_one(observation)?;
        let x = self.devices.tensor(&x, self.encoder.dim(), false);
        let clamp = (self.config.log_std_min, self.config.log_std_max);
        let (a, log_prob) = actor.sample_with_log_prob(x, clamp, &mut self.rng);
        self.pending = Some((a.clone(), log_prob));
        Ok(self.clip_to_space(&a))
    }

    fn observe(&mut self, e: &Experience<'_>) -> Result<Vec<Loss>> {
        self.info.action_space.validate(e.action)?;
        let (action, log_prob) = match self.pending.take() {
            Some((a, lp)) => (a, Some(lp)),
            None => (e.action.to_vec(), None),
        };
        self.buffer.push(EpisodeStep {
            observation: e.observation.to_vec(),
            action,
            reward: e.reward,
            behaviour_log_prob: log_prob.filter(|_| self.config.policy_lag > 0),
        });
        self.info.steps += 1;
        if e.terminated || e.truncated {
            self.buffer
                .end_episode(e.terminated, e.next_observation.to_vec());
            if self.buffer.episodes().len() >= self.config.episodes_per_update {
                let episodes = self.buffer.drain();
                return self.update(&episodes);
            }
        }
        Ok(Vec::new())
    }

    fn loss_names(&self) -> Vec<&'static str> {
        Self::LOSSES.to_vec()
    }

    fn write_checkpoint(&self, path: &Path, layout: Layout) -> Result<()> {
        let metadata = self.info.metadata(&self.config);
        Ok(checkpoint::write(
            &self.networks(),
            &metadata,
            path,
            layout,
        )?)
    }

    fn non_finite_parameter(&self) -> Option<String> {
        first_non_finite(&self.networks())
    }
    fn save_training_state(&self, state: &mut TrainingState) -> Result<()> {
        state.put_value("agent.steps", &self.info.steps);
        state.put_value("agent.rng", &self.rng);
        state.put_value("agent.pending", &self.pending);
        // On-policy: at most one batch of episodes, small enough for JSON.
        state.put_value("agent.episodes", &self.buffer);
        state.put_value("agent.stale", &self.stale.len());
        for (i, p) in self.stale.iter().enumerate() {
            state.put_module(&format!("stale_policy.{i}"), p)?;
        }
        state.put_module("policy", &self.policy)?;
        state.put_optimizer("policy_optimizer", &self.policy_optimizer)?;
        if let Some(value) = &self.value {
            state.put_module("value", value)?;
            state.put_optimizer("value_optimizer", &self.value_optimizer)?;
        }
        Ok(())
    }

    fn load_training_state(&mut self, state: &TrainingState) -> Result<()> {
        self.info.steps = state.value("agent.steps")?;
        self.rng = state.value("agent.rng")?;
        self.pending = state.value("agent.pending")?;
        self.buffer = state.value("agent.episodes")?;
        let obs_dim = self.info.observation_space.flat_dim();
        self.buffer
            .check(obs_dim, &self.info.action_space)
            .map_err(|e| Error::Resume(format!("the saved episodes: {e}")))?;
        let stale: usize = state.value("agent.stale")?;
        self.stale = (0..stale)
            .map(|i| state.module(&format!("stale_policy.{i}"), self.acting.clone()))
            .collect::<Result<_>>()?;
        self.policy = state.module("policy", self.policy.clone())?;
        self.policy_optimizer =
            state.optimizer("policy_optimizer", self.policy_optimizer.clone())?;
        if let Some(value) = self.value.take() {
            self.value = Some(state.module("value", value)?);
            self.value_optimizer =
                state.optimizer("value_optimizer", self.value_optimizer.clone())?;
        }
        self.acting = self.policy.valid();
        self.acting_value = self.value.as_ref().map(Module::valid);
        Ok(())
    }
}
