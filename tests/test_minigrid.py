"""MiniGrid's Memory task for the DQN and DRQN files: the view, how episodes end, exact resume, the recurrent
memory in evaluation and in the scripts."""

from __future__ import annotations

import builtins
import json

import imageio.v2 as imageio
import numpy as np
import pytest
import torch

from dqn_core.checkpoint import load_checkpoint, save_checkpoint
from dqn_core.env_state import env_state, restorable, restore_env_state
from dqn_core.envs.minigrid import make_minigrid_env
from dqn_core.errors import UsageError
from dqn_core.evaluation import Policy, evaluate
from dqn_core.experiment import env_for_model, load_model
from dqn_core.networks import RecurrentQNetwork
from dqn_core.replay.sequences import SequenceReplayBuffer
from tests.helpers import needs, run_in_process

pytestmark = [pytest.mark.slow, needs("minigrid")]

ENV = "MiniGrid-MemoryS7-v0"


def test_the_view_actions_stack_and_success_flag():
    env = make_minigrid_env(ENV, seed=0)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (147,) and obs.dtype == np.uint8 and env.action_space.n == 3
    assert make_minigrid_env(ENV, frame_stack=4).observation_space.shape == (4, 147)
    assert make_minigrid_env(ENV, n_actions=7).action_space.n == 7
    rng = np.random.default_rng(0)
    ends = []
    for _ in range(30):
        env.reset()
        while True:
            _, reward, terminated, truncated, info = env.step(int(rng.integers(3)))
            if terminated or truncated:
                e = info["episode"]
                ends.append((reward > 0, terminated, e["success"], e["failure"], e["timeout"]))
                break
    for won, terminated, success, failure, timeout in ends:
        assert (success, failure, timeout) == (float(won), float(terminated and not won), float(not terminated))
    assert {e[2] for e in ends} == {0.0, 1.0}  # random play both finds and misses the object
    assert {e[3] for e in ends} == {0.0, 1.0} and {e[4] for e in ends} == {0.0, 1.0}  # and runs out of steps


def test_a_smaller_view_hides_the_cue_that_the_default_view_shows():
    small, default = make_minigrid_env("MiniGrid-MemoryS9-v0", seed=0, view_size=3), make_minigrid_env(
        "MiniGrid-MemoryS9-v0", seed=0)
    obs_small, _ = small.reset(seed=4)
    obs_default, _ = default.reset(seed=4)
    assert obs_small.shape == (27,) and obs_default.shape == (147,)
    # the same start: the 3x3 view is the 7x7 one's bottom-centre block (the agent stands in the bottom row's middle)
    assert np.array_equal(obs_small.reshape(3, 3, 3), obs_default.reshape(7, 7, 3)[2:5, 4:7])
    with pytest.raises(UsageError, match="--view-size must be odd and at least 3"):
        make_minigrid_env(ENV, view_size=4)


def test_the_one_hot_view_is_each_cell_code_as_a_one_hot_block():
    plain = make_minigrid_env("MiniGrid-MemoryS9-v0", seed=0, view_size=3)
    one_hot = make_minigrid_env("MiniGrid-MemoryS9-v0", seed=0, view_size=3, one_hot=True)
    assert one_hot.observation_space.shape == (180,) and one_hot.observation_space.high.max() == 1
    rng = np.random.default_rng(0)
    for episode in range(5):
        a, _ = plain.reset(seed=episode)
        b, _ = one_hot.reset(seed=episode)
        for _ in range(60):  # random play shows walls, floor, both objects and unseen cells
            naive = np.concatenate([np.concatenate([np.eye(11)[cell[0]], np.eye(6)[cell[1]], np.eye(3)[cell[2]]])
                                    for cell in a.reshape(9, 3)])
            assert b.dtype == np.uint8 and np.array_equal(b, naive)
            action = int(rng.integers(3))
            a, _, terminated, truncated, _ = plain.step(action)
            b, _, _, _, _ = one_hot.step(action)
            if terminated or truncated:
                break


