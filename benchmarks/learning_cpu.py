"""Learning-phase speed in steps per CPU second: what one training file's learning costs, measured so that the
number holds when other processes share the cores (wall time does not).

    python benchmarks/learning_cpu.py --name atari100k_speed --learning-starts 1600 --learning-steps 2000 \\
        --variant "rainbow_der: algos/rainbow_atari.py --network data-efficient --train-frequency 1" \\
                  "dqn_every_step: algos/dqn_atari.py --train-frequency 1"

A variant named ``<name>@<folder>`` runs from another checkout of this project, e.g. the commit before a change
(``git worktree add /tmp/before HEAD~1``; its own ``dqn_core`` is first on the path), so that the two commits
alternate in one run on one machine::

    python benchmarks/learning_cpu.py --repeats 3 --variant "before@/tmp/before: algos/dqn_atari.py" \
        "after: algos/dqn_atari.py"

For each variant, ``--repeats`` times (the variants alternate): two runs with the same seed and one torch thread,
one that stops ``--first-steps`` after learning starts and one that goes on for ``--learning-steps`` more. The
learning phase's cost is the difference of the two runs' CPU times (user + system); start-up, the random steps
before learning and the final one-game evaluation (capped at ``--eval-max-steps``) are in both and cancel.
Also kept: each long run's wall time and its own "sps while learning" line, which do depend on what else runs.
Steps per CPU second equal wall steps per second on an idle core, before what the second core adds.
Writes ``benchmarks/results/<name>.json`` (``--output-dir``) with the machine and the command.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import resource
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))
from classic_control import machine  # noqa: E402

from dqn_core.checkpoint import load_checkpoint  # noqa: E402

# flags every measured run gets: no evaluation or checkpoint inside the measured steps, a short final game
QUIET = ["--eval-freq", "0", "--eval-episodes", "1", "--checkpoint-freq", "0"]


@dataclass
class Args:
    variant: tuple[str, ...]
    """'<name>[@<checkout folder>]: <training file> [flags...]', one per variant measured (no folder: this one)"""
    name: str = "learning_cpu"
    """results file: <output-dir>/<name>.json"""
    output_dir: str = str(ROOT / "benchmarks" / "results")
    """folder of the results file"""
    learning_starts: int = 1_600
    """random steps before learning (--learning-starts of every run)"""
    first_steps: int = 4
    """steps the short run takes after learning starts (at least one update)"""
    learning_steps: int = 2_000
    """learning steps measured: the long run takes these beyond the short one"""
    repeats: int = 2
    """measurements per variant"""
    seed: int = 1
    """seed of every run"""
    eval_max_steps: int = 500
    """step cap of the final evaluation game of both runs"""


def run_once(argv: list[str], tree: Path, out: Path) -> dict:
    """Runs ``python <argv>`` in ``tree`` (its own dqn_core first on the path) with one torch thread; returns its
    CPU and wall seconds, its "sps while learning" and a hash of its final Q-network's weights."""
    cmd = [sys.executable, *argv, "--output-dir", str(out), "--run-name", "r"]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(tree))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.time()
    done = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.time() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        sys.exit(f"{shlex.join(cmd)} failed in {tree}:\n{done.stderr[-2000:]}")
    learning = re.search(r"([\d.]+) sps while learning", done.stdout + done.stderr)
    weights = load_checkpoint(out / "r" / "final_model.pt")["q_network"]
    digest = hashlib.sha256(b"".join(v.contiguous().numpy().tobytes() for v in weights.values())).hexdigest()[:16]
    return {"cpu_s": (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime), "wall_s": wall,
            "sps_while_learning_wall": float(learning.group(1)) if learning else None, "weights_sha256": digest}


def parse_variant(spec: str) -> tuple[str, Path, list[str]]:
    """'<name>[@<folder>]: <file> [flags...]' -> (name, the checkout it runs in, argv)."""
    label, sep, command = spec.partition(":")
    name, _, folder = label.partition("@")
    tree = Path(folder.strip()).resolve() if folder.strip() else ROOT
    argv = shlex.split(command)
    if not sep or not name.strip() or not argv or not (tree / argv[0]).is_file():
        sys.exit(f"--variant {spec!r}: write it as '<name>[@<checkout folder>]: <training file in that folder, "
                 f"default {ROOT}> [flags...]'")
    return name.strip(), tree, argv


if __name__ == "__main__":
    args = tyro.cli(Args)
    variants = {name: (tree, argv) for name, tree, argv in map(parse_variant, args.variant)}
    rows: dict[str, list[dict]] = {name: [] for name in variants}
    for repeat in range(args.repeats):
        for name, (tree, argv) in variants.items():
            common = [*argv, *QUIET, "--seed", str(args.seed), "--learning-starts", str(args.learning_starts),
                      "--eval-max-steps", str(args.eval_max_steps)]
            short_total = args.learning_starts + args.first_steps
            with tempfile.TemporaryDirectory() as tmp:
                short = run_once([*common, "--total-timesteps", str(short_total)], tree, Path(tmp) / "short")
                long = run_once([*common, "--total-timesteps", str(short_total + args.learning_steps)], tree,
                                Path(tmp) / "long")
            cpu = long["cpu_s"] - short["cpu_s"]
            row = {"repeat": repeat, "learning_cpu_s": round(cpu, 2),
                   "learning_sps_cpu": round(args.learning_steps / cpu, 1),
                   "ms_per_step_cpu": round(1000 * cpu / args.learning_steps, 2),
                   "long_run_wall_s": round(long["wall_s"], 1),
                   "sps_while_learning_wall": long["sps_while_learning_wall"], "weights_sha256": long["weights_sha256"]}
            rows[name].append(row)
            print(name, row, flush=True)
    summary = {name: {"command": shlex.join(variants[name][1]), "tree": str(variants[name][0]),
                      "learning_sps_cpu": [r["learning_sps_cpu"] for r in runs],
                      "ms_per_step_cpu": [r["ms_per_step_cpu"] for r in runs]} for name, runs in rows.items()}
    out = Path(args.output_dir) / f"{args.name}.json"
    out.write_text(json.dumps({"command": "python benchmarks/learning_cpu.py " + shlex.join(sys.argv[1:]),
                               "machine": machine(), "load": os.getloadavg(), "args": vars(args), "summary": summary,
                               "runs": rows}, indent=1) + "\n")
    print("\n| variant | learning steps per CPU second | ms per step |\n|---|---|---|")
    for name, s in summary.items():
        rates, costs = (" / ".join(map(str, s[key])) for key in ("learning_sps_cpu", "ms_per_step_cpu"))
        print(f"| {name} | {rates} | {costs} |")
    print(f"wrote {out}")
