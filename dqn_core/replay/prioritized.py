"""Proportional prioritized replay (Schaul et al. 2016) on both replay buffers.

``PrioritizedReplayBuffer`` (vectors) and ``PrioritizedFrameReplayBuffer`` (frames, each stored once)
take the same arguments as ``ReplayBuffer`` / ``FrameReplayBuffer`` plus ``alpha`` and ``eps``::

    rb = PrioritizedFrameReplayBuffer(capacity, stack=4, gamma=0.99, n_step=1, alpha=0.6, eps=1e-6)
    batch = rb.sample(batch_size, beta)          # batch.weights, batch.indices
    rb.update_priorities(batch.indices, td_errors)

Guarantees:

- A ``dqn_core.replay.sum_tree.SumTree`` leaf per slot holds that transition's priority ``p^alpha``. It is
  positive exactly for the transitions that can be sampled: a new one gets the largest priority
  seen so far (1 before any update) once its n-step window is complete; one the ring can no longer
  rebuild (its frames overwritten, or its slot reused) is cleared to 0 and is never sampled.
- ``sample`` is stratified: the total priority is cut into ``batch_size`` equal segments and one
  value is drawn uniformly in each, so P(i) = p_i^alpha / sum_k p_k^alpha.
- ``batch.weights`` are the importance-sampling weights ``(N * P(i))^-beta`` (N: the sampleable
  transitions) divided by their largest value, so that they only scale updates down: by default the
  largest in the batch (``weights="batch-max"``: the batch's rarest transition has weight 1, as in
  Dopamine's, CleanRL's and Kaixhin's Rainbow), or the largest possible over the whole buffer,
  ``(N * P_min)^-beta`` (``weights="buffer-min"``, as OpenAI Baselines), whose batches' mean weight
  falls with the buffer's smallest priority (docs/rainbow.md, "Importance weights").
- ``update_priorities(indices, td_errors)`` sets ``p = (|td_error| + eps)^alpha`` for the slots
  that can be sampled now; a non-finite TD error leaves its slot as it was. Call it before the next
  ``add``, as the training loop does: a slot is a place in the ring, and a later transition may take it.
- The tree and the largest priority are part of ``state_dict()``: exact resume still holds.

At 1M transitions the tree adds 32 bytes per transition (float64 sums and minimums).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dqn_core.replay.buffers import Batch, FrameReplayBuffer, ReplayBuffer
from dqn_core.replay.sum_tree import SumTree

WEIGHT_NORMS = ("batch-max", "buffer-min")  # what the importance-sampling weights are divided by


class _Prioritized:
    """The priority layer: a sum tree indexed like the buffer's slots. Mixed in before a buffer class."""

    capacity: int
    cursor: int
    size: int
    rng: np.random.Generator

    def __init__(self, *args: Any, alpha: float = 0.6, eps: float = 1e-6, weights: str = "batch-max", **kwargs: Any):
        super().__init__(*args, **kwargs)
        if alpha < 0 or eps <= 0:
            raise ValueError(f"prioritized replay needs alpha >= 0 and eps > 0, got {alpha} and {eps}")
        if weights not in WEIGHT_NORMS:
            raise ValueError(f"weights must be one of {', '.join(WEIGHT_NORMS)}, got {weights!r}")
        self.alpha, self.eps, self.weight_norm = float(alpha), float(eps), weights
        self.tree = SumTree(self.capacity)
        self.max_priority = 1.0
        self.added = 0  # transitions ever added: the one numbered s lives in slot s % capacity
        self._sampled_at = -1  # `added` when the last batch was drawn
        self.last_weights: np.ndarray | None = None  # the latest batch's weights, read by dqn_core.monitors

    def _sampleable_range(self) -> tuple[int, int]:
        """Numbers [first, end) of the transitions that can be sampled now (oldest first)."""
        first = self.added - self.size
        return first, first + self.sampleable  # type: ignore[attr-defined]

    def add(self, *transition: Any) -> None:
        first_before, end_before = self._sampleable_range()
        super().add(*transition)  # type: ignore[misc]
        self.added += 1
        first, end = self._sampleable_range()
        # Left at the old end (overwritten frames or a reused slot), and the slot just written unless its window is
        # complete already: not sampleable.
        for number in range(first_before, min(first, end_before)):
            self.tree.set_one(number % self.capacity, 0.0)
        if end < self.added:
            self.tree.set_one((self.added - 1) % self.capacity, 0.0)
        self._enter(max(end_before, first), end)

    def _enter(self, start: int, end: int) -> None:
        """Transitions [start, end) whose windows have just completed: sampleable, at the largest priority seen."""
        for number in range(start, end):
            self.tree.set_one(number % self.capacity, self.max_priority)

    def end_episode(self) -> None:
        _, end_before = self._sampleable_range()
        super().end_episode()  # type: ignore[misc]
        first, end = self._sampleable_range()
        self._enter(max(end_before, first), end)

    def sample(self, batch_size: int, beta: float = 0.4) -> Batch:  # type: ignore[override]
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f"beta must be in [0, 1], got {beta}")
        self.check_batch_size(batch_size)  # type: ignore[attr-defined]
        indices = self.tree.stratified(batch_size, self.rng)
        self._sampled_at = self.added
        # (N * P(i))^-beta / (N * P_ref)^-beta, with P(i) = p_i / total: N and the total cancel out. P_ref is the
        # batch's smallest P (Dopamine, jax/agents/full_rainbow/full_rainbow_agent.py: loss_weights /=
        # jnp.max(loss_weights)) or the buffer's (OpenAI Baselines' PrioritizedReplayBuffer.sample).
        priorities = self.tree.leaves[indices]
        smallest = self.tree.min if self.weight_norm == "buffer-min" else priorities.min()
        weights = ((priorities / smallest) ** -beta).astype(np.float32)
        self.last_weights = weights
        return self.get(indices, weights)  # type: ignore[attr-defined]

    def update_priorities(self, indices: np.ndarray, td_errors: Any) -> None:
        if hasattr(td_errors, "detach"):  # a torch tensor, on any device
            td_errors = td_errors.detach().float().cpu().numpy()
        priorities = (np.abs(td_errors).astype(np.float64) + self.eps) ** self.alpha
        finite = np.isfinite(priorities)
        if not finite.all():  # a NaN or inf TD error keeps its slot's old priority: the divergence check names it
            indices, priorities = indices[finite], priorities[finite]
        if self._sampled_at != self.added:  # transitions came in since the batch was drawn: skip the slots they took
            first, end = self._sampleable_range()
            keep = (indices - first) % self.capacity < end - first  # the slot's transition can be sampled now
            indices, priorities = indices[keep], priorities[keep]
        if len(indices):
            self.tree.set(indices, priorities)
            self.max_priority = max(self.max_priority, float(priorities.max()))

    @property
    def nbytes(self) -> int:
        return super().nbytes + self.tree.nbytes  # type: ignore[misc]

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()  # type: ignore[misc]
        state.update(priorities=self.tree.state_dict()["leaves"], max_priority=self.max_priority, added=self.added)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "priorities" not in state:
            raise ValueError("buffer state has no priorities: it was saved by a uniform replay buffer")
        super().load_state_dict(state)  # type: ignore[misc]
        priorities = state["priorities"]
        self.tree.load_state_dict({"leaves": priorities.numpy() if hasattr(priorities, "numpy") else priorities})
        self.max_priority, self.added = float(state["max_priority"]), int(state["added"])


class PrioritizedReplayBuffer(_Prioritized, ReplayBuffer):
    """``ReplayBuffer`` with proportional prioritized sampling."""


class PrioritizedFrameReplayBuffer(_Prioritized, FrameReplayBuffer):
    """``FrameReplayBuffer`` (each frame once) with proportional prioritized sampling."""
