"""Stable-Baselines3 ``VecEnv`` around the batched AsvDocking env (for the PPO comparison only).

SB3 wants auto-reset on done with the last observation in
``infos[i]["terminal_observation"]`` and ``TimeLimit.truncated`` on truncation:
the batched env's ``SAME_STEP`` autoreset mode gives exactly that
(``info["final_obs"]``).
"""

from __future__ import annotations

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from .torchrl_env import make_vec_env


class AsvDockingSB3VecEnv(VecEnv):
    def __init__(self, num_envs: int, env_id: str = "AsvDocking-v0", kwargs: dict | None = None,
                 task: dict | None = None, seed: int = 0):
        self.vec = make_vec_env(num_envs, env_id, kwargs, task, autoreset_mode=AutoresetMode.SAME_STEP)
        super().__init__(num_envs, self.vec.single_observation_space, self.vec.single_action_space)
        self._seed = seed
        self._actions = None

    def reset(self):
        obs, _ = self.vec.reset(seed=self._seed)
        self._seed = None
        return obs

    def step_async(self, actions):
        self._actions = np.asarray(actions)

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.vec.step(self._actions)
        done = terminated | truncated
        infos = [{} for _ in range(self.num_envs)]
        if done.any():
            final = info["final_obs"]
            for i in np.flatnonzero(done):
                infos[i] = {"terminal_observation": final[i].copy(), "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                            "outcome": info["final_info"]["outcome"][i]}
        return obs, reward.astype(np.float32), done, infos

    def close(self):
        self.vec.close()

    def seed(self, seed=None):
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def get_attr(self, attr_name, indices=None):
        return [getattr(self.vec, attr_name, None) for _ in self._idx(indices)]

    def set_attr(self, attr_name, value, indices=None):
        setattr(self.vec, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [getattr(self.vec, method_name)(*args, **kwargs) for _ in self._idx(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._idx(indices)]

    def _idx(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else indices
