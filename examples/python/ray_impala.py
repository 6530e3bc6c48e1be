"""IMPALA on CartPole-v1 with rollout workers as Ray actors (docs/ray.md): REINFORCE with a
value baseline and V-trace, learning in this process from the rollouts the actors return.
The 8 env copies are split over the actors (8, 4, 2 per actor), so an update learns from
the same amount of data whatever the number of actors. One JSON line per run:

    python examples/python/ray_impala.py --actors 1,2,4 --seeds 0,1,2 --steps 200000

Without `--address` a local Ray cluster is started; `--address auto` joins a running one.
"""

import argparse
import json
import os

import ray

import cinder.ray


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--actors", default="1,2,4", help="comma-separated actor counts")
    parser.add_argument("--seeds", default="0", help="comma-separated seeds")
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--envs", type=int, default=8,
                        help="env copies in all, split evenly over the actors")
    parser.add_argument("--rollout-steps", type=int, default=256)
    parser.add_argument("--rollouts-per-update", type=int, default=1)
    parser.add_argument("--eval-freq", type=int, default=10_000)
    parser.add_argument("--out", default=None, help="save each run's model under OUT/")
    parser.add_argument("--address", default=None, help="a running Ray cluster's address")
    args = parser.parse_args()
    counts = [int(a) for a in args.actors.split(",")]
    if args.address is not None:
        ray.init(address=args.address)
    else:
        # One logical CPU per actor, even where the cores are fewer (they then share them).
        cinder.ray.init_local(num_cpus=max(os.cpu_count() or 1, max(counts)))
    for actors in counts:
        for seed in [int(s) for s in args.seeds.split(",")]:
            out = None if args.out is None else f"{args.out}/impala-a{actors}-s{seed}"
            r = cinder.ray.impala(args.env, actors=actors, steps=args.steps, seed=seed,
                                  envs_per_actor=max(1, args.envs // actors),
                                  rollout_steps=args.rollout_steps, eval_freq=args.eval_freq,
                                  rollouts_per_update=args.rollouts_per_update,
                                  out=out)
            evals = r["evaluations"]
            print(json.dumps({
                "env": args.env, "actors": actors, "seed": seed, "steps": r["steps"],
                "envs_per_actor": max(1, args.envs // actors),
                "rollouts_per_update": args.rollouts_per_update,
                "final_eval": evals[-1][1], "best_eval": max(m for _, m, _ in evals),
                "first_475": next((s for s, m, _ in evals if m >= 475), None),
                "steps_per_s": round(r["steps_per_s"]), "wall_s": round(r["wall_s"], 2),
                "staleness_mean": round(r["staleness_mean"], 2),
                "staleness_max": r["staleness_max"], "replaced_actors": r["replaced_actors"],
                "evaluations": evals}), flush=True)


if __name__ == "__main__":
    main()
