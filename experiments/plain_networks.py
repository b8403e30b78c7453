"""E7: does moving C51 and the noisy layers out of the plain networks change dqn_atari.py's Pong learning phase?

    git worktree add /tmp/before_tree <commit before the change>
    git worktree add /tmp/after_tree <commit of the change>
    python experiments/plain_networks.py /tmp/before_tree /tmp/after_tree --repeats 3

For each tree (its own ``dqn_core``, not the installed one), ``--repeats`` times, alternating the trees: two runs of
``algos/dqn_atari.py`` on PongNoFrameskip-v4 with the same seed, one that stops right after learning starts
(``--learning-starts`` steps of random play, then 4 steps and one update) and one that goes on for
``--learning-steps`` more. The learning phase's
cost is the difference of the two runs' CPU time (user + system, one torch thread), so it holds when other processes
share the cores, as wall time does not; both runs end with the same one-episode evaluation, which cancels. Also
reported: each run's own "sps while learning" (wall time) and a hash of the final Q-network's weights, equal in both
trees when they compute the same numbers. Writes ``experiments/results/plain_networks_pong.json``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))
from classic_control import machine  # noqa: E402
from learning_cpu import run_once  # noqa: E402


@dataclass
class Args:
    trees: tyro.conf.Positional[tuple[str, ...]]
    """checkouts to compare (git worktrees), each run with its own dqn_core"""
    repeats: int = 3
    """measurements per tree, alternating the trees"""
    learning_starts: int = 2_000
    """random steps before learning"""
    learning_steps: int = 3_000
    """steps of the learning phase measured (an update every 4)"""
    seed: int = 1
    """seed of every run"""


def one_run(tree: Path, total: int, args: Args, out: Path) -> dict:
    argv = ["algos/dqn_atari.py", "--seed", str(args.seed), "--total-timesteps", str(total),
            "--learning-starts", str(args.learning_starts), "--eval-freq", "0", "--eval-episodes", "1",
            "--eval-max-steps", "500", "--checkpoint-freq", "0"]
    return run_once(argv, tree, out)


def commit_of(tree: Path) -> str:
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=tree, capture_output=True, text=True,
                          check=True).stdout.strip()


if __name__ == "__main__":
    args = tyro.cli(Args)
    trees = [Path(t).resolve() for t in args.trees]
    results: dict[str, list[dict]] = {commit_of(t): [] for t in trees}
    for repeat in range(args.repeats):
        for tree in trees:
            with tempfile.TemporaryDirectory() as tmp:
                warmup = one_run(tree, args.learning_starts + 4, args, Path(tmp) / "warmup")
                full = one_run(tree, args.learning_starts + args.learning_steps, args, Path(tmp) / "full")
            cpu = full["cpu_s"] - warmup["cpu_s"]
            row = {"repeat": repeat, "learning_cpu_s": round(cpu, 2),
                   "learning_sps_cpu": round(args.learning_steps / cpu, 1),
                   "sps_while_learning_wall": full["sps_while_learning_wall"],
                   "weights_sha256": full["weights_sha256"]}
            results[commit_of(tree)].append(row)
            print(commit_of(tree), row, flush=True)
    summary = {commit: {"learning_sps_cpu": [r["learning_sps_cpu"] for r in rows],
                        "weights_sha256": sorted({r["weights_sha256"] for r in rows})}
               for commit, rows in results.items()}
    out = ROOT / "experiments" / "results" / "plain_networks_pong.json"
    out.write_text(json.dumps({"command": "python experiments/plain_networks.py " + " ".join(sys.argv[1:]),
                               "machine": machine(), "args": vars(args), "summary": summary, "runs": results},
                              indent=1) + "\n")
    print(json.dumps(summary, indent=1))
