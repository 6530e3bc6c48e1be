"""The Python package (`pip install .`): every cinder env passes Gymnasium's env checker, is
registered as `cinder/<id>`, and the vector env autoresets in the same step with the final
observation kept, equal to single envs stepped alike. Skipped, with the reason, where the
package is not installed."""

import unittest
import warnings

from _helpers import tensors

try:
    import gymnasium as gym
    import numpy as np
    from gymnasium.utils.env_checker import check_env

    import cinder
    MISSING = None
except ImportError as e:  # the package or Gymnasium is not installed
    MISSING = f"cinder's Python package is not installed (pip install .): {e}"


@unittest.skipIf(MISSING, MISSING or "")
class Package(unittest.TestCase):
    def test_every_env_passes_gymnasiums_checker(self):
        ids = cinder.env_ids()
        self.assertGreaterEqual(len(ids), 15)
        for id in ids:
            with self.subTest(id=id), warnings.catch_warnings():
                warnings.simplefilter("ignore")  # infinite Box bounds, no render modes
                env = cinder.make(id)
                check_env(env, skip_render_check=True)
                obs, _ = env.reset(seed=3)
                self.assertTrue(env.observation_space.contains(obs), f"{id}: {obs}")

    def test_every_env_is_registered_under_the_cinder_namespace(self):
        for id in cinder.env_ids():
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                env = gym.make(f"cinder/{id}")
            obs, _ = env.reset(seed=0)
            self.assertTrue(env.observation_space.contains(obs), id)
        # The module prefix imports cinder itself (Gymnasium 1.x has no plugin entry points).
        env = gym.make("cinder:cinder/CartPole-v1")
        self.assertEqual(env.action_space, gym.spaces.Discrete(2))

    def test_discrete_observations_are_ints_and_seeds_repeat(self):
        env = cinder.make("FrozenLake-v1", is_slippery=False)
        obs, _ = env.reset(seed=1)
        self.assertIsInstance(obs, int)
        obs, reward, terminated, truncated, _ = env.step(2)
        self.assertIsInstance(reward, float)
        a, b = cinder.make("Pendulum-v1"), cinder.make("Pendulum-v1")
        np.testing.assert_array_equal(a.reset(seed=9)[0], b.reset(seed=9)[0])

    def test_the_vector_env_autoresets_in_the_same_step_as_single_envs_step(self):
        n, seed = 3, 40
        envs = cinder.make_vec("CartPole-v1", n)
        singles = [cinder.make("CartPole-v1") for _ in range(n)]
        rows, _ = envs.reset(seed=seed)
        for i, single in enumerate(singles):
            np.testing.assert_array_equal(rows[i], single.reset(seed=seed + i)[0])
        rng = np.random.default_rng(0)
        ended = 0
        for _ in range(200):
            actions = rng.integers(0, 2, size=n)
            rows, rewards, terminated, truncated, info = envs.step(actions)
            for i, single in enumerate(singles):
                obs, reward, term, trunc, _ = single.step(int(actions[i]))
                self.assertEqual((terminated[i], truncated[i], rewards[i]), (term, trunc, reward))
                if term or trunc:
                    ended += 1
                    self.assertTrue(info["_final_obs"][i])
                    np.testing.assert_array_equal(info["final_obs"][i], obs)
                    np.testing.assert_array_equal(rows[i], single.reset()[0])
                else:
                    self.assertFalse("_final_obs" in info and info["_final_obs"][i])
                    np.testing.assert_array_equal(rows[i], obs)
        self.assertGreater(ended, n, "the run crossed episode ends")
        threaded = cinder.make_vec("CartPole-v1", n, threads=2)
        one = cinder.make_vec("CartPole-v1", n)
        np.testing.assert_array_equal(threaded.reset(seed=5)[0], one.reset(seed=5)[0])
        for _ in range(50):
            actions = rng.integers(0, 2, size=n)
            for x, y in zip(threaded.step(actions)[:4], one.step(actions)[:4]):
                np.testing.assert_array_equal(x, y)

    def test_bad_input_raises_value_errors(self):
        with self.assertRaises(ValueError):
            cinder.make("NoSuchEnv-v0")
        with self.assertRaises(ValueError):
            cinder.make("FrozenLake-v1", no_such_keyword=1)
        with self.assertRaises(ValueError):
            cinder.make_vec("CartPole-v1", 0)
        envs = cinder.make_vec("CartPole-v1", 2)
        envs.reset(seed=0)
        with self.assertRaises(ValueError):
            envs.step(np.array([0, 1, 1]))
        with self.assertRaises(ValueError):
            envs.step(np.array([0, 7]))
        env = cinder.make("Pendulum-v1")
        env.reset(seed=0)
        with self.assertRaises(ValueError):
            env.step(np.array([np.nan], dtype=np.float32))


