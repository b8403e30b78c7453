"""Replay memory for Atari: bytes per transition and sample latency, ours vs SB3 vs a naive buffer.

    python benchmarks/replay_memory.py                 # 100k for all three, 1M for ours
    python benchmarks/replay_memory.py --sizes 10000   # quick

For each buffer: fill it to capacity with a stream of 84x84 frames stacked by 4 (episodes of ~1000
steps), then time ``sample(batch)`` *including* the conversion of obs and next_obs to torch tensors,
as a training step uses it. Buffers compared:

- ours: ``dqn_core.replay.buffers.FrameReplayBuffer`` (each frame once, stacks rebuilt at sample time);
- SB3: ``stable_baselines3.common.buffers.ReplayBuffer(optimize_memory_usage=True)`` (a stack per
  transition, next_obs read from the next slot), if stable-baselines3 is installed (``.[bench]``);
- naive: obs and next_obs stacks both stored, gathered with numpy and wrapped with torch.from_numpy.

SB3 and naive need 28 KB and 56 KB per transition, so they only run at sizes that fit in
``--max-gb`` of memory. Writes ``benchmarks/results/replay_memory.json``.
"""

from __future__ import annotations

import gc
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import tyro

from dqn_core.replay.buffers import FrameReplayBuffer

sys.path.insert(0, str(Path(__file__).resolve().parent))
from classic_control import machine  # noqa: E402

FRAME = (84, 84)
K = 4


@dataclass
class Args:
    sizes: list[int] = field(default_factory=lambda: [100_000, 1_000_000])
    """buffer capacities (transitions)"""
    batches: list[int] = field(default_factory=lambda: [32, 256])
    """batch sizes to time"""
    repeats: int = 300
    """samples timed per (buffer, size, batch); the median is reported"""
    max_gb: float = 16.0
    """skip a buffer whose storage would exceed this"""


def stream(n: int, seed: int = 0):
    """(obs, next_obs, action, reward, terminated) of a fake Atari run with ~1000-step episodes."""
    rng = np.random.default_rng(seed)
    pool = rng.integers(0, 256, (1024, *FRAME), dtype=np.uint8)
    stack = np.repeat(pool[:1], K, axis=0)
    for t in range(n):
        frame = pool[(t * 7 + 1) % len(pool)]
        next_stack = np.concatenate((stack[1:], frame[None]))
        done = t % 1000 == 999
        yield stack, next_stack, int(t % 6), float(t % 3 == 0), done
        stack = np.repeat(frame[None], K, axis=0) if done else next_stack


class NaiveBuffer:
    def __init__(self, capacity: int):
        self.obs = np.zeros((capacity, K, *FRAME), np.uint8)
        self.next_obs = np.zeros((capacity, K, *FRAME), np.uint8)
        self.actions = np.zeros(capacity, np.int64)
        self.rewards = np.zeros(capacity, np.float32)
        self.dones = np.zeros(capacity, np.float32)
        self.capacity, self.cursor, self.size = capacity, 0, 0
        self.rng = np.random.default_rng(0)

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.obs, self.next_obs, self.actions, self.rewards, self.dones))

    def add(self, obs, next_obs, action, reward, done):
        i = self.cursor
        self.obs[i], self.next_obs[i] = obs, next_obs
        self.actions[i], self.rewards[i], self.dones[i] = action, reward, done
        self.cursor, self.size = (i + 1) % self.capacity, min(self.size + 1, self.capacity)

    def sample(self, batch: int):
        idx = self.rng.integers(0, self.size, batch)
        return (torch.from_numpy(self.obs[idx]), torch.from_numpy(self.next_obs[idx]),
                torch.from_numpy(self.actions[idx]), torch.from_numpy(self.rewards[idx]))


def build(kind: str, capacity: int):
    if kind == "ours":
        buffer = FrameReplayBuffer(capacity, FRAME, K)
        for obs, nxt, a, r, d in stream(capacity):
            buffer.add(obs, nxt, a, r, d, False)
        return buffer, buffer.nbytes
    if kind == "naive":
        buffer = NaiveBuffer(capacity)
        for obs, nxt, a, r, d in stream(capacity):
            buffer.add(obs, nxt, a, r, d)
        return buffer, buffer.nbytes
    from gymnasium import spaces
    from stable_baselines3.common.buffers import ReplayBuffer

    buffer = ReplayBuffer(capacity, spaces.Box(0, 255, (K, *FRAME), np.uint8), spaces.Discrete(6), device="cpu",
                          optimize_memory_usage=True, handle_timeout_termination=False)
    for obs, nxt, a, r, d in stream(capacity):
        buffer.add(obs[None], nxt[None], np.array([a]), np.array([r]), np.array([d]), [{}])
    nbytes = sum(getattr(buffer, n).nbytes for n in ("observations", "actions", "rewards", "dones", "timeouts"))
    return buffer, nbytes


def per_transition_estimate(kind: str) -> float:
    return {"ours": 7_200, "sb3": K * 84 * 84 + 25, "naive": 2 * K * 84 * 84 + 16}[kind]


def time_sample(buffer, batch: int, repeats: int) -> float:
    for _ in range(10):
        buffer.sample(batch)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        buffer.sample(batch)
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1000)


if __name__ == "__main__":
    args = tyro.cli(Args)
    torch.set_num_threads(1)
    try:
        import stable_baselines3  # noqa: F401

        kinds = ["ours", "sb3", "naive"]
    except ImportError:
        print("stable-baselines3 not installed (pip install -e '.[bench]'): comparing ours and naive only")
        kinds = ["ours", "naive"]
    rows = []
    for capacity in args.sizes:
        for kind in kinds:
            if per_transition_estimate(kind) * capacity / 1e9 > args.max_gb:
                need = per_transition_estimate(kind) * capacity / 1e9
                print(f"{kind:6} {capacity:>9,}: skipped, needs ~{need:.0f} GB")
                continue
            start = time.time()
            buffer, nbytes = build(kind, capacity)
            fill_s = time.time() - start
            row = {"buffer": kind, "capacity": capacity, "bytes_per_transition": round(nbytes / capacity, 1),
                   "total_gb": round(nbytes / 1e9, 2), "fill_s": round(fill_s, 1)}
            for batch in args.batches:
                row[f"sample_ms_batch{batch}"] = round(time_sample(buffer, batch, args.repeats), 3)
            rows.append(row)
            print(row, flush=True)
            del buffer
            gc.collect()
    print("\n| buffer | capacity | bytes / transition | total | "
          + " | ".join(f"sample {b} (ms)" for b in args.batches) + " |")
    print("|---|---|---|---|" + "---|" * len(args.batches))
    for r in rows:
        print(f"| {r['buffer']} | {r['capacity']:,} | {r['bytes_per_transition']:,.0f} | {r['total_gb']} GB | "
              + " | ".join(f"{r[f'sample_ms_batch{b}']:.3f}" for b in args.batches) + " |")
    out = Path(__file__).resolve().parent / "results" / "replay_memory.json"
    out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "machine": machine(), "rows": rows},
                              indent=2) + "\n")
    print(f"\nwrote {out}")
