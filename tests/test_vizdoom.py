"""ViZDoom on the real engine: our wrappers' shapes, the action set, the timeout flags, training and resume."""

from __future__ import annotations

import gymnasium as gym
import imageio.v2 as imageio
import numpy as np
import pytest

from dqn_core.checkpoint import load_checkpoint
from dqn_core.envs import family_for
from dqn_core.envs.common import wrapper_chain
from dqn_core.envs.vizdoom import ButtonActions, DoomScreen, list_vizdoom_env_ids, make_vizdoom_env
from dqn_core.errors import UsageError
from tests.helpers import ATARI_TINY, needs, run, run_in_process

pytestmark = [pytest.mark.slow, needs("vizdoom")]


def play(env, actions, seed=0, limit=2000):
    """Steps until the first episode end; returns (steps, last step's terminated, truncated, info, obs)."""
    env.reset(seed=seed)
    for i in range(limit):
        obs, _, terminated, truncated, info = env.step(actions(i))
        if terminated or truncated:
            return i + 1, terminated, truncated, info, obs
    raise AssertionError("no episode end")


def test_ids_and_pipeline_shapes():
    assert {"VizdoomBasic-v1", "VizdoomDefendCenter-v1", "VizdoomHealthGathering-v1",
            "VizdoomMyWayHome-v1"} <= set(list_vizdoom_env_ids())
    env = make_vizdoom_env("VizdoomBasic-v1", seed=0)
    assert env.observation_space == gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4, 84, 84) and obs.dtype == np.uint8 and obs.std() > 0
    assert all(np.array_equal(obs[0], obs[k]) for k in range(1, 4))  # the first frame repeated, not zeros
    next_obs, *_ = env.step(0)
    assert np.array_equal(next_obs[:3], obs[1:])  # oldest first: the stack moved by one frame
    small = make_vizdoom_env("VizdoomBasic-v1", frame_stack=1, screen_size=(30, 45))
    assert small.reset(seed=0)[0].shape == (1, 30, 45)  # the size ViZDoom's own PyTorch example uses
    env.close()
    small.close()


def test_action_set_is_chosen_buttons_not_all_combinations():
    env = make_vizdoom_env("VizdoomBasic-v1")
    layer = next(w for w in wrapper_chain(env) if isinstance(w, ButtonActions))
    assert env.action_space == gym.spaces.Discrete(3) and layer.meanings == ["MOVE_LEFT", "MOVE_RIGHT", "ATTACK"]
    env.close()
    env = make_vizdoom_env("VizdoomBasic-v1", actions=["ATTACK", "MOVE_LEFT+ATTACK", "NOOP"])
    layer = next(w for w in wrapper_chain(env) if isinstance(w, ButtonActions))
    assert env.action_space == gym.spaces.Discrete(3)
    assert layer.action(0).tolist() == [0, 0, 1] and layer.action(1).tolist() == [1, 0, 1]
    assert layer.action(2).tolist() == [0, 0, 0]
    env.close()
    with pytest.raises(UsageError, match="unknown button 'ATTAK'.*did you mean ATTACK.*MOVE_LEFT, MOVE_RIGHT, ATTACK"):
        make_vizdoom_env("VizdoomBasic-v1", actions=["ATTAK"])
    with pytest.raises(UsageError, match="did you mean VizdoomBasic-v1"):
        make_vizdoom_env("VizdoomBasik-v1")


def test_timeout_is_a_truncation_and_keeps_the_last_screen():
    family_for("VizdoomBasic-v1", pixels=True).register()  # the family registers the engine's ids (run alone too)
    raw = gym.make("VizdoomBasic-v1", frame_skip=4, max_buttons_pressed=0, screen_resolution="RES_160X120")
    steps, terminated, truncated, _, obs = play(raw, lambda i: np.array([i % 2, 1 - i % 2, 0], dtype=np.int8))
    assert (steps, terminated, truncated) == (75, True, True)  # the engine sets both at its 300-tic timeout
    assert obs["screen"].max() == 0  # and has no screen left to show
    raw.close()
    env = make_vizdoom_env("VizdoomBasic-v1")  # the same moves, never shooting: the monster lives to the timeout
    steps, terminated, truncated, info, obs = play(env, lambda i: i % 2)
    assert (steps, terminated, truncated, info["timeout"]) == (75, False, True, True)
    assert obs[-1].std() > 0  # the last real view, for the bootstrap, not a black frame
    assert info["episode"]["l"] == 75
    env.close()


