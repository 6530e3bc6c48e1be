#!/usr/bin/env python3
"""Stable-Baselines3's PPO with rl-baselines3-zoo's CartPole-v1 settings, collecting from eight
cinder copies stepped in Rust (`cinder.sb3.CinderSB3VecEnv`), then 20 deterministic episodes on
`cinder.make("CartPole-v1")`. Needs `pip install . stable-baselines3`.

    python examples/python/sb3_ppo_cartpole.py [--steps 100000] [--seed 0]
"""

import argparse
import json
import time

import numpy as np
from stable_baselines3 import PPO

import cinder
from cinder.sb3 import CinderSB3VecEnv


def linear(start):
    return lambda progress_remaining: progress_remaining * start


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    envs = CinderSB3VecEnv("CartPole-v1", 8)
    model = PPO("MlpPolicy", envs, n_steps=32, batch_size=256, gae_lambda=0.8, gamma=0.98,
                n_epochs=20, ent_coef=0.0, learning_rate=linear(1e-3),
                clip_range=linear(0.2), seed=args.seed)
    start = time.time()
    model.learn(args.steps)
    seconds = time.time() - start
    env = cinder.make("CartPole-v1")
    returns = []
    for episode in range(20):
        obs, _ = env.reset(seed=episode)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(int(action))
            total += reward
            done = terminated or truncated
        returns.append(total)
    print(json.dumps({"seconds": seconds, "mean": float(np.mean(returns)),
                      "std": float(np.std(returns)), "seed": args.seed}))


if __name__ == "__main__":
    main()
