"""Replay buffers: fixed-size, preallocated, circular, sampled uniformly with replacement.

Both buffers take the same call from the training loop::

    buffer.add(obs, next_obs, action, reward, terminated, truncated)
    batch = buffer.sample(batch_size)   # Batch of torch tensors on buffer.device

``Batch`` holds ``obs``, ``actions`` (int64), ``rewards`` (float32), ``next_obs``, ``terminated``
and ``truncated`` (float32, 0 or 1). ``next_obs`` is always the observation the env returned for
that step: for a time-limit truncation it is the true last observation, not the first one after
the reset. Only ``terminated`` should mask the bootstrap.

- ``ReplayBuffer(capacity, obs_shape)`` stores obs and next_obs arrays as given (vector tasks).
- ``FrameReplayBuffer(capacity, frame_shape=(84, 84), stack=4)`` is for frame-stacked uint8
  observations. It keeps every frame once, in a ring of ``capacity + max(capacity // 64, stack + 1)``
  frames, and rebuilds both ``(stack, H, W)`` stacks of a transition at sample time with one
  vectorized gather. Guarantees:

  * a stack never mixes two episodes: before an episode's first frame, the stack repeats that frame,
    exactly as ``dqn_core.atari.FrameStack`` fills its stack at reset (``add`` checks this);
  * a transition is only ever sampled while every frame of its obs and next_obs stacks is still in
    the ring (when short episodes use up the spare frames, the oldest transitions are dropped);
  * at 84x84 with stack 4 it uses under 7,200 bytes per transition (``nbytes``), about one frame.

``state_dict()`` / ``load_state_dict()`` use only numpy arrays and plain Python numbers, so a buffer
can be saved with ``torch.save`` and loaded back with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch


class Batch(NamedTuple):
    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor


class _Ring:
    """What both buffers share: per-transition scalars, the cursor, sampling and (de)serialization."""

    _array_names: tuple[str, ...] = ("actions", "rewards", "terminated", "truncated")
    _scalar_names: tuple[str, ...] = ("cursor", "size")

    def __init__(self, capacity: int, device: str | torch.device = "cpu", seed: int | None = None):
        if capacity < 1:
            raise ValueError(f"buffer capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.device = torch.device(device)
        self.rng = np.random.default_rng(seed)
        self.actions = np.zeros(capacity, dtype=np.int32)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.bool_)
        self.truncated = np.zeros(capacity, dtype=np.bool_)
        self.cursor = 0  # slot the next transition is written to
        self.size = 0  # number of sampleable transitions, the newest ones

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
        return slot

    def valid_indices(self) -> np.ndarray:
        """Slots that may be sampled, oldest first."""
        return (self.cursor - self.size + np.arange(self.size)) % self.capacity

    def sample_indices(self, batch_size: int) -> np.ndarray:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer; add transitions first (see --learning-starts)")
        if batch_size > self.size:
            raise ValueError(
                f"batch_size {batch_size} is larger than the {self.size} transitions stored; "
                "sample later or lower --batch-size"
            )
        offsets = self.rng.integers(0, self.size, size=batch_size)
        return (self.cursor - self.size + offsets) % self.capacity

    def sample(self, batch_size: int) -> Batch:
        return self.get(self.sample_indices(batch_size))

    def get(self, indices: np.ndarray) -> Batch:
        obs, next_obs = self._stacks(indices)
        return Batch(
            obs=obs,
            actions=self._to_torch(self.actions[indices].astype(np.int64)),
            rewards=self._to_torch(self.rewards[indices]),
            next_obs=next_obs,
            terminated=self._to_torch(self.terminated[indices].astype(np.float32)),
            truncated=self._to_torch(self.truncated[indices].astype(np.float32)),
        )

    def _stacks(self, indices: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def _to_torch(self, array: np.ndarray) -> torch.Tensor:
        # from_numpy shares memory with the freshly gathered array: no extra copy on CPU.
        return torch.from_numpy(array).to(self.device, non_blocking=True)

    @property
    def nbytes(self) -> int:
        """Bytes held by the buffer's arrays."""
        return sum(getattr(self, name).nbytes for name in self._array_names)

    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {name: getattr(self, name) for name in self._array_names}
        state.update({name: int(getattr(self, name)) for name in self._scalar_names})
        state["capacity"] = self.capacity
        state["rng"] = self.rng.bit_generator.state
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if int(state["capacity"]) != self.capacity:
            raise ValueError(f"buffer state has capacity {state['capacity']}, this buffer has {self.capacity}")
        for name in self._array_names:
            mine, theirs = getattr(self, name), np.asarray(state[name])
            if mine.shape != theirs.shape or mine.dtype != theirs.dtype:
                raise ValueError(
                    f"buffer state array {name!r} is {theirs.dtype}{list(theirs.shape)}, "
                    f"expected {mine.dtype}{list(mine.shape)}"
                )
            mine[...] = theirs
        for name in self._scalar_names:
            setattr(self, name, int(state[name]))
        self.rng.bit_generator.state = state["rng"]


