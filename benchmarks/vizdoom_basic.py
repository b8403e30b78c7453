"""ViZDoom Basic: our dqn_vizdoom.py next to ViZDoom's own PyTorch example, per seed and on one plot.

    python benchmarks/vizdoom_basic.py --ours ~/dqn_runs/vizdoom/basic_ours_seed1 ~/dqn_runs/vizdoom/basic_ours_seed2 \
        --official /root/vzd_official/results_seed1.jsonl /root/vzd_official/results_seed2.jsonl

Neither side is run here; this collects what the two runs wrote and compares them at the same agent steps.

- ours: run folders of ``algos/dqn_vizdoom.py`` (its ``eval.csv``: greedy evaluations every 2,000 steps, 100 episodes);
- the official example (``examples/python/learning_pytorch.py`` of the ViZDoom repository at commit 63945a3d,
  run in a scratch folder, never part of this repository) with its published hyperparameters and these edits
  only: ``basic.cfg`` (the file's own commented-out alternative to ``simpler_basic.cfg``; the same scenario as
  ``VizdoomBasic-v1``), a seed from ``$SEED`` for python, numpy, torch and the game, each epoch's test result
  appended to a JSONL file, and no watching window at the end: 5 epochs of 2,000 training steps, 100 test
  episodes after each.

Writes ``benchmarks/results/<name>.json`` (per seed, per evaluation) and ``benchmarks/results/<name>.png``.
"""

from __future__ import annotations

import csv
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from classic_control import machine, pyplot  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


@dataclass
class Args:
    ours: list[str] = field(default_factory=list)
    """run folders of algos/dqn_vizdoom.py, one per seed"""
    official: list[str] = field(default_factory=list)
    """the official example's per-epoch JSONL results, one file per seed"""
    label: str = "ours: dqn_vizdoom.py"
    """legend label of the --ours runs"""
    name: str = "vizdoom_basic"
    """results file name (benchmarks/results/<name>.json and .png)"""


def read_ours(folder: Path) -> dict:
    with (folder / "eval.csv").open() as f:
        rows = list(csv.DictReader(f))
    config = json.loads((folder / "config.json").read_text())
    return {"run": folder.name, "seed": config.get("seed"), "steps": [int(r["step"]) for r in rows],
            "mean": [float(r["mean_return"]) for r in rows], "std": [float(r["std_return"]) for r in rows]}


def read_official(path: Path) -> dict:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return {"file": path.name, "steps": [int(r["train_steps_so_far"]) for r in rows],
            "mean": [float(r["test_mean"]) for r in rows], "std": [float(r["test_std"]) for r in rows],
            "elapsed_s": rows[-1]["elapsed_s"] if rows else None}


if __name__ == "__main__":
    args = tyro.cli(Args)
    ours = [read_ours(Path(p).expanduser()) for p in args.ours]
    official = [read_official(Path(p).expanduser()) for p in args.official]
    print("| run | " + " | ".join(f"{s} steps" for s in ours[0]["steps"]) + " |")
    print("|---|" + "---|" * len(ours[0]["steps"]))
    for side, runs in (("ours", ours), ("official", official)):
        for r in runs:
            print(f"| {side} {r.get('run', r.get('file'))} | " + " | ".join(
                f"{m:.1f} +- {s:.1f}" for m, s in zip(r["mean"], r["std"], strict=True)) + " |")
    for side, runs in (("ours", ours), ("official", official)):
        finals = [r["mean"][-1] for r in runs]
        measure = "greedy" if side == "ours" else "epsilon 0.1"
        print(f"{side}: final test mean ({measure}) over seeds {np.mean(finals):.2f} +- {np.std(finals):.2f} "
              f"({finals})")
    out = RESULTS / f"{args.name}.json"
    out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "machine": machine(), "ours": ours,
                               "official": official}, indent=2) + "\n")
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    for runs, label, color in ((ours, f"{args.label} (greedy)", "C0"),
                               (official, "ViZDoom's example (epsilon 0.1)", "C1")):
        for i, r in enumerate(runs):
            ax.errorbar(r["steps"], r["mean"], yerr=r["std"], color=color, alpha=0.8, capsize=2,
                        marker="o", linestyle="-" if i == 0 else "--", label=f"{label}, seed {i + 1}")
    ax.set_xlabel("agent steps (12 tics each)")
    ax.set_ylabel("test return, mean +- std over 100 episodes")
    ax.set_title("VizdoomBasic: test return, two seeds per side")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=110)
    print(f"wrote {out} and {out.with_suffix('.png')}")
