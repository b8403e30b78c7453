"""Every training file and script runs end to end with tiny settings and writes the documented layout."""

from __future__ import annotations

import csv
import shutil

import ale_py
import imageio.v2 as imageio
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from dqn_core.checkpoint import load_checkpoint
from tests.helpers import ATARI_TINY, ROOT, TINY, needs, run, run_in_process

pytestmark = pytest.mark.slow

EXTRA = {"dqn_vizdoom": needs("vizdoom"), "dqn_crafter": needs("crafter")}


@pytest.mark.parametrize("algo", [pytest.param(algo, marks=EXTRA.get(algo, ())) for algo in TINY])
def test_training_file_runs_and_writes_the_run_layout(tiny_runs, algo):
    """Each file's tiny run (shared with tests/test_resume.py) leaves the usual run layout behind."""
    result = tiny_runs.result(algo)
    run_dir = tiny_runs.run_dir(algo)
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
    assert model["algo"] == algo and model["network"].get("dueling", False) == algo.startswith(("dueling", "rainbow"))


def test_atari_logs_full_game_returns(tmp_path):
    """Breakout has 5 lives: each logged episode must be a whole game (all lives, raw score), not one life."""
    result = run("algos/dqn_atari.py", *ATARI_TINY, "--env-id", "BreakoutNoFrameskip-v4", "--total-timesteps", "480",
                 "--output-dir", str(tmp_path), "--run-name", "b")
    assert result.returncode == 0, result.stderr[-2000:]
    events = EventAccumulator(str(tmp_path / "b" / "tb"))
    events.Reload()
    lengths = [int(e.value) for e in events.Scalars("charts/episodic_length")]
    returns = [e.value for e in events.Scalars("charts/episodic_return")]
    assert len(lengths) >= 2  # a random game lasts ~150 agent steps
    # The emulator's own frame counter, from the env state the last checkpoint holds: every frame played since
    # the env was made belongs to a logged game or to the game still going. Logging single lives would count
    # frames several times over.
    ale = ale_py.ALEState(load_checkpoint(tmp_path / "b" / "checkpoints" / "dqn_atari_480_steps.pt")
                          ["parts"]["env"]["captured"]["ale"].numpy().tobytes())
    assert sum(lengths) + ale.getEpisodeFrameNumber() == ale.getFrameNumber()
    assert all(r >= 0 and r == int(r) for r in returns)  # raw Breakout scores: whole bricks, never clipped to -1


def test_render_writes_a_gif_of_the_rgb_screen(tiny_runs, tmp_path):
    out = tiny_runs.run_dir("dqn_atari").parent
    gif = tmp_path / "pong.gif"
    result = run("scripts/render.py", "--model", str(out / "dqn_atari" / "final_model.pt"), "--output", str(gif),
                 "--max-steps", "60", "--render-every", "6", "--fps", "20", "--scale", "2")
    assert result.returncode == 0, result.stderr[-2000:]
    frames = imageio.mimread(gif)
    assert len(frames) == 10  # 60 agent steps, one screen every 6
    assert frames[0].shape[:2] == (420, 320)  # the 210x160 RGB screen at scale 2, not the 84x84 input
    assert "wrote 10 frames" in result.stdout


def test_plot_curves(tiny_runs, tmp_path):
    out = tiny_runs.run_dir("dqn_cartpole").parent
    tiny_runs.run_dir("double_dqn_cartpole")
    png = tmp_path / "curves.png"
    result = run("scripts/plot_curves.py", str(out / "dqn_cartpole"), str(out / "double_dqn_cartpole"),
                 "--output", str(png), "--return-range", "0", "500")
    assert result.returncode == 0, result.stderr[-2000:]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_list_envs():
    result = run("scripts/list_envs.py", "--grep", "pong")
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == ["# atari: 2 ids for algos/dqn_atari.py --env-id", "ALE/Pong-v5",
                                          "PongNoFrameskip-v4", "# 2 ids"]


@pytest.mark.parametrize("flags, calls", [((), (400, 400)), (("--exploration-final-eps", "1"), (0, 0)),
                                          (("--exploration-steps", "400"), (300, 390))])
