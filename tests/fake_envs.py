"""Toy gymnasium envs for the tests, made through gym.make's "module:id" syntax.

    python algos/dqn_cartpole.py --env-id tests.fake_envs:MultiDiscreteToy-v0

(with the repository root on PYTHONPATH). Importing this module registers the ids.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class MultiDiscreteToy(gym.Env):
    """A flat Box observation (as the MLP files want) but a MultiDiscrete action space (which DQN cannot use)."""

    def __init__(self, render_mode: str | None = None) -> None:
        self.render_mode = render_mode
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.action_space = spaces.MultiDiscrete([2, 3])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return np.zeros(3, dtype=np.float32), {}

    def step(self, action):
        return np.zeros(3, dtype=np.float32), 0.0, True, False, {}


if "MultiDiscreteToy-v0" not in gym.registry:
    gym.register("MultiDiscreteToy-v0", entry_point=MultiDiscreteToy, max_episode_steps=10)


class DriftToy(gym.Env):
    """A vector task whose state lives outside plain attributes (as Box2D's does): env_state cannot capture it."""

    def __init__(self, render_mode: str | None = None) -> None:
        self.render_mode = render_mode
        self.observation_space = spaces.Box(-100.0, 100.0, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Discrete(2)
        self._world = {"t": 0}  # a dict: not a plain attribute

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._world = {"t": 0}
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action):
        self._world["t"] += 1
        t = self._world["t"]
        obs = np.array([t, action], dtype=np.float32)
        return obs, float(action), t >= 20, False, {}


if "DriftToy-v0" not in gym.registry:
    gym.register("DriftToy-v0", entry_point=DriftToy)
