//! The Python extension module `cinder._cinder` (cargo feature `python`; `pip install .`
//! builds it with maturin). It exposes cinder's envs and vector envs at the level of flat
//! little-endian byte buffers; the Python package in `src/python/cinder/` turns them into
//! NumPy arrays and Gymnasium's `Env` and `VectorEnv` (one copy per batch, not per env).
//! [`rollout`] holds IMPALA's rollout worker and learner for actors in other processes.

mod rollout;

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use crate::agent::Agent;
use crate::config::Backend;
use crate::env::{self, Action, Env, Kwargs, Space, VecEnv};
use crate::error::Error;
use crate::train::callback::{Callback, Control, EvaluationView};
use crate::train::resume::RunSettings;
use crate::train::run::{self, RunRequest};
use crate::train::{FINAL_CHECKPOINT, MetricsRow};

pyo3::create_exception!(
    _cinder,
    CinderError,
    PyValueError,
    "An error of cinder's (a bad config, id, input, checkpoint or run directory) with the \
     message the CLI prints; a ValueError."
);

fn value_error(e: impl std::fmt::Display) -> PyErr {
    CinderError::new_err(e.to_string())
}

fn kwargs(json: &str) -> PyResult<Kwargs> {
    serde_json::from_str(json).map_err(|e| value_error(format!("kwargs: {e}")))
}

fn json(value: &impl serde::Serialize) -> String {
    serde_json::to_string(value).expect("spaces and specs serialise")
}

fn f32_bytes<'py>(py: Python<'py>, values: &[f32]) -> Bound<'py, PyBytes> {
    PyBytes::new(py, bytemuck::cast_slice(values))
}

/// The f32 values of a little-endian byte buffer (NumPy's `float32.tobytes()`).
fn f32_values(bytes: &[u8]) -> PyResult<Vec<f32>> {
    if !bytes.len().is_multiple_of(4) {
        return Err(value_error(format!(
            "an action buffer of {} bytes is not a whole number of float32 values",
            bytes.len()
        )));
    }
    Ok(bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

/// The f64 values of a little-endian byte buffer (NumPy's `float64.tobytes()`); `what` names
/// them in the error.
fn f64_values(bytes: &[u8], what: &str) -> PyResult<Vec<f64>> {
    if !bytes.len().is_multiple_of(8) {
        return Err(value_error(format!(
            "{what}: {} bytes are not a whole number of float64 values",
            bytes.len()
        )));
    }
    Ok(bytes
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().expect("chunks of 8 bytes")))
        .collect())
}

/// Overrides of `[agent]` settings, a JSON object, written into `table`.
fn apply_overrides(table: &mut toml::Table, agent_json: &str) -> PyResult<()> {
    let overrides: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(agent_json).map_err(value_error)?;
    for (key, value) in overrides {
        let value: toml::Value = serde_json::from_value(value).map_err(|e| {
            value_error(crate::config::ConfigError::Invalid {
                field: key.clone(),
                message: e.to_string(),
            })
        })?;
        table.insert(key, value);
    }
    Ok(())
}

/// One env (no autoreset: `reset` after an episode ends, as Gymnasium's `Env`).
#[pyclass(name = "Env", module = "cinder._cinder", unsendable)]
struct PyEnv {
    env: Box<dyn Env>,
}

#[pymethods]
impl PyEnv {
    /// A registered env by id with keyword arguments as JSON.
    #[new]
    #[pyo3(signature = (id, kwargs_json = "{}"))]
    fn new(id: &str, kwargs_json: &str) -> PyResult<Self> {
        let env = env::make_with(id, &kwargs(kwargs_json)?).map_err(value_error)?;
        Ok(Self { env })
    }

    /// The observation space as cinder's JSON.
    fn observation_space(&self) -> String {
        json(self.env.observation_space())
    }

    /// The action space as cinder's JSON.
    fn action_space(&self) -> String {
        json(self.env.action_space())
    }

