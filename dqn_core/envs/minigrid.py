"""MiniGrid (the ``minigrid`` package) for the DQN and DRQN files: the agent sees only its own small view.

MiniGrid's Memory tasks (``MiniGrid-MemoryS7-v0`` and larger) are partially observable by design:
the agent sees an object in the start room, walks down a corridor where it no longer sees it, and
must pick the matching one of two objects at the end. A policy without memory of the start room
succeeds about half the time at best.

- ``MiniGridView(env, n_actions=3, one_hot=False)``: the observation is the dict's ``"image"``, the
  agent's egocentric view (object, color and state per cell; 7x7 unless the env was made with another
  ``agent_view_size``), as a flat uint8 vector (147 for 7x7, 27 for 3x3): what the agent sees, not
  the map and not the mission text. With ``one_hot`` each cell's three codes become one-hot blocks
  (11 + 6 + 3 = 20 zeros and ones a cell: 180 for 3x3), so that a key and a ball differ as two
  categories, not as the numbers 5 and 6 in one input. Actions are the env's first ``n_actions`` ones
  (3: turn left, turn right, forward, all a Memory task needs; 7: every MiniGrid action). The last
  step of an episode adds ``episode_extras``: ``success`` (a positive reward), ``failure`` (it
  ended on the wrong object) and ``timeout`` (MiniGrid's step limit), one of them 1, so evaluations
  report the three rates.
- ``make_minigrid_env(env_id, seed=None, *, frame_stack=1, n_actions=3, view_size=7, one_hot=False,
  render_mode=None)``:
  ``gym.make(env_id, agent_view_size=view_size) -> MiniGridView -> EpisodeStats``, then
  ``FrameStack`` when ``frame_stack > 1`` (``(k, 147)``: the last k views). The view size is odd,
  at least 3: MiniGrid centres the agent's column in it.

``MiniGridView.capture_state()`` / ``restore_state(state)`` save and restore the whole episode: the
grid (MiniGrid's own ``Grid.encode`` / ``Grid.decode``), the agent's position, direction and step
count, and the task's plain and tuple attributes (the Memory task's success and failure cells), so a
resumed run continues mid-episode (``dqn_core.env_state``). What the agent carries is not captured:
a state with a carried object is refused (the Memory tasks never pick one up).

``minigrid`` is the optional extra ``.[minigrid]``; without it, the builder is one error line
naming it.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import RecordConstructorArgs

from dqn_core.envs import Family
from dqn_core.envs.common import EpisodeStats, FrameStack, Step, gym_make, seed_spaces
from dqn_core.errors import UsageError

MISSING = 'MiniGrid is not installed; install it with: pip install -e ".[minigrid]"'


def _register() -> None:
    try:
        import minigrid  # noqa: F401  (registers the MiniGrid-* ids)
    except ImportError:
        raise UsageError(MISSING) from None


# how many values each of a cell's three codes takes (MiniGrid's OBJECT_TO_IDX, COLOR_TO_IDX, STATE_TO_IDX)
CODES = (11, 6, 3)


class MiniGridView(gym.Wrapper, RecordConstructorArgs):
    """The agent's 7x7 view as a flat uint8 vector, the first ``n_actions`` actions, and how each episode ended."""

    def __init__(self, env: gym.Env, n_actions: int = 3, one_hot: bool = False) -> None:
        RecordConstructorArgs.__init__(self, n_actions=n_actions, one_hot=one_hot)
        gym.Wrapper.__init__(self, env)
        image = env.observation_space["image"]
        if not 1 <= n_actions <= env.action_space.n:
            raise UsageError(f"--n-actions must be in [1, {env.action_space.n}], got {n_actions}")
        cells = int(np.prod(image.shape[:2]))
        self.one_hot = one_hot
        # where each cell's three codes start in its one-hot block of sum(CODES)
        self._offsets = (np.arange(cells)[:, None] * sum(CODES) + np.cumsum((0,) + CODES[:-1])).reshape(-1)
        size = cells * sum(CODES) if one_hot else int(np.prod(image.shape))
        self.observation_space = spaces.Box(0, 1 if one_hot else 255, (size,), dtype=np.uint8)
        self.action_space = spaces.Discrete(n_actions)

    def _view(self, image: np.ndarray) -> np.ndarray:
        if not self.one_hot:
            return image.reshape(-1)
        out = np.zeros(self.observation_space.shape, dtype=np.uint8)
        out[self._offsets + image.reshape(-1)] = 1
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        return self._view(obs["image"]), info

    def step(self, action: Any) -> Step:
        obs, reward, terminated, truncated, info = self.env.step(int(action))
        if terminated or truncated:
            won = reward > 0
            # one of the three is 1: the right object, the wrong one (terminated, no reward), or the step limit
            info["episode_extras"] = {"success": float(won), "failure": float(terminated and not won),
                                      "timeout": float(truncated and not terminated)}
        return self._view(obs["image"]), reward, terminated, truncated, info

    def capture_state(self) -> dict[str, Any]:
        base = self.env.unwrapped
        if base.carrying is not None:
            raise ValueError("a MiniGrid state with a carried object cannot be captured")
        tuples = {k: np.asarray(v, dtype=np.int64) for k, v in vars(base).items()
                  if isinstance(v, tuple) and all(isinstance(x, int) for x in v) and k != "reward_range"}
        return {"grid": base.grid.encode(), "agent": np.array([*base.agent_pos, base.agent_dir, base.step_count]),
                "tuples": tuples}

    def restore_state(self, state: dict[str, Any]) -> None:
        from minigrid.core.grid import Grid

        base = self.env.unwrapped
        base.grid, _ = Grid.decode(np.asarray(state["grid"], dtype=np.uint8))
        x, y, direction, steps = (int(v) for v in np.asarray(state["agent"]))
        base.agent_pos, base.agent_dir, base.step_count = np.array([x, y]), direction, steps
        for name, value in state["tuples"].items():
            setattr(base, name, tuple(int(v) for v in np.asarray(value)))