class ReplayBuffer(_Ring):
    """Stores obs and next_obs as given; for low-dimensional observations."""

    _array_names = _Ring._array_names + ("obs", "next_obs")

    def __init__(
        self,
        capacity: int,
        obs_shape: tuple[int, ...],
        obs_dtype: np.dtype | type = np.float32,
        device: str | torch.device = "cpu",
        seed: int | None = None,
    ):
        super().__init__(capacity, device, seed)
        self.obs = np.zeros((capacity, *obs_shape), dtype=obs_dtype)
        self.next_obs = np.zeros((capacity, *obs_shape), dtype=obs_dtype)

    def add(self, obs, next_obs, action: int, reward: float, terminated: bool, truncated: bool) -> None:
        self.obs[self.cursor] = obs
        self.next_obs[self.cursor] = next_obs
        self._store_scalars(action, reward, terminated, truncated)

    def _stacks(self, indices: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        return self._to_torch(self.obs[indices]), self._to_torch(self.next_obs[indices])


class FrameReplayBuffer(_Ring):
    """Stores each frame once; rebuilds the obs and next_obs frame stacks at sample time."""

    _array_names = _Ring._array_names + ("frames", "obs_frame", "history")
    _scalar_names = _Ring._scalar_names + ("frames_written", "continuing")

    def __init__(
        self,
        capacity: int,
        frame_shape: tuple[int, int] = (84, 84),
        stack: int = 4,
        device: str | torch.device = "cpu",
        seed: int | None = None,
    ):
        super().__init__(capacity, device, seed)
        if stack < 1:
            raise ValueError(f"frame stack must be >= 1, got {stack}")
        self.stack = stack
        self.frame_shape = tuple(frame_shape)
        # Each episode needs one frame more than it has transitions (its last next_obs frame),
        # so the ring has some spare frames; the stack + 1 minimum keeps the newest one whole.
        self.n_frames = capacity + max(capacity // 64, stack + 1)
        self.frames = np.zeros((self.n_frames, *self.frame_shape), dtype=np.uint8)
        # Per transition: the global number of its obs's newest frame (next_obs's newest frame is
        # always the one after it) and how many earlier frames of the same episode its stack uses.
        self.obs_frame = np.zeros(capacity, dtype=np.int64)
        self.history = np.zeros(capacity, dtype=np.uint8)
        self.frames_written = 0
        self.continuing = 0  # 1 when the last transition did not end its episode
        # Stack positions from oldest to newest, shared by obs (first `stack`) and next_obs (last).
        self._back = np.arange(stack, -1, -1)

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
        if self.continuing:
            newest = self.frames_written - 1  # the previous transition's next_obs frame
            if not np.array_equal(obs[-1], self.frames[newest % self.n_frames]):
                raise ValueError(
                    "obs does not continue the previous transition's next_obs; pass terminated or "
                    "truncated=True when an episode ends, and obs = next_obs otherwise"
                )
            prev = (self.cursor - 1) % self.capacity
            history = min(int(self.history[prev]) + 1, self.stack - 1)
        else:
            if not (obs == obs[-1]).all():
                raise ValueError(
                    "an episode's first obs must repeat its first frame in every stack slot, "
                    "as dqn_core.atari.FrameStack does at reset"
                )
            newest = self._write_frame(obs[-1])
            history = 0
        self._write_frame(next_obs[-1])
        slot = self._store_scalars(action, reward, terminated, truncated)
        self.obs_frame[slot] = newest
        self.history[slot] = history
        self.continuing = int(not (terminated or truncated))
        # Drop the oldest transitions whose first frame has been overwritten in the ring.
        oldest_kept_frame = self.frames_written - self.n_frames
        while self.size > 0:
            oldest = (self.cursor - self.size) % self.capacity
            if self.obs_frame[oldest] - self.history[oldest] >= oldest_kept_frame:
                break
            self.size -= 1

    def _stacks(self, indices: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        # Frame numbers of the stack + 1 frames obs and next_obs span, clamped at the episode
        # start (which repeats the first frame): shape (B, stack + 1).
        reach = self.history[indices].astype(np.int64)[:, None] + 1
        numbers = self.obs_frame[indices][:, None] + 1 - np.minimum(self._back[None, :], reach)
        frames = self._to_torch(self.frames[numbers % self.n_frames])
        return frames[:, :-1], frames[:, 1:]
