"""How far a bf16-autocast TD update is from the fp32 one, on real Pong replay data.

    python experiments/bf16_precision.py --checkpoint runs/<run>/checkpoints/dqn_atari_750000_steps.pt

The checkpoint must be a dqn_atari checkpoint saved with ``--save-buffer``. From its replay buffer
the script samples ``--batches`` batches of 32. For each one it computes the TD update's gradient
twice, from the same weights: in fp32, and under bf16 autocast as ``--bf16`` does (with the
network's last layer in fp32, as ``dqn_core.networks.OutputLinear`` computes it). It reports:

- the cosine similarity between the two gradients (1.0 means the same direction);
- the mean absolute difference of the TD errors, relative to the fp32 TD errors' mean size.

Writes ``experiments/results/<--name>.json`` (default ``bf16_precision``).
"""

from __future__ import annotations

import json
import statistics
import sys
from dataclasses import dataclass
from pathlib import Path

import torch
import tyro

from dqn_core.checkpoint import load_checkpoint
from dqn_core.experiment import _numpy
from dqn_core.networks import build_q_network
from dqn_core.replay.buffers import FrameReplayBuffer
from dqn_core.td import dqn_loss, td_target

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from classic_control import machine  # noqa: E402

FORMAT_1_NAMES = {"obs_frame": "newest_frame", "history": "frames_back", "continuing": "in_episode"}

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Args:
    checkpoint: str
    """dqn_atari checkpoint written with --save-buffer"""
    batches: int = 50
    """batches of 32 to compare"""
    name: str = "bf16_precision"
    """results file name, without .json"""


def td_gradient(q_network, target_network, data, bf16: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """The flattened gradient of the Huber TD loss, and the TD errors, as dqn_atari computes them."""
    q_network.zero_grad()
    with torch.autocast("cpu", torch.bfloat16, enabled=bf16):
        target = td_target(data.rewards, data.discounts, target_network(data.next_obs))
        q_sa = q_network(data.obs).gather(1, data.actions.unsqueeze(1)).squeeze(1)
        loss = dqn_loss(q_sa, target, "huber")
    loss.backward()
    grad = torch.cat([p.grad.flatten() for p in q_network.parameters()])
    return grad.clone(), (target.float() - q_sa.float()).detach()


if __name__ == "__main__":
    torch.set_flush_denormal(True)
    args = tyro.cli(Args)
    saved = load_checkpoint(args.checkpoint)
    parts = saved.get("parts", saved)  # checkpoints before format 2 kept the parts at the top level
    if parts.get("buffer") is None:
        sys.exit(f"error: {args.checkpoint} has no replay buffer; use a checkpoint written with --save-buffer")
    config = {"kind": "nature_cnn"} | saved["network"]  # format 1 configs did not name their kind
    q_network, target_network = build_q_network(config), build_q_network(config)
    q_network.load_state_dict(parts["q_network"])
    target_network.load_state_dict(parts["target_network"])
    target_network.requires_grad_(False)
    buffer_state = {FORMAT_1_NAMES.get(k, k): v for k, v in _numpy(parts["buffer"]).items()}
    rb = FrameReplayBuffer(int(buffer_state["capacity"]), stack=saved["network"]["in_channels"], seed=0)
    rb.load_state_dict(buffer_state)
    cosines, deviations, td_sizes = [], [], []
    for _ in range(args.batches):
        data = rb.sample(32)
        g32, e32 = td_gradient(q_network, target_network, data, bf16=False)
        g16, e16 = td_gradient(q_network, target_network, data, bf16=True)
        cosines.append(torch.nn.functional.cosine_similarity(g32, g16, dim=0).item())
        deviations.append(((e16 - e32).abs().mean() / e32.abs().mean()).item())
        td_sizes.append(e32.abs().mean().item())
    result = {
        "checkpoint_step": int(saved["step"]),
        "batches": args.batches,
        "grad_cosine_mean": round(statistics.mean(cosines), 4),
        "grad_cosine_min": round(min(cosines), 4),
        "td_error_relative_deviation_mean": round(statistics.mean(deviations), 4),
        "td_error_abs_mean_fp32": round(statistics.mean(td_sizes), 4),
    }
    print(json.dumps(result, indent=2))
    out = ROOT / "experiments" / "results" / f"{args.name}.json"
    out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "machine": machine(), **result},
                              indent=2) + "\n")
    print(f"wrote {out}")
