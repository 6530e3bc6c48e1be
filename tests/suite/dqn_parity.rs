//! DQN's update against Stable-Baselines3's, from the same weights on the same minibatches
//! (issue #21).
//!
//! `tests/fixtures/dqn-sb3-CartPole-v1.safetensors` was written by `tests/peers/dqn_sb3.py`
//! (`dump --start-trained --steps 128 --pool 2048`, then `fixture`): SB3 2.9.2's `DQN.train` with the zoo
//! CartPole-v1 preset, started from the q_net of an SB3 zoo run after 20k env steps (so the TD
//! errors are large, the Huber loss is in its linear part and the gradient clip is active on
//! some steps), with a fresh Adam, on 128 minibatches drawn from 2048 transitions of that run's
//! replay buffer —
//! one training round, the target network being the start weights. It holds the start
//! weights, the batches, SB3's loss and gradient norms (before and after `clip_grad_norm_`) at
//! every step and SB3's weights after the 128 steps.
//!
//! cinder runs the same round through [`Dqn::train_batches`] and, for the per-step quantities
//! Dqn does not expose, through a reference step built from the same library functions
//! (`td_target`, `td_loss`, `clip_grad_norm`, `FusedAdam`) whose weights must equal Dqn's.
//!
//! `matches_sb3_dump_for_1000_steps` (ignored: it needs a dump made with Python) compares a
//! whole 1,000-step dump from SB3's initial weights — Q-values, targets, losses, gradient norms,
//! Adam moments and weights after steps 1, 10, 128 and 1000, with the target copied between
//! training rounds as in a run — and names the first step and quantity that differ:
//!
//! ```sh
//! python tests/peers/dqn_sb3.py dump /tmp/sb3-dump
//! SB3_DQN_DUMP=/tmp/sb3-dump cargo test --release --test suite dqn_parity -- --ignored --nocapture
//! ```
//!
//! That comparison found the one difference in the update: Adam's second moment, 1.3e-5 too
//! small because `1 − β₂` was formed in f32 (as Burn's Adam does); it grew to a 9% weight
//! difference by step 1000. `FusedAdam` now rounds as PyTorch does and the whole dump agrees to
//! within 1e-4 (the largest difference, 3.6e-5, is in a gradient norm; SB3's own float32 and
//! float64 runs differ by as much). The fixture round below starts from trained weights, where
//! that Adam difference stays below float tolerance, so `tests/suite/nn.rs` pins PyTorch's Adam
//! arithmetic separately (`fused_adam_takes_pytorchs_adam_steps`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use burn::module::Param;
use burn::nn::LinearConfig;
use burn::optim::{GradientsParams, Optimizer};
use burn::tensor::{Device, Tensor, TensorData};
use cinder::agent::dqn::{TdLoss, next_state_value, td_loss, td_target};
use cinder::agent::{Agent, Dqn, DqnConfig, Experience};
use cinder::buffer::{ReplayBatch, int_column};
use cinder::config::Backend;
use cinder::env::make;
use cinder::nn::{Activation, FusedAdam, FusedAdamState, Mlp, clip_grad_norm, to_vec};
use safetensors::{Dtype, SafeTensors};

const FIXTURE: &str = "tests/fixtures/dqn-sb3-CartPole-v1.safetensors";

/// The tensors of a safetensors file, as `f64` on the host.
struct Tensors(HashMap<String, (Vec<usize>, Vec<f64>)>);

