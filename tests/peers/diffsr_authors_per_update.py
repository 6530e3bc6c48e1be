#!/usr/bin/env python3
"""Milliseconds per update of the Diff-SR authors' PyTorch agent (issue #20), for the side-by-side
table in docs/performance.md. Not part of the build, and none of the authors' code is in the
project: it is imported from a checkout outside it.

    diffsr_authors_per_update.py --repo /path/to/haotiansun14/rl-rep [--threads 1] [--updates 200]

Builds `agent/diffsrsac`'s `DIFFSRSACAgent` at the Diff-SR paper's sizes on Pendulum-v1's
dimensions (state 3, action 1 in [-2, 2]): features d 256, ψ(s, a) one hidden layer of 256, the
score network one hidden layer of 512, critics and actor 256 wide, `extra_feature_steps = 0`, so
that one `train()` is one score step, one critic step and one actor (and entropy) step on a
batch of 256, on the CPU. The replay holds 10,000 random transitions (the cost of an update
does not depend on what the data are). Prints one JSON line: the median over five blocks of
ms per `train()` call.

cinder's figure for the same sizes comes from `cinder bench updates --only "diffsr-Pendulum-v1 +
critic_fourier"` (the issue's starting sizes; its ψ has two hidden layers of 256) and
`--only "psi_hidden = [256]"` (one, as the authors').
"""

import argparse
import json
import os
import statistics
import sys
import time


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--repo", required=True, help="a checkout of haotiansun14/rl-rep")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--updates", type=int, default=200, help="timed updates per block")
    parser.add_argument("--batch", type=int, default=256)
    args = parser.parse_args()

    import numpy as np
    import torch

    torch.set_num_threads(args.threads)
    # The authors' utils import the retired `gym` package for env helpers this script does not
    # use; Gymnasium stands in for it.
    import gymnasium

    sys.modules.setdefault("gym", gymnasium)
    sys.path.insert(0, os.path.abspath(args.repo))
    from agent.diffsrsac.diffsrsac_agent import DIFFSRSACAgent
    from utils.buffer import ReplayBuffer

    torch.manual_seed(0)
    np.random.seed(0)
    state_dim, action_dim = 3, 1
    action_space = gymnasium.spaces.Box(-2.0, 2.0, (action_dim,), np.float32)
    agent = DIFFSRSACAgent(
        state_dim=state_dim,
        action_dim=action_dim,
        action_space=action_space,
        feature_dim=256,
        phi_hidden_dim=256,
        phi_hidden_depth=1,
        nabla_mu_hidden_dim=512,
        nabla_mu_hidden_depth=1,
        hidden_dim=256,
        extra_feature_steps=0,
    )
    buffer = ReplayBuffer(state_dim, action_dim, max_size=10_000)
    rng = np.random.default_rng(0)
    for _ in range(10_000):
        buffer.add(
            rng.normal(size=state_dim),
            rng.uniform(-2, 2, size=action_dim),
            rng.normal(size=state_dim),
            rng.normal(),
            0.0,
        )
    for _ in range(20):  # warm-up: allocator, autograd caches
        agent.train(buffer, args.batch)
    blocks = []
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(args.updates):
            agent.train(buffer, args.batch)
        blocks.append((time.perf_counter() - start) * 1e3 / args.updates)
    print(json.dumps({
        "library": "rl-rep diffsrsac (PyTorch %s)" % torch.__version__,
        "threads": args.threads,
        "batch": args.batch,
        "updates_per_block": args.updates,
        "ms_per_update": statistics.median(blocks),
        "blocks": blocks,
    }))


if __name__ == "__main__":
    main()
