"""A Crafter run's per-achievement table, from one of its checkpoints: training episodes, evaluations, random play.

    python docs/crafter_table.py --checkpoint ~/dqn_runs/Crafter_dqn_seed0/checkpoints/dqn_crafter_350000_steps.pt \
        --random benchmarks/results/crafter_random.json

Prints a markdown table with one row per achievement (Crafter's own order) and the Crafter score
last. Columns: random play (a ``benchmarks/crafter_random.py`` result, if ``--random`` is given);
the success rate over every training episode up to the checkpoint, which is what the run prints at
its end and what the Crafter paper reports; then each evaluation the run had made by then. Rates are
percentages of episodes. Works during a run, on any checkpoint of ``dqn_crafter.py`` or
``rainbow_crafter.py``; a checkpoint of another env is one error line.

A tool of the Crafter family, beside its page (docs/crafter.md), not in scripts/: the scripts reach
the families only through the registry (``dqn_core.envs.families()``), and this one is about one.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dqn_core.checkpoint import load_checkpoint
from dqn_core.envs.crafter import FAMILY, achievements, crafter_score, success_rates
from dqn_core.errors import UsageError
from dqn_core.run import parse_args


@dataclass
class Args:
    checkpoint: str
    """a training checkpoint of a Crafter run (checkpoints/<algo>_<step>_steps.pt)"""
    random: str | None = None
    """a benchmarks/crafter_random.py result (JSON) for the random-play column; None: no such column"""


def _steps(step: int) -> str:
    return f"{step // 1000}k" if step % 1000 == 0 else f"{step:,}"


def columns(saved: dict[str, Any], random: dict[str, Any] | None = None) -> list[tuple[str, dict[str, float]]]:
    """``[(heading, {achievement: percent})]``: random play, all training episodes, each evaluation."""
    env_id = (saved.get("args") or {}).get("env_id")
    if env_id is not None and not FAMILY.owns(env_id):
        raise UsageError(f"this is a checkpoint of {env_id}, not of a Crafter run; give one of algos/dqn_crafter.py "
                         "or algos/rainbow_crafter.py")
    run = saved.get("run") or {}
    if "extras_total" not in run:
        raise UsageError("this checkpoint holds no episode counts; give a training checkpoint "
                         "(checkpoints/<algo>_<step>_steps.pt) of a Crafter run")
    out = []
    if random is not None:
        out.append((f"random play ({random['episodes']} episodes)", dict(random["success_rates"])))
    episodes = int(run["extras_episodes"])
    if episodes:
        means = {k: v / episodes for k, v in run["extras_total"].items()}
        out.append((f"training, all {episodes} episodes to {_steps(int(saved['step']))}", success_rates(means)))
    for row in run.get("extras_history", []):
        out.append((f"eval at {_steps(int(row['step']))}", success_rates(row)))
    return out


def table(cols: list[tuple[str, dict[str, float]]]) -> str:
    lines = ["| achievement | " + " | ".join(h for h, _ in cols) + " |", "|---|" + "---|" * len(cols)]
    for name in achievements():
        lines.append(f"| {name.replace('_', ' ')} | " + " | ".join(f"{rates.get(name, 0.0):.1f}" for _, rates in cols)
                     + " |")
    lines.append("| **Crafter score (%)** | " + " | ".join(f"**{crafter_score(rates):.2f}**" for _, rates in cols)
                 + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    args = parse_args(Args)
    random = json.loads(Path(args.random).read_text()) if args.random else None
    print(table(columns(load_checkpoint(args.checkpoint), random)))
