"""FrameReplayBuffer against a naive buffer that stores whole (obs, next_obs) stacks."""

from __future__ import annotations

import re
from collections import deque

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import dqn_core.buffers
from dqn_core.buffers import RESERVED_BYTES, FrameReplayBuffer, ReplayBuffer
from dqn_core.checkpoint import load_checkpoint, save_checkpoint
from dqn_core.errors import UsageError

FRAME = (3, 5)  # tiny frames keep the randomized streams fast; the index math is the same


class NaiveStacks:
    """Reference: a ring of full obs / next_obs stacks, written at the same slots."""

    def __init__(self, capacity: int, stack: int):
        self.obs = np.zeros((capacity, stack, *FRAME), np.uint8)
        self.next_obs = np.zeros_like(self.obs)
        self.scalars = np.zeros((capacity, 4), np.float64)
        self.cursor, self.capacity = 0, capacity

    def add(self, obs, next_obs, action, reward, terminated, truncated):
        self.obs[self.cursor], self.next_obs[self.cursor] = obs, next_obs
        self.scalars[self.cursor] = (action, reward, terminated, truncated)
        self.cursor = (self.cursor + 1) % self.capacity


def stream(rng: np.random.Generator, n: int, stack: int, mean_episode: float):
    """Yields transitions of a fake env whose frame stack repeats the first frame at reset.

    Each transition comes with the serial numbers of the oldest and newest frame it shows.
    """
    serial = -1

    def fresh_frame():
        nonlocal serial
        serial += 1
        return serial, rng.integers(0, 256, FRAME, dtype=np.uint8)

    frames = deque([fresh_frame()] * stack, maxlen=stack)
    for _ in range(n):
        obs = np.stack([f for _, f in frames])
        oldest = frames[0][0]
        frames.append(fresh_frame())
        next_obs = np.stack([f for _, f in frames])
        end = rng.random() < 1.0 / mean_episode
        terminated = bool(end and rng.random() < 0.5)
        truncated = bool(end and not terminated)
        yield (obs, next_obs, int(rng.integers(0, 18)), float(rng.normal()), terminated, truncated), (oldest, serial)
        if end:
            frames = deque([fresh_frame()] * stack, maxlen=stack)


def assert_same(buffer: FrameReplayBuffer, naive: NaiveStacks, idx: np.ndarray) -> None:
    batch = buffer.get(idx)
    assert np.array_equal(batch.obs.numpy(), naive.obs[idx])
    assert np.array_equal(batch.next_obs.numpy(), naive.next_obs[idx])
    assert np.array_equal(batch.actions.numpy(), naive.scalars[idx, 0].astype(np.int64))
    assert np.array_equal(batch.rewards.numpy(), naive.scalars[idx, 1].astype(np.float32))
    assert np.array_equal(batch.terminated.numpy(), naive.scalars[idx, 2].astype(np.float32))
    assert np.array_equal(batch.truncated.numpy(), naive.scalars[idx, 3].astype(np.float32))


