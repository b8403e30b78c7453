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


class CompositeToy(gym.Env):
    """A corridor of 5 cells seen through a composite observation (``kind``: "tuple" or "dict"): the cell as a
    Discrete part, a Box part with the last action and a constant, and (dict) a MultiBinary flag of the goal's
    side. Action 1 moves right; reaching the last cell pays 1 and ends the episode. Renders a 5-cell strip; its
    state can be captured, so a resume with the buffer is exact."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, kind: str = "dict", render_mode: str | None = None) -> None:
        self.kind, self.render_mode, self.cell, self.last = kind, render_mode, 0, 0
        parts = {"cell": spaces.Discrete(5), "motion": spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)}
        if kind == "dict":
            self.observation_space = spaces.Dict({**parts, "side": spaces.MultiBinary(2)})
        else:
            self.observation_space = spaces.Tuple((parts["cell"], parts["motion"]))
        self.action_space = spaces.Discrete(2)

    def _obs(self):
        motion = np.array([self.last * 2 - 1, 0.5], dtype=np.float32)
        if self.kind == "dict":
            return {"cell": self.cell, "motion": motion, "side": np.array([1, 0], dtype=np.int8)}
        return (self.cell, motion)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.cell, self.last = int(self.np_random.integers(0, 2)), 0
        return self._obs(), {}

    def step(self, action):
        self.last = int(action)
        self.cell = min(4, self.cell + 1) if action == 1 else max(0, self.cell - 1)
        done = self.cell == 4
        return self._obs(), float(done), done, False, {}

    def capture_state(self) -> dict:  # what dqn_core.env_state saves for an exact resume
        return {"cell": self.cell, "last": self.last}

    def restore_state(self, state: dict) -> None:
        self.cell, self.last = int(state["cell"]), int(state["last"])

    def render(self):
        frame = np.zeros((8, 40, 3), dtype=np.uint8)
        frame[:, self.cell * 8:(self.cell + 1) * 8] = 255
        return frame


for kind in ("dict", "tuple"):
    if f"CompositeToy{kind.title()}-v0" not in gym.registry:
        gym.register(f"CompositeToy{kind.title()}-v0", entry_point=CompositeToy, kwargs={"kind": kind},
                     max_episode_steps=30)
