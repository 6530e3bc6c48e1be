#!/usr/bin/env python3
"""Stable-Baselines3's PPO on HalfCheetah-v5 with the zoo's tuned settings (issue #37's SB3
row beside cinder's `models/presets/ppo-gym-HalfCheetah-v5.toml`).

Not part of the build: run it with a Python that has stable-baselines3 2.9, torch and
gymnasium[mujoco] 1.4. Torch runs on one thread.

    ppo_sb3_halfcheetah.py OUT_DIR [--seed S] [--steps 1000000]

rl-baselines3-zoo's HalfCheetah-v3 PPO: VecNormalize (observations and rewards), one env,
n_steps 512, batch 64, 20 epochs, gamma 0.98, gae_lambda 0.92, lr 2.0633e-5, ent_coef
0.000401762, clip 0.1, max_grad_norm 0.8, vf_coef 0.58096, log_std_init −2, no orthogonal
init, ReLU [256, 256] for both nets. Every 50k env steps it evaluates as cinder does (10
deterministic episodes with the normalisation frozen, episode i reset with seed
1,000,000 + S + i); at the end 20 fresh episodes (seeds 0–19) go to OUT_DIR/fresh.json. It
writes OUT_DIR/metrics.csv in cinder's columns, so `cinder plot` draws it beside cinder's runs.
There is no resume: a stopped run starts again.
"""

import argparse
import json
import os
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

EVAL_EVERY = 50_000
EVAL_SEEDS = 1_000_000
HEADER = "kind,step,episode,return,length,eval_std,time_s,steps_per_s\n"


def evaluate(model, normalizer, seeds):
    """Mean and std of deterministic episodes reset with `seeds`, observations normalised with
    the training statistics, frozen."""
    env = gym.make("HalfCheetah-v5")
    returns = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(normalizer.normalize_obs(obs), deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return float(np.mean(returns)), float(np.std(returns)), returns


class Protocol(BaseCallback):
    def __init__(self, out, seed):
        super().__init__()
        self.out, self.seed, self.start = out, seed, time.time()
        self.episode_return, self.episode_length, self.episodes = 0.0, 0, 0

    def write(self, row):
        with open(os.path.join(self.out, "metrics.csv"), "a") as f:
            f.write(row + "\n")

    def _on_step(self):
        step = self.num_timesteps
        # The unnormalised reward, as cinder logs it.
        self.episode_return += float(self.training_env.get_original_reward()[0])
        self.episode_length += 1
        if self.locals["dones"][0]:
            self.episodes += 1
            seconds = time.time() - self.start
            self.write(f"train,{step},{self.episodes},{self.episode_return},"
                       f"{self.episode_length},,{seconds:.3f},{step / seconds:.1f}")
            self.episode_return, self.episode_length = 0.0, 0
        if step % EVAL_EVERY == 0:
            seeds = [EVAL_SEEDS + self.seed + i for i in range(10)]
            mean, std, _ = evaluate(self.model, self.training_env, seeds)
            seconds = time.time() - self.start
            self.write(f"eval,{step},{self.episodes},{mean},1000,{std},{seconds:.3f},"
                       f"{step / seconds:.1f}")
        return True


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("out")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=1_000_000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "metrics.csv"), "w") as f:
        f.write(HEADER)
    env = VecNormalize(DummyVecEnv([lambda: gym.make("HalfCheetah-v5")]), gamma=0.98)
    env.seed(args.seed)
    model = PPO("MlpPolicy", env, seed=args.seed, n_steps=512, batch_size=64, gamma=0.98,
                learning_rate=2.0633e-5, ent_coef=0.000401762, clip_range=0.1, n_epochs=20,
                gae_lambda=0.92, max_grad_norm=0.8, vf_coef=0.58096,
                policy_kwargs=dict(log_std_init=-2, ortho_init=False,
                                   activation_fn=torch.nn.ReLU,
                                   net_arch=dict(pi=[256, 256], vf=[256, 256])))
    start = time.time()
    model.learn(args.steps, callback=Protocol(args.out, args.seed))
    wall = time.time() - start
    env.training = False
    mean, std, returns = evaluate(model, env, range(20))
    with open(os.path.join(args.out, "fresh.json"), "w") as f:
        json.dump({"mean": mean, "std": std, "returns": returns, "wall_s": wall,
                   "steps": args.steps, "seed": args.seed}, f)
    print(json.dumps({"mean": mean, "std": std, "wall_s": wall}))


if __name__ == "__main__":
    main()
