"""Exact resume, kill -9 recovery, full-game evaluation, safe checkpoint writes, divergence stop."""

from __future__ import annotations

import copy
import csv
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from dqn_core.atari import make_atari_env
from dqn_core.buffers import ReplayBuffer
from dqn_core.checkpoint import load_checkpoint, save_checkpoint
from dqn_core.envs import make_classic_env
from dqn_core.errors import CheckpointError, TrainingDiverged
from dqn_core.evaluation import episode_stats, evaluate
from dqn_core.experiment import Experiment
from dqn_core.networks import NatureCNN, QNetwork
from tests.helpers import ROOT, run

CARTPOLE = ["--total-timesteps", "2000", "--learning-starts", "500", "--buffer-size", "1000", "--batch-size", "32",
            "--train-frequency", "2", "--target-network-frequency", "100", "--eval-freq", "1000",
            "--eval-episodes", "2", "--checkpoint-freq", "1000", "--torch-deterministic", "--device", "cpu"]


def weights(path):
    return load_checkpoint(path)["q_network"]


def test_cartpole_half_plus_resume_equals_uninterrupted_bit_for_bit(tmp_path):
    whole = run("algos/dqn_cartpole.py", *CARTPOLE, "--save-buffer", "--output-dir", str(tmp_path), "--run-name", "a")
    assert whole.returncode == 0, whole.stderr[-2000:]
    half = tmp_path / "a" / "checkpoints" / "dqn_cartpole_1000_steps.pt"
    resumed = run("algos/dqn_cartpole.py", "--resume", str(half), "--run-name", "b")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "resumed from" in resumed.stdout and "at step 1000" in resumed.stdout
    a, b = weights(tmp_path / "a" / "final_model.pt"), weights(tmp_path / "b" / "final_model.pt")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert (tmp_path / "a" / "eval.csv").read_text() == (tmp_path / "b" / "eval.csv").read_text()


def test_resume_without_saved_buffer_refills_then_trains(tmp_path):
    first = run("algos/dqn_cartpole.py", *CARTPOLE, "--total-timesteps", "3000", "--output-dir", str(tmp_path),
                "--run-name", "a")
    assert first.returncode == 0, first.stderr[-2000:]
    ckpt = load_checkpoint(tmp_path / "a" / "checkpoints" / "dqn_cartpole_1000_steps.pt")
    assert ckpt["buffer"] is None
    half = tmp_path / "a" / "checkpoints" / "dqn_cartpole_1000_steps.pt"
    resumed = run("algos/dqn_cartpole.py", "--resume", str(half), "--run-name", "b")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    b = weights(tmp_path / "b" / "final_model.pt")
    at_resume = ckpt["q_network"]
    assert not all(torch.equal(b[k], at_resume[k]) for k in b)  # it trained again after the refill


def test_atari_resume_restores_buffer_and_weights(tmp_path):
    args = ["--total-timesteps", "400", "--learning-starts", "100", "--buffer-size", "300", "--batch-size", "8",
            "--eval-freq", "0", "--eval-episodes", "1", "--eval-max-steps", "20", "--checkpoint-freq", "200",
            "--save-buffer", "--device", "cpu"]
    whole = run("algos/dqn_atari.py", *args, "--output-dir", str(tmp_path), "--run-name", "a")
    assert whole.returncode == 0, whole.stderr[-2000:]
    half = tmp_path / "a" / "checkpoints" / "dqn_atari_200_steps.pt"
    # Resumed with nothing left to do, the run saves exactly what it loaded as its final model.
    at_once = run("algos/dqn_atari.py", "--resume", str(half), "--total-timesteps", "200", "--run-name", "b")
    assert at_once.returncode == 0, at_once.stderr[-2000:]
    saved = load_checkpoint(half)
    loaded = weights(tmp_path / "b" / "final_model.pt")
    assert all(torch.equal(loaded[k], saved["q_network"][k]) for k in loaded)
    # Resumed to the end, the buffer (every frame, action, reward, flag) matches the uninterrupted run's.
    rest = run("algos/dqn_atari.py", "--resume", str(half), "--run-name", "c")
    assert rest.returncode == 0, rest.stderr[-2000:]
    a = load_checkpoint(tmp_path / "a" / "checkpoints" / "dqn_atari_400_steps.pt")["buffer"]
    c = load_checkpoint(tmp_path / "c" / "checkpoints" / "dqn_atari_400_steps.pt")["buffer"]
    for key, value in a.items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(value, c[key]), key
        elif key != "rng":
            assert value == c[key], key
    # An env state from differently built wrappers (an older layer order) stops the resume in one line.
    saved["env"]["wrappers"][5], saved["env"]["wrappers"][6] = saved["env"]["wrappers"][6], saved["env"]["wrappers"][5]
    save_checkpoint(tmp_path / "old.pt", saved)
    old = run("algos/dqn_atari.py", "--resume", str(tmp_path / "old.pt"), "--run-name", "d")
    assert old.returncode == 2
    assert old.stderr.strip().splitlines() == [f"error: {tmp_path / 'old.pt'} holds the env state of differently "
                                               "built wrappers (an older dqn version?); resume it with the version "
                                               "that wrote it"]
    assert not (tmp_path / "d").exists()


