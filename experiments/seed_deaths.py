"""Which seeds of a Pong configuration lose their network, when, and in which layer (issue 61).

    python experiments/seed_deaths.py <folder> [--output experiments/results/seed_deaths]

``<folder>`` holds one folder per run: ours (``algos/dqn_atari.py``: config.json, tb/, eval.csv) or SB3's
(``experiments/sb3_pong.py``: settings.json, dead_units.csv, episodes.csv), each with
``dead_units_150000.md`` and ``dead_units_250000.md`` from ``scripts/dead_units.py`` on its network at those
steps (100 observations of random play). A run is counted as dead when a layer has no unit alive on those
observations at 250k: nothing reaches the layers after it, the Q-values are the same in every state, and
no gradient reaches the layers before it. Its step of death is the live monitor's: the first reading (every
1,000 steps, 128 stored observations) from which that layer stays 100 % dead. A layer with at most 10 % of its
units alive at 250k (the live warning's threshold) is listed too, as "mostly dead". Writes ``<output>.md`` and
``<output>.json``, and ``<output>.png`` (conv1's dead share and weight mean against steps, a line per run).
With ``--trace <run> <run> ...`` (our runs' folder names), ``<output>_traces.md`` adds the live readings of
those runs side by side every ``--trace-every`` steps from learning's start: conv1's dead share, the first
layer's weight mean, largest filter sum, bias mean, Adam's next-step direction and its agreement, the largest
gradient norm before clipping, the TD loss and the mean Q.
"""

from __future__ import annotations

import csv
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from dqn_core.monitors import DEAD_WARNING
from dqn_core.run import read_scalars

STEPS = (150_000, 250_000)
GAMES = 10  # training games averaged before 250k
LABELS = {"torso.1": "conv1", "torso.3": "conv2", "torso.5": "conv3", "head.1": "head.fc1"}  # the Nature CNN's ReLUs


@dataclass
class Args:
    folder: tyro.conf.Positional[str]
    """the folder holding one folder per run"""
    output: str = "experiments/results/seed_deaths"
    """path of the tables without suffix: writes .md and .json"""
    trace: list[str] | None = None
    """our run folders (names inside ``folder``) whose live readings to put side by side"""
    trace_every: int = 5_000
    """steps between two rows of the traces, >= 1000"""
    trace_from: int = 100_000
    """first step of the traces (learning's start)"""


def alive_counts(report: Path) -> dict[str, tuple[int, int]]:
    """layer -> (alive units, units) from one step of ``scripts/dead_units.py``'s output."""
    rows = re.findall(r"^\| (\S+) \| (\d+) of (\d+) \|", report.read_text(), flags=re.MULTILINE)
    return {LABELS.get(name, name): (int(alive), int(units)) for name, alive, units in rows}


def dead_since(series: dict[str, list[tuple[int, float]]]) -> dict[str, int]:
    """layer -> the first reading from which its dead fraction stays at 1 to the end, for layers dead at the end."""
    since = {}
    for layer, points in series.items():
        if not points or points[-1][1] < 1.0:
            continue
        step = points[-1][0]
        for s, value in reversed(points):
            if value < 1.0:
                break
            step = s
        since[layer] = step
    return since


