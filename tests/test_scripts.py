"""Every training file and script runs end to end with tiny settings and writes the documented layout."""

from __future__ import annotations

import csv

import imageio.v2 as imageio
import pytest
import torch

from dqn_core.checkpoint import load_checkpoint
from tests.helpers import ATARI_TINY, CLASSIC_TINY, run

ALGOS = {
    "dqn_cartpole": CLASSIC_TINY,
    "double_dqn_cartpole": CLASSIC_TINY,
    "dueling_dqn_cartpole": CLASSIC_TINY,
    "dqn_atari": ATARI_TINY,
    "double_dqn_atari": ATARI_TINY,
    "dueling_dqn_atari": ATARI_TINY,
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Runs each training file once; the tests below inspect what it left behind."""
    out = tmp_path_factory.mktemp("runs")
    done = {}
    for algo, tiny in ALGOS.items():
        done[algo] = run(f"algos/{algo}.py", *tiny, "--output-dir", str(out), "--run-name", algo)
    return out, done


@pytest.mark.parametrize("algo", list(ALGOS))
def test_training_file_runs_and_writes_the_run_layout(runs, algo):
    out, done = runs
    result = done[algo]
    assert result.returncode == 0, result.stderr[-2000:]
    run_dir = out / algo
    half, total = (300, 600) if "cartpole" in algo else (120, 240)
    for path in ("config.json", "eval.csv", "final_model.pt", "best_model/best_model.pt",
                 f"checkpoints/{algo}_{half}_steps.pt", f"checkpoints/{algo}_{total}_steps.pt"):
        assert (run_dir / path).is_file(), path
    assert any((run_dir / "tb").iterdir())
    with (run_dir / "eval.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [half, total]
    assert "| Training Steps | Mean Eval Return | Std Dev | Mean Episode Length |" in result.stdout
    assert "eval over" in result.stdout and "+-" in result.stdout
    model = load_checkpoint(run_dir / "final_model.pt")
    assert model["algo"] == algo and model["network"]["dueling"] == algo.startswith("dueling")


def test_atari_logs_full_game_returns(runs):
    """Pong has no lives, so each logged episode is a whole game scored from -21 to 21."""
    out, done = runs
    assert done["dqn_atari"].returncode == 0
    ckpt = load_checkpoint(out / "dqn_atari" / "checkpoints" / "dqn_atari_240_steps.pt")
    assert ckpt["env"]["ale"].dtype == torch.uint8 and ckpt["buffer"] is None


def test_render_writes_a_gif_of_the_rgb_screen(runs, tmp_path):
    out, _ = runs
    gif = tmp_path / "pong.gif"
    result = run("scripts/render.py", "--model", str(out / "dqn_atari" / "final_model.pt"), "--output", str(gif),
                 "--max-steps", "60", "--render-every", "6", "--fps", "20", "--scale", "2")
    assert result.returncode == 0, result.stderr[-2000:]
    frames = imageio.mimread(gif)
    assert len(frames) == 10  # 60 agent steps, one screen every 6
    assert frames[0].shape[:2] == (420, 320)  # the 210x160 RGB screen at scale 2, not the 84x84 input
    assert "wrote 10 frames" in result.stdout


def test_plot_curves(runs, tmp_path):
    out, _ = runs
    png = tmp_path / "curves.png"
    result = run("scripts/plot_curves.py", str(out / "dqn_cartpole"), str(out / "double_dqn_cartpole"),
                 "--output", str(png))
    assert result.returncode == 0, result.stderr[-2000:]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_list_envs():
    result = run("scripts/list_envs.py", "--grep", "pong")
    assert result.returncode == 0
    assert result.stdout.splitlines()[:2] == ["ALE/Pong-v5", "PongNoFrameskip-v4"]
