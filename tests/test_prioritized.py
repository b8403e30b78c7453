"""The sum tree against brute force, and prioritized replay against its definition (Schaul et al. 2016)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dqn_core.checkpoint import load_checkpoint, save_checkpoint
from dqn_core.replay.buffers import FrameReplayBuffer
from dqn_core.replay.prioritized import PrioritizedFrameReplayBuffer, PrioritizedReplayBuffer
from dqn_core.replay.sum_tree import SumTree
from tests.test_buffers import FRAME, stream, vector_stream


def brute_find(leaves: np.ndarray, values: np.ndarray) -> np.ndarray:
    """The leaf i with prefix(i) <= v < prefix(i) + leaf(i)."""
    return np.searchsorted(np.cumsum(leaves), values, side="right")


# -- the sum tree ---------------------------------------------------------------------------------------------------

@settings(max_examples=150, deadline=None)
@given(capacity=st.integers(1, 300), fanout=st.integers(2, 6), top=st.integers(1, 8), zeros=st.floats(0.0, 0.9),
       updates=st.integers(1, 8), seed=st.integers(0, 2**32 - 1))
def test_sum_tree_matches_brute_force(capacity, fanout, top, zeros, updates, seed):
    rng = np.random.default_rng(seed)
    tree = SumTree(capacity, fanout=fanout, top=top)  # small tops: trees several levels deep
    leaves = np.zeros(capacity)
    for _ in range(updates):
        indices = rng.integers(0, capacity, size=int(rng.integers(1, 2 * capacity + 1)))  # duplicates too
        values = np.where(rng.random(len(indices)) < zeros, 0.0, rng.exponential(size=len(indices)))
        tree.set(indices, values)
        for i, v in zip(indices, values, strict=True):  # the last write of a duplicated index wins
            leaves[i] = v
        assert np.array_equal(tree.leaves, leaves)
        assert tree.total == pytest.approx(leaves.sum(), rel=1e-12, abs=1e-12)
        positive = leaves[leaves > 0]
        assert tree.min == (positive.min() if len(positive) else np.inf)
        if tree.total > 0:
            queries = rng.random(64) * tree.total
            found = tree.find(queries)
            assert np.array_equal(found, brute_find(leaves, queries))
            assert np.all(leaves[found] > 0)


def test_sum_tree_never_finds_a_zero_leaf_even_at_the_edges():
    rng = np.random.default_rng(0)
    tree = SumTree(100_000, top=64)  # 4 levels
    leaves = np.where(rng.random(100_000) < 0.5, 0.0, rng.exponential(size=100_000))
    leaves[-1000:] = 0.0  # zeros after the last positive leaf: where rounding at the top could land
    tree.set(np.arange(100_000), leaves)
    total = tree.total
    edges = np.concatenate([np.linspace(0, total, 5000, endpoint=False), [np.nextafter(total, 0), 0.0]])
    found = tree.find(edges)
    assert np.all(leaves[found] > 0)
    middle = rng.random(5000) * total
    assert np.array_equal(tree.find(middle), brute_find(leaves, middle))


def test_sum_tree_levels():
    assert [len(level) for level in SumTree(1_000_000).sums] == [977, 31_264, 1_000_000]
    assert [len(level) for level in SumTree(10, fanout=3, top=1).sums] == [1, 3, 6, 12]


def test_sum_tree_refuses_negative_values_and_round_trips():
    tree = SumTree(10, fanout=3)
    with pytest.raises(ValueError, match=">= 0"):
        tree.set([1], -1.0)
    tree.set([1, 4, 9], [1.0, 2.0, 3.0])
    copy = SumTree(10, fanout=3)
    copy.load_state_dict(tree.state_dict())
    assert copy.total == 6.0 and copy.min == 1.0 and np.array_equal(copy.find([0.5, 1.5, 5.5]), [1, 4, 9])


# -- prioritized replay ---------------------------------------------------------------------------------------------

def priorities_track_sampleable(buffer) -> None:
    positive = set(np.flatnonzero(buffer.tree.leaves).tolist())
    assert positive == set(buffer.valid_indices().tolist())


@settings(max_examples=60, deadline=None)
@given(capacity=st.integers(3, 30), stack=st.integers(1, 4), n=st.integers(1, 4),
       mean_episode=st.sampled_from([1.0, 1.5, 4.0, 1000.0]), laps=st.floats(0.3, 4.0),
       seed=st.integers(0, 2**32 - 1))
def test_priority_is_positive_exactly_for_sampleable_transitions(capacity, stack, n, mean_episode, laps, seed):
    """New transitions enter once their n-step window is complete; overwritten or reused ones are cleared."""
    rng = np.random.default_rng(seed)
    frames = PrioritizedFrameReplayBuffer(capacity, frame_shape=FRAME, stack=stack, n_step=min(n, capacity))
    vectors = PrioritizedReplayBuffer(capacity, (3,), n_step=min(n, capacity))
    steps = max(1, int(laps * capacity))
    for transition, _ in stream(rng, steps, stack, mean_episode):
        frames.add(*transition)
        priorities_track_sampleable(frames)
        if frames.sampleable and rng.random() < 0.3:
            batch = frames.sample(min(4, frames.sampleable), beta=0.5)
            frames.update_priorities(batch.indices, rng.normal(size=len(batch.indices)))
            priorities_track_sampleable(frames)
    for transition in vector_stream(rng, steps, mean_episode):
        vectors.add(*transition)
        priorities_track_sampleable(vectors)
    frames.end_episode()
    priorities_track_sampleable(frames)


def filled(capacity: int = 50, alpha: float = 0.6, weights: str = "batch-max"):
    buffer = PrioritizedReplayBuffer(capacity, (3,), alpha=alpha, weights=weights, seed=7)
    for transition in vector_stream(np.random.default_rng(0), capacity, 1000.0):
        buffer.add(*transition)
    return buffer


def test_new_transitions_get_the_largest_priority_seen():
    buffer = filled(10)
    assert np.all(buffer.tree.leaves == 1.0)  # before any update: 1
    buffer.update_priorities(np.arange(10), np.arange(10.0))
    assert buffer.max_priority == pytest.approx((9.0 + 1e-6) ** 0.6)
    buffer.add(np.zeros(3), np.ones(3), 0, 0.0, False, False)  # overwrites slot 0
    assert buffer.tree.leaves[0] == pytest.approx((9.0 + 1e-6) ** 0.6)


def test_sampling_frequencies_follow_the_priorities():
    """200k draws from 50 transitions with known priorities. Chi-square over the 50 cells: 49 degrees of freedom,
    mean 49 and std 10 if the sampler is right; the test allows 100 (a false alarm about once in 10^5)."""
    buffer = filled(50)
    errors = np.random.default_rng(1).exponential(size=50)
    buffer.update_priorities(np.arange(50), errors)
    expected = (errors + 1e-6) ** 0.6
    expected /= expected.sum()
    counts = np.zeros(50)
    for _ in range(4000):
        np.add.at(counts, buffer.sample(50, beta=0.4).indices, 1)
    chi2 = ((counts - 200_000 * expected) ** 2 / (200_000 * expected)).sum()
    assert chi2 < 100, chi2


@pytest.mark.parametrize("weights", ["batch-max", "buffer-min"])
def test_weights_follow_the_formula(weights):
    buffer = filled(50, weights=weights)
    errors = np.random.default_rng(2).exponential(size=50)
    buffer.update_priorities(np.arange(50), errors)
    batch = buffer.sample(40, beta=0.7)
    p = (errors + 1e-6) ** 0.6
    probability = p / p.sum()
    smallest = probability[batch.indices].min() if weights == "batch-max" else probability.min()
    expected = (50 * probability[batch.indices]) ** -0.7 / (50 * smallest) ** -0.7
    np.testing.assert_allclose(batch.weights.numpy(), expected, rtol=1e-5)
    assert batch.weights.max() <= 1.0 + 1e-6
    uniform = filled(50, alpha=0.0)  # alpha 0: uniform sampling, all weights 1
    uniform.update_priorities(np.arange(50), errors)
    np.testing.assert_allclose(uniform.sample(32, beta=1.0).weights.numpy(), 1.0, rtol=1e-6)


@pytest.mark.parametrize("weights, expected", [
    ("buffer-min", [2 ** -0.5, 0.5, 8 ** -0.5]),  # (p_i / p_min)^-beta, p_min = 1 is the buffer's, not in the batch
    ("batch-max", [1.0, 2 ** -0.5, 0.5]),  # (p_i / 2)^-beta: the batch's rarest transition gets weight 1
])
def test_weights_by_hand(monkeypatch, weights, expected):
    buffer = PrioritizedReplayBuffer(4, (3,), alpha=0.5, eps=1e-12, weights=weights, seed=7)
    for transition in vector_stream(np.random.default_rng(0), 4, 1000.0):
        buffer.add(*transition)
    buffer.update_priorities(np.arange(4), np.array([1.0, 4.0, 16.0, 64.0]))  # priorities 1, 2, 4, 8
    monkeypatch.setattr(buffer.tree, "stratified", lambda n, rng: np.array([1, 2, 3]))  # this draw, by hand
    np.testing.assert_allclose(buffer.sample(3, beta=0.5).weights.numpy(), expected, rtol=1e-6)


def test_batch_max_weights_are_dopamines():
    """alpha = beta = 0.5 and batch-max: Dopamine's 1 / sqrt(P(i) + 1e-10), divided by the batch's largest."""
    buffer = PrioritizedReplayBuffer(200, (3,), alpha=0.5, weights="batch-max", seed=3)
    for transition in vector_stream(np.random.default_rng(0), 200, 1000.0):
        buffer.add(*transition)
    buffer.update_priorities(np.arange(200), np.random.default_rng(4).exponential(size=200) ** 3)
    for _ in range(20):
        batch = buffer.sample(32, beta=0.5)
        probs = buffer.tree.leaves[batch.indices] / buffer.tree.leaves.sum()
        dopamine = 1.0 / np.sqrt(probs + 1e-10)
        np.testing.assert_allclose(batch.weights.numpy(), dopamine / dopamine.max(), rtol=1e-4)
    with pytest.raises(ValueError, match="weights must be one of batch-max, buffer-min"):
        PrioritizedReplayBuffer(8, (3,), weights="batch")


def test_a_non_finite_td_error_keeps_the_old_priority():
    """A diverging update must reach the run's divergence check (one line), not stop in the sum tree."""
    buffer = filled(10)
    buffer.update_priorities(np.arange(10), np.ones(10))
    before = buffer.tree.leaves.copy()
    buffer.update_priorities(np.array([2, 3, 4]), np.array([np.nan, np.inf, 3.0]))
    expected = before.copy()
    expected[4] = (3.0 + 1e-6) ** 0.6
    np.testing.assert_allclose(buffer.tree.leaves, expected)
    assert buffer.max_priority == expected[4]