    /// The env's spec (id, kwargs, time limit) as JSON.
    fn spec(&self) -> String {
        json(&self.env.spec())
    }

    /// Starts an episode; the observation as float32 bytes.
    #[pyo3(signature = (seed = None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> Bound<'py, PyBytes> {
        f32_bytes(py, &self.env.reset(seed))
    }

    /// One step with the action as float32 bytes (an index for Discrete): the observation's
    /// bytes, reward, terminated, truncated.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: &[u8],
    ) -> PyResult<(Bound<'py, PyBytes>, f64, bool, bool)> {
        let values = f32_values(action)?;
        let action = Action::from_slice(self.env.action_space(), &values).map_err(value_error)?;
        let step = self.env.step(&action).map_err(value_error)?;
        Ok((
            f32_bytes(py, &step.observation),
            step.reward,
            step.terminated,
            step.truncated,
        ))
    }

    /// The valid actions of the current state, if the env has masks.
    fn action_mask(&self) -> Option<Vec<bool>> {
        self.env.action_mask()
    }

    /// Overwrites the physical state (Gymnasium's `env.unwrapped.state`, for the envs that
    /// have one); the matching observation as float32 bytes.
    fn set_state<'py>(
        &mut self,
        py: Python<'py>,
        state: Vec<f64>,
    ) -> PyResult<Bound<'py, PyBytes>> {
        let obs = self.env.set_state(&state).map_err(value_error)?;
        Ok(f32_bytes(py, &obs))
    }

    /// The current state as an RGB frame `(width, height, bytes)` (height × width × 3), or
    /// None if the env does not draw itself (or has not been reset).
    fn render<'py>(&self, py: Python<'py>) -> Option<(usize, usize, Bound<'py, PyBytes>)> {
        let frame = self.env.render()?;
        Some((frame.width, frame.height, PyBytes::new(py, &frame.pixels)))
    }

    /// Gymnasium's `metadata["render_fps"]` for this env.
    fn render_fps(&self) -> u32 {
        crate::video::frames_per_second(&self.env.spec().id)
    }
}

/// N copies stepped as a batch in Rust, with same-step autoreset.
#[pyclass(name = "VecEnv", module = "cinder._cinder", unsendable)]
struct PyVecEnv {
    envs: VecEnv<'static>,
}

/// What one batched step returns: observations (float32 bytes, N × obs_dim), rewards
/// (float64 bytes), terminated and truncated flags, and the final observation (float32 bytes)
/// of each copy whose episode ended, by copy index.
type BatchStep<'py> = (
    Bound<'py, PyBytes>,
    Bound<'py, PyBytes>,
    Vec<bool>,
    Vec<bool>,
    Vec<(usize, Bound<'py, PyBytes>)>,
);

#[pymethods]
impl PyVecEnv {
    /// `num_envs` copies of a registered env, stepped on `threads` threads.
    #[new]
    #[pyo3(signature = (id, num_envs, kwargs_json = "{}", threads = 1))]
    fn new(id: &str, num_envs: usize, kwargs_json: &str, threads: usize) -> PyResult<Self> {
        let kwargs = kwargs(kwargs_json)?;
        let envs = (0..num_envs.min(env::vector::MAX_COPIES + 1))
            .map(|_| env::make_with(id, &kwargs))
            .collect::<Result<Vec<_>, _>>()
            .map_err(value_error)?;
        if num_envs > env::vector::MAX_COPIES {
            return Err(value_error(format!(
                "{num_envs} copies is more than {}",
                env::vector::MAX_COPIES
            )));
        }
        let envs = VecEnv::new(envs)
            .and_then(|v| v.with_threads(threads))
            .map_err(value_error)?;
        Ok(Self { envs })
    }

    /// Number of copies.
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    /// The observation space of one copy as cinder's JSON.
    fn observation_space(&self) -> String {
        json(self.envs.observation_space())
    }

    /// The action space of one copy as cinder's JSON.
    fn action_space(&self) -> String {
        json(self.envs.action_space())
    }

