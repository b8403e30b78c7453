"""Several seeds of one Atari run beside a reference run: a table per evaluation step and one curve.

    python benchmarks/pong_seeds.py docs/pong/ours_seed0 docs/pong/ours_seed1 docs/pong/ours_seed2 \\
        --reference docs/pong/textbook_SB3 --name pong_dqn_seeds

Each folder holds the ``eval.csv`` a training file writes (or one typed in, as the textbook's table
is); a folder's name labels its column. At every evaluation step that all the seeds reached, the
table gives each seed's mean greedy return and their mean +- std over seeds (``numpy.std``, ddof 0),
beside the reference's value at that step. Writes ``<--output-dir>/<--name>.json`` and ``.md``, and
``<--name>.png``: each seed's curve, their mean with a +-std band (clipped to ``--return-range``) and
the reference. Steps that only some seeds reached appear in the seeds' columns and the curve only.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from classic_control import pyplot  # noqa: E402
from plot_curves import read_eval_csv  # noqa: E402

from dqn_core.errors import UsageError  # noqa: E402
from dqn_core.run import parse_args  # noqa: E402


@dataclass
class Args:
    runs: tyro.conf.Positional[list[str]]
    """the seeds' run folders, each with an eval.csv (at least 2)"""
    reference: str | None = None
    """a folder with the reference run's eval.csv, drawn and tabled beside the seeds"""
    name: str = "pong_seeds"
    """stem of the files written"""
    output_dir: str = "benchmarks/results"
    """folder the files go to"""
    title: str = "PongNoFrameskip-v4: greedy evaluation"
    """the figure's title"""
    return_range: tuple[float, float] = (-21.0, 21.0)
    """LOW HIGH: the returns a game can give; the +-std band is clipped to it"""


def seed_table(curves: dict[str, dict[int, float]]) -> list[dict]:
    """One row per step any seed reached; ``mean`` and ``std`` only where every seed has the step."""
    steps = sorted(set().union(*curves.values()))
    rows = []
    for step in steps:
        row: dict = {"step": step, "seeds": {name: curve.get(step) for name, curve in curves.items()}}
        if all(step in curve for curve in curves.values()):
            values = np.array([curve[step] for curve in curves.values()])
            row["mean"], row["std"] = float(values.mean()), float(values.std())
        rows.append(row)
    return rows


def as_curve(folder: str) -> dict[int, float]:
    steps, mean, _ = read_eval_csv(folder)
    return {int(s): m for s, m in zip(steps, mean, strict=True)}


def markdown(rows: list[dict], names: list[str], reference: dict[int, float] | None, ref_name: str) -> str:
    head = ["step", *names, "mean +- std over seeds"] + ([ref_name] if reference is not None else [])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        cells = [f"{row['step']:,}"] + ["-" if row["seeds"][n] is None else f"{row['seeds'][n]:+.1f}" for n in names]
        cells.append(f"**{row['mean']:+.1f} +- {row['std']:.1f}**" if "mean" in row else "-")
        if reference is not None:
            cells.append(f"{reference[row['step']]:+.1f}" if row["step"] in reference else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    args = parse_args(Args)
    if len(args.runs) < 2:
        raise UsageError("give at least two seeds' run folders; for one run use scripts/plot_curves.py")
    names = [Path(r).name for r in args.runs]
    if len(set(names)) != len(names):
        raise UsageError(f"the run folders must have different names (they label the columns), got {names}")
    low, high = args.return_range
    if not low < high:
        raise UsageError(f"--return-range needs LOW < HIGH, got {low:g} {high:g}")
    curves = {name: as_curve(r) for name, r in zip(names, args.runs, strict=True)}
    reference = as_curve(args.reference) if args.reference else None
    ref_name = Path(args.reference).name if args.reference else ""
    rows = seed_table(curves)
    plt = pyplot()

    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    result = {"runs": {n: str(r) for n, r in zip(names, args.runs, strict=True)}, "reference": args.reference,
              "std": "numpy.std over seeds, ddof 0", "table": rows,
              "reference_curve": {str(s): v for s, v in (reference or {}).items()}}
    (out / f"{args.name}.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / f"{args.name}.md").write_text(markdown(rows, names, reference, ref_name))

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for name, curve in curves.items():
        ax.plot(list(curve), list(curve.values()), marker=".", lw=1, alpha=0.6, label=name)
    shared = [r for r in rows if "mean" in r]
    steps = [r["step"] for r in shared]
    mean = np.array([r["mean"] for r in shared])
    std = np.array([r["std"] for r in shared])
    ax.plot(steps, mean, color="black", lw=2.2, marker="o", label=f"mean of {len(names)} seeds")
    ax.fill_between(steps, np.maximum(mean - std, low), np.minimum(mean + std, high), color="black", alpha=0.15,
                    label="+- std over seeds")
    if reference is not None:
        ax.plot(list(reference), list(reference.values()), color="tab:red", ls="--", marker="s", label=ref_name)
    ax.set_xlabel("training steps")
    ax.set_ylabel("mean greedy eval return")
    ax.set_ylim(low - 1, high + 1)
    ax.set_title(args.title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / f"{args.name}.png", dpi=120)
    print(f"wrote {out / args.name}.json, .md and .png ({len(names)} seeds, {len(shared)} shared steps)")
