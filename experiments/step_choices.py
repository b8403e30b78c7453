"""The two choices behind the faster learning step, measured: when NoisyLinear builds its noisy weight, and which
memory layout the pixel CNNs' update runs in.

    python experiments/step_choices.py

1. ``NoisyLinear`` two ways, for the layer sizes of data-efficient Rainbow (576 -> 256, 256 -> 918) and of the
   Nature one (3136 -> 512): two products (``mu x + eps_out * (sigma (eps_in * x))``) against one product with the
   built weight (``mu + sigma * outer(eps_out, eps_in)``), for 1 to 32 input rows, forward without gradient and
   forward plus backward. ``dqn_core.networks.NOISY_WEIGHT_ROWS`` is where the second becomes faster.
2. The update of each pixel network (two forwards without gradient on s' as Rainbow's double target does, and one
   with gradient on s and its backward; DQN: one of each), with its weights NCHW and the input scaled into NCHW,
   against channels-last weights and the input scaled into NHWC (what ``for_speed`` does on the CPU), and
   channels-last weights fed an NCHW input (the conv then reorders it).

3. Acting (``dqn_core.evaluation.greedy_action``): one frame stack through each pixel network and its argmax,
   under ``torch.no_grad()`` against ``torch.inference_mode()``.

One torch thread; each case timed in blocks, alternating, and the fastest block kept. Writes
``experiments/results/step_choices_<simd>.json`` with the machine. Run it on an idle machine.
"""

from __future__ import annotations

import copy
import json
import os
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))
from classic_control import machine  # noqa: E402

from dqn_core.networks import NoisyLinear, build_q_network, scaled_pixels  # noqa: E402

CONFIGS = {"data_efficient_cnn, Rainbow": {"kind": "data_efficient_cnn", "n_actions": 18, "in_channels": 4,
                                           "dueling": True, "atoms": 51, "v_min": -10.0, "v_max": 10.0, "noisy": True,
                                           "sigma0": 0.1},
           "nature_cnn, DQN": {"kind": "nature_cnn", "n_actions": 18, "in_channels": 4, "dueling": False}}


def fastest(cases: dict, blocks: int = 12, calls: int = 10) -> dict[str, float]:
    """ms per call of each case: the fastest of ``blocks`` blocks of ``calls`` calls, the cases alternating."""
    best = {name: float("inf") for name in cases}
    for fn in cases.values():
        fn()
    for _ in range(blocks):
        for name, fn in cases.items():
            start = time.perf_counter()
            for _ in range(calls):
                fn()
            best[name] = min(best[name], (time.perf_counter() - start) / calls * 1e3)
    return {name: round(ms, 4) for name, ms in best.items()}


def two_products(layer: NoisyLinear, x: torch.Tensor) -> torch.Tensor:
    bias = layer.bias_mu + layer.bias_sigma * layer.eps_out
    return F.linear(x, layer.weight_mu, bias) + F.linear(x * layer.eps_in, layer.weight_sigma) * layer.eps_out


def built_weight(layer: NoisyLinear, x: torch.Tensor) -> torch.Tensor:
    weight = torch.addcmul(layer.weight_mu, layer.weight_sigma, torch.outer(layer.eps_out, layer.eps_in))
    return F.linear(x, weight, layer.bias_mu + layer.bias_sigma * layer.eps_out)


def noisy_layers() -> dict:
    out = {}
    for n_in, n_out in ((576, 256), (256, 918), (3136, 512)):
        layer = NoisyLinear(n_in, n_out, 0.1)
        for rows in (1, 2, 4, 8, 16, 32):
            x = torch.randn(rows, n_in)
            g = torch.randn(rows, n_out)

            def backward(way, x=x, g=g, layer=layer):
                layer.zero_grad()
                way(layer, x).backward(g)
            with torch.no_grad():
                forward = fastest({"two products": lambda x=x, layer=layer: two_products(layer, x),
                                   "built weight": lambda x=x, layer=layer: built_weight(layer, x)})
            both = fastest({"two products": lambda: backward(two_products),
                            "built weight": lambda: backward(built_weight)})
            out[f"{n_in}x{n_out}, {rows} rows"] = {"forward, no grad": forward, "forward + backward": both}
            print(f"{n_in}x{n_out} rows {rows}: no grad {forward}, with backward {both}", flush=True)
    return out


def layouts() -> dict:
    configs = CONFIGS
    g = torch.Generator().manual_seed(0)
    obs = torch.randint(0, 256, (32, 4, 84, 84), dtype=torch.uint8, generator=g)
    next_obs = torch.randint(0, 256, (32, 4, 84, 84), dtype=torch.uint8, generator=g)
    out = {}
    for label, config in configs.items():
        distributional = "atoms" in config
        nets = {}
        for layout in ("NCHW weights, NCHW input", "NHWC weights, NHWC input", "NHWC weights, NCHW input"):
            torch.manual_seed(1)
            net = build_q_network(config)  # for_speed applied: NHWC weights on the CPU
            if layout.startswith("NCHW"):
                net.to(memory_format=torch.contiguous_format)
            nets[layout] = (net, copy.deepcopy(net), layout.endswith("NHWC input"))

        def update(layout: str, nets: dict = nets, distributional: bool = distributional) -> None:
            net, target, nhwc = nets[layout]

            def head(network, o):
                return network.head(network.torso(scaled_pixels(o, channels_last=nhwc)))
            with torch.no_grad():
                if distributional:
                    head(net, next_obs)
                head(target, next_obs)
            net.zero_grad()
            head(net, obs).float().square().mean().backward()
        out[label] = fastest({layout: lambda layout=layout: update(layout) for layout in nets}, blocks=8, calls=5)
        print(label, out[label], flush=True)
    return out


def acting() -> dict:
    out = {}
    frame = torch.randint(0, 256, (1, 4, 84, 84), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    for label, config in CONFIGS.items():
        net = build_q_network(config)

        def no_grad(net=net):
            with torch.no_grad():
                return int(net(frame).argmax(dim=1).item())

        def inference(net=net):
            with torch.inference_mode():
                return int(net(frame).argmax(dim=1).item())
        out[label] = fastest({"no_grad": no_grad, "inference_mode": inference}, blocks=20, calls=20)
        print("act", label, out[label], flush=True)
    return out


if __name__ == "__main__":
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    results = {"command": "python experiments/step_choices.py", "machine": machine(), "threads": 1,
               "load_before": os.getloadavg(), "noisy_linear_ms": noisy_layers(), "update_ms_by_layout": layouts(),
               "act_ms": acting(),
               "load_after": os.getloadavg()}
    out = ROOT / "experiments" / "results" / f"step_choices_{machine()['simd'].lower()}.json"
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {out}")
