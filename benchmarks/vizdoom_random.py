"""The random-policy row of each ViZDoom scenario: uniform actions over the file's default action set.

    python benchmarks/vizdoom_random.py                 # Basic (frame skips 4 and 12), DefendCenter, HealthGathering

Each scenario is built as algos/dqn_vizdoom.py builds it (each button alone, 84x84 frames), played for
``--episodes`` whole episodes; the return is the game's own. Results: a table and
``benchmarks/results/<name>.json``.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from classic_control import machine  # noqa: E402

from dqn_core.envs.vizdoom import make_vizdoom_env  # noqa: E402


@dataclass
class Args:
    scenarios: list[str] = field(default_factory=lambda: ["VizdoomBasic-v1:12", "VizdoomBasic-v1:4",
                                                          "VizdoomDefendCenter-v1:4", "VizdoomHealthGathering-v1:4"])
    """scenario ids, each with its frame skip after a colon"""
    episodes: int = 100
    """whole episodes per scenario"""
    seed: int = 0
    """seed of the game and of the random actions"""
    name: str = "vizdoom_random"
    """results file name (benchmarks/results/<name>.json)"""


def random_returns(env_id: str, frame_skip: int, episodes: int, seed: int) -> dict:
    """Whole episodes of uniform random actions; the row this script prints for one scenario."""
    env = make_vizdoom_env(env_id, seed=seed, frame_skip=frame_skip)
    rng = np.random.default_rng(seed)
    returns, lengths = [], []
    start = time.time()
    env.reset(seed=seed)
    while len(returns) < episodes:
        _, _, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
        if "episode" in info:
            returns.append(info["episode"]["r"])
            lengths.append(info["episode"]["l"])
        if terminated or truncated:
            env.reset()
    env.close()
    return {"env_id": env_id, "frame_skip": frame_skip, "mean_return": float(np.mean(returns)),
            "std_return": float(np.std(returns)), "episodes": len(returns), "mean_length": float(np.mean(lengths)),
            "wall_s": round(time.time() - start, 1)}


if __name__ == "__main__":
    args = tyro.cli(Args)
    rows = []
    print("| scenario | frame skip | random return, mean +- std | episodes | mean length (agent steps) |\n"
          "|---|---|---|---|---|")
    for item in args.scenarios:
        env_id, _, skip = item.partition(":")
        row = random_returns(env_id, int(skip or 4), args.episodes, args.seed)
        rows.append(row)
        print(f"| {env_id} | {row['frame_skip']} | {row['mean_return']:.2f} +- {row['std_return']:.2f} | "
              f"{row['episodes']} | {row['mean_length']:.1f} |", flush=True)
    out = Path(__file__).resolve().parent / "results" / f"{args.name}.json"
    out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "machine": machine(), "rows": rows},
                              indent=2) + "\n")
    print(f"wrote {out}")
