//! Any Gymnasium environment behind [`Env`], through embedded CPython (feature `gymnasium`).
//!
//! `make("HalfCheetah-v5", &kwargs)` runs `gymnasium.make("HalfCheetah-v5", **kwargs)` in the
//! process's embedded interpreter and wraps the result: Box spaces (any shape, flattened, f32
//! observations, actions converted to the env's dtype) and Discrete spaces (shifted to start
//! at 0) map onto [`Space`]; any other space is an [`EnvError::UnsupportedSpace`]. `terminated`
//! and `truncated` pass through unchanged: the time limit is Gymnasium's own `TimeLimit`, and
//! `info` is dropped. In the registry and the CLI the env's id is `gym:<gymnasium id>`.
//!
//! Python packages come from the active virtualenv when `VIRTUAL_ENV` is set (its
//! site-packages go ahead of the interpreter's own on `sys.path`), else from the interpreter's. The GIL is taken
//! once per call and released after it, so other threads run Python between steps. A Python
//! exception becomes an [`EnvError::Python`] carrying its type and message. An exception in
//! `reset` (whose trait signature cannot fail) is kept and returned by the next `step`;
//! [`GymEnv::try_reset`] reports it at once.

use std::ffi::CString;

use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyBytes, PyTuple};

use super::{Action, Env, EnvError, EnvSpec, GYM_PREFIX, Kwargs, Space, Step};

/// The Python side of the bridge: each call from Rust is one call into this module, so a
/// step costs one Python function call plus the env's own work.
const BRIDGE: &str = r#"
import json, os, site, sys

venv = os.environ.get("VIRTUAL_ENV")
if venv:
    before = list(sys.path)
    site.addsitedir(os.path.join(
        venv, "lib", f"python{sys.version_info.major}.{sys.version_info.minor}", "site-packages"))
    added = [p for p in sys.path if p not in before]
    # Ahead of the interpreter's own site-packages, behind the standard library and PYTHONPATH,
    # where a virtualenv's interpreter puts them.
    first_site = next((i for i, p in enumerate(before) if p.endswith("site-packages")), len(before))
    sys.path[:] = before[:first_site] + added + before[first_site:]

try:
    import numpy as np
    import gymnasium as gym
    from gymnasium import spaces
except ImportError as e:
    raise ImportError(
        f"{e}; install Gymnasium with `pip install \"gymnasium[mujoco]==1.4.*\"` in the "
        f"virtualenv cinder runs in (VIRTUAL_ENV={venv!r}, Python {sys.version.split()[0]})"
    ) from e


def describe(space):
    if isinstance(space, spaces.Box):
        low = np.asarray(space.low, dtype=np.float32).ravel().tolist()
        high = np.asarray(space.high, dtype=np.float32).ravel().tolist()
        return ("box", [int(d) for d in space.shape], low, high, str(space.dtype))
    if isinstance(space, spaces.Discrete):
        return ("discrete", int(space.n), int(space.start))
    return ("unsupported", f"{type(space).__name__} {space}")


def make(env_id, kwargs_json, max_episode_steps):
    kwargs = json.loads(kwargs_json)
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    env = gym.make(env_id, **kwargs)
    limit = env.spec.max_episode_steps if env.spec is not None else None
    return env, describe(env.observation_space), describe(env.action_space), limit


def observation(obs):
    return np.ascontiguousarray(obs, dtype=np.float32).tobytes()


def reset(env, seed):
    obs, _info = env.reset(seed=seed)
    return observation(obs)


def step_box(env, action, dtype, shape):
    a = np.frombuffer(action, dtype=np.float32).astype(dtype).reshape(shape)
    obs, reward, terminated, truncated, _info = env.step(a)
    return observation(obs), float(reward), bool(terminated), bool(truncated)


