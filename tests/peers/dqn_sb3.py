#!/usr/bin/env python3
"""Stable-Baselines3's DQN beside cinder's, update by update (issue #21).

Not part of the build: run it with a Python that has stable-baselines3 2.9, gymnasium 1.4,
safetensors and numpy (e.g. `python3 -m venv /work/venv-sb3 && /work/venv-sb3/bin/pip install
stable-baselines3==2.9.* gymnasium==1.4.* safetensors numpy`). Torch runs on one thread.

    dqn_sb3.py dump OUT_DIR [--steps 1000]   SB3's train step on fixed minibatches, recorded
    dqn_sb3.py fixture OUT_DIR FIXTURE       the small checked-in slice of a dump
    dqn_sb3.py compare DUMP_A DUMP_B         largest differences between two dumps
    dqn_sb3.py train --seed S                a whole zoo run, then evaluate_policy (20 episodes)

`dump` builds SB3's DQN with rl-baselines3-zoo's CartPole-v1 preset, writes its initial q_net
in cinder's layout (`q_net.layers.{i}.weight` as [in, out], `q_net.layers.{i}.bias`), draws a
fixed sequence of minibatches from the replay buffer of a real SB3 zoo run (seed 100, 20k
steps), and runs SB3's own `DQN.train` on them (its replay buffer's `sample` is replaced by
the fixed sequence; nothing else is touched). Between training rounds of `gradient_steps`
(128) it calls SB3's `_on_step` 256 times, as `collect_rollouts` does between rounds in a run
(train_freq 256), so the target network is copied exactly when a run copies it. It records,
per gradient step, the loss, the gradient norm before and after `clip_grad_norm_`, and at
steps 1, 10, 128 and 1000 the batch's Q(x, u) and TD targets (before the update) and the
weights and Adam moments (after it). tests/suite/dqn_parity.rs compares cinder against the dump.
"""

import argparse
import json
import os
import sys

import numpy as np
import torch as th
from safetensors.numpy import save_file

th.set_num_threads(1)

import gymnasium as gym  # noqa: E402
from stable_baselines3 import DQN  # noqa: E402
from stable_baselines3.common.evaluation import evaluate_policy  # noqa: E402
from stable_baselines3.common.logger import Logger  # noqa: E402

# rl-baselines3-zoo hyperparams/dqn.yml, CartPole-v1 (n_timesteps 5e4).
ZOO = dict(
    learning_rate=2.3e-3,
    batch_size=64,
    buffer_size=100_000,
    learning_starts=1000,
    gamma=0.99,
    target_update_interval=10,
    train_freq=256,
    gradient_steps=128,
    exploration_fraction=0.16,
    exploration_final_eps=0.04,
    policy_kwargs=dict(net_arch=[256, 256]),
)
TOTAL_STEPS = 50_000
RECORD_AT = (1, 10, 128, 1000)


def make_model(seed):
    return DQN("MlpPolicy", "CartPole-v1", seed=seed, verbose=0, device="cpu", **ZOO)


def linears(model):
    return [m for m in model.q_net.q_net if isinstance(m, th.nn.Linear)]


def cinder_tensors(model, prefix=""):
    """The online q_net in cinder's names and layout (Burn's Linear weight is [in, out])."""
    out = {}
    for i, layer in enumerate(linears(model)):
        out[f"{prefix}q_net.layers.{i}.weight"] = layer.weight.detach().numpy().T.copy()
        out[f"{prefix}q_net.layers.{i}.bias"] = layer.bias.detach().numpy().copy()
    return out


def adam_moments(model, prefix):
    state = model.policy.optimizer.state
    out = {}
    for i, layer in enumerate(linears(model)):
        for name, p in (("weight", layer.weight), ("bias", layer.bias)):
            s = state[p]
            for key, leaf in (("exp_avg", "m"), ("exp_avg_sq", "v")):
                t = s[key].detach().numpy()
                out[f"{prefix}{leaf}.q_net.layers.{i}.{name}"] = (t.T if t.ndim == 2 else t).copy()
    return out


def check_torch_init(model):
    """SB3's QNetwork keeps torch's nn.Linear init: W, b ~ U(±1/√fan_in)."""
    report = []
    for i, layer in enumerate(linears(model)):
        bound = 1.0 / np.sqrt(layer.in_features)
        for name, p in (("weight", layer.weight), ("bias", layer.bias)):
            x = p.detach().numpy().ravel()
            assert np.abs(x).max() <= bound, (i, name)
            report.append(
                f"layer {i} {name}: max|x| {np.abs(x).max():.4f} bound {bound:.4f} "
                f"std {x.std():.4f} (uniform {bound / np.sqrt(3):.4f})"
            )
    return report


