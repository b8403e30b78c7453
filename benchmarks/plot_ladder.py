"""Learning curves of the task ladder: one panel per task, one line per training file (mean over seeds).

    python benchmarks/plot_ladder.py --results ladder_small ladder_lunarlander_dqn ladder_mountaincar \
        nstep_per_classic --runs-dir ~/dqn_runs/bench

Reads ``benchmarks/results/<name>.json`` (written by ``classic_control.py``), copies each run's
``eval.csv`` into ``benchmarks/results/ladder_evals/<run name>.csv`` (small, kept in the repository;
a later call reads them from there when the run folders are gone) and draws the greedy evaluation
against steps: the mean over seeds, with a band of +- one standard deviation across seeds. A run
evaluated only at its end is one point (its results file's final evaluation when its folder is
gone); a task where every run is such a point has no panel.
"""

from __future__ import annotations

import csv
import json
import shlex
import shutil
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tyro

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
# dashed reference lines: the exact optimum where we computed it, else the published bar
REFERENCES = {
    "FrozenLake-v1": (0.744, "optimal: 74.4 % within 100 steps (value iteration)"),
    "dqn/FrozenLakeNotSlippery-v1": (1.0, "optimal"),
    "dqn/GridWorld-v0": (0.84, "optimal: 17 steps"),
    "LunarLander-v3": (200.0, "solved"),
    "MountainCar-v0": (-194.95, "CleanRL's DQN"),
}


@dataclass
class Args:
    results: list[str] = field(default_factory=lambda: ["ladder_small"])
    """results files (benchmarks/results/<name>.json) whose runs to plot"""
    runs_dir: str = "/tmp/dqn_benchmarks"
    """where the runs' folders are (classic_control.py --output-dir)"""
    output: str = str(RESULTS / "ladder_curves.png")
    """image to write"""


def run_name(command: str) -> str:
    words = shlex.split(command)
    return words[words.index("--run-name") + 1]


def total_steps(command: str) -> int:
    """--total-timesteps of a run's command, else its training file's default."""
    words = shlex.split(command)
    if "--total-timesteps" in words:
        return int(words[words.index("--total-timesteps") + 1])
    from sweep import training_args  # scripts/sweep.py reads a training file's Args without running its loop

    return training_args(ROOT / words[0])().total_timesteps


def curve(path: Path) -> tuple[np.ndarray, np.ndarray]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    return np.array([int(r["step"]) for r in rows]), np.array([float(r["mean_return"]) for r in rows])


if __name__ == "__main__":
    sys.path[:0] = [str(ROOT), str(ROOT / "scripts")]  # the training files import dqn_core
    args = tyro.cli(Args)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    kept = RESULTS / "ladder_evals"
    kept.mkdir(exist_ok=True)
    curves: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for name in args.results:
        for run in json.loads((RESULTS / f"{name}.json").read_text())["runs"]:
            folder = run_name(run["command"])
            source = Path(args.runs_dir).expanduser() / folder / "eval.csv"
            if source.is_file():
                shutil.copyfile(source, kept / f"{folder}.csv")
            if (kept / f"{folder}.csv").is_file():
                steps, means = curve(kept / f"{folder}.csv")
            else:  # a run evaluated only at its end, whose folder is gone: its final evaluation from the results file
                steps, means = np.array([total_steps(run["command"])]), np.array([run["mean_return"]])
            curves[run["env_id"]][run["algo"].replace("_cartpole", "")].append((steps, means))
    # tasks where no file has a curve (CartPole and Acrobot, evaluated only at the end) are left out
    tasks = sorted(task for task, by_algo in curves.items() if any(len(s) > 1 for runs in by_algo.values()
                                                                  for s, _ in runs))
    algos = sorted({algo for task in tasks for algo in curves[task]})
    # a fixed look per file, and line styles that differ, so that equal curves (MountainCar's -200s) stay visible
    looks = {algo: {"color": f"C{i}", "linestyle": ("-", "--", ":", "-.")[i % 4], "marker": "osD^v"[i % 5],
                    "linewidth": max(1.0, 3.0 - 0.6 * i)} for i, algo in enumerate(algos)}
    cols = min(3, len(tasks))
    rows = -(-len(tasks) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.0 * cols, 3.6 * rows), squeeze=False)
    for ax, task in zip(axes.flat, tasks, strict=False):
        for algo, runs in sorted(curves[task].items()):
            steps = runs[0][0]
            values = np.array([m for s, m in runs if np.array_equal(s, steps)])
            mean, std = values.mean(0), values.std(0)
            label = f"{algo} ({len(values)} seeds{', final evaluation only' if len(steps) == 1 else ''})"
            ax.errorbar(steps, mean, yerr=std if len(steps) == 1 else None, label=label, markersize=4,
                        capsize=3, zorder=3 if len(steps) == 1 else 2, **looks[algo])
            if len(steps) > 1:
                ax.fill_between(steps, mean - std, mean + std, alpha=0.15, color=looks[algo]["color"])
        if task in REFERENCES:
            value, label = REFERENCES[task]
            ax.axhline(value, color="gray", linestyle="--", linewidth=1, label=label)
        ax.legend(fontsize=7)
        ax.set_title(task)
        ax.set_xlabel("steps (thousands)")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1000:g}"))
        ax.set_ylabel("greedy eval return (mean +- std over seeds)")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(tasks):]:
        ax.set_visible(False)
    fig.tight_layout()
    fig.savefig(args.output, dpi=110)
    print(f"wrote {args.output} and {kept}/")
