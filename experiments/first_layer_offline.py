"""A Pong run's first updates replayed offline, one change at a time: what makes its first layer die? (issue 61)

    python experiments/first_layer_offline.py --checkpoint <run>/checkpoints/dqn_atari_100000_steps.pt \
        --variants as-run bf16-flipped rewards-0 adam-eps-1.5e-4 inputs-centred --updates 8000 --name <name>

The checkpoint is ``algos/dqn_atari.py``'s, written with ``--save-buffer`` at learning's start, so that it
holds the run's initial network and the buffer its first update samples from. Each variant starts from that
network and buffer and makes the run's update ``--updates`` times: batch 32 drawn by its own generator (seed
0: every variant sees the same batches), the run's TD target, loss, gradient clip, learning rate and bf16
setting, Adam as the run builds it, the target network copied every ``target_network_frequency /
train_frequency`` updates. Nothing new enters the buffer, so the data stay those of the first update; an
online run also changes its data as it learns. The variants:

- ``as-run``: the run's update;
- ``bf16-flipped``: with ``--bf16`` if the run had none, without it if it had;
- ``rewards-0``: every reward read as 0, so that targets come from bootstrapping alone;
- ``adam-eps-1.5e-4``: Adam's epsilon of Rainbow and Dopamine's DQN instead of torch's 1e-8;
- ``inputs-centred``: the first convolution sees its input (pixels / 255) minus 0.5.

Every ``--every`` updates it reads, on 128 observations drawn once from the buffer: per ReLU layer the units
alive (``dqn_core.monitors.relu_report``), how many of the 32 first-layer filters fire anywhere, the first
layer's statistics (``dqn_core.monitors.FirstLayer``: weight and bias means, smallest and largest filter sum,
Adam's next step direction and its agreement, the median of Adam's denominator sqrt(v_hat) over its weights and
the share of them below 1.5e-4), the mean Q on the probe and the TD target's batch mean.
Writes ``experiments/results/<name>.json``.
"""

from __future__ import annotations

import copy
import json
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import tyro

from dqn_core.checkpoint import load_checkpoint
from dqn_core.monitors import FirstLayer, adam_root_v_hat, relu_outputs, relu_report
from dqn_core.networks import build_q_network
from dqn_core.replay.buffers import FrameReplayBuffer
from dqn_core.run import bf16_autocast, clip_grad_norm
from dqn_core.td import dqn_loss, td_target

VARIANTS = ("as-run", "bf16-flipped", "rewards-0", "adam-eps-1.5e-4", "inputs-centred")
ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Args:
    checkpoint: str
    """a dqn_atari.py checkpoint written with --save-buffer at learning's start"""
    variants: list[str] = field(default_factory=lambda: list(VARIANTS))
    """which variants to run, one after the other (the module docstring lists them)"""
    updates: int = 8000
    """updates per variant (an online run makes one every train_frequency steps)"""
    every: int = 250
    """updates between two readings"""
    name: str = "first_layer_offline"
    """results file name, without .json"""