def collect_replay(seed, steps):
    data_model = make_model(seed)
    data_model.learn(steps)
    rb = data_model.replay_buffer
    if steps == 0:
        raise ValueError("the data run needs steps")
    n = rb.pos
    dones = rb.dones[:n, 0] * (1 - rb.timeouts[:n, 0])
    return dict(
        obs=rb.observations[:n, 0].astype(np.float32),
        actions=rb.actions[:n, 0, 0].astype(np.int64),
        rewards=rb.rewards[:n, 0].astype(np.float32),
        next_obs=rb.next_observations[:n, 0].astype(np.float32),
        terminated=dones.astype(np.float32),
        truncated=rb.timeouts[:n, 0].astype(np.float32),
    ), data_model


def dump(out_dir, steps, seed, data_seed, data_steps, start_trained, pool, permute=False, float64=False):
    os.makedirs(out_dir, exist_ok=True)
    replay, data_model = collect_replay(data_seed, data_steps)
    n = len(replay["rewards"])
    rng = np.random.default_rng(12345)
    if pool:
        # Minibatches drawn from a random subset of the buffer (a smaller replay buffer), so
        # that a fixture of them stays small.
        rows = rng.choice(n, size=pool, replace=False)
        idx = rows[rng.integers(0, pool, size=(steps, ZOO["batch_size"]))]
    else:
        idx = rng.integers(0, n, size=(steps, ZOO["batch_size"]))
    batches = {k: replay[k][idx] for k in ("obs", "actions", "rewards", "next_obs", "terminated")}
    if permute:
        # The same minibatches with their rows in another order: the same update in exact
        # arithmetic, other float32 roundings (a baseline for how fast roundings grow).
        order = np.random.default_rng(7).permutation(ZOO["batch_size"])
        idx = idx[:, order]
    batches = {k: replay[k][idx] for k in ("obs", "actions", "rewards", "next_obs", "terminated")}
    batches["index"] = idx.astype(np.int64)

    model = make_model(seed)
    init_report = check_torch_init(model)
    if start_trained:
        # Start from the data run's trained q_net (and a fresh Adam): large TD errors, so
        # the clip and the Huber loss's linear part are active.
        model.q_net.load_state_dict(data_model.q_net.state_dict())
        model.q_net_target.load_state_dict(data_model.q_net.state_dict())
    save_file(cinder_tensors(model), os.path.join(out_dir, "init.safetensors"))
    dtype = th.float64 if float64 else th.float32
    if float64:
        import stable_baselines3.common.policies as policies

        model.policy.double()
        # SB3 casts Box observations to float32 before the network; keep them float64.
        policies.preprocess_obs = lambda obs, space, normalize_images=True: obs.double()
    model.set_logger(Logger(folder=None, output_formats=[]))
    model._total_timesteps = TOTAL_STEPS
    model._current_progress_remaining = 1.0

    # The fixed minibatch sequence replaces the buffer's sampling.
    step = {"k": 0}
    sample = model.replay_buffer.sample  # keep the real one for its tensor layout

    def fixed_sample(batch_size, env=None):
        k = step["k"]
        data = sample(1, env)  # a ReplayBufferSamples of the right types, refilled below
        as_t = lambda a: th.as_tensor(a).to(dtype) if a.dtype != np.int64 else th.as_tensor(a)  # noqa: E731
        return data._replace(
            observations=as_t(batches["obs"][k]),
            actions=as_t(batches["actions"][k].reshape(-1, 1)),
            next_observations=as_t(batches["next_obs"][k]),
            dones=as_t(batches["terminated"][k].reshape(-1, 1)),
            rewards=as_t(batches["rewards"][k].reshape(-1, 1)),
        )

    # The real buffer needs one stored transition for `sample(1)` to return its types.
    env = model.get_env()
    o = env.reset()
    o2, r, d, info = env.step(np.array([0]))
    model.replay_buffer.add(o, o2, np.array([[0]]), r, d, info)
    model.replay_buffer.sample = fixed_sample

    trace = {"loss": [], "grad_norm": [], "grad_norm_clipped": []}
    record = {}
    orig_clip = th.nn.utils.clip_grad_norm_
    orig_huber = th.nn.functional.smooth_l1_loss

    def huber(current, target, *a, **kw):
        loss = orig_huber(current, target, *a, **kw)
        k = step["k"] + 1
        trace["loss"].append(loss.item())
        if k in RECORD_AT:
            record[f"step{k}.q"] = current.detach().numpy().ravel().copy()
            record[f"step{k}.target"] = target.detach().numpy().ravel().copy()
        return loss

    def clip(params, max_norm, *a, **kw):
        params = list(params)
        norm = orig_clip(params, max_norm, *a, **kw)
        grads = [p.grad for p in params if p.grad is not None]
        trace["grad_norm"].append(float(norm))
        trace["grad_norm_clipped"].append(float(th.sqrt(sum((g.double() ** 2).sum() for g in grads))))
        return norm

    def after_step(optimizer, args, kwargs):
        step["k"] += 1
        k = step["k"]
        if k in RECORD_AT:
            record.update(cinder_tensors(model, f"step{k}."))
            record.update(adam_moments(model, f"step{k}."))

    th.nn.functional.smooth_l1_loss = huber
    th.nn.utils.clip_grad_norm_ = clip
    model.policy.optimizer.register_step_post_hook(after_step)
    rounds = []
    done = 0
    while done < steps:
        # The env steps of one rollout (train_freq = 256): SB3 copies the target in `_on_step`
        # every target_update_interval = 10 of them.
        for _ in range(ZOO["train_freq"]):
            model._on_step()
        n_round = min(ZOO["gradient_steps"], steps - done)
        model.train(gradient_steps=n_round, batch_size=ZOO["batch_size"])
        rounds.append(n_round)
        done += n_round
    th.nn.functional.smooth_l1_loss = orig_huber
    th.nn.utils.clip_grad_norm_ = orig_clip
    assert step["k"] == steps

    save_file(
        {k: np.ascontiguousarray(v) for k, v in batches.items()},
        os.path.join(out_dir, "batches.safetensors"),
    )
    record.update({k: np.asarray(v, dtype=np.float64) for k, v in trace.items()})
    record["rounds"] = np.asarray(rounds, dtype=np.int64)
    save_file(record, os.path.join(out_dir, "trace.safetensors"))
    g = np.asarray(trace["grad_norm"])
    summary = dict(
        steps=steps,
        rounds=rounds,
        replay_size=n,
        replay_terminated=int(replay["terminated"].sum()),
        replay_truncated=int(replay["truncated"].sum()),
        steps_clipped=int((g > 10.0).sum()),
        first_clipped=int(np.argmax(g > 10.0)) + 1 if (g > 10).any() else None,
        loss_first=trace["loss"][0],
        loss_last=trace["loss"][-1],
        init=init_report,
        versions=dict(
            torch=th.__version__,
            sb3=__import__("stable_baselines3").__version__,
            gymnasium=gym.__version__,
            numpy=np.__version__,
        ),
    )
    with open(os.path.join(out_dir, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    print(json.dumps(summary, indent=1))


def fixture(dump_dir, path, start, steps):
    """Steps `start+1 ..= start+steps` of a dump: the weights before them (also the target
    network, when `start` is a round boundary), their batches and SB3's weights after."""
    from safetensors.numpy import load_file

    batches = load_file(os.path.join(dump_dir, "batches.safetensors"))
    trace = load_file(os.path.join(dump_dir, "trace.safetensors"))
    init = load_file(os.path.join(dump_dir, "init.safetensors"))
    out = {}
    if start == 0:
        out.update({f"start.{k}": v for k, v in init.items()})
    else:
        out.update({f"start.{k[len(f'step{start}.'):]}": v for k, v in trace.items()
                    if k.startswith(f"step{start}.q_net.")})
    end = start + steps
    out.update({f"end.{k[len(f'step{end}.'):]}": v for k, v in trace.items()
                if k.startswith(f"step{end}.q_net.")})
    # The distinct transitions the batches use (`pool.*`) and each batch row's index into
    # them (`batch.index`, [steps, batch_size]).
    used = batches["index"][start:end]
    rows, first, inverse = np.unique(used.ravel(), return_index=True, return_inverse=True)
    for k, v in batches.items():
        if k != "index":
            flat = v[start:end].reshape((-1,) + v.shape[2:])
            out[f"pool.{k}"] = np.ascontiguousarray(flat[first])
    out["batch.index"] = inverse.reshape(used.shape).astype(np.int32)
    for k in ("loss", "grad_norm", "grad_norm_clipped"):
        out[k] = trace[k][start:end].astype(np.float32)
    save_file(out, path, metadata={
        "source": "tests/peers/dqn_sb3.py fixture; Stable-Baselines3 2.9 DQN.train, zoo CartPole-v1",
        "steps": str(steps),
    })
    print(f"{path}: {os.path.getsize(path)} bytes, {len(out)} tensors")


def compare(a_dir, b_dir, tol):
    """The largest relative difference of every recorded quantity between two dumps (e.g.
    float32 against float64, or rows permuted), as tests/suite/dqn_parity.rs prints it for cinder."""
    from safetensors.numpy import load_file

    a = load_file(os.path.join(a_dir, "trace.safetensors"))
    b = load_file(os.path.join(b_dir, "trace.safetensors"))
    same_rows = np.array_equal(
        load_file(os.path.join(a_dir, "batches.safetensors"))["obs"],
        load_file(os.path.join(b_dir, "batches.safetensors"))["obs"],
    )
    rel = lambda x, y: float(np.abs(x.astype(np.float64) - y).max() / max(np.abs(y).max(), 1e-30))  # noqa: E731
    first = None
    for k in ("loss", "grad_norm", "grad_norm_clipped"):
        e = np.abs(a[k] - b[k]) / np.maximum(np.abs(b[k]), 1e-30)
        over = np.nonzero(e > tol)[0]
        print(f"{k:>50}: max relative error {e.max():.3e} (step {e.argmax() + 1})"
              + (f", first beyond {tol:g} at step {over[0] + 1}" if len(over) else ""))
        if len(over) and (first is None or over[0] + 1 < first[0]):
            first = (over[0] + 1, k)
    for name in sorted(b):
        if not name.startswith("step") or (not same_rows and name.endswith((".q", ".target"))):
            continue
        print(f"{name:>50}: max relative error {rel(a[name], b[name]):.3e}")
    if first:
        print(f"first divergence beyond {tol:g}: step {first[0]}, {first[1]}")


def train(seed, episodes):
    import time

    t0 = time.time()
    model = make_model(seed)
    model.learn(TOTAL_STEPS)
    wall = time.time() - t0
    eval_env = gym.make("CartPole-v1")
    mean, std = evaluate_policy(model, eval_env, n_eval_episodes=episodes, deterministic=True)
    print(json.dumps(dict(seed=seed, eval_mean=mean, eval_std=std, steps=model.num_timesteps,
                          wall_s=round(wall, 1))))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("dump")
    d.add_argument("out")
    d.add_argument("--steps", type=int, default=1000)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--data-seed", type=int, default=100)
    d.add_argument("--data-steps", type=int, default=20_000)
    d.add_argument("--start-trained", action="store_true",
                   help="start from the data run's q_net instead of a fresh initialisation")
    d.add_argument("--pool", type=int, default=0,
                   help="draw the minibatches from this many random transitions of the buffer")
    d.add_argument("--permute", action="store_true",
                   help="shuffle the rows of every minibatch (a rounding baseline)")
    d.add_argument("--float64", action="store_true",
                   help="run SB3's update in float64 (the exact-arithmetic reference)")
    f = sub.add_parser("fixture")
    f.add_argument("dump")
    f.add_argument("path")
    f.add_argument("--start", type=int, default=0)
    f.add_argument("--steps", type=int, default=128)
    c = sub.add_parser("compare")
    c.add_argument("a")
    c.add_argument("b", help="the reference")
    c.add_argument("--tol", type=float, default=1e-3)
    t = sub.add_parser("train")
    t.add_argument("--seed", type=int, required=True)
    t.add_argument("--episodes", type=int, default=20)
    a = p.parse_args()
    if a.cmd == "dump":
        dump(a.out, a.steps, a.seed, a.data_seed, a.data_steps, a.start_trained, a.pool, a.permute, a.float64)
    elif a.cmd == "compare":
        compare(a.a, a.b, a.tol)
    elif a.cmd == "fixture":
        fixture(a.dump, a.path, a.start, a.steps)
    else:
        train(a.seed, a.episodes)


if __name__ == "__main__":
    sys.exit(main())