if __name__ == "__main__":
    unittest.main()


try:
    import stable_baselines3  # noqa: F401
    NO_SB3 = None
except ImportError:
    NO_SB3 = "stable-baselines3 is not installed"


@unittest.skipIf(MISSING or NO_SB3, MISSING or NO_SB3 or "")
class StableBaselines3Client(unittest.TestCase):
    def test_sb3_ppo_collects_from_cinders_copies_and_bootstraps_truncations(self):
        from stable_baselines3 import PPO
        from cinder.sb3 import CinderSB3VecEnv
        envs = CinderSB3VecEnv("CartPole-v1", 4)
        envs.seed(3)
        obs = envs.reset()
        self.assertEqual(obs.shape, (4, 4))
        # A step that ends an episode carries SB3's terminal observation.
        rng = np.random.default_rng(0)
        for _ in range(100):
            envs.step_async(rng.integers(0, 2, size=4))
            obs, rewards, dones, infos = envs.step_wait()
            for i in np.flatnonzero(dones):
                self.assertEqual(infos[i]["terminal_observation"].shape, (4,))
                self.assertIn("TimeLimit.truncated", infos[i])
        model = PPO("MlpPolicy", envs, n_steps=64, batch_size=64, n_epochs=1, seed=0)
        model.learn(512)
        self.assertGreaterEqual(model.num_timesteps, 512)


@unittest.skipIf(MISSING, MISSING or "")
class Agents(unittest.TestCase):
    def test_train_runs_cinders_loop_and_load_predicts_as_the_run_evaluated(self):
        import tempfile
        with tempfile.TemporaryDirectory() as tmp:
            run = cinder.train("ppo", "CartPole-v1", steps=20_000, seed=1, out=f"{tmp}/run",
                               eval_freq=10_000)
            self.assertEqual(run.steps, 20_000)
            # Random actions last about 22 steps.
            self.assertGreater(run.eval_mean, 100.0, run)
            evals = [r for r in run.metrics() if r["kind"] == "eval"]
            self.assertEqual([r["step"] for r in evals], [10_000.0, 20_000.0])
            agent = cinder.load(run.checkpoint)
            self.assertEqual(agent.algorithm, "ppo")
            env = cinder.make("CartPole-v1")
            # The run's final evaluation: 10 episodes from seeds 1,000,000 + seed + i.
            returns = []
            for i in range(10):
                obs, _ = env.reset(seed=1_000_000 + 1 + i)
                total, done = 0.0, False
                while not done:
                    obs, r, term, trunc, _ = env.step(agent.predict(obs))
                    total, done = total + r, term or trunc
                returns.append(total)
            self.assertAlmostEqual(np.mean(returns), run.eval_mean, places=6)
            self.assertEqual(agent.metadata["cinder.algorithm"], "ppo")
            self.assertEqual(agent.metadata["cinder.step"], 20_000)
            self.assertEqual(agent.metadata["cinder.config"]["seed"], 1)
            self.assertIsNone(agent.q_values(obs))
            batch = agent.predict(np.zeros((3, 4), dtype=np.float32))
            self.assertEqual(batch.shape, (3,))
            with self.assertRaises(ValueError):
                cinder.train("ppo", "CartPole-v1", steps=100, out=f"{tmp}/run")  # a run is there
            with self.assertRaises(ValueError):
                agent.predict(np.zeros(5, dtype=np.float32))
            with self.assertRaises(ValueError):
                cinder.train("ppo", "CartPole-v1", steps=100, out=f"{tmp}/other", n_envs=0)
            # A shipped DQN's Q-values pick its action; a Gaussian policy reports its mean.
            import os
            models = os.path.join(os.path.dirname(__file__), "..", "..", "models")
            dqn = cinder.load(os.path.join(models, "dqn-CartPole-v1.safetensors"))
            probe = np.array([0.0, 0.1, 0.02, -0.1], dtype=np.float32)
            self.assertEqual(int(np.argmax(dqn.q_values(probe))), dqn.predict(probe))
            ppo = cinder.load(os.path.join(models, "ppo-Pendulum-v1.safetensors"))
            mean = ppo.mean(np.array([1.0, 0.0, 0.0], dtype=np.float32))
            self.assertEqual(mean.shape, (1,))
            np.testing.assert_allclose(ppo.predict(np.array([1.0, 0.0, 0.0])),
                                       np.clip(mean, -2.0, 2.0), rtol=1e-6)
            with open(f"{tmp}/corrupt.safetensors", "wb") as f:
                f.write(b"not a checkpoint")
            with self.assertRaises(ValueError):
                cinder.load(f"{tmp}/corrupt.safetensors")


