"""The Nature-CNN update with its input scaled out of place (``obs.float() / 255``), in place, and in place into NHWC.

    python experiments/pixel_scaling.py

dqn_atari's update (target forward, online forward, Huber loss, backward, clip at 10, fused Adam)
on one batch of 32 random frame stacks. The scalings swap in and out of ``dqn_core.networks`` in
the same process, 8 interleaved blocks of 20 updates each after 3 warm-up updates: the division
out of place, ``scaled_pixels`` into a tensor of the input's NCHW layout (before the channels-last
copy; what ``NatureCNN`` does since its speed measures moved to ``for_speed``), and ``scaled_pixels``
writing the NHWC layout of the conv weights ``for_speed`` stores (as ``NatureCNN`` did
up to commit 6fba10b). The table gives each one's best and median block, and checks that all give the same
Q-values bit for bit.
Writes ``experiments/results/pixel_scaling.json`` (``pixel_scaling_1thread.json`` with ``OMP_NUM_THREADS=1``).
"""

from __future__ import annotations

import copy
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from classic_control import machine  # noqa: E402

import dqn_core.networks as networks  # noqa: E402
from dqn_core.td import dqn_loss, td_target  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCALED = networks.scaled_pixels
SCALINGS = {
    "obs.float() / 255": lambda obs, channels_last=False: obs.float() / 255.0,
    "scaled_pixels, NCHW copy": lambda obs, channels_last=False: SCALED(obs),
    "scaled_pixels, channels-last copy (NatureCNN up to 6fba10b)": lambda obs, channels_last=False: SCALED(obs, True),
}

if __name__ == "__main__":
    torch.set_flush_denormal(True)
    torch.manual_seed(0)
    q_network = networks.for_speed(networks.NatureCNN(6))
    target_network = copy.deepcopy(q_network).requires_grad_(False)
    optimizer = torch.optim.Adam(q_network.parameters(), lr=1e-4, fused=True)
    obs, next_obs = (torch.randint(0, 256, (32, 4, 84, 84), dtype=torch.uint8) for _ in range(2))
    actions, rewards, discounts = torch.randint(0, 6, (32,)), torch.zeros(32), torch.full((32,), 0.99)

    def update() -> None:
        with torch.no_grad():
            target = td_target(rewards, discounts, target_network(next_obs))
        q_sa = q_network(obs).gather(1, actions.unsqueeze(1)).squeeze(1)
        loss = dqn_loss(q_sa, target, "huber")
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(q_network.parameters(), 10.0)
        optimizer.step()

    blocks: dict[str, list[float]] = {name: [] for name in SCALINGS}
    q_values = {}
    for _ in range(8):
        for name, scale in SCALINGS.items():
            networks.scaled_pixels = scale  # NatureCNN looks the function up at each call
            with torch.no_grad():
                q_values[name] = target_network(obs)
            for _ in range(3):
                update()
            start = time.perf_counter()
            for _ in range(20):
                update()
            blocks[name].append((time.perf_counter() - start) / 20 * 1e3)
    same = all(torch.equal(q, q_values[name]) for q in q_values.values())
    print("| scaling | best block (ms per update) | median block |\n|---|---|---|")
    for name, times in blocks.items():
        print(f"| {name} | {min(times):.2f} | {statistics.median(times):.2f} |")
    print(f"\nthe same Q-values bit for bit: {same}")
    threads = torch.get_num_threads()
    out = ROOT / "experiments" / "results" / ("pixel_scaling.json" if threads > 1 else "pixel_scaling_1thread.json")
    command = ("" if threads > 1 else "OMP_NUM_THREADS=1 ") + "python experiments/pixel_scaling.py"
    out.write_text(json.dumps({"command": command, "machine": machine(),
                               "threads": threads, "same_q_values": same,
                               "ms_per_update": {k: [round(t, 3) for t in v] for k, v in blocks.items()}},
                              indent=2) + "\n")
    print(f"wrote {out}")
