"""cinder's frames against Gymnasium's own: for a few states of each classic-control env, set
in both, `render()` of `cinder.make(id, render_mode="rgb_array")` has Gymnasium's size and
differs from Gymnasium's frame only along the edges that Gymnasium anti-aliases. Skipped, with
the reason, where the package or pygame (`pip install "gymnasium[classic-control]"`) is
missing."""

import unittest

try:
    import gymnasium as gym
    import numpy as np
    import pygame  # noqa: F401  (Gymnasium's renderer)

    import cinder
    MISSING = None
except ImportError as e:
    MISSING = f"needs cinder's package and pygame (pip install 'gymnasium[classic-control]'): {e}"

# (id, states set through `unwrapped.state` in Gymnasium and `set_state` in cinder).
STATES = [
    ("CartPole-v1", [[0.0, 0.0, 0.0, 0.0], [-1.2, 0.3, 0.15, -0.2], [1.9, 0.0, -0.2, 0.0]]),
    ("Pendulum-v1", [[0.0, 0.0], [2.5, 1.0], [-1.0, -3.0]]),
    ("MountainCar-v0", [[-0.5, 0.0], [-1.1, 0.01], [0.4, 0.03]]),
    ("MountainCarContinuous-v0", [[-0.5, 0.0], [0.2, 0.02]]),
    ("Acrobot-v1", [[0.0, 0.0, 0.0, 0.0], [1.0, -0.5, 0.0, 0.0], [3.0, 2.0, 0.0, 0.0]]),
]


def differing(a, b):
    """The fraction of pixels whose colours differ by more than 48 in some channel."""
    return float(np.mean(np.abs(a.astype(int) - b.astype(int)).max(axis=2) > 48))


@unittest.skipIf(MISSING, MISSING or "")
class Frames(unittest.TestCase):
    def test_frames_match_gymnasiums_at_the_same_states(self):
        for env_id, states in STATES:
            ours = cinder.make(env_id, render_mode="rgb_array")
            theirs = gym.make(env_id, render_mode="rgb_array")
            ours.reset(seed=0)
            theirs.reset(seed=0)
            for state in states:
                with self.subTest(env=env_id, state=state):
                    ours._env.set_state(state)
                    theirs.unwrapped.state = np.array(state, dtype=np.float64)
                    a, b = ours.render(), theirs.render()
                    self.assertEqual(a.shape, b.shape)
                    self.assertEqual(a.dtype, np.uint8)
                    # Edges only: well under 1% of the pixels.
                    self.assertLess(differing(a, b), 0.01)
                    # ... and not a blank frame passing for a close one.
                    self.assertGreater(float(np.mean(b.min(axis=2) < 200)), 0.001)
            theirs.close()

    def test_a_moved_state_is_a_different_frame(self):
        env = cinder.make("CartPole-v1", render_mode="rgb_array")
        env.reset(seed=0)
        first = env.render()
        for i in range(10):
            env.step(i % 2)
        self.assertGreater(differing(first, env.render()), 0.001)
        self.assertIsNone(cinder.make("CartPole-v1").render())  # no render_mode


if __name__ == "__main__":
    unittest.main()


@unittest.skipIf(MISSING, MISSING or "")
class Boards(unittest.TestCase):
    def test_grid_boards_have_gymnasiums_sizes(self):
        for env_id, kwargs in [("FrozenLake-v1", {}), ("FrozenLake-v1", {"map_name": "8x8"}),
                               ("Taxi-v4", {})]:
            with self.subTest(env=env_id, kwargs=kwargs):
                ours = cinder.make(env_id, render_mode="rgb_array", **kwargs)
                theirs = gym.make(env_id, render_mode="rgb_array", **kwargs)
                ours.reset(seed=0)
                theirs.reset(seed=0)
                self.assertEqual(ours.render().shape, theirs.render().shape)
                theirs.close()
