"""cinder.ray on a local Ray cluster that the tests start and stop on 127.0.0.1: sweeps as
Tune trials equal to `cinder.train`, a killed trial restarting from its checkpoint to the same
weights, and IMPALA's rollout actors (versions, V-trace ratios, a dead actor replaced).
Skipped, with a message, where Ray is not installed (`pip install ".[ray]"`; CI installs it)."""

import os
import tempfile
import unittest

from _helpers import tensors

try:
    import ray
    import cinder.ray as cray
except ImportError as e:  # pragma: no cover - depends on the machine
    ray = None
    SKIP = f"Ray is not installed ({e}); pip install '.[ray]'"
else:
    SKIP = None

import cinder


@unittest.skipIf(SKIP is not None, SKIP)
class RayTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        cray.init_local(num_cpus=2)

    @classmethod
    def tearDownClass(cls):
        ray.shutdown()
        cls.tmp.cleanup()

    def path(self, *parts):
        return os.path.join(self.tmp.name, *parts)

    def reference(self, seed, steps):
        """The same run through `cinder.train` (what `cinder train` gives)."""
        return cinder.train("dqn", "CartPole-v1", steps=steps, seed=seed, eval_freq=1000,
                            out=self.path(f"reference-s{seed}-{steps}"), overwrite=True)

    def test_two_trial_sweep_equals_cinder_train(self):
        rows = cray.sweep("dqn", "CartPole-v1", seeds=[0, 1], steps=3000, eval_freq=1000,
                          storage_path=self.path("sweep"), name="two-trials")
        self.assertEqual([r["seed"] for r in rows], [0, 1])
        for row in rows:
            reference = self.reference(row["seed"], 3000)
            self.assertEqual(row["final_eval"], reference.eval_mean)
            self.assertEqual(row["best_eval"], reference.best_eval_mean)
            self.assertIsNone(row["resumed_from"])
            self.assertEqual(tensors(os.path.join(row["run_dir"], "model.safetensors")),
                             tensors(reference.checkpoint))
        # Two seeds, two runs: not one run reported twice.
        self.assertNotEqual(tensors(os.path.join(rows[0]["run_dir"], "model.safetensors")),
                            tensors(os.path.join(rows[1]["run_dir"], "model.safetensors")))

    def test_killed_trial_restarts_from_its_checkpoint_to_the_same_weights(self):
        rows = cray.sweep("dqn", "CartPole-v1", seeds=[0], steps=4000, eval_freq=1000,
                          storage_path=self.path("killed"), name="killed",
                          _kill_after_checkpoint=1)
        (row,) = rows
        # The worker died after the first checkpoint and the trial went on from one.
        self.assertIsNotNone(row["resumed_from"])
        self.assertGreater(row["resumed_from"], 0)
        self.assertLess(row["resumed_from"], 4000)
        # ... and trained only from there: its first event came after the checkpoint.
        self.assertGreater(row["attempt_first_step"], row["resumed_from"])
        reference = self.reference(0, 4000)
        self.assertEqual(row["final_eval"], reference.eval_mean)
        self.assertEqual(tensors(os.path.join(row["run_dir"], "model.safetensors")),
                         tensors(reference.checkpoint))

    def test_stale_rollouts_carry_their_version_and_vtrace_sees_the_ratio(self):
        learner = cinder._cinder.ImpalaLearner("CartPole-v1", 0)
        first = ray.put(learner.weights())
        stale = cray.RolloutActor.remote("CartPole-v1", 4, 1)
        fresh = cray.RolloutActor.remote("CartPole-v1", 4, 2)
        ray.get(stale.rollout.remote(first, 0, 8))
        for _ in range(5):
            weights = ray.put(learner.weights())
            rollout = ray.get(fresh.rollout.remote(weights, learner.version(), 64))
            self.assertEqual(rollout["version"], learner.version())
            on_policy = cray.learn(learner, rollout)
            # Data of the weights being learned: every ratio π/μ is 1.
            self.assertLess(on_policy["log_ratio_abs_mean"], 1e-4)
        self.assertEqual(learner.version(), 5)
        # The stale actor is never sent the new weights (None keeps its own).
        old = ray.get(stale.rollout.remote(None, learner.version(), 64))
        self.assertEqual(old["version"], 0)
        corrected = cray.learn(learner, old)
        self.assertGreater(corrected["log_ratio_abs_mean"], 1e-3)
        self.assertTrue(all(v == v for v in corrected.values()))  # no NaN

    def test_a_dead_rollout_actor_is_replaced_and_the_learner_goes_on(self):
        killed = []

        def on_update(info):
            if info["update"] == 3 and not killed:
                ray.kill(info["actors"][0])
                killed.append(info["update"])

        result = cray.impala("CartPole-v1", actors=2, steps=20_000, seed=0, envs_per_actor=4,
                             rollout_steps=64, eval_freq=0, on_update=on_update)
        self.assertEqual(killed, [3])
        self.assertEqual(result["replaced_actors"], 1)
        self.assertGreaterEqual(result["steps"], 20_000)
        self.assertGreater(result["updates"], 3)

    def test_a_learner_rejects_a_rollout_of_the_wrong_shape(self):
        learner = cinder._cinder.ImpalaLearner("CartPole-v1", 0)
        worker = cray._Worker("CartPole-v1", 2, 0)
        rollout = worker.rollout(learner.weights(), 0, 4)
        rollout["observations"] = rollout["observations"][:, :, :3]
        with self.assertRaisesRegex(ValueError, "does not match"):
            cray.learn(learner, rollout)
        with self.assertRaisesRegex(ValueError, "set_weights first"):
            cray._Worker("CartPole-v1", 2, 0).rollout(None, 0, 4)
        pendulum = cinder._cinder.ImpalaLearner("Pendulum-v1", 0)
        with self.assertRaisesRegex(ValueError, "this worker's env"):
            worker.rollout(pendulum.weights(), 1, 4)


if __name__ == "__main__":
    unittest.main()
