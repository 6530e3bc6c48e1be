"""The per-call cost of one env step from Python: `cinder.make(id).step` (Rust behind the
Gymnasium API) against Gymnasium's own env, the same random actions, interleaved repeats.
Prints one JSON line per repeat and env (µs per step, episode resets included).

    python tests/peers/python_step_overhead.py --env CartPole-v1 --steps 200000 --repeats 3
"""

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import cinder


def run(env, actions, steps):
    env.reset(seed=0)
    start = time.perf_counter()
    for t in range(steps):
        _, _, terminated, truncated, _ = env.step(actions[t % len(actions)])
        if terminated or truncated:
            env.reset()
    return (time.perf_counter() - start) / steps * 1e6


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    probe = gym.make(args.env)
    probe.action_space.seed(0)
    # Drawn beforehand: sampling costs more than some steps.
    actions = [probe.action_space.sample() for _ in range(1024)]
    if isinstance(probe.action_space, gym.spaces.Discrete):
        actions = [int(a) for a in actions]
    for repeat in range(args.repeats):
        for name, make in [("cinder", lambda: cinder.make(args.env)),
                           ("gymnasium", lambda: gym.make(args.env))]:
            us = run(make(), actions, args.steps)
            print(json.dumps({"env": args.env, "library": name, "repeat": repeat,
                              "us_per_step": round(us, 3)}), flush=True)


if __name__ == "__main__":
    main()
