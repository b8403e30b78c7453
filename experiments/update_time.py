"""Time of one Nature-CNN TD update (batch 32) and one batch-1 action, by weight layout and precision.

    python experiments/update_time.py              # --rounds N (default 8)

The update is dqn_atari's: target forward, online forward, Huber loss, backward, gradient clip at
10, fused Adam step. Each case builds its own network in the same process and warms up 10 times.
Then the cases take turns, ``--rounds`` rounds of 10 updates and 50 actions each (the greedy
action of one uint8 frame stack, as in the training loop), so that a drift of the machine's speed
hits every case alike; the table gives each case's median over the rounds. Layouts: NCHW
(PyTorch's default) and channels-last, which ``for_speed`` gives ``NatureCNN`` on the CPU. Precisions: fp32, and bf16
autocast over the whole update, as ``--bf16`` does (the network's last layer computes in fp32
even then, ``dqn_core.networks.OutputLinear`` from ``for_speed``; the version of this script at commit dffcc6d,
from before that change, timed the update both ways).
Writes ``experiments/results/update_time.json``.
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
from dqn_core.networks import NatureCNN, for_speed
from dqn_core.run import clip_grad_norm
from dqn_core.td import dqn_loss, td_target

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from classic_control import machine  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CPU = torch.device("cpu")


def block_ms(fn, repeats: int) -> float:
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats * 1e3


PRECISIONS = {"fp32": "fp32", "bf16": "bf16 autocast"}


def case(channels_last: bool, precision: str):
    """The update and the action of one case, as two functions of no arguments, after a warm-up."""
    torch.manual_seed(0)
    q_network = for_speed(NatureCNN(6))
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

    discounts = 0.99 * (1.0 - terminated)

    def update() -> None:
        with torch.autocast("cpu", torch.bfloat16, enabled=precision == "bf16"):
            target = td_target(rewards, discounts, target_network(next_obs))
            q_sa = q_network(obs).gather(1, actions.unsqueeze(1)).squeeze(1)
            loss = dqn_loss(q_sa, target, "huber")
        optimizer.zero_grad()
        loss.backward()
        clip_grad_norm(q_network.parameters(), 10.0)
        optimizer.step()

    def act() -> None:
        greedy_action(q_network, one, CPU)

    for _ in range(10):
        update()
        act()
    return update, act


if __name__ == "__main__":
    rounds = int(sys.argv[sys.argv.index("--rounds") + 1]) if "--rounds" in sys.argv else 8
    torch.set_flush_denormal(True)
    keys = [(cl, precision) for precision in PRECISIONS for cl in (False, True)]
    cases = {key: case(*key) for key in keys}
    times: dict = {key: ([], []) for key in keys}
    for _ in range(rounds):
        for key, (update, act) in cases.items():
            times[key][0].append(block_ms(update, 10))
            times[key][1].append(block_ms(act, 50))
    rows = [{"layout": "channels-last" if cl else "NCHW", "update": PRECISIONS[precision],
             "update_ms": round(statistics.median(times[(cl, precision)][0]), 2),
             "act_ms": round(statistics.median(times[(cl, precision)][1]), 3)} for cl, precision in keys]
    print("| layout | update | batch-32 update (ms) | batch-1 action (ms) |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r['layout']} | {r['update']} | {r['update_ms']} | {r['act_ms']} |")
    out = ROOT / "experiments" / "results" / "update_time.json"
    out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "machine": machine(), "rounds": rounds,
                               "rows": rows},
                              indent=2) + "\n")
    print(f"\nwrote {out}")
