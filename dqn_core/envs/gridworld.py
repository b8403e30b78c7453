"""A small GridWorld as a real gymnasium env, its exact solution by value iteration, and our registered ids.

``GridWorld(grid=DEFAULT_GRID, obs="index", step_cost=0.01, goal_reward=1.0, trap_reward=-1.0,
max_steps=100, render_mode=None)``: the map is text, one row per line::

    #: wall   S: start   G: goal (terminates, goal_reward)   T: trap (terminates, trap_reward)   .: floor

Actions are ``0 up, 1 right, 2 down, 3 left``; moving into a wall or off the map leaves the agent
where it is. Every other step costs ``step_cost``. After ``max_steps`` steps the episode is
truncated (``truncated=True``: a time limit, not an end of the task). Observations:

- ``"index"``: ``Discrete(rows * cols)``, the cell ``row * cols + col`` (what tabular Q-learning
  uses; the vector training files turn it into a one-hot vector with ``dqn_core.envs.OneHot``);
- ``"coords"``: ``Box`` ``(row / (rows - 1), col / (cols - 1))`` in [0, 1];
- ``"image"``: the 7 x 7 cells around the agent drawn 12 pixels to a cell, an ``(84, 84)`` uint8
  frame, the input shape of the Nature CNN (walls 64, traps 128, the goal 255, floor 0, the agent,
  at the centre, 192; outside the map counts as wall).

``render()`` (``render_mode="rgb_array"``) returns the whole map as RGB, 16 pixels to a cell.
``reset(seed=...)`` is accepted for the API; the map and start are fixed, so nothing is random.

``value_iteration(grid, gamma, step_cost, goal_reward, trap_reward)`` returns the optimal state
values and a greedy policy of the deterministic map; ``greedy_path(grid, policy)`` follows a policy
from the start and returns the cells it visits (to the goal, or ``None`` if it loops or ends in a trap).

Registered ids (importing ``dqn_core.envs`` registers them): ``dqn/GridWorld-v0`` (index),
``dqn/GridWorldCoords-v0``, ``dqn/GridWorldImage-v0``, all on ``DEFAULT_GRID``, and
``dqn/FrozenLakeNotSlippery-v1`` (gymnasium's FrozenLake-v1 with ``is_slippery=False``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

DEFAULT_GRID = """\
S..#....
.#.#.##.
.#...#..
.####.#.
...T..#.
.#.##...
.#..T.#G"""

MOVES = ((-1, 0), (0, 1), (1, 0), (0, -1))  # up, right, down, left
VIEW = 7  # cells each side of the local image
CELL_PIXELS = 12  # 7 * 12 = 84
GRAY = {"#": 64, "T": 128, "G": 255, ".": 0, "S": 0}


def parse(grid: str) -> np.ndarray:
    rows = [list(line) for line in grid.strip("\n").splitlines()]
    if not rows or len({len(r) for r in rows}) != 1:
        raise ValueError("a GridWorld map needs rows of equal length")
    cells = np.array(rows)
    bad = set(cells.flat) - set("#SGT.")
    if bad:
        raise ValueError(f"unknown map characters {sorted(bad)}; use # S G T .")
    if (cells == "S").sum() != 1 or (cells == "G").sum() < 1:
        raise ValueError("a GridWorld map needs exactly one S and at least one G")
    return cells


def _move(cells: np.ndarray, position: tuple[int, int], action: int) -> tuple[int, int]:
    row, col = position[0] + MOVES[action][0], position[1] + MOVES[action][1]
    if not (0 <= row < cells.shape[0] and 0 <= col < cells.shape[1]) or cells[row, col] == "#":
        return position
    return row, col