def run_variant(variant: str, saved: dict, rb: FrameReplayBuffer, probe: torch.Tensor, args: Args) -> list[dict]:
    run = saved["args"]
    device = torch.device("cpu")
    net = build_q_network(saved["network"], device)
    net.load_state_dict(saved["parts"]["q_network"])
    net.train()
    if variant == "inputs-centred":
        conv1 = next(m for m in net.modules() if isinstance(m, torch.nn.Conv2d))
        conv1.register_forward_pre_hook(lambda module, inputs: (inputs[0] - 0.5,))
    target_net = copy.deepcopy(net).requires_grad_(False)  # the hook travels with the copy
    eps = 1.5e-4 if variant == "adam-eps-1.5e-4" else 1e-8
    optimizer = torch.optim.Adam(net.parameters(), lr=run["learning_rate"], eps=eps, fused=True)
    bf16 = bool(run.get("bf16")) != (variant == "bf16-flipped")
    sync_every = max(1, run["target_network_frequency"] // run["train_frequency"])
    rb.rng = np.random.default_rng(0)  # the same batches for every variant
    monitor = FirstLayer(net, optimizer)
    rows = []

    def read(update: int, target_mean: float | None) -> None:
        net.eval()
        layers = relu_report(net, probe)
        conv1_out = relu_outputs(net, probe)[0][1].view(len(probe), 32, -1)
        with torch.no_grad():
            q_mean = float(net(probe).float().mean())
        net.train()
        first = monitor.read(update)
        state = optimizer.state.get(monitor.layer.weight)
        if state:  # the first layer's Adam denominators, sqrt(v_hat), against Dopamine's epsilon
            root_v = adam_root_v_hat(state, optimizer.param_groups[0]["betas"][1])
            first["first_layer/sqrt_v_median"] = float(root_v.median())
            first["first_layer/sqrt_v_below_1.5e-4"] = float((root_v < 1.5e-4).float().mean())
        row = {"update": update, "filters_firing": int((conv1_out > 0).any(dim=2).any(dim=0).sum()),
               "alive": {name: alive for name, alive, _, _, _ in layers}, "q_mean": q_mean,
               "target_mean": target_mean, **{k.split("/", 1)[1]: v for k, v in first.items()}}
        rows.append(row)
        print(f"{variant:16s} {update:6d} | filters firing {row['filters_firing']:2d}/32 | alive "
              + " ".join(f"{a}" for a in row["alive"].values())
              + f" | w mean {row['weight_mean']:+.5f} sums {row['unit_sum_min']:+.3f}..{row['unit_sum_max']:+.3f}"
              + f" | adam dir {row.get('adam_direction', float('nan')):+.3f}"
              + f" sqrt(v) median {row.get('sqrt_v_median', float('nan')):.2e} | Q {q_mean:+.4f}"
              + ("" if target_mean is None else f" target {target_mean:+.4f}"), flush=True)

    read(0, None)
    target_sum, target_count = 0.0, 0
    for update in range(1, args.updates + 1):
        data = rb.sample(run["batch_size"])
        rewards = torch.zeros_like(data.rewards) if variant == "rewards-0" else data.rewards
        with bf16_autocast(device, bf16):
            with torch.no_grad():
                target = td_target(rewards, data.discounts, target_net(data.next_obs))
            q_sa = net(data.obs).gather(1, data.actions.unsqueeze(1)).squeeze(1)
            loss = dqn_loss(q_sa, target, run["loss"])
        optimizer.zero_grad()
        loss.backward()
        clip_grad_norm(net.parameters(), run["max_grad_norm"])
        optimizer.step()
        target_sum, target_count = target_sum + float(target.float().mean()), target_count + 1
        if update % sync_every == 0:
            target_net.load_state_dict(net.state_dict())
        if update % args.every == 0:
            read(update, target_sum / target_count)
            target_sum, target_count = 0.0, 0
    return rows


def main(args: Args) -> None:
    unknown = sorted(set(args.variants) - set(VARIANTS))
    if unknown:
        sys.exit(f"error: unknown variant(s) {unknown}; choose from {list(VARIANTS)}")
    saved = load_checkpoint(args.checkpoint)
    state = saved.get("parts", {}).get("buffer")
    if saved.get("algo") != "dqn_atari" or state is None:
        sys.exit(f"error: {args.checkpoint} is not a dqn_atari.py checkpoint with its buffer; write one with "
                 "--save-buffer at learning's start (--checkpoint-freq dividing --learning-starts)")
    run = saved["args"]
    rb = FrameReplayBuffer(int(state["capacity"]), stack=run["frame_stack"], gamma=run["gamma"], seed=0)
    rb.load_state_dict(state)
    chosen = np.sort(np.random.default_rng(1).choice(rb.valid_indices(), size=128, replace=False))
    probe = rb.get(chosen).obs
    results = {}
    for variant in args.variants:
        start = time.perf_counter()
        results[variant] = {"readings": run_variant(variant, saved, rb, probe, args),
                            "seconds": round(time.perf_counter() - start, 1)}
    out = ROOT / "experiments" / "results" / f"{args.name}.json"
    out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "checkpoint_step": int(saved["step"]),
                               "run": {k: run[k] for k in ("env_id", "seed", "bf16", "learning_rate", "loss",
                                                           "max_grad_norm", "buffer_size", "target_network_frequency",
                                                           "train_frequency", "batch_size")},
                               "machine": f"{platform.processor() or platform.machine()}, torch {torch.__version__}, "
                                          f"SIMD {torch.backends.cpu.get_cpu_capability()}",
                               "updates": args.updates, "results": results}, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    torch.set_flush_denormal(True)
    torch.set_num_threads(1)
    main(tyro.cli(Args))