    /// Resets every copy (copy i seeded `seed + i`); the observations as float32 bytes.
    #[pyo3(signature = (seed = None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> Bound<'py, PyBytes> {
        f32_bytes(py, &self.envs.reset(seed))
    }

    /// One step of every copy, the actions as float32 bytes (N × action_dim; one index per
    /// copy for Discrete).
    fn step<'py>(&mut self, py: Python<'py>, actions: &[u8]) -> PyResult<BatchStep<'py>> {
        let values = f32_values(actions)?;
        // Other Python threads run while the copies step.
        let envs = &mut self.envs;
        let out = py.detach(|| envs.step_flat(&values)).map_err(value_error)?;
        let finals = out
            .final_observations
            .iter()
            .enumerate()
            .filter_map(|(i, o)| o.as_ref().map(|o| (i, f32_bytes(py, o))))
            .collect();
        Ok((
            f32_bytes(py, &out.observations),
            PyBytes::new(py, bytemuck::cast_slice(&out.rewards)),
            out.terminated,
            out.truncated,
            finals,
        ))
    }

    /// Every copy's action mask, N × n flags, if the env has masks.
    fn action_masks(&self) -> PyResult<Option<Vec<bool>>> {
        self.envs.action_masks().map_err(value_error)
    }
}

/// Every registered env id with its spaces as JSON: `(id, observation space, action space)`.
#[pyfunction]
fn registered_envs() -> Vec<(String, String, String)> {
    env::registered()
        .iter()
        .filter_map(|info| {
            let env = env::make(info.id).ok()?;
            Some((
                info.id.to_string(),
                json(env.observation_space()),
                json(env.action_space()),
            ))
        })
        .collect()
}

/// A checkpoint's metadata (algorithm, env spec, spaces, config, steps, seed, ...) as JSON
/// strings by key, read without building the agent.
#[pyfunction]
fn checkpoint_metadata(path: PathBuf) -> PyResult<std::collections::BTreeMap<String, String>> {
    let metadata = crate::checkpoint::Checkpoint::read_metadata(&path).map_err(value_error)?;
    Ok(metadata.entries().clone())
}

/// The Space JSON round trip, for the package's tests of its space conversion.
#[pyfunction]
fn space_json(text: &str) -> PyResult<String> {
    let space: Space = serde_json::from_str(text).map_err(value_error)?;
    Ok(json(&space))
}

/// The training loop's events as calls of a Python function with one dict: `{"event":
/// "episode" | "evaluation" | "checkpoint", "step": …, …}`. The function returning `False`
/// ends the run as finished (as a built-in stopping rule does); an exception it raises
/// interrupts the run (a resumable checkpoint is written) and is raised again by `train`.
struct PyCallback {
    function: Py<PyAny>,
    error: Arc<Mutex<Option<PyErr>>>,
    stop: Arc<AtomicBool>,
}

impl PyCallback {
    fn call(&self, fill: impl FnOnce(&Bound<'_, PyDict>) -> PyResult<()>) -> Control {
        Python::attach(|py| {
            let event = PyDict::new(py);
            let outcome = fill(&event).and_then(|()| self.function.bind(py).call1((event,)));
            match outcome {
                Ok(value)
                    if value.is_instance_of::<pyo3::types::PyBool>()
                        && !value.is_truthy().unwrap_or(true) =>
                {
                    Control::Stop("the Python callback returned False".into())
                }
                Ok(_) => Control::Continue,
                Err(e) => {
                    self.error.lock().expect("not poisoned").get_or_insert(e);
                    self.stop.store(true, Ordering::SeqCst);
                    Control::Continue
                }
            }
        })
    }
}

impl Callback for PyCallback {
    fn on_episode_end(&mut self, row: &MetricsRow) -> Control {
        self.call(|e| {
            e.set_item("event", "episode")?;
            e.set_item("step", row.step)?;
            e.set_item("episode", row.episode)?;
            e.set_item("return", row.episode_return)?;
            e.set_item("length", row.length)
        })
    }