def render(env):
    if env.render_mode != "rgb_array":
        return None
    frame = np.ascontiguousarray(env.render(), dtype=np.uint8)
    if frame.ndim != 3 or frame.shape[2] != 3:
        return None
    return frame.shape[1], frame.shape[0], frame.tobytes()


def unwrapped_attribute(env, name):
    return np.asarray(getattr(env.unwrapped, name), dtype=np.float64).ravel().tolist()


def random_loop(env_id, steps, seed):
    import time
    env = gym.make(env_id)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    # Drawn before the clock starts: `action_space.sample()` costs more than some envs' steps.
    actions = [env.action_space.sample() for _ in range(1024)]
    start = time.perf_counter()
    for t in range(steps):
        _obs, _reward, terminated, truncated, _info = env.step(actions[t % 1024])
        if terminated or truncated:
            env.reset()
    seconds = time.perf_counter() - start
    env.close()
    return seconds


def step_discrete(env, action):
    obs, reward, terminated, truncated, _info = env.step(action)
    return observation(obs), float(reward), bool(terminated), bool(truncated)
"#;

/// Serialises [`make`].
static MAKE_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The bridge module, imported once per process.
static BRIDGE_MODULE: PyOnceLock<Py<PyModule>> = PyOnceLock::new();

fn bridge(py: Python<'_>) -> PyResult<&Bound<'_, PyModule>> {
    BRIDGE_MODULE
        .get_or_try_init(py, || {
            let code = CString::new(BRIDGE).expect("the bridge source has no NUL byte");
            PyModule::from_code(
                py,
                &code,
                c"cinder_gymnasium_bridge.py",
                c"cinder_gymnasium_bridge",
            )
            .map(Bound::unbind)
        })
        .map(|module| module.bind(py))
}

/// A Python exception as an [`EnvError::Python`] for `env`.
fn python_error(py: Python<'_>, env: &str, error: PyErr) -> EnvError {
    let kind = error
        .get_type(py)
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "Exception".into());
    let message = error
        .value(py)
        .str()
        .map(|s| s.to_string())
        .unwrap_or_default();
    EnvError::Python {
        env: env.to_string(),
        message: format!("{kind}: {message}"),
    }
}

/// How a Python-side action is built from cinder's.
#[derive(Clone, Debug)]
enum ActionForm {
    /// A NumPy array of this dtype and shape.
    Box { dtype: String, shape: Vec<usize> },
    /// An integer, `start + index`.
    Discrete { start: i64 },
}

/// A Gymnasium environment made in the embedded interpreter.
pub struct GymEnv {
    env: Py<PyAny>,
    /// The bridge's `reset` and `step_box` / `step_discrete`, looked up once.
    reset_fn: Py<PyAny>,
    step_fn: Py<PyAny>,
    /// The full cinder id, `gym:<gymnasium id>`.
    id: String,
    kwargs: Kwargs,
    max_episode_steps: Option<usize>,
    observation_space: Space,
    /// Subtracted from a Discrete observation so that it starts at 0.
    observation_start: i64,
    action_space: Space,
    action_form: ActionForm,
    /// An exception raised by `reset`, returned by the next `step`.
    pending_error: Option<EnvError>,
    needs_reset: bool,
}