@unittest.skipIf(MISSING, MISSING or "")
class Training(unittest.TestCase):
    def setUp(self):
        import tempfile
        self.tmp = tempfile.TemporaryDirectory()
        self.addCleanup(self.tmp.cleanup)

    def run_dqn(self, name, steps=3000, **options):
        return cinder.train("dqn", "CartPole-v1", steps=steps, seed=0, eval_freq=1000,
                            checkpoint_freq=1000, out=f"{self.tmp.name}/{name}", **options)

    def test_the_callback_sees_every_event_and_false_ends_the_run(self):
        events = []

        def watch(event):
            events.append(event)
            return not (event["event"] == "evaluation" and event["step"] >= 2000)

        run = self.run_dqn("stopped", steps=5000, callback=watch)
        kinds = [(e["event"], e["step"]) for e in events if e["event"] != "episode"]
        self.assertEqual(kinds, [("evaluation", 1000), ("checkpoint", 1000),
                                 ("evaluation", 2000), ("checkpoint", 2000)])
        self.assertEqual(run.steps, 2000)
        self.assertIn("callback returned False", run.report["stopped_by"])
        episodes = [e for e in events if e["event"] == "episode"]
        train_rows = [r for r in run.metrics() if r["kind"] == "train"]
        self.assertEqual([e["return"] for e in episodes],
                         [r["return"] for r in train_rows])
        evals = [r["return"] for r in run.metrics() if r["kind"] == "eval"]
        self.assertEqual([e["mean"] for e in events if e["event"] == "evaluation"], evals)
        # A callback that never stops the run leaves its numbers as they are.
        quiet = self.run_dqn("quiet", callback=lambda e: None)
        plain = self.run_dqn("plain")
        self.assertEqual(tensors(quiet.checkpoint), tensors(plain.checkpoint))

    def test_an_exception_interrupts_and_resume_ends_bit_identical(self):
        def fail(event):
            if event["event"] == "checkpoint" and event["step"] == 2000:
                raise RuntimeError("stop here")

        with self.assertRaisesRegex(RuntimeError, "stop here"):
            self.run_dqn("interrupted", steps=5000, callback=fail, save_replay=True)
        resumed = cinder.resume(f"{self.tmp.name}/interrupted")
        whole = self.run_dqn("whole", steps=5000)
        self.assertEqual(resumed.steps, 5000)
        self.assertEqual(resumed.eval_mean, whole.eval_mean)
        self.assertEqual(tensors(resumed.checkpoint), tensors(whole.checkpoint))
        with self.assertRaises(ValueError):
            cinder.resume(f"{self.tmp.name}/no-such-run")

    def test_ctrl_c_raises_keyboard_interrupt_and_leaves_a_resumable_run(self):
        import os
        import signal
        import subprocess
        import sys
        import time
        out = f"{self.tmp.name}/ctrl-c"
        script = ("import cinder, sys\n"
                  "try:\n"
                  f"    cinder.train('dqn', 'CartPole-v1', steps=10_000_000, out={out!r})\n"
                  "except KeyboardInterrupt:\n"
                  "    sys.exit(42)\n")
        child = subprocess.Popen([sys.executable, "-c", script])
        # Interrupt once the run is under way (its metrics file exists).
        deadline = time.time() + 60
        while not os.path.exists(f"{out}/metrics.csv") and time.time() < deadline:
            time.sleep(0.1)
        time.sleep(1.0)
        child.send_signal(signal.SIGINT)
        self.assertEqual(child.wait(timeout=60), 42)
        self.assertTrue(os.path.exists(f"{out}/resume.json"))
        self.assertTrue(os.path.exists(f"{out}/model.safetensors"))
        agent = cinder.load(f"{out}/model.safetensors")
        self.assertGreater(agent.metadata["cinder.step"], 0)


