"""MinAtar on the real games: observations, actions, seeding, truncation, exact capture and restore, rendering, the
one-line errors, and dqn_minatar.py and rainbow_minatar.py trained, resumed both ways and played back by the scripts."""

from __future__ import annotations

import builtins

import gymnasium as gym
import imageio.v2 as imageio
import numpy as np
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from dqn_core.checkpoint import load_checkpoint, save_checkpoint
from dqn_core.env_state import env_state, restorable, restore_env_state
from dqn_core.envs import family_for
from dqn_core.envs.minatar import CELL, GAMES, PALETTE, make_minatar_env
from dqn_core.errors import UsageError
from dqn_core.experiment import _numpy  # tensors back to numpy, as the harness restores a checkpoint part
from tests.helpers import needs, run_in_process

pytestmark = needs("minatar")

CHANNELS = {"Asterix": 4, "Breakout": 4, "Freeway": 7, "Seaquest": 10, "SpaceInvaders": 6}
MINIMAL = {"Asterix": 5, "Breakout": 3, "Freeway": 3, "Seaquest": 6, "SpaceInvaders": 4}


def play(env: gym.Env, actions: list[int]) -> list[tuple[bytes, float, bool, bool]]:
    """Each step's observation, reward and flags; a finished episode is reset, as a training loop does."""
    out = []
    for action in actions:
        obs, reward, terminated, truncated, _ = env.step(action)
        out.append((obs.tobytes(), reward, terminated, truncated))
        if terminated or truncated:
            out.append((env.reset()[0].tobytes(), 0.0, False, False))
    return out


@pytest.mark.parametrize("game", list(GAMES))
def test_observations_are_the_games_channels_first_and_actions_are_full_or_minimal(game):
    env = make_minatar_env(f"MinAtar/{game}-v0", seed=0, frame_stack=2)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (2, CHANNELS[game], 10, 10) and obs.dtype == np.uint8 and set(np.unique(obs)) <= {0, 1}
    assert np.array_equal(obs[-1], env.unwrapped._game.state().transpose(2, 0, 1))
    assert env.action_space.n == 6 and make_minatar_env(f"MinAtar/{game}-v1").action_space.n == MINIMAL[game]
    assert family_for(f"MinAtar/{game}-v0", pixels=False).name == "minatar"


@pytest.mark.parametrize("game", list(GAMES))
def test_the_same_seed_plays_the_same_game_and_another_seed_does_not(game):
    actions = list(np.random.default_rng(1).integers(6, size=400))
    runs = []
    for seed in (3, 3, 4):
        env = make_minatar_env(f"MinAtar/{game}-v0")
        env.reset(seed=seed)
        runs.append(play(env, actions))
    assert runs[0] == runs[1] and runs[0] != runs[2]


def test_episodes_are_truncated_at_the_step_cap_and_counted():
    env = make_minatar_env("MinAtar/Freeway-v0", seed=0, max_episode_steps=7)
    env.reset(seed=0)
    flags = [env.step(0)[2:] for _ in range(7)]
    terminated, truncated, info = flags[-1][0], flags[-1][1], flags[-1][2]
    assert not any(t or u for t, u, _ in flags[:-1]) and truncated and not terminated
    assert info["episode"] == {"r": 0.0, "l": 7}


@pytest.mark.parametrize("game", list(GAMES))
def test_an_episode_is_captured_and_restored_exactly_through_a_checkpoint(game, tmp_path):
    rng = np.random.default_rng(7)
    env = make_minatar_env(f"MinAtar/{game}-v0", frame_stack=2)
    assert restorable(env)
    env.reset(seed=5)
    play(env, list(rng.integers(6, size=150)))
    save_checkpoint(tmp_path / "env.pt", {"env": env_state(env)})
    actions = list(rng.integers(6, size=600))  # sticky actions and the game's spawns draw from the restored state
    first = play(env, actions)
    fresh = make_minatar_env(f"MinAtar/{game}-v0", frame_stack=2)
    fresh.reset(seed=99)
    state = load_checkpoint(tmp_path / "env.pt")["env"]  # weights_only: plain values and tensors only
    restore_env_state(fresh, _numpy(state))
    assert play(fresh, actions) == first


