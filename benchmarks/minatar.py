"""MinAtar runs of a sweep beside the published DQN curve: per seed, both protocols, and the speed.

    python scripts/sweep.py algos/dqn_minatar.py --env-id MinAtar/Breakout-v0 --seed 1 2 \\
        --total-timesteps 1000000 --eval-freq 100000 --eval-episodes 20 --checkpoint-freq 250000 \\
        --output-dir sweeps --name minatar_dqn_breakout_1M --max-concurrent 2
    python benchmarks/minatar.py sweeps/minatar_dqn_breakout_1M --name minatar_dqn_breakout_1M

For each finished run (a trial folder with ``final_model.pt``; with ``--unfinished`` also the others,
up to their last evaluation) it reports, at the last evaluation
step: the mean return of the last 100 training episodes before it, with exploration on (the
protocol of MinAtar's published curves: a moving average over 100 episodes, epsilon 0.1 by then),
the greedy evaluation (``eval.csv``), and the run's wall time and steps per second (the last line
of the trial's log; for a resumed run that line times the part after the last resume, and
``wall_from_step`` says from which step). Beside them, the published DQN value at the same frame
count, read off the MinAtar README's learning curves (``img/learning_curves.gif``,
kenjyoung/MinAtar; 30 seeds). Writes ``benchmarks/results/<--name>.json`` with the machine it ran
on, and ``<--name>.png`` beside it: per env, each run's two curves and the published values.

``--include`` adds the runs of earlier results files (this script's JSON) to the table and the plot, so that seeds run
in several sweeps, some of whose folders are gone, are read together:

    python benchmarks/minatar.py sweeps/minatar_dqn_seed3 --name minatar_dqn_3seeds_1M \
        --include benchmarks/results/minatar_dqn_breakout_1M.json benchmarks/results/minatar_dqn_si_asterix_1M.json

Then, per env and algorithm with finished runs, the mean and the standard deviation over seeds (``numpy.std``,
ddof 0) of both returns at the last evaluation step they share, beside the published value (``per_env`` in the JSON).
"""

from __future__ import annotations

import csv
import json
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from aggregate import training_returns, windowed  # noqa: E402
from classic_control import machine, pyplot  # noqa: E402

# DQN's moving average of training returns over 100 episodes, read by eye off the published curves (their y-axis
# ticks are 5 to 50 apart; read to about +-1, Asterix at 1M to about +-3: its curve climbs steeply there), at 1M and 5M
# frames. Seaquest's curve predates the package's 1.0.11 fix.
PUBLISHED = {"MinAtar/Breakout-v0": {1_000_000: 9.3, 5_000_000: 10.0},
             "MinAtar/SpaceInvaders-v0": {1_000_000: 33.0, 5_000_000: 43.0},
             "MinAtar/Asterix-v0": {1_000_000: 8.0, 5_000_000: 17.0},
             "MinAtar/Freeway-v0": {1_000_000: 48.0, 5_000_000: 50.0},
             "MinAtar/Seaquest-v0": {1_000_000: 1.0, 5_000_000: 20.0}}
READ_ERROR = {("MinAtar/Asterix-v0", 1_000_000): 3.0}  # the reading's precision where it is not +-1
SPEED = re.compile(r"trained (\d+) steps in ([\d.]+) s \((\d+) sps; (\d+) sps while learning\)")
RESUMED = re.compile(r"^resumed from .* at step (\d+):", re.MULTILINE)


@dataclass
class Args:
    sweeps: tyro.conf.Positional[list[str]]
    """sweep folders (each with runs/ and logs/)"""
    name: str = "minatar"
    """results file name (<output-dir>/<name>.json)"""
    output_dir: str = str(ROOT / "benchmarks" / "results")
    """folder of the results file and its plot"""
    window: int = 100
    """training episodes in the moving average (the paper's 100)"""
    unfinished: bool = False
    """also report runs that have not finished (no final_model.pt), up to their last evaluation"""
    include: list[str] = field(default_factory=list)
    """results files of earlier sweeps (benchmarks/results/<name>.json) whose runs are added"""
    label: str | None = None
    """the algorithm's name for the runs of the sweep folders given here (None: their --exp-name), so that two
    settings of one training file are two rows; included runs keep theirs"""
    envs: list[str] = field(default_factory=list)
    """only the runs on these env ids, e.g. MinAtar/Breakout-v0 (default: all)"""


def summarize(trial: Path, logs: Path, window: int) -> dict:
    config = json.loads((trial / "config.json").read_text())
    with (trial / "eval.csv").open() as f:
        rows = list(csv.DictReader(f))
    steps = np.array([int(r["step"]) for r in rows])
    train = windowed(*training_returns(trial), steps, window)
    log = (logs / f"{trial.name}.log").read_text() if (logs / f"{trial.name}.log").is_file() else ""
    speed = SPEED.findall(log)
    result = {"env_id": config["env_id"], "algo": config["exp_name"], "seed": config["seed"], "run": trial.name,
              "steps": steps.tolist(), "train_return": [round(float(x), 3) for x in train],
              "eval_return": [float(r["mean_return"]) for r in rows], "eval_episodes": int(rows[-1]["episodes"])}
    if speed:
        total, seconds, sps, learning_sps = speed[-1]
        result.update(wall_s=float(seconds), sps=int(sps), learning_sps=int(learning_sps))
        resumed = RESUMED.findall(log)
        if resumed:  # the log's last line times only the part after the last resume
            result["wall_from_step"] = int(resumed[-1])
    published = PUBLISHED.get(config["env_id"], {}).get(int(steps[-1]))
    if published is not None:
        result["published_train_return"] = published
    return result


