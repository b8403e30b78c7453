"""A sum tree (with a min tree beside it) over non-negative leaf values, for prioritized replay.

``SumTree(capacity, fanout=32, top=4096)`` holds ``capacity`` leaves, all 0 at first. Each inner
node holds the sum (and, in ``mins``, the minimum over the positive leaves) of ``fanout`` children;
levels are added until one has at most ``top`` nodes, and that level is the top. Over 1M leaves
the tree has 31,250 nodes above the leaves and 977 at the top. Every operation works on a whole
batch with numpy, one vectorized step per level, no Python loop per item:

- ``set(indices, values)``: writes leaves, then recomputes the sums and minimums above them
  (``set_one(index, value)`` does the same for one leaf, faster).
- ``find(values)``: for each ``v`` in ``[0, total)``, the leaf ``i`` with
  ``prefix(i) <= v < prefix(i) + leaf(i)``, where ``prefix(i)`` sums the leaves before ``i``. A leaf
  of value 0 is never found, so a cleared transition is never sampled. Every search starts at the
  top, so that level is searched once for the whole batch (a cumulative sum and ``searchsorted``);
  each level below takes one gather of ``fanout`` children per value. ``stratified(batch_size,
  rng)`` finds one leaf in each of ``batch_size`` equal segments of ``[0, total)``.
- ``total``: the sum of all leaves; ``min``: the smallest positive leaf (``inf`` if none);
  ``leaves``: the leaf values (read-only use).

Sums are float64 and are recomputed from the children on every write, never accumulated, so
they do not drift. ``state_dict()`` / ``load_state_dict()`` hold the leaves only (the rest is
rebuilt) as numpy arrays. The defaults were the fastest of those measured here (fanouts 8 to 256)
for batches of 32 to 256 from 1M leaves.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class SumTree:
    def __init__(self, capacity: int, fanout: int = 32, top: int = 4096):
        if capacity < 1 or fanout < 2 or top < 1:
            raise ValueError(f"SumTree needs capacity, top >= 1 and fanout >= 2, got {capacity}, {top}, {fanout}")
        self.capacity, self.fanout = int(capacity), int(fanout)
        # Level sizes from the leaves up. Below the top, each level is padded to a multiple of fanout: node i of
        # level[d] has the children i * fanout ... i * fanout + fanout - 1 in level[d + 1].
        sizes = [-(-capacity // fanout) * fanout]
        while sizes[-1] // fanout > top:
            sizes.append(-(-(sizes[-1] // fanout) // fanout) * fanout)
        sizes.append(sizes[-1] // fanout)
        sizes.reverse()
        self.sums = [np.zeros(size) for size in sizes]
        # Minimums over the positive leaves, for every level above the leaves (a leaf's own is itself).
        self.mins = [np.full(size, np.inf) for size in sizes[:-1]]
        self._ones = np.ones(fanout)  # row sums as a matrix product: faster than .sum(axis=1) on small rows here
        # children @ _before: column j sums the children before child j (column fanout: all of them)
        self._before = np.triu(np.ones((fanout, fanout + 1)), k=1)

    @property
    def leaves(self) -> np.ndarray:
        return self.sums[-1][: self.capacity]

    @property
    def total(self) -> float:
        return float(self.sums[0].sum())

    @property
    def min(self) -> float:
        return float(self.mins[0].min())

    @property
    def nbytes(self) -> int:
        return sum(level.nbytes for level in self.sums + self.mins)

    def set(self, indices: np.ndarray, values: np.ndarray | float) -> None:
        indices = np.asarray(indices, dtype=np.int64)
        values = np.asarray(values, dtype=np.float64)
        if values.ndim == 0:
            values = np.full(indices.shape, float(values))
        if not (values.min(initial=0.0) >= 0 and values.max(initial=0.0) < np.inf):
            raise ValueError("SumTree values must be finite and >= 0")
        self.sums[-1][indices] = values
        nodes = indices // self.fanout  # a parent met twice is simply written twice, with the same value
        children = self.sums[-1].reshape(-1, self.fanout)[nodes]
        self.sums[-2][nodes] = children @ self._ones
        self.mins[-1][nodes] = np.where(children > 0, children, np.inf).min(axis=1)
        for depth in range(len(self.sums) - 2, 0, -1):
            nodes = nodes // self.fanout
            self.sums[depth - 1][nodes] = self.sums[depth].reshape(-1, self.fanout)[nodes] @ self._ones
            self.mins[depth - 1][nodes] = self.mins[depth].reshape(-1, self.fanout)[nodes].min(axis=1)

    def set_one(self, index: int, value: float) -> None:
        """``set`` for a single leaf, with slices instead of gathers: what the buffer does on every add."""
        if not (0.0 <= value < np.inf):
            raise ValueError("SumTree values must be finite and >= 0")
        self.sums[-1][index] = value
        node, fanout = int(index) // self.fanout, self.fanout
        children = self.sums[-1][node * fanout : node * fanout + fanout].tolist()
        self.sums[-2][node] = sum(children)
        self.mins[-1][node] = min((c for c in children if c > 0), default=np.inf)
        for depth in range(len(self.sums) - 2, 0, -1):
            node //= fanout
            start = node * fanout
            self.sums[depth - 1][node] = sum(self.sums[depth][start : start + fanout].tolist())
            self.mins[depth - 1][node] = min(self.mins[depth][start : start + fanout].tolist())

    def find(self, values: np.ndarray) -> np.ndarray:
        return self._descend(np.array(values, dtype=np.float64), np.cumsum(self.sums[0]))

    def stratified(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """``batch_size`` leaves, one drawn uniformly in each of as many equal segments of the total."""
        cumulative = np.cumsum(self.sums[0])
        values = (np.arange(batch_size) + rng.random(batch_size)) * (cumulative[-1] / batch_size)
        return self._descend(values, cumulative)

    def _descend(self, values: np.ndarray, cumulative: np.ndarray) -> np.ndarray:
        rows = np.arange(len(values))
        top = self.sums[0]
        # Rounding can leave v at or above a node's sum: keep it inside, so a zero child is never picked.
        np.minimum(values, np.nextafter(cumulative[-1], 0.0), out=values)
        nodes = np.searchsorted(cumulative, values, side="right")
        values -= cumulative[nodes] - top[nodes]
        for level in self.sums[1:]:
            before = level.reshape(-1, self.fanout)[nodes] @ self._before  # (B, fanout + 1)
            np.minimum(values, np.nextafter(before[:, -1], 0.0), out=values)
            pick = (before[:, 1:] <= values[:, None]).sum(axis=1)
            values -= before[rows, pick]
            nodes = nodes * self.fanout + pick
        return nodes

    def state_dict(self) -> dict[str, Any]:
        return {"leaves": self.leaves.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        leaves = np.asarray(state["leaves"], dtype=np.float64)
        if leaves.shape != (self.capacity,):
            raise ValueError(f"SumTree state has {leaves.shape[0]} leaves, this tree has {self.capacity}")
        self.sums = [np.zeros_like(level) for level in self.sums]
        self.mins = [np.full_like(level, np.inf) for level in self.mins]
        positive = np.flatnonzero(leaves)
        if len(positive):
            self.set(positive, leaves[positive])
