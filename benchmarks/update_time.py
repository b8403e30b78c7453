"""Time of one Nature-CNN TD update (batch 32) and one batch-1 action, by weight layout and precision.

    python benchmarks/update_time.py

The update is dqn_atari's: target forward, online forward, Huber loss, backward, gradient clip at
10, fused Adam step. Each case builds a fresh network in the same process, warms up 10 times, and
reports the median of 60 updates and of 300 actions (the greedy action of one uint8 frame stack,
as in the training loop). Layouts: NCHW (PyTorch's default) and channels-last, which
``NatureCNN`` uses. Writes ``benchmarks/results/update_time.json``.
"""

from __future__ import annotations

import copy
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from dqn_core.evaluation import greedy_action
from dqn_core.networks import NatureCNN
from dqn_core.td import dqn_loss, td_target

sys.path.insert(0, str(Path(__file__).resolve().parent))
from classic_control import machine  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CPU = torch.device("cpu")


def median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return round(statistics.median(times) * 1e3, 2)


def measure(channels_last: bool, bf16: bool) -> dict:
    torch.manual_seed(0)
    q_network = NatureCNN(6)
    if not channels_last:
        for conv in q_network.modules():
            if isinstance(conv, torch.nn.Conv2d):
                conv.weight.data = conv.weight.data.contiguous()
    target_network = copy.deepcopy(q_network).requires_grad_(False)
    optimizer = torch.optim.Adam(q_network.parameters(), lr=1e-4, fused=True)
    obs = torch.randint(0, 256, (32, 4, 84, 84), dtype=torch.uint8)
    next_obs = torch.randint(0, 256, (32, 4, 84, 84), dtype=torch.uint8)
    actions, rewards, terminated = torch.randint(0, 6, (32,)), torch.randn(32), torch.zeros(32)
    one = np.random.default_rng(0).integers(0, 256, (4, 84, 84), dtype=np.uint8)

    def update() -> None:
        with torch.autocast("cpu", torch.bfloat16, enabled=bf16):
            target = td_target(rewards, terminated, target_network(next_obs), 0.99)
            q_sa = q_network(obs).gather(1, actions.unsqueeze(1)).squeeze(1)
            loss = dqn_loss(q_sa, target, "huber")
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(q_network.parameters(), 10.0)
        optimizer.step()

    for _ in range(10):
        update()
        greedy_action(q_network, one, CPU)
    return {"layout": "channels-last" if channels_last else "NCHW", "update": "bf16 autocast" if bf16 else "fp32",
            "update_ms": median_ms(update, 60), "act_ms": median_ms(lambda: greedy_action(q_network, one, CPU), 300)}


if __name__ == "__main__":
    torch.set_flush_denormal(True)
    rows = [measure(cl, bf16) for bf16 in (False, True) for cl in (False, True)]
    print("| layout | update | batch-32 update (ms) | batch-1 action (ms) |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r['layout']} | {r['update']} | {r['update_ms']} | {r['act_ms']} |")
    out = ROOT / "benchmarks" / "results" / "update_time.json"
    out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "machine": machine(), "rows": rows},
                              indent=2) + "\n")
    print(f"\nwrote {out}")
