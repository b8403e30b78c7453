"""The temporal-difference target and loss of DQN.

The replay buffer's batch carries the discount to apply (``Batch.discounts``: ``gamma`` for a
1-step transition, ``gamma^m`` for an m-step return, 0 when the episode terminated inside the
window), so the target is one line whatever the replay does:

- ``td_target(rewards, discounts, next_q_target)``: ``y = R + discount * max_a' Q_target(s', a')``.
  With 1-step transitions this is ``r + gamma * (1 - terminated) * max_a' Q_target(s', a')``.
- ``double_td_target(rewards, discounts, next_q_online, next_q_target)``: Double DQN (van Hasselt
  et al. 2016): the online net picks ``a* = argmax_a' Q_online(s', a')``, the target net scores it:
  ``y = R + discount * Q_target(s', a*)``.
- ``window_nstep_target(rewards, discounts, next_values, n)``: over windows of consecutive steps
  ``(W, T)`` (sequence replay), the n-step target of each step t from the 1-step rewards and
  discounts that follow it in its window: ``y_t = sum_{k<m} D_{t,k} r_{t+k} + D_{t,m} V(o_{t+m})``
  with ``D_{t,k}`` the product of the discounts of steps t .. t+k-1 and ``m = min(n, T - t)``: steps
  near the window's end bootstrap sooner, from the window's last next observation. ``next_values``
  ``(W, T)`` holds ``V(o_{t+1})`` at position t. With ``n = 1`` it is ``td_target``'s arithmetic.
- ``dqn_loss(q_sa, target, kind, weights=None)``: ``"mse"`` (mean squared TD error) or ``"huber"``
  (smooth L1), averaged over the batch, weighted by ``weights`` when given (prioritized replay's
  importance-sampling weights).
- ``categorical_target(rewards, discounts, next_probs, support)``: the distributional target of C51
  (Bellemare et al. 2017). Each atom z_j of the next state's distribution moves to
  ``R + discount * z_j``, clipped to ``[v_min, v_max]``, and its probability is split between the
  two atoms around that point in proportion to closeness (all of it to one atom when it lands
  exactly on it). The result is a distribution on the same support, ``(B, atoms)``; with nothing
  clipped its mean is ``R + discount * E[z]``, the scalar TD target.
- ``categorical_loss(log_probs_sa, target)``: the cross-entropy ``-sum_j m_j log p_j`` of each
  transition, ``(B,)``: the loss to average (with weights) and, for prioritized replay, the priority.

Only a termination (a true end of the MDP) zeroes the discount. A time-limit truncation is not an
end of the task: the buffer keeps its discount and bootstraps from the true last observation.
Targets are computed under ``no_grad`` and detached: no gradient ever flows into the target network.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def _bootstrap(rewards: torch.Tensor, discounts: torch.Tensor, next_value: torch.Tensor) -> torch.Tensor:
    return rewards.float() + discounts.float() * next_value.float()


@torch.no_grad()
def td_target(rewards: torch.Tensor, discounts: torch.Tensor, next_q_target: torch.Tensor) -> torch.Tensor:
    """DQN target from the target network's next-state values ``(B, n_actions)``; returns ``(B,)``."""
    return _bootstrap(rewards, discounts, next_q_target.max(dim=1).values)


@torch.no_grad()
def double_td_target(
    rewards: torch.Tensor,
    discounts: torch.Tensor,
    next_q_online: torch.Tensor,
    next_q_target: torch.Tensor,
) -> torch.Tensor:
    """Double-DQN target: action chosen by the online values, valued by the target values."""
    best = next_q_online.argmax(dim=1, keepdim=True)
    return _bootstrap(rewards, discounts, next_q_target.gather(1, best).squeeze(1))


@torch.no_grad()
def window_nstep_target(rewards: torch.Tensor, discounts: torch.Tensor, next_values: torch.Tensor,
                        n: int) -> torch.Tensor:
    """n-step targets ``(W, T)`` over windows of consecutive steps (see the module docstring)."""
    if n < 1:
        raise ValueError(f"n-step returns need n >= 1, got {n}")
    rewards, discounts, next_values = rewards.float(), discounts.float(), next_values.float()
    steps = rewards.shape[1]
    returns = torch.zeros_like(rewards)
    discount = torch.ones_like(rewards)  # D_{t,k}: the product of the discounts of steps t .. t+k-1
    for k in range(min(n, steps)):
        # step t's k-th reward, where t + k is still in the window; past the end step t has already bootstrapped
        returns[:, :steps - k] += discount[:, :steps - k] * rewards[:, k:]
        discount[:, :steps - k] *= discounts[:, k:]
    t = torch.arange(steps, device=rewards.device)
    bootstrap = next_values[:, t + torch.clamp(steps - t, max=n) - 1]  # V(o_{t+m}), m = min(n, T - t)
    return returns + discount * bootstrap


def dqn_loss(q_sa: torch.Tensor, target: torch.Tensor, kind: str = "mse",
             weights: torch.Tensor | None = None) -> torch.Tensor:
    """Mean loss between Q(s, a) of the taken actions and the (detached) TD target."""
    q_sa, target = q_sa.float(), target.detach().float()  # float32 even under bf16 autocast
    if kind == "mse":
        losses = F.mse_loss(q_sa, target, reduction="none" if weights is not None else "mean")
    elif kind == "huber":
        losses = F.smooth_l1_loss(q_sa, target, reduction="none" if weights is not None else "mean")
    else:
        raise ValueError(f"loss kind must be 'mse' or 'huber', got {kind!r}")
    return losses if weights is None else (weights.float() * losses).mean()


@torch.no_grad()
def categorical_target(rewards: torch.Tensor, discounts: torch.Tensor, next_probs: torch.Tensor,
                       support: torch.Tensor) -> torch.Tensor:
    """C51's projected target distribution ``(B, atoms)`` (see the module docstring)."""
    support = support.float()
    v_min, v_max, atoms = support[0], support[-1], support.numel()
    moved = (rewards.float()[:, None] + discounts.float()[:, None] * support[None, :]).clamp(v_min, v_max)
    # In units of atoms. Rounding can put the top atom a hair above atoms - 1 (e.g. linspace(-28.8, 1.0, 51)), which
    # would index past the end: the clamp keeps every position on the support.
    position = ((moved - v_min) / ((v_max - v_min) / (atoms - 1))).clamp(0, atoms - 1)
    lower, upper = position.floor().long(), position.ceil().long()
    next_probs = next_probs.float()
    target = torch.zeros_like(next_probs)
    # Landing exactly on an atom (lower == upper) gives it all the probability: the first weight is 1 there.
    target.scatter_add_(1, lower, next_probs * (upper - position + (lower == upper).float()))
    target.scatter_add_(1, upper, next_probs * (position - lower))
    return target


def categorical_loss(log_probs_sa: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Cross-entropy between the projected target and the predicted distribution, per transition ``(B,)``."""
    return -(target.detach() * log_probs_sa.float()).sum(dim=-1)
