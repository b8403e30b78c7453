"""Learning checks (the slow tier): the training files learn, not just run."""

from __future__ import annotations

import csv

import pytest

from tests.helpers import run

pytestmark = pytest.mark.slow


def last_eval(run_dir) -> dict[str, float]:
    with (run_dir / "eval.csv").open() as f:
        return {k: float(v) for k, v in list(csv.DictReader(f))[-1].items()}


def test_dqn_solves_cartpole_with_the_quick_start_command(tmp_path):
    """The README's quick start, unchanged (500k steps, CleanRL's settings): greedy play at the end reaches 475, the
    score gymnasium calls solved for CartPole-v1."""
    done = run("algos/dqn_cartpole.py", "--output-dir", str(tmp_path), "--run-name", "q", timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    final = last_eval(tmp_path / "q")
    assert final["step"] == 500_000 and final["episodes"] == 10
    assert final["mean_return"] >= 475, final


def test_rainbow_learns_cartpole_well_above_random_play_in_40k_steps(tmp_path):
    """Rainbow's whole loop (noisy dueling C51, n-step, prioritized replay) on a short budget: greedy play after
    40k steps lasts 75 steps or more, against 22.2 for random play over 1,000 episodes (seeds 1, 2, 3 scored 132.0,
    142.6 and 128.1 with the batch-max importance weights on the 2-vCPU AVX-512 AMD EPYC of 2026-12-25; 318.2,
    136.6 and 129.1 with the buffer-wide ones)."""
    done = run("algos/rainbow_cartpole.py", "--total-timesteps", "40000", "--eval-freq", "0", "--eval-episodes", "10",
               "--checkpoint-freq", "0", "--seed", "1", "--output-dir", str(tmp_path), "--run-name", "r", timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert last_eval(tmp_path / "r")["mean_return"] >= 75  # margin for other CPUs' float results