@settings(max_examples=120, deadline=None)
@given(
    capacity=st.integers(1, 60),
    stack=st.integers(1, 5),
    mean_episode=st.sampled_from([1.0, 1.5, 3.0, 8.0, 40.0, 1000.0]),
    laps=st.floats(0.1, 4.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_frame_buffer_matches_naive_stacks(capacity, stack, mean_episode, laps, seed):
    rng = np.random.default_rng(seed)
    buffer = FrameReplayBuffer(capacity, frame_shape=FRAME, stack=stack, seed=seed)
    naive = NaiveStacks(capacity, stack)
    n = max(1, int(laps * capacity))
    oldest_frame = []
    for step, (transition, (oldest, newest)) in enumerate(stream(rng, n, stack, mean_episode), start=1):
        buffer.add(*transition)
        naive.add(*transition)
        oldest_frame.append(oldest)
        # Expected: the newest transitions (at most capacity) whose frames are all still among
        # the last n_frames frames written. Exactly those, no fewer, may be sampled.
        in_ring = [o > newest - buffer.n_frames for o in oldest_frame[-capacity:]]
        expected = len(in_ring) - in_ring.index(True) if True in in_ring else 0
        assert len(buffer) == expected >= 1
        valid = buffer.valid_indices()
        assert valid[-1] == (step - 1) % capacity
        if step % 7 == 0 or step == n:
            assert_same(buffer, naive, valid)
            assert_same(buffer, naive, buffer.sample_indices(min(16, len(buffer))))


def test_short_episodes_drop_only_what_was_overwritten():
    rng = np.random.default_rng(0)
    capacity, stack = 640, 4
    buffer = FrameReplayBuffer(capacity, frame_shape=FRAME, stack=stack)
    naive = NaiveStacks(capacity, stack)
    for transition, _ in stream(rng, 5 * capacity, stack, mean_episode=2.0):
        buffer.add(*transition)
        naive.add(*transition)
    # About one extra frame per two transitions: the ring of 650 frames holds ~430 transitions.
    assert 300 < len(buffer) < capacity
    assert_same(buffer, naive, buffer.valid_indices())


def test_truncated_next_obs_is_the_true_last_observation():
    buffer = FrameReplayBuffer(8, frame_shape=FRAME, stack=2)
    a, b, c, d = (np.full(FRAME, v, np.uint8) for v in (10, 20, 30, 40))
    buffer.add(np.stack([a, a]), np.stack([a, b]), 0, 1.0, False, False)
    buffer.add(np.stack([a, b]), np.stack([b, c]), 1, 1.0, False, True)  # time limit
    buffer.add(np.stack([d, d]), np.stack([d, a]), 2, 1.0, True, False)  # new episode after reset
    batch = buffer.get(np.array([1, 2]))
    assert np.array_equal(batch.next_obs[0].numpy(), np.stack([b, c]))
    assert batch.truncated.tolist() == [1.0, 0.0] and batch.terminated.tolist() == [0.0, 1.0]
    assert np.array_equal(batch.obs[1].numpy(), np.stack([d, d]))  # no frame of the last episode


@pytest.mark.parametrize("capacity", [10_000, 100_000, 1_000_000])
def test_memory_per_transition_is_about_one_frame(capacity):
    buffer = FrameReplayBuffer(capacity)  # np.zeros does not touch the pages: cheap even at 1M
    per_transition = buffer.nbytes / capacity
    assert 84 * 84 <= per_transition <= 7_200


def test_state_dict_round_trip_through_a_weights_only_checkpoint(tmp_path):
    rng = np.random.default_rng(1)
    buffer = FrameReplayBuffer(50, frame_shape=FRAME, stack=4, seed=3)
    for transition, _ in stream(rng, 120, 4, mean_episode=10.0):
        buffer.add(*transition)
    save_checkpoint(tmp_path / "buffer.pt", {"buffer": buffer.state_dict()})
    copy = FrameReplayBuffer(50, frame_shape=FRAME, stack=4)
    copy.load_state_dict(load_checkpoint(tmp_path / "buffer.pt")["buffer"])
    for x, y in zip(buffer.sample(32), copy.sample(32), strict=True):  # same rng state -> same batch
        assert torch.equal(x, y)
    with pytest.raises(ValueError, match="capacity"):
        FrameReplayBuffer(40, frame_shape=FRAME).load_state_dict(buffer.state_dict())


def test_misuse_gives_clear_errors():
    buffer = FrameReplayBuffer(10, frame_shape=FRAME, stack=2)
    with pytest.raises(ValueError, match="empty"):
        buffer.sample(1)
    a, b = np.zeros(FRAME, np.uint8), np.ones(FRAME, np.uint8)
    with pytest.raises(ValueError, match="repeat its first frame"):
        buffer.add(np.stack([a, b]), np.stack([b, b]), 0, 0.0, False, False)
    buffer.add(np.stack([a, a]), np.stack([a, b]), 0, 0.0, False, False)
    with pytest.raises(ValueError, match="larger than the 1 transitions"):
        buffer.sample(2)
    with pytest.raises(ValueError, match="does not continue"):
        buffer.add(np.stack([a, a]), np.stack([a, b]), 0, 0.0, False, False)
    with pytest.raises(ValueError, match="shape"):
        buffer.add(np.zeros((3, *FRAME), np.uint8), np.zeros((3, *FRAME), np.uint8), 0, 0.0, False, False)


def test_vector_buffer_round_trip_and_wrap():
    buffer = ReplayBuffer(4, obs_shape=(2,), seed=0)
    for i in range(6):
        buffer.add([i, i], [i + 1, -i], i, float(i), i == 5, i == 3)
    assert len(buffer) == 4
    assert sorted(buffer.valid_indices().tolist()) == [0, 1, 2, 3]
    batch = buffer.get(np.array([0, 1, 2, 3]))  # slots 0, 1 now hold transitions 4, 5
    assert batch.obs[:, 0].tolist() == [4, 5, 2, 3]
    assert batch.next_obs[:, 1].tolist() == [-4, -5, -2, -3]
    assert batch.actions.dtype == torch.int64 and batch.actions.tolist() == [4, 5, 2, 3]
    assert batch.terminated.tolist() == [0, 1, 0, 0] and batch.truncated.tolist() == [0, 0, 0, 1]
    copy = ReplayBuffer(4, obs_shape=(2,))
    copy.load_state_dict(buffer.state_dict())
    assert all(torch.equal(x, y) for x, y in zip(buffer.sample(4), copy.sample(4), strict=True))


def test_end_episode_marks_the_cut_and_lets_a_new_episode_start():
    buffer = FrameReplayBuffer(8, frame_shape=FRAME, stack=2)
    a, b, c, d = (np.full(FRAME, v, np.uint8) for v in (10, 20, 30, 40))
    buffer.add(np.stack([a, a]), np.stack([a, b]), 0, 1.0, False, False)  # an episode still going
    with pytest.raises(ValueError, match="does not continue"):
        buffer.add(np.stack([c, c]), np.stack([c, d]), 1, 1.0, False, False)
    buffer.end_episode()  # e.g. a resumed run whose env could not be restored
    buffer.add(np.stack([c, c]), np.stack([c, d]), 1, 1.0, True, False)
    buffer.end_episode()  # the newest one already ended: it stays terminated, not truncated
    batch = buffer.get(np.array([0, 1]))
    assert batch.truncated.tolist() == [1.0, 0.0] and batch.terminated.tolist() == [0.0, 1.0]
    assert np.array_equal(batch.next_obs[0].numpy(), np.stack([a, b]))  # the true last observation
    assert np.array_equal(batch.obs[1].numpy(), np.stack([c, c]))  # nothing of the cut episode
    vector = ReplayBuffer(4, obs_shape=(2,))
    vector.add([0, 0], [1, 1], 0, 0.0, False, False)
    vector.end_episode()
    assert vector.get(np.array([0])).truncated.tolist() == [1.0]


@pytest.mark.parametrize("kind", ["frames", "vector"])
def test_a_buffer_too_large_for_memory_is_one_line(monkeypatch, kind):
    available = 2 * 10**9
    monkeypatch.setattr(dqn_core.buffers, "available_memory", lambda: available)
    if kind == "frames":
        make, needed = FrameReplayBuffer, FrameReplayBuffer.memory_needed
        text = "a replay buffer of 1,000,000 transitions needs 7.19 GB, but this machine has 2.00 GB available"
    else:
        make, needed = (lambda c: ReplayBuffer(c, (1000,))), (lambda c: ReplayBuffer.memory_needed(c, (1000,)))
        text = "a replay buffer of 1,000,000 transitions needs 8.01 GB, but this machine has 2.00 GB available"
    with pytest.raises(UsageError) as refused:
        make(1_000_000)
    message = str(refused.value)
    assert message.startswith(text) and "\n" not in message
    fits = int(re.search(r"the largest --buffer-size that fits is ([\d,]+)$", message).group(1).replace(",", ""))
    budget = available - RESERVED_BYTES
    assert needed(fits) <= budget < needed(int(fits * 1.02))  # the largest, give or take 2 %
    assert len(make(fits)) == 0  # and it is accepted
    monkeypatch.setattr(dqn_core.buffers, "available_memory", lambda: None)  # unknown: no check
    make(1_000_000)


def test_memory_needed_is_what_the_arrays_hold():
    for capacity, stack in [(1, 1), (100, 4), (10_000, 4), (6_400, 8)]:
        assert FrameReplayBuffer.memory_needed(capacity, FRAME, stack) == \
            FrameReplayBuffer(capacity, FRAME, stack).nbytes
    assert ReplayBuffer.memory_needed(50, (3, 2), np.float64) == ReplayBuffer(50, (3, 2), np.float64).nbytes
    assert dqn_core.buffers.available_memory() > 0  # Linux: MemAvailable
