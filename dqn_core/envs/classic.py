"""The task ladder's vector tasks: gymnasium's classic control and toy text, Box2D, and our GridWorld.

- ``check_vector_obs(env, env_id)``: ``UsageError`` unless ``gymnasium.spaces.flatten`` makes a
  vector of the observation (``dqn_core.envs.common.flattenable``): images go to the pixel files, Text, Graph and
  Sequence spaces are refused in one line naming the space.
- ``make_classic_env(env_id, seed=None, render_mode=None, frame_stack=1)``: ``gym_make`` + those
  checks + gymnasium's ``FlattenObservation`` (one-hot for discrete parts: FrozenLake's cell,
  GridWorld's index, any Tuple or Dict of parts) and ``DtypeObservation`` to float32 for an
  observation that is not already a flat Box + ``EpisodeStats``, for the MLP files. With
  ``frame_stack`` k > 1 the observation is the last k of them, oldest first, flattened into one
  vector (``FrameStack``: at reset k copies of the first). ``seed`` seeds the
  action and observation spaces; pass it to the first ``env.reset(seed=...)`` too. Our own ids
  (``dqn/GridWorld-v0`` and the others of ``dqn_core.envs.gridworld``) are registered on import.
- ``vector_ids()``: the registered ids of classic control, toy text, Box2D and GridWorld that
  ``make_classic_env`` builds here (discrete actions, a vector observation); ``ACTION_NAMES``: what
  the actions of the ladder's control tasks do.
- ``FAMILY``: what the harness needs: this family plays every vector model whose env no other
  family owns; Box2D's tasks need the ``box2d`` extra.
"""

from __future__ import annotations

import re
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.wrappers import DtypeObservation, FlattenObservation

from dqn_core.envs import Family, gridworld
from dqn_core.envs.common import EpisodeStats, FrameStack, check_discrete, flattenable, gym_make, seed_spaces
from dqn_core.errors import UsageError

gridworld.register()


def check_vector_obs(env: gym.Env, env_id: str) -> None:
    space = env.observation_space
    if isinstance(space, spaces.Box) and len(space.shape) >= 2:
        raise UsageError(f"{env_id} has image observations {space.shape}; use algos/dqn_atari.py for pixels")
    if not flattenable(space):
        raise UsageError(f"the MLP Q-network needs an observation gymnasium can flatten into a vector (Box, Discrete, "
                         f"MultiDiscrete, MultiBinary, or a Tuple or Dict of them); {env_id} has {space}")


def make_classic_env(env_id: str, seed: int | None = None, render_mode: str | None = None,
                     frame_stack: int = 1) -> gym.Env:
    if re.search(r"^ALE/|NoFrameskip-v\d+$", env_id):  # without loading the ALE: vector files never do
        raise UsageError(f"{env_id} is an Atari game with image observations; use algos/dqn_atari.py")
    rendering = {"render_mode": render_mode} if render_mode else {}  # some envs (POPGym's) take no render_mode
    env = gym_make(env_id, hint="; for Atari games use algos/dqn_atari.py", **rendering)
    check_discrete(env, env_id)
    check_vector_obs(env, env_id)
    if not (isinstance(env.observation_space, spaces.Box) and len(env.observation_space.shape) == 1):
        # gymnasium's own flattening (one-hot for the discrete parts), as float32 numbers for the MLP and the buffer;
        # casting a float64 Box's bounds to float32 makes gymnasium warn, which says nothing to fix here
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*precision lowered by casting to float32")
            env = DtypeObservation(FlattenObservation(env), np.float32)
    env = EpisodeStats(env)
    if frame_stack > 1:
        env = FlattenObservation(FrameStack(env, k=frame_stack))
    seed_spaces(env, seed)
    return env


def model_env(env_id: str, trained: dict[str, Any], network: dict[str, Any], seed: int | None = None,
              render_mode: str | None = None) -> gym.Env:
    """The env a vector model plays (``dqn_core.experiment.env_for_model``), with the frame stack it was trained on."""
    return make_classic_env(env_id, seed=seed, render_mode=render_mode, frame_stack=trained.get("frame_stack") or 1)


ACTION_NAMES = {"LunarLander-v3": ["nothing", "left engine", "main engine", "right engine"],
                "CartPole-v1": ["push left", "push right"], "MountainCar-v0": ["left", "none", "right"],
                "Acrobot-v1": ["torque -1", "torque 0", "torque +1"]}
_VECTOR_MODULES = ("gymnasium.envs.classic_control", "gymnasium.envs.toy_text", "gymnasium.envs.box2d",
                   "dqn_core.envs.gridworld")


def vector_ids() -> list[str]:
    """The registered ids of ``_VECTOR_MODULES`` that ``make_classic_env`` builds (Box2D's only with its extra)."""
    ids = []
    for env_id, spec in gym.registry.items():
        if isinstance(spec.entry_point, str) and spec.entry_point.startswith(_VECTOR_MODULES):
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # "CartPole-v0 is out of date": listing it is not using it
                    make_classic_env(env_id).close()
            except UsageError:  # continuous actions, image observations, a missing extra
                continue
            ids.append(env_id)
    return ids


FAMILY = Family("classic", model_env, plays="vectors", register=gridworld.register,
                extras={"gymnasium.envs.box2d": "box2d"}, training_file="algos/dqn_cartpole.py",
                env_ids=vector_ids, action_names=lambda env_id, env: ACTION_NAMES.get(env_id))
