"""Plot evaluation curves (mean return with a +-std band against training steps) of one or more runs.

    python scripts/plot_curves.py runs/PongNoFrameskip-v4__dqn_atari__1__* --output pong.png

Each RUN_DIR must hold the ``eval.csv`` the training files write. ``--return-range LOW HIGH`` clips
the shaded +-std band to the returns the game can give (Pong: -21 21), so it never shows scores that
cannot happen. Needs matplotlib (``pip install -e ".[plot]"``).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import tyro

from dqn_core.errors import UsageError
from dqn_core.run import parse_args


@dataclass
class Args:
    run_dirs: tyro.conf.Positional[list[str]]
    """run folders, each with an eval.csv"""
    output: str = "curves.png"
    """image to write (.png, .svg, .pdf)"""
    title: str = ""
    """figure title"""
    return_range: tuple[float, float] | None = None
    """LOW HIGH: the lowest and highest return an episode can have; the std band is clipped to it"""


def read_eval_csv(run_dir: str) -> tuple[list[float], list[float], list[float]]:
    path = Path(run_dir) / "eval.csv"
    if not path.is_file():
        raise UsageError(f"{path} does not exist; pass run folders written with --eval-freq > 0")
    with path.open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise UsageError(f"{path} has no evaluations yet")
    return ([float(r["step"]) for r in rows], [float(r["mean_return"]) for r in rows],
            [float(r["std_return"]) for r in rows])


if __name__ == "__main__":
    args = parse_args(Args)
    if not args.run_dirs:
        raise UsageError("give at least one run folder (with an eval.csv) to plot")
    if Path(args.output).suffix.lower() not in (".png", ".svg", ".pdf"):
        raise UsageError(f"--output must end in .png, .svg or .pdf, got {args.output!r}")
    if args.return_range is not None and not args.return_range[0] < args.return_range[1]:
        raise UsageError(f"--return-range needs LOW < HIGH, got {args.return_range[0]:g} {args.return_range[1]:g}")
    low, high = args.return_range or (-math.inf, math.inf)
    curves = {Path(d).name: read_eval_csv(d) for d in args.run_dirs}
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise UsageError('plotting needs matplotlib: pip install -e ".[plot]"') from None
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for name, (steps, mean, std) in curves.items():
        line, = ax.plot(steps, mean, marker="o", label=name)
        ax.fill_between(steps, [max(m - s, low) for m, s in zip(mean, std, strict=True)],
                        [min(m + s, high) for m, s in zip(mean, std, strict=True)], color=line.get_color(), alpha=0.2)
    ax.set_xlabel("training steps")
    ax.set_ylabel("mean eval return (+- std)")
    ax.set_title(args.title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.output, dpi=120)
    print(f"wrote {args.output} ({len(curves)} run(s))")
