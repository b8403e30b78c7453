"""Atari env throughput with random actions: our wrapper chain vs SB3 vs gymnasium vs raw ALE.

    python benchmarks/env_throughput.py
    python benchmarks/env_throughput.py --games Pong --steps 5000

Agent steps per second (each is 4 emulator frames), single process, one core:

- ours: ``dqn_core.envs.atari.make_atari_env`` (noop reset, max-and-skip 4, episodic life, fire reset,
  84x84 grayscale, clip, frame stack 4), on ``<Game>NoFrameskip-v4``;
- sb3: ``stable_baselines3.common.env_util.make_atari_env`` (``AtariWrapper``) + ``VecFrameStack(4)``;
- gymnasium: ``AtariPreprocessing(frame_skip=4, noop_max=30, terminal_on_life_loss=True)``
  + ``FrameStackObservation(4)`` on ``<Game>NoFrameskip-v4``;
- raw: ``ALE/<Game>-v5`` with its native ``frameskip=4`` and no sticky actions, RGB observations
  and no preprocessing at all: the ceiling.

Then the floor: what the preprocessing itself costs per agent step, timed on a real frame (the
second screen fetch for the max, the max, grayscale, the 84x84 area resize, the stack copy). Added
to the raw step, it gives the most any pipeline with this exact preprocessing could reach, even
with no Python overhead at all: ``best possible / raw``.

Writes ``benchmarks/results/env_throughput.json``.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import ale_py
import cv2
import gymnasium as gym
import numpy as np
import tyro

from dqn_core.envs.atari import make_atari_env

sys.path.insert(0, str(Path(__file__).resolve().parent))
from classic_control import machine  # noqa: E402

gym.register_envs(ale_py)


@dataclass
class Args:
    games: list[str] = field(default_factory=lambda: ["Pong", "Breakout"])
    """ALE game names"""
    steps: int = 20_000
    """agent steps timed per pipeline (after 200 warm-up steps)"""
    repeats: int = 3
    """timed passes per pipeline; the best is reported (the least disturbed by other load)"""


def gym_loop(env: gym.Env, steps: int, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    n = env.action_space.n
    for _ in range(200):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(n)))
        if terminated or truncated:
            env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(n)))
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def vec_loop(venv, steps: int, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    venv.seed(seed)
    venv.reset()
    n = venv.action_space.n
    for _ in range(200):
        venv.step(rng.integers(n, size=1))
    start = time.perf_counter()
    for _ in range(steps):
        venv.step(rng.integers(n, size=1))  # VecEnvs reset themselves
    return steps / (time.perf_counter() - start)


def pipelines(game: str):
    v4 = f"{game}NoFrameskip-v4"
    yield "ours", lambda steps: gym_loop(make_atari_env(v4, seed=0), steps)
    try:
        from stable_baselines3.common.env_util import make_atari_env as sb3_make_atari_env
        from stable_baselines3.common.vec_env import VecFrameStack

        yield "sb3", lambda steps: vec_loop(VecFrameStack(sb3_make_atari_env(v4, n_envs=1, seed=0), 4), steps)
    except ImportError:
        print("stable-baselines3 not installed (pip install -e '.[bench]'): skipping sb3")

    def gymnasium_pipeline(steps):
        env = gym.wrappers.AtariPreprocessing(gym.make(v4), frame_skip=4, noop_max=30, terminal_on_life_loss=True)
        return gym_loop(gym.wrappers.FrameStackObservation(env, 4), steps)

    yield "gymnasium", gymnasium_pipeline
    yield "raw", lambda steps: gym_loop(gym.make(f"ALE/{game}-v5", frameskip=4, repeat_action_probability=0.0), steps)


def per_call_us(fn, calls: int = 5000) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - start) / calls * 1e6


def preprocessing_us(game: str) -> dict[str, float]:
    """Microseconds per agent step that the preprocessing adds on top of a raw v5 step."""
    env = gym.make(f"{game}NoFrameskip-v4")
    env.reset(seed=0)
    for _ in range(300):  # a frame from the middle of play, not the title screen
        env.step(int(env.action_space.sample()))
    ale, a, b = env.unwrapped.ale, env.unwrapped.ale.getScreenRGB(), env.unwrapped.ale.getScreenRGB()
    gray = cv2.cvtColor(np.maximum(a, b), cv2.COLOR_RGB2GRAY)
    small = np.zeros((4, 84, 84), np.uint8)
    return {
        "second_screen_fetch": per_call_us(lambda: ale.getScreenRGB(b)),
        "max_of_two_frames": per_call_us(lambda: np.maximum(a, b)),
        "grayscale": per_call_us(lambda: cv2.cvtColor(a, cv2.COLOR_RGB2GRAY)),
        "area_resize_84": per_call_us(lambda: cv2.resize(gray, (84, 84), interpolation=cv2.INTER_AREA)),
        "stack_copy": per_call_us(lambda: np.concatenate((small[1:], small[:1]))),
    }


if __name__ == "__main__":
    args = tyro.cli(Args)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    rows = []
    for game in args.games:
        for name, bench in pipelines(game):
            sps = max(bench(args.steps) for _ in range(args.repeats))
            rows.append({"game": game, "pipeline": name, "agent_steps_per_s": round(sps)})
            print(rows[-1], flush=True)
    print("\n| game | ours | sb3 | gymnasium | raw ALE (v5, frameskip 4) | ours / sb3 | ours / raw |")
    print("|---|---|---|---|---|---|---|")
    for game in args.games:
        r = {row["pipeline"]: row["agent_steps_per_s"] for row in rows if row["game"] == game}
        ratio = f"{r['ours'] / r['sb3']:.2f}x" if "sb3" in r else "-"
        print(f"| {game} | {r['ours']} | {r.get('sb3', '-')} | {r['gymnasium']} | {r['raw']} | {ratio} | "
              f"{r['ours'] / r['raw']:.0%} |")
    floors = []
    print("\n| game | raw step (us) | + preprocessing (us) | best possible / raw | ours / raw |")
    print("|---|---|---|---|---|")
    for game in args.games:
        r = {row["pipeline"]: row["agent_steps_per_s"] for row in rows if row["game"] == game}
        costs = preprocessing_us(game)
        raw_us, extra_us = 1e6 / r["raw"], sum(costs.values())
        best = raw_us / (raw_us + extra_us)
        floors.append({"game": game, "raw_step_us": round(raw_us, 1), "preprocessing_us": {
            k: round(v, 1) for k, v in costs.items()}, "best_possible_over_raw": round(best, 3)})
        print(f"| {game} | {raw_us:.0f} | {extra_us:.0f} ({', '.join(f'{k} {v:.0f}' for k, v in costs.items())}) | "
              f"{best:.0%} | {r['ours'] / r['raw']:.0%} |")
    out = Path(__file__).resolve().parent / "results" / "env_throughput.json"
    out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "machine": machine(), "rows": rows,
                               "preprocessing_floor": floors}, indent=2) + "\n")
    print(f"\nwrote {out}")