def test_render_colours_each_channel_on_black():
    env = make_minatar_env("MinAtar/Breakout-v0", seed=0, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    image = env.render()
    assert image.shape == (10 * CELL, 10 * CELL, 3) and image.dtype == np.uint8
    cells = image[::CELL, ::CELL]
    frame = obs[-1]
    for y in range(10):
        for x in range(10):
            on = np.flatnonzero(frame[:, y, x])
            expected = PALETTE[on[-1]] if len(on) else np.zeros(3, np.uint8)  # the last channel drawn wins
            assert np.array_equal(cells[y, x], expected)


def test_bad_ids_and_a_missing_package_are_one_line(monkeypatch):
    with pytest.raises(UsageError, match="the MinAtar files play MinAtar/Asterix-v0"):
        make_minatar_env("MinAtar/Pong-v0")
    real_import = builtins.__import__

    def no_minatar(name, *args, **kwargs):
        if name == "minatar" or name.startswith("minatar."):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_minatar)
    with pytest.raises(UsageError, match=r'pip install -e "\.\[minatar\]"'):
        make_minatar_env("MinAtar/Breakout-v0")


TINY = ["--total-timesteps", "400", "--learning-starts", "100", "--buffer-size", "300", "--batch-size", "8",
        "--target-network-frequency", "50", "--eval-freq", "200", "--eval-episodes", "2", "--eval-max-steps", "300",
        "--checkpoint-freq", "200", "--device", "cpu", "--env-id", "MinAtar/SpaceInvaders-v0"]


FILES = {"dqn_minatar": ["--frame-stack", "2"], "rainbow_minatar": ["--n-step", "2", "--hidden-units", "16"]}


def epsilons(run_dir) -> dict[int, float]:
    events = EventAccumulator(str(run_dir / "tb"))
    events.Reload()
    return {e.step: e.value for e in events.Scalars("charts/epsilon")}


@pytest.mark.slow
@pytest.mark.parametrize("with_buffer", [True, False], ids=["saved-buffer", "no-buffer"])
@pytest.mark.parametrize("algo", list(FILES))
def test_train_then_resume_both_ways_and_play_back(tmp_path, capsys, algo, with_buffer):
    run_in_process(f"algos/{algo}.py", *TINY, *FILES[algo], "--save-buffer", "--output-dir", str(tmp_path),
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
    if with_buffer:  # exact: the same weights and evaluations as the run that was never interrupted
        assert "env restored mid-episode" in out
        resumed, uninterrupted = (load_checkpoint(tmp_path / name / "final_model.pt") for name in "ba")
        assert all(torch.equal(resumed["q_network"][k], uninterrupted["q_network"][k]) for k in resumed["q_network"])
        assert (tmp_path / "b" / "eval.csv").read_text() == (tmp_path / "a" / "eval.csv").read_text()
        return
    assert "at step 200: the checkpoint holds no replay buffer" in out
    # the buffer refills, but exploration goes on where it stopped: the same epsilon at each step as run a's
    assert epsilons(tmp_path / "b") == pytest.approx({s: e for s, e in epsilons(tmp_path / "a").items() if s > 200})
    model = str(tmp_path / "b" / "final_model.pt")
    run_in_process("scripts/render.py", "--model", model, "--output", str(tmp_path / "game.gif"), "--max-steps", "40",
                   "--render-every", "1")
    assert len(imageio.mimread(tmp_path / "game.gif")) >= 2
    run_in_process("scripts/q_values.py", "--model", model, "--output", str(tmp_path / "q.png"), "--max-steps", "10")
    assert (tmp_path / "q.png").is_file()
