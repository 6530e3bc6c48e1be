"""cinder past one machine, on Ray (`pip install ".[ray]"`): Ray does the distributing, cinder
the learning.

- `sweep`: training runs (seeds × a grid or search space of `[agent]` settings) as Ray Tune
  trials. Each trial is `cinder.train` in a Tune worker; every evaluation is reported to Tune
  (`step`, `eval_mean`, `eval_std`) and every resumable checkpoint of cinder's goes with it, so
  that Tune's fault tolerance restarts a failed trial from its last checkpoint with
  `cinder.resume` — to the same weights as an uninterrupted run.
- `impala`: IMPALA (Espeholt et al. 2018) with rollout workers as Ray actors. Each actor holds
  a cinder vector env and a copy of the policy, is sent the learner's weights (checkpoint
  bytes, through Ray's object store) and returns fixed-length rollouts with the behaviour
  policy's log-probabilities and the version of the weights that acted; the learner (in the
  driver) makes one REINFORCE update with V-trace per rollout as it arrives. A dead actor is
  replaced and the run goes on.

    import cinder.ray
    rows = cinder.ray.sweep("ppo", "CartPole-v1", seeds=[0, 1, 2], steps=100_000)
    result = cinder.ray.impala("CartPole-v1", actors=2, steps=200_000)
"""

import json
import os
import shutil
import signal
import tempfile
import time
import warnings

import numpy as np
import ray
from ray import tune

from . import _cinder

__all__ = ["sweep", "impala", "RolloutActor", "init_local"]


def init_local(num_cpus=None):
    """A local Ray cluster on 127.0.0.1 (no dashboard, no usage reports), unless Ray is up."""
    if not ray.is_initialized():
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        ray.init(num_cpus=num_cpus, include_dashboard=False, _node_ip_address="127.0.0.1",
                 log_to_driver=False, configure_logging=False)


# --- Sweeps on Ray Tune -------------------------------------------------------------------

def _snapshot(run_dir):
    """A copy of a run directory's resumable state (settings, metrics, latest checkpoint
    and best model), for Tune to persist."""
    snapshot = tempfile.mkdtemp(prefix="cinder-tune-")
    for name in os.listdir(run_dir):
        if name == ".lock" or name == "model.safetensors":
            continue
        source = os.path.join(run_dir, name)
        if os.path.isdir(source):
            shutil.copytree(source, os.path.join(snapshot, name))
        else:
            shutil.copy2(source, os.path.join(snapshot, name))
    return snapshot


def _trial(config):
    """One Tune trial: a cinder run, resumed from Tune's checkpoint when it is restarted."""
    import cinder

    # Beside Tune's own files for the trial in the storage path (shared storage on a
    # cluster), not in Ray's session directory, which goes when Ray stops.
    context = tune.get_context()
    run_dir = os.path.join(config["_storage"], context.get_experiment_name(),
                           context.get_trial_name(), "run")
    pending = {}  # the evaluation not reported yet (a checkpoint at its step goes with it)
    state = {"checkpoints": 0, "resumed_from": None}
    kill_after = config.get("_kill_after_checkpoint")

    def report(extra=None, checkpoint_dir=None):
        metrics = dict(pending.pop("metrics", {}))
        metrics.update(extra or {})
        metrics["resumed_from"] = state["resumed_from"]
        metrics["attempt_first_step"] = state.get("first_step")
        if checkpoint_dir is None:
            tune.report(metrics)
            return
        snapshot = _snapshot(run_dir)
        try:
            tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(snapshot))
        finally:
            shutil.rmtree(snapshot, ignore_errors=True)

    def callback(event):
        kind = event["event"]
        # Where this attempt's training began: after the checkpoint for a restarted trial.
        state.setdefault("first_step", event["step"])
        if kind == "episode":
            return
        if kind == "evaluation":
            if pending:
                report()
            pending["metrics"] = {"step": event["step"], "eval_mean": event["mean"],
                                  "eval_std": event["std"]}
            # A fault-injection hook for the tests: the worker process dies mid-run, once.
            marker = os.path.join(os.path.dirname(run_dir), "killed")
            if kill_after is not None and state["checkpoints"] >= kill_after \
                    and not os.path.exists(marker):
                open(marker, "w").close()
                os.kill(os.getpid(), signal.SIGKILL)
        elif kind == "checkpoint":
            if pending and pending["metrics"]["step"] != event["step"]:
                report()  # an evaluation of an earlier step goes on its own
            if "metrics" not in pending:
                pending["metrics"] = {"step": event["step"]}
            report({"checkpoint_step": event["step"]}, checkpoint_dir=event["dir"])
            state["checkpoints"] += 1

    checkpoint = tune.get_checkpoint()
    if checkpoint is not None:
        shutil.rmtree(run_dir, ignore_errors=True)
        with checkpoint.as_directory() as saved:
            shutil.copytree(saved, run_dir)
        with open(os.path.join(run_dir, "resume.json")) as f:
            state["resumed_from"] = json.load(f)["step"]
        run = cinder.resume(run_dir, callback=callback)
    else:
        train = dict(config["train"])
        run = cinder.train(config["algo"], config["env"], steps=config.get("steps"),
                           seed=config["seed"], preset=config.get("preset"), out=run_dir,
                           overwrite=True, callback=callback, **train,
                           **config.get("agent", {}))
    report({"final_eval": run.eval_mean, "best_eval": run.best_eval_mean, "run_dir": run_dir,
            "done": True})


