//! Benchmarks that print figures (`cinder bench …`); results are recorded in
//! docs/performance.md, never asserted in tests.

use std::time::Instant;

use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;
use serde::Serialize;

use crate::env::{make, registered};
use crate::error::Result;
use crate::train::{TrainConfig, Trainer};

/// Steps per second of one env under uniformly random actions.
#[derive(Clone, Debug, Serialize)]
pub struct EnvBenchResult {
    /// Env id.
    pub env: String,
    /// Steps run (resets included in the timing).
    pub steps: u64,
    /// Wall seconds.
    pub seconds: f64,
    /// Steps per second.
    pub steps_per_s: f64,
}

/// Steps `env_id` (made by the registry, time limit included) `steps` times with random
/// actions, resetting at episode ends, and times it.
pub fn bench_env(env_id: &str, steps: u64, seed: u64) -> Result<EnvBenchResult> {
    let mut env = make(env_id)?;
    let space = env.action_space().clone();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    env.reset(Some(seed));
    let start = Instant::now();
    for _ in 0..steps {
        let action = space.sample(&mut rng);
        let step = env.step(&action)?;
        if step.done() {
            env.reset(None);
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    Ok(EnvBenchResult {
        env: env_id.to_string(),
        steps,
        seconds,
        steps_per_s: steps as f64 / seconds.max(1e-12),
    })
}

/// [`bench_env`] for every registered env.
pub fn bench_all_envs(steps: u64, seed: u64) -> Result<Vec<EnvBenchResult>> {
    registered()
        .iter()
        .map(|info| bench_env(info.id, steps, seed))
        .collect()
}

/// The Gymnasium bridge's cost per step: the same random-action loop through cinder's `Env`
/// (`gym:<id>`) and in Python alone, run back to back.
#[cfg(feature = "gymnasium")]
#[derive(Clone, Debug, Serialize)]
pub struct BridgeBenchResult {
    /// The Gymnasium id.
    pub env: String,
    /// Steps in each loop.
    pub steps: u64,
    /// Steps per second through the bridge.
    pub bridge_steps_per_s: f64,
    /// Steps per second of the loop in Python.
    pub python_steps_per_s: f64,
    /// Microseconds per step the bridge adds: (bridge − Python) / steps.
    pub overhead_us_per_step: f64,
}

/// [`BridgeBenchResult`] for `gym_id`: Python's loop, the bridge's, Python's again, so drift
/// in the machine's speed shows; the Python figure is the mean of the two.
#[cfg(feature = "gymnasium")]
pub fn bench_gym_bridge(gym_id: &str, steps: u64, seed: u64) -> Result<BridgeBenchResult> {
    use crate::env::gymnasium::python_random_loop_seconds;
    let before = python_random_loop_seconds(gym_id, steps, seed)?;
    let bridge = bench_env(&format!("{}{gym_id}", crate::env::GYM_PREFIX), steps, seed)?;
    let after = python_random_loop_seconds(gym_id, steps, seed)?;
    let python = 0.5 * (before + after);
    Ok(BridgeBenchResult {
        env: gym_id.to_string(),
        steps,
        bridge_steps_per_s: bridge.steps_per_s,
        python_steps_per_s: steps as f64 / python.max(1e-12),
        overhead_us_per_step: (bridge.seconds - python) / steps as f64 * 1e6,
    })
}

/// Time of one Adam training step and one batch-1 inference of an MLP on one backend.
#[derive(Clone, Debug, Serialize)]
pub struct BackendBenchResult {
    /// Backend name.
    pub backend: String,
    /// Layer widths, input to output.
    pub widths: Vec<usize>,
    /// Training batch size.
    pub batch: usize,
    /// Microseconds per forward + backward + Adam step (median of 5 blocks).
    pub train_step_us: f64,
    /// Microseconds per batch-1 forward pass read back to the host (median of 5 blocks).
    pub inference_us: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Benchmarks an MLP of `widths` (ReLU) with batch `batch` on `backend`: `steps` training
/// steps and `steps` inferences per timed block, five blocks each.
pub fn bench_backend(
    backend: crate::config::Backend,
    widths: &[usize],
    batch: usize,
    steps: usize,
) -> BackendBenchResult {
    use burn::module::Module;
    use burn::optim::GradientsParams;
    use burn::tensor::{Tensor, TensorData};

    let device = backend.device();
    let autodiff = device.clone().autodiff();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
    let (input, output) = (widths[0], widths[widths.len() - 1]);
    let config = crate::nn::MlpConfig::new(
        input,
        &widths[1..widths.len() - 1],
        output,
        crate::nn::Activation::Relu,
    );
    let mut net = config.init(&mut rng, &autodiff);
    // The optimiser the agents use.
    let mut optimizer = crate::nn::FusedAdam::new(1e-8).init();
    let x: Vec<f32> = (0..batch * input)
        .map(|i| (i as f32 * 0.37).sin())
        .collect();
    let y: Vec<f32> = (0..batch * output)
        .map(|i| (i as f32 * 0.11).cos())
        .collect();
    let mut train_blocks = Vec::new();
    for _ in 0..5 {
        let start = Instant::now();
        for _ in 0..steps {
            let xt = Tensor::<2>::from_data(TensorData::new(x.clone(), [batch, input]), &autodiff);
            let yt = Tensor::<2>::from_data(TensorData::new(y.clone(), [batch, output]), &autodiff);
            let loss = (net.forward(xt) - yt).powi_scalar(2).mean();
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optimizer.step(1e-4, net, grads);
        }
        let _ = crate::nn::to_vec(net.layers[0].bias.as_ref().expect("bias").val());
        train_blocks.push(start.elapsed().as_secs_f64() * 1e6 / steps as f64);
    }
    let inference = net.valid();
    let mut infer_blocks = Vec::new();
    for _ in 0..5 {
        let start = Instant::now();
        for i in 0..steps {
            let mut obs = x[..input].to_vec();
            obs[0] += i as f32 * 1e-4;
            let xt = Tensor::<2>::from_data(TensorData::new(obs, [1, input]), &device);
            std::hint::black_box(crate::nn::to_vec(inference.forward(xt)));
        }
        infer_blocks.push(start.elapsed().as_secs_f64() * 1e6 / steps as f64);
    }
    BackendBenchResult {
        backend: backend.to_string(),
        widths: widths.to_vec(),
        batch,
        train_step_us: median(train_blocks),
        inference_us: median(infer_blocks),
    }
}

/// Wall time per env step of an off-policy agent once it learns (acting, storing and that
/// step's updates).
#[derive(Clone, Debug, Serialize)]
pub struct UpdateBenchResult {
    /// What was benchmarked (a preset name, plus overrides).
    pub name: String,
    /// Algorithm id.
    pub algo: String,
    /// Env id.
    pub env: String,
    /// Timed steps (after `learning_starts`).
    pub steps: u64,
    /// Milliseconds per timed step.
    pub ms_per_step: f64,
}

/// Builds `preset`'s agent (its `[agent]` table with `overrides` on top and `learning_starts`
/// set to `warmup`), runs the warm-up, then times `steps` learning steps.
pub fn bench_updates(
    name: &str,
    preset: &crate::config::Preset,
    overrides: &toml::Table,
    warmup: u64,
    steps: u64,
    device: &burn::tensor::Device,
) -> Result<UpdateBenchResult> {
    let mut table = preset.agent.clone();
    table.extend(overrides.clone());
    table.insert(
        "learning_starts".into(),
        toml::Value::Integer(warmup as i64),
    );
    let mut env = make(&preset.env)?;
    if let Some(len) = crate::agent::required_window(&preset.algo, &table)? {
        env = Box::new(crate::env::wrappers::HistoryWindow::new(env, len)?);
    }
    let mut agent = crate::agent::build(&preset.algo, &table, None, env.as_ref(), device)?;
    // No evaluation episodes: `Agent::learn` would end each call with ten, whose policy
    // calls are not learning steps (about 4% of μLV-Rep's figure at 300 steps, by perf).
    let steps_only = |total_steps| TrainConfig {
        total_steps,
        eval_episodes: 0,
        ..TrainConfig::default()
    };
    Trainer::new(steps_only(warmup)).run(agent.as_mut(), env.as_mut())?;
    let start = Instant::now();
    Trainer::new(steps_only(steps)).run(agent.as_mut(), env.as_mut())?;
    let seconds = start.elapsed().as_secs_f64();
    Ok(UpdateBenchResult {
        name: name.to_string(),
        algo: preset.algo.clone(),
        env: preset.env.clone(),
        steps,
        ms_per_step: seconds * 1e3 / steps as f64,
    })
}
