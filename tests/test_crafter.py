"""Crafter on the real engine: the adapter's flags and shapes, the score formula by hand, a short run and resume."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from dqn_core.checkpoint import load_checkpoint, save_checkpoint
from dqn_core.envs.crafter import (
    CrafterEnv,
    achievements,
    crafter_score,
    make_crafter_env,
    success_rates,
    summarize,
    training_summary,
)
from tests.helpers import ATARI_TINY, load_benchmark, needs, run, run_in_process

pytestmark = [pytest.mark.slow, needs("crafter")]


def test_shapes_gray_and_color():
    env = make_crafter_env(0)
    obs, _ = env.reset(seed=0)
    assert env.action_space.n == 17 and obs.shape == (4, 64, 64) and obs.dtype == np.uint8
    assert all(np.array_equal(obs[0], obs[k]) for k in range(1, 4))  # the first frame repeated
    color = make_crafter_env(0, color=True)
    obs, _ = color.reset(seed=0)
    assert obs.shape == (4, 3, 64, 64)
    rgb = CrafterEnv(seed=0).reset(seed=0)[0]
    assert np.array_equal(obs[0], rgb.transpose(2, 0, 1))  # channels first, values unchanged
    assert len(achievements()) == 22


def test_step_limit_truncates_and_death_terminates():
    env = CrafterEnv(length=30)
    env.reset(seed=1)
    flags = [env.step(0)[2:4] for _ in range(30)]
    assert flags[:-1] == [(False, False)] * 29 and flags[-1] == (False, True)  # the limit: truncated only
    env = CrafterEnv()
    env.reset(seed=1)
    env._env._player.health = 0  # the engine's own death check then ends the episode on the next step
    _, _, terminated, truncated, info = env.step(0)
    assert (terminated, truncated) == (True, False)
    assert set(info["episode_extras"]) == {f"achievement_{name}" for name in achievements()}


def test_episode_extras_reach_info_episode_and_seeds_repeat_worlds():
    env = make_crafter_env(0, frame_stack=1)
    first, _ = env.reset(seed=7)
    again, _ = make_crafter_env(0, frame_stack=1).reset(seed=7)
    other, _ = env.reset(seed=8)
    assert np.array_equal(first, again) and not np.array_equal(first, other)
    env = make_crafter_env(0, frame_stack=1, length=20)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(20):
        *_, info = env.step(int(rng.integers(17)))
    episode = info["episode"]
    assert episode["l"] == 20 and all(episode[f"achievement_{n}"] in (0.0, 1.0) for n in achievements())


def test_score_formula_by_hand():
    assert crafter_score([0.0] * 22) == 0.0
    assert crafter_score([100.0] * 22) == pytest.approx(100.0)
    assert crafter_score([1.0, 3.0]) == pytest.approx(math.sqrt(2 * 4) - 1)  # exp((ln 2 + ln 4) / 2) - 1
    assert crafter_score([100.0] + [0.0] * 21) == pytest.approx(101 ** (1 / 22) - 1)  # ~0.2335
    with pytest.raises(ValueError, match="percentages"):
        crafter_score([0.5, 120.0])
    means = {"achievement_collect_wood": 0.5, "achievement_wake_up": 1.0, "other": 3.0}
    assert success_rates(means) == {"collect_wood": 50.0, "wake_up": 100.0}
    assert summarize(means) == {"crafter_score": pytest.approx(math.sqrt(51 * 101) - 1)}
    line = training_summary(means, 7)
    assert line == (f"training episodes: 7; Crafter score {math.sqrt(51 * 101) - 1:.2f} %; "
                    "unlocked: collect_wood 50.0 %, wake_up 100.0 %")
    assert training_summary({"other": 1.0}, 3) is None


def test_short_run_reports_achievements_and_resumes(tmp_path, capsys):
    run_in_process("algos/dqn_crafter.py", *ATARI_TINY, "--episode-length", "60", "--eval-max-steps", "100",
                   "--device", "cpu", "--output-dir", str(tmp_path), "--run-name", "a")
    out = capsys.readouterr().out
    assert "Crafter score" in out and "training episodes:" in out
    with (tmp_path / "a" / "eval_extras.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [120, 240]
    assert "crafter_score" in rows[0] and len([k for k in rows[0] if k.startswith("achievement_")]) == 22
    checkpoint = tmp_path / "a" / "checkpoints" / "dqn_crafter_120_steps.pt"
    saved = load_checkpoint(checkpoint)
    assert saved["parts"]["env"] is None and saved["parts"]["buffer"] is None
    assert saved["run"]["extras_episodes"] >= 0 and "extras_history" in saved["run"]
    save_checkpoint(tmp_path / "copy.pt", saved)
    run_in_process("algos/dqn_crafter.py", "--resume", str(tmp_path / "copy.pt"), "--output-dir", str(tmp_path),
                   "--run-name", "b")
    out = capsys.readouterr().out
    assert "the checkpoint holds no replay buffer" in out and "eval over 1 episodes" in out
    with (tmp_path / "b" / "eval_extras.csv").open() as f:
        assert [int(r["step"]) for r in csv.DictReader(f)] == [120, 240]  # the row before the checkpoint kept


def test_rainbow_on_crafter_reports_the_score_and_resumes_with_its_priorities(tmp_path, capsys):
    tiny = ["--total-timesteps", "120", "--learning-starts", "40", "--buffer-size", "200", "--batch-size", "8",
            "--target-network-frequency", "50", "--eval-freq", "60", "--eval-episodes", "1", "--checkpoint-freq", "60",
            "--episode-length", "60", "--eval-max-steps", "100", "--device", "cpu", "--save-buffer"]
    run_in_process("algos/rainbow_crafter.py", *tiny, "--output-dir", str(tmp_path), "--run-name", "a")
    assert "Crafter score" in capsys.readouterr().out
    model = load_checkpoint(tmp_path / "a" / "final_model.pt")
    assert model["network"]["dueling"] and model["network"]["noisy"] and model["network"]["atoms"] == 51
    assert model["network"]["frame_size"] == [64, 64]
    run_in_process("algos/rainbow_crafter.py", "--resume", str(tmp_path / "a" / "checkpoints" /
                                                              "rainbow_crafter_60_steps.pt"),
                   "--output-dir", str(tmp_path), "--run-name", "b")
    out = capsys.readouterr().out
    assert "replay buffer restored (60 transitions); this env cannot be restored" in out
    assert "crafter_score" in (tmp_path / "b" / "eval_extras.csv").read_text()


def test_the_random_play_benchmark_counts_each_ended_episode_once(monkeypatch):
    """benchmarks/crafter_random.py: its rates are the share of ended episodes, its score the formula's."""
    bench = load_benchmark("crafter_random", monkeypatch)
    result = bench.main(bench.Args(steps=600, seed=3))
    assert result["episodes"] >= 1 and sorted(result["success_rates"]) == sorted(achievements())
    share = 100.0 / result["episodes"]  # each rate is a whole number of episodes out of them
    assert all(abs(r / share - round(r / share)) < 0.01 for r in result["success_rates"].values())
    assert result["crafter_score"] == pytest.approx(crafter_score(result["success_rates"]), abs=0.01)


