#!/usr/bin/env python3
"""cinder, Stable-Baselines3, SBX (and for PPO rlox) on the same zoo presets, interleaved
(issues #20, #37).

Not part of the build: run it with a Python that has stable-baselines3 2.9, sbx-rl, torch, jax
and gymnasium 1.4, and a release build of cinder:

    speed_side_by_side.py --cinder target/release/cinder [--repeats 3] [--tasks dqn,ddpg,td3,sac]
                          [--one-thread]

Each repeat runs, for every task, cinder (`cinder train --algo A --env E --seed 0`, its
embedded zoo preset), then SB3, then SBX, each in its own process, so that the three share the
machine's state as evenly as a noisy VM allows. Wall-clock is the whole `learn` call (cinder:
`wall_time_s`, which includes its periodic evaluations; SB3/SBX have none during `learn`). The
final return is a deterministic evaluation over 10 episodes (cinder's own final evaluation;
SB3's and SBX's `evaluate_policy`). Prints a Markdown table: median wall-clock over the repeats,
cinder's speed-up against each, and the median final returns. `--one-thread` pins every library
to one thread (RAYON_NUM_THREADS=1, torch.set_num_threads(1), XLA's single-threaded CPU).
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

# rl-baselines3-zoo's hyperparameters, as cinder's presets (models/presets/*.toml) take them.
ZOO = {
    "dqn": dict(env="CartPole-v1", steps=50_000, kwargs=dict(
        learning_rate=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1000,
        gamma=0.99, target_update_interval=10, train_freq=256, gradient_steps=128,
        exploration_fraction=0.16, exploration_final_eps=0.04,
        policy_kwargs=dict(net_arch=[256, 256]))),
    "ddpg": dict(env="Pendulum-v1", steps=20_000, noise=0.1, kwargs=dict(
        learning_rate=1e-3, buffer_size=200_000, learning_starts=10_000, gamma=0.98,
        train_freq=1, gradient_steps=1, batch_size=256, tau=0.005,
        policy_kwargs=dict(net_arch=[400, 300]))),
    "td3": dict(env="Pendulum-v1", steps=20_000, noise=0.1, kwargs=dict(
        learning_rate=1e-3, buffer_size=200_000, learning_starts=10_000, gamma=0.98,
        train_freq=1, gradient_steps=1, batch_size=256,
        policy_kwargs=dict(net_arch=[400, 300]))),
    "sac": dict(env="Pendulum-v1", steps=20_000, kwargs=dict(learning_rate=1e-3)),
    # PPO on 8 copies; "linear" anneals to 0 over the run as the zoo's lin_<value>.
    "ppo": dict(env="CartPole-v1", steps=100_000, n_envs=8, kwargs=dict(
        n_steps=32, batch_size=256, gae_lambda=0.8, gamma=0.98, n_epochs=20, ent_coef=0.0,
        learning_rate="linear:1e-3", clip_range="linear:0.2")),
}

# The peers each library is compared with on a task (rlox ships PPO, not the others here).
PEERS = {"ppo": ("sb3", "sbx", "rlox")}


def schedule(value):
    """A zoo `lin_<v>` value as SB3's callable of progress_remaining, or the number."""
    if isinstance(value, str) and value.startswith("linear:"):
        start = float(value.split(":")[1])
        return lambda progress_remaining: progress_remaining * start
    return value


def rlox_peer(algo):
    """rlox's PPO with the same hyperparameters; its linear annealing is of the lr only (its
    clip stays at 0.2), and its value clipping is turned off, as in the zoo's settings."""
    import rlox
    spec = ZOO[algo]
    kw = spec["kwargs"]
    config = dict(n_envs=spec["n_envs"], n_steps=kw["n_steps"], n_epochs=kw["n_epochs"],
                  batch_size=kw["batch_size"], learning_rate=1e-3, clip_eps=0.2,
                  ent_coef=kw["ent_coef"], gamma=kw["gamma"], gae_lambda=kw["gae_lambda"],
                  anneal_lr=True, clip_vloss=False)
    trainer = rlox.Trainer("ppo", env=spec["env"], config=config, seed=0)
    start = time.time()
    trainer_stats = trainer.train(total_timesteps=spec["steps"])
    seconds = time.time() - start
    # rlox 1.2's `evaluate` hands gymnasium a torch tensor as the action and fails: the return
    # reported is its training episodes' mean at the end of `train`.
    mean = trainer_stats.get("mean_reward", float("nan"))
    print(json.dumps({"seconds": seconds, "return": float(mean)}))


