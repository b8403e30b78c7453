"""Q-networks: one output per discrete action.

- ``QNetwork(obs_dim, n_actions, hidden=(120, 84), dueling=False)``: an MLP for low-dimensional
  observations (CleanRL's CartPole sizes by default). Input: float tensor ``(B, obs_dim)``.
- ``NatureCNN(n_actions, in_channels=4, dueling=False, device="cpu")``: the Nature-DQN torso
  (conv 32@8x8 s4, 64@4x4 s2, 64@3x3 s1, fc 512). Input: the uint8 frame stack
  ``(B, C, 84, 84)`` as stored by the env and the replay buffer; ``forward`` casts to float and
  scales by 1/255 itself. It is built on ``device``; on the CPU its conv weights are stored
  channels-last, the layout oneDNN computes convolutions in (measured faster there; other devices
  keep torch's default layout).
- ``DuelingHead(in_features, n_actions)``: ``Q = V + A - mean(A)`` (Wang et al. 2016). Subtracting
  the mean advantage makes V identifiable: ``V(s) == Q(s, .).mean()``.

Both networks carry their kind and constructor arguments in ``self.config`` (``{"kind": "mlp",
...}`` or ``{"kind": "nature_cnn", ...}``), so checkpoints say which architecture they hold;
``build_q_network(config, device)`` makes a fresh network from such a config.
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
        self.config = {"kind": "mlp", "obs_dim": obs_dim, "n_actions": n_actions, "hidden": list(hidden),
                       "dueling": dueling}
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

    def __init__(self, n_actions: int, in_channels: int = 4, dueling: bool = False,
                 device: str | torch.device = "cpu"):
        super().__init__()
        self.config = {"kind": "nature_cnn", "n_actions": n_actions, "in_channels": in_channels, "dueling": dueling}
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
        self.to(device)
        if torch.device(device).type == "cpu":
            # Conv weights in channels-last (NHWC) layout, the one oneDNN computes in on CPU: a batch-32 fp32
            # update takes ~26 % less time (benchmarks/update_time.py). The values are unchanged.
            self.to(memory_format=torch.channels_last)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.torso(obs.float() / 255.0))


NETWORKS = {"mlp": QNetwork, "nature_cnn": NatureCNN}


def describe(config: dict) -> str:
    """'a dueling NatureCNN with 4 input frames and 6 actions', for error lines."""
    dueling = "dueling " if config.get("dueling") else ""
    if config.get("kind") == "nature_cnn":
        return f"a {dueling}NatureCNN with {config['in_channels']} input frames and {config['n_actions']} actions"
    if config.get("kind") == "mlp":
        return f"a {dueling}MLP for {config['obs_dim']}-dim observations with {config['n_actions']} actions"
    return f"a network of unknown kind {config.get('kind')!r}"


def build_q_network(config: dict, device: str | torch.device = "cpu") -> nn.Module:
    """Rebuilds a network from its ``config`` (as stored in model files and checkpoints) on ``device``."""
    kind = config.get("kind")
    if kind not in NETWORKS:
        raise ValueError(f"unknown network kind {kind!r} (known: {', '.join(NETWORKS)}); "
                         "the file was written by another version of dqn")
    args = {k: v for k, v in config.items() if k != "kind"}
    if kind == "nature_cnn":
        return NatureCNN(**args, device=device)
    return QNetwork(**args).to(device)