impl Tensors {
    fn read(path: &Path) -> Self {
        let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let st = SafeTensors::deserialize(&bytes).expect("a safetensors file");
        let mut map = HashMap::new();
        for (name, view) in st.tensors() {
            let data = view.data();
            let values: Vec<f64> = match view.dtype() {
                Dtype::F32 => data
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64)
                    .collect(),
                Dtype::F64 => data
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
                    .collect(),
                Dtype::I32 => data
                    .chunks_exact(4)
                    .map(|c| i32::from_le_bytes(c.try_into().unwrap()) as f64)
                    .collect(),
                Dtype::I64 => data
                    .chunks_exact(8)
                    .map(|c| i64::from_le_bytes(c.try_into().unwrap()) as f64)
                    .collect(),
                other => panic!("{name}: unexpected dtype {other:?}"),
            };
            map.insert(name, (view.shape().to_vec(), values));
        }
        Self(map)
    }

    fn has(&self, name: &str) -> bool {
        self.0.contains_key(name)
    }

    fn get(&self, name: &str) -> &(Vec<usize>, Vec<f64>) {
        self.0
            .get(name)
            .unwrap_or_else(|| panic!("no tensor `{name}`"))
    }

    fn f32s(&self, name: &str) -> Vec<f32> {
        self.get(name).1.iter().map(|&v| v as f32).collect()
    }

    fn f64s(&self, name: &str) -> Vec<f64> {
        self.get(name).1.clone()
    }

    /// The Q-network stored under `prefix` (`{prefix}q_net.layers.{i}.weight` as `[in, out]`).
    fn mlp(&self, prefix: &str, device: &Device) -> Mlp {
        let mut layers = Vec::new();
        for i in 0.. {
            let w = format!("{prefix}q_net.layers.{i}.weight");
            if !self.has(&w) {
                break;
            }
            let (d_in, d_out) = (self.get(&w).0[0], self.get(&w).0[1]);
            let b = format!("{prefix}q_net.layers.{i}.bias");
            let mut layer = LinearConfig::new(d_in, d_out).init(device);
            layer.weight = Param::from_tensor(Tensor::from_data(
                TensorData::new(self.f32s(&w), [d_in, d_out]),
                device,
            ));
            layer.bias = Some(Param::from_tensor(Tensor::from_data(
                TensorData::new(self.f32s(&b), [d_out]),
                device,
            )));
            layers.push(layer);
        }
        assert!(!layers.is_empty(), "no q_net under `{prefix}`");
        Mlp {
            layers,
            norms: Vec::new(),
            activation: Activation::Relu,
        }
    }

    /// Minibatches `range` of the batch tensors `{prefix}{obs,actions,...}` (`[steps, rows, ..]`).
    fn batches(&self, prefix: &str, range: std::ops::Range<usize>) -> Vec<ReplayBatch> {
        let rows = self.get(&format!("{prefix}rewards")).0[1];
        let obs_dim = self.get(&format!("{prefix}obs")).0[2];
        let slice = |field: &str, width: usize, k: usize| -> Vec<f32> {
            let all = &self.get(&format!("{prefix}{field}")).1;
            all[k * rows * width..(k + 1) * rows * width]
                .iter()
                .map(|&v| v as f32)
                .collect()
        };
        range
            .map(|k| ReplayBatch {
                size: rows,
                observations: slice("obs", obs_dim, k),
                actions: slice("actions", 1, k),
                rewards: slice("rewards", 1, k),
                next_observations: slice("next_obs", obs_dim, k),
                terminated: slice("terminated", 1, k),
            })
            .collect()
    }

    /// The fixture's minibatches: rows `batch.index` (`[steps, rows]`) of the transitions
    /// `pool.{obs,actions,...}`.
    fn pooled_batches(&self) -> Vec<ReplayBatch> {
        let (shape, index) = self.get("batch.index");
        let (steps, rows) = (shape[0], shape[1]);
        let obs_dim = self.get("pool.obs").0[1];
        let field = |name: &str| &self.get(&format!("pool.{name}")).1;
        let gather = |name: &str, width: usize, k: usize| -> Vec<f32> {
            index[k * rows..(k + 1) * rows]
                .iter()
                .flat_map(|&i| {
                    let i = i as usize;
                    field(name)[i * width..(i + 1) * width]
                        .iter()
                        .map(|&v| v as f32)
                })
                .collect()
        };
        (0..steps)
            .map(|k| ReplayBatch {
                size: rows,
                observations: gather("obs", obs_dim, k),
                actions: gather("actions", 1, k),
                rewards: gather("rewards", 1, k),
                next_observations: gather("next_obs", obs_dim, k),
                terminated: gather("terminated", 1, k),
            })
            .collect()
    }
}