def test_stratified_sampling_covers_the_segments():
    buffer = filled(50, alpha=0.0)
    indices = buffer.sample(50, beta=0.4).indices  # equal priorities, one draw per segment: every slot once
    assert sorted(indices.tolist()) == list(range(50))


def test_update_skips_slots_that_cannot_be_sampled_now():
    """A slot reused since the batch was drawn holds a transition still waiting for its window: no priority."""
    buffer = PrioritizedReplayBuffer(4, (3,), n_step=2)
    for transition in vector_stream(np.random.default_rng(0), 6, 1000.0):
        buffer.add(*transition)
    stale = buffer.sample(3, beta=0.4).indices
    buffer.add(np.zeros(3), np.ones(3), 0, 0.0, False, False)  # reuses the oldest slot; pending (n = 2)
    reused = (buffer.cursor - 1) % 4
    buffer.update_priorities(np.append(stale, reused), np.full(4, 5.0))
    assert buffer.tree.leaves[reused] == 0.0
    priorities_track_sampleable(buffer)
    with pytest.raises(ValueError, match="beta"):
        buffer.sample(2, beta=1.5)


def test_prioritized_state_round_trips_through_a_weights_only_checkpoint(tmp_path):
    rng = np.random.default_rng(3)
    buffer = PrioritizedFrameReplayBuffer(40, frame_shape=FRAME, stack=4, n_step=3, seed=5)
    for transition, _ in stream(rng, 100, 4, mean_episode=8.0):
        buffer.add(*transition)
    buffer.update_priorities(buffer.valid_indices(), rng.normal(size=buffer.sampleable))
    save_checkpoint(tmp_path / "b.pt", {"buffer": buffer.state_dict()})
    copy = PrioritizedFrameReplayBuffer(40, frame_shape=FRAME, stack=4, n_step=3)
    copy.load_state_dict(load_checkpoint(tmp_path / "b.pt")["buffer"])
    a, b = buffer.sample(16, beta=0.5), copy.sample(16, beta=0.5)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(np.asarray(x), np.asarray(y))
    assert copy.max_priority == buffer.max_priority and np.array_equal(copy.tree.leaves, buffer.tree.leaves)
    with pytest.raises(ValueError, match="no priorities"):
        copy.load_state_dict(FrameReplayBuffer(40, frame_shape=FRAME, stack=4).state_dict())


def test_bytes_per_atari_transition_with_priorities():
    buffer = PrioritizedFrameReplayBuffer(1_000_000)  # np.zeros does not touch the pages: cheap even at 1M
    assert buffer.nbytes / 1_000_000 < 7_300
