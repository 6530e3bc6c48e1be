#!/usr/bin/env python3
"""cinder, Stable-Baselines3 and SBX on the same zoo presets, interleaved (issue #20).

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
}


def peer(library, algo):
    """Runs one peer training in this process and prints a JSON line."""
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
    kwargs = dict(spec["kwargs"])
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
    results = {(t, lib): [] for t in tasks for lib in ("cinder", "sb3", "sbx")}
    for repeat in range(args.repeats):
        for task in tasks:
            results[(task, "cinder")].append(run_cinder(args.cinder, task, ZOO[task]["env"]))
            for library in ("sb3", "sbx"):
                results[(task, library)].append(run_peer(library, task, environment))
            print(f"repeat {repeat + 1}, {task}: " + ", ".join(
                f"{lib} {results[(task, lib)][-1]['seconds']:.1f} s "
                f"({results[(task, lib)][-1]['return']:.1f})"
                for lib in ("cinder", "sb3", "sbx")), file=sys.stderr, flush=True)
    print("| task | cinder s | SB3 s | SBX s | SB3 / cinder | SBX / cinder | final return cinder / SB3 / SBX |")
    print("|---|---|---|---|---|---|---|")
    for task in tasks:
        med = {lib: statistics.median(r["seconds"] for r in results[(task, lib)])
               for lib in ("cinder", "sb3", "sbx")}
        ret = {lib: statistics.median(r["return"] for r in results[(task, lib)])
               for lib in ("cinder", "sb3", "sbx")}
        print(f"| {task} {ZOO[task]['env']} | {med['cinder']:.1f} | {med['sb3']:.1f} | "
              f"{med['sbx']:.1f} | {med['sb3'] / med['cinder']:.2f} | "
              f"{med['sbx'] / med['cinder']:.2f} | {ret['cinder']:.1f} / {ret['sb3']:.1f} / "
              f"{ret['sbx']:.1f} |")


if __name__ == "__main__":
    main()