/// `(name, values)` of every parameter, `q_net.layers.{i}.{weight,bias}`, weights `[in, out]`.
fn named_params(net: &Mlp) -> Vec<(String, Vec<f32>)> {
    let mut out = Vec::new();
    for (i, layer) in net.layers.iter().enumerate() {
        out.push((
            format!("q_net.layers.{i}.weight"),
            to_vec(layer.weight.val()),
        ));
        let bias = layer.bias.as_ref().expect("linear layers have biases");
        out.push((format!("q_net.layers.{i}.bias"), to_vec(bias.val())));
    }
    out
}

/// `max |a − b| / max |b|`: the largest difference relative to the reference's scale.
fn rel_err(a: &[f32], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "lengths differ");
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-30);
    let diff = a
        .iter()
        .zip(b)
        .fold(0.0f64, |m, (&x, &y)| m.max((x as f64 - y).abs()));
    diff / scale
}

fn rel_scalar(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-30)
}

/// What one gradient step saw and did.
struct StepRecord {
    /// `Q_θ(x, u)` of the batch before the step.
    q: Vec<f32>,
    /// The TD targets `y`.
    target: Vec<f32>,
    loss: f64,
    grad_norm: f64,
    grad_norm_clipped: f64,
}

/// cinder's DQN gradient step written out from the library's pieces, keeping what the agent
/// does not expose: Q-values, targets, gradient norms and Adam's moments.
struct Reference {
    config: DqnConfig,
    /// The online weights, on the host.
    params: Vec<(String, Vec<usize>, Vec<f32>)>,
    /// Adam's state per parameter (flattened: the update is elementwise).
    adam: Vec<Option<FusedAdamState<1>>>,
    target: Mlp,
    device: Device,
}

impl Reference {
    fn new(config: DqnConfig, start: &Mlp, device: &Device) -> Self {
        let params: Vec<_> = named_params(start)
            .into_iter()
            .zip(start.layers.iter().flat_map(|l| {
                let w = l.weight.dims().to_vec();
                let b = vec![w[1]];
                [w, b]
            }))
            .map(|((name, values), shape)| (name, shape, values))
            .collect();
        let mut r = Self {
            config,
            adam: vec![None; params.len()],
            params,
            target: start.clone(),
            device: device.clone(),
        };
        r.update_target();
        r
    }

    fn net(&self, device: &Device) -> Mlp {
        let mut layers = Vec::new();
        for pair in self.params.chunks(2) {
            let (w, b) = (&pair[0], &pair[1]);
            let mut layer = LinearConfig::new(w.1[0], w.1[1]).init(device);
            layer.weight = Param::from_tensor(Tensor::from_data(
                TensorData::new(w.2.clone(), [w.1[0], w.1[1]]),
                device,
            ));
            layer.bias = Some(Param::from_tensor(Tensor::from_data(
                TensorData::new(b.2.clone(), [b.1[0]]),
                device,
            )));
            layers.push(layer);
        }
        Mlp {
            layers,
            norms: Vec::new(),
            activation: Activation::Relu,
        }
    }

    fn update_target(&mut self) {
        self.target = self.net(&self.device);
    }

    fn grads(net: &Mlp, grads: &GradientsParams) -> Vec<Vec<f32>> {
        let mut out = Vec::new();
        for layer in &net.layers {
            out.push(to_vec(
                grads.get::<2>(layer.weight.id).expect("weight grad"),
            ));
            let bias = layer.bias.as_ref().unwrap();
            out.push(to_vec(grads.get::<1>(bias.id).expect("bias grad")));
        }
        out
    }

    fn norm(grads: &[Vec<f32>]) -> f64 {
        grads
            .iter()
            .flatten()
            .map(|&g| (g as f64).powi(2))
            .sum::<f64>()
            .sqrt()
    }

