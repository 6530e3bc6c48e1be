"""`cinder train --tensorboard DIR` read back with TensorBoard's own event reader.

A short DQN run on CartPole-v1 writes metrics.csv and event files; every evaluation, training
episode and loss in metrics.csv must be in the event files under its SB3-style tag, at the same
step, with the same value (to float32, TensorBoard's scalar type).

    python3 -m unittest discover -s tests/python -v      # CINDER_BIN defaults to target/release/cinder

Skipped, with a message, where the tensorboard package is not installed (CI installs it).
"""

import csv
import os
import pathlib
import subprocess
import tempfile
import unittest

try:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
except ImportError:  # pragma: no cover
    EventAccumulator = None

ROOT = pathlib.Path(__file__).resolve().parents[2]
BIN = os.environ.get("CINDER_BIN", str(ROOT / "target" / "release" / "cinder"))


@unittest.skipIf(EventAccumulator is None, "tensorboard is not installed (pip install tensorboard): skipped")
class TensorBoardMatchesMetrics(unittest.TestCase):
    def test_every_metrics_row_is_a_scalar_at_its_step(self):
        with tempfile.TemporaryDirectory() as tmp:
            run, logs = pathlib.Path(tmp) / "run", pathlib.Path(tmp) / "tb"
            subprocess.run(
                [BIN, "train", "--algo", "dqn", "--env", "CartPole-v1", "--steps", "3000",
                 "--eval-freq", "1000", "--out", str(run), "--tensorboard", str(logs),
                 "--no-progress"],
                check=True, capture_output=True,
            )
            with open(run / "metrics.csv") as f:
                rows = list(csv.DictReader(f))
            events = EventAccumulator(str(logs), size_guidance={"scalars": 0})
            events.Reload()
            tags = set(events.Tags()["scalars"])

            def scalars(tag):
                return [(e.step, e.value) for e in events.Scalars(tag)]

            def expect(tag, kind, column):
                want = [(int(r["step"]), float(r[column])) for r in rows
                        if r["kind"] == kind and r[column] != ""]
                got = scalars(tag)
                self.assertEqual([s for s, _ in got], [s for s, _ in want], tag)
                for (_, g), (_, w) in zip(got, want):
                    self.assertAlmostEqual(g, w, delta=1e-6 * max(1.0, abs(w)), msg=tag)

            self.assertTrue(any(r["kind"] == "eval" for r in rows))
            expect("eval/mean_reward", "eval", "return")
            expect("eval/std_reward", "eval", "eval_std")
            expect("rollout/episode_return", "train", "return")
            expect("rollout/episode_length", "train", "length")
            losses = [c for c in rows[0] if c.startswith("loss_")]
            self.assertTrue(losses)
            for column in losses:
                tag = "train/" + column[len("loss_"):]
                self.assertIn(tag, tags)
                want = [(int(r["step"]), float(r[column])) for r in rows if r[column] != ""]
                got = scalars(tag)
                self.assertEqual([s for s, _ in got], [s for s, _ in want], tag)
                for (_, g), (_, w) in zip(got, want):
                    self.assertAlmostEqual(g, w, delta=1e-6 * max(1.0, abs(w)), msg=tag)
            self.assertIn("time/fps", tags)


if __name__ == "__main__":
    unittest.main()