def test_rainbows_epsilon_layer_replaces_that_share_of_greedy_actions(tmp_path, monkeypatch, flags, calls):
    """rainbow_cartpole.py acts greedily on its noisy net after learning starts (step 200 of 600); the optional
    epsilon-greedy layer takes over a falling share of those steps: ~1/4 of steps 200-400 when it falls to 0 by 400."""
    import dqn_core.evaluation

    counted = []
    real = dqn_core.evaluation.greedy_action
    monkeypatch.setattr(dqn_core.evaluation, "greedy_action", lambda *a: counted.append(1) or real(*a))
    run_in_process("algos/rainbow_cartpole.py", *TINY["rainbow_cartpole"], *flags, "--output-dir", str(tmp_path),
                   "--run-name", "r")
    assert calls[0] <= len(counted) <= calls[1]


@needs("rliable", "matplotlib")
def test_aggregate_normalizes_by_human_and_random_and_aggregates_across_envs(tmp_path):
    """Hand-computed: A's scores (random 0, human 10) and B's (random 100, human 200) become human-normalized
    scores; the IQM over all six is the mean of the middle four, the optimality gap the mean shortfall below 1."""
    import json

    finals = {"GameA-v0": {1: 5.0, 2: 10.0, 3: 0.0}, "GameB-v0": {1: 150.0, 2: 100.0, 3: 300.0}}
    for env_id, by_seed in finals.items():
        for seed, final in by_seed.items():
            folder = tmp_path / "runs" / f"{env_id}__{seed}"
            folder.mkdir(parents=True)
            (folder / "config.json").write_text(json.dumps({"exp_name": "g", "env_id": env_id, "seed": seed,
                                                            "total_timesteps": 100}))
            (folder / "eval.csv").write_text(f"step,mean_return,std_return,mean_length,episodes\n100,{final},0,5,10\n")
            if seed != 2:  # a run copied without its model is finished when it evaluated at total_timesteps
                (folder / "final_model.pt").write_bytes(b"")
    cut = tmp_path / "runs" / "GameA-v0__4"  # and one that stopped before them is left out
    cut.mkdir()
    (cut / "config.json").write_text(json.dumps({"exp_name": "g", "env_id": "GameA-v0", "seed": 4,
                                                 "total_timesteps": 200}))
    (cut / "eval.csv").write_text("step,mean_return,std_return,mean_length,episodes\n100,9.0,0,5,10\n")
    scores = tmp_path / "scores.json"
    # REF: a published mean per env; RUNS: per-run scores, four per env
    scores.write_text(json.dumps({"envs": {"GameA-v0": {"random": 0, "human": 10, "REF": 10, "RUNS": [0, 10, 5, 5]},
                                           "GameB-v0": {"random": 100, "human": 200, "REF": 150,
                                                        "RUNS": [150, 100, 200, 150]},
                                           "GameC-v0": {"random": 0, "human": 1, "REF": 1}}}))
    out = tmp_path / "agg" / "t"
    done = run("scripts/aggregate.py", str(tmp_path / "runs"), "--normalize", str(scores), "--output", str(out),
               "--resamples", "200", timeout=400)
    assert done.returncode == 0, done.stderr
    assert "left out 1 unfinished run(s)" in done.stdout
    normalized = (tmp_path / "agg" / "t_normalized.md").read_text()
    assert "| GameA-v0 | g | 5.0, 10.0, 0.0 | 5.0 +- 4.1 | 0.500 | 10 | 5.0 (4 runs) | 0 | 10 |" in normalized
    assert ("| GameB-v0 | g | 150.0, 100.0, 300.0 | 183.3 +- 85.0 | 0.833 | 150 | 150.0 (4 runs) | 100 | 200 |"
            in normalized)
    result = json.loads((tmp_path / "agg" / "t_across_envs.json").read_text())
    assert result["envs"] == ["GameA-v0", "GameB-v0"]  # GameC has no runs
    # g: normalized 0.5, 1, 0 and 0.5, 0, 2 -> IQM of 0, 0.5, 0.5, 1 = 0.5; gap (1 + 1 + 0.5 + 0.5) / 6 = 0.5
    assert result["agents"]["g"]["iqm"] == pytest.approx(0.5) and result["agents"]["g"]["seeds"] == [1, 2, 3]
    assert result["agents"]["g"]["optimality_gap"] == pytest.approx(0.5)
    # the reference: one run per env, 1.0 and 0.5: nothing to trim, IQM 0.75, gap 0.25, an interval of one point
    assert result["agents"]["REF"]["iqm"] == pytest.approx(0.75) and result["agents"]["REF"]["iqm_ci"] == [0.75, 0.75]
    assert result["agents"]["REF"]["optimality_gap"] == pytest.approx(0.25)
    # RUNS: 0, 1, 0.5, 0.5 on both: IQM of the middle four of eight = 0.5, gap (1 + 1 + 4 x 0.5) / 8 = 0.5
    assert [len(row) for row in result["agents"]["RUNS"]["normalized"]] == [2, 2, 2, 2]  # runs x envs
    assert result["agents"]["RUNS"]["iqm"] == pytest.approx(0.5)
    assert result["agents"]["RUNS"]["optimality_gap"] == pytest.approx(0.5)
    low, high = result["agents"]["g"]["iqm_ci"]
    assert low < 0.5 < high
    assert (tmp_path / "agg" / "t_profile.png").is_file()
    again = run("scripts/aggregate.py", str(tmp_path / "runs"), "--normalize", str(scores), "--output",
                str(tmp_path / "agg" / "u"), "--resamples", "200", timeout=400)
    assert json.loads((tmp_path / "agg" / "u_across_envs.json").read_text()) == result, again.stderr  # same intervals

    twice = tmp_path / "runs" / "GameA-v0__1_again"  # seed 1 of GameA a second time
    shutil.copytree(tmp_path / "runs" / "GameA-v0__1", twice)
    bad = run("scripts/aggregate.py", str(tmp_path / "runs"), "--normalize", str(scores), "--output",
              str(tmp_path / "bad" / "t"), timeout=120)
    assert bad.returncode == 2 and "g has 2 runs of seed 1 on GameA-v0" in bad.stderr, bad.stderr
    shutil.rmtree(twice)
    scores.write_text(json.dumps({"envs": {"GameA-v0": {"random": 0, "human": 10, "RUNS": [1, 2]},
                                           "GameB-v0": {"random": 100, "human": 200, "RUNS": [150]}}}))
    bad = run("scripts/aggregate.py", str(tmp_path / "runs"), "--normalize", str(scores), "--output",
              str(tmp_path / "bad" / "t"), timeout=120)
    assert bad.returncode == 2
    assert "RUNS has a different number of runs per env (GameA-v0: 2, GameB-v0: 1)" in bad.stderr
    assert len(bad.stderr.splitlines()) == 1
    scores.write_text(json.dumps({"envs": {"GameA-v0": {"random": 10, "human": 0}}}))
    bad = run("scripts/aggregate.py", str(tmp_path / "runs"), "--normalize", str(scores), "--output",
              str(tmp_path / "bad" / "t"), timeout=120)
    assert bad.returncode == 2 and "human must be above random" in bad.stderr and len(bad.stderr.splitlines()) == 1
    scores.write_text(json.dumps({"envs": {"Other-v0": {"random": 0, "human": 1}}}))
    bad = run("scripts/aggregate.py", str(tmp_path / "runs"), "--normalize", str(scores), "--output",
              str(tmp_path / "bad" / "t"), timeout=120)
    assert bad.returncode == 2 and "none of the runs' envs is in the scores file" in bad.stderr
    assert not (tmp_path / "bad").exists()  # all three stopped before anything was written


