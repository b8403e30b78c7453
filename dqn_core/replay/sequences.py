"""Sequence replay for recurrent Q-networks (DRQN): windows of consecutive steps, each observation stored once.

    buffer = SequenceReplayBuffer(capacity, obs_shape, length=8, burn_in=4)
    buffer.add(obs, next_obs, action, reward, terminated, truncated)   # the same call as the other buffers
    batch = buffer.sample(batch_size)                                  # SequenceBatch of torch tensors

**Storage.** One ring of ``capacity`` observation slots in stream order: an episode's observations
o_0, o_1, ..., o_T, then the next episode's. A step uses the slot of its observation, and an episode
one more slot for its last observation (the true last one, also after a truncation), so the bytes per
stored step are about one observation (``nbytes``). ``add`` writes ``obs`` only at an episode's
start; later it must be the previous call's ``next_obs`` (as it always is in a training loop).

**A window.** ``sample`` draws the window's last step uniformly among the stored steps. With
``chunks=True`` it draws instead, uniformly, one of the chunks that cut each episode into ``length``
steps from its start (steps 0..length-1, length..2 length-1, ...; the last one shorter), and trains on
that chunk's steps only: every stored step is trained equally often (but those of the oldest chunk once
its first step is overwritten: it is no longer drawn), an episode's last step (where a
sparse reward comes) as often as its first, and an episode shorter than ``length`` is one whole window
(R2D2's fixed sequences, Kapturowski et al. 2019, without priorities). Windows ending at any step
train an episode's last step once for every ``length`` times they train an early one. The window
is ``T = burn_in + length`` steps that end there, never reaching into an earlier episode or into
overwritten slots: when fewer steps precede it, the window is shorter and the real steps are
right-aligned after padding (zeros, mask 0). Arrays, with ``W`` windows:

- ``obs`` ``(W, T + 1, *obs_shape)`` in the stored dtype: the window's observations, then the last
  step's next observation (position ``T``); padding is zeros;
- ``actions`` (int64), ``rewards``, ``discounts`` (gamma, or 0 after a termination) ``(W, T)``;
- ``mask`` ``(W, T)``: 1 for a real step at position >= ``burn_in`` (a step to train on), else 0;
  the first ``burn_in`` positions only warm up the recurrent state (R2D2, Kapturowski et al. 2019);
  with ``chunks`` also 0 for the real steps before the chunk (a short last chunk's window reaches back);
- ``resets`` ``(W, T + 1)``: 1 at the window's first real position: the recurrent state is zero
  there, or ``start_state`` (exact at an episode's start, an approximation the burn-in softens
  elsewhere);
- ``last`` ``(W,)``: the slots of the last steps (numpy);
- ``start_state``: with ``state_size`` > 0, the recurrent state ``(h, c)``, each ``(W, state_size)``, that acting
  held before the window's first real observation (R2D2's stored state: ``add(..., state=...)`` records it with
  each step); the network starts the window from it instead of zeros. None without it.

A truncated episode's last step keeps its discount (bootstrap from the true last observation), a
terminated one gets 0. ``end_episode()`` cuts the episode still going (a resumed run whose env
could not be restored): its newest step then bootstraps from the observation the buffer holds.

Saving: ``state_dict`` / ``load_state_dict`` as for ``dqn_core.replay.buffers`` (numpy arrays, plain
numbers and the generator's state, readable with ``weights_only=True``; before the ring has gone
round once, only the slots written so far).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch

from dqn_core.replay.buffers import check_memory, load_ring_state, ring_state


class SequenceBatch(NamedTuple):
    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    discounts: torch.Tensor
    mask: torch.Tensor
    resets: torch.Tensor
    last: np.ndarray
    start_state: tuple[torch.Tensor, torch.Tensor] | None = None


class SequenceReplayBuffer:
    _array_names = ("obs", "actions", "rewards", "terminated", "is_step", "t_in_episode")
    _scalar_names = ("pos", "stored", "steps", "new_episode")

    def __init__(self, capacity: int, obs_shape: tuple[int, ...], obs_dtype: np.dtype | type = np.uint8,
                 length: int = 8, burn_in: int = 0, gamma: float = 0.99, device: str | torch.device = "cpu",
                 seed: int | None = None, state_size: int = 0, chunks: bool = False):
        if capacity < 2:
            raise ValueError(f"a sequence buffer needs capacity >= 2 (a step and its next observation), got {capacity}")
        if length < 1 or burn_in < 0:
            raise ValueError(f"sequence length must be >= 1 and burn-in >= 0, got {length} and {burn_in}")
        if state_size < 0:
            raise ValueError(f"state_size must be >= 0 (0: no stored state), got {state_size}")
        if chunks and capacity <= length:
            raise ValueError(f"chunks of {length} steps need a capacity above {length}, got {capacity}")
        check_memory(capacity, lambda c: self.memory_needed(c, obs_shape, obs_dtype, state_size))
        self.capacity, self.length, self.burn_in, self.gamma = capacity, length, burn_in, gamma
        self.state_size, self.chunks = state_size, chunks
        self.window = burn_in + length
        self.device = torch.device(device)
        self.rng = np.random.default_rng(seed)
        self.obs = np.zeros((capacity, *obs_shape), dtype=obs_dtype)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=bool)
        self.is_step = np.zeros(capacity, dtype=bool)  # False for a slot holding only an episode's last obs
        self.t_in_episode = np.zeros(capacity, dtype=np.int64)  # the slot's observation index in its episode
        self.pos = 0  # the slot of the newest observation
        self.stored = 0  # valid slots, ending at pos
        self.steps = 0  # stored steps (what len() reports)
        self.new_episode = 1  # the next add starts an episode
        if state_size:  # the acting state before each step's observation, in that observation's slot
            self.h = np.zeros((capacity, state_size), dtype=np.float32)
            self.c = np.zeros((capacity, state_size), dtype=np.float32)
            self._array_names = (*SequenceReplayBuffer._array_names, "h", "c")

    @staticmethod
    def memory_needed(capacity: int, obs_shape: tuple[int, ...], obs_dtype: np.dtype | type = np.uint8,
                      state_size: int = 0) -> int:
        per_slot = int(np.prod(obs_shape)) * np.dtype(obs_dtype).itemsize + 8 + 4 + 1 + 1 + 8 + 8 * state_size
        return capacity * per_slot

    def __len__(self) -> int:
        return self.steps

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, name).nbytes for name in self._array_names)

    def _write(self, slot: int, obs: Any, t: int) -> None:
        if self.stored == self.capacity and self.is_step[slot]:
            self.steps -= 1  # the oldest step's observation is overwritten
        self.obs[slot] = obs
        self.is_step[slot] = False
        self.t_in_episode[slot] = t

    def add(self, obs: Any, next_obs: Any, action: int, reward: float, terminated: bool, truncated: bool,
            state: tuple[Any, Any] | None = None) -> None:
        """``state``: the recurrent state (h, c) acting held before it saw ``obs``; kept only with ``state_size``."""
        if self.new_episode:
            if self.stored:  # after the previous episode's last observation
                self.pos = (self.pos + 1) % self.capacity
            self._write(self.pos, obs, 0)
            self.stored = min(self.stored + 1, self.capacity)
        slot, t = self.pos, int(self.t_in_episode[self.pos])
        if self.state_size:
            if state is None:
                raise ValueError("this buffer stores the recurrent state (state_size > 0): pass add(..., state=(h, c))")
            self.h[slot], self.c[slot] = (np.asarray(torch.as_tensor(x).detach().cpu(), np.float32).reshape(-1)
                                          for x in state)
        self.actions[slot], self.rewards[slot], self.terminated[slot] = action, reward, terminated
        self.pos = (slot + 1) % self.capacity
        self._write(self.pos, next_obs, t + 1)  # before marking the step: this may overwrite the oldest step
        self.is_step[slot] = True
        self.steps += 1
        self.stored = min(self.stored + 1, self.capacity)
        self.new_episode = int(bool(terminated or truncated))

    def end_episode(self) -> None:
        """The episode still going ends here: its newest step bootstraps from the observation stored after it."""
        self.new_episode = 1

    def _oldest(self) -> int:
        return (self.pos - self.stored + 1) % self.capacity

    def last_indices(self) -> np.ndarray:
        """Every slot that can end a window: the stored steps, oldest first."""
        slots = (self._oldest() + np.arange(self.stored)) % self.capacity
        return slots[self.is_step[slots]]

    def _window_lengths(self, last: np.ndarray) -> np.ndarray:
        behind = (last - self._oldest()) % self.capacity  # stored slots before `last`
        return np.minimum(np.minimum(self.t_in_episode[last], behind) + 1, self.window)

    def sample(self, batch_size: int) -> SequenceBatch:
        if self.steps == 0:
            raise ValueError("cannot sample from an empty sequence buffer")
        if self.chunks:
            return self._sample_chunks(batch_size)
        last = np.empty(0, dtype=np.int64)
        while len(last) < batch_size:  # uniform over stored slots, keeping those that hold a step
            offsets = self.rng.integers(self.stored, size=2 * (batch_size - len(last)) + 1)
            slots = (self._oldest() + offsets) % self.capacity
            last = np.concatenate([last, slots[self.is_step[slots]]])
        return self.get(last[:batch_size])

    def _sample_chunks(self, batch_size: int) -> SequenceBatch:
        # uniform over stored slots, keeping the chunks' first steps (at least one in every length + 1 slots, as
        # capacity > length); a chunk whose first step was overwritten is no longer drawn
        first = np.empty(0, dtype=np.int64)
        while len(first) < batch_size:
            offsets = self.rng.integers(self.stored, size=2 * (self.length + 1) * (batch_size - len(first)))
            slots = (self._oldest() + offsets) % self.capacity
            keep = self.is_step[slots] & (self.t_in_episode[slots] % self.length == 0)
            first = np.concatenate([first, slots[keep]])
        first = first[:batch_size]
        # the chunk goes on while the next slots hold steps of the same episode (and are not past the newest)
        ahead = (first[:, None] + np.arange(self.length)) % self.capacity
        same = (self.is_step[ahead] & (self.t_in_episode[ahead] == self.t_in_episode[first][:, None] + np.arange(
            self.length)) & ((ahead - self._oldest()) % self.capacity < self.stored))
        n = np.cumprod(same, axis=1).sum(axis=1)
        last = (first + n - 1) % self.capacity
        return self.get(last, trained_from=self.t_in_episode[first])

    def get(self, last: np.ndarray, trained_from: np.ndarray | None = None) -> SequenceBatch:
        """The windows ending at the step slots ``last``; ``trained_from`` (per window, an index in the episode):
        only the steps from there on are trained (mask 1)."""
        last = np.asarray(last, dtype=np.int64)
        n = self._window_lengths(last)
        positions = np.arange(self.window + 1)
        slots = (last[:, None] - self.window + 1 + positions) % self.capacity  # position T: the next observation
        real = positions[None, :] >= (self.window - n)[:, None]
        obs = self.obs[slots]
        obs[~real] = 0
        steps, real_steps = slots[:, :-1], real[:, :-1]
        actions = np.where(real_steps, self.actions[steps], 0)
        rewards = np.where(real_steps, self.rewards[steps], 0.0).astype(np.float32)
        discounts = np.where(real_steps & ~self.terminated[steps], self.gamma, 0.0).astype(np.float32)
        mask = real_steps & (positions[None, :-1] >= self.burn_in)
        if trained_from is not None:
            mask &= self.t_in_episode[steps] >= np.asarray(trained_from)[:, None]
        mask = mask.astype(np.float32)
        resets = (positions[None, :] == (self.window - n)[:, None]).astype(np.float32)
        to = self._to_torch
        start_state = None
        if self.state_size:
            first = slots[np.arange(len(last)), self.window - n]  # the slot of each window's first real step
            start_state = (to(self.h[first]), to(self.c[first]))
        return SequenceBatch(to(obs), to(actions), to(rewards), to(discounts), to(mask), to(resets), last, start_state)

    def _to_torch(self, array: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(array)).to(self.device)

    def state_dict(self) -> dict[str, Any]:
        # before the ring has gone round once, only the slots written so far (the rest are zeros on load)
        return ring_state(self, lambda name: self.stored)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_ring_state(self, state)
