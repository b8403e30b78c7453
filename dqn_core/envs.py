"""Classic-control environments for the MLP files, with the checks DQN needs.

- ``make_classic_env(env_id, seed)``: ``gym.make(env_id)`` wrapped in ``EpisodeStats`` (so
  ``info["episode"] = {"r", "l"}`` arrives at each episode end, as in the Atari chain), after
  checking that the action space is ``Discrete`` and the observation is a flat ``Box`` vector.
- ``check_discrete(env)`` / ``check_vector_obs(env)`` raise ``UsageError`` with one line naming
  the fix; ``gym_make(env_id, **kwargs)`` turns an unknown id into such a line with close matches.
"""

from __future__ import annotations

import difflib

import gymnasium as gym
from gymnasium import spaces

from dqn_core.atari import EpisodeStats
from dqn_core.errors import UsageError


def gym_make(env_id: str, hint: str = "", **kwargs) -> gym.Env:
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.Error:
        if env_id in gym.registry:
            raise
        close = difflib.get_close_matches(env_id, list(gym.registry), n=3, cutoff=0.6)
        suggestion = f"; did you mean {', '.join(close)}?" if close else ""
        raise UsageError(f"unknown env id {env_id!r}{suggestion}{hint}") from None


def check_discrete(env: gym.Env, env_id: str) -> None:
    if not isinstance(env.action_space, spaces.Discrete):
        raise UsageError(f"DQN needs a Discrete action space; {env_id} has {env.action_space}")


def check_vector_obs(env: gym.Env, env_id: str) -> None:
    space = env.observation_space
    if isinstance(space, spaces.Box) and len(space.shape) >= 2:
        raise UsageError(
            f"{env_id} has image observations {space.shape}; use algos/dqn_atari.py for pixels"
        )
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise UsageError(f"the MLP Q-network needs a flat Box observation; {env_id} has {space}")


def make_classic_env(env_id: str, seed: int | None = None, render_mode: str | None = None) -> gym.Env:
    env = gym_make(env_id, hint="; for Atari games use algos/dqn_atari.py", render_mode=render_mode)
    check_discrete(env, env_id)
    check_vector_obs(env, env_id)
    env = EpisodeStats(env)
    if seed is not None:
        env.action_space.seed(seed)
        env.observation_space.seed(seed)
    return env