    fn step(&mut self, batch: &ReplayBatch, huber_delta: f32) -> StepRecord {
        let ad = self.device.clone().autodiff();
        let net = self.net(&ad);
        let obs_dim = net.input_dim();
        let rows = batch.size;
        let host = |v: &[f32], cols: usize, d: &Device| {
            Tensor::<2>::from_data(TensorData::new(v.to_vec(), [rows, cols]), d)
        };
        let next_value = next_state_value(
            self.target
                .forward(host(&batch.next_observations, obs_dim, &self.device)),
            None,
        );
        let y = td_target(
            host(&batch.rewards, 1, &self.device),
            host(&batch.terminated, 1, &self.device),
            next_value,
            self.config.gamma,
        );
        let actions = int_column(batch.actions.iter().map(|&a| a as i64).collect(), &ad);
        let q = net
            .forward(host(&batch.observations, obs_dim, &ad))
            .gather(1, actions);
        let error = q.clone() - y.clone().autodiff();
        let loss = if huber_delta == 1.0 {
            td_loss(error, self.config.loss)
        } else {
            // A negative control: Huber with another δ, δ² · huber₁(e / δ).
            td_loss(error.div_scalar(huber_delta), TdLoss::Huber)
                .mul_scalar(huber_delta * huber_delta)
        };
        let loss_value = loss.clone().into_scalar::<f32>() as f64;
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        let raw = Self::grads(&net, &grads);
        let grads = if self.config.max_grad_norm > 0.0 {
            clip_grad_norm(&net, grads, self.config.max_grad_norm)
        } else {
            grads
        };
        let clipped = Self::grads(&net, &grads);
        let adam = FusedAdam::new(self.config.adam_epsilon as f32);
        for ((param, g), state) in self.params.iter_mut().zip(&clipped).zip(&mut self.adam) {
            let n = param.2.len();
            let theta = Tensor::<1>::from_data(TensorData::new(param.2.clone(), [n]), &self.device);
            let grad = Tensor::<1>::from_data(TensorData::new(g.clone(), [n]), &self.device);
            let (theta, s) = adam.step(self.config.learning_rate, theta, grad, state.take());
            param.2 = to_vec(theta);
            *state = s;
        }
        StepRecord {
            q: to_vec(q),
            target: to_vec(y),
            loss: loss_value,
            grad_norm: Self::norm(&raw),
            grad_norm_clipped: Self::norm(&clipped),
        }
    }

    fn moments(&self) -> Vec<(String, Vec<f32>, Vec<f32>)> {
        self.params
            .iter()
            .zip(&self.adam)
            .map(|(p, s)| {
                let s = s.as_ref().expect("a step was taken");
                (p.0.clone(), s.moment_1.clone(), s.moment_2.clone())
            })
            .collect()
    }
}

fn preset() -> DqnConfig {
    DqnConfig::from_preset("CartPole-v1").expect("the embedded zoo preset")
}

/// Dqn from `start` with `config`, its target copied, then one round on `batches`.
fn dqn_round(config: DqnConfig, start: &Mlp, batches: &[ReplayBatch], device: &Device) -> Dqn {
    let env = make("CartPole-v1").unwrap();
    let mut agent =
        Dqn::with_q_network(config, env.as_ref(), device, start.clone()).expect("an agent");
    agent.update_target();
    agent.train_batches(batches);
    agent
}

/// The largest error of `net`'s weights against SB3's `{prefix}q_net.*`, with its name.
fn weights_err(net: &Mlp, sb3: &Tensors, prefix: &str) -> (f64, String) {
    named_params(net)
        .iter()
        .map(|(name, v)| {
            (
                rel_err(v, &sb3.get(&format!("{prefix}{name}")).1),
                name.clone(),
            )
        })
        .fold((0.0, String::new()), |a, b| if b.0 > a.0 { b } else { a })
}

fn fixture() -> (Tensors, Device, Mlp, Vec<ReplayBatch>) {
    let t = Tensors::read(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(FIXTURE));
    let device = Backend::Flex.device();
    let start = t.mlp("start.", &device.clone().autodiff());
    let batches = t.pooled_batches();
    assert_eq!(batches.len(), t.get("loss").0[0]);
    (t, device, start, batches)
}

/// Tolerances of the fixture round (128 steps, float32 on both sides). Measured differences
/// are far below them; the negative controls are far above.
const WEIGHTS_TOL: f64 = 1e-4;
const STEP_TOL: f64 = 1e-3;

