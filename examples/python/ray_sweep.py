"""Seeds of one algorithm on one env as Ray Tune trials (docs/ray.md), one JSON line per trial:

    python examples/python/ray_sweep.py --algo ppo --env CartPole-v1 --seeds 0,1,2 --steps 100000

Without `--address` a local Ray cluster is started; `--address auto` (or `HOST:6379`) joins a
running one. The run directories are cinder's: `cinder report` aggregates them over seeds.
"""

import argparse
import json

import cinder.ray


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="ppo")
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated seeds")
    parser.add_argument("--steps", type=int, default=None, help="env steps (the preset's if unset)")
    parser.add_argument("--eval-freq", type=int, default=None)
    parser.add_argument("--address", default=None, help="a running Ray cluster's address")
    parser.add_argument("--storage", default="runs/ray", help="where Tune keeps its trials")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                        help="an [agent] setting, e.g. --set learning_rate=3e-4")
    args = parser.parse_args()
    agent = {}
    for item in args.set:
        key, _, value = item.partition("=")
        agent[key] = json.loads(value)
    rows = cinder.ray.sweep(args.algo, args.env, seeds=[int(s) for s in args.seeds.split(",")],
                            steps=args.steps, agent=agent, eval_freq=args.eval_freq,
                            storage_path=args.storage, address=args.address)
    for row in rows:
        print(json.dumps({k: row[k] for k in ("seed", "final_eval", "best_eval", "run_dir",
                                              "wall_s")}))


if __name__ == "__main__":
    main()
