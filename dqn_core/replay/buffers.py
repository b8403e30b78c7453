"""Replay buffers: fixed-size, preallocated, circular, sampled uniformly with replacement.

Both buffers take the same call from the training loop::

    buffer.add(obs, next_obs, action, reward, terminated, truncated)
    batch = buffer.sample(batch_size)   # Batch of torch tensors on buffer.device

``Batch`` holds ``obs``, ``actions`` (int64), ``rewards``, ``next_obs``, ``discounts``,
``terminated`` and ``truncated`` (float32, 0 or 1), ``weights`` (all 1 here; see
``dqn_core.replay.prioritized``) and ``indices`` (the slots, numpy). For a time-limit truncation
``next_obs`` is the true last observation, not the first one after the reset. The TD target is
``rewards + discounts * max_a Q(next_obs, a)`` (``dqn_core.td``), whatever ``n_step`` is.

n-step returns (``n_step``, default 1), built at sample time from what is stored, nothing stored
twice. For a sampled transition t the window has m = n steps, or fewer when the episode ends
first: ``rewards`` is R = sum_{k<m} gamma^k r_{t+k}, ``next_obs`` is the observation after step
t + m - 1, and ``discounts`` is gamma^m, or 0 when the window ends in a termination. A truncation
ends the window too, and keeps its discount (bootstrap from the true last observation). A window
never reaches into the next episode. The newest transitions of an episode still going whose window
is not complete yet (at most n - 1, counted in ``pending``) are not sampled until it is, or until
the episode ends. With ``n_step=1`` the batch is the plain one-step batch, bit for bit
(``discounts`` = gamma * (1 - terminated)).

- ``ReplayBuffer(capacity, obs_shape)`` stores obs and next_obs arrays as given (vector tasks).
- ``FrameReplayBuffer(capacity, frame_shape=(84, 84), stack=4)`` is for frame-stacked uint8
  observations. It keeps every frame once, in a ring of ``capacity + max(capacity // 64, stack + 1)``
  frames, and rebuilds both ``(stack, H, W)`` stacks of a transition at sample time with one
  vectorized gather. Guarantees:

  * a stack never mixes two episodes: before an episode's first frame, the stack repeats that frame,
    exactly as ``dqn_core.envs.FrameStack`` fills its stack at reset (``add`` checks this);
  * a transition is only ever sampled while every frame of its obs and next_obs stacks is still in
    the ring (when short episodes use up the spare frames, the oldest transitions are dropped);
  * at 84x84 with stack 4 it uses under 7,200 bytes per transition (``nbytes``), about one frame.

Memory: before allocating, each buffer computes the bytes it will hold (``memory_needed``) and
compares them with the memory this machine has available (``available_memory``: Linux's
MemAvailable, capped by a cgroup limit; no check where neither can be read). Too large is one
``UsageError`` line with the bytes needed, the bytes available and the largest ``--buffer-size``
that fits, instead of a run the OOM killer stops hours later, when the ring has filled.

``end_episode()`` marks the newest transition as cut off (truncated) if its episode was still
going: a resumed run whose env could not be restored starts a new episode after it.

Saving: ``state_dict()`` holds each array compressed (``dqn_core.checkpoint.pack``: chunks of uint8
tensors) and plain Python numbers (the random generator's state included), so
``dqn_core.checkpoint.load_checkpoint`` (``torch.load(weights_only=True)``) reads the file back.
Before the ring has gone round once, it holds only the part written so far; the rest is zeros on
load. ``load_state_dict`` decompresses each array straight into the live one, and also takes plain
arrays or tensors (checkpoints written before compression).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from dqn_core.checkpoint import is_packed, pack, packed_shape, unpack_into
from dqn_core.errors import UsageError

RESERVED_BYTES = 512 * 2**20  # left for the networks, the envs and torch itself


class Batch(NamedTuple):
    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor  # the n-step return R = sum_{k<m} gamma^k r_{t+k}; r_t itself when n_step = 1
    next_obs: torch.Tensor  # the observation to bootstrap from: after step t + m - 1
    discounts: torch.Tensor  # gamma^m, or 0 if the window ended in a termination
    terminated: torch.Tensor  # of the window's last step
    truncated: torch.Tensor  # of the window's last step
    weights: torch.Tensor  # importance-sampling weights; all 1 for uniform sampling
    indices: np.ndarray  # the slots sampled, to update their priorities


def available_memory() -> int | None:
    """Bytes this process can still get: MemAvailable, capped by a cgroup v2 limit; None if unknown."""
    available = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                available = int(line.split()[1]) * 1024
    except OSError:
        return None
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit != "max" and available is not None:
            used = int(Path("/sys/fs/cgroup/memory.current").read_text())
            available = min(available, int(limit) - used)
    except (OSError, ValueError):
        pass
    return available


def _gb(n: float) -> str:
    return f"{n / 1e9:,.2f} GB"


def check_memory(capacity: int, memory_needed: Any) -> None:
    """UsageError unless ``memory_needed(capacity)`` bytes fit in the available memory."""
    need, available = memory_needed(capacity), available_memory()
    if available is None or need <= available - RESERVED_BYTES:
        return
    budget = available - RESERVED_BYTES
    fits = max(0, math.floor(capacity * budget / need))
    while fits > 0 and memory_needed(fits) > budget:
        fits = int(fits * 0.99)
    advice = f"the largest --buffer-size that fits is {fits:,}" if fits > 0 else "free some memory first"
    raise UsageError(f"a replay buffer of {capacity:,} transitions needs {_gb(need)}, but this machine has "
                     f"{_gb(available)} available ({_gb(RESERVED_BYTES)} kept for the rest of the run); {advice}")


class _Ring:
    """What both buffers share: per-transition scalars, the cursor, n-step windows, sampling, (de)serialization."""

    _array_names: tuple[str, ...] = ("actions", "rewards", "terminated", "truncated")
    _scalar_names: tuple[str, ...] = ("cursor", "size")
    SCALAR_BYTES = 4 + 4 + 1 + 1  # action (int32), reward (float32), terminated, truncated

    def __init__(self, capacity: int, gamma: float = 0.99, n_step: int = 1, device: str | torch.device = "cpu",
                 seed: int | None = None):
        if capacity < 1:
            raise ValueError(f"buffer capacity must be >= 1, got {capacity}")
        if not 1 <= n_step <= capacity:
            raise ValueError(f"n_step must be in [1, capacity = {capacity}], got {n_step}")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}")
        self.capacity = int(capacity)
        self.gamma, self.n_step = float(gamma), int(n_step)
        self._powers = self.gamma ** np.arange(self.n_step + 1)  # gamma^0 ... gamma^n, in float64
        self.device = torch.device(device)
        self.rng = np.random.default_rng(seed)
        self.actions = np.zeros(capacity, dtype=np.int32)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.bool_)
        self.truncated = np.zeros(capacity, dtype=np.bool_)
        self.cursor = 0  # slot the next transition is written to
        self.size = 0  # number of stored transitions whose observations can be rebuilt, the newest ones
        self.high_water = 0  # slots ever written: before the first wrap, the ones after it are still zeros
        self.pending = 0  # the newest transitions still waiting for their n-step window (see _count_pending)

    def __len__(self) -> int:
        return self.size

    def _store_scalars(self, action: int, reward: float, terminated: bool, truncated: bool) -> int:
        slot = self.cursor
        self.actions[slot] = action
        self.rewards[slot] = reward
        self.terminated[slot] = terminated
        self.truncated[slot] = truncated
        self.cursor = (slot + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        self.high_water = max(self.high_water, slot + 1)
        self.pending = 0 if terminated or truncated else min(self.pending + 1, self.n_step - 1)
        return slot

    def end_episode(self) -> None:
        """Mark the newest transition truncated if its episode had not ended (see the module docstring)."""
        if self.size:
            newest = (self.cursor - 1) % self.capacity
            if not self.terminated[newest]:
                self.truncated[newest] = True
        self.pending = 0

    def _count_pending(self) -> int:
        """How many of the newest transitions still wait for their n-step window: those of an episode still going
        with fewer than n - 1 steps after them. They are not sampled yet. Kept up to date by every add."""
        look = min(self.n_step - 1, self.size)
        if look == 0:
            return 0
        newest = (self.cursor - 1 - np.arange(look)) % self.capacity  # newest first
        ended = self.terminated[newest] | self.truncated[newest]
        return int(np.argmax(ended)) if ended.any() else look

    @property
    def sampleable(self) -> int:
        return self.size - self.pending

    def valid_indices(self) -> np.ndarray:
        """Slots that may be sampled, oldest first."""
        return (self.cursor - self.size + np.arange(self.sampleable)) % self.capacity

    def check_batch_size(self, batch_size: int) -> int:
        """ValueError unless a batch of that size can be sampled now; returns the number that can be sampled."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        sampleable = self.sampleable
        if sampleable == 0:
            raise ValueError("cannot sample from an empty replay buffer; add transitions first (see --learning-starts)")
        if batch_size > sampleable:
            raise ValueError(
                f"batch_size {batch_size} is larger than the {sampleable} transitions that can be sampled; "
                "sample later or lower --batch-size"
            )
        return sampleable

    def sample_indices(self, batch_size: int) -> np.ndarray:
        offsets = self.rng.integers(0, self.check_batch_size(batch_size), size=batch_size)
        return (self.cursor - self.size + offsets) % self.capacity

    def sample(self, batch_size: int) -> Batch:
        return self.get(self.sample_indices(batch_size))

    def _windows(self, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For each transition t: the slot of its window's last step t + m - 1, the return R and gamma^m.

        The window takes n steps, or stops at the first step that ends the episode (terminated or
        truncated), so it never reaches into the next episode."""
        if self.n_step == 1:
            return indices, self.rewards[indices].astype(np.float64), np.full(len(indices), self.gamma)
        steps = (indices[:, None] + np.arange(self.n_step)) % self.capacity  # (B, n)
        ended = self.terminated[steps] | self.truncated[steps]
        counts = np.ones(steps.shape, dtype=np.bool_)  # step k counts if no earlier step of the window ended
        counts[:, 1:] = ~np.logical_or.accumulate(ended[:, :-1], axis=1)
        length = counts.sum(axis=1)
        last = steps[np.arange(len(indices)), length - 1]
        returns = (self.rewards[steps] * counts * self._powers[:-1]).sum(axis=1)
        return last, returns, self._powers[length]

    def get(self, indices: np.ndarray, weights: np.ndarray | None = None) -> Batch:
        """The batch of the transitions in slots ``indices`` (from ``valid_indices`` or ``sample_indices``)."""
        last, returns, discounts = self._windows(indices)
        terminated = self.terminated[last]
        obs, next_obs = self._stacks(indices, last)
        return Batch(
            obs=obs,
            actions=self._to_torch(self.actions[indices].astype(np.int64)),
            rewards=self._to_torch(returns.astype(np.float32)),
            next_obs=next_obs,
            discounts=self._to_torch((discounts * ~terminated).astype(np.float32)),
            terminated=self._to_torch(terminated.astype(np.float32)),
            truncated=self._to_torch(self.truncated[last].astype(np.float32)),
            weights=self._to_torch(np.ones(len(indices), np.float32) if weights is None else weights),
            indices=indices,
        )

    def _stacks(self, indices: np.ndarray, last: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """obs of the transitions in ``indices``, next_obs of those in ``last``."""
        raise NotImplementedError

    def _to_torch(self, array: np.ndarray) -> torch.Tensor:
        # from_numpy shares memory with the freshly gathered array: no copy at all on the CPU. Elsewhere a plain
        # (blocking) copy: a non-blocking one from pageable memory is not safe on every device.
        return torch.from_numpy(array).to(self.device)

    @property
    def nbytes(self) -> int:
        """Bytes held by the buffer's arrays."""
        return sum(getattr(self, name).nbytes for name in self._array_names)

    def _used(self, name: str) -> int:
        """Leading entries of the array ``name`` ever written: all a checkpoint needs of it."""
        return self.high_water

    def state_dict(self) -> dict[str, Any]:
        return ring_state(self, self._used)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_ring_state(self, state)
        self.high_water = saved_rows(state["actions"])
        self.pending = self._count_pending()


def ring_state(buffer: Any, used: Callable[[str], int]) -> dict[str, Any]:
    """A ring buffer's state: the first ``used(name)`` rows of each array in ``buffer._array_names`` (the part
    written so far), compressed by ``dqn_core.checkpoint.pack``, its ``_scalar_names``, its capacity and its random
    generator's state."""
    state: dict[str, Any] = {name: pack(getattr(buffer, name)[: used(name)]) for name in buffer._array_names}
    state.update({name: int(getattr(buffer, name)) for name in buffer._scalar_names})
    state["capacity"] = buffer.capacity
    state["rng"] = buffer.rng.bit_generator.state
    return state


def saved_rows(saved: Any) -> int:
    """Rows of an array as ``ring_state`` saved it: packed, or plain (older checkpoints)."""
    return packed_shape(saved)[1][0] if is_packed(saved) else len(saved)


def load_ring_state(buffer: Any, state: dict[str, Any]) -> None:
    """Puts ``ring_state``'s arrays (numpy, or the tensors a checkpoint holds) and numbers back into ``buffer``; rows
    not saved become zeros. ValueError for a state of another kind of buffer, capacity, shape or dtype."""
    missing = [n for n in (*buffer._array_names, *buffer._scalar_names, "capacity", "rng") if n not in state]
    if missing:
        raise ValueError(f"buffer state lacks {', '.join(missing)}: saved by a different kind of buffer")
    if int(state["capacity"]) != buffer.capacity:
        raise ValueError(f"buffer state has capacity {state['capacity']}, this buffer has {buffer.capacity}")
    for name in buffer._array_names:
        theirs = state[name]
        if is_packed(theirs):
            dtype, shape = packed_shape(theirs)
        else:  # a plain array: a state_dict() of this buffer not compressed, or the tensors of older checkpoints
            theirs = theirs.numpy() if isinstance(theirs, torch.Tensor) else np.asarray(theirs)
            dtype, shape = theirs.dtype, theirs.shape
        mine = getattr(buffer, name)
        if mine.shape[1:] != shape[1:] or shape[0] > len(mine) or mine.dtype != dtype:
            raise ValueError(f"buffer state array {name!r} is {dtype}{list(shape)}, "
                             f"expected {mine.dtype}{list(mine.shape)} or its first rows")
        # one copy, from the (memory-mapped) checkpoint into the live array
        if is_packed(theirs):
            unpack_into(theirs, mine[: shape[0]])
        else:
            mine[: shape[0]] = theirs
        mine[shape[0]:] = 0  # never written before the checkpoint (saved as the written part only)
    for name in buffer._scalar_names:
        setattr(buffer, name, int(state[name]))
    buffer.rng.bit_generator.state = state["rng"]


class ReplayBuffer(_Ring):
    """Stores obs and next_obs as given; for low-dimensional observations."""

    _array_names = _Ring._array_names + ("obs", "next_obs")

    def __init__(
        self,
        capacity: int,
        obs_shape: tuple[int, ...],
        obs_dtype: np.dtype | type = np.float32,
        gamma: float = 0.99,
        n_step: int = 1,
        device: str | torch.device = "cpu",
        seed: int | None = None,
    ):
        check_memory(capacity, lambda c: self.memory_needed(c, obs_shape, obs_dtype))
        super().__init__(capacity, gamma, n_step, device, seed)
        self.obs = np.zeros((capacity, *obs_shape), dtype=obs_dtype)
        self.next_obs = np.zeros((capacity, *obs_shape), dtype=obs_dtype)

    @staticmethod
    def memory_needed(capacity: int, obs_shape: tuple[int, ...], obs_dtype: np.dtype | type = np.float32) -> int:
        obs_bytes = math.prod(obs_shape) * np.dtype(obs_dtype).itemsize
        return capacity * (2 * obs_bytes + _Ring.SCALAR_BYTES)

    def add(self, obs, next_obs, action: int, reward: float, terminated: bool, truncated: bool) -> None:
        self.obs[self.cursor] = obs
        self.next_obs[self.cursor] = next_obs
        self._store_scalars(action, reward, terminated, truncated)

    def _stacks(self, indices: np.ndarray, last: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        return self._to_torch(self.obs[indices]), self._to_torch(self.next_obs[last])


class FrameReplayBuffer(_Ring):
    """Stores each frame once; rebuilds the obs and next_obs frame stacks at sample time.

    Every frame written gets a global number (0, 1, 2, ...) and lives in ring slot
    ``number % n_frames``. A transition stores the number of its obs's newest frame
    (``newest_frame``; next_obs's newest frame is always the one after it) and how many earlier
    frames of the same episode its obs stack reaches back to (``frames_back``, 0 to stack - 1);
    its stack repeats the episode's first frame for the slots before that.
    """

    _array_names = _Ring._array_names + ("frames", "newest_frame", "frames_back")
    _scalar_names = _Ring._scalar_names + ("frames_written", "in_episode")

    def __init__(
        self,
        capacity: int,
        frame_shape: tuple[int, int] = (84, 84),
        stack: int = 4,
        gamma: float = 0.99,
        n_step: int = 1,
        device: str | torch.device = "cpu",
        seed: int | None = None,
    ):
        if not 1 <= stack <= 256:
            raise ValueError(f"frame stack must be in [1, 256], got {stack}")
        check_memory(capacity, lambda c: self.memory_needed(c, frame_shape, stack))
        super().__init__(capacity, gamma, n_step, device, seed)
        self.stack = stack
        self.frame_shape = tuple(frame_shape)
        self.n_frames = self.frames_for(capacity, stack)
        self.frames = np.zeros((self.n_frames, *self.frame_shape), dtype=np.uint8)
        self.newest_frame = np.zeros(capacity, dtype=np.int64)
        self.frames_back = np.zeros(capacity, dtype=np.uint8)
        self.frames_written = 0
        self.in_episode = 0  # 1 while the newest transition did not end its episode
        # How far back from next_obs's newest frame each of the stack + 1 frames is, oldest first:
        # obs uses the first `stack`, next_obs the last `stack`.
        self._steps_back = np.arange(stack, -1, -1)

    def _used(self, name: str) -> int:
        if name == "frames":  # the frame ring fills in its own order
            return min(self.frames_written, self.n_frames)
        return super()._used(name)

    @staticmethod
    def frames_for(capacity: int, stack: int) -> int:
        # Each episode needs one frame more than it has transitions (its last next_obs frame),
        # so the ring has some spare frames; the stack + 1 minimum keeps the newest one whole.
        return capacity + max(capacity // 64, stack + 1)

    @classmethod
    def memory_needed(cls, capacity: int, frame_shape: tuple[int, int] = (84, 84), stack: int = 4) -> int:
        return cls.frames_for(capacity, stack) * math.prod(frame_shape) + capacity * (_Ring.SCALAR_BYTES + 8 + 1)

    def _write_frame(self, frame: np.ndarray) -> int:
        number = self.frames_written
        self.frames[number % self.n_frames] = frame
        self.frames_written += 1
        return number

    def add(self, obs, next_obs, action: int, reward: float, terminated: bool, truncated: bool) -> None:
        obs, next_obs = np.asarray(obs), np.asarray(next_obs)
        expected = (self.stack, *self.frame_shape)
        if obs.shape != expected or next_obs.shape != expected:
            raise ValueError(
                f"FrameReplayBuffer expects stacked frames of shape {expected}, "
                f"got obs {obs.shape} and next_obs {next_obs.shape}"
            )
        if self.in_episode:
            newest = self.frames_written - 1  # the previous transition's next_obs frame
            if not np.array_equal(obs[-1], self.frames[newest % self.n_frames]):
                raise ValueError(
                    "obs does not continue the previous transition's next_obs; pass terminated or "
                    "truncated=True when an episode ends, and obs = next_obs otherwise"
                )
            previous = (self.cursor - 1) % self.capacity
            frames_back = min(int(self.frames_back[previous]) + 1, self.stack - 1)
        else:
            if not (obs == obs[-1]).all():
                raise ValueError(
                    "an episode's first obs must repeat its first frame in every stack slot, "
                    "as dqn_core.envs.FrameStack does at reset"
                )
            newest = self._write_frame(obs[-1])
            frames_back = 0
        self._write_frame(next_obs[-1])
        slot = self._store_scalars(action, reward, terminated, truncated)
        self.newest_frame[slot] = newest
        self.frames_back[slot] = frames_back
        self.in_episode = int(not (terminated or truncated))
        # Drop the oldest transitions whose first frame has been overwritten in the ring.
        oldest_kept_frame = self.frames_written - self.n_frames
        while self.size > 0:
            oldest = (self.cursor - self.size) % self.capacity
            if self.newest_frame[oldest] - self.frames_back[oldest] >= oldest_kept_frame:
                break
            self.size -= 1
        self.pending = min(self.pending, self.size)

    def end_episode(self) -> None:
        super().end_episode()
        self.in_episode = 0

    def _spans(self, indices: np.ndarray) -> np.ndarray:
        """Numbers of the stack + 1 frames each transition's obs and next_obs span, oldest first: (B, stack + 1).

        Worked example, stack 4: an episode's first frame is number 101; a transition has
        ``newest_frame`` 102 and ``frames_back`` 1. Its next_obs's newest frame is 103, and the five
        frames obs and next_obs span are 99 to 103, but the stack may reach back only to 101:
        ``reach`` = 2, ``min(_steps_back, reach)`` = min([4, 3, 2, 1, 0], 2) = [2, 2, 2, 1, 0], so the
        numbers are 103 - that = [101, 101, 101, 102, 103]: obs = [101, 101, 101, 102] and
        next_obs = [101, 101, 102, 103], exactly what FrameStack showed the agent.
        """
        reach = self.frames_back[indices].astype(np.int64)[:, None] + 1
        return self.newest_frame[indices][:, None] + 1 - np.minimum(self._steps_back[None, :], reach)

    def _stacks(self, indices: np.ndarray, last: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Both stacks with one gather: stack + 1 frames for 1-step windows, 2 * stack frames otherwise."""
        if self.n_step == 1:
            frames = self._to_torch(self.frames[self._spans(indices) % self.n_frames])  # (B, stack + 1, H, W)
            return frames[:, :-1], frames[:, 1:]
        numbers = np.concatenate((self._spans(indices)[:, :-1], self._spans(last)[:, 1:]), axis=1)
        frames = self._to_torch(self.frames[numbers % self.n_frames])  # (B, 2 * stack, H, W)
        return frames[:, : self.stack], frames[:, self.stack :]