    fn on_evaluation(&mut self, evaluation: &EvaluationView<'_>) -> Control {
        self.call(|e| {
            e.set_item("event", "evaluation")?;
            e.set_item("step", evaluation.step)?;
            e.set_item("mean", evaluation.result.mean)?;
            e.set_item("std", evaluation.result.std)?;
            e.set_item("previous_best", evaluation.previous_best)
        })
    }

    fn on_checkpoint(&mut self, step: u64, dir: &Path) -> Control {
        self.call(|e| {
            e.set_item("event", "checkpoint")?;
            e.set_item("step", step)?;
            e.set_item("dir", dir)
        })
    }
}

/// Trains a new run (`settings`, claiming `out`) or resumes the run in `out`, with the GIL
/// released, the Python `callback` called at the loop's events, and SIGINT (Ctrl-C) stopping
/// the run after the current step with a resumable checkpoint, as `cinder train` does: the
/// current policy is then saved as the final checkpoint and `KeyboardInterrupt` raised.
fn train_with(
    py: Python<'_>,
    settings: RunSettings,
    out: PathBuf,
    resume: bool,
    overwrite: bool,
    callback: Option<Py<PyAny>>,
) -> PyResult<String> {
    let stop = Arc::new(AtomicBool::new(false));
    let error = Arc::new(Mutex::new(None));
    let callback = callback.map(|function| PyCallback {
        function,
        error: Arc::clone(&error),
        stop: Arc::clone(&stop),
    });
    // Python's own SIGINT handler still runs after this one (signal-hook chains it), so the
    // interpreter sees the Ctrl-C too once the loop has stopped.
    let sigint = signal_hook::flag::register(signal_hook::consts::SIGINT, Arc::clone(&stop)).ok();
    let flag = Arc::clone(&stop);
    // A panic (a bug of cinder's) becomes a CinderError, not an abort of the interpreter.
    let outcome = py.detach(|| {
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let (agent, outcome) = run::execute(&settings, &out, resume, overwrite, |t| {
                let t = t.stop_flag(flag);
                match callback {
                    Some(c) => t.callback(c),
                    None => t,
                }
            })?;
            match outcome {
                Ok(report) => Ok(run::report_json(&settings, &report, &out).to_string()),
                Err(e @ Error::Interrupted { .. }) => {
                    agent.save(&out.join(FINAL_CHECKPOINT))?;
                    Err(e)
                }
                Err(e) => Err(e),
            }
        }))
    });
    if let Some(id) = sigint {
        signal_hook::low_level::unregister(id);
    }
    if let Some(e) = error.lock().expect("not poisoned").take() {
        return Err(e);
    }
    let outcome = outcome.map_err(|panic| {
        let what = panic
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| panic.downcast_ref::<&str>().copied())
            .unwrap_or("a panic");
        value_error(format!(
            "internal error (a bug of cinder's, please report it): {what}"
        ))
    })?;
    match outcome {
        Ok(report) => Ok(report),
        Err(e @ Error::Interrupted { .. }) => {
            // Raises the KeyboardInterrupt of a Ctrl-C (Python's handler saw it too).
            py.check_signals()?;
            Err(pyo3::exceptions::PyKeyboardInterrupt::new_err(
                e.to_string(),
            ))
        }
        Err(e) => Err(value_error(e)),
    }
}

/// Trains a run: `request_json` holds the options of `cinder train` (algo, env, steps, seed,
/// preset, eval_freq, ...) as JSON, `agent_json` overrides of the `[agent]` settings; the run
/// directory `out` is claimed as the CLI claims it. Returns the CLI's report as JSON.
#[pyfunction]
#[pyo3(signature = (request_json, out, overwrite = false, agent_json = "{}", callback = None))]
fn train(
    py: Python<'_>,
    request_json: &str,
    out: PathBuf,
    overwrite: bool,
    agent_json: &str,
    callback: Option<Py<PyAny>>,
) -> PyResult<String> {
    let request: RunRequest = serde_json::from_str(request_json).map_err(value_error)?;
    let mut settings = run::resolve(request).map_err(value_error)?;
    apply_overrides(&mut settings.agent, agent_json)?;
    train_with(py, settings, out, false, overwrite, callback)
}