#[test]
fn one_round_matches_sb3_step_by_step() {
    let (sb3, device, start, batches) = fixture();
    let config = preset();
    let mut reference = Reference::new(config.clone(), &start, &device);
    let (loss, norm, clipped) = (
        sb3.f64s("loss"),
        sb3.f64s("grad_norm"),
        sb3.f64s("grad_norm_clipped"),
    );
    let mut clipped_steps = 0;
    let mut worst = 0.0f64;
    for (k, batch) in batches.iter().enumerate() {
        let r = reference.step(batch, 1.0);
        for (what, ours, theirs) in [
            ("loss", r.loss, loss[k]),
            ("gradient norm", r.grad_norm, norm[k]),
            ("clipped gradient norm", r.grad_norm_clipped, clipped[k]),
        ] {
            let e = rel_scalar(ours, theirs);
            worst = worst.max(e);
            assert!(
                e < STEP_TOL,
                "step {}: {what} {ours} vs SB3's {theirs} (relative error {e:.2e})",
                k + 1
            );
        }
        clipped_steps += usize::from(norm[k] > config.max_grad_norm);
    }
    println!("largest relative difference of a loss or gradient norm: {worst:.2e}");
    // The fixture exercises the clip (and the loss's linear part, where the loss is large).
    assert!(clipped_steps >= 10, "only {clipped_steps} clipped steps");

    let agent = dqn_round(config, &start, &batches, &device);
    let (err, name) = weights_err(agent.q_network(), &sb3, "end.");
    println!(
        "after {} steps: largest weight difference {err:.2e} ({name})",
        batches.len()
    );
    assert!(
        err < WEIGHTS_TOL,
        "after 128 steps {name} differs from SB3's by {err:.2e}"
    );
    // The reference computes what Dqn computes.
    let ours = named_params(agent.q_network());
    for ((name, a), (_, _, b)) in ours.iter().zip(&reference.params) {
        let b: Vec<f64> = b.iter().map(|&v| v as f64).collect();
        let e = rel_err(a, &b);
        assert!(
            e < 1e-6,
            "Dqn and the reference step differ in {name} by {e:.2e}"
        );
    }
}

#[test]
fn the_fixture_tells_apart_a_changed_update() {
    let (sb3, device, start, batches) = fixture();
    let run = |config: DqnConfig| {
        let agent = dqn_round(config, &start, &batches, &device);
        weights_err(agent.q_network(), &sb3, "end.").0
    };
    for (what, config) in [
        (
            "Adam ε 1e-5 (Burn's default)",
            DqnConfig {
                adam_epsilon: 1e-5,
                ..preset()
            },
        ),
        (
            "no gradient clip",
            DqnConfig {
                max_grad_norm: 0.0,
                ..preset()
            },
        ),
        (
            "clip at 5",
            DqnConfig {
                max_grad_norm: 5.0,
                ..preset()
            },
        ),
        (
            "squared loss",
            DqnConfig {
                loss: TdLoss::Mse,
                ..preset()
            },
        ),
    ] {
        let err = run(config);
        println!("{what}: weights differ from SB3's by {err:.2e}");
        assert!(
            err > 10.0 * WEIGHTS_TOL,
            "{what}: the fixture cannot tell it apart (error {err:.2e})"
        );
    }
    // Huber with δ = 2 (the reference step, as Dqn has no δ to set).
    let mut reference = Reference::new(preset(), &start, &device);
    for batch in &batches {
        reference.step(batch, 2.0);
    }
    let err = reference
        .params
        .iter()
        .map(|(name, _, v)| rel_err(v, &sb3.get(&format!("end.{name}")).1))
        .fold(0.0, f64::max);
    println!("Huber δ = 2: weights differ from SB3's by {err:.2e}");
    assert!(
        err > 10.0 * WEIGHTS_TOL,
        "Huber δ = 2: error only {err:.2e}"
    );
}

