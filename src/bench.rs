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

/// Steps per second of a vector env under uniformly random actions.
#[derive(Clone, Debug, Serialize)]
pub struct VecEnvBenchResult {
    /// Env id.
    pub env: String,
    /// Copies N.
    pub envs: usize,
    /// Threads the copies were stepped on.
    pub threads: usize,
    /// Env steps run over all copies (autoresets included in the timing).
    pub steps: u64,
    /// Wall seconds.
    pub seconds: f64,
    /// Env steps per second over all copies.
    pub steps_per_s: f64,
}

/// Steps `envs` copies of `env_id` as a [`VecEnv`](crate::env::VecEnv) on `threads` threads
/// with random actions (drawn each step, as [`bench_env`] does) until `steps` env steps have
/// run over all copies, and times it.
pub fn bench_vec_env(
    env_id: &str,
    envs: usize,
    threads: usize,
    steps: u64,
    seed: u64,
) -> Result<VecEnvBenchResult> {
    let mut vec_env = crate::env::VecEnv::make(env_id, envs)?.with_threads(threads)?;
    let space = vec_env.action_space().clone();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    vec_env.reset(Some(seed));
    let batches = steps.div_ceil(envs as u64);
    let start = Instant::now();
    for _ in 0..batches {
        let actions: Vec<_> = (0..envs).map(|_| space.sample(&mut rng)).collect();
        vec_env.step(&actions)?;
    }
    let seconds = start.elapsed().as_secs_f64();
    let steps = batches * envs as u64;
    Ok(VecEnvBenchResult {
        env: env_id.to_string(),
        envs,
        threads,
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
    /// CPU milliseconds per timed step, all threads (Linux; see [`process_cpu_seconds`]).
    pub cpu_ms_per_step: Option<f64>,
}

/// The cases `cinder bench updates` times: `(label, preset, overrides of its [agent] table)`,
/// the off-policy presets and a few larger or longer-window variants. With `only`, the cases
/// whose label contains it; the μLV-Rep cases over long windows (L = 33, 65, 128; up to seconds
/// per step) run only when `only` names them (`window_len`).
pub fn update_cases(
    only: Option<&str>,
) -> Result<Vec<(String, crate::config::Preset, toml::Table)>> {
    let table = |text: &str| -> toml::Table { toml::from_str(text).expect("valid TOML") };
    // Diff-SR with the starting sizes, beside the preset's smaller ones.
    let diffsr_large = table(
        "feature_dim = 256\nscore_hidden = [512]\nreward_hidden = 256\n\
         critic_fourier = 256\ncritic_hidden = [256]\npsi_hidden = [256, 256]",
    );
    // The same with ψ one hidden layer deep, as the authors' agent
    // (tests/peers/diffsr_authors_per_update.py times theirs).
    let mut diffsr_authors = diffsr_large.clone();
    diffsr_authors.insert(
        "psi_hidden".into(),
        toml::Value::Array(vec![toml::Value::Integer(256)]),
    );
    let window = |len: usize| table(&format!("window_len = {len}"));
    let cases = [
        ("td3-Pendulum-v1", toml::Table::new()),
        ("td3-PendulumNoVel-v1", toml::Table::new()),
        ("sac-Pendulum-v1", toml::Table::new()),
        ("mulvrep-PendulumNoVel-v1", toml::Table::new()),
        // μLV-Rep with the critic training the representation (one joint step).
        (
            "mulvrep-PendulumNoVel-v1",
            table("critic_trains_representation = true"),
        ),
        ("diffsr-Pendulum-v1", toml::Table::new()),
        ("ctrlsr-Pendulum-v1", toml::Table::new()),
        ("speder-Pendulum-v1", toml::Table::new()),
        ("diffsr-Pendulum-v1", diffsr_large),
        ("diffsr-Pendulum-v1", diffsr_authors),
        ("mulvrep-PendulumNoVel-v1", window(33)),
        ("mulvrep-PendulumNoVel-v1", window(65)),
        ("mulvrep-PendulumNoVel-v1", window(128)),
    ];
    let text = only.unwrap_or("");
    let mut out = Vec::new();
    for (name, overrides) in cases {
        let label = if overrides.is_empty() {
            name.to_string()
        } else {
            let shown = toml::to_string(&overrides).unwrap_or_default();
            format!("{name} + {}", shown.replace('\n', " "))
        };
        if !label.contains(text) || (label.contains("window_len") && !text.contains("window_len")) {
            continue;
        }
        let (algo, env) = name.split_once('-').expect("preset names are algo-env");
        out.push((
            label,
            crate::config::Preset::embedded(algo, env)?,
            overrides,
        ));
    }
    Ok(out)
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
    let (seconds, cpu_seconds) = timed(|| {
        Trainer::new(steps_only(steps)).run(agent.as_mut(), env.as_mut())?;
        Ok(())
    })?;
    Ok(UpdateBenchResult {
        name: name.to_string(),
        algo: preset.algo.clone(),
        env: preset.env.clone(),
        steps,
        ms_per_step: seconds * 1e3 / steps as f64,
        cpu_ms_per_step: cpu_seconds.map(|c| c * 1e3 / steps as f64),
    })
}

/// CPU seconds used so far by all of this process's threads (the first field of each
/// thread's `/proc/self/task/*/schedstat`, in ns), or `None` off Linux. Unlike wall time it
/// does not grow when other processes share the cores, so figures taken beside a training run
/// stay comparable (with one thread per process, CPU time ≈ wall time on a quiet machine).
pub fn process_cpu_seconds() -> Option<f64> {
    // The kernel brings a running thread's figure up to date at its next scheduling point
    // (it may otherwise lag by a tick, ~4 ms): yield once so this thread's is current.
    std::thread::yield_now();
    let mut total_ns = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let stat = std::fs::read_to_string(task.ok()?.path().join("schedstat")).ok()?;
        total_ns += stat.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(total_ns as f64 * 1e-9)
}

/// What a replay of history windows costs kept flat and token by token
/// ([`ReplayBuffer::with_history_window`](crate::buffer::ReplayBuffer::with_history_window)).
#[derive(Clone, Debug, Serialize)]
pub struct ReplayBenchResult {
    /// Env id.
    pub env: String,
    /// History window length L.
    pub window_len: usize,
    /// Transitions pushed (random actions).
    pub transitions: usize,
    /// Transitions held: half of those pushed, so the ring overwrites and the windowed
    /// buffer releases old tokens.
    pub capacity: usize,
    /// Observation storage of the flat buffer, MB (both windows of every row).
    pub flat_mb: f64,
    /// Observation storage of the windowed buffer, MB (its token log).
    pub windowed_mb: f64,
    /// Microseconds per push, flat.
    pub flat_push_us: f64,
    /// Microseconds per push, windowed.
    pub windowed_push_us: f64,
    /// Microseconds per sampled batch (`batch` rows), flat.
    pub flat_sample_us: f64,
    /// Microseconds per sampled batch, windowed.
    pub windowed_sample_us: f64,
    /// Rows per batch.
    pub batch: usize,
    /// Whether every sampled batch of the two was the same, bit for bit.
    pub identical: bool,
}

/// Whether two batches hold the same values bit for bit (NaN payloads and signed zeros
/// included).
fn same_bits(a: &crate::buffer::ReplayBatch, b: &crate::buffer::ReplayBatch) -> bool {
    let same = crate::buffer::bits_equal;
    a.size == b.size
        && same(&a.observations, &b.observations)
        && same(&a.actions, &b.actions)
        && same(&a.rewards, &b.rewards)
        && same(&a.next_observations, &b.next_observations)
        && same(&a.terminated, &b.terminated)
}

/// Pushes `transitions` random-action transitions of `env_id` seen through a
/// `window_len`-step [`HistoryWindow`](crate::env::wrappers::HistoryWindow) into a flat and a
/// windowed replay buffer of half that capacity, then samples `samples` batches of `batch`
/// from each (same seed): storage, time per push and per batch, and whether the batches
/// agree. At least two transitions, a batch of one and one sample are needed.
pub fn bench_replay(
    env_id: &str,
    window_len: usize,
    transitions: usize,
    batch: usize,
    samples: usize,
) -> Result<ReplayBenchResult> {
    use crate::buffer::{ReplayBuffer, Transition};
    use crate::env::Env;
    use crate::env::wrappers::HistoryWindow;
    if transitions < 2 || batch == 0 || samples == 0 {
        return Err(crate::config::ConfigError::Invalid {
            field: "transitions, batch".into(),
            message: format!(
                "the replay bench needs at least 2 transitions, a batch and a sample \
                 (got {transitions}, {batch}, {samples})"
            ),
        }
        .into());
    }
    let capacity = transitions / 2;
    let mut env = HistoryWindow::new(make(env_id)?, window_len)?;
    let space = env.action_space().clone();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
    let mut observation = env.reset(Some(0));
    let obs_dim = observation.len();
    let act_dim = space.flat_dim();
    let mut rows = Vec::with_capacity(transitions);
    for _ in 0..transitions {
        let action = space.sample(&mut rng);
        let step = env.step(&action)?;
        let next = if step.done() {
            env.reset(None)
        } else {
            step.observation.clone()
        };
        rows.push((observation, action.to_vec(), step.reward as f32, step));
        observation = next;
    }
    let fill = |buffer: &mut ReplayBuffer| {
        let start = Instant::now();
        for (obs, action, reward, step) in &rows {
            buffer.push(Transition {
                observation: obs,
                action,
                reward: *reward,
                next_observation: &step.observation,
                terminated: step.terminated,
                truncated: step.truncated,
            });
        }
        start.elapsed().as_secs_f64() * 1e6 / transitions as f64
    };
    let mut flat = ReplayBuffer::new(capacity, obs_dim, act_dim, 1);
    let mut windowed =
        ReplayBuffer::new(capacity, obs_dim, act_dim, 1).with_history_window(Some(window_len));
    let (flat_push_us, windowed_push_us) = (fill(&mut flat), fill(&mut windowed));
    drop(rows);
    let mut identical = true;
    let (mut flat_s, mut windowed_s) = (0.0, 0.0);
    for _ in 0..samples {
        let start = Instant::now();
        let a = std::hint::black_box(flat.sample(batch));
        flat_s += start.elapsed().as_secs_f64();
        let start = Instant::now();
        let b = std::hint::black_box(windowed.sample(batch));
        windowed_s += start.elapsed().as_secs_f64();
        identical &= same_bits(&a, &b);
    }
    let mb = |values: usize| values as f64 * 4.0 / 1e6;
    Ok(ReplayBenchResult {
        env: env_id.to_string(),
        window_len,
        transitions,
        capacity,
        flat_mb: mb(flat.observation_values()),
        windowed_mb: mb(windowed.observation_values()),
        flat_push_us,
        windowed_push_us,
        flat_sample_us: flat_s * 1e6 / samples as f64,
        windowed_sample_us: windowed_s * 1e6 / samples as f64,
        batch,
        identical,
    })
}

/// Wall and CPU seconds of `work`.
fn timed(work: impl FnOnce() -> Result<()>) -> Result<(f64, Option<f64>)> {
    let (start, cpu_start) = (Instant::now(), process_cpu_seconds());
    work()?;
    let cpu = match (cpu_start, process_cpu_seconds()) {
        (Some(a), Some(b)) => Some(b - a),
        _ => None,
    };
    Ok((start.elapsed().as_secs_f64(), cpu))
}

/// The rate of the backend's matrix product on `n × n` by `n × n` (best of five), in
/// GFLOP/s of wall time and of CPU time: the peak the scaling floors divide by.
pub fn matmul_peak_gflops(n: usize, device: &burn::tensor::Device) -> (f64, Option<f64>) {
    use burn::tensor::{Tensor, TensorData};
    let data: Vec<f32> = (0..n * n).map(|i| (i as f32 * 0.37).sin()).collect();
    let a = Tensor::<2>::from_data(TensorData::new(data.clone(), [n, n]), device);
    let b = Tensor::<2>::from_data(TensorData::new(data, [n, n]), device);
    let flop = 2.0 * (n as f64).powi(3);
    let (mut best_wall, mut best_cpu) = (f64::INFINITY, None::<f64>);
    for _ in 0..5 {
        let (wall, cpu) = timed(|| {
            std::hint::black_box(crate::nn::to_vec(a.clone().matmul(b.clone())));
            Ok(())
        })
        .expect("infallible");
        best_wall = best_wall.min(wall);
        best_cpu = match (best_cpu, cpu) {
            (Some(x), Some(y)) => Some(x.min(y)),
            (None, y) => y,
            (x, None) => x,
        };
    }
    (flop / best_wall * 1e-9, best_cpu.map(|c| flop / c * 1e-9))
}

/// How a matrix product's operands are laid out, as an update's three products of one linear
/// layer `Y = X W` meet them: the forward `X W` (`Nn`), the input gradient `dY Wᵀ` (`Nt`, the
/// right operand a transposed view) and the weight gradient `Xᵀ dY` (`Tn`, the left one).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Operands {
    /// Both operands row-major.
    Nn,
    /// The right operand a transposed view.
    Nt,
    /// The left operand a transposed view.
    Tn,
}

/// The measured rate of one product shape.
#[derive(Clone, Debug, Serialize)]
pub struct KernelBenchResult {
    /// Where the shape comes from (e.g. `TD3 critic 400→300, batch 256`).
    pub case: String,
    /// Operand layout.
    pub operands: Operands,
    /// Matrices in the batch (1 for a plain product).
    pub batch: usize,
    /// Rows of the product.
    pub m: usize,
    /// Shared dimension.
    pub k: usize,
    /// Columns of the product.
    pub n: usize,
    /// Microseconds per product (median of 5 blocks).
    pub us: f64,
    /// GFLOP/s of wall time (`2·batch·m·k·n` per product).
    pub gflops: f64,
    /// GFLOP/s of CPU time, all threads (Linux).
    pub cpu_gflops: Option<f64>,
}

/// Times the backend's product `[batch, m, k] × [batch, k, n]` with operands laid out as
/// `operands` says (a transposed operand is a view of a row-major tensor, as Burn's autodiff
/// passes it): `reps` products per block, five blocks, the median block.
pub fn bench_kernel(
    case: &str,
    operands: Operands,
    [batch, m, k, n]: [usize; 4],
    reps: usize,
    device: &burn::tensor::Device,
) -> KernelBenchResult {
    use burn::tensor::{Tensor, TensorData};
    let values = |len: usize, scale: f32| -> Vec<f32> {
        (0..len).map(|i| (i as f32 * scale).sin()).collect()
    };
    let tensor = |rows: usize, cols: usize, scale: f32| {
        Tensor::<3>::from_data(
            TensorData::new(values(batch * rows * cols, scale), [batch, rows, cols]),
            device,
        )
    };
    let (lhs, rhs) = match operands {
        Operands::Nn => (tensor(m, k, 0.37), tensor(k, n, 0.11)),
        Operands::Nt => (tensor(m, k, 0.37), tensor(n, k, 0.11).swap_dims(1, 2)),
        Operands::Tn => (tensor(k, m, 0.37).swap_dims(1, 2), tensor(k, n, 0.11)),
    };
    let product = |lhs: &Tensor<3>, rhs: &Tensor<3>| {
        std::hint::black_box(lhs.clone().matmul(rhs.clone()).into_data());
    };
    product(&lhs, &rhs);
    let mut blocks = Vec::new();
    for _ in 0..5 {
        let (wall, cpu) = timed(|| {
            for _ in 0..reps {
                product(&lhs, &rhs);
            }
            Ok(())
        })
        .expect("infallible");
        blocks.push((wall, cpu));
    }
    blocks.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (wall, cpu) = blocks[2];
    let flop = 2.0 * (batch * m * k * n) as f64 * reps as f64;
    KernelBenchResult {
        case: case.to_string(),
        operands,
        batch,
        m,
        k,
        n,
        us: wall * 1e6 / reps as f64,
        gflops: flop / wall * 1e-9,
        cpu_gflops: cpu.map(|c| flop / c * 1e-9),
    }
}

/// The product shapes that dominate the presets' updates, each in its three layouts
/// ([`Operands`]): `(case, [batch, m, k, n])` of the forward product.
pub fn kernel_cases() -> Vec<(&'static str, [usize; 4])> {
    vec![
        ("DQN hidden 256→256, batch 64", [1, 64, 256, 256]),
        ("TD3/DDPG critic 400→300, batch 256", [1, 256, 400, 300]),
        ("SAC critic 256→256, batch 256", [1, 256, 256, 256]),
        (
            "μLV-Rep projection d 64, 128 windows × L 33",
            [1, 128 * 33, 64, 64],
        ),
        (
            "μLV-Rep feed-forward 64→256, 128 windows × L 33",
            [1, 128 * 33, 64, 256],
        ),
        (
            "μLV-Rep attention scores, 128 windows × 4 heads, L 33, head 16",
            [512, 33, 16, 33],
        ),
        ("peak 1024³", [1, 1024, 1024, 1024]),
    ]
}

/// Multiply-add pairs `Σ in·out` of an MLP's layers (`2·batch·this` FLOPs per forward pass).
pub fn mlp_macs(input: usize, hidden: &[usize], output: usize) -> f64 {
    let widths: Vec<usize> = std::iter::once(input)
        .chain(hidden.iter().copied())
        .chain(std::iter::once(output))
        .collect();
    widths.windows(2).map(|w| (w[0] * w[1]) as f64).sum()
}

/// The matrix-product FLOPs one DQN gradient step needs on a batch of `batch`: the online
/// network's forward and backward (3 passes' worth) and the target's forward on `s'`, plus
/// the online forward on `s'` with Double DQN.
pub fn dqn_step_flops(macs: f64, batch: usize, double_dqn: bool) -> f64 {
    let passes = if double_dqn { 5.0 } else { 4.0 };
    2.0 * batch as f64 * macs * passes
}

/// The matrix-product FLOPs one TD3 gradient step needs (`critics` twin critics, the actor
/// every `policy_delay` steps): target actor and target critics forward on `s'`, each
/// critic's forward and backward, and on actor steps the actor's forward and backward and one
/// critic's forward and input gradient (its weights need none).
pub fn td3_step_flops(
    actor_macs: f64,
    critic_macs: f64,
    batch: usize,
    critics: usize,
    policy_delay: u64,
) -> f64 {
    let n = critics as f64;
    let critic_step = actor_macs + n * critic_macs + 3.0 * n * critic_macs;
    let actor_step = 3.0 * actor_macs + 2.0 * critic_macs;
    2.0 * batch as f64 * (critic_step + actor_step / policy_delay.max(1) as f64)
}

/// Forward FLOPs of [`WindowEncoder`](crate::nn::WindowEncoder) on `batch` windows of `len`
/// tokens of `token_dim` inputs: the token embedding; per layer but the last, the four
/// attention projections, scores and weighted sums over all `len²` pairs, and the feed-forward
/// pair; the last layer computes only the newest token's query, output and feed-forward.
pub fn window_encoder_flops(
    batch: usize,
    len: usize,
    token_dim: usize,
    d_model: usize,
    d_ff: usize,
    layers: usize,
) -> f64 {
    let (b, l, d, f) = (batch as f64, len as f64, d_model as f64, d_ff as f64);
    let embed = 2.0 * b * l * token_dim as f64 * d;
    let full_layer = 8.0 * b * l * d * d + 4.0 * b * l * l * d + 4.0 * b * l * d * f;
    let last_layer = 4.0 * b * l * d * d + 4.0 * b * d * d + 4.0 * b * l * d + 4.0 * b * d * f;
    embed + layers.saturating_sub(1) as f64 * full_layer + if layers > 0 { last_layer } else { 0.0 }
}

/// One point of a cost-scaling scan (`cinder bench scaling`).
#[derive(Clone, Debug, Serialize)]
pub struct ScalingPoint {
    /// Which scan: `batch`, `width` or `window`.
    pub scan: String,
    /// The agent and preset, e.g. `dqn-CartPole-v1`.
    pub case: String,
    /// The scanned value (batch size, hidden width or window length).
    pub x: u64,
    /// Wall milliseconds per learning step (one gradient step, acting and storing included).
    pub ms_per_step: f64,
    /// CPU milliseconds per learning step, all threads (Linux).
    pub cpu_ms_per_step: Option<f64>,
    /// The step's matrix-product GFLOP (counted from the layer shapes; the μLV-Rep scan
    /// counts the window encoder's products only).
    pub gflop_per_step: f64,
    /// The GEMM floor: `gflop_per_step` at the measured peak rate, in CPU ms where CPU time
    /// is measured, else in wall ms.
    pub floor_ms: f64,
}

/// The cost-scaling scans: ms per gradient step of DQN (zoo CartPole-v1 preset, one gradient
/// step per env step) and TD3 (zoo Pendulum-v1 preset) against batch size and hidden width
/// (`values`), and of μLV-Rep (`mulvrep-PendulumNoVel-v1`, one joint ELBO + critic step)
/// against window length (`window_lens`); each beside its GEMM floor. `steps` timed learning
/// steps per MLP point and `window_steps` per window point, after a 500-step warm-up.
pub fn bench_scaling(
    values: &[usize],
    window_lens: &[usize],
    steps: u64,
    window_steps: u64,
    device: &burn::tensor::Device,
) -> Result<Vec<ScalingPoint>> {
    use crate::config::Preset;
    let (peak_wall, peak_cpu) = matmul_peak_gflops(1024, device);
    let table = |text: String| -> toml::Table { toml::from_str(&text).expect("valid TOML") };
    let mut points = Vec::new();
    let mut measure = |scan: &str,
                       case: &str,
                       x: usize,
                       preset: &Preset,
                       overrides: toml::Table,
                       timed_steps: u64,
                       gflop: f64|
     -> Result<()> {
        let result = bench_updates(case, preset, &overrides, 500, timed_steps, device)?;
        let cpu_ms = result.cpu_ms_per_step;
        let floor_ms = match (cpu_ms, peak_cpu) {
            (Some(_), Some(peak)) => gflop / peak * 1e3,
            _ => gflop / peak_wall * 1e3,
        };
        points.push(ScalingPoint {
            scan: scan.into(),
            case: case.into(),
            x: x as u64,
            ms_per_step: result.ms_per_step,
            cpu_ms_per_step: cpu_ms,
            gflop_per_step: gflop,
            floor_ms,
        });
        Ok(())
    };
    let dqn = Preset::embedded("dqn", "CartPole-v1")?;
    let td3 = Preset::embedded("td3", "Pendulum-v1")?;
    // The presets' sizes: DQN 256-256 at batch 64, TD3 400-300 at batch 256.
    let (dqn_batch, dqn_width) = (64, 256);
    let td3_batch = 256;
    let dims = |id: &str| -> Result<(usize, usize)> {
        let env = make(id)?;
        let actions = env.action_space();
        let outputs = actions.n().unwrap_or_else(|| actions.flat_dim());
        Ok((env.observation_space().flat_dim(), outputs))
    };
    let (dqn_obs, dqn_actions) = dims(&dqn.env)?;
    let (td3_obs, td3_act) = dims(&td3.env)?;
    // DQN: one gradient step per env step, so that a learning step is one gradient step.
    let dqn_case = |batch: usize, width: usize| {
        let overrides = table(format!(
            "train_freq = 1\ngradient_steps = 1\nbatch_size = {batch}\nnet_arch = [{width}, {width}]"
        ));
        let flops = dqn_step_flops(
            mlp_macs(dqn_obs, &[width, width], dqn_actions),
            batch,
            false,
        );
        (overrides, flops * 1e-9)
    };
    // TD3's zoo preset has [400, 300]; the width scan uses [w, w].
    let td3_case = |batch: usize, widths: [usize; 2]| {
        let [a, b] = widths;
        let overrides = table(format!(
            "batch_size = {batch}\nactor_arch = [{a}, {b}]\ncritic_arch = [{a}, {b}]"
        ));
        let flops = td3_step_flops(
            mlp_macs(td3_obs, &widths, td3_act),
            mlp_macs(td3_obs + td3_act, &widths, 1),
            batch,
            2,
            2,
        );
        (overrides, flops * 1e-9)
    };
    for &batch in values {
        let (o, g) = dqn_case(batch, dqn_width);
        measure("batch", "dqn-CartPole-v1", batch, &dqn, o, steps, g)?;
        let (o, g) = td3_case(batch, [400, 300]);
        measure("batch", "td3-Pendulum-v1", batch, &td3, o, steps, g)?;
    }
    for &width in values {
        let (o, g) = dqn_case(dqn_batch, width);
        measure("width", "dqn-CartPole-v1", width, &dqn, o, steps, g)?;
        let (o, g) = td3_case(td3_batch, [width, width]);
        measure("width", "td3-Pendulum-v1", width, &td3, o, steps, g)?;
    }
    let mulvrep = Preset::embedded("mulvrep", "PendulumNoVel-v1")?;
    let config: crate::agent::mulvrep::MuLvRepConfig =
        crate::config::parse_table(&mulvrep.agent, "mulvrep-PendulumNoVel-v1")?;
    let env = make(&mulvrep.env)?;
    // A token: one observation, the previous action and the validity flag.
    let token_dim = env.observation_space().flat_dim() + env.action_space().flat_dim() + 1;
    for &len in window_lens {
        // The joint step: the online encoder's forward and backward on the windows (3
        // passes' worth) and the EMA encoder's forward on the next windows.
        let gflop =
            4.0 * window_encoder_flops(
                config.batch_size,
                len,
                token_dim,
                config.d_model,
                config.d_ff,
                config.n_layers,
            ) * 1e-9;
        let overrides = table(format!("window_len = {len}"));
        measure(
            "window",
            "mulvrep-PendulumNoVel-v1",
            len,
            &mulvrep,
            overrides,
            window_steps,
            gflop,
        )?;
    }
    Ok(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mlp_macs_sum_the_layer_products() {
        // DQN's CartPole network 4-256-256-2.
        assert_eq!(
            mlp_macs(4, &[256, 256], 2),
            (4 * 256 + 256 * 256 + 256 * 2) as f64
        );
        assert_eq!(mlp_macs(3, &[], 1), 3.0);
    }

    #[test]
    fn a_one_token_window_costs_the_same_in_every_layer() {
        // With L = 1 the newest token is the whole window, so the last layer's shortcut
        // computes exactly what a full layer does.
        let (b, tok, d, f) = (8, 4, 16, 32);
        let embed = window_encoder_flops(b, 1, tok, d, f, 0);
        let one = window_encoder_flops(b, 1, tok, d, f, 1) - embed;
        let three = window_encoder_flops(b, 1, tok, d, f, 3) - embed;
        assert_eq!(embed, (2 * b * tok * d) as f64);
        assert!((three - 3.0 * one).abs() < 1e-6, "{three} vs 3 × {one}");
        // Longer windows cost more than linearly in L (the attention pairs).
        let per_token = |l: usize| window_encoder_flops(b, l, tok, d, f, 2) / l as f64;
        assert!(per_token(64) > per_token(8));
    }

    #[test]
    fn the_replay_bench_compares_equal_batches_and_reports_the_smaller_store() {
        let r = bench_replay("RepeatPreviousEasy-v0", 5, 400, 16, 10).expect("a registered env");
        assert!(r.identical);
        assert_eq!(
            (r.window_len, r.transitions, r.capacity, r.batch),
            (5, 400, 200, 16)
        );
        // Flat: 2 windows of 5 tokens of 9 values a row, 200 rows held.
        assert!(
            (r.flat_mb - 200.0 * 2.0 * 45.0 * 4.0 / 1e6).abs() < 1e-9,
            "{}",
            r.flat_mb
        );
        assert!(
            r.windowed_mb * 4.0 < r.flat_mb,
            "{} vs {}",
            r.windowed_mb,
            r.flat_mb
        );
        assert!(bench_replay("NoSuchEnv-v0", 5, 10, 4, 1).is_err());
        assert!(bench_replay("RepeatPreviousEasy-v0", 5, 0, 4, 1).is_err());
        assert!(bench_replay("RepeatPreviousEasy-v0", 5, 10, 0, 1).is_err());
    }

    #[test]
    fn a_kernel_result_reports_its_shape_and_a_rate_that_matches_its_time() {
        let device = crate::config::Backend::Flex.device();
        for operands in [Operands::Nn, Operands::Nt, Operands::Tn] {
            let r = bench_kernel("tiny", operands, [2, 3, 5, 7], 4, &device);
            assert_eq!((r.batch, r.m, r.k, r.n), (2, 3, 5, 7));
            assert_eq!(r.operands, operands);
            // 2·batch·m·k·n FLOPs per product.
            let flop = 2.0 * (2 * 3 * 5 * 7) as f64;
            assert!(r.us > 0.0 && r.gflops > 0.0);
            assert!((r.gflops - flop / r.us * 1e-3).abs() < 1e-9 * r.gflops.max(1.0));
        }
        // Each case is the forward product of a layer: batch, rows, shared and output widths.
        assert!(kernel_cases().iter().all(|(_, s)| s.iter().all(|&d| d > 0)));
    }

    #[test]
    fn cpu_time_counts_work_done() {
        let Some(before) = process_cpu_seconds() else {
            return; // not Linux
        };
        let mut x = 0u64;
        let start = Instant::now();
        while start.elapsed().as_millis() < 50 {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
        let used = process_cpu_seconds().expect("readable twice") - before;
        // 50 ms of wall time spinning: some of it on the CPU even on a shared machine.
        assert!(used > 0.005 && used < 10.0, "{used}");
    }
}
