"""Sequence replay and the recurrent Q-network (DRQN): the buffer against a naive replay of the stream.

The naive reference keeps the whole stream as episodes of (obs id, next obs id, action, reward,
terminated), and the ring as the last ``capacity`` observations written (an episode writes its first
observation, then one per step). Each observation carries a unique id in its bytes, so a sampled
window can be traced back to the stream.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dqn_core.checkpoint import load_checkpoint, save_checkpoint
from dqn_core.networks import HiddenState, RecurrentQNetwork, build_q_network
from dqn_core.replay.sequences import SequenceReplayBuffer


def encode(w: int) -> np.ndarray:
    return np.array([w & 255, (w >> 8) & 255, (w >> 16) & 255], dtype=np.uint8)


def decode(obs: np.ndarray) -> int:
    return int(obs[0]) + (int(obs[1]) << 8) + (int(obs[2]) << 16)


class NaiveStream:
    """The stream as written, and which of it a ring of ``capacity`` observations still holds."""

    def __init__(self, capacity: int):
        self.capacity = capacity
        self.written = 0  # observations written so far; ids are 1, 2, ...
        self.steps: list[dict] = []  # every step: ids, episode, index in episode, action, reward, terminated
        self.new_episode = True
        self.episode = -1

    def next_id(self) -> int:
        self.written += 1
        return self.written

    def stored(self, obs_id: int) -> bool:
        return obs_id > self.written - self.capacity


def play(rng: np.random.Generator, buffer: SequenceReplayBuffer, naive: NaiveStream, n: int, mean_episode: float):
    obs_id = None
    for _ in range(n):
        if naive.new_episode:
            obs_id = naive.next_id()
            naive.episode += 1
            k = 0
        else:
            k = naive.steps[-1]["k"] + 1
        next_id = naive.next_id()
        action, reward = int(rng.integers(4)), float(rng.normal())
        end = rng.random() < 1 / mean_episode
        terminated = bool(end and rng.random() < 0.5)
        truncated = bool(end and not terminated)
        state = (np.full(buffer.state_size, obs_id, np.float32), np.full(buffer.state_size, -obs_id, np.float32))
        buffer.add(encode(obs_id), encode(next_id), action, reward, terminated, truncated, state=state)
        naive.steps.append({"obs": obs_id, "next": next_id, "episode": naive.episode, "k": k, "action": action,
                            "reward": reward, "terminated": terminated})
        naive.new_episode = end
        if not end and rng.random() < 0.02:  # a resumed run that could not restore its env cuts the episode
            buffer.end_episode()
            naive.new_episode = True
        obs_id = next_id


def naive_window(naive: NaiveStream, last: dict, length: int, burn_in: int, gamma: float) -> dict:
    window = burn_in + length
    by_obs = {s["obs"]: s for s in naive.steps}
    real = [last]
    while len(real) < window:
        prev = by_obs.get(real[0]["obs"] - 1)
        if prev is None or prev["episode"] != last["episode"] or not naive.stored(prev["obs"]):
            break
        real.insert(0, prev)
    pad = window - len(real)
    obs = np.zeros((window + 1, 3), dtype=np.uint8)
    for i, step in enumerate(real):
        obs[pad + i] = encode(step["obs"])
    obs[window] = encode(last["next"])
    zeros = [0] * pad
    return {"obs": obs,
            "actions": np.array(zeros + [s["action"] for s in real]),
            "rewards": np.array(zeros + [s["reward"] for s in real], dtype=np.float32),
            "discounts": np.array(zeros + [0.0 if s["terminated"] else gamma for s in real], dtype=np.float32),
            "mask": np.array([float(p >= pad and p >= burn_in) for p in range(window)], dtype=np.float32),
            "resets": np.array([float(p == pad) for p in range(window + 1)], dtype=np.float32),
            "first_id": real[0]["obs"]}


def check(buffer: SequenceReplayBuffer, naive: NaiveStream) -> None:
    stored = [s for s in naive.steps if naive.stored(s["obs"])]
    last = buffer.last_indices()
    assert len(buffer) == len(stored) == len(last)
    assert [decode(buffer.obs[slot]) for slot in last] == [s["obs"] for s in stored]  # oldest first
    batch = buffer.get(last)
    by_obs = {s["obs"]: s for s in stored}
    for row in range(len(last)):
        step = by_obs[decode(batch.obs[row, buffer.window - 1].numpy())]
        expected = naive_window(naive, step, buffer.length, buffer.burn_in, buffer.gamma)
        first_id = expected.pop("first_id")
        for name, value in expected.items():
            np.testing.assert_array_equal(getattr(batch, name)[row].numpy(), value, err_msg=name)
        if buffer.state_size:  # the state acting held before the window's first real observation (its id here)
            h, c = (x[row].numpy() for x in batch.start_state)
            assert (h == first_id).all() and (c == -first_id).all()
        else:
            assert batch.start_state is None


@settings(max_examples=40, deadline=None)
@given(capacity=st.integers(2, 60), length=st.integers(1, 8), burn_in=st.integers(0, 5),
       mean_episode=st.floats(1.0, 30.0), laps=st.floats(0.2, 4.0), seed=st.integers(0, 2**31),
       state_size=st.sampled_from([0, 3]))
def test_windows_match_a_naive_replay_of_the_stream(capacity, length, burn_in, mean_episode, laps, seed, state_size):
    rng = np.random.default_rng(seed)
    buffer = SequenceReplayBuffer(capacity, (3,), length=length, burn_in=burn_in, gamma=0.9, seed=seed,
                                  state_size=state_size)
    naive = NaiveStream(capacity)
    play(rng, buffer, naive, max(1, int(laps * capacity)), mean_episode)
    check(buffer, naive)


@settings(max_examples=40, deadline=None)
@given(capacity=st.integers(2, 60), length=st.integers(1, 8), burn_in=st.integers(0, 5),
       mean_episode=st.floats(1.0, 30.0), laps=st.floats(0.2, 4.0), seed=st.integers(0, 2**31))
def test_chunks_are_drawn_uniformly_and_train_exactly_their_steps(capacity, length, burn_in, mean_episode, laps,
                                                                   seed):
    """chunks=True against the naive stream: each episode cut into chunks of ``length`` steps from its start; a
    drawn window is the naive window ending at its chunk's last stored step, trained only on the chunk; every
    chunk whose first step is stored is drawn, about equally often."""
    capacity = max(capacity, length + 1)
    rng = np.random.default_rng(seed)
    buffer = SequenceReplayBuffer(capacity, (3,), length=length, burn_in=burn_in, gamma=0.9, seed=seed, chunks=True)
    naive = NaiveStream(capacity)
    play(rng, buffer, naive, max(1, int(laps * capacity)), mean_episode)
    stored = [s for s in naive.steps if naive.stored(s["obs"])]
    chunks: dict[tuple[int, int], list[dict]] = {}
    for step in stored:
        chunks.setdefault((step["episode"], step["k"] // length), []).append(step)
    chunks = {key: steps for key, steps in chunks.items() if steps[0]["k"] % length == 0}  # its first step stored
    by_obs = {s["obs"]: s for s in stored}
    windows = {}  # chunk -> the naive window ending at its last stored step, trained only on the chunk's steps
    for key, steps in chunks.items():
        expected = naive_window(naive, steps[-1], length, burn_in, 0.9)
        expected.pop("first_id")
        ks = np.array([by_obs[i]["k"] if i in by_obs else -1 for i in map(decode, expected["obs"][:-1])])
        expected["mask"] = expected["mask"] * (ks >= steps[0]["k"])
        assert expected["mask"].sum() == len(steps)  # the chunk's steps, each once
        windows[key] = expected
    draws = 200 * len(chunks)
    batch = buffer.sample(draws)
    ids = batch.obs[:, :, 0].numpy().astype(np.int64) + (batch.obs[:, :, 1].numpy().astype(np.int64) << 8) + (
        batch.obs[:, :, 2].numpy().astype(np.int64) << 16)  # decode() of every observation of every row
    drawn = []
    for row in range(draws):
        last = by_obs[int(ids[row, buffer.window - 1])]
        key = (last["episode"], last["k"] // length)
        assert key in chunks and last is chunks[key][-1]
        drawn.append(key)
    for name in windows[drawn[0]]:  # every row, at once: the window of the chunk its last step belongs to
        np.testing.assert_array_equal(getattr(batch, name).numpy(), np.stack([windows[key][name] for key in drawn]),
                                      err_msg=name)
    seen = Counter(drawn)
    assert set(seen) == set(chunks)
    assert max(seen.values()) < 2.5 * min(seen.values())  # uniform over chunks: 200 expected each


def test_a_window_by_hand():
    """Episode A: 3 steps, terminated; episode B: 2 steps so far. Length 2, burn-in 1, capacity 10."""
    buffer = SequenceReplayBuffer(10, (3,), length=2, burn_in=1, gamma=0.5)
    ids = iter(range(1, 100))
    a = [next(ids) for _ in range(4)]  # o0..o3 of episode A
    for k in range(3):
        buffer.add(encode(a[k]), encode(a[k + 1]), k, 10.0 + k, terminated=k == 2, truncated=False)
    b = [next(ids) for _ in range(3)]
    for k in range(2):
        buffer.add(encode(b[k]), encode(b[k + 1]), 5, 1.0, False, False)
    assert len(buffer) == 5 and buffer.nbytes < 10 * (3 + 8 + 4 + 1 + 1 + 8) + 1
    last_a = buffer.last_indices()[2]  # A's last step
    w = buffer.get(np.array([last_a]))
    assert [decode(o) for o in w.obs[0].numpy()] == [a[0], a[1], a[2], a[3]]  # burn-in o0, trained o1 o2, next o3
    assert w.actions[0].tolist() == [0, 1, 2] and w.rewards[0].tolist() == [10.0, 11.0, 12.0]
    assert w.discounts[0].tolist() == [0.5, 0.5, 0.0] and w.mask[0].tolist() == [0.0, 1.0, 1.0]
    assert w.resets[0].tolist() == [1.0, 0.0, 0.0, 0.0]
    first_b = buffer.last_indices()[3]  # B's first step: two padding positions before it
    w = buffer.get(np.array([first_b]))
    assert [decode(o) for o in w.obs[0].numpy()] == [0, 0, b[0], b[1]]
    assert w.mask[0].tolist() == [0.0, 0.0, 1.0] and w.resets[0].tolist() == [0.0, 0.0, 1.0, 0.0]


def test_sampling_covers_stored_steps_and_state_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    buffer = SequenceReplayBuffer(50, (3,), length=4, burn_in=2, seed=3, state_size=2)
    naive = NaiveStream(50)
    play(rng, buffer, naive, 120, 8.0)
    batch = buffer.sample(500)
    assert set(batch.last.tolist()) == set(buffer.last_indices().tolist())
    save_checkpoint(tmp_path / "b.pt", {"buffer": buffer.state_dict()})
    again = SequenceReplayBuffer(50, (3,), length=4, burn_in=2, seed=99, state_size=2)
    again.load_state_dict(load_checkpoint(tmp_path / "b.pt")["buffer"])
    a, b = buffer.sample(16), again.sample(16)
    assert all(torch.equal(x, y) for x, y in zip(a[:6], b[:6], strict=True))  # obs ... resets
    assert np.array_equal(a.last, b.last) and all(map(torch.equal, a.start_state, b.start_state))
    with pytest.raises(ValueError, match="capacity"):
        SequenceReplayBuffer(40, (3,), state_size=2).load_state_dict(buffer.state_dict())
    with pytest.raises(ValueError, match="lacks h, c"):  # a buffer without stored state cannot take it for one
        SequenceReplayBuffer(50, (3,), state_size=2).load_state_dict(SequenceReplayBuffer(50, (3,)).state_dict())
    with pytest.raises(ValueError, match=r"pass add\(\.\.\., state=\(h, c\)\)"):
        buffer.add(encode(1), encode(2), 0, 0.0, False, False)


# -- the recurrent Q-network ------------------------------------------------------------------------------------

@pytest.mark.parametrize("encoder, shape", [("mlp", (147,)), ("nature_cnn", (1, 36, 36))])
def test_sequence_equals_step_by_step_and_resets_zero_the_state(encoder, shape):
    torch.manual_seed(0)
    net = RecurrentQNetwork(3, shape, encoder=encoder, hidden=(16,), lstm_size=8)
    obs = torch.randint(0, 255, (2, 5, *shape), dtype=torch.uint8)
    resets = torch.zeros(2, 5)
    resets[1, 3] = 1.0  # the second sequence starts an episode at step 3
    q, (h, c) = net.sequence(obs, resets=resets)
    assert q.shape == (2, 5, 3) and h.shape == (2, 8)
    state = net.initial_state(2)
    for t in range(5):
        if t == 3:
            state = (state[0] * torch.tensor([[1.0], [0.0]]), state[1] * torch.tensor([[1.0], [0.0]]))
        q_t, state = net.step(obs[:, t], state)
        torch.testing.assert_close(q_t, q[:, t])
    # after the reset, the second sequence's Q-values are those of a fresh start at step 3
    fresh, _ = net.sequence(obs[1:, 3:])
    torch.testing.assert_close(fresh[0], q[1, 3:])
    assert build_q_network(net.config).config == net.config


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_sequence_equals_a_python_loop_over_an_lstm_cell_with_random_resets(data):
    """The network's LSTM over runs between resets against the naive loop: one ``nn.LSTMCell`` step at a time with
    the same weights, setting a sequence's state to zeros (or to its stored state, ``reset_to``) before each step
    where it resets; from a given state or zeros."""
    batch, steps = data.draw(st.integers(1, 4)), data.draw(st.integers(1, 12))
    torch.manual_seed(data.draw(st.integers(0, 1000)))
    net = RecurrentQNetwork(3, (5,), hidden=(6,), lstm_size=4)
    cell = torch.nn.LSTMCell(6, 4)
    cell.load_state_dict({name: getattr(net.lstm, f"{name}_l0") for name in ("weight_ih", "weight_hh", "bias_ih",
                                                                            "bias_hh")})
    obs = torch.randn(batch, steps, 5)
    resets = torch.tensor(data.draw(st.lists(st.lists(st.booleans(), min_size=steps, max_size=steps),
                                             min_size=batch, max_size=batch)), dtype=torch.float32)
    given, stored = data.draw(st.booleans()), data.draw(st.booleans())
    state = (torch.randn(batch, 4), torch.randn(batch, 4)) if given else None
    reset_to = (torch.randn(batch, 4), torch.randn(batch, 4)) if stored else None
    with torch.no_grad():
        q, (h, c) = net.sequence(obs, state, resets=resets, reset_to=reset_to)
        ref_h, ref_c = state if given else (torch.zeros(batch, 4), torch.zeros(batch, 4))
        to_h, to_c = reset_to if stored else (torch.zeros(batch, 4), torch.zeros(batch, 4))
        ref_q = []
        for t in range(steps):
            for b in range(batch):  # a reset puts the sequence's state to its row of reset_to (zeros without it)
                if resets[b, t]:
                    ref_h, ref_c = ref_h.clone(), ref_c.clone()
                    ref_h[b], ref_c[b] = to_h[b], to_c[b]
            ref_h, ref_c = cell(net.encoder(obs[:, t]), (ref_h, ref_c))
            ref_q.append(net.head(ref_h))
    torch.testing.assert_close(q, torch.stack(ref_q, dim=1))
    torch.testing.assert_close((h, c), (ref_h, ref_c))


def test_the_forget_bias_raises_only_the_forget_gate_and_the_cell_keeps_more():
    torch.manual_seed(0)
    plain = RecurrentQNetwork(3, (5,), hidden=(6,), lstm_size=4)
    torch.manual_seed(0)
    biased = RecurrentQNetwork(3, (5,), hidden=(6,), lstm_size=4, forget_bias=1.0)
    for name, value in plain.state_dict().items():  # the same draw of every weight, but for 1.0 on forget gates
        expected = value.clone()
        if name == "lstm.bias_ih_l0":
            expected[4:8] += 1.0  # torch's gate order: input, forget, cell, output
        torch.testing.assert_close(biased.state_dict()[name], expected)
    # one observation, then zeros: the cell state of the biased network decays more slowly
    obs = torch.zeros(64, 10, 5)
    obs[:, 0] = torch.randn(64, 5) * 3
    kept = {}
    with torch.no_grad():
        for label, net in (("plain", plain), ("biased", biased)):
            baseline = net.sequence(torch.zeros(64, 10, 5))[1][1]  # what the cell holds without the observation
            kept[label] = (net.sequence(obs)[1][1] - baseline).abs().mean().item()
    assert kept["biased"] > 2 * kept["plain"]


def test_a_model_file_from_the_lstm_cell_network_still_loads():
    """Earlier versions stored the LSTM as an ``nn.LSTMCell`` (``lstm.weight_ih``, ...): the same weights, renamed."""
    net = RecurrentQNetwork(3, (5,), hidden=(6,), lstm_size=4)
    old = {name.replace("_l0", ""): value for name, value in net.state_dict().items()}
    assert "lstm.weight_ih" in old
    loaded = RecurrentQNetwork(3, (5,), hidden=(6,), lstm_size=4)
    loaded.load_state_dict(old)
    assert all(torch.equal(value, loaded.state_dict()[name]) for name, value in net.state_dict().items())


def test_hidden_state_is_a_checkpoint_part(tmp_path):
    net = RecurrentQNetwork(3, (4,), hidden=(8,), lstm_size=5)
    lstm_state = HiddenState(net)
    _, lstm_state.value = net.step(torch.ones(1, 4), lstm_state.value)
    save_checkpoint(tmp_path / "m.pt", {"lstm_state": lstm_state.state_dict()})
    other = HiddenState(net)
    other.load_state_dict(load_checkpoint(tmp_path / "m.pt")["lstm_state"])
    assert torch.equal(other.value[0], lstm_state.value[0]) and torch.equal(other.value[1], lstm_state.value[1])
    other.reset()
    assert not other.value[0].any()


# -- a learning check: remembering a cue ------------------------------------------------------------------------

class CueMaze:
    """A T-maze in time: the first observation shows a cue (left or right), then DELAY blank ones, then the
    decision point, where action 0 (left) or 1 (right) ends the episode with reward 1 if it matches the cue."""

    DELAY = 4

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def reset(self) -> np.ndarray:
        self.cue, self.t = int(self.rng.integers(2)), 0
        return np.eye(3, dtype=np.float32)[self.cue]

    def step(self, action: int) -> tuple[np.ndarray, float, bool]:
        self.t += 1
        if self.t <= self.DELAY:
            obs = np.zeros(3, dtype=np.float32) if self.t < self.DELAY else np.eye(3, dtype=np.float32)[2]
            return obs, 0.0, False
        return np.zeros(3, dtype=np.float32), float(action == self.cue), True


def train_on_the_cue_maze(memory: bool, steps: int = 2000, seed: int = 0) -> float:
    """DRQN's update (as in algos/drqn_minigrid.py, burn-in 2) on the maze; without ``memory`` every step resets
    the state, the same network then being memoryless. Returns the greedy success rate over 200 episodes."""
    import copy

    from dqn_core.td import dqn_loss, td_target

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    env, b = CueMaze(rng), 2
    net = RecurrentQNetwork(2, (3,), hidden=(16,), lstm_size=16)
    target_net = copy.deepcopy(net).requires_grad_(False)
    optimizer = torch.optim.Adam(net.parameters(), lr=3e-3)
    rb = SequenceReplayBuffer(5000, (3,), np.float32, length=6, burn_in=b, gamma=0.9, seed=seed)

    def act(obs, state, epsilon):
        with torch.no_grad():
            q, state = net.step(torch.from_numpy(obs).unsqueeze(0), state if memory else None)
        return (int(rng.integers(2)) if rng.random() < epsilon else int(q.argmax())), state

    obs, state = env.reset(), None
    for step in range(steps):
        action, state = act(obs, state, max(0.05, 1 - step / 1500))
        next_obs, reward, done = env.step(action)
        rb.add(obs, next_obs, action, reward, done, False)
        obs = next_obs
        if done:
            obs, state = env.reset(), None
        if step >= 200:
            data = rb.sample(16)
            resets = data.resets if memory else torch.ones_like(data.resets)
            with torch.no_grad():
                next_q = target_net.sequence(data.obs, resets=resets)[0][:, b + 1:]
                target = td_target(data.rewards[:, b:].flatten(), data.discounts[:, b:].flatten(), next_q.flatten(0, 1))
                _, burned = net.sequence(data.obs[:, :b], resets=resets[:, :b])
            q = net.sequence(data.obs[:, b:-1], burned, resets=resets[:, b:-1])[0]
            q_sa = q.gather(2, data.actions[:, b:].unsqueeze(2)).squeeze(2).flatten()
            mask = data.mask[:, b:].flatten()
            loss = dqn_loss(q_sa, target, "huber", weights=mask / mask.mean())
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            if step % 100 == 0:
                target_net.load_state_dict(net.state_dict())
    wins = 0
    for _ in range(200):
        obs, state, done = env.reset(), None, False
        while not done:
            action, state = act(obs, state, 0.0)
            obs, reward, done = env.step(action)
        wins += reward
    return wins / 200


@pytest.mark.slow
def test_the_recurrent_update_learns_to_remember_a_cue():
    """The same network and update with its memory on solves the maze; with the state reset every step it cannot
    do better than a guess at the decision point."""
    assert train_on_the_cue_maze(memory=True) >= 0.95
    assert train_on_the_cue_maze(memory=False, steps=1000) <= 0.65  # no amount of training helps it
