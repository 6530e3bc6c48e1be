"""`cinder report` against rliable (Agarwal et al. 2021) on the same synthetic scores.

Run directories with a minimal run.toml and metrics.csv are written for 2 algorithms x 3 tasks
x 5 seeds; `cinder report --json` must give rliable's IQM and mean exactly (and numpy's median of
the pooled scores: rliable's median is over per-task means), its
probability of improvement exactly, and its 95% stratified-bootstrap interval of the IQM to
within the spread two independent bootstraps of 20,000 resamples show (different random
streams, so not bit-equal).

    python3 -m unittest discover -s tests/python -v      # CINDER_BIN defaults to target/release/cinder

Skipped, with a message, where rliable is not installed (CI installs it).
"""

import json
import os
import pathlib
import subprocess
import tempfile
import unittest

import numpy as np

try:
    from rliable import library as rly
    from rliable import metrics
except ImportError:  # pragma: no cover
    rly = None

ROOT = pathlib.Path(__file__).resolve().parents[2]
BIN = os.environ.get("CINDER_BIN", str(ROOT / "target" / "release" / "cinder"))
TASKS = ["Hopper-v5", "Walker2d-v5", "HalfCheetah-v5"]
SEEDS = 5


def write_run(root, algo, env, seed, scores):
    """A run directory whose evaluations are `scores` at steps 10k, 20k, ..."""
    run = root / f"{algo}-{env}-s{seed}"
    run.mkdir()
    (run / "run.toml").write_text(
        f'algo = "{algo}"\nenv = "{env}"\nbackend = "flex"\nseed = {seed}\n\n'
        "[train]\ntotal_steps = 30000\n\n[agent]\n"
    )
    rows = ["kind,step,episode,return,length,eval_std,time_s,steps_per_s"]
    for i, s in enumerate(scores):
        rows.append(f"eval,{10000 * (i + 1)},{i},{s!r},1000,0,0,0")
    (run / "metrics.csv").write_text("\n".join(rows) + "\n")
    return run


@unittest.skipIf(rly is None, "rliable is not installed (pip install rliable): skipped")
class ReportMatchesRliable(unittest.TestCase):
    def setUp(self):
        rng = np.random.default_rng(7)
        # [seed, task]: algo "b" is better on two tasks, worse on one; a tie on nothing.
        self.final = {
            "a": rng.normal([3000, 1500, 5000], [400, 300, 900], size=(SEEDS, 3)),
            "b": rng.normal([3300, 1200, 6000], [300, 500, 700], size=(SEEDS, 3)),
        }
        self.tmp = tempfile.TemporaryDirectory()
        root = pathlib.Path(self.tmp.name)
        self.dirs = []
        for algo, final in self.final.items():
            for seed in range(SEEDS):
                for t, env in enumerate(TASKS):
                    curve = [final[seed, t] * 0.3, final[seed, t] * 0.7, final[seed, t]]
                    self.dirs.append(str(write_run(root, algo, env, seed, curve)))

    def tearDown(self):
        self.tmp.cleanup()

    def report(self, *args):
        out = subprocess.run(
            [BIN, "report", *self.dirs, "--json", *args],
            check=True, capture_output=True, text=True,
        ).stdout
        return {g["group"]: g for g in map(json.loads, out.splitlines())}

    def test_point_estimates_and_improvement_match_rliable(self):
        groups = self.report("--group-by", "algo", "--reps", "2000")
        for algo, scores in self.final.items():
            g = groups[algo]
            self.assertEqual(g["n"], SEEDS * len(TASKS))
            self.assertAlmostEqual(g["iqm"], metrics.aggregate_iqm(scores), places=6)
            self.assertAlmostEqual(g["mean"], metrics.aggregate_mean(scores), places=6)
            # rliable's aggregate_median is the median over tasks of the per-task means; cinder's
            # is the median of the pooled run scores (over seeds, for one task: docs/report.md).
            self.assertAlmostEqual(g["median"], float(np.median(scores)), places=6)
        # cinder orders tasks by env id; rliable needs the same columns for both.
        want = metrics.probability_of_improvement(self.final["b"], self.final["a"])
        got = [i for i in groups["b"]["improvement"] if i["over"] == "a"][0]["probability"]
        self.assertAlmostEqual(got, want, places=9)

    def test_iqm_interval_matches_rliable_stratified_bootstrap(self):
        groups = self.report("--group-by", "algo", "--reps", "20000", "--seed", "3")
        reps = 20000
        for algo, scores in self.final.items():
            _, cis = rly.get_interval_estimates(
                {algo: scores}, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=reps
            )
            low, high = cis[algo][:, 0]
            got_low, got_high = groups[algo]["iqm_ci"]
            width = high - low
            # Two bootstraps of 20k resamples agree on a percentile to ~1% of the width.
            self.assertLess(abs(got_low - low), 0.05 * width, (algo, got_low, low))
            self.assertLess(abs(got_high - high), 0.05 * width, (algo, got_high, high))

    def test_one_task_groups_are_per_env(self):
        groups = self.report("--reps", "500")
        self.assertEqual(len(groups), 2 * len(TASKS))
        for algo, scores in self.final.items():
            for t, env in enumerate(TASKS):
                g = groups[f"{algo} · {env}"]
                self.assertEqual(g["n"], SEEDS)
                self.assertAlmostEqual(g["iqm"], metrics.aggregate_iqm(scores[:, t:t + 1]), places=6)


if __name__ == "__main__":
    unittest.main()
