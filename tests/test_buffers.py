"""The replay buffers against naive references: whole (obs, next_obs) stacks stored, n-step returns replayed."""

from __future__ import annotations

import re
from collections import deque

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import dqn_core.replay.buffers
from dqn_core.checkpoint import load_checkpoint, save_checkpoint
from dqn_core.errors import UsageError
from dqn_core.replay.buffers import RESERVED_BYTES, FrameReplayBuffer, ReplayBuffer, saved_rows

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


def assert_same_batch(a, b) -> None:
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(np.asarray(x), np.asarray(y))


def assert_same(buffer: FrameReplayBuffer, naive: NaiveStacks, idx: np.ndarray) -> None:
    batch = buffer.get(idx)
    assert np.array_equal(batch.obs.numpy(), naive.obs[idx])
    assert np.array_equal(batch.next_obs.numpy(), naive.next_obs[idx])
    assert np.array_equal(batch.actions.numpy(), naive.scalars[idx, 0].astype(np.int64))
    assert np.array_equal(batch.rewards.numpy(), naive.scalars[idx, 1].astype(np.float32))
    assert np.array_equal(batch.terminated.numpy(), naive.scalars[idx, 2].astype(np.float32))
    assert np.array_equal(batch.truncated.numpy(), naive.scalars[idx, 3].astype(np.float32))
    # 1-step discounts: gamma, or 0 at a termination
    assert np.array_equal(batch.discounts.numpy(), np.float32(buffer.gamma) * (1 - naive.scalars[idx, 2]))
    assert np.array_equal(batch.indices, idx) and np.array_equal(batch.weights.numpy(), np.ones(len(idx)))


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
    assert_same_batch(buffer.sample(32), copy.sample(32))  # same rng state -> same batch
    with pytest.raises(ValueError, match="capacity"):
        FrameReplayBuffer(40, frame_shape=FRAME).load_state_dict(buffer.state_dict())


@pytest.mark.parametrize("kind", ["frames", "vectors"])
def test_a_checkpoint_of_a_partly_filled_buffer_holds_only_the_written_part(tmp_path, kind):
    rng = np.random.default_rng(2)
    if kind == "frames":
        buffer, copy = FrameReplayBuffer(1000, frame_shape=FRAME, stack=4, seed=3), FrameReplayBuffer(1000, FRAME, 4)
        transitions = [t for t, _ in stream(rng, 120, 4, mean_episode=10.0)]
        other = [t for t, _ in stream(rng, 300, 4, mean_episode=10.0)]
    else:
        buffer, copy = ReplayBuffer(1000, (3,), seed=3), ReplayBuffer(1000, (3,))
        transitions = list(vector_stream(rng, 120, mean_episode=10.0))
        other = list(vector_stream(rng, 300, mean_episode=10.0))
    for transition in transitions:
        buffer.add(*transition)
    state = buffer.state_dict()
    assert saved_rows(state["actions"]) == 120 and all(saved_rows(state[n]) <= 200 for n in buffer._array_names)
    save_checkpoint(tmp_path / "buffer.pt", {"buffer": state})
    for transition in other:  # a used buffer: loading must also clear what it held beyond the saved part
        copy.add(*transition)
    copy.load_state_dict(load_checkpoint(tmp_path / "buffer.pt")["buffer"])
    assert_same_batch(buffer.sample(32), copy.sample(32))
    for name in buffer._array_names:
        np.testing.assert_array_equal(getattr(copy, name), getattr(buffer, name), err_msg=name)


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
    assert_same_batch(buffer.sample(4), copy.sample(4))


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
    monkeypatch.setattr(dqn_core.replay.buffers, "available_memory", lambda: available)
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
    monkeypatch.setattr(dqn_core.replay.buffers, "available_memory", lambda: None)  # unknown: no check
    make(1_000_000)


def test_memory_needed_is_what_the_arrays_hold():
    for capacity, stack in [(1, 1), (100, 4), (10_000, 4), (6_400, 8)]:
        assert FrameReplayBuffer.memory_needed(capacity, FRAME, stack) == \
            FrameReplayBuffer(capacity, FRAME, stack).nbytes
    assert ReplayBuffer.memory_needed(50, (3, 2), np.float64) == ReplayBuffer(50, (3, 2), np.float64).nbytes
    assert dqn_core.replay.buffers.available_memory() > 0  # Linux: MemAvailable


# -- n-step returns -------------------------------------------------------------------------------------------------

def vector_stream(rng: np.random.Generator, n: int, mean_episode: float):
    """Transitions of a fake vector env: obs continue from next_obs inside an episode."""
    obs = rng.normal(size=3).astype(np.float32)
    for _ in range(n):
        next_obs = rng.normal(size=3).astype(np.float32)
        end = rng.random() < 1.0 / mean_episode
        terminated = bool(end and rng.random() < 0.5)
        truncated = bool(end and not terminated)
        yield obs, next_obs, int(rng.integers(0, 4)), float(rng.normal()), terminated, truncated
        obs = rng.normal(size=3).astype(np.float32) if end else next_obs


def naive_window(history: list, start: int, n: int, gamma: float):
    """Replays the stream from transition ``start``: (R, discount, bootstrap transition) or None if incomplete."""
    ret = 0.0
    for k in range(n):
        if start + k >= len(history):
            return None  # the episode goes on past what has been added
        _, _, _, reward, terminated, truncated = history[start + k]
        ret += gamma**k * reward
        if terminated or truncated or k == n - 1:
            return ret, (0.0 if terminated else gamma ** (k + 1)), history[start + k]
    raise AssertionError