def test_bad_ids_and_a_missing_package_are_one_line(monkeypatch):
    with pytest.raises(UsageError, match="MiniGrid-\\* ids"):
        make_minigrid_env("CartPole-v1")
    with pytest.raises(UsageError, match="--n-actions must be in \\[1, 7\\]"):
        make_minigrid_env(ENV, n_actions=9)
    real_import = builtins.__import__

    def no_minigrid(name, *args, **kwargs):
        if name == "minigrid" or name.startswith("minigrid."):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_minigrid)
    with pytest.raises(UsageError, match=r'pip install -e "\.\[minigrid\]"'):
        make_minigrid_env(ENV)


def test_an_episode_is_captured_and_restored_exactly():
    env = make_minigrid_env(ENV, seed=0, frame_stack=2)
    assert restorable(env)
    env.reset(seed=3)
    for action in [2, 2, 0, 2]:
        env.step(action)
    state = env_state(env)
    actions = [1, 2, 2, 0, 2, 2, 1, 2] * 4
    first = [(o.tobytes(), r, te, tr) for o, r, te, tr, _ in (env.step(a) for a in actions)]
    restore_env_state(env, state)
    again = [(o.tobytes(), r, te, tr) for o, r, te, tr, _ in (env.step(a) for a in actions)]
    assert again == first


def test_evaluation_carries_a_recurrent_memory_through_each_episode():
    torch.manual_seed(0)
    net = RecurrentQNetwork(3, (147,), hidden=(16,), lstm_size=8)
    calls = []
    real_step = net.step

    def recorded(obs, state=None):
        q, out = real_step(obs, state)
        calls.append((state, out))
        return q, out

    net.step = recorded
    env = make_minigrid_env(ENV, seed=0)
    result = evaluate(env, net, episodes=2, device=torch.device("cpu"), max_steps=15, seed=5)
    starts = np.cumsum([0, *[min(length, 15) for length in result.lengths]])[:-1]  # each episode's first call
    assert len(calls) == sum(min(length, 15) for length in result.lengths)
    for i, (state_in, _) in enumerate(calls):
        if i in starts:  # a new episode starts with an empty memory
            assert not state_in[0].any() and not state_in[1].any()
        else:  # and otherwise goes on from the previous step's state
            assert state_in[0] is calls[i - 1][1][0] and state_in[1] is calls[i - 1][1][1]
    assert Policy(net, torch.device("cpu")).recurrent


TINY = ["--total-timesteps", "400", "--learning-starts", "100", "--buffer-size", "300", "--batch-size", "8",
        "--target-network-frequency", "50", "--eval-freq", "200", "--eval-episodes", "2", "--eval-max-steps", "300",
        "--checkpoint-freq", "200", "--device", "cpu"]
DRQN = ["--sequence-length", "4", "--burn-in", "2", "--lstm-size", "8", "--hidden", "16"]
FILES = {"dqn_minigrid": ("dqn_minigrid", ["--frame-stack", "2"]), "drqn_minigrid": ("drqn_minigrid", DRQN),
         "drqn_minigrid-stored-state": ("drqn_minigrid", [*DRQN, "--stored-state"]),
         "drqn_minigrid-n-step": ("drqn_minigrid", [*DRQN, "--n-step", "3"]),
         "drqn_minigrid-one-hot-forget-bias-chunks": ("drqn_minigrid", [*DRQN, "--one-hot", "--forget-bias", "1",
                                                                    "--episode-chunks"])}