def sweep(algo, env="CartPole-v1", seeds=(0,), steps=None, agent=None, train=None, preset=None,
          eval_freq=None, checkpoint_freq=None, storage_path=None, name=None, max_failures=3,
          cpus_per_trial=1, max_concurrent=None, address=None, _kill_after_checkpoint=None):
    """Runs `algo` on `env` for every seed and every point of `agent` (a dict of `[agent]`
    settings whose values may be Tune search spaces, `tune.grid_search([...])` say) as Ray
    Tune trials (`train`: options of the run, as `cinder.train`'s `stop_at_return` or
    `tensorboard`, also possibly search spaces), and returns one row per trial: `seed`,
    `agent` (the trial's settings), `train`,
    `final_eval`, `best_eval`, `wall_s`, `run_dir`, `resumed_from` (the step a restarted
    trial went on from, or None) and `attempt_first_step` (the step of the first event of the
    trial's last attempt). The run directories are cinder's: `cinder report DIRS...`
    aggregates them (IQM and bootstrap intervals over seeds).

    `eval_freq` and `checkpoint_freq` (default: the evaluation interval) are env steps;
    `max_failures` restarts of a failed trial each start from its last checkpoint. With no
    Ray running, a local cluster is started (`address` joins an existing one)."""
    if address is not None and not ray.is_initialized():
        ray.init(address=address)
    init_local()
    # The replay buffer goes into every checkpoint: a restarted trial then ends bit-identical
    # to an uninterrupted one (without it, a resumed replay agent refills its buffer).
    train = {**(train or {}), "save_replay": True}
    if eval_freq is not None:
        train["eval_freq"] = eval_freq
    if checkpoint_freq is not None or eval_freq is not None:
        train["checkpoint_freq"] = checkpoint_freq or eval_freq
    storage = os.path.abspath(storage_path or os.path.join("runs", "ray"))
    space = {"_storage": storage, "algo": algo, "env": env, "steps": steps, "seed": tune.grid_search(list(seeds)),
             "agent": dict(agent or {}), "train": train,
             "preset": None if preset is None else os.path.abspath(str(preset)),
             "_kill_after_checkpoint": _kill_after_checkpoint}
    trainable = tune.with_resources(_trial, {"cpu": cpus_per_trial})
    tuner = tune.Tuner(
        trainable,
        param_space=space,
        tune_config=tune.TuneConfig(max_concurrent_trials=max_concurrent),
        run_config=tune.RunConfig(
            name=name or f"{algo}-{env.replace('/', '-').replace(':', '-')}",
            storage_path=storage,
            failure_config=tune.FailureConfig(max_failures=max_failures),
            verbose=0,
        ),
    )
    results = tuner.fit()
    rows = []
    for result in results:
        if result.error is not None:
            raise RuntimeError(f"trial {result.path} failed: {result.error}")
        m = result.metrics
        rows.append({"seed": result.config["seed"], "agent": result.config["agent"],
                     "train": result.config["train"],
                     "final_eval": m.get("final_eval"), "best_eval": m.get("best_eval"),
                     "wall_s": m.get("time_total_s"), "run_dir": m.get("run_dir"),
                     "resumed_from": m.get("resumed_from"),
                     "attempt_first_step": m.get("attempt_first_step")})
    rows.sort(key=lambda r: (json.dumps(r["agent"], sort_keys=True), r["seed"]))
    return rows


