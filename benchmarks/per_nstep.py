"""Prioritized replay and n-step returns on the frame-once buffer: memory, sample latency, Pong speed.

    python benchmarks/per_nstep.py                       # 1M buffers, then the Pong learning phase
    python benchmarks/per_nstep.py --sizes 100000 --rounds 0

- Memory and latency: each buffer (uniform, n-step 3, prioritized, prioritized with n-step 3) is filled
  to capacity with the Atari-like stream of ``replay_memory.py``, one buffer at a time. Timed, median of
  ``--repeats``: ``sample(batch)`` for the uniform buffers; ``sample(batch, beta)`` followed by
  ``update_priorities`` of that batch for the prioritized ones, as a training step does. Bytes per
  transition include the sum tree.
- Pong learning phase: ``algos/dqn_atari.py``, ``algos/per_dqn_atari.py`` and ``algos/rainbow_atari.py``
  with the settings of ``training_sps.py`` (buffer 10k, batch 32, train every 4, ``--pong-warmup`` steps
  before learning, ``--pong-steps`` timed; Rainbow with its own hyperparameters otherwise),
  ``--rounds`` interleaved rounds, the median reported.

Writes ``benchmarks/results/<--name>.json`` (``per_nstep.json``).
"""

from __future__ import annotations

import gc
import json
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import tyro

from dqn_core.replay.buffers import FrameReplayBuffer
from dqn_core.replay.prioritized import PrioritizedFrameReplayBuffer

sys.path.insert(0, str(Path(__file__).resolve().parent))
from classic_control import machine  # noqa: E402
from replay_memory import FRAME, K, stream  # noqa: E402
from training_sps import ours  # noqa: E402

KINDS = {
    "uniform": (FrameReplayBuffer, {}),
    "n-step 3": (FrameReplayBuffer, {"n_step": 3}),
    "prioritized": (PrioritizedFrameReplayBuffer, {}),  # weights divided by the batch's largest (the default)
    "prioritized, buffer-wide weights": (PrioritizedFrameReplayBuffer, {"weights": "buffer-min"}),
    "prioritized, n-step 3": (PrioritizedFrameReplayBuffer, {"n_step": 3}),
}


@dataclass
class Args:
    sizes: list[int] = field(default_factory=lambda: [1_000_000])
    """buffer capacities (transitions)"""
    batches: list[int] = field(default_factory=lambda: [32, 256])
    """batch sizes to time"""
    repeats: int = 300
    """samples timed per (buffer, batch); the median is reported"""
    rounds: int = 3
    """interleaved rounds of the Pong learning-phase comparison (0: skip it)"""
    pong_warmup: int = 2_000
    """Pong steps before learning starts (not timed)"""
    pong_steps: int = 4_000
    """Pong learning-phase steps timed"""
    name: str = "per_nstep"
    """the results file: benchmarks/results/<name>.json"""


def time_step(buffer, batch: int, repeats: int) -> float:
    """Median ms of one replay step: sample, plus the priority update where there are priorities."""
    prioritized = isinstance(buffer, PrioritizedFrameReplayBuffer)
    errors = torch.randn(batch)
    times = []
    for i in range(repeats + 10):
        start = time.perf_counter()
        if prioritized:
            data = buffer.sample(batch, 0.5)
            buffer.update_priorities(data.indices, errors)
        else:
            buffer.sample(batch)
        if i >= 10:
            times.append(time.perf_counter() - start)
    return float(np.median(times) * 1000)


if __name__ == "__main__":
    args = tyro.cli(Args)
    torch.set_num_threads(1)
    rows = []
    for capacity in args.sizes:
        for name, (cls, kwargs) in KINDS.items():
            start = time.time()
            buffer = cls(capacity, FRAME, K, **kwargs)
            for obs, nxt, a, r, d in stream(capacity):
                buffer.add(obs, nxt, a, r, d, False)
            row = {"buffer": name, "capacity": capacity, "bytes_per_transition": round(buffer.nbytes / capacity, 1),
                   "fill_s": round(time.time() - start, 1)}
            for batch in args.batches:
                row[f"step_ms_batch{batch}"] = round(time_step(buffer, batch, args.repeats), 3)
            rows.append(row)
            print(row, flush=True)
            del buffer
            gc.collect()
    pong = []
    flags = ["--total-timesteps", str(args.pong_warmup + args.pong_steps), "--learning-starts", str(args.pong_warmup)]
    scripts = ("algos/dqn_atari.py", "algos/per_dqn_atari.py", "algos/rainbow_atari.py")
    for round_ in range(args.rounds):
        for script in scripts:
            _, learning = ours(script, *flags, "--buffer-size", "10000")
            pong.append({"round": round_, "script": script, "learning_sps": learning})
            print(pong[-1], flush=True)
    medians = {s: statistics.median(r["learning_sps"] for r in pong if r["script"] == s) for s in scripts} \
        if pong else {}

    print("\n| buffer | capacity | bytes / transition | "
          + " | ".join(f"replay step, batch {b} (ms)" for b in args.batches) + " |")
    print("|---|---|---|" + "---|" * len(args.batches))
    for r in rows:
        print(f"| {r['buffer']} | {r['capacity']:,} | {r['bytes_per_transition']:,.0f} | "
              + " | ".join(f"{r[f'step_ms_batch{b}']:.3f}" for b in args.batches) + " |")
    if medians:
        base = medians["algos/dqn_atari.py"]
        print(f"\nPong learning phase, median of {args.rounds} rounds (steps/s):")
        for script, sps in medians.items():
            print(f"  {script}: {sps:.0f} ({100 * (1 - sps / base):+.1f} % slower than dqn_atari.py)")
    out = Path(__file__).resolve().parent / "results" / f"{args.name}.json"
    out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "machine": machine(), "buffers": rows,
                               "pong_learning_phase": pong, "pong_median_sps": medians}, indent=2) + "\n")
    print(f"\nwrote {out}")