/// Makes `gymnasium.make(gym_id, **kwargs)`, its time limit Gymnasium's own (or
/// `max_episode_steps` when given). `gym_id` is the Gymnasium id, without [`GYM_PREFIX`].
pub fn make(
    gym_id: &str,
    kwargs: &Kwargs,
    max_episode_steps: Option<usize>,
) -> Result<GymEnv, EnvError> {
    let id = format!("{GYM_PREFIX}{gym_id}");
    let kwargs_json = serde_json::to_string(kwargs).map_err(|e| EnvError::InvalidArgument {
        env: id.clone(),
        message: e.to_string(),
    })?;
    // Concurrent first imports of an env's module race in Gymnasium's registry (a KeyError
    // from importlib, seen with parallel tests): one `make` at a time. Taken before the GIL,
    // so a thread waiting here holds nothing Python needs.
    let _one_at_a_time = MAKE_LOCK
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    Python::attach(|py| {
        let fail = |e: PyErr| python_error(py, &id, e);
        let module = bridge(py).map_err(fail)?;
        let made = module
            .getattr("make")
            .and_then(|f| f.call1((gym_id, kwargs_json, max_episode_steps)))
            .map_err(fail)?;
        let made = made.cast::<PyTuple>().map_err(|e| fail(e.into()))?;
        let env = made.get_item(0).map_err(fail)?;
        // Whatever fails from here on, the Python env is closed, not leaked.
        let built = (|| {
            let (observation_space, observation_start) =
                space_of(&id, "observation", &made.get_item(1).map_err(fail)?)?;
            let action_description = made.get_item(2).map_err(fail)?;
            let (action_space, action_start) = space_of(&id, "action", &action_description)?;
            let limit: Option<usize> = made.get_item(3).and_then(|l| l.extract()).map_err(fail)?;
            if limit.is_none() {
                // Evaluation runs episodes to their end: one that never ends would hang it.
                return Err(EnvError::InvalidArgument {
                    env: id.clone(),
                    message: "has no time limit (its spec's max_episode_steps is None), so an \
                              episode that never terminates would never end; give one with \
                              --env-kwargs '{\"max_episode_steps\": N}'"
                        .into(),
                });
            }
            let action_form = match &action_space {
                Space::Box { shape, .. } => ActionForm::Box {
                    dtype: action_description
                        .get_item(4)
                        .and_then(|d| d.extract())
                        .map_err(fail)?,
                    shape: shape.clone(),
                },
                Space::Discrete(_) => ActionForm::Discrete {
                    start: action_start,
                },
            };
            let step_name = match action_form {
                ActionForm::Box { .. } => "step_box",
                ActionForm::Discrete { .. } => "step_discrete",
            };
            Ok(GymEnv {
                env: env.clone().unbind(),
                reset_fn: module.getattr("reset").map_err(fail)?.unbind(),
                step_fn: module.getattr(step_name).map_err(fail)?.unbind(),
                id: id.clone(),
                kwargs: kwargs.clone(),
                max_episode_steps: limit,
                observation_space,
                observation_start,
                action_space,
                action_form,
                pending_error: None,
                needs_reset: true,
            })
        })();
        if built.is_err() {
            let _ = env.call_method0("close");
        }
        built
    })
}

/// Reads a space description from the bridge's `describe`: the space and, for Discrete, its
/// start.
fn space_of(
    id: &str,
    role: &str,
    description: &Bound<'_, PyAny>,
) -> Result<(Space, i64), EnvError> {
    let py = description.py();
    let fail = |e: PyErr| python_error(py, id, e);
    let kind: String = description
        .get_item(0)
        .and_then(|k| k.extract())
        .map_err(fail)?;
    match kind.as_str() {
        "box" => {
            let shape: Vec<usize> = description
                .get_item(1)
                .and_then(|s| s.extract())
                .map_err(fail)?;
            let low: Vec<f32> = description
                .get_item(2)
                .and_then(|s| s.extract())
                .map_err(fail)?;
            let high: Vec<f32> = description
                .get_item(3)
                .and_then(|s| s.extract())
                .map_err(fail)?;
            if low.is_empty()
                || low.len() != high.len()
                || low.len() != shape.iter().product::<usize>()
            {
                return Err(EnvError::UnsupportedSpace {
                    env: id.to_string(),
                    role: role.to_string(),
                    space: format!("Box of shape {shape:?} with {} bounds", low.len()),
                });
            }
            checked(id, role, Space::Box { low, high, shape }, 0)
        }
        "discrete" => {
            let n: usize = description
                .get_item(1)
                .and_then(|s| s.extract())
                .map_err(fail)?;
            let start: i64 = description
                .get_item(2)
                .and_then(|s| s.extract())
                .map_err(fail)?;
            if n == 0 {
                return Err(EnvError::UnsupportedSpace {
                    env: id.to_string(),
                    role: role.to_string(),
                    space: "Discrete(0)".into(),
                });
            }
            checked(id, role, Space::Discrete(n), start)
        }
        _ => Err(EnvError::UnsupportedSpace {
            env: id.to_string(),
            role: role.to_string(),
            space: description
                .get_item(1)
                .and_then(|s| s.extract::<String>())
                .unwrap_or_else(|_| "an unknown space".into()),
        }),
    }
}

