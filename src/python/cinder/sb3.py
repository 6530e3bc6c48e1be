"""cinder's vector env as a Stable-Baselines3 `VecEnv`, so SB3's algorithms collect from copies
stepped in Rust:

    from stable_baselines3 import PPO
    from cinder.sb3 import CinderSB3VecEnv
    model = PPO("MlpPolicy", CinderSB3VecEnv("CartPole-v1", 8)).learn(100_000)

SB3's conventions: `reset()` returns only the observations; `step_wait()` returns
`(obs, rewards, dones, infos)` with `dones = terminated | truncated`, the finished episode's last
observation in `infos[i]["terminal_observation"]` and `infos[i]["TimeLimit.truncated"]` set
on a truncation (what SB3 bootstraps from). Seeds given with `seed(s)` apply at the next
`reset()`, copy i seeded s + i.
"""

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from . import CinderVecEnv


class CinderSB3VecEnv(VecEnv):
    """`num_envs` copies of a cinder env for Stable-Baselines3 (see the module doc)."""

    def __init__(self, id, num_envs, threads=1, **kwargs):
        self._envs = CinderVecEnv(id, num_envs, threads=threads, **kwargs)
        super().__init__(num_envs, self._envs.single_observation_space,
                         self._envs.single_action_space)
        self._actions = None
        self._seed = None

    def reset(self):
        obs, _ = self._envs.reset(seed=self._seed)
        self._seed = None
        return obs

    def step_async(self, actions):
        self._actions = np.asarray(actions)

    def step_wait(self):
        obs, rewards, terminated, truncated, info = self._envs.step(self._actions)
        dones = terminated | truncated
        infos = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = info["final_obs"][i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, rewards.astype(np.float32), dones, infos

    def seed(self, seed=None):
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def close(self):
        pass

    def get_attr(self, attr_name, indices=None):
        return [getattr(self._envs, attr_name, None) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name, value, indices=None):
        raise AttributeError(f"cinder's copies have no settable attribute {attr_name}")

    def env_method(self, method_name, *args, indices=None, **kwargs):
        if method_name == "action_masks":
            masks = self._envs.action_masks()
            return [None if masks is None else masks[i] for i in self._get_indices(indices)]
        raise AttributeError(f"cinder's copies have no method {method_name}")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._get_indices(indices)]