#[test]
fn with_q_network_checks_the_architecture() {
    let (_, device, start, _) = fixture();
    let env = make("CartPole-v1").unwrap();
    let config = DqnConfig {
        net_arch: vec![64, 64],
        ..preset()
    };
    let err = Dqn::with_q_network(config, env.as_ref(), &device, start.clone())
        .err()
        .expect("a [256, 256] network under a [64, 64] config is an error");
    assert!(err.to_string().contains("net_arch"), "{err}");
    let agent = Dqn::with_q_network(preset(), env.as_ref(), &device, start.clone()).unwrap();
    // Online and target networks both start as the given weights.
    let obs = [0.01, -0.02, 0.03, 0.04];
    let q = agent.q_values(&obs).unwrap();
    assert_eq!(q, agent.target_q_values(&obs).unwrap());
    let x = Tensor::<2>::from_data(TensorData::new(obs.to_vec(), [1, 4]), &device.autodiff());
    assert_eq!(q, to_vec(start.forward(x)));
}

/// Compares a 1,000-step dump of `tests/peers/dqn_sb3.py dump` (path in `SB3_DQN_DUMP`,
/// default `/tmp/sb3-dump`) and prints the largest relative error of every quantity.
#[test]
#[ignore = "needs a dump written by tests/peers/dqn_sb3.py"]
fn matches_sb3_dump_for_1000_steps() {
    let dir = PathBuf::from(std::env::var("SB3_DQN_DUMP").unwrap_or("/tmp/sb3-dump".into()));
    let init = Tensors::read(&dir.join("init.safetensors"));
    let data = Tensors::read(&dir.join("batches.safetensors"));
    let trace = Tensors::read(&dir.join("trace.safetensors"));
    let device = Backend::Flex.device();
    let start = init.mlp("", &device.clone().autodiff());
    let steps = trace.get("loss").0[0];
    let batches = data.batches("", 0..steps);
    let rounds: Vec<usize> = trace.f64s("rounds").iter().map(|&r| r as usize).collect();
    let checkpoints: Vec<usize> = [1, 10, 128, 1000]
        .into_iter()
        .filter(|k| trace.has(&format!("step{k}.q")))
        .collect();
    let tol: f64 = std::env::var("SB3_DQN_TOL")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1e-4);

    let config = preset();
    let env = make("CartPole-v1").unwrap();
    let mut agent = Dqn::with_q_network(config.clone(), env.as_ref(), &device, start.clone())
        .expect("an agent");
    let mut reference = Reference::new(config, &start, &device);
    let (loss, norm, clipped) = (
        trace.f64s("loss"),
        trace.f64s("grad_norm"),
        trace.f64s("grad_norm_clipped"),
    );
    let mut worst: Vec<(f64, usize, String)> = Vec::new();
    let mut first_over: Option<(usize, String, f64)> = None;
    let mut note = |k: usize, what: String, e: f64| {
        if e > tol && first_over.is_none() {
            first_over = Some((k, what.clone(), e));
        }
        match worst.iter_mut().find(|w| w.2 == what) {
            Some(w) if e > w.0 => *w = (e, k, what),
            Some(_) => {}
            None => worst.push((e, k, what)),
        }
    };
    let mut k = 0;
    for &n in &rounds {
        agent.update_target();
        reference.update_target();
        // Segments of the round ending at each checkpoint; the target stays fixed across them.
        let end = k + n;
        while k < end {
            let seg_end = checkpoints
                .iter()
                .copied()
                .find(|&c| c > k && c <= end)
                .unwrap_or(end);
            agent.train_batches(&batches[k..seg_end]);
            for step in k + 1..=seg_end {
                let r = reference.step(&batches[step - 1], 1.0);
                note(step, "loss".into(), rel_scalar(r.loss, loss[step - 1]));
                note(
                    step,
                    "gradient norm".into(),
                    rel_scalar(r.grad_norm, norm[step - 1]),
                );
                note(
                    step,
                    "clipped gradient norm".into(),
                    rel_scalar(r.grad_norm_clipped, clipped[step - 1]),
                );
                if checkpoints.contains(&step) {
                    note(
                        step,
                        format!("Q(x,u) at step {step}"),
                        rel_err(&r.q, &trace.get(&format!("step{step}.q")).1),
                    );
                    note(
                        step,
                        format!("TD target at step {step}"),
                        rel_err(&r.target, &trace.get(&format!("step{step}.target")).1),
                    );
                }
            }
            k = seg_end;
            if checkpoints.contains(&k) {
                for (name, v) in named_params(agent.q_network()) {
                    let e = rel_err(&v, &trace.get(&format!("step{k}.{name}")).1);
                    note(k, format!("weights {name} at step {k}"), e);
                }
                for (name, m, v) in reference.moments() {
                    let e = rel_err(&m, &trace.get(&format!("step{k}.m.{name}")).1);
                    note(k, format!("Adam m {name} at step {k}"), e);
                    let e = rel_err(&v, &trace.get(&format!("step{k}.v.{name}")).1);
                    note(k, format!("Adam v {name} at step {k}"), e);
                }
                for ((name, a), (_, _, b)) in named_params(agent.q_network())
                    .iter()
                    .zip(&reference.params)
                {
                    let b: Vec<f64> = b.iter().map(|&v| v as f64).collect();
                    note(
                        k,
                        format!("Dqn vs reference {name} at step {k}"),
                        rel_err(a, &b),
                    );
                }
            }
        }
    }
    for (e, k, what) in &worst {
        println!("{what:>50}: max relative error {e:.3e} (step {k})");
    }
    if let Some((k, what, e)) = first_over {
        panic!("first divergence beyond {tol:e}: step {k}, {what} (relative error {e:.3e})");
    }
}