def one_run(folder: Path) -> dict:
    if (folder / "settings.json").is_file():  # SB3
        settings = json.loads((folder / "settings.json").read_text())
        config, seed = "SB3 DQN", settings["seed"]
        series: dict[str, list[tuple[int, float]]] = {}
        with (folder / "dead_units.csv").open() as f:
            weight_mean = []
            for row in csv.DictReader(f):
                series.setdefault(row["layer"], []).append((int(row["step"]), float(row["dead_fraction"])))
                if row["layer"] == "conv1":
                    weight_mean.append((int(row["step"]), float(row["conv1_weight_mean"])))
        with (folder / "episodes.csv").open() as f:
            games = [(int(r["step"]), float(r["return"])) for r in csv.DictReader(f)]
        evaluation = None
    else:
        settings = json.loads((folder / "config.json").read_text())
        config = "ours --bf16" if settings.get("bf16") else "ours fp32"
        if settings.get("adam_eps", 1e-8) != 1e-8:
            config += f" --adam-eps {settings['adam_eps']:g}"
        seed = settings["seed"]
        tags = read_scalars(folder / "tb")
        series = {tag.split("/", 1)[1]: [p for p in points if p[0] <= STEPS[-1]]
                  for tag, points in tags.items() if tag.startswith("dead_units/")}
        games = tags.get("charts/episodic_return", [])
        weight_mean = [p for p in tags.get("first_layer/weight_mean", []) if p[0] <= STEPS[-1]]
        with (folder / "eval.csv").open() as f:
            evaluation = next((float(r["mean_return"]) for r in csv.DictReader(f) if int(r["step"]) == STEPS[-1]), None)
    alive = {step: alive_counts(folder / f"dead_units_{step}.md") for step in STEPS}
    died = [layer for layer, (count, _) in alive[STEPS[-1]].items() if count == 0]
    warned = [layer for layer, (count, units) in alive[STEPS[-1]].items() if count <= (1 - DEAD_WARNING) * units]
    since = dead_since(series)
    returns = [value for step, value in games if step <= STEPS[-1]][-GAMES:]
    return {"folder": folder.name, "config": config, "seed": seed, "alive": {s: alive[s] for s in STEPS},
            "dead_layers": died, "mostly_dead_layers": warned,
            "dead_since": {layer: since.get(layer) for layer in died},
            "train_return_last_10": float(np.mean(returns)) if returns else None, "eval_250k": evaluation,
            "conv1_dead": series.get("conv1", []), "conv1_weight_mean": weight_mean}


def cell(run: dict, step: int, layer: str = "conv1") -> str:
    count, units = run["alive"][step].get(layer, (None, None))
    return "-" if count is None else f"{count:,} of {units:,}"


