"""Learning curves of the task ladder: one panel per task, one line per training file (mean over seeds).

    python benchmarks/plot_ladder.py --results ladder_small ladder_lunarlander_dqn ladder_mountaincar \
        --runs-dir ~/dqn_runs/bench

Reads ``benchmarks/results/<name>.json`` (written by ``classic_control.py``), copies each run's
``eval.csv`` into ``benchmarks/results/ladder_evals/<run name>.csv`` (small, kept in the repository;
a later call reads them from there when the run folders are gone) and draws the greedy evaluation
against steps: the mean over seeds, with a band of +- one standard deviation across seeds.
"""

from __future__ import annotations

import csv
import json
import shlex
import shutil
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tyro

RESULTS = Path(__file__).resolve().parent / "results"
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


def curve(path: Path) -> tuple[np.ndarray, np.ndarray]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    return np.array([int(r["step"]) for r in rows]), np.array([float(r["mean_return"]) for r in rows])


if __name__ == "__main__":
    args = tyro.cli(Args)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kept = RESULTS / "ladder_evals"
    kept.mkdir(exist_ok=True)
    curves: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for name in args.results:
        for run in json.loads((RESULTS / f"{name}.json").read_text())["runs"]:
            folder = run_name(run["command"])
            source = Path(args.runs_dir).expanduser() / folder / "eval.csv"
            if source.is_file():
                shutil.copyfile(source, kept / f"{folder}.csv")
            steps, means = curve(kept / f"{folder}.csv")
            if len(steps) > 1:  # a run evaluated only at its end has no curve
                curves[run["env_id"]][run["algo"].replace("_cartpole", "")].append((steps, means))
    tasks = sorted(curves)
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 3.4), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        for algo, runs in sorted(curves[task].items()):
            steps = runs[0][0]
            values = np.array([m for s, m in runs if np.array_equal(s, steps)])
            mean, std = values.mean(0), values.std(0)
            ax.plot(steps, mean, label=f"{algo} ({len(values)} seeds)")
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
        if task in REFERENCES:
            value, label = REFERENCES[task]
            ax.axhline(value, color="gray", linestyle="--", linewidth=1, label=label)
            ax.legend(fontsize=7)
        ax.set_title(task)
        ax.set_xlabel("steps")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("greedy eval return")
    fig.tight_layout()
    fig.savefig(args.output, dpi=110)
    print(f"wrote {args.output} and {kept}/")