def check_against_replay(buffer, history: list, stored_from: int, gamma: float, n: int) -> None:
    """Every stored transition whose window is complete, and only those, is sampleable with the replayed values."""
    expected = [s for s in range(stored_from, len(history)) if naive_window(history, s, n, gamma) is not None]
    assert buffer.pending == buffer._count_pending()  # kept by each add == counted from the flags
    valid = buffer.valid_indices()
    assert len(valid) == len(expected) and buffer.sampleable == len(expected)
    if not expected:
        return
    batch = buffer.get(valid)
    windows = [naive_window(history, s, n, gamma) for s in expected]
    np.testing.assert_allclose(batch.rewards.numpy(), [w[0] for w in windows], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(batch.discounts.numpy(), [w[1] for w in windows], rtol=1e-6)
    assert np.array_equal(batch.obs.numpy(), np.stack([history[s][0] for s in expected]))
    assert np.array_equal(batch.actions.numpy(), [history[s][2] for s in expected])
    assert np.array_equal(batch.next_obs.numpy(), np.stack([w[2][1] for w in windows]))
    assert np.array_equal(batch.terminated.numpy(), [float(w[2][4]) for w in windows])
    assert np.array_equal(batch.truncated.numpy(), [float(w[2][5]) for w in windows])


@settings(max_examples=100, deadline=None)
@given(
    capacity=st.integers(5, 40),
    stack=st.integers(1, 4),
    n=st.integers(1, 5),
    gamma=st.sampled_from([0.0, 0.5, 0.99, 1.0]),
    mean_episode=st.sampled_from([1.0, 2.0, 4.0, 12.0, 1000.0]),
    laps=st.floats(0.2, 3.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_frame_buffer_n_step_windows_match_a_replay_of_the_stream(capacity, stack, n, gamma, mean_episode, laps, seed):
    rng = np.random.default_rng(seed)
    buffer = FrameReplayBuffer(capacity, frame_shape=FRAME, stack=stack, gamma=gamma, n_step=min(n, capacity))
    history: list = []
    for step, (transition, _) in enumerate(stream(rng, max(1, int(laps * capacity)), stack, mean_episode), start=1):
        buffer.add(*transition)
        history.append(transition)
        if step % 5 == 0 or step == int(laps * capacity):
            check_against_replay(buffer, history, len(history) - len(buffer), gamma, buffer.n_step)


@settings(max_examples=60, deadline=None)
@given(
    capacity=st.integers(5, 40),
    n=st.integers(1, 5),
    gamma=st.sampled_from([0.5, 0.99]),
    mean_episode=st.sampled_from([1.0, 3.0, 1000.0]),
    laps=st.floats(0.2, 3.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_vector_buffer_n_step_windows_match_a_replay_of_the_stream(capacity, n, gamma, mean_episode, laps, seed):
    rng = np.random.default_rng(seed)
    buffer = ReplayBuffer(capacity, (3,), gamma=gamma, n_step=n)
    history: list = []
    for step, transition in enumerate(vector_stream(rng, max(1, int(laps * capacity)), mean_episode), start=1):
        buffer.add(*transition)
        history.append(transition)
        if step % 3 == 0:
            check_against_replay(buffer, history, len(history) - len(buffer), gamma, n)


def test_n_step_by_hand():
    """A 3-step window: stops at a truncation (bootstrapping), at a termination (not), never crosses episodes."""
    buffer = ReplayBuffer(10, (1,), gamma=0.5, n_step=3)
    steps = [(1.0, False, False), (2.0, False, False), (4.0, False, True),  # episode 1 ends by a time limit
             (8.0, False, False), (16.0, True, False),                       # episode 2 terminates
             (32.0, False, False), (64.0, False, False)]                     # episode 3 is still going
    for i, (reward, terminated, truncated) in enumerate(steps):
        buffer.add([i], [i + 0.5], 0, reward, terminated, truncated)
    # the newest two of the unfinished episode wait for their window: not sampled yet
    assert buffer.pending == 2 and buffer.valid_indices().tolist() == [0, 1, 2, 3, 4]
    batch = buffer.get(buffer.valid_indices())
    assert batch.rewards.tolist() == [1 + 0.5 * 2 + 0.25 * 4, 2 + 0.5 * 4, 4, 8 + 0.5 * 16, 16]
    assert batch.discounts.tolist() == [0.125, 0.25, 0.5, 0.0, 0.0]
    assert batch.next_obs[:, 0].tolist() == [2.5, 2.5, 2.5, 4.5, 4.5]  # the true last obs of each window
    assert batch.truncated.tolist() == [1, 1, 1, 0, 0] and batch.terminated.tolist() == [0, 0, 0, 1, 1]
    buffer.add([7], [7.5], 0, 128.0, False, False)  # transition 5's window is complete now
    assert buffer.pending == 2 and buffer.get(np.array([5])).rewards.item() == 32 + 0.5 * 64 + 0.25 * 128
    buffer.end_episode()  # e.g. a resume that starts a new episode: the last two become sampleable, cut there
    assert buffer.pending == 0 and buffer.get(np.array([6])).rewards.item() == 64 + 0.5 * 128
    with pytest.raises(ValueError, match="n_step must be in"):
        ReplayBuffer(2, (1,), n_step=3)
    with pytest.raises(ValueError, match="gamma"):
        ReplayBuffer(2, (1,), gamma=1.5)
