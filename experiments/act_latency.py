"""Batch-1 greedy action of the Nature CNN: the whole call, each layer on its own, and compiled forms.

    python experiments/act_latency.py                  # torch's default threads, then 1 thread

What the training loop calls per step is ``dqn_core.evaluation.greedy_action`` on one uint8 frame
stack. Next to it: each layer alone on its real input (its own kernel time, the floor any faster
form of the same network in fp32 still pays), conv1 on a channels-last input (the layout oneDNN
computes in), ``torch.jit.freeze`` of a trace and ``torch.compile``, each checked against the
eager Q-values. Each figure is the median of 5 blocks of 400 calls after 200 warm-up calls.
Writes ``experiments/results/act_latency.json``.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from classic_control import machine  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dqn_core.evaluation import greedy_action  # noqa: E402
from dqn_core.networks import NatureCNN, for_speed, scaled_pixels  # noqa: E402


def ms(fn, calls: int = 400, blocks: int = 5) -> float:
    for _ in range(200):
        fn()
    times = []
    for _ in range(blocks):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - start) / calls * 1e3)
    return round(statistics.median(times), 4)


def measure(threads: int) -> dict:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    net = for_speed(NatureCNN(6)).eval()
    obs = np.random.default_rng(0).integers(0, 256, (4, 84, 84), dtype=np.uint8)
    x = torch.from_numpy(obs).unsqueeze(0)
    device = torch.device("cpu")
    row: dict = {"threads": threads, "greedy_action": ms(lambda: greedy_action(net, obs, device))}
    with torch.no_grad():
        reference = net(x)
        layers = {}
        h = scaled_pixels(x)
        layers["scale to [0, 1]"] = ms(lambda: scaled_pixels(x))
        for i, layer in enumerate([*net.torso, *net.head]):
            layers[f"{i} {type(layer).__name__}"] = ms(lambda layer=layer, h=h: layer(h))
            h = layer(h)
        row["layers"] = layers
        row["sum of layers"] = round(sum(layers.values()), 4)
        channels_last = scaled_pixels(x).contiguous(memory_format=torch.channels_last)
        row["conv1 on a channels-last input"] = ms(lambda: net.torso[0](channels_last))
        frozen = torch.jit.freeze(torch.jit.trace(net, x))
        row["jit.freeze(trace)"] = ms(lambda: frozen(x))
        row["jit.freeze max |dQ|"] = float((frozen(x) - reference).abs().max())
        compiled = torch.compile(net)
        compiled(x)
        row["torch.compile"] = ms(lambda: compiled(x))
        row["torch.compile max |dQ|"] = float((compiled(x) - reference).abs().max())
    return row


if __name__ == "__main__":
    torch.set_flush_denormal(True)
    rows = [measure(n) for n in sorted({torch.get_num_threads(), 1}, reverse=True)]
    print("| threads | greedy_action | sum of its layers alone | conv1 channels-last input | jit.freeze | "
          "torch.compile |\n|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['threads']} | {r['greedy_action']:.3f} | {r['sum of layers']:.3f} | "
              f"{r['conv1 on a channels-last input']:.3f} | {r['jit.freeze(trace)']:.3f} | {r['torch.compile']:.3f} |")
    print("\n| layer | " + " | ".join(f"{r['threads']} thread(s), ms" for r in rows) + " |\n"
          + "|---" * (len(rows) + 1) + "|")
    for name in rows[0]["layers"]:
        print(f"| {name} | " + " | ".join(f"{r['layers'][name]:.4f}" for r in rows) + " |")
    out = ROOT / "experiments" / "results" / "act_latency.json"
    out.write_text(json.dumps({"command": "python experiments/act_latency.py", "machine": machine(), "rows": rows},
                              indent=2) + "\n")
    print(f"wrote {out}")