def per_env_summary(runs: list[dict]) -> list[dict]:
    """Mean and std over the finished runs of each (env, algorithm) at the last evaluation step they all reached."""
    rows = []
    for env_id, algo in sorted({(r["env_id"], r["algo"]) for r in runs if r["finished"]}):
        group = sorted((r for r in runs if r["finished"] and (r["env_id"], r["algo"]) == (env_id, algo)),
                       key=lambda r: r["seed"])
        step = min(r["steps"][-1] for r in group)
        at = [r["steps"].index(step) for r in group]
        train = [r["train_return"][i] for r, i in zip(group, at, strict=True)]
        greedy = [r["eval_return"][i] for r, i in zip(group, at, strict=True)]
        row = {"env_id": env_id, "algo": algo, "step": step, "seeds": [r["seed"] for r in group], "train": train,
               "train_mean": round(float(np.mean(train)), 2), "train_std": round(float(np.std(train)), 2),
               "eval": greedy, "eval_mean": round(float(np.mean(greedy)), 2),
               "eval_std": round(float(np.std(greedy)), 2)}
        if step in PUBLISHED.get(env_id, {}):
            row["published"] = PUBLISHED[env_id][step]
        rows.append(row)
    return rows


if __name__ == "__main__":
    args = tyro.cli(Args)
    runs = []
    for sweep in args.sweeps:
        folder = Path(sweep).expanduser()
        for trial in sorted((folder / "runs").iterdir()):
            finished = (trial / "final_model.pt").is_file()
            if (finished or args.unfinished) and (trial / "eval.csv").is_file():
                run = {**summarize(trial, folder / "logs", args.window), "finished": finished}
                runs.append({**run, "algo": args.label or run["algo"]})
    for earlier in args.include:
        runs += [run for run in json.loads(Path(earlier).read_text())["runs"] if run["finished"] or args.unfinished]
    if args.envs:
        runs = [run for run in runs if run["env_id"] in args.envs]
    if not runs:
        which = "" if args.unfinished else "finished "
        on = f" on {', '.join(args.envs)}" if args.envs else ""
        sys.exit(f"no {which}runs with evaluations{on} under {', '.join(args.sweeps)}/runs")
    for run in runs:
        print(f"{run['algo']} {run['env_id']} seed {run['seed']} at {run['steps'][-1]}: training return "
              f"{run['train_return'][-1]:.2f} (published {run.get('published_train_return', '-')}), greedy "
              f"{run['eval_return'][-1]:.2f} over {run['eval_episodes']}; {run.get('learning_sps', '-')} sps learning")
    per_env = per_env_summary(runs)
    for row in per_env:
        print(f"{row['algo']} {row['env_id']} at {row['step']}, {len(row['seeds'])} seeds: training return "
              f"{row['train_mean']:.2f} +- {row['train_std']:.2f} (published {row.get('published', '-')}), greedy "
              f"{row['eval_mean']:.2f} +- {row['eval_std']:.2f}")
    out = Path(args.output_dir).expanduser() / f"{args.name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    source = "kenjyoung/MinAtar img/learning_curves.gif (DQN, 30 seeds), read by eye to about +-1"
    out.write_text(json.dumps({"machine": machine(), "window": args.window, "published": source, "runs": runs,
                               "per_env": per_env, "command": "python benchmarks/minatar.py " + " ".join(sys.argv[1:])},
                              indent=1) + "\n")
    print(f"wrote {out}")
    plt = pyplot()
    envs = sorted({run["env_id"] for run in runs})
    seeds, algos = sorted({run["seed"] for run in runs}), sorted({run["algo"] for run in runs})
    fig, axes = plt.subplots(len(envs), 2, figsize=(10, 3.6 * len(envs)), squeeze=False)
    for row, env_id in zip(axes, envs, strict=True):
        for ax, key, title in ((row[0], "train_return", f"training return, last {args.window} episodes"),
                               (row[1], "eval_return", "greedy evaluation return")):
            for run in sorted((r for r in runs if r["env_id"] == env_id), key=lambda r: (r["algo"], r["seed"])):
                # one colour per seed and one line style per training file, the same in every panel
                colour = f"C{seeds.index(run['seed']) % 10}"
                style = ("-", "--", ":", "-.")[algos.index(run["algo"]) % 4]
                ax.plot(run["steps"], run[key], marker="o", markersize=3, color=colour, linestyle=style,
                        label=f"{run['algo']} seed {run['seed']}")
            if key == "train_return":
                marks = sorted(PUBLISHED.get(env_id, {}).items())
                shown = [(step, value) for step, value in marks if step <= max(max(r["steps"]) for r in runs)]
                if shown:
                    error = [READ_ERROR.get((env_id, step), 1.0) for step, _ in shown]
                    ax.errorbar(*zip(*shown, strict=True), yerr=error, fmt="k*", markersize=10, capsize=4,
                                label="MinAtar paper's DQN (read off its curve; bar: reading precision)")
            ax.set_title(f"{env_id}: {title}", fontsize=9)
            ax.set_xlabel("frames (= agent steps)")
            ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
            ax.set_ylabel("return")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=100)
    print(f"wrote {out.with_suffix('.png')}")