def peer(library, algo):
    """Runs one peer training in this process and prints a JSON line."""
    if library == "rlox":
        if os.environ.get("ONE_THREAD"):
            import torch
            torch.set_num_threads(1)
        return rlox_peer(algo)
    import gymnasium as gym
    import numpy as np
    if library == "sb3":
        import torch
        if os.environ.get("ONE_THREAD"):
            torch.set_num_threads(1)
        import stable_baselines3 as lib
        from stable_baselines3.common.noise import NormalActionNoise
    else:
        import sbx as lib
        from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.evaluation import evaluate_policy
    spec = ZOO[algo]
    env = gym.make(spec["env"])
    if "n_envs" in spec:
        from stable_baselines3.common.env_util import make_vec_env
        env = make_vec_env(spec["env"], n_envs=spec["n_envs"], seed=0)
    kwargs = {k: schedule(v) for k, v in spec["kwargs"].items()}
    if "noise" in spec:
        n = env.action_space.shape[0]
        kwargs["action_noise"] = NormalActionNoise(np.zeros(n), spec["noise"] * np.ones(n))
    model = getattr(lib, algo.upper())("MlpPolicy", env, seed=0, **kwargs)
    start = time.time()
    model.learn(spec["steps"])
    seconds = time.time() - start
    mean, _ = evaluate_policy(model, gym.make(spec["env"]), n_eval_episodes=10,
                              deterministic=True)
    print(json.dumps({"seconds": seconds, "return": float(mean)}))


def run_cinder(binary, algo, env):
    with tempfile.TemporaryDirectory() as out:
        done = subprocess.run(
            [binary, "train", "--algo", algo, "--env", env, "--seed", "0", "--no-progress",
             "--out", os.path.join(out, "run")],
            check=True, capture_output=True, text=True)
    result = json.loads(done.stdout.strip().splitlines()[-1])
    return {"seconds": result["wall_time_s"], "return": result["eval_mean"]}


def run_peer(library, algo, environment):
    done = subprocess.run([sys.executable, __file__, "--peer", library, algo], check=True,
                          capture_output=True, text=True, env=environment)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--cinder")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--tasks", default="dqn,ddpg,td3,sac")
    parser.add_argument("--one-thread", action="store_true")
    parser.add_argument("--skip", help="peers not to run, comma-separated (e.g. sbx)")
    parser.add_argument("--peer", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.peer:
        return peer(*args.peer)
    environment = dict(os.environ)
    if args.one_thread:
        environment.update(RAYON_NUM_THREADS="1", ONE_THREAD="1",
                           XLA_FLAGS="--xla_cpu_multi_thread_eigen=false "
                                     "intra_op_parallelism_threads=1")
        os.environ["RAYON_NUM_THREADS"] = "1"
    tasks = args.tasks.split(",")
    peers = {t: PEERS.get(t, ("sb3", "sbx")) for t in tasks}
    skipped = set(args.skip.split(",")) if args.skip else set()
    peers = {t: tuple(p for p in ps if p not in skipped) for t, ps in peers.items()}
    results = {(t, lib): [] for t in tasks for lib in ("cinder",) + peers[t]}
    for repeat in range(args.repeats):
        for task in tasks:
            results[(task, "cinder")].append(run_cinder(args.cinder, task, ZOO[task]["env"]))
            for library in peers[task]:
                results[(task, library)].append(run_peer(library, task, environment))
            print(f"repeat {repeat + 1}, {task}: " + ", ".join(
                f"{lib} {results[(task, lib)][-1]['seconds']:.1f} s "
                f"({results[(task, lib)][-1]['return']:.1f})"
                for lib in ("cinder",) + peers[task]), file=sys.stderr, flush=True)
    print("| task | library | wall-clock s (median) | library / cinder | final return (median) |")
    print("|---|---|---|---|---|")
    for task in tasks:
        base = statistics.median(r["seconds"] for r in results[(task, "cinder")])
        for lib in ("cinder",) + peers[task]:
            med = statistics.median(r["seconds"] for r in results[(task, lib)])
            ret = statistics.median(r["return"] for r in results[(task, lib)])
            print(f"| {task} {ZOO[task]['env']} | {lib} | {med:.1f} | {med / base:.2f} | "
                  f"{ret:.1f} |")


if __name__ == "__main__":
    main()