/// Resumes the run in `run_dir` from its last resumable checkpoint (`cinder train --resume`);
/// returns the report as JSON.
#[pyfunction]
#[pyo3(signature = (run_dir, callback = None))]
fn resume(py: Python<'_>, run_dir: PathBuf, callback: Option<Py<PyAny>>) -> PyResult<String> {
    let settings = RunSettings::read(&run_dir).map_err(value_error)?;
    train_with(py, settings, run_dir, true, false, callback)
}

/// A trained agent rebuilt from its checkpoint.
#[pyclass(name = "Agent", module = "cinder._cinder", unsendable)]
struct PyAgent {
    agent: Box<dyn Agent>,
}

#[pymethods]
impl PyAgent {
    /// Loads any cinder checkpoint.
    #[new]
    fn new(path: PathBuf) -> PyResult<Self> {
        let agent = crate::agent::load(&path, &Backend::Flex.device()).map_err(value_error)?;
        Ok(Self { agent })
    }

    /// The algorithm id.
    fn algorithm(&self) -> &'static str {
        self.agent.algorithm()
    }

    /// The observation space as cinder's JSON.
    fn observation_space(&self) -> String {
        json(self.agent.observation_space())
    }

    /// The action space as cinder's JSON.
    fn action_space(&self) -> String {
        json(self.agent.action_space())
    }

    /// Actions for `rows` observations given as float32 bytes (`rows × obs_dim`), as float32
    /// bytes (`rows × action_dim`; indices for Discrete).
    #[pyo3(signature = (observations, rows, deterministic = true))]
    fn predict<'py>(
        &mut self,
        py: Python<'py>,
        observations: &[u8],
        rows: usize,
        deterministic: bool,
    ) -> PyResult<Bound<'py, PyBytes>> {
        let values = f32_values(observations)?;
        let d = self.agent.observation_space().flat_dim();
        if rows == 0 || values.len() != rows * d {
            return Err(value_error(format!(
                "{} observation values for {rows} rows of {d}",
                values.len()
            )));
        }
        let mut actions = Vec::new();
        for o in values.chunks_exact(d) {
            actions.extend(
                self.agent
                    .act(o, deterministic)
                    .map_err(value_error)?
                    .to_vec(),
            );
        }
        Ok(f32_bytes(py, &actions))
    }

    /// The deterministic action with what the agent knows about it (`action`, and
    /// `q_values` or `mean` where it has them) as JSON, for one observation as float32 bytes.
    fn inspect(&mut self, observation: &[u8]) -> PyResult<String> {
        let values = f32_values(observation)?;
        let info = self.agent.inspect(&values).map_err(value_error)?;
        Ok(json(&info))
    }

    /// Writes the agent as a checkpoint.
    fn save(&self, path: PathBuf) -> PyResult<()> {
        self.agent.save(&path).map_err(value_error)
    }
}

/// The extension module.
#[pymodule]
fn _cinder(module: &Bound<'_, PyModule>) -> PyResult<()> {
    module.add("CinderError", module.py().get_type::<CinderError>())?;
    module.add_class::<PyEnv>()?;
    module.add_class::<PyVecEnv>()?;
    module.add_class::<PyAgent>()?;
    module.add_class::<rollout::PyRolloutWorker>()?;
    module.add_class::<rollout::PyImpalaLearner>()?;
    module.add_function(wrap_pyfunction!(train, module)?)?;
    module.add_function(wrap_pyfunction!(resume, module)?)?;
    module.add_function(wrap_pyfunction!(checkpoint_metadata, module)?)?;
    module.add_function(wrap_pyfunction!(registered_envs, module)?)?;
    module.add_function(wrap_pyfunction!(space_json, module)?)?;
    module.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
