"""Exploration on the Game Boy ROM the tests assemble: DQN against random buttons, unique tiles per episode.

    python benchmarks/pokemon_test_rom.py                   # 3 seeds, 3,000 steps each

No commercial ROM is involved: tests/gameboy_rom.py builds a ROM titled POKEMON RED whose program
keeps a player at Pokemon Red's RAM addresses on 20 x 18 tile maps joined by doors. Each seed
trains ``algos/dqn_pokemon_red.py`` (default rewards) and reports its final greedy evaluation's
``unique_positions``; random play is the same env, the same episode length, uniform buttons.
Results: a table on stdout and ``benchmarks/results/<name>.json``.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from classic_control import machine  # noqa: E402

from dqn_core.envs.pokemon import make_pokemon_env  # noqa: E402
from tests.gameboy_rom import write_test_game  # noqa: E402


@dataclass
class Args:
    seeds: list[int] = field(default_factory=lambda: [1, 2, 3])
    """seeds, one DQN run and one random-play measurement each"""
    total_timesteps: int = 3000
    """DQN training steps per seed"""
    episode_steps: int = 200
    """steps per episode (--max-episode-steps), for DQN and random play alike"""
    eval_episodes: int = 3
    """episodes of each measurement"""
    name: str = "pokemon_test_rom"
    """results file name (benchmarks/results/<name>.json)"""


def random_play(rom: Path, state: Path, steps: int, episodes: int, seed: int) -> float:
    env = make_pokemon_env(str(rom), str(state), seed=seed, max_steps=steps, hold_frames=2, action_frames=4)
    rng = np.random.default_rng(seed)
    counts = []
    for episode in range(episodes):
        env.reset(seed=seed * 1000 + episode)
        info = {}
        for _ in range(steps):
            *_, info = env.step(int(rng.integers(env.action_space.n)))
        counts.append(info["episode"]["unique_positions"])
    env.close()
    return float(np.mean(counts))


if __name__ == "__main__":
    args = tyro.cli(Args)
    folder = Path(tempfile.mkdtemp(prefix="dqn_pokemon_"))
    rom, state = write_test_game(folder)
    rows = []
    for seed in args.seeds:
        cmd = [sys.executable, "algos/dqn_pokemon_red.py", "--rom", str(rom), "--state", str(state),
               "--hold-frames", "2", "--action-frames", "4", "--max-episode-steps", str(args.episode_steps),
               "--total-timesteps", str(args.total_timesteps), "--learning-starts", "500", "--buffer-size", "5000",
               "--exploration-fraction", "0.5", "--target-network-frequency", "200", "--train-frequency", "2",
               "--eval-freq", "0", "--eval-episodes", str(args.eval_episodes), "--seed", str(seed), "--device", "cpu",
               "--output-dir", str(folder), "--run-name", f"seed{seed}"]
        start = time.time()
        subprocess.run(cmd, cwd=ROOT, env=dict(os.environ, OMP_NUM_THREADS="1"), check=True, capture_output=True)
        wall = time.time() - start
        with (folder / f"seed{seed}" / "eval_extras.csv").open() as f:
            trained = float(list(csv.DictReader(f))[-1]["unique_positions"])
        rand = random_play(rom, state, args.episode_steps, args.eval_episodes, seed)
        print(f"seed {seed}: DQN {trained:.1f} unique tiles, random {rand:.1f} ({wall:.0f} s)", flush=True)
        rows.append({"seed": seed, "dqn_unique_positions": trained, "random_unique_positions": rand,
                     "wall_s": round(wall, 1), "command": " ".join(cmd[1:])})
    dqn, rand = [r["dqn_unique_positions"] for r in rows], [r["random_unique_positions"] for r in rows]
    print(f"\n| policy | unique tiles in {args.episode_steps} steps, mean +- std over {len(rows)} seeds |\n|---|---|")
    print(f"| DQN, {args.total_timesteps} steps | {np.mean(dqn):.1f} +- {np.std(dqn):.1f} |")
    print(f"| random buttons | {np.mean(rand):.1f} +- {np.std(rand):.1f} |")
    out = ROOT / "benchmarks" / "results" / f"{args.name}.json"
    out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "machine": machine(), "runs": rows},
                              indent=2) + "\n")
    print(f"\nwrote {out}")
