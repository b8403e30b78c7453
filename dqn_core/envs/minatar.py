"""MinAtar (Young & Tian 2019): five Atari games on a 10x10 grid, one channel per kind of object.

- ``MinAtarEnv(game, minimal_actions=False, sticky_action_prob=0.1, difficulty_ramping=True,
  render_mode=None)``: the ``minatar`` package's ``Environment`` behind the gymnasium API, with the
  package's own defaults (sticky actions 0.1, difficulty ramping on). Observations are the game's
  state channels first, ``(C, 10, 10)`` uint8 of 0 and 1 (C: Asterix 4, Breakout 4, Freeway 7,
  Seaquest 10, SpaceInvaders 6). Actions: all 6 (``-v0``), or the game's minimal set (``-v1``).
  ``terminated`` is the game's own end (only Freeway also ends itself after 2,500 steps), so
  ``make_minatar_env`` truncates at ``max_episode_steps``. ``reset(seed=s)`` seeds the game's
  random state (sticky actions and the game's draws share one ``RandomState``) from ``s``.
- ``render()`` in ``rgb_array`` mode: the grid in colour, one colour per channel (black where a
  cell is empty; the last channel drawn wins), each cell ``CELL`` pixels wide.
- ``capture_state()`` / ``restore_state(state)``: the whole game (its plain attributes, numpy
  arrays and nested lists of them), the shared random state and the last action (for sticky
  actions), so a resumed run continues mid-episode exactly (``dqn_core.env_state``).
- ``make_minatar_env(env_id, seed=None, *, frame_stack=1, max_episode_steps=27_000,
  render_mode=None)``: ``MinAtar/<Game>-v0|v1`` -> ``TimeLimit -> EpisodeStats -> FrameStack``;
  the observation is ``(frame_stack, C, 10, 10)``.

``minatar`` is the optional extra ``.[minatar]``; without it the builder is one error line naming it.
"""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from dqn_core.envs import Family
from dqn_core.envs.common import EpisodeStats, FrameStack, Info, Step, seed_spaces
from dqn_core.errors import UsageError

MISSING = 'MinAtar is not installed; install it with: pip install -e ".[minatar]"'
GAMES = {"Asterix": "asterix", "Breakout": "breakout", "Freeway": "freeway", "Seaquest": "seaquest",
         "SpaceInvaders": "space_invaders"}
CELL = 16
# One colour per channel, chosen to stay apart from each other and from the black background.
PALETTE = np.array([[230, 159, 0], [86, 180, 233], [0, 158, 115], [240, 228, 66], [0, 114, 178],
                    [213, 94, 0], [204, 121, 167], [255, 255, 255], [150, 150, 150], [120, 60, 200]],
                   dtype=np.uint8)
_CONSTANT = {"random", "channels", "action_map"}  # the game's RandomState is captured on its own


def _environment_class() -> Any:
    try:
        from minatar.environment import Environment
    except ImportError:
        raise UsageError(MISSING) from None
    return Environment


def _snapshot(value: Any) -> Any:
    """A copy of a game attribute made of numbers, None, arrays, lists, tuples and dicts; else TypeError."""
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (bool, int, float, str, type(None))):
        return value
    if isinstance(value, (list, tuple)):
        return type(value)(_snapshot(v) for v in value)
    if isinstance(value, dict):
        return {k: _snapshot(v) for k, v in value.items()}
    raise TypeError(f"cannot capture a MinAtar game attribute of type {type(value).__name__}")


class MinAtarEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(self, game: str, minimal_actions: bool = False, sticky_action_prob: float = 0.1,
                 difficulty_ramping: bool = True, render_mode: str | None = None) -> None:
        self._game = _environment_class()(game, sticky_action_prob=sticky_action_prob,
                                          difficulty_ramping=difficulty_ramping)
        self._game.seed(0)  # one RandomState for sticky actions and the game, until reset(seed=...) draws a new one
        self.action_set = self._game.minimal_action_set() if minimal_actions else list(range(6))
        height, width, channels = self._game.state_shape()
        self.observation_space = spaces.Box(0, 1, (channels, height, width), dtype=np.uint8)
        self.action_space = spaces.Discrete(len(self.action_set))
        self.render_mode = render_mode
        self._seeded = False

    def _obs(self) -> np.ndarray:
        return np.ascontiguousarray(self._game.state().transpose(2, 0, 1), dtype=np.uint8)

    def reset(self, *, seed: int | None = None, options: Info | None = None) -> tuple[np.ndarray, Info]:
        super().reset(seed=seed)
        if seed is not None or not self._seeded:
            self._game.seed(int(self.np_random.integers(2**31 - 1)))
            self._seeded = True
        self._game.reset()
        return self._obs(), {}

    def step(self, action: int) -> Step:
        reward, done = self._game.act(self.action_set[int(action)])
        return self._obs(), float(reward), bool(done), False, {}

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        state = self._game.state()  # (10, 10, C) bools
        image = np.zeros((*state.shape[:2], 3), dtype=np.uint8)
        for channel in range(state.shape[2]):
            image[state[:, :, channel]] = PALETTE[channel % len(PALETTE)]
        return np.repeat(np.repeat(image, CELL, axis=0), CELL, axis=1)

    def capture_state(self) -> dict[str, Any]:
        game = self._game.env
        attributes = {k: _snapshot(v) for k, v in vars(game).items() if k not in _CONSTANT}
        name, keys, position, has_gauss, cached = self._game.random.get_state()
        return {"game": attributes, "random": {"keys": keys.copy(), "position": int(position),
                                               "has_gauss": int(has_gauss), "cached": float(cached)},
                "last_action": int(self._game.last_action), "seeded": self._seeded}

    def restore_state(self, state: dict[str, Any]) -> None:
        game = self._game.env
        for name, value in state["game"].items():
            setattr(game, name, _snapshot(value))
        random = state["random"]
        self._game.random.set_state(("MT19937", np.asarray(random["keys"], dtype=np.uint32), int(random["position"]),
                                     int(random["has_gauss"]), float(random["cached"])))
        game.random = self._game.random
        self._game.last_action = int(state["last_action"])
        self._seeded = bool(state["seeded"])


def _register() -> None:
    _environment_class()  # the missing extra as one line
    for name, game in GAMES.items():
        for version, minimal in (("v0", False), ("v1", True)):
            env_id = f"MinAtar/{name}-{version}"
            if env_id not in gym.registry:
                gym.register(env_id, entry_point="dqn_core.envs.minatar:MinAtarEnv",
                             kwargs={"game": game, "minimal_actions": minimal})


def make_minatar_env(env_id: str, seed: int | None = None, *, frame_stack: int = 1, max_episode_steps: int = 27_000,
                     render_mode: str | None = None) -> gym.Env:
    _register()
    if env_id not in gym.registry or not env_id.startswith("MinAtar/"):
        names = ", ".join(f"MinAtar/{name}-v0" for name in GAMES)
        raise UsageError(f"the MinAtar files play {names} (or -v1 for the minimal action set), got --env-id {env_id}")
    with warnings.catch_warnings():  # gymnasium calls a -v0 id "out of date" when a -v1 exists; here both are current
        warnings.simplefilter("ignore", DeprecationWarning)
        env: gym.Env = gym.make(env_id, render_mode=render_mode, max_episode_steps=max_episode_steps)
    env = EpisodeStats(env)
    env = FrameStack(env, k=frame_stack)
    seed_spaces(env, seed)
    return env


def model_env(env_id: str, trained: dict[str, Any], network: dict[str, Any], seed: int | None = None,
              render_mode: str | None = None) -> gym.Env:
    """The env a model plays, from the args it was trained with (``dqn_core.experiment.env_for_model``)."""
    return make_minatar_env(env_id, seed, frame_stack=trained.get("frame_stack", 1),
                            max_episode_steps=trained.get("max_episode_steps", 27_000), render_mode=render_mode)


FAMILY = Family("minatar", model_env, ids=r"^MinAtar/", register=_register, extras={"dqn_core.envs.minatar": "minatar"},
                training_file="algos/dqn_minatar.py", extra="minatar", engine="minatar")