/// Puts `dir` first on Python's `sys.path`, so that `gym:my_module:MyEnv-v0` can import a
/// module of the user's own that registers envs (as `PYTHONPATH` does for a new process).
pub fn prepend_python_path(dir: &std::path::Path) -> Result<(), EnvError> {
    Python::attach(|py| {
        let fail = |e: PyErr| python_error(py, "gym:", e);
        bridge(py).map_err(fail)?;
        let path = py
            .import("sys")
            .and_then(|sys| sys.getattr("path"))
            .map_err(fail)?;
        path.call_method1("insert", (0, dir.to_string_lossy().into_owned()))
            .map_err(fail)?;
        Ok(())
    })
}

/// Seconds the same random-action loop as `cinder bench envs` takes in Python alone
/// (`gymnasium.make(gym_id)`, `step` with 1,024 actions from `action_space.sample()` drawn
/// beforehand and cycled, `reset` at episode ends): the baseline the bridge's per-step
/// overhead is measured against.
pub fn python_random_loop_seconds(gym_id: &str, steps: u64, seed: u64) -> Result<f64, EnvError> {
    let id = format!("{GYM_PREFIX}{gym_id}");
    Python::attach(|py| {
        let fail = |e: PyErr| python_error(py, &id, e);
        bridge(py)
            .and_then(|m| m.getattr("random_loop"))
            .and_then(|f| f.call1((gym_id, steps, seed)))
            .and_then(|t| t.extract())
            .map_err(fail)
    })
}

/// `space` with `start` if cinder's limits accept it ([`Space::check`]: sizes, bounds).
fn checked(id: &str, role: &str, space: Space, start: i64) -> Result<(Space, i64), EnvError> {
    space
        .check()
        .map_err(|message| EnvError::UnsupportedSpace {
            env: id.to_string(),
            role: role.to_string(),
            space: message,
        })?;
    Ok((space, start))
}

impl GymEnv {
    /// `env.unwrapped.<name>` as a flat f64 vector (e.g. `"state"` of the classic-control
    /// envs, to compare them with cinder's ports).
    pub fn unwrapped_attribute(&self, name: &str) -> Result<Vec<f64>, EnvError> {
        Python::attach(|py| {
            let fail = |e: PyErr| python_error(py, &self.id, e);
            bridge(py)
                .and_then(|m| m.getattr("unwrapped_attribute"))
                .and_then(|f| f.call1((self.env.bind(py), name)))
                .and_then(|v| v.extract())
                .map_err(fail)
        })
    }

    /// `reset`, with a Python exception returned as an error rather than kept for `step`.
    pub fn try_reset(&mut self, seed: Option<u64>) -> Result<Vec<f32>, EnvError> {
        self.pending_error = None;
        let result = Python::attach(|py| {
            let fail = |e: PyErr| python_error(py, &self.id, e);
            let bytes = self
                .reset_fn
                .bind(py)
                .call1((self.env.bind(py), seed))
                .map_err(fail)?;
            self.observation(py, &bytes)
        });
        self.needs_reset = result.is_err();
        result
    }

