"""Learning check on classic control: DQN vs Double DQN vs Dueling DQN, several seeds, default budget.

    python benchmarks/classic_control.py                          # CartPole-v1 and Acrobot-v1, 3 seeds
    python benchmarks/classic_control.py --envs CartPole-v1 --algos dqn_cartpole \
        --extra-args=--bf16 --name cartpole_bf16

Each run is the training file with its defaults (500k steps, CleanRL's CartPole settings), the
flags in ``--extra-args``, and ``--eval-freq 0`` (or the benchmark's ``--eval-freq``, for curves),
so the number reported is the final greedy evaluation over ``--eval-episodes`` episodes. Runs go
``--jobs`` at a time, each with one torch thread. Results: a markdown table on stdout and
``benchmarks/results/<name>.json`` (per-run returns, wall time, machine).
"""

from __future__ import annotations

import csv
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import torch
import tyro

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Args:
    envs: list[str] = field(default_factory=lambda: ["CartPole-v1", "Acrobot-v1"])
    """classic-control env ids"""
    algos: list[str] = field(default_factory=lambda: ["dqn_cartpole", "double_dqn_cartpole", "dueling_dqn_cartpole"])
    """training files in algos/ (without .py)"""
    seeds: list[int] = field(default_factory=lambda: [1, 2, 3])
    """seeds, one run each"""
    eval_episodes: int = 10
    """greedy episodes of each evaluation (the last one is the number reported)"""
    eval_freq: int = 0
    """steps between evaluations during training, for learning curves (0: only the final one)"""
    jobs: int = 2
    """runs at once (one torch thread each)"""
    extra_args: list[str] = field(default_factory=list)
    """more flags for every run, split at spaces, e.g. --extra-args=--bf16 "--extra-args=--total-timesteps 100000" """
    name: str = "classic_control"
    """results file name (benchmarks/results/<name>.json)"""
    output_dir: str = "/tmp/dqn_benchmarks"
    """where the runs' folders go"""


def machine() -> dict[str, str]:
    cpu = platform.processor()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    # the vector unit torch's CPU kernels use (AVX512 or AVX2 on x86): two VMs with the same "cpu" name can differ
    return {"cpu": cpu, "cores": str(os.cpu_count()), "simd": torch.backends.cpu.get_cpu_capability(),
            "torch": torch.__version__, "python": platform.python_version(), "date": time.strftime("%Y-%m-%d")}


def pyplot():
    """matplotlib's pyplot without a display, or one line naming the extra that installs it."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        sys.exit('the plot needs matplotlib: pip install -e ".[plot]"')
    return plt


def one_run(args: Args, env_id: str, algo: str, seed: int) -> dict:
    run_name = f"{args.name}__{env_id.replace('/', '-')}__{algo}__{seed}"
    cmd = [sys.executable, f"algos/{algo}.py", "--env-id", env_id, "--seed", str(seed),
           "--eval-freq", str(args.eval_freq), "--eval-episodes", str(args.eval_episodes),
           "--output-dir", args.output_dir, "--run-name", run_name,
           *(word for extra in args.extra_args for word in extra.split())]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    start = time.time()
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.time() - start
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr[-2000:]}")
    with (Path(args.output_dir) / run_name / "eval.csv").open() as f:
        last = list(csv.DictReader(f))[-1]
    print(f"{env_id:12} {algo:22} seed {seed}: {float(last['mean_return']):8.2f} +- {float(last['std_return']):6.2f}"
          f"  ({wall:.0f} s)", flush=True)
    return {"env_id": env_id, "algo": algo, "seed": seed, "mean_return": float(last["mean_return"]),
            "std_return": float(last["std_return"]), "wall_s": round(wall, 1), "command": " ".join(cmd[1:])}


if __name__ == "__main__":
    args = tyro.cli(Args)
    jobs = [(e, a, s) for e in args.envs for a in args.algos for s in args.seeds]
    with ThreadPoolExecutor(args.jobs) as pool:
        runs = list(pool.map(lambda job: one_run(args, *job), jobs))
    print("\n| env | algo | seeds | greedy eval mean +- std over seeds | per seed |\n|---|---|---|---|---|")
    for env_id in args.envs:
        for algo in args.algos:
            means = [r["mean_return"] for r in runs if r["env_id"] == env_id and r["algo"] == algo]
            spread = statistics.pstdev(means) if len(means) > 1 else 0.0
            print(f"| {env_id} | {algo} | {len(means)} | {statistics.mean(means):.2f} +- {spread:.2f} | "
                  f"{', '.join(f'{m:.1f}' for m in means)} |")
    out = ROOT / "benchmarks" / "results" / f"{args.name}.json"
    out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "machine": machine(), "runs": runs},
                              indent=2) + "\n")
    print(f"\nwrote {out}")
