"""cinder from Python: cinder's environments (Rust ports of Gymnasium's classic control, toy
text and memory tasks) as Gymnasium envs, and vector envs that step every copy in Rust.

    import cinder, gymnasium
    env = cinder.make("CartPole-v1")                 # a gymnasium.Env
    envs = cinder.make_vec("CartPole-v1", 8)         # a gymnasium.vector.VectorEnv
    env = gymnasium.make("cinder/CartPole-v1")       # every id, registered on import
    env = gymnasium.make("cinder:cinder/CartPole-v1")  # without importing cinder first

Observations are float32 NumPy arrays (an int for a Discrete observation space), rewards
Python floats, and `step` returns `(obs, reward, terminated, truncated, info)`.

    run = cinder.train("ppo", "CartPole-v1", steps=50_000, out="runs/ppo")  # cinder's loop
    agent = cinder.load(run.checkpoint)
    action = agent.predict(obs)
"""

import json
import warnings

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _cinder
from ._cinder import CinderError

__version__ = _cinder.__version__
__all__ = ["CinderError", "CinderEnv", "CinderVecEnv", "make", "make_vec", "env_ids", "train", "resume", "load",
           "Run", "Agent"]


def _space(text):
    """A Gymnasium space from cinder's space JSON."""
    value = json.loads(text)
    if "Discrete" in value:
        return spaces.Discrete(int(value["Discrete"]))
    box = value["Box"]
    low = np.array([float(v) for v in box["low"]], dtype=np.float32).reshape(box["shape"])
    high = np.array([float(v) for v in box["high"]], dtype=np.float32).reshape(box["shape"])
    return spaces.Box(low=low, high=high, dtype=np.float32)


def _kwargs_json(kwargs):
    return json.dumps(kwargs, sort_keys=True)


def _action_bytes(space, action, n=None):
    """Actions as the float32 bytes the Rust side reads (indices for Discrete)."""
    array = np.asarray(action, dtype=np.float32)
    if n is not None:
        per_copy = 1 if isinstance(space, spaces.Discrete) else int(np.prod(space.shape))
        if array.size != n * per_copy:
            raise ValueError(
                f"a batch of {array.size} action values for {n} copies of {per_copy} each")
    return np.ascontiguousarray(array).tobytes()


