#!/usr/bin/env python3
"""Stable-Baselines3's SAC on HalfCheetah-v5 with cinder's protocol (issue #14's SB3 row).

Not part of the build: run it with a Python that has stable-baselines3 2.9, torch and
gymnasium[mujoco] 1.4 (e.g. `python3 -m venv /work/venv-sb3 && /work/venv-sb3/bin/pip install
stable-baselines3==2.9.* "gymnasium[mujoco]==1.4.*"`). Torch runs on one thread.

    sac_sb3_halfcheetah.py OUT_DIR [--seed S] [--steps 200000]
    sac_sb3_halfcheetah.py OUT_DIR --fresh 20    # the saved model on 20 fresh episodes

The model is rl-baselines3-zoo's SAC for HalfCheetah (SB3's defaults: lr 3e-4, buffer 1M,
batch 256, tau 0.005, gamma 0.99, one gradient step per env step, learned entropy
coefficient, [256, 256]) with learning_starts 10,000 — the settings of cinder's
`models/presets/sac-gym-HalfCheetah-v5.toml`. Every 10k env steps it evaluates as cinder does
(10 deterministic episodes, episode i reset with seed 1,000,000 + S + i) and saves the model
and its replay buffer; rerun the same command to continue from the last save (SB3 does not
save torch's random state, so a resumed run is not bit-identical to an uninterrupted one).
It writes OUT_DIR/metrics.csv in cinder's columns, so `cinder plot` draws it beside cinder's
runs.
"""

import argparse
import os
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback

EVAL_EVERY = 10_000
EVAL_EPISODES = 10
# The periodic evaluations reset with seeds 1,000,000 + S + i, as cinder's do.
EVAL_SEEDS = 1_000_000
HEADER = "kind,step,episode,return,length,eval_std,time_s,steps_per_s\n"


def evaluate(model, first_seed, episodes=EVAL_EPISODES):
    """Mean and std of `episodes` deterministic episodes, episode i reset with first_seed + i."""
    env = gym.make("HalfCheetah-v5")
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=first_seed + i)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return float(np.mean(returns)), float(np.std(returns))


class Protocol(BaseCallback):
    """Training-episode rows, evaluations and saves every EVAL_EVERY steps."""

    def __init__(self, out, seed, elapsed, eval_every):
        super().__init__()
        self.out, self.seed, self.eval_every = out, seed, eval_every
        self.start = time.time() - elapsed
        self.episode_return, self.episode_length = 0.0, 0
        self.episodes = 0

    def write(self, row):
        with open(os.path.join(self.out, "metrics.csv"), "a") as f:
            f.write(row + "\n")

    def _on_step(self):
        step = self.num_timesteps
        self.episode_return += float(self.locals["rewards"][0])
        self.episode_length += 1
        if self.locals["dones"][0]:
            self.episodes += 1
            seconds = time.time() - self.start
            self.write(f"train,{step},{self.episodes},{self.episode_return},"
                       f"{self.episode_length},,{seconds:.3f},{step / seconds:.1f}")
            self.episode_return, self.episode_length = 0.0, 0
        if step % self.eval_every == 0:
            mean, std = evaluate(self.model, EVAL_SEEDS + self.seed)
            seconds = time.time() - self.start
            self.write(f"eval,{step},{self.episodes},{mean},1000,{std},{seconds:.3f},"
                       f"{step / seconds:.1f}")
            self.model.save(os.path.join(self.out, "model"))
            self.model.save_replay_buffer(os.path.join(self.out, "replay"))
            with open(os.path.join(self.out, "resume.txt"), "w") as f:
                f.write(f"{step} {seconds:.3f} {self.episodes}\n")
            print(f"step {step}: eval {mean:.1f} ± {std:.1f} ({seconds:.0f} s)", flush=True)
        return True


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("out")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--eval-every", type=int, default=EVAL_EVERY, help="(for a quick check)")
    parser.add_argument("--fresh", type=int, metavar="N",
                        help="only evaluate OUT_DIR's saved model on N deterministic episodes "
                             "reset with seeds 0 … N-1, as `cinder eval --episodes N --seed 0`")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.fresh:
        model = SAC.load(os.path.join(args.out, "model"))
        mean, std = evaluate(model, 0, episodes=args.fresh)
        print(f'{{"episodes":{args.fresh},"mean":{mean},"std":{std}}}', flush=True)
        return
    os.makedirs(args.out, exist_ok=True)
    env = gym.make("HalfCheetah-v5")
    resume = os.path.join(args.out, "resume.txt")
    if os.path.exists(resume):
        step, elapsed, episodes = open(resume).read().split()
        model = SAC.load(os.path.join(args.out, "model"), env=env)
        model.load_replay_buffer(os.path.join(args.out, "replay"))
        # Rows written after the last save belong to the lost stretch: drop them.
        rows = open(os.path.join(args.out, "metrics.csv")).read().splitlines()[1:]
        kept = [r for r in rows if int(r.split(",")[1]) <= int(step)]
        with open(os.path.join(args.out, "metrics.csv"), "w") as f:
            f.write(HEADER + "".join(r + "\n" for r in kept))
        callback = Protocol(args.out, args.seed, float(elapsed), args.eval_every)
        callback.episodes = int(episodes)
        remaining = args.steps - int(step)
        reset = False
        print(f"resuming at step {step}", flush=True)
    else:
        model = SAC("MlpPolicy", env, learning_starts=min(10_000, args.steps // 2), seed=args.seed,
                    verbose=0)
        with open(os.path.join(args.out, "metrics.csv"), "w") as f:
            f.write(HEADER)
        callback = Protocol(args.out, args.seed, 0.0, args.eval_every)
        remaining = args.steps
        reset = True
    model.learn(remaining, callback=callback, reset_num_timesteps=reset)
    mean, std = evaluate(model, EVAL_SEEDS + args.seed)
    print(f"final: {mean:.1f} ± {std:.1f}, {time.time() - callback.start:.0f} s", flush=True)


if __name__ == "__main__":
    main()