    /// The observation in the bridge's bytes, checked against the observation space.
    fn observation(&self, py: Python<'_>, bytes: &Bound<'_, PyAny>) -> Result<Vec<f32>, EnvError> {
        let bytes = bytes
            .cast::<PyBytes>()
            .map_err(|e| python_error(py, &self.id, e.into()))?
            .as_bytes();
        let mut obs: Vec<f32> = bytes
            .chunks_exact(4)
            .map(|c| f32::from_ne_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        let expected = self.observation_space.flat_dim();
        if obs.len() != expected {
            return Err(EnvError::Python {
                env: self.id.clone(),
                message: format!(
                    "the env returned an observation of {} values; its observation space {} has {expected}",
                    obs.len(),
                    self.observation_space
                ),
            });
        }
        if let Space::Discrete(_) = self.observation_space {
            obs[0] -= self.observation_start as f32;
        }
        Ok(obs)
    }
}

impl Env for GymEnv {
    fn spec(&self) -> EnvSpec {
        EnvSpec {
            id: self.id.clone(),
            kwargs: self.kwargs.clone(),
            max_episode_steps: self.max_episode_steps,
            history_window: None,
            observation_mask: None,
        }
    }

    crate::env::spaces_in_fields!();

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        match self.try_reset(seed) {
            Ok(obs) => obs,
            Err(error) => {
                self.pending_error = Some(error);
                vec![0.0; self.observation_space.flat_dim()]
            }
        }
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        if let Some(error) = self.pending_error.take() {
            return Err(error);
        }
        if self.needs_reset {
            return Err(EnvError::NeedsReset);
        }
        self.action_space.validate(action)?;
        let result = Python::attach(|py| {
            let fail = |e: PyErr| python_error(py, &self.id, e);
            let step = self.step_fn.bind(py);
            let env = self.env.bind(py);
            let out = match (&self.action_form, action) {
                (ActionForm::Box { dtype, shape }, Action::Continuous(values)) => {
                    let raw: Vec<u8> = values.iter().flat_map(|v| v.to_ne_bytes()).collect();
                    step.call1((env, PyBytes::new(py, &raw), dtype.as_str(), shape.clone()))
                }
                (ActionForm::Discrete { start }, Action::Discrete(index)) => {
                    step.call1((env, start + *index as i64))
                }
                (_, action) => {
                    return Err(EnvError::ActionKind {
                        space: self.action_space.to_string(),
                        got: action.kind(),
                    });
                }
            }
            .map_err(fail)?;
            let out = out.cast::<PyTuple>().map_err(|e| fail(e.into()))?;
            let observation = self.observation(py, &out.get_item(0).map_err(fail)?)?;
            let (reward, terminated, truncated): (f64, bool, bool) = (
                out.get_item(1).and_then(|v| v.extract()).map_err(fail)?,
                out.get_item(2).and_then(|v| v.extract()).map_err(fail)?,
                out.get_item(3).and_then(|v| v.extract()).map_err(fail)?,
            );
            Ok(Step {
                observation,
                reward,
                terminated,
                truncated,
            })
        });
        match &result {
            Ok(step) => self.needs_reset = step.done(),
            Err(_) => self.needs_reset = true,
        }
        result
    }

    fn render(&self) -> Option<super::Frame> {
        // Gymnasium's own frame, when the env was made with `render_mode="rgb_array"`.
        Python::attach(|py| {
            let drawn = bridge(py)
                .and_then(|m| m.getattr("render"))
                .and_then(|f| f.call1((self.env.bind(py),)))
                .ok()?;
            let (width, height, pixels): (usize, usize, Vec<u8>) = drawn.extract().ok()?;
            (pixels.len() == width * height * 3).then_some(super::Frame {
                width,
                height,
                pixels,
            })
        })
    }
}

impl Drop for GymEnv {
    fn drop(&mut self) {
        // `env.close()` frees renderers and simulator state; an exception there has nowhere
        // to go and is dropped.
        Python::attach(|py| {
            let _ = self.env.bind(py).call_method0("close");
        });
    }
}