def test_learning_cpu_measures_the_learning_phase_of_any_training_file(tmp_path):
    import json

    # the second variant names a checkout folder (here this one again): same code and seed, so the same weights
    done = run("benchmarks/learning_cpu.py", "--variant", "cartpole: algos/dqn_cartpole.py --train-frequency 1",
               f"again@{ROOT}: algos/dqn_cartpole.py --train-frequency 1", "--learning-starts", "200",
               "--learning-steps", "3000", "--repeats", "1", "--name", "t", "--output-dir", str(tmp_path), timeout=400)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads((tmp_path / "t.json").read_text())
    (row,) = result["runs"]["cartpole"]
    cpu_s = row["learning_cpu_s"]  # written to 0.01 s, so the rate it implies has a rounding band
    # 3,000 learning steps: seconds of CPU, more than a run's start-up varies by, so the difference is positive
    assert cpu_s > 0.005 and 3000 / (cpu_s + 0.005) - 0.05 <= row["learning_sps_cpu"] <= 3000 / (cpu_s - 0.005) + 0.05
    assert result["summary"]["cartpole"]["command"] == "algos/dqn_cartpole.py --train-frequency 1"
    assert result["summary"]["again"]["tree"] == str(ROOT)
    assert result["runs"]["again"][0]["weights_sha256"] == row["weights_sha256"]
    for spec in ("algos/nothing.py", f"x@{tmp_path}: algos/dqn_cartpole.py"):  # no name; a folder without the file
        bad = run("benchmarks/learning_cpu.py", "--variant", spec, "--output-dir", str(tmp_path), timeout=120)
        assert bad.returncode != 0 and "write it as '<name>[@<checkout folder>]: <training file" in bad.stderr