def tables(runs: list[dict]) -> str:
    md = ["| configuration | seed | conv1 alive at 150k | conv1 alive at 250k | dead at 250k (no unit alive) | "
          "dead since (live monitor) | >= 90 % dead at 250k | last 10 training games | eval at 250k |",
          "|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        since = ", ".join(f"{layer} {s:,}" if s is not None else f"{layer} -" for layer, s in r["dead_since"].items())
        train = "-" if r["train_return_last_10"] is None else f"{r['train_return_last_10']:.1f}"
        ev = "-" if r["eval_250k"] is None else f"{r['eval_250k']:.1f}"
        md.append(f"| {r['config']} | {r['seed']} | {cell(r, STEPS[0])} | {cell(r, STEPS[1])} | "
                  f"{', '.join(r['dead_layers']) or 'none'} | {since or '-'} | "
                  f"{', '.join(r['mostly_dead_layers']) or 'none'} | {train} | {ev} |")
    md += ["", "| configuration | seeds | dead at 250k | their dead layers | died at (steps) | a layer >= 90 % dead "
           "at 250k |", "|---|---|---|---|---|---|"]
    for config in sorted({r["config"] for r in runs}):
        group = [r for r in runs if r["config"] == config]
        dead = [r for r in group if r["dead_layers"]]
        layers = sorted({layer for r in dead for layer in r["dead_layers"]})
        steps = sorted(min(s for s in r["dead_since"].values() if s is not None) for r in dead
                       if any(s is not None for s in r["dead_since"].values()))
        mostly = [r for r in group if r["mostly_dead_layers"]]
        md.append(f"| {config} | {len(group)} | {len(dead)} | {', '.join(layers) or '-'} | "
                  f"{', '.join(f'{s:,}' for s in steps) or '-'} | {len(mostly)} |")
    return "\n".join(md) + "\n"


def plot(runs: list[dict], path: Path) -> None:
    """conv1's dead share and weight mean against steps, a line per run, a colour per configuration."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    configs = sorted({r["config"] for r in runs})
    colours = dict(zip(configs, plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for ax, key, scale in ((axes[0], "conv1_dead", 100), (axes[1], "conv1_weight_mean", 1)):
        labelled = set()
        for r in runs:
            if r[key]:
                steps, values = zip(*r[key], strict=True)
                ax.plot(steps, np.asarray(values) * scale, color=colours[r["config"]], lw=1,
                        label=None if r["config"] in labelled else r["config"])
                labelled.add(r["config"])
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set(xlabel="environment steps", ylabel="conv1 units dead on the probe batch (%)", ylim=(0, 100.5),
                title="conv1 dead share (live monitor, 128 stored observations)")
    axes[1].set(xlabel="environment steps", ylabel="mean of conv1's weights", title="conv1 weight mean")
    fig.suptitle(f"Pong, {len(runs)} runs to 250k steps, a line per seed", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


TRACED = (("conv1 dead", "dead_units/conv1", "{:.0%}"), ("w mean", "first_layer/weight_mean", "{:+.5f}"),
          ("largest filter sum", "first_layer/unit_sum_max", "{:+.3f}"),
          ("bias mean", "first_layer/bias_mean", "{:+.4f}"),
          ("Adam direction", "first_layer/adam_direction", "{:+.3f}"),
          ("agreement", "first_layer/adam_agreement", "{:.2f}"), ("grad norm max", "losses/grad_norm_max", "{:.2f}"),
          ("TD loss", "losses/td_loss", "{:.4f}"), ("mean Q", "losses/q_values", "{:+.3f}"))


def traces(folder: Path, names: list[str], every: int, start: int) -> str:
    """One table per reading, a column per run: the last value at or before each step ("-" after its last)."""
    tags = {name: read_scalars(folder / name / "tb") for name in names}
    last = max((points[-1][0] for run in tags.values() for points in run.values() if points), default=start)
    steps = range(start, min(last, STEPS[-1]) + 1, every)
    md = [f"# python experiments/seed_deaths.py {folder} --trace {' '.join(names)} --trace-every {every}", ""]
    for label, tag, form in TRACED:
        md += [f"## {label} (`{tag}`)", "", "| step | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
        for step in steps:
            cells = []
            for name in names:
                points = tags[name].get(tag, [])
                before = [v for s, v in points if s <= step]
                ended = not points or step > points[-1][0] + 1_000  # a run stopped early shows no reading after it
                cells.append(form.format(before[-1]) if before and not ended else "-")
            md.append(f"| {step:,} | " + " | ".join(cells) + " |")
        md.append("")
    return "\n".join(md)


def main(args: Args) -> None:
    runs = sorted((one_run(f) for f in sorted(Path(args.folder).iterdir())
                   if f.is_dir() and (f / f"dead_units_{STEPS[-1]}.md").is_file()),
                  key=lambda r: (r["config"], r["seed"]))
    if not runs:
        raise SystemExit(f"error: no run folder in {args.folder} has dead_units_{STEPS[-1]}.md; "
                         "run scripts/dead_units.py on its 250k network first")
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(runs, indent=1) + "\n")
    out.with_suffix(".md").write_text(f"# python experiments/seed_deaths.py {args.folder}\n\n" + tables(runs))
    print(tables(runs))
    plot(runs, out.with_suffix(".png"))
    if args.trace:
        missing = [name for name in args.trace if not (Path(args.folder) / name / "tb").is_dir()]
        if missing:
            raise SystemExit(f"error: no TensorBoard folder for {missing} in {args.folder}; --trace takes our runs' "
                             "folder names")
        out.with_name(out.name + "_traces.md").write_text(traces(Path(args.folder), args.trace, args.trace_every,
                                                                  args.trace_from))


if __name__ == "__main__":
    main(tyro.cli(Args))
