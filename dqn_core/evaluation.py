"""Greedy (or epsilon-greedy) evaluation over full episodes.

``evaluate(env, q_network, episodes, ...)`` plays ``episodes`` whole games and returns their raw
returns and lengths as read from ``EpisodeStats`` (``info["episode"]``). A life loss under
``EpisodicLifeEnv`` ends only the learning episode: evaluation resets (which does not restart the
game) and keeps playing until the game is really over. ``max_steps`` caps each game, counted in
agent steps, so a policy stuck in a corner cannot hang the run; a capped game counts with what it
scored so far. ``epsilon`` > 0 takes random actions with that probability.
"""

from __future__ import annotations

from typing import NamedTuple

import gymnasium as gym
import numpy as np
import torch

from dqn_core.atari import EpisodeStats, EpisodicLifeEnv, wrapper_chain


class EvalResult(NamedTuple):
    returns: list[float]
    lengths: list[int]

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std(self) -> float:
        return float(np.std(self.returns))

    @property
    def mean_length(self) -> float:
        return float(np.mean(self.lengths))


def episode_stats(env: gym.Env) -> EpisodeStats:
    for layer in wrapper_chain(env):
        if isinstance(layer, EpisodeStats):
            return layer
    raise TypeError("evaluate() needs an env wrapped in dqn_core.atari.EpisodeStats")


def _end_game(env: gym.Env) -> None:
    """Make the next reset a real one even under EpisodicLifeEnv."""
    for layer in wrapper_chain(env):
        if isinstance(layer, EpisodicLifeEnv):
            layer.was_real_done = True


def greedy_action(q_network: torch.nn.Module, obs: np.ndarray, device: torch.device) -> int:
    with torch.no_grad():
        q_values = q_network(torch.from_numpy(np.asarray(obs)).to(device).unsqueeze(0))
    return int(q_values.argmax(dim=1).item())


def evaluate(
    env: gym.Env,
    q_network: torch.nn.Module,
    episodes: int,
    device: torch.device,
    epsilon: float = 0.0,
    max_steps: int = 108_000,
    seed: int | None = None,
) -> EvalResult:
    stats = episode_stats(env)
    rng = np.random.default_rng(seed)
    returns: list[float] = []
    lengths: list[int] = []
    was_training = q_network.training
    q_network.eval()
    obs, _ = env.reset(seed=seed)
    for _ in range(episodes):
        for _ in range(max_steps):
            if rng.random() < epsilon:
                action = int(rng.integers(env.action_space.n))
            else:
                action = greedy_action(q_network, obs, device)
            obs, _, terminated, truncated, info = env.step(action)
            if "episode" in info:
                break
            if terminated or truncated:  # a life loss: the game goes on
                obs, _ = env.reset()
        if "episode" in info:
            returns.append(info["episode"]["r"])
            lengths.append(info["episode"]["l"])
        else:  # capped: count what the game scored so far, then force a real restart
            returns.append(stats.episode_return)
            lengths.append(stats.episode_frames)
            _end_game(env)
        obs, _ = env.reset()
    q_network.train(was_training)
    return EvalResult(returns, lengths)
