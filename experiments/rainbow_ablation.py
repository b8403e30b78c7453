"""One change at a time to a Rainbow preset, read at one step (issue 60's ablations: E14, E16).

    python experiments/rainbow_ablation.py experiments/results/rainbow_ablation --peer <cleanrl run folder>
    python experiments/rainbow_ablation.py experiments/results/minatar_ablation --preset minatar

Each run folder (config.json, eval.csv, tb/) is a ``rainbow_atari.py`` run of the preset in docs/atari100k.md,
"Commands", with ``--eval-freq 10000`` and one flag changed, stopped after its evaluation at 40k steps. For each
run: its greedy evaluations at 10k-40k, the mean return of its last 10 training games before 40k, and the
monitors' readings at 40k (dqn_core.monitors: mean importance weight of the latest batch, p_min / mean(p),
the share of Adam-epsilon-bound parameters, and the layers with >= 50 % dead units on the probe). ``--peer``
adds a CleanRL ``rainbow_atari.py`` run's training games (it has no separate evaluation). Writes
``<folder>.json`` and ``<folder>.md`` beside the folder.

``--preset minatar`` reads ``rainbow_minatar.py`` runs of docs/minatar.md's fixed-weights command (Breakout)
instead, at 700k frames with every evaluation before, the last 100 training episodes as MinAtar's measure.
"""

from __future__ import annotations

import csv
import json
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import tyro

from dqn_core.run import read_scalars

# per preset: the settings a change is read against, the step read at, the training games averaged before it, and
# the decimals its returns are shown with
PRESETS = {
    "atari100k": ({"network": "data-efficient", "n_step": 20, "per_alpha": 0.5, "per_beta0": 0.4, "per_beta_end": 1.0,
                   "per_weights": "buffer-min", "adam_eps": 1.5e-4}, 40_000, 10, 0),
    "minatar": ({"adam_eps": 3.125e-4, "per_alpha": 0.5, "per_beta0": 0.5, "per_beta_end": 0.5,
                 "per_weights": "batch-max", "n_step": 3, "v_min": -100.0, "v_max": 100.0, "hidden_units": 0,
                 "exploration_steps": 0, "exploration_final_eps": 0.0},
                700_000, 100, 2),
}


@dataclass
class Args:
    folder: tyro.conf.Positional[str]
    """the folder holding one run folder per (game, change)"""
    peer: list[str] | None = None
    """CleanRL rainbow_atari.py run folders (TensorBoard files) to add, by their training games"""
    preset: Literal["atari100k", "minatar"] = "atari100k"
    """which preset the runs change: rainbow_atari.py's Atari 100k one, or rainbow_minatar.py's"""
    step: int | None = None
    """the step to read the runs at, >= 1 (None: the preset's, 40k or 700k)"""


def at(points: list[tuple[int, float]], step: int) -> float | None:
    """The last reading at or before ``step``."""
    before = [value for s, value in points if s <= step]
    return float(before[-1]) if before else None


def last_games(points: list[tuple[int, float]], step: int, games: int) -> float | None:
    returns = [value for s, value in points if s <= step][-games:]
    return float(np.mean(returns)) if returns else None


def change_of(config: dict, preset: dict) -> str:
    changed = [f"{key} {config.get(key)}" for key, value in preset.items() if config.get(key, value) != value]
    return ", ".join(changed) or "preset"


def one_run(folder: Path, preset: dict, step: int, games: int) -> dict:
    config = json.loads((folder / "config.json").read_text())
    with (folder / "eval.csv").open() as f:
        evals = {int(r["step"]): float(r["mean_return"]) for r in csv.DictReader(f) if int(r["step"]) <= step}
    tags = read_scalars(folder / "tb")
    dead = {tag.split("/", 1)[1]: at(points, step) for tag, points in tags.items() if tag.startswith("dead_units/")}
    return {"folder": folder.name, "env_id": config["env_id"], "seed": config["seed"],
            "change": change_of(config, preset), "eval": evals,
            f"train_return_last_{games}": last_games(tags.get("charts/episodic_return", []), step, games),
            "is_weight": at(tags.get("per/mean_weight", []), step),
            "p_min_over_mean": at(tags.get("per/p_min_over_mean", []), step),
            "adam_eps_bound": {part: at(tags.get(tag, []), step) for part, tag in
                               (("all", "adam/eps_bound"), ("torso", "adam/eps_bound_torso"),
                                ("head", "adam/eps_bound_head"))},
            "dead_layers": {layer: value for layer, value in dead.items() if value is not None and value >= 0.5}}


def peer_run(folder: Path, step: int, games: int) -> dict:
    tags = read_scalars(folder)
    return {"folder": str(folder),
            f"train_return_last_{games}": last_games(tags.get("charts/episodic_return", []), step, games),
            "games_before_40k": sum(1 for s, _ in tags.get("charts/episodic_return", []) if s <= step)}


def fmt(value: float | None, digits: int = 0) -> str:
    return "-" if value is None else f"{value:,.{digits}f}"


def percent(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.0f} %"


def table(runs: list[dict], games: int, digits: int) -> str:
    steps = sorted({s for r in runs for s in r["eval"]})
    lines = ["| game | seed | change | eval " + " | ".join(f"{s // 1000}k" for s in steps)
             + f" | last {games} training games | IS weight | p_min/mean | Adam eps-bound (torso, head) | "
             "layers >= 50 % dead |", "|" + "---|" * (len(steps) + 8)]
    for r in runs:
        e, a = r["eval"], r["adam_eps_bound"]
        dead = ", ".join(f"{k} {percent(v)}" for k, v in r["dead_layers"].items()) or "none"
        lines.append(f"| {r['env_id'].replace('NoFrameskip-v4', '')} | {r['seed']} | {r['change']} | "
                     + " | ".join(fmt(e.get(s), digits) for s in steps)
                     + f" | {fmt(r[f'train_return_last_{games}'], digits)} | {fmt(r['is_weight'], 3)}"
                     f" | {fmt(r['p_min_over_mean'], 4)} | {percent(a['all'])}"
                     f" ({percent(a['torso'])}, {percent(a['head'])}) | {dead} |")
    return "\n".join(lines)


def main(args: Args) -> None:
    root = Path(args.folder)
    preset, step, games, digits = PRESETS[args.preset]
    step = args.step or step
    runs = [one_run(config.parent, preset, step, games) for config in sorted(root.glob("*/config.json"))
            if (config.parent / "eval.csv").is_file()]
    runs.sort(key=lambda r: (r["env_id"], r["change"] != "preset", r["change"]))
    peers = [peer_run(Path(p), step, games) for p in args.peer or []]
    command = ["python experiments/rainbow_ablation.py", args.folder] + sum((["--peer", p] for p in args.peer or []),
                                                                           [])
    if args.preset != "atari100k":
        command += ["--preset", args.preset]
    if args.step:
        command += ["--step", str(args.step)]
    out = {"command": " ".join(command),
           "machine": {"cpu": platform.processor() or platform.machine(),
                       "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(), "torch": torch.__version__},
           "step": step, "runs": runs, "peers": peers}
    root.with_suffix(".json").write_text(json.dumps(out, indent=1) + "\n")
    md = [f"Rainbow ablation at {step:,} steps (`{out['command']}`)", "", table(runs, games, digits)]
    for p in peers:
        md += ["", f"Peer `{p['folder']}`: mean of its last {games} training games before 40k: "
               f"{fmt(p[f'train_return_last_{games}'])} ({p['games_before_40k']} games by then)"]
    root.with_suffix(".md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main(tyro.cli(Args))