def test_kill_9_then_resume_loses_at_most_one_checkpoint_interval(tmp_path):
    args = [*CARTPOLE, "--total-timesteps", "40000", "--eval-freq", "0", "--checkpoint-freq", "2000",
            "--output-dir", str(tmp_path), "--run-name", "k"]
    env = dict(os.environ, PYTHONPATH=str(ROOT), DQN_PROGRESS_SECONDS="0.1")
    proc = subprocess.Popen([sys.executable, "algos/dqn_cartpole.py", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    checkpoints = tmp_path / "k" / "checkpoints"
    deadline = time.time() + 180
    while time.time() < deadline and len(list(checkpoints.glob("*_steps.pt"))) < 2:
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    out, _ = proc.communicate()
    reached = max(int(line.split("/")[0].split()[-1]) for line in out.splitlines() if line.startswith("step"))
    latest = max(checkpoints.glob("*_steps.pt"), key=lambda p: int(p.stem.split("_")[-2]))
    latest_step = int(latest.stem.split("_")[-2])
    assert reached - latest_step <= 2000 + 100  # + one progress interval of slack in what was printed
    assert not list(checkpoints.glob(".*.tmp"))  # no half-written file took a checkpoint's name
    resumed = run("algos/dqn_cartpole.py", "--resume", str(latest), "--total-timesteps", str(latest_step + 2000))
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert (tmp_path / "k" / "final_model.pt").is_file()
    with (tmp_path / "k" / "eval.csv").open() as f:
        steps = [int(r["step"]) for r in csv.DictReader(f)]
    assert steps == [latest_step + 2000]


def test_eval_plays_full_games_through_life_losses():
    env = make_atari_env("BreakoutNoFrameskip-v4", seed=0)
    stats = episode_stats(env)

    resets = []
    base_reset = stats.env.reset

    def counting_reset(**kwargs):
        resets.append(stats.env.unwrapped.ale.lives())
        return base_reset(**kwargs)

    stats.env.reset = counting_reset
    result = evaluate(env, NatureCNN(4), episodes=2, device=torch.device("cpu"), epsilon=1.0, seed=3)
    # One real reset per game (plus the next one's): life losses did not restart the game.
    assert len(resets) == 3
    assert len(result.returns) == 2 and all(length > 0 for length in result.lengths)
    # A game of Breakout lasts through all 5 lives, far longer than one life does.
    assert min(result.lengths) > 5 * 4 * 20


def test_a_failing_write_never_replaces_a_good_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, {"x": np.arange(5)})
    good = path.read_bytes()

    def broken_save(obj, f):
        f.write(b"PK\x03\x04 half a zip")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(CheckpointError, match="ckpt.pt.*No space left"):
        save_checkpoint(path, {"x": np.arange(6)})
    assert path.read_bytes() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.pt"]  # the temp file was removed
    with pytest.raises(CheckpointError, match="cannot write checkpoint in"):
        save_checkpoint(tmp_path / "ckpt.pt" / "sub" / "x.pt", {"x": 1})  # a folder under a file


@dataclass
class _Args:
    env_id: str = "CartPole-v1"
    exp_name: str = "t"
    seed: int = 0
    output_dir: str = ""
    run_name: str | None = "r"
    learning_starts: int = 200
    buffer_size: int = 1000
    total_timesteps: int = 1000
    eval_freq: int = 0
    eval_episodes: int = 1
    eval_epsilon: float = 0.0
    eval_max_steps: int = 10
    checkpoint_freq: int = 0
    save_buffer: bool = False
    resume: str | None = None


def test_non_finite_loss_stops_with_a_marked_checkpoint(tmp_path):
    net = QNetwork(4, 2)
    args = _Args(output_dir=str(tmp_path))
    exp = Experiment(args, "dqn_cartpole", net, copy.deepcopy(net), torch.optim.Adam(net.parameters()),
                     ReplayBuffer(10, (4,)), make_classic_env("CartPole-v1"), make_classic_env("CartPole-v1"),
                     np.random.default_rng(0), torch.device("cpu"))
    obs, _ = exp.start()
    exp.after_step(1, obs, 1.0)
    exp.log_train(100, torch.tensor(1.0), torch.tensor([0.5]))  # finite: fine
    with pytest.raises(TrainingDiverged, match="step 200.*learning rate"):
        exp.log_train(200, torch.tensor(float("nan")), torch.tensor([0.5]))
    marked = tmp_path / "r" / "checkpoints" / "dqn_cartpole_200_steps_nonfinite.pt"
    assert load_checkpoint(marked)["nonfinite"] is True
    result = run("algos/dqn_cartpole.py", "--resume", str(marked))
    assert result.returncode == 2 and "non-finite" in result.stderr and "Traceback" not in result.stderr
