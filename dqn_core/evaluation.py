"""Greedy (or epsilon-greedy) evaluation over full episodes, for every env family.

``evaluate(env, q_network, episodes, ...)`` plays ``episodes`` whole games and returns their raw
returns and lengths as read from ``dqn_core.envs.EpisodeStats`` (``info["episode"]``). A life
loss under a life-loss wrapper ends only the learning episode: evaluation resets (which does not
restart the game) and keeps playing until the game is really over. ``max_steps`` (>= 1) caps each
game, counted in agent steps, so a policy stuck in a corner cannot hang the run; a capped game
counts with what it scored so far, and the next one starts as a new game
(``dqn_core.envs.start_new_game``). ``epsilon`` > 0 takes random actions with that probability.

Episode extras (``info["episode"]`` beyond ``r`` and ``l``, see ``dqn_core.envs.EpisodeStats``) are
kept per episode in ``EvalResult.extras``; ``mean_extras`` averages them.

``greedy_action(q_network, obs, device)`` is the argmax action for one observation. A recurrent
network (``recurrent = True``, ``dqn_core.networks.RecurrentQNetwork``) needs its memory carried
from step to step: ``Policy(q_network, device)`` does that for any network (``reset()`` at each new
episode, ``q_values(obs)``, ``act(obs)``); evaluation and the scripts act through it.
"""

from __future__ import annotations

from typing import NamedTuple

import gymnasium as gym
import numpy as np
import torch

from dqn_core.envs.common import episode_stats, start_new_game


class EvalResult(NamedTuple):
    returns: list[float]
    lengths: list[int]
    extras: list[dict[str, float]] | tuple = ()  # per episode: info["episode"] beyond "r" and "l" ({} if capped)

    @property
    def mean_extras(self) -> dict[str, float]:
        """Each extra averaged over the episodes (a capped game counts as 0): success rates for 0/1 extras."""
        keys = sorted({k for e in self.extras for k in e})
        return {k: float(np.mean([e.get(k, 0.0) for e in self.extras])) for k in keys}

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std(self) -> float:
        return float(np.std(self.returns))

    @property
    def mean_length(self) -> float:
        return float(np.mean(self.lengths))


def _one(obs: np.ndarray, device: torch.device) -> torch.Tensor:
    """One observation as a batch of one, without a copy on the CPU."""
    return torch.from_numpy(np.asarray(obs)).to(device).unsqueeze(0)


def greedy_action(q_network: torch.nn.Module, obs: np.ndarray, device: torch.device) -> int:
    # inference mode, not just no_grad: no version counters or view tracking (a little faster for one frame stack,
    # experiments/results/step_choices_avx512.json); the Q-values never reach autograd, only their argmax leaves
    with torch.inference_mode():
        q_values = q_network(_one(obs, device))
    return int(q_values.argmax(dim=1).item())


class Policy:
    """Greedy actions from a Q-network, one observation at a time; a recurrent one keeps its state until reset()."""

    def __init__(self, q_network: torch.nn.Module, device: torch.device):
        self.q_network, self.device = q_network, device
        self.recurrent = bool(getattr(q_network, "recurrent", False))
        self.reset()

    def reset(self) -> None:
        self.state = self.q_network.initial_state(1) if self.recurrent else None

    def q_values(self, obs: np.ndarray) -> torch.Tensor:
        """``(n_actions,)`` for one observation; a recurrent network's state moves one step on."""
        with torch.no_grad():
            batch = _one(obs, self.device)
            if self.recurrent:
                q, self.state = self.q_network.step(batch, self.state)
            else:
                q = self.q_network(batch)
        return q[0]

    def act(self, obs: np.ndarray) -> int:
        return int(self.q_values(obs).argmax().item())


def evaluate(
    env: gym.Env,
    q_network: torch.nn.Module,
    episodes: int,
    device: torch.device,
    epsilon: float = 0.0,
    max_steps: int = 108_000,
    seed: int | None = None,
) -> EvalResult:
    if episodes < 1 or max_steps < 1:
        raise ValueError(f"evaluate needs episodes >= 1 and max_steps >= 1, got {episodes} and {max_steps}")
    stats = episode_stats(env)
    rng = np.random.default_rng(seed)
    returns: list[float] = []
    lengths: list[int] = []
    extras: list[dict[str, float]] = []
    was_training = q_network.training
    q_network.eval()
    policy = Policy(q_network, device)
    obs, _ = env.reset(seed=seed)
    for _ in range(episodes):
        policy.reset()  # a new game: a recurrent network starts with an empty memory
        for _ in range(max_steps):
            explore = rng.random() < epsilon
            # a recurrent memory must see every observation, also before a random action; others need no forward
            q_values = policy.q_values(obs) if policy.recurrent or not explore else None
            action = int(rng.integers(env.action_space.n)) if explore else int(q_values.argmax().item())
            obs, _, terminated, truncated, info = env.step(action)
            if "episode" in info:
                break
            if terminated or truncated:  # a life loss: the game goes on
                obs, _ = env.reset()
        if "episode" in info:
            returns.append(info["episode"]["r"])
            lengths.append(info["episode"]["l"])
            extras.append({k: v for k, v in info["episode"].items() if k not in ("r", "l")})
        else:  # capped: count what the game scored so far, then force a real restart
            returns.append(stats.episode_return)
            lengths.append(stats.episode_frames)
            extras.append({})
            start_new_game(env)
        obs, _ = env.reset()
    q_network.train(was_training)
    return EvalResult(returns, lengths, extras)
