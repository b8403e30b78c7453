"""Tabular Q-learning on the GridWorld: the stepping stone before DQN replaces the table with a network.

    python algos/q_learning_gridworld.py                     # the default map, 20k steps
    python algos/q_learning_gridworld.py --map-file my_map.txt

The table Q[state, action] is updated after every step with the TD target the DQN files use,
``Q[s, a] += alpha * (r + gamma * (1 - terminated) * max_a' Q[s', a'] - Q[s, a])``, while an
epsilon-greedy policy explores. At the end the greedy path is compared with the exact optimal one
from value iteration on the same map (``dqn_core.envs.gridworld.value_iteration``); the run prints both
lengths and exits with code 1 if they differ. Then try ``python algos/dqn_cartpole.py --env-id
dqn/GridWorld-v0``: the same map, the table replaced by an MLP on one-hot states.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dqn_core.envs.gridworld import DEFAULT_GRID, GridWorld, greedy_path, parse, value_iteration
from dqn_core.errors import UsageError
from dqn_core.run import parse_args, within
from dqn_core.schedules import linear_schedule


@dataclass
class Args:
    map_file: str | None = None
    """text file with the map (# wall, S start, G goal, T trap, . floor); default: dqn_core.envs.gridworld's map"""
    seed: within(int, 0, 2**32 - 1) = 1
    """seed of the exploration"""
    total_timesteps: within(int, 1) = 20_000
    """environment steps to learn for"""
    learning_rate: within(float, 0, above=True) = 0.5
    """step size alpha of the table update (1 at most makes sense)"""
    gamma: within(float, 0, 1) = 0.99
    """discount factor"""
    exploration_initial_eps: within(float, 0, 1) = 1.0
    """epsilon at the start"""
    exploration_final_eps: within(float, 0, 1) = 0.05
    """epsilon after the exploration phase"""
    exploration_fraction: within(float, 0, 1) = 0.5
    """fraction of total_timesteps over which epsilon decays linearly to its final value"""
    step_cost: within(float, 0, 1) = 0.01
    """reward lost per step"""
    max_steps: within(int, 1) = 100
    """steps after which an episode is truncated"""


if __name__ == "__main__":
    args = parse_args(Args)
    if args.map_file is not None:
        try:
            grid = Path(args.map_file).read_text()
            parse(grid)
        except (OSError, ValueError) as err:
            raise UsageError(f"--map-file {args.map_file}: {err}") from None
    else:
        grid = DEFAULT_GRID
    env = GridWorld(grid, obs="index", step_cost=args.step_cost, max_steps=args.max_steps)
    rng = np.random.default_rng(args.seed)
    q = np.zeros((env.observation_space.n, env.action_space.n))

    state, _ = env.reset(seed=args.seed)
    episodes, episode_return = 0, 0.0
    for step in range(args.total_timesteps):
        epsilon = linear_schedule(args.exploration_initial_eps, args.exploration_final_eps,
                                  args.exploration_fraction * args.total_timesteps, step)
        if rng.random() < epsilon:
            action = int(rng.integers(env.action_space.n))
        else:  # ties broken at random, so an all-zero row does not always pick "up"
            action = int(rng.choice(np.flatnonzero(q[state] == q[state].max())))
        next_state, reward, terminated, truncated, _ = env.step(action)
        target = reward + args.gamma * (1.0 - terminated) * q[next_state].max()
        q[state, action] += args.learning_rate * (target - q[state, action])
        state, episode_return = next_state, episode_return + reward
        if terminated or truncated:
            episodes += 1
            if episodes % 100 == 0:
                print(f"step {step + 1:>6} | episode {episodes:>5} | return {episode_return:+.2f} | eps {epsilon:.3f}")
            state, _ = env.reset()
            episode_return = 0.0

    learned = greedy_path(grid, q.argmax(axis=1).reshape(env.rows, env.cols))
    _, optimal_policy = value_iteration(grid, gamma=args.gamma, step_cost=args.step_cost)
    optimal = greedy_path(grid, optimal_policy)
    print(f"optimal path (value iteration): {len(optimal) - 1} steps")
    if learned is None:
        print("greedy path of the Q-table: does not reach the goal; train longer (--total-timesteps)")
        sys.exit(1)
    print(f"greedy path of the Q-table:     {len(learned) - 1} steps")
    sys.exit(0 if len(learned) == len(optimal) else 1)