class GridWorld(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 8}

    def __init__(self, grid: str = DEFAULT_GRID, obs: str = "index", step_cost: float = 0.01,
                 goal_reward: float = 1.0, trap_reward: float = -1.0, max_steps: int = 100,
                 render_mode: str | None = None):
        self.cells = parse(grid)
        self.rows, self.cols = self.cells.shape
        if obs not in ("index", "coords", "image"):
            raise ValueError(f"obs must be index, coords or image, got {obs!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"GridWorld renders only rgb_array, got {render_mode!r}")
        self.obs_kind, self.render_mode = obs, render_mode
        self.step_cost, self.goal_reward, self.trap_reward = step_cost, goal_reward, trap_reward
        self.max_steps = max_steps
        self.start = tuple(int(x) for x in np.argwhere(self.cells == "S")[0])
        self.action_space = spaces.Discrete(4)
        if obs == "index":
            self.observation_space: spaces.Space = spaces.Discrete(self.rows * self.cols)
        elif obs == "coords":
            self.observation_space = spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)
        else:
            self.observation_space = spaces.Box(0, 255, shape=(VIEW * CELL_PIXELS,) * 2, dtype=np.uint8)
        self.position = self.start
        self.steps = 0

    def _observe(self) -> Any:
        row, col = self.position
        if self.obs_kind == "index":
            return row * self.cols + col
        if self.obs_kind == "coords":
            return np.array([row / max(self.rows - 1, 1), col / max(self.cols - 1, 1)], dtype=np.float32)
        view = np.full((VIEW, VIEW), GRAY["#"], dtype=np.uint8)
        half = VIEW // 2
        for r in range(VIEW):
            for c in range(VIEW):
                rr, cc = row + r - half, col + c - half
                if 0 <= rr < self.rows and 0 <= cc < self.cols:
                    view[r, c] = GRAY[self.cells[rr, cc]]
        view[half, half] = 192
        return np.kron(view, np.ones((CELL_PIXELS, CELL_PIXELS), dtype=np.uint8))

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self.position, self.steps = self.start, 0
        return self._observe(), {}

    def step(self, action: int) -> tuple[Any, float, bool, bool, dict]:
        if not self.action_space.contains(action):
            raise ValueError(f"GridWorld actions are 0 up, 1 right, 2 down, 3 left; got {action!r}")
        self.position = _move(self.cells, self.position, int(action))
        self.steps += 1
        cell = self.cells[self.position]
        terminated = cell in ("G", "T")
        reward = self.goal_reward if cell == "G" else self.trap_reward if cell == "T" else -self.step_cost
        truncated = not terminated and self.steps >= self.max_steps
        return self._observe(), float(reward), terminated, truncated, {}

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        colors = {"#": (60, 60, 60), ".": (235, 235, 235), "S": (235, 235, 235), "G": (60, 180, 75),
                  "T": (200, 50, 50)}
        image = np.array([[colors[c] for c in row] for row in self.cells], dtype=np.uint8)
        image[self.position] = (40, 90, 220)
        return np.kron(image, np.ones((16, 16, 1), dtype=np.uint8))


def value_iteration(grid: str = DEFAULT_GRID, gamma: float = 0.99, step_cost: float = 0.01, goal_reward: float = 1.0,
                    trap_reward: float = -1.0, tolerance: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
    """Optimal values V (rows, cols) and a greedy policy (rows, cols) of the deterministic map."""
    cells = parse(grid)
    values = np.zeros(cells.shape)
    terminal = np.isin(cells, ["G", "T", "#"])
    while True:
        q = np.zeros((*cells.shape, 4))
        for row, col in np.ndindex(*cells.shape):
            if terminal[row, col]:
                continue
            for action in range(4):
                nxt = _move(cells, (row, col), action)
                kind = cells[nxt]
                reward = goal_reward if kind == "G" else trap_reward if kind == "T" else -step_cost
                q[row, col, action] = reward + (0.0 if kind in ("G", "T") else gamma * values[nxt])
        new = np.where(terminal, 0.0, q.max(axis=2))
        if np.abs(new - values).max() < tolerance:
            return new, q.argmax(axis=2)
        values = new


def greedy_path(grid: str, policy: np.ndarray, limit: int = 10_000) -> list[tuple[int, int]] | None:
    """Cells visited by following ``policy`` from S, S included, up to the goal; None if it never gets there."""
    cells = parse(grid)
    position = tuple(int(x) for x in np.argwhere(cells == "S")[0])
    path = [position]
    for _ in range(limit):
        position = _move(cells, position, int(policy[position]))
        path.append(position)
        if cells[position] == "G":
            return path
        if cells[position] == "T" or position == path[-2]:
            return None
    return None


def register() -> None:
    entry = "dqn_core.envs.gridworld:GridWorld"
    for env_id, obs in (("dqn/GridWorld-v0", "index"), ("dqn/GridWorldCoords-v0", "coords"),
                        ("dqn/GridWorldImage-v0", "image")):
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=entry, kwargs={"obs": obs})
    if "dqn/FrozenLakeNotSlippery-v1" not in gym.registry:
        gym.register("dqn/FrozenLakeNotSlippery-v1", entry_point="gymnasium.envs.toy_text.frozen_lake:FrozenLakeEnv",
                     kwargs={"map_name": "4x4", "is_slippery": False}, max_episode_steps=100, reward_threshold=1.0)
