"""Crafter (Hafner 2021) as a gymnasium env, its frames for the frame-once buffer, and the Crafter score.

Crafter is a 2D open world with Minecraft's tech tree (wood, a table, a pickaxe, stone, iron,
diamonds) and 22 achievements; it is our runnable stand-in for MineRL and MineDojo.

- ``CrafterEnv(size=64, length=10000, seed=None, render_mode=None)``: the ``crafter`` package's
  env behind the gymnasium API. ``Discrete(17)`` actions, ``(size, size, 3)`` uint8 RGB frames,
  Crafter's own reward (+1 for each achievement first unlocked in the episode, +-0.1 per health
  point gained or lost). ``terminated`` means the player died; ``truncated`` means the episode
  reached ``length`` steps. ``reset(seed=s)`` restarts the world sequence from seed ``s`` (the
  n-th episode after it is always the same world, and the same actions play out the same in it:
  the adapter orders Crafter's per-chunk creature sets, whose order otherwise follows memory
  addresses and decides which creature despawns). The last step's ``info["episode_extras"]``
  holds ``achievement_<name>``: 1.0 if it was unlocked in the episode, else 0.0, for all 22; with
  ``dqn_core.envs.EpisodeStats`` above it they land in ``info["episode"]``.
- ``CrafterFrame(env, color=False)``: grayscale ``(size, size)`` uint8, or with ``color`` the RGB
  frame channels first, ``(3, size, size)``. Either is one frame of the frame-once buffer.
- ``make_crafter_env(seed=None, *, env_id="dqn/Crafter-v0", frame_stack=4, color=False, size=64,
  length=10000, render_mode=None)``: ``CrafterEnv`` (registered as ``dqn/Crafter-v0``) ->
  ``EpisodeStats -> CrafterFrame -> FrameStack``.
- ``crafter_score(success_rates)``: the paper's score, ``exp(mean_i ln(1 + s_i)) - 1`` over the
  achievements' success rates ``s_i`` in percent: 0 when nothing is ever unlocked, 100 when all
  are unlocked in every episode. ``summarize(means)`` turns the mean 0/1 extras of some episodes
  into ``{"crafter_score": ...}`` (for ``Experiment(summarize=...)``).
- ``training_summary(means, episodes)``: the line a run ends with: the score and the achievements
  unlocked over all its training episodes (the paper's number), or None without episodes.
- ``model_env(env_id, trained, network, seed, render_mode)``: the env a trained model plays, from
  the args it was trained with (``dqn_core.experiment.env_for_model``).

``crafter`` is the optional extra ``.[crafter]``; without it, ``CrafterEnv`` is one error line that
names it. The world lives outside plain attributes, so a resumed run starts a new episode.
"""

from __future__ import annotations

import collections
import math
from typing import Any

import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import RecordConstructorArgs

from dqn_core.envs import Family
from dqn_core.envs.common import EpisodeStats, FrameStack, Info, seed_spaces
from dqn_core.errors import UsageError

MISSING = 'Crafter is not installed; install it with: pip install -e ".[crafter]"'
PREFIX = "achievement_"


def _crafter():
    try:
        import crafter
    except ImportError:
        raise UsageError(MISSING) from None
    return crafter


def achievements() -> list[str]:
    """Crafter's 22 achievement names, in its own order."""
    return list(_crafter().constants.achievements)


class _InsertionOrderedSet(dict):
    """The set methods Crafter's engine calls on a chunk's objects, iterating in insertion order."""

    def add(self, item: Any) -> None:
        self[item] = None

    def remove(self, item: Any) -> None:
        del self[item]


def _ordered_chunks(world: Any) -> None:
    """Crafter keeps each chunk's creatures in a set, whose order follows their memory addresses, and picks the
    one to despawn by index into it: the same seed and actions then play out differently from run to run. This
    makes every later ``world.reset`` build insertion-ordered chunks instead."""
    reset = world.reset

    def ordered_reset(seed: int | None = None) -> None:
        reset(seed=seed)
        world._chunks = collections.defaultdict(_InsertionOrderedSet)

    world.reset = ordered_reset


class CrafterEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, size: int = 64, length: int = 10_000, seed: int | None = None,
                 render_mode: str | None = None) -> None:
        crafter = _crafter()
        self._env = crafter.Env(size=(size, size), length=length, seed=0 if seed is None else seed)
        _ordered_chunks(self._env._world)
        self.names = list(crafter.constants.achievements)
        self.action_names = list(crafter.constants.actions)
        self.observation_space = spaces.Box(0, 255, (size, size, 3), dtype=np.uint8)
        self.action_space = spaces.Discrete(len(self.action_names))
        self.render_mode = render_mode
        self._last: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: Info | None = None) -> tuple[np.ndarray, Info]:
        super().reset(seed=seed)
        if seed is not None:  # crafter draws world n from (seed, n): restart the sequence
            self._env._seed, self._env._episode = int(seed), 0
        self._last = self._env.reset()
        return self._last, {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, Info]:
        obs, reward, done, info = self._env.step(int(action))
        self._last = obs
        dead = info["discount"] == 0
        out: Info = {"achievements": info["achievements"], "inventory": info["inventory"]}
        if done:
            out["episode_extras"] = {PREFIX + name: float(info["achievements"][name] > 0) for name in self.names}
        return obs, float(reward), bool(dead), bool(done and not dead), out

    def render(self) -> np.ndarray | None:
        """The current view at 256x256 (the agent sees it at ``size``), for GIFs."""
        return None if self._last is None else self._env.render((256, 256))


class CrafterFrame(gym.ObservationWrapper, RecordConstructorArgs):
    """Grayscale ``(H, W)`` frames, or channels-first ``(3, H, W)`` color ones."""

    def __init__(self, env: gym.Env, color: bool = False) -> None:
        RecordConstructorArgs.__init__(self, color=color)
        gym.ObservationWrapper.__init__(self, env)
        height, width, _ = env.observation_space.shape
        self.color = color
        shape = (3, height, width) if color else (height, width)
        self.observation_space = spaces.Box(0, 255, shape, dtype=np.uint8)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        if self.color:
            return np.ascontiguousarray(observation.transpose(2, 0, 1))
        return cv2.cvtColor(observation, cv2.COLOR_RGB2GRAY)


ENV_ID = "dqn/Crafter-v0"
gym.register(ENV_ID, entry_point="dqn_core.envs.crafter:CrafterEnv")


def make_crafter_env(seed: int | None = None, *, env_id: str = ENV_ID, frame_stack: int = 4, color: bool = False,
                     size: int = 64, length: int = 10_000, render_mode: str | None = None) -> gym.Env:
    if env_id != ENV_ID:
        raise UsageError(f"the Crafter files play {ENV_ID} only, got --env-id {env_id}")
    _crafter()  # the missing extra as one line, before gym.make wraps the error
    env: gym.Env = gym.make(ENV_ID, size=size, length=length, seed=seed, render_mode=render_mode)
    env = EpisodeStats(env)
    env = CrafterFrame(env, color=color)
    if frame_stack >= 1:
        env = FrameStack(env, k=frame_stack)
    seed_spaces(env, seed)
    return env


def crafter_score(success_rates: dict[str, float] | list[float]) -> float:
    """The Crafter score from success rates in percent (0 to 100), one per achievement."""
    rates = list(success_rates.values()) if isinstance(success_rates, dict) else list(success_rates)
    if not rates or any(not 0 <= r <= 100 for r in rates):
        raise ValueError(f"success rates must be percentages in [0, 100], one per achievement; got {rates}")
    return math.exp(sum(math.log(1 + r) for r in rates) / len(rates)) - 1


def success_rates(means: dict[str, Any]) -> dict[str, float]:
    """``{name: percent}`` from the mean 0/1 ``achievement_<name>`` extras of some episodes."""
    return {k[len(PREFIX):]: 100.0 * float(v) for k, v in means.items() if k.startswith(PREFIX)}


def training_summary(means: dict[str, float], episodes: int) -> str | None:
    """'training episodes: N; Crafter score S %; unlocked: ...' from ``Experiment.training_extras()``."""
    rates = success_rates(means)
    if not rates:
        return None
    unlocked = ", ".join(f"{name} {rate:.1f} %" for name, rate in rates.items() if rate > 0) or "none"
    return f"training episodes: {episodes}; Crafter score {crafter_score(rates):.2f} %; unlocked: {unlocked}"


def summarize(means: dict[str, float]) -> dict[str, float]:
    rates = success_rates(means)
    return {"crafter_score": crafter_score(rates)} if rates else {}


def model_env(env_id: str, trained: dict[str, Any], network: dict[str, Any], seed: int | None = None,
              render_mode: str | None = None) -> gym.Env:
    """The env a model plays, from the args it was trained with (``dqn_core.experiment.env_for_model``)."""
    return make_crafter_env(seed, env_id=env_id, frame_stack=trained["frame_stack"], color=trained.get("color", False),
                            length=trained.get("episode_length", 10_000), render_mode=render_mode)


FAMILY = Family("crafter", model_env, ids=r"^dqn/Crafter", training_file="algos/dqn_crafter.py",  # registered on import
                extra="crafter", engine="crafter")