@needs("matplotlib")
def test_minatar_benchmark_averages_seeds_per_label_and_env(tmp_path):
    """benchmarks/minatar.py: the moving average of training returns and the greedy return at the last shared
    evaluation, mean and std over seeds, per (label, env); --label names this sweep's runs, --envs keeps some envs,
    --include adds an earlier file's runs under their own label."""
    import json

    from torch.utils.tensorboard import SummaryWriter

    sweep = tmp_path / "sweep"
    trials = {"b1": ("MinAtar/Breakout-v0", 1, [1, 3, 5, 7], 10.0),
              "b2": ("MinAtar/Breakout-v0", 2, [2, 4, 6, 8], 12.0),
              "a1": ("MinAtar/Asterix-v0", 1, [9, 9, 9, 9], 30.0)}
    for name, (env_id, seed, returns, greedy) in trials.items():
        folder = sweep / "runs" / name
        folder.mkdir(parents=True)
        (folder / "config.json").write_text(json.dumps({"exp_name": "rainbow_minatar", "env_id": env_id, "seed": seed}))
        (folder / "eval.csv").write_text("step,mean_return,std_return,mean_length,episodes\n"
                                         f"100,0.0,0,5,20\n200,{greedy},0,5,20\n")
        (folder / "final_model.pt").write_bytes(b"")
        writer = SummaryWriter(str(folder / "tb"))
        for step, value in zip((50, 90, 150, 190), returns, strict=True):
            writer.add_scalar("charts/episodic_return", value, step)
        writer.close()
    (sweep / "logs").mkdir()
    (sweep / "logs" / "b1.log").write_text("trained 200 steps in 4.0 s (50 sps; 40 sps while learning)\n")
    earlier = tmp_path / "earlier.json"
    earlier.write_text(json.dumps({"runs": [{"env_id": "MinAtar/Breakout-v0", "algo": "dqn_minatar", "seed": 1,
                                             "run": "old", "steps": [100, 200], "train_return": [1.0, 4.0],
                                             "eval_return": [2.0, 8.0], "eval_episodes": 20, "finished": True}]}))
    done = run("benchmarks/minatar.py", str(sweep), "--name", "t", "--output-dir", str(tmp_path / "out"), "--window",
               "2", "--label", "rainbow sigma0 0.5", "--envs", "MinAtar/Breakout-v0", "--include", str(earlier),
               timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads((tmp_path / "out" / "t.json").read_text())
    rows = {row["algo"]: row for row in result["per_env"]}
    assert set(rows) == {"rainbow sigma0 0.5", "dqn_minatar"}  # Asterix left out, the included run kept its label
    ours = rows["rainbow sigma0 0.5"]
    # at step 200 the last 2 training episodes before it: (5 + 7) / 2 and (6 + 8) / 2; greedy 10 and 12
    assert ours["seeds"] == [1, 2] and ours["train"] == [6.0, 7.0] and ours["train_mean"] == 6.5
    assert ours["train_std"] == 0.5 and ours["eval_mean"] == 11.0 and ours["eval_std"] == 1.0
    assert rows["dqn_minatar"]["train"] == [4.0] and rows["dqn_minatar"]["eval"] == [8.0]
    speed = next(r for r in result["runs"] if r["run"] == "b1")
    assert (speed["wall_s"], speed["learning_sps"]) == (4.0, 40)
    assert (tmp_path / "out" / "t.png").is_file()


@needs("matplotlib")
def test_pong_seeds_tables_each_step_all_seeds_reached_beside_the_reference(tmp_path):
    """benchmarks/pong_seeds.py: per step each seed's greedy mean; mean and std (ddof 0) only where every seed has
    the step; the reference's value beside it; a single seed or a missing eval.csv is one error line."""
    import json

    evals = {"s0": [(250, -21.0), (500, -5.0), (750, 20.0)], "s1": [(250, -19.0), (500, 3.0)],
             "ref": [(250, -21.0), (500, -4.2)]}
    for name, rows in evals.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "eval.csv").write_text("step,mean_return,std_return,mean_length,episodes\n" + "".join(
            f"{step},{value},1.0,900,5\n" for step, value in rows))
    done = run("benchmarks/pong_seeds.py", str(tmp_path / "s0"), str(tmp_path / "s1"), "--reference",
               str(tmp_path / "ref"), "--name", "t", "--output-dir", str(tmp_path / "out"), timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    table = json.loads((tmp_path / "out" / "t.json").read_text())["table"]
    assert [row["step"] for row in table] == [250, 500, 750]
    assert (table[0]["mean"], table[0]["std"]) == (-20.0, 1.0) and (table[1]["mean"], table[1]["std"]) == (-1.0, 4.0)
    assert "mean" not in table[2] and table[2]["seeds"] == {"s0": 20.0, "s1": None}
    lines = (tmp_path / "out" / "t.md").read_text().splitlines()
    assert lines[3] == "| 500 | -5.0 | +3.0 | **-1.0 +- 4.0** | -4.2 |" and lines[4] == "| 750 | +20.0 | - | - | - |"
    assert (tmp_path / "out" / "t.png").is_file()
    for bad, says in ((["s0"], "give at least two seeds"), (["s0", "nothing"], "nothing/eval.csv does not exist")):
        failed = run("benchmarks/pong_seeds.py", *[str(tmp_path / b) for b in bad], "--output-dir",
                     str(tmp_path / "bad"), timeout=120)
        assert failed.returncode != 0 and says in failed.stderr and len(failed.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize("algo, tags", [
    ("dqn_atari", ["dead_units/conv1", "dead_units/conv2", "dead_units/conv3", "dead_units/head.fc1"]),
    ("per_dqn_atari", ["dead_units/conv1", "per/mean_weight", "per/p_min_over_mean", "adam/eps_bound",
                       "adam/eps_bound_torso", "adam/eps_bound_head"]),
    ("rainbow_atari", ["dead_units/conv1", "dead_units/head.advantage.fc1", "per/mean_weight",
                       "per/p_min_over_mean", "adam/eps_bound", "adam/eps_bound_head"])])
def test_monitors_write_their_scalars_at_the_last_step(tiny_runs, algo, tags):
    """A run shorter than dqn_core.experiment.MONITOR_EVERY that learned is still read once, at its last step."""
    events = EventAccumulator(str(tiny_runs.run_dir(algo) / "tb"))
    events.Reload()
    for tag in tags:
        values = events.Scalars(tag)
        assert [e.step for e in values] == [240] and 0.0 <= values[0].value <= 1.0, (tag, values)


@pytest.mark.parametrize("algo", ["dqn_atari", "double_dqn_atari", "dueling_dqn_atari", "nstep_dqn_atari",
                                  "per_dqn_atari", "rainbow_atari"])
def test_adam_eps_is_the_optimizers_epsilon(tmp_path, algo):
    """--adam-eps reaches Adam: the checkpoint's optimizer holds it in every parameter group, and it learned."""
    flags = dict(zip(ATARI_TINY[::2], ATARI_TINY[1::2], strict=True))
    flags.update({"--total-timesteps": "120", "--checkpoint-freq": "120", "--eval-freq": "0"})
    run_in_process(f"algos/{algo}.py", *[x for pair in flags.items() for x in pair], "--adam-eps", "3e-4",
                   "--device", "cpu", "--output-dir", str(tmp_path), "--run-name", algo)
    saved = load_checkpoint(tmp_path / algo / "checkpoints" / f"{algo}_120_steps.pt")
    optimizer = saved["parts"]["optimizer"]
    assert [group["eps"] for group in optimizer["param_groups"]] == [3e-4] * len(optimizer["param_groups"])
    assert optimizer["state"], "no update was made"