class CinderEnv(gym.Env):
    """One cinder env behind Gymnasium's `Env` interface."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, id, render_mode=None, **kwargs):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: cinder envs draw rgb_array frames")
        self._env = _cinder.Env(id, _kwargs_json(kwargs))
        self.observation_space = _space(self._env.observation_space())
        self.action_space = _space(self._env.action_space())
        self._discrete_obs = isinstance(self.observation_space, spaces.Discrete)
        self.cinder_id = id
        self.render_mode = render_mode
        self.metadata = {"render_modes": ["rgb_array"], "render_fps": self._env.render_fps()}

    def render(self):
        """With `render_mode="rgb_array"`: the current state as a `(height, width, 3)` uint8
        array drawn as Gymnasium draws it (None for envs that do not draw themselves, and
        before the first reset)."""
        if self.render_mode != "rgb_array":
            return None
        frame = self._env.render()
        if frame is None:
            return None
        width, height, data = frame
        return np.frombuffer(data, dtype=np.uint8).reshape(height, width, 3).copy()

    def _obs(self, data):
        obs = np.frombuffer(data, dtype=np.float32)
        if self._discrete_obs:
            return int(obs[0])
        return obs.reshape(self.observation_space.shape).copy()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        info = {}
        obs = self._obs(self._env.reset(seed))
        mask = self._env.action_mask()
        if mask is not None:
            info["action_mask"] = np.array(mask, dtype=bool)
        return obs, info

    def step(self, action):
        data, reward, terminated, truncated = self._env.step(
            _action_bytes(self.action_space, action))
        info = {}
        mask = self._env.action_mask()
        if mask is not None:
            info["action_mask"] = np.array(mask, dtype=bool)
        return self._obs(data), float(reward), bool(terminated), bool(truncated), info

    def action_masks(self):
        """The valid actions of the current state (sb3-contrib's MaskablePPO reads this)."""
        mask = self._env.action_mask()
        return None if mask is None else np.array(mask, dtype=bool)


class CinderVecEnv(VectorEnv):
    """`num_envs` copies stepped as one batch in Rust (optionally on `threads` threads), with
    Gymnasium 1.x's same-step autoreset: a copy whose episode ends is reset in that step, its
    row of the observations starts the next episode, and `info["final_obs"][i]` (with
    `info["_final_obs"][i]` True) holds the finished episode's last observation."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, id, num_envs, threads=1, **kwargs):
        self._envs = _cinder.VecEnv(id, int(num_envs), _kwargs_json(kwargs), int(threads))
        self.num_envs = int(num_envs)
        self.single_observation_space = _space(self._envs.observation_space())
        self.single_action_space = _space(self._envs.action_space())
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._discrete_obs = isinstance(self.single_observation_space, spaces.Discrete)
        self.cinder_id = id

    def _obs(self, data):
        obs = np.frombuffer(data, dtype=np.float32)
        if self._discrete_obs:
            return obs.astype(np.int64)
        return obs.reshape((self.num_envs,) + self.single_observation_space.shape).copy()

    def reset(self, *, seed=None, options=None):
        if isinstance(seed, (list, tuple)):
            raise ValueError("cinder seeds copy i with seed + i: give one int")
        return self._obs(self._envs.reset(seed)), {}

    def step(self, actions):
        data, rewards, terminated, truncated, finals = self._envs.step(
            _action_bytes(self.single_action_space, actions, self.num_envs))
        info = {}
        if finals:
            final_obs = np.empty(self.num_envs, dtype=object)
            has_final = np.zeros(self.num_envs, dtype=bool)
            for i, obs in finals:
                obs = np.frombuffer(obs, dtype=np.float32)
                final_obs[i] = int(obs[0]) if self._discrete_obs else obs.copy()
                has_final[i] = True
            info = {"final_obs": final_obs, "_final_obs": has_final}
        return (self._obs(data), np.frombuffer(rewards, dtype=np.float64).copy(),
                np.array(terminated, dtype=bool), np.array(truncated, dtype=bool), info)

    def action_masks(self):
        """Every copy's valid actions, `num_envs × n`, or None."""
        masks = self._envs.action_masks()
        if masks is None:
            return None
        return np.array(masks, dtype=bool).reshape(self.num_envs, -1)


def make(id, **kwargs):
    """A cinder env by id (`CartPole-v1`, `RepeatPreviousEasy-v0`, ...), time limit included,
    with keyword arguments as `gymnasium.make`'s (`is_slippery=False` for FrozenLake, ...)."""
    return CinderEnv(id, **kwargs)


def make_vec(id, num_envs, threads=1, **kwargs):
    """`num_envs` copies of a cinder env stepped in Rust (see `CinderVecEnv`)."""
    return CinderVecEnv(id, num_envs, threads=threads, **kwargs)


def env_ids():
    """Every registered cinder env id."""
    return [id for id, _, _ in _cinder.registered_envs()]


class Run:
    """A finished training run: its report (the CLI's JSON line) and files."""

    def __init__(self, report):
        self.report = report
        self.checkpoint = report["checkpoint"]
        self.best_checkpoint = report.get("best_checkpoint")
        self.metrics_path = report["metrics"]
        self.eval_mean = report.get("eval_mean")
        self.best_eval_mean = report.get("best_eval_mean")
        self.steps = report["steps"]

    def metrics(self):
        """The rows of metrics.csv as dicts (numbers as floats; empty cells None)."""
        import csv
        with open(self.metrics_path) as f:
            rows = list(csv.DictReader(f))
        def value(v):
            try:
                return float(v) if v != "" else None
            except ValueError:
                return v
        return [{k: value(v) for k, v in row.items()} for row in rows]

    def __repr__(self):
        return f"Run(steps={self.steps}, eval_mean={self.eval_mean}, checkpoint={self.checkpoint!r})"


# Keyword arguments of `train` that are options of the run (`cinder train`'s flags), not
# `[agent]` settings.
_RUN_OPTIONS = frozenset({"backend", "save_replay", "tensorboard", "stop_at_return",
                          "stop_after_no_improvement", "on_nan", "mask", "window",
                          "env_kwargs", "demos", "video_every"})


def _training_env(env, max_episode_steps):
    """The id cinder's loop makes `env` by (with the env's keyword arguments, if any): a
    cinder id or `gym:` id as given; a Gymnasium env made from a registered id as that id
    with its spec's arguments; a factory (a callable returning a fresh `gymnasium.Env`)
    registered with Gymnasium under `cinder-user/<name>-v0`, so the loop can make the training
    and evaluation envs it needs."""
    if isinstance(env, str):
        return env, None
    if isinstance(env, gym.Env):
        spec = env.spec
        if spec is not None and spec.id in gym.registry:
            kwargs = dict(spec.kwargs)
            if spec.max_episode_steps is not None:
                kwargs["max_episode_steps"] = spec.max_episode_steps
            return GYM_PREFIX + spec.id, kwargs
        # An instance of the user's own: training and evaluation each step a deep copy of it
        # (the instance itself is left as it is).
        import copy
        try:
            copy.deepcopy(env)
        except Exception as e:
            raise CinderError(
                f"{env} cannot be copied ({type(e).__name__}: {e}), and training and evaluation "
                "each need their own env; pass a factory instead: "
                "cinder.train(algo, lambda: MyEnv(...), max_episode_steps=N)") from e
        template = env

        def copies():
            return copy.deepcopy(template)

        copies.__name__ = type(env).__name__
        env = copies
    if callable(env):
        import re
        name = re.sub(r"[^A-Za-z0-9_]", "_", getattr(env, "__name__", type(env).__name__))
        if name == "_lambda_":
            name = "lambda"
        env_id = f"cinder-user/{name}-v0"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "Overriding environment ...": meant
            gym.register(env_id, entry_point=env, max_episode_steps=max_episode_steps)
        return GYM_PREFIX + env_id, None
    raise CinderError(f"env must be an id, a gymnasium.Env or a factory of them, not {env!r}")


GYM_PREFIX = "gym:"


def train(algo, env="CartPole-v1", steps=None, seed=None, preset=None, out=None,
          overwrite=False, eval_freq=None, checkpoint_freq=None, callback=None,
          max_episode_steps=None, **agent):
    """Trains with cinder's loop, as `cinder train` does: `algo` on `env` — a cinder env id,
    a Gymnasium id as `gym:<id>`, a `gymnasium.Env` made from a registered id, or a factory
    returning a fresh `gymnasium.Env` (registered with Gymnasium under `cinder-user/<name>-v0`
    with `max_episode_steps`; cinder's loop makes its training and evaluation envs from it, in
    this process: to resume such a run, register it again first) — from the embedded preset
    for them (or the file `preset`, or the defaults), `steps` env
    steps, `agent` keyword arguments overriding the preset's `[agent]` table (except the run
    options of `cinder train`'s flags: `save_replay`, `stop_at_return`,
    `stop_after_no_improvement`, `tensorboard`, `on_nan`, `backend`, `env_kwargs`, `mask`,
    `window`, `demos`, `video_every`). Writes the run
    directory `out` (default `runs/<algo>-<env>-s<seed>`; an earlier run there is an error
    unless `overwrite`), with a resumable checkpoint every `checkpoint_freq` steps (default
    10,000). Returns a `Run`. The GIL is released while it trains.

    `callback(event)` is called with a dict at every episode end (`{"event": "episode",
    "step", "episode", "return", "length"}`), evaluation (`"evaluation"`: `"step"`, `"mean"`,
    `"std"`, `"previous_best"`) and resumable checkpoint (`"checkpoint"`: `"step"`, `"dir"`).
    Returning `False` ends the run as finished; an exception interrupts it after the current
    step with a resumable checkpoint and is raised again here. Ctrl-C does the same with
    `KeyboardInterrupt`; `cinder.resume(out)` continues the run, to the same numbers as an
    uninterrupted one."""
    env, env_kwargs = _training_env(env, max_episode_steps)
    if env_kwargs and "env_kwargs" not in agent:
        agent["env_kwargs"] = env_kwargs
    request = {"algo": algo, "env": env, "steps": steps, "seed": seed,
               "preset": None if preset is None else str(preset), "eval_freq": eval_freq,
               "checkpoint_freq": checkpoint_freq}
    for key in _RUN_OPTIONS.intersection(agent):
        request[key] = agent.pop(key)
    if isinstance(request.get("env_kwargs"), dict):
        request["env_kwargs"] = json.dumps(request["env_kwargs"])
    for key in ("tensorboard", "demos"):
        if request.get(key) is not None:
            request[key] = str(request[key])
    request = {k: v for k, v in request.items() if v is not None}
    if out is None:
        out = f"runs/{algo}-{env.replace(':', '-').replace('/', '-')}-s{seed or 0}"
    report = _cinder.train(json.dumps(request), str(out), bool(overwrite), json.dumps(agent),
                           callback)
    return Run(json.loads(report))


def resume(run_dir, callback=None):
    """Continues the run in `run_dir` from its last resumable checkpoint (`cinder train
    --resume`), with the same `callback` events as `train`. Returns a `Run`."""
    return Run(json.loads(_cinder.resume(str(run_dir), callback)))


class Agent:
    """A cinder agent rebuilt from any of its checkpoints (`cinder.load`)."""

    def __init__(self, path):
        self._agent = _cinder.Agent(str(path))
        #: The checkpoint's metadata: JSON values parsed (config, env spec, spaces, step, ...).
        self.metadata = {}
        for key, value in _cinder.checkpoint_metadata(str(path)).items():
            try:
                self.metadata[key] = json.loads(value)
            except ValueError:
                self.metadata[key] = value
        self.algorithm = self._agent.algorithm()
        self.observation_space = _space(self._agent.observation_space())
        self.action_space = _space(self._agent.action_space())

    def predict(self, observation, deterministic=True):
        """The action for one observation, or an array of actions for a batch of them (the
        agent's mode when `deterministic`, else a sample)."""
        obs = np.asarray(observation, dtype=np.float32)
        space = self.observation_space
        width = 1 if isinstance(space, spaces.Discrete) else int(np.prod(space.shape))
        single = obs.size == width
        rows = 1 if single else obs.shape[0]
        data = self._agent.predict(np.ascontiguousarray(obs).tobytes(), rows, bool(deterministic))
        actions = np.frombuffer(data, dtype=np.float32)
        if isinstance(self.action_space, spaces.Discrete):
            actions = actions.astype(np.int64)
            return int(actions[0]) if single else actions
        actions = actions.reshape((rows,) + self.action_space.shape)
        return actions[0].copy() if single else actions.copy()

    def _inspect(self, observation):
        obs = np.ascontiguousarray(np.asarray(observation, dtype=np.float32))
        return json.loads(self._agent.inspect(obs.tobytes()))

    def q_values(self, observation):
        """The Q-value of each action for one observation (value-based agents), or None."""
        q = self._inspect(observation).get("q_values")
        return None if q is None else np.array(q, dtype=np.float32)

    def mean(self, observation):
        """The policy's mean action before clipping (Gaussian and deterministic policies), or
        None."""
        m = self._inspect(observation).get("mean")
        return None if m is None else np.array(m, dtype=np.float32)

    def save(self, path):
        """Writes the agent as a checkpoint."""
        self._agent.save(str(path))


def load(path):
    """The agent in a cinder checkpoint (`.safetensors`)."""
    return Agent(path)


def _make_for_gym(cinder_id, **kwargs):
    return CinderEnv(cinder_id, **kwargs)


def register_envs():
    """Registers every cinder id with Gymnasium as `cinder/<id>` (done on import). The time
    limit is cinder's own, so Gymnasium adds none."""
    for id in env_ids():
        name = f"cinder/{id}"
        if name not in gym.registry:
            gym.register(id=name, entry_point=_make_for_gym, kwargs={"cinder_id": id},
                         max_episode_steps=None, disable_env_checker=False)


register_envs()