def test_the_table_script_reads_training_and_eval_rates_from_a_checkpoint(tmp_path):
    """docs/crafter_table.py: 4 training episodes, 3 with wood and 1 with a table, and one evaluation."""
    names = achievements()
    totals = {f"achievement_{n}": 0.0 for n in names} | {"achievement_collect_wood": 3.0,
                                                         "achievement_place_table": 1.0}
    evaluation = {"step": 200, **{f"achievement_{n}": 0.0 for n in names}, "achievement_collect_wood": 0.5,
                  "crafter_score": 0.0}
    save_checkpoint(tmp_path / "c.pt", {"step": 250, "run": {"extras_total": totals, "extras_episodes": 4,
                                                             "extras_history": [evaluation]}})
    random = {"episodes": 9, "success_rates": {n: 0.0 for n in names}}
    (tmp_path / "random.json").write_text(json.dumps(random))
    result = run("docs/crafter_table.py", "--checkpoint", str(tmp_path / "c.pt"), "--random",
                 str(tmp_path / "random.json"))
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0] == "| achievement | random play (9 episodes) | training, all 4 episodes to 250 | eval at 200 |"
    assert "| collect wood | 0.0 | 75.0 | 50.0 |" in lines and "| place table | 0.0 | 25.0 | 0.0 |" in lines
    by_hand = math.exp((math.log(76) + math.log(26)) / 22) - 1, math.exp(math.log(51) / 22) - 1
    assert lines[-1] == f"| **Crafter score (%)** | **0.00** | **{by_hand[0]:.2f}** | **{by_hand[1]:.2f}** |"
    save_checkpoint(tmp_path / "model.pt", {"step": 250, "q_network": {}})
    result = run("docs/crafter_table.py", "--checkpoint", str(tmp_path / "model.pt"))
    assert result.returncode != 0 and "holds no episode counts" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    save_checkpoint(tmp_path / "other.pt", {"step": 250, "args": {"env_id": "CartPole-v1"},
                                            "run": {"extras_total": {}, "extras_episodes": 0}})
    result = run("docs/crafter_table.py", "--checkpoint", str(tmp_path / "other.pt"))
    assert result.returncode == 2 and "checkpoint of CartPole-v1, not of a Crafter run" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_the_same_seed_and_actions_play_out_the_same():
    """Crafter picks the creature to despawn by index into a set ordered by memory address; the adapter orders it."""
    def play(seed: int) -> list[np.ndarray]:
        env = CrafterEnv(seed=None)
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(0)
        frames = [obs]
        for _ in range(400):
            obs, _, terminated, truncated, _ = env.step(int(rng.integers(17)))
            frames.append(obs)
            if terminated or truncated:
                frames.append(env.reset()[0])
        return frames

    first, second = play(1), play(1)
    assert len(first) == len(second) and all(np.array_equal(a, b) for a, b in zip(first, second, strict=True))