# --- IMPALA with rollout actors -----------------------------------------------------------

class _Worker:
    """A rollout worker (what each Ray actor holds): `num_envs` copies of `env` and the
    policy of the last weights it was sent."""

    def __init__(self, env, num_envs, seed, env_kwargs=None):
        self._worker = _cinder.RolloutWorker(env, num_envs, seed, json.dumps(env_kwargs or {}))
        self._num_envs = num_envs

    def pid(self):
        return os.getpid()

    def rollout(self, weights, version, steps):
        """`steps` steps of every copy, after taking `weights` (checkpoint bytes of
        `version`; None keeps the current ones). A dict of NumPy arrays, time-major."""
        if weights is not None and self._worker.version() != version:
            self._worker.set_weights(weights, version)
        obs, actions, rewards, terminated, truncated, log_probs, finals, nxt = \
            self._worker.rollout(steps)
        n = self._num_envs
        return {
            "version": self._worker.version(),
            "num_envs": n,
            "observations": np.frombuffer(obs, dtype=np.float32).reshape(steps, n, -1),
            "actions": np.frombuffer(actions, dtype=np.float32).reshape(steps, n, -1),
            "rewards": np.frombuffer(rewards, dtype=np.float64).reshape(steps, n),
            "terminated": np.array(terminated, dtype=bool).reshape(steps, n),
            "truncated": np.array(truncated, dtype=bool).reshape(steps, n),
            "log_probs": np.frombuffer(log_probs, dtype=np.float64).reshape(steps, n),
            "final_observations": np.frombuffer(finals, dtype=np.float32).reshape(steps, n, -1),
            "next_observations": np.frombuffer(nxt, dtype=np.float32).reshape(n, -1),
        }


RolloutActor = ray.remote(num_cpus=1)(_Worker)
"""`_Worker` as a Ray actor class: `RolloutActor.remote(env, num_envs, seed)`."""


def learn(learner, rollout):
    """One learner update from a rollout dict; the learner's report (losses, log importance
    ratios) as a dict."""
    b = lambda key: np.ascontiguousarray(rollout[key]).tobytes()
    report = learner.learn(
        rollout["num_envs"], b("observations"), b("actions"), b("rewards"),
        rollout["terminated"].reshape(-1).tolist(), rollout["truncated"].reshape(-1).tolist(),
        b("log_probs"), b("final_observations"), b("next_observations"))
    return json.loads(report)


def concatenate(rollouts):
    """Rollouts of equal length side by side, as one rollout of all their env copies (each
    step keeps the log-probability of the weights that acted)."""
    out = {"version": min(r["version"] for r in rollouts),
           "num_envs": sum(r["num_envs"] for r in rollouts)}
    for key in rollouts[0]:
        if key not in out:
            axis = 0 if key == "next_observations" else 1
            out[key] = np.concatenate([r[key] for r in rollouts], axis=axis)
    return out


