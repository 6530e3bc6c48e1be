#!/usr/bin/env python3
"""Vector-env throughput side by side (issue #37): cinder's VecEnv (`cinder bench vecenv`),
EnvPool (sync and async) and Gymnasium's SyncVectorEnv / AsyncVectorEnv, random actions, on
CartPole-v1 and Pendulum-v1 at N = 1, 8, 64, each case interleaved in one run; and cinder's
Python package (`cinder.make_vec`) driven from Python as the others are.

Not part of the build: run it with a Python that has envpool and gymnasium 1.x, and a release
build of cinder:

    vecenv_side_by_side.py --cinder target/release/cinder [--seconds 2]

Python libraries are driven from Python as their users drive them: one `step` call per batch
with a NumPy array of random actions drawn each step. Prints a Markdown table of env steps per
second over all copies.
"""

import argparse
import json
import subprocess
import time

import numpy as np


def random_actions(env_id, n, rng):
    if env_id == "CartPole-v1":
        return rng.integers(0, 2, size=n)
    return rng.uniform(-2.0, 2.0, size=(n, 1)).astype(np.float32)


def timed(step, n, seconds):
    """Steps until `seconds` have passed; returns env steps per second over all copies."""
    batches, start = 0, time.perf_counter()
    while True:
        for _ in range(64):
            step()
        batches += 64
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return batches * n / elapsed


def envpool_rate(env_id, n, seconds, asynchronous):
    import envpool
    rng = np.random.default_rng(0)
    if not asynchronous:
        env = envpool.make(env_id, env_type="gymnasium", num_envs=n, seed=0)
        env.reset()
        return timed(lambda: env.step(random_actions(env_id, n, rng)), n, seconds)
    # Async: half the copies per batch (at least one), as EnvPool's examples run it.
    batch = max(1, n // 2)
    env = envpool.make(env_id, env_type="gymnasium", num_envs=n, batch_size=batch, seed=0)
    env.async_reset()

    def step():
        _, _, _, _, info = env.recv()
        env.send(random_actions(env_id, batch, rng), info["env_id"])

    return timed(step, batch, seconds)


def gymnasium_rate(env_id, n, seconds, asynchronous):
    import gymnasium as gym
    rng = np.random.default_rng(0)
    cls = gym.vector.AsyncVectorEnv if asynchronous else gym.vector.SyncVectorEnv
    env = cls([lambda: gym.make(env_id) for _ in range(n)])
    env.reset(seed=0)
    rate = timed(lambda: env.step(random_actions(env_id, n, rng)), n, seconds)
    env.close()
    return rate


def cinder_python_rate(env_id, n, seconds):
    """cinder's Python package (`pip install .`), driven as the other Python libraries are."""
    import cinder
    rng = np.random.default_rng(0)
    env = cinder.make_vec(env_id, n)
    env.reset(seed=0)
    return timed(lambda: env.step(random_actions(env_id, n, rng)), n, seconds)


def cinder_rate(binary, env_id, n, threads, steps):
    out = subprocess.run([binary, "bench", "vecenv", "--env", env_id, "--envs", str(n),
                          "--steps", str(steps), "--threads", str(threads)],
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])["steps_per_s"]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--cinder", required=True)
    parser.add_argument("--seconds", type=float, default=2.0)
    args = parser.parse_args()
    columns = ["cinder 1 thread", "cinder 2 threads", "cinder from Python", "EnvPool sync",
               "EnvPool async", "Gymnasium Sync", "Gymnasium Async"]
    print("| env | N | " + " | ".join(columns) + " |")
    print("|---|---|" + "---|" * len(columns))
    for env_id in ("CartPole-v1", "Pendulum-v1"):
        for n in (1, 8, 64):
            rates = [
                cinder_rate(args.cinder, env_id, n, 1, 5_000_000),
                cinder_rate(args.cinder, env_id, n, 2, 1_000_000),
                cinder_python_rate(env_id, n, args.seconds),
                envpool_rate(env_id, n, args.seconds, False),
                envpool_rate(env_id, n, args.seconds, True),
                gymnasium_rate(env_id, n, args.seconds, False),
                gymnasium_rate(env_id, n, args.seconds, True),
            ]
            print(f"| {env_id} | {n} | " + " | ".join(f"{r:,.0f}" for r in rates) + " |",
                  flush=True)


if __name__ == "__main__":
    main()