class _Corridor(gym.Env if MISSING is None else object):
    """A user's own env: walk right along 5 cells to the goal (reward 1), −0.01 a step."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(0.0, 4.0, (1,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.position = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.position = 0
        return np.array([self.position], dtype=np.float32), {}

    def step(self, action):
        self.position = int(np.clip(self.position + (1 if action == 1 else -1), 0, 4))
        done = self.position == 4
        obs = np.array([self.position], dtype=np.float32)
        return obs, 1.0 if done else -0.01, done, False, {}


@unittest.skipIf(MISSING, MISSING or "")
class UsersEnvs(unittest.TestCase):
    def setUp(self):
        import tempfile
        self.tmp = tempfile.TemporaryDirectory()
        self.addCleanup(self.tmp.cleanup)

    def test_trains_on_gym_ids_gymnasium_envs_and_factories(self):
        out = self.tmp.name
        by_id = cinder.train("dqn", "gym:CartPole-v1", steps=1500, seed=0, eval_freq=500,
                             out=f"{out}/by-id")
        # A gymnasium.Env made from a registered id trains as that id: the same run.
        by_env = cinder.train("dqn", gym.make("CartPole-v1"), steps=1500, seed=0,
                              eval_freq=500, out=f"{out}/by-env")
        self.assertEqual(tensors(by_id.checkpoint), tensors(by_env.checkpoint))
        self.assertEqual(by_id.eval_mean, by_env.eval_mean)
        # The user's own class, through a factory: trained, evaluated and checkpointed.
        run = cinder.train("dqn", _Corridor, steps=3000, seed=0, eval_freq=1000,
                           max_episode_steps=50, out=f"{out}/corridor",
                           learning_starts=500)
        self.assertEqual(run.steps, 3000)
        self.assertEqual(len([r for r in run.metrics() if r["kind"] == "eval"]), 3)
        agent = cinder.load(run.checkpoint)
        self.assertEqual(agent.metadata["cinder.env"]["id"], "gym:cinder-user/_Corridor-v0")
        # An instance that cannot be copied (for training and evaluation) is refused with what
        # to do instead.
        import threading
        locked = _Corridor()
        locked.lock = threading.Lock()
        with self.assertRaisesRegex(cinder.CinderError, "pass a factory"):
            cinder.train("dqn", locked, steps=100, max_episode_steps=50,
                         out=f"{out}/instance")
        with self.assertRaisesRegex(ValueError, "time limit"):
            cinder.train("dqn", _Corridor, steps=100, out=f"{out}/no-limit")


@unittest.skipIf(MISSING, MISSING or "")
class Stubs(unittest.TestCase):
    def test_the_type_stubs_match_the_extension_module(self):
        import importlib.util
        import subprocess
        import sys
        if importlib.util.find_spec("mypy") is None:
            self.skipTest("mypy is not installed (pip install mypy); CI installs it")
        result = subprocess.run([sys.executable, "-m", "mypy.stubtest", "cinder._cinder"],
                                capture_output=True, text=True)
        self.assertEqual(result.returncode, 0, result.stdout + result.stderr)


class _Reach(gym.Env if MISSING is None else object):
    """A user's continuous env: move a point on a line to 0.5 (reward −distance)."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.x = 0.0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-1.0, 1.0))
        return np.array([self.x], dtype=np.float32), {}

    def step(self, action):
        self.x = float(np.clip(self.x + 0.2 * float(np.asarray(action)[0]), -2.0, 2.0))
        return np.array([self.x], dtype=np.float32), -abs(self.x - 0.5), False, False, {}


class _Broken(_Reach):
    def step(self, action):
        raise RuntimeError("the user's step failed")


@unittest.skipIf(MISSING, MISSING or "")
class UsersInstances(unittest.TestCase):
    def setUp(self):
        import tempfile
        self.tmp = tempfile.TemporaryDirectory()
        self.addCleanup(self.tmp.cleanup)

    def test_sac_learns_an_instance_of_the_users_own_env(self):
        instance = _Reach()
        run = cinder.train("sac", instance, steps=3000, seed=0, eval_freq=3000,
                           max_episode_steps=20, out=f"{self.tmp.name}/reach",
                           learning_starts=500)
        # Random actions score about −16 over 20 steps; reaching 0.5 and staying, about −2.
        self.assertGreater(run.eval_mean, -6.0, run)
        self.assertEqual(instance.x, 0.0)  # the instance itself was copied, never stepped

    def test_a_python_env_that_raises_is_a_cinder_error_with_its_message(self):
        with self.assertRaisesRegex(cinder.CinderError, "the user's step failed"):
            cinder.train("sac", _Broken(), steps=200, max_episode_steps=20,
                         out=f"{self.tmp.name}/broken")
        self.assertTrue(issubclass(cinder.CinderError, ValueError))
        with self.assertRaises(cinder.CinderError):
            cinder.make("NoSuchEnv-v0")

    def test_a_shipped_models_predict_equals_cinder_act(self):
        import json
        import os
        import subprocess
        root = os.path.join(os.path.dirname(__file__), "..", "..")
        binary = os.path.join(root, "target", "release", "cinder")
        if not os.path.exists(binary):
            self.skipTest("target/release/cinder is not built (cargo build --release)")
        model = os.path.join(root, "models", "ppo-Pendulum-v1.safetensors")
        obs = np.array([0.6, -0.8, 1.5], dtype=np.float32)
        line = subprocess.run([binary, "act", model, "--obs", "0.6,-0.8,1.5"],
                              capture_output=True, text=True, check=True).stdout
        action = json.loads(line.strip().splitlines()[-1])["action"]
        np.testing.assert_array_equal(cinder.load(model).predict(obs),
                                      np.array(action, dtype=np.float32))