def impala(env="CartPole-v1", actors=2, steps=200_000, seed=0, envs_per_actor=8,
           rollout_steps=256, eval_freq=10_000, eval_episodes=10, agent=None, env_kwargs=None,
           out=None, stop_at_return=None, on_update=None, actor_cpus=1,
           rollouts_per_update=1):
    """Trains REINFORCE with a value baseline and V-trace (the `reinforce-<env>` preset's
    settings, `agent` overriding them) from `actors` Ray actors, each stepping
    `envs_per_actor` copies of `env` for `rollout_steps` steps per rollout, until the learner
    has consumed `steps` env steps (or an evaluation reaches `stop_at_return`).

    The learner updates once per `rollouts_per_update` rollouts, taken as they arrive (IMPALA's
    learner batch), and sends their actors the new weights with their next requests, so a
    rollout is as stale as the updates made while it ran (its `version` says which weights
    acted; V-trace corrects for the difference). An actor that
    dies is replaced by a new one, with a new seed. `on_update(info)` is called after each
    update with a dict (`update`, `steps`, `version`, `staleness`, the learner's report, and
    `actors`, the live actor handles). Each actor asks Ray for `actor_cpus` CPUs; a local
    cluster started here has at least `actors × actor_cpus` logical CPUs, so that every actor
    runs even where there are fewer cores (they then share them).

    Returns a dict: `evaluations` (`[step, mean, std]` every `eval_freq` steps and at the
    end), `steps`, `updates`, `wall_s`, `steps_per_s`, `replaced_actors`, `staleness_mean`,
    `staleness_max`, and `checkpoint` (`out/model.safetensors`, when `out` is given)."""
    needed = int(np.ceil(actors * actor_cpus))
    init_local(num_cpus=max(os.cpu_count() or 1, needed))
    if ray.cluster_resources().get("CPU", 0) < needed:
        warnings.warn(f"the Ray cluster has {ray.cluster_resources().get('CPU', 0)} CPUs for "
                      f"{actors} actors of {actor_cpus}: some will wait for others to finish")
    learner = _cinder.ImpalaLearner(env, seed, json.dumps(agent or {}),
                                    json.dumps(env_kwargs or {}))
    started = 0

    def start_actor():
        nonlocal started
        started += 1
        return RolloutActor.options(num_cpus=actor_cpus).remote(
            env, envs_per_actor, seed + 10_000 * started, env_kwargs)

    weights = ray.put(learner.weights())
    pending = {}
    for _ in range(actors):
        actor = start_actor()
        pending[actor.rollout.remote(weights, 0, rollout_steps)] = actor
    start = time.perf_counter()
    evaluations, staleness = [], []
    replaced, next_eval = 0, eval_freq
    batch, waiting = [], []  # rollouts for the next update, and the actors that sent them
    while learner.steps() < steps:
        ready, _ = ray.wait(list(pending), num_returns=1)
        actor = pending.pop(ready[0])
        try:
            batch.append(ray.get(ready[0]))
            waiting.append(actor)
        except (ray.exceptions.RayActorError, ray.exceptions.ActorDiedError):
            replaced += 1
            actor = start_actor()
            pending[actor.rollout.remote(weights, learner.version(), rollout_steps)] = actor
            continue
        if len(batch) < rollouts_per_update:
            continue
        versions = [r["version"] for r in batch]
        stale = [learner.version() - v for v in versions]
        staleness.extend(stale)
        rollout = batch[0] if len(batch) == 1 else concatenate(batch)
        report = learn(learner, rollout)
        weights = ray.put(learner.weights())
        for actor in waiting:
            pending[actor.rollout.remote(weights, learner.version(), rollout_steps)] = actor
        batch, waiting = [], []
        if on_update is not None:
            on_update({"update": learner.version(), "steps": learner.steps(),
                       "versions": versions, "staleness": max(stale),
                       "report": report, "actors": list(pending.values())})
        if eval_freq and learner.steps() >= next_eval:
            while next_eval <= learner.steps():
                next_eval += eval_freq
            mean, std = learner.evaluate(eval_episodes)
            evaluations.append([learner.steps(), mean, std])
            if stop_at_return is not None and mean >= stop_at_return:
                break
    wall = time.perf_counter() - start
    if not evaluations or evaluations[-1][0] != learner.steps():
        mean, std = learner.evaluate(eval_episodes)
        evaluations.append([learner.steps(), mean, std])
    for actor in pending.values():
        ray.kill(actor)
    checkpoint = None
    if out is not None:
        os.makedirs(out, exist_ok=True)
        checkpoint = os.path.join(out, "model.safetensors")
        learner.save(checkpoint)
    return {"evaluations": evaluations, "steps": learner.steps(), "updates": learner.version(),
            "wall_s": wall, "steps_per_s": learner.steps() / wall, "replaced_actors": replaced,
            "staleness_mean": float(np.mean(staleness)) if staleness else 0.0,
            "staleness_max": int(max(staleness)) if staleness else 0, "checkpoint": checkpoint}
