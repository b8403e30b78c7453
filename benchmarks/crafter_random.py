"""Uniform random play on Crafter through our adapter: each achievement's success rate and the score.

    python benchmarks/crafter_random.py --steps 100000

The paper's random row (Hafner 2021) is a Crafter score of 1.6 %, over the episodes of 1M random
steps. This plays ``--steps`` steps of ``dqn/Crafter-v0`` (the env ``algos/dqn_crafter.py`` trains
on, without frame stacking) with uniformly random actions, counts every episode that ends within
them, and reports each achievement's success rate (the share of those episodes that unlocked it) and
the score by ``dqn_core.envs.crafter.crafter_score``. It checks the adapter and the score formula against
the published number, and it gives the random row of the per-achievement table in the README
("Can DQN beat Minecraft?"). Writes ``benchmarks/results/<--name>.json``.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from classic_control import machine  # noqa: E402

from dqn_core.envs.crafter import crafter_score, make_crafter_env, success_rates  # noqa: E402


@dataclass
class Args:
    steps: int = 100_000
    """random steps to play (the paper's random row used 1M)"""
    seed: int = 0
    """seed of the worlds and of the random actions"""
    name: str = "crafter_random"
    """results file name, without .json"""


def main(args: Args) -> dict:
    env = make_crafter_env(args.seed, frame_stack=0)
    rng = np.random.default_rng(args.seed)
    env.reset(seed=args.seed)
    episodes: list[dict[str, float]] = []
    lengths: list[int] = []
    start = time.perf_counter()
    for _ in range(args.steps):
        _, _, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
        if terminated or truncated:
            stats = info["episode"]
            episodes.append({k: float(v) for k, v in stats.items() if k.startswith("achievement_")})
            lengths.append(int(stats["l"]))
            env.reset()
    seconds = time.perf_counter() - start
    if not episodes:
        sys.exit(f"error: no episode ended within --steps {args.steps}; play more steps")
    means = {k: float(np.mean([e[k] for e in episodes])) for k in episodes[0]}
    rates = success_rates(means)
    return {"command": "python " + " ".join(sys.argv), "machine": machine(), "steps": args.steps,
            "seconds": round(seconds, 1), "steps_per_second": round(args.steps / seconds, 1),
            "episodes": len(episodes), "mean_length": round(float(np.mean(lengths)), 1),
            "crafter_score": round(crafter_score(rates), 3),
            "success_rates": {k: round(v, 2) for k, v in rates.items()}}


if __name__ == "__main__":
    args = tyro.cli(Args)
    result = main(args)
    out = ROOT / "benchmarks" / "results" / f"{args.name}.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{result['episodes']} episodes, mean length {result['mean_length']}, Crafter score "
          f"{result['crafter_score']:.2f} % ({result['steps_per_second']:.0f} steps/s); wrote {out}")