def make_minigrid_env(env_id: str, seed: int | None = None, *, frame_stack: int = 1, n_actions: int = 3,
                      view_size: int = 7, one_hot: bool = False, render_mode: str | None = None) -> gym.Env:
    _register()
    if not env_id.startswith("MiniGrid-"):
        raise UsageError(f"the MiniGrid files play MiniGrid-* ids (e.g. MiniGrid-MemoryS7-v0), got {env_id}")
    if view_size < 3 or view_size % 2 == 0:
        raise UsageError(f"--view-size must be odd and at least 3 (MiniGrid centres the agent in it), got {view_size}")
    env = gym_make(env_id, render_mode=render_mode, agent_view_size=view_size)
    env = MiniGridView(env, n_actions=n_actions, one_hot=one_hot)
    env = EpisodeStats(env)
    if frame_stack > 1:
        env = FrameStack(env, k=frame_stack)
    seed_spaces(env, seed)
    return env


def model_env(env_id: str, trained: dict[str, Any], network: dict[str, Any], seed: int | None = None,
              render_mode: str | None = None) -> gym.Env:
    """The env a model plays, from the args it was trained with (``dqn_core.experiment.env_for_model``)."""
    return make_minigrid_env(env_id, seed, frame_stack=trained.get("frame_stack") or 1,
                             n_actions=trained.get("n_actions", 3), view_size=trained.get("view_size", 7),
                             one_hot=trained.get("one_hot", False), render_mode=render_mode)


FAMILY = Family("minigrid", model_env, ids=r"^MiniGrid-", register=_register, extras={"minigrid": "minigrid"},
                training_file="algos/dqn_minigrid.py", extra="minigrid", engine="minigrid",
                action_names=lambda env_id, env: [a.name for a in env.unwrapped.actions][:env.action_space.n])
