"""The temporal-difference target and loss of DQN.

- ``td_target(reward, terminated, next_q_target, gamma)``:
  ``y = r + gamma * (1 - terminated) * max_a' Q_target(s', a')``.
- ``double_td_target(reward, terminated, next_q_online, next_q_target, gamma)``: Double DQN
  (van Hasselt et al. 2016): the online net picks ``a* = argmax_a' Q_online(s', a')``, the target
  net scores it: ``y = r + gamma * (1 - terminated) * Q_target(s', a*)``.
- ``dqn_loss(q_sa, target, kind)``: ``"mse"`` (mean squared TD error) or ``"huber"`` (smooth L1).

Only ``terminated`` (a true end of the MDP) stops bootstrapping. A time-limit truncation is not an
end of the task, so callers must not pass it here. Targets are computed under ``no_grad`` and
detached: no gradient ever flows into the target network.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def _bootstrap(
    reward: torch.Tensor, terminated: torch.Tensor, next_value: torch.Tensor, gamma: float
) -> torch.Tensor:
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    return reward.float() + gamma * (1.0 - terminated.float()) * next_value.float()


@torch.no_grad()
def td_target(
    reward: torch.Tensor, terminated: torch.Tensor, next_q_target: torch.Tensor, gamma: float
) -> torch.Tensor:
    """DQN target from the target network's next-state values ``(B, n_actions)``; returns ``(B,)``."""
    return _bootstrap(reward, terminated, next_q_target.max(dim=1).values, gamma)


@torch.no_grad()
def double_td_target(
    reward: torch.Tensor,
    terminated: torch.Tensor,
    next_q_online: torch.Tensor,
    next_q_target: torch.Tensor,
    gamma: float,
) -> torch.Tensor:
    """Double-DQN target: action chosen by the online values, valued by the target values."""
    best = next_q_online.argmax(dim=1, keepdim=True)
    return _bootstrap(reward, terminated, next_q_target.gather(1, best).squeeze(1), gamma)


def dqn_loss(q_sa: torch.Tensor, target: torch.Tensor, kind: str = "mse") -> torch.Tensor:
    """Mean loss between Q(s, a) of the taken actions and the (detached) TD target."""
    q_sa, target = q_sa.float(), target.detach().float()  # float32 even under bf16 autocast
    if kind == "mse":
        return F.mse_loss(q_sa, target)
    if kind == "huber":
        return F.smooth_l1_loss(q_sa, target)
    raise ValueError(f"loss kind must be 'mse' or 'huber', got {kind!r}")