/// The run around the update, as SB3's `learn` schedules it with the zoo preset: a training
/// round of 128 steps after every 256 env steps once past `learning_starts` (first at 1024:
/// SB3 trains when `num_timesteps > learning_starts` at the end of a rollout), the target
/// copied every 10 env steps (so each round's target is the online net after the previous
/// round), ε linear from 1 to 0.04 over the first 16% of the run, and a truncated transition
/// stored as not terminated with the observation before the reset.
#[test]
fn the_run_schedule_is_sb3s() {
    let device = Backend::Flex.device();
    let mut env = make("CartPole-v1").unwrap();
    let config = preset();
    let mut agent = Dqn::new(config.clone(), env.as_ref(), &device).unwrap();
    agent.begin_training(50_000);
    let probe = [0.01f32, 0.2, -0.03, -0.3];
    let mut obs = env.reset(Some(0));
    let mut rounds = Vec::new();
    for step in 1..=1_600u64 {
        let online_before = agent.q_values(&probe).unwrap();
        let action = agent.explore(&obs).unwrap();
        let out = env.step(&action).unwrap();
        let losses = agent
            .observe(&Experience {
                observation: &obs,
                action: &action,
                reward: out.reward,
                next_observation: &out.observation,
                terminated: out.terminated,
                truncated: out.truncated,
            })
            .unwrap();
        if !losses.is_empty() {
            rounds.push(step);
            // The round trained against the online net as it was before it.
            assert_eq!(agent.target_q_values(&probe).unwrap(), online_before);
        } else if step % 10 == 0 {
            assert_eq!(
                agent.target_q_values(&probe).unwrap(),
                agent.q_values(&probe).unwrap()
            );
        }
        let eps = 1.0 + (0.04 - 1.0) * (step as f64 / 50_000.0) / 0.16;
        assert!((agent.epsilon() - eps).abs() < 1e-12, "ε at step {step}");
        obs = if out.done() {
            env.reset(None)
        } else {
            out.observation
        };
    }
    assert_eq!(rounds, [1024, 1280, 1536]);

    let next = [0.5f32, 0.1, 0.0, 0.2];
    agent
        .observe(&Experience {
            observation: &probe,
            action: &cinder::env::Action::Discrete(1),
            reward: 1.0,
            next_observation: &next,
            terminated: false,
            truncated: true,
        })
        .unwrap();
    let stored = agent.replay().get(agent.replay().len() - 1);
    assert!(!stored.terminated, "a truncation bootstraps");
    assert_eq!(stored.next_observation, next);
    let batch = agent.replay().gather(&[agent.replay().len() - 1]);
    assert_eq!(batch.terminated, [0.0]);
}