@pytest.mark.parametrize("with_buffer", [True, False], ids=["saved-buffer", "no-buffer"])
@pytest.mark.parametrize("variant", list(FILES))
def test_train_then_resume_both_ways(tmp_path, capsys, variant, with_buffer):
    algo, flags = FILES[variant]
    run_in_process(f"algos/{algo}.py", *TINY, *flags, "--save-buffer", "--output-dir", str(tmp_path),
                   "--run-name", "a")
    checkpoint = tmp_path / "a" / "checkpoints" / f"{algo}_200_steps.pt"
    if not with_buffer:
        saved = load_checkpoint(checkpoint)
        saved["parts"]["buffer"] = None
        checkpoint = tmp_path / "no_buffer.pt"
        save_checkpoint(checkpoint, saved)
    capsys.readouterr()
    run_in_process(f"algos/{algo}.py", "--resume", str(checkpoint), "--output-dir", str(tmp_path), "--run-name", "b")
    out = capsys.readouterr().out
    resumed = load_checkpoint(tmp_path / "b" / "final_model.pt")
    if with_buffer:  # exact: the same weights and evaluations as the run that was never interrupted
        assert "env restored mid-episode" in out
        uninterrupted = load_checkpoint(tmp_path / "a" / "final_model.pt")
        assert all(torch.equal(resumed["q_network"][k], uninterrupted["q_network"][k]) for k in resumed["q_network"])
        assert (tmp_path / "b" / "eval.csv").read_text() == (tmp_path / "a" / "eval.csv").read_text()
        assert "success" in (tmp_path / "a" / "eval_extras.csv").read_text()
    else:
        assert "at step 200: the checkpoint holds no replay buffer" in out
    if algo == "drqn_minigrid" and with_buffer:  # the scripts play a recurrent model with its memory
        run_in_process("scripts/render.py", "--model", str(tmp_path / "b" / "final_model.pt"),
                       "--output", str(tmp_path / "memory.gif"), "--max-steps", "10")
        assert len(imageio.mimread(tmp_path / "memory.gif")) >= 2
        run_in_process("scripts/q_values.py", "--model", str(tmp_path / "b" / "final_model.pt"),
                       "--output", str(tmp_path / "q.png"), "--max-steps", "10")
        assert (tmp_path / "q.png").is_file()
        run_in_process("scripts/evaluate.py", "--model", str(tmp_path / "b" / "final_model.pt"), "--episodes", "3",
                       "--max-steps", "300", "--seed", "7", "--output", str(tmp_path / "eval.json"))
        report = json.loads((tmp_path / "eval.json").read_text())
        model, saved = load_model(tmp_path / "b" / "final_model.pt")
        direct = evaluate(env_for_model(tmp_path / "b" / "final_model.pt", saved, seed=7), model, 3,
                          torch.device("cpu"), max_steps=300, seed=7)
        assert report["returns"] == direct.returns and report["lengths"] == direct.lengths
        assert report["mean_extras"] == pytest.approx(direct.mean_extras)
        for extras in report["extras"]:  # MiniGrid's own limit (245 steps) ends each episode first: it says how
            assert set(extras) == {"success", "failure", "timeout"} and sum(extras.values()) == 1


def test_the_stored_state_is_the_state_acting_held_before_each_view(tmp_path):
    """--stored-state: before learning starts the network is fixed, so the LSTM run over each stored episode from
    zeros must give, before each view, exactly the state the loop stored with that step (zeros at the start)."""
    # the checkpoint at step 100 is written before the first update (at step 100, --learning-starts)
    run_in_process("algos/drqn_minigrid.py", *TINY, *DRQN, "--stored-state", "--save-buffer", "--total-timesteps",
                   "120", "--checkpoint-freq", "100", "--output-dir", str(tmp_path), "--run-name", "a")
    saved = load_checkpoint(tmp_path / "a" / "checkpoints" / "drqn_minigrid_100_steps.pt")
    net = RecurrentQNetwork(3, (147,), hidden=(16,), lstm_size=8)
    net.load_state_dict(saved["parts"]["q_network"])
    rb = SequenceReplayBuffer(300, (147,), np.uint8, length=4, burn_in=2, state_size=8)
    rb.load_state_dict(saved["parts"]["buffer"])
    slots = rb.last_indices()
    assert len(slots) == 100 and rb.t_in_episode[slots[0]] == 0
    state, checked = None, 0
    with torch.no_grad():
        for slot in slots:  # all stored steps in stream order (the ring has not wrapped)
            if rb.t_in_episode[slot] == 0:
                state = net.initial_state(1)
            np.testing.assert_allclose(rb.h[slot], state[0][0].numpy(), atol=1e-6)
            np.testing.assert_allclose(rb.c[slot], state[1][0].numpy(), atol=1e-6)
            checked += int(state[0].abs().sum() > 0)
            _, state = net.step(torch.from_numpy(rb.obs[slot]).unsqueeze(0), state)
    assert checked > 50  # most steps are mid-episode, with a state that is not zero
