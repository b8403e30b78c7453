"""The task ladder's vector tasks: gymnasium's classic control and toy text, Box2D, and our GridWorld.

- ``OneHot(env)``: a ``Discrete(n)`` observation (FrozenLake's cell, GridWorld's index) becomes a
  float32 one-hot vector of length n, ``Box(0, 1, (n,))``.
- ``check_vector_obs(env, env_id)``: ``UsageError`` unless the observation is a flat ``Box`` vector.
- ``make_classic_env(env_id, seed=None, render_mode=None)``: ``gym_make`` + ``OneHot`` for a
  discrete observation + those checks + ``EpisodeStats``, for the MLP files. ``seed`` seeds the
  action and observation spaces; pass it to the first ``env.reset(seed=...)`` too. Our own ids
  (``dqn/GridWorld-v0`` and the others of ``dqn_core.envs.gridworld``) are registered on import.
- ``FAMILY``: what the harness needs: this family plays every vector model whose env no other
  family owns; Box2D's tasks need the ``box2d`` extra.
"""

from __future__ import annotations

import re
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import RecordConstructorArgs

from dqn_core.envs import Family, gridworld
from dqn_core.envs.common import EpisodeStats, check_discrete, gym_make, seed_spaces
from dqn_core.errors import UsageError

gridworld.register()


class OneHot(gym.ObservationWrapper, RecordConstructorArgs):
    """A Discrete(n) observation as a float32 one-hot vector of length n."""

    def __init__(self, env: gym.Env) -> None:
        RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        if not isinstance(env.observation_space, spaces.Discrete):
            raise TypeError(f"OneHot needs a Discrete observation space, got {env.observation_space}")
        self.n, self.first = int(env.observation_space.n), int(env.observation_space.start)
        self.observation_space = spaces.Box(0.0, 1.0, shape=(self.n,), dtype=np.float32)

    def observation(self, observation: Any) -> np.ndarray:
        vector = np.zeros(self.n, dtype=np.float32)
        vector[int(observation) - self.first] = 1.0
        return vector


def check_vector_obs(env: gym.Env, env_id: str) -> None:
    space = env.observation_space
    if isinstance(space, spaces.Box) and len(space.shape) >= 2:
        raise UsageError(f"{env_id} has image observations {space.shape}; use algos/dqn_atari.py for pixels")
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise UsageError(f"the MLP Q-network needs a flat Box observation; {env_id} has {space}")


def make_classic_env(env_id: str, seed: int | None = None, render_mode: str | None = None) -> gym.Env:
    if re.search(r"^ALE/|NoFrameskip-v\d+$", env_id):  # without loading the ALE: vector files never do
        raise UsageError(f"{env_id} is an Atari game with image observations; use algos/dqn_atari.py")
    env = gym_make(env_id, hint="; for Atari games use algos/dqn_atari.py", render_mode=render_mode)
    check_discrete(env, env_id)
    if isinstance(env.observation_space, spaces.Discrete):
        env = OneHot(env)
    check_vector_obs(env, env_id)
    env = EpisodeStats(env)
    seed_spaces(env, seed)
    return env


def model_env(env_id: str, trained: dict[str, Any], network: dict[str, Any], seed: int | None = None,
              render_mode: str | None = None) -> gym.Env:
    """The env a vector model plays (``dqn_core.experiment.env_for_model``)."""
    return make_classic_env(env_id, seed=seed, render_mode=render_mode)


FAMILY = Family("classic", model_env, plays="vectors", register=gridworld.register,
                extras={"gymnasium.envs.box2d": "box2d"}, training_file="algos/dqn_cartpole.py")
