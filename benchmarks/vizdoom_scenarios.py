"""A trained ViZDoom scenario, seed by seed: its learning curve, a fresh test, and a test on a sibling scenario.

    python benchmarks/vizdoom_scenarios.py --runs ~/dqn_runs/vizdoom/defend_seed1 ~/dqn_runs/vizdoom/defend_seed2 \
        --transfer VizdoomDefendLine-v1 --name vizdoom_defend_center

Nothing is trained here. For each run folder of ``algos/dqn_vizdoom.py`` (one per seed) it reads the
greedy evaluations of ``eval.csv``, then plays its ``final_model.pt`` (``--model-file``) greedily for ``--episodes``
whole episodes on new seeds: on the scenario it was trained on, and on ``--transfer``, a scenario
with the same buttons that the agent never saw (the source document's "scenario overfitting" row).
A random policy plays both as well. Writes ``benchmarks/results/<name>.json`` and a curve
``benchmarks/results/<name>.png`` (mean +- std over the seeds' evaluations, the random row dashed).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from classic_control import machine, pyplot  # noqa: E402
from vizdoom_basic import read_ours  # noqa: E402
from vizdoom_random import random_returns  # noqa: E402

from dqn_core.envs.common import wrapper_chain  # noqa: E402
from dqn_core.envs.vizdoom import ButtonActions  # noqa: E402
from dqn_core.evaluation import evaluate  # noqa: E402
from dqn_core.experiment import env_for_model, load_model  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


@dataclass
class Args:
    runs: list[str] = field(default_factory=list)
    """run folders of algos/dqn_vizdoom.py on one scenario, one per seed"""
    transfer: str | None = None
    """a scenario with the same buttons to test the trained models on (None: none)"""
    episodes: int = 50
    """whole episodes per test, >= 1"""
    seed: int = 50_000
    """seed of the tests' games (training used seeds 1, 2, ...; its own evaluations seed + 10,000)"""
    model_file: str = "final_model.pt"
    """which model of each run folder to test (best_model/best_model.pt: the best evaluation's)"""
    name: str = "vizdoom_scenario"
    """results file name (benchmarks/results/<name>.json and .png)"""


def read_run(folder: Path) -> dict:
    """A run's evaluations (``vizdoom_basic.read_ours``) with the scenario and frame skip it trained on."""
    config = json.loads((folder / "config.json").read_text())
    return {**read_ours(folder), "env_id": config["env_id"], "frame_skip": config["frame_skip"]}


class CountActions(gym.Wrapper):
    """Counts the actions played, to show what a greedy policy does (a turn in place, say)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.counts = np.zeros(env.action_space.n, dtype=np.int64)

    def step(self, action):
        self.counts[int(action)] += 1
        return self.env.step(action)


def test(model: Path, env_id: str, episodes: int, seed: int) -> dict:
    cpu = torch.device("cpu")
    q_network, saved = load_model(model, cpu)
    env = CountActions(env_for_model(model, saved, env_id, seed=seed))
    result = evaluate(env, q_network, episodes, cpu, seed=seed)
    env.close()
    actions = next(w for w in wrapper_chain(env) if isinstance(w, ButtonActions)).meanings
    share = {a: round(float(c / env.counts.sum()), 3) for a, c in zip(actions, env.counts, strict=True)}
    return {"env_id": env_id, "mean_return": float(np.mean(result.returns)),
            "std_return": float(np.std(result.returns)), "mean_length": float(np.mean(result.lengths)),
            "episodes": episodes, "action_share": share}


if __name__ == "__main__":
    args = tyro.cli(Args)
    if not args.runs:
        sys.exit("give the run folders with --runs")
    runs = [read_run(Path(p).expanduser()) for p in args.runs]
    env_id, frame_skip = runs[0]["env_id"], runs[0]["frame_skip"]
    scenarios = [env_id] + ([args.transfer] if args.transfer else [])
    for run, folder in zip(runs, args.runs, strict=True):
        model = Path(folder).expanduser() / args.model_file
        run["tests"] = [test(model, s, args.episodes, args.seed) for s in scenarios]
    random_rows = [random_returns(s, frame_skip, args.episodes, args.seed) for s in scenarios]

    print(f"| {env_id} | " + " | ".join(f"{s} steps" for s in runs[0]["steps"]) + " |")
    print("|---|" + "---|" * len(runs[0]["steps"]))
    for r in runs:
        print(f"| seed {r['seed']} | " + " | ".join(f"{m:.1f} +- {s:.1f}" for m, s in zip(r["mean"], r["std"],
                                                                                         strict=True)) + " |")
    print(f"\n| test ({args.episodes} episodes, seed {args.seed}) | " + " | ".join(scenarios) + " |")
    print("|---|" + "---|" * len(scenarios))
    for r in runs:
        cells = [f"{t['mean_return']:.2f} +- {t['std_return']:.2f} (actions {t['action_share']})" for t in r["tests"]]
        print(f"| trained, seed {r['seed']} | " + " | ".join(cells) + " |")
    print("| random | " + " | ".join(f"{t['mean_return']:.2f} +- {t['std_return']:.2f}" for t in random_rows) + " |")

    out = RESULTS / f"{args.name}.json"
    out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "machine": machine(), "runs": runs,
                               "random": random_rows}, indent=2) + "\n")
    plt = pyplot()
    steps = runs[0]["steps"]
    means = np.array([r["mean"] for r in runs])
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(steps, means.mean(axis=0), marker="o", color="C0", label=f"dqn_vizdoom.py, mean of {len(runs)} seeds")
    ax.fill_between(steps, means.mean(axis=0) - means.std(axis=0), means.mean(axis=0) + means.std(axis=0),
                    color="C0", alpha=0.2)
    for r in runs:
        ax.plot(r["steps"], r["mean"], color="C0", alpha=0.4, linewidth=0.8)
    ax.axhline(random_rows[0]["mean_return"], color="gray", linestyle="--", label="random actions")
    ax.set_xlabel(f"agent steps ({frame_skip} tics each)")
    ax.set_ylabel("greedy eval return")
    ax.set_title(env_id)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=110)
    print(f"wrote {out} and {out.with_suffix('.png')}")
