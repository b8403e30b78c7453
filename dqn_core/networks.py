"""Q-networks: one output per discrete action.

- ``QNetwork(obs_dim, n_actions, hidden=(120, 84), dueling=False)``: an MLP for low-dimensional
  observations (CleanRL's CartPole sizes by default). Input: float tensor ``(B, obs_dim)``.
- ``NatureCNN(n_actions, in_channels=4, dueling=False)``: the Nature-DQN torso (conv 32@8x8 s4,
  64@4x4 s2, 64@3x3 s1, fc 512). Input: the uint8 frame stack ``(B, C, 84, 84)`` as stored by
  the env and the replay buffer; ``forward`` casts to float and scales by 1/255 itself. Its conv
  weights are stored channels-last, the layout oneDNN computes convolutions in on CPU.
- ``DuelingHead(in_features, n_actions)``: ``Q = V + A - mean(A)`` (Wang et al. 2016). Subtracting
  the mean advantage makes V identifiable: ``V(s) == Q(s, .).mean()``.

Both networks run on CPU or CUDA (move them with ``.to(device)``) and carry their constructor
arguments in ``self.config`` so checkpoints can say which architecture they hold;
``build_q_network(config)`` makes a fresh network from such a config.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


class DuelingHead(nn.Module):
    """Splits features into a state value V(s) and advantages A(s, a); Q = V + A - mean_a A."""

    def __init__(self, in_features: int, n_actions: int, hidden: int | None = None):
        super().__init__()

        def stream(out: int) -> nn.Module:
            if hidden is None:
                return nn.Linear(in_features, out)
            return nn.Sequential(nn.Linear(in_features, hidden), nn.ReLU(), nn.Linear(hidden, out))

        self.value = stream(1)
        self.advantage = stream(n_actions)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        value = self.value(features)
        advantage = self.advantage(features)
        return value + advantage - advantage.mean(dim=1, keepdim=True)


class QNetwork(nn.Module):
    """MLP Q-network for vector observations."""

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        hidden: Sequence[int] = (120, 84),
        dueling: bool = False,
    ):
        super().__init__()
        self.config = {"obs_dim": obs_dim, "n_actions": n_actions, "hidden": list(hidden), "dueling": dueling}
        layers: list[nn.Module] = []
        width = obs_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        self.torso = nn.Sequential(*layers)
        self.head = DuelingHead(width, n_actions) if dueling else nn.Linear(width, n_actions)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.torso(obs.float()))


class NatureCNN(nn.Module):
    """Nature-DQN convolutional Q-network for stacks of 84x84 uint8 frames."""

    def __init__(self, n_actions: int, in_channels: int = 4, dueling: bool = False):
        super().__init__()
        self.config = {"n_actions": n_actions, "in_channels": in_channels, "dueling": dueling}
        self.torso = nn.Sequential(
            nn.Conv2d(in_channels, 32, kernel_size=8, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 64, kernel_size=4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 64, kernel_size=3, stride=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        # 84 -> 20 -> 9 -> 7 spatially, so the flat feature size is 64 * 7 * 7 = 3136.
        if dueling:
            self.head: nn.Module = DuelingHead(3136, n_actions, hidden=512)
        else:
            self.head = nn.Sequential(nn.Linear(3136, 512), nn.ReLU(), nn.Linear(512, n_actions))
        # Conv weights in channels-last (NHWC) layout, the one oneDNN computes in on CPU: a batch-32 fp32
        # update takes ~26 % less time (benchmarks/update_time.py). The values are unchanged.
        self.to(memory_format=torch.channels_last)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.torso(obs.float() / 255.0))


def build_q_network(config: dict) -> QNetwork | NatureCNN:
    """Rebuilds a network from its ``config`` (as stored in model files and checkpoints)."""
    if "in_channels" in config:
        return NatureCNN(**config)
    return QNetwork(**config)