def test_a_real_end_still_terminates():
    env = make_vizdoom_env("VizdoomBasic-v1", seed=0)
    rng = np.random.default_rng(0)
    ends = []
    for seed in range(8):  # random play kills the monster in some episodes before the timeout
        ends.append(play(env, lambda i: int(rng.integers(3)), seed=seed)[1:4])
    assert (True, False) in {(t, tr) for t, tr, _ in ends}
    assert all(info["timeout"] == truncated and not (terminated and truncated) for terminated, truncated, info in ends)
    env.close()


def test_screen_wrapper_grayscale_and_size():
    env = make_vizdoom_env("VizdoomBasic-v1", frame_stack=0, screen_size=(60, 80))
    screen = next(w for w in wrapper_chain(env) if isinstance(w, DoomScreen))
    obs, _ = env.reset(seed=3)
    assert obs.shape == (60, 80) and obs.dtype == np.uint8
    assert np.array_equal(obs, screen.last)
    env.close()


def test_missing_engine_is_one_line_naming_the_extra(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_vizdoom(name, *args, **kwargs):
        if name.startswith("vizdoom"):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_vizdoom)
    with pytest.raises(UsageError, match=r'pip install -e "\.\[vizdoom\]"'):
        list_vizdoom_env_ids()


@pytest.mark.parametrize("with_buffer", [True, False], ids=["saved-buffer", "no-buffer"])
def test_train_then_resume_both_ways(tmp_path, capsys, with_buffer):
    run_in_process("algos/dqn_vizdoom.py", *ATARI_TINY, "--device", "cpu", "--save-buffer",
                   "--output-dir", str(tmp_path), "--run-name", "a")
    checkpoint = tmp_path / "a" / "checkpoints" / "dqn_vizdoom_120_steps.pt"
    saved = load_checkpoint(checkpoint)
    assert saved["parts"]["env"] is None  # the engine cannot be captured
    if not with_buffer:
        saved["parts"]["buffer"] = None
        from dqn_core.checkpoint import save_checkpoint

        checkpoint = tmp_path / "no_buffer.pt"
        save_checkpoint(checkpoint, saved)
    capsys.readouterr()
    run_in_process("algos/dqn_vizdoom.py", "--resume", str(checkpoint), "--output-dir", str(tmp_path),
                   "--run-name", "b")
    out = capsys.readouterr().out
    if with_buffer:
        assert "replay buffer restored (120 transitions); this env cannot be restored, a new episode starts" in out
    else:
        assert "at step 120: the checkpoint holds no replay buffer" in out
    assert "eval over 1 episodes" in out
    model = load_checkpoint(tmp_path / "b" / "final_model.pt")
    assert model["step"] == 240 and model["args"]["frame_skip"] == 4
    if with_buffer:  # the model plays its own scenario, with its own action set, into a GIF
        run_in_process("scripts/render.py", "--model", str(tmp_path / "b" / "final_model.pt"),
                       "--output", str(tmp_path / "doom.gif"), "--max-steps", "20")
        frames = imageio.mimread(tmp_path / "doom.gif")
        assert len(frames) >= 2 and frames[0].shape[0] * 4 == frames[0].shape[1] * 3  # the 4:3 game screen


def test_frames_too_small_for_the_nature_cnn_are_one_line():
    done = run("algos/dqn_vizdoom.py", "--screen-size", "30", "45")
    assert done.returncode == 2 and done.stderr.strip().count("\n") == 0
    assert "--screen-size needs a height and a width, each in [36, 1024]" in done.stderr


def test_drqn_on_one_frame_trains_resumes_and_renders(tmp_path, capsys):
    tiny = [*ATARI_TINY, "--batch-size", "4", "--sequence-length", "4", "--burn-in", "2", "--lstm-size", "16"]
    run_in_process("algos/drqn_vizdoom.py", *tiny, "--device", "cpu", "--save-buffer", "--output-dir", str(tmp_path),
                   "--run-name", "a")
    checkpoint = tmp_path / "a" / "checkpoints" / "drqn_vizdoom_120_steps.pt"
    saved = load_checkpoint(checkpoint)
    assert saved["network"]["kind"] == "recurrent" and saved["network"]["obs_shape"] == [1, 84, 84]
    assert set(saved["parts"]["lstm_state"]) == {"h", "c"}  # the LSTM state while acting is a checkpoint part
    capsys.readouterr()
    run_in_process("algos/drqn_vizdoom.py", "--resume", str(checkpoint), "--output-dir", str(tmp_path),
                   "--run-name", "b")
    assert "replay buffer restored (120 transitions); this env cannot be restored" in capsys.readouterr().out
    run_in_process("scripts/render.py", "--model", str(tmp_path / "b" / "final_model.pt"),
                   "--output", str(tmp_path / "drqn.gif"), "--max-steps", "10")
    assert len(imageio.mimread(tmp_path / "drqn.gif")) >= 2
