"""E8: why does a Pong DQN run stay at -21? Its first convolution, from the seed's initial weights to each checkpoint.

    python experiments/first_layer.py ~/pong_runs/PongNoFrameskip-v4_dqn_seed1_bf16/checkpoints/*.pt --name seed1

For each checkpoint of ``algos/dqn_atari.py`` (given in step order), and first for the network the training file
builds at step 0 with the checkpoint's seed: the first conv layer's weight mean and std, its 32 filters' weight sums,
and, on ``--steps`` steps of random play (every 10th observation kept, as scripts/dead_units.py does), each filter's
largest pre-activation and the share of positive pre-activations over all positions and observations. A filter
whose largest pre-activation is below 0 passes no gradient back: when all are, the network gives every frame the
same Q-values and nothing in it can change again. Writes ``experiments/results/first_layer_<--name>.json`` with
the machine.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import torch
import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "scripts"))
from classic_control import machine  # noqa: E402
from dead_units import observations  # noqa: E402

from dqn_core.checkpoint import load_checkpoint  # noqa: E402
from dqn_core.envs.atari import make_atari_env  # noqa: E402
from dqn_core.networks import NatureCNN, scaled_pixels  # noqa: E402
from dqn_core.run import parse_args, seed_everything, within  # noqa: E402


@dataclass
class Args:
    checkpoints: tyro.conf.Positional[list[str]]
    """dqn_atari.py checkpoints of one run, in step order"""
    name: str = "run"
    """suffix of the results file"""
    steps: within(int, 10) = 1000
    """random-play steps whose every 10th observation the layer is measured on"""


def first_layer(net: NatureCNN, obs: torch.Tensor) -> dict:
    conv = net.torso[0]
    with torch.no_grad():
        pre = conv(scaled_pixels(obs))
    largest = pre.amax(dim=(0, 2, 3))
    return {"weight_mean": float(conv.weight.detach().mean()), "weight_std": float(conv.weight.detach().std()),
            "filter_weight_sums": [round(float(s), 4) for s in conv.weight.detach().sum(dim=(1, 2, 3))],
            "filter_largest_preactivation": [round(float(v), 4) for v in largest],
            "filters_that_fire": int((largest > 0).sum()), "positive_share": float((pre > 0).float().mean())}


if __name__ == "__main__":
    args = parse_args(Args)
    loaded = [load_checkpoint(path) for path in args.checkpoints]
    config = loaded[0]["args"]
    env = make_atari_env(config["env_id"], seed=0, frame_stack=config["frame_stack"])
    obs = torch.from_numpy(observations(env, args.steps, 10, 0))
    env.close()
    n_actions = loaded[0]["network"]["n_actions"]
    seed_everything(config["seed"], config["torch_deterministic"])  # as the training file does before building it
    net = NatureCNN(n_actions, in_channels=config["frame_stack"])
    rows = [{"step": 0, **first_layer(net, obs)}]
    for path, checkpoint in zip(args.checkpoints, loaded, strict=True):
        net.load_state_dict(checkpoint["parts"]["q_network"])
        rows.append({"step": checkpoint["step"], "checkpoint": Path(path).name, **first_layer(net, obs)})
    pixels = obs.float() / 255
    result = {"command": " ".join(sys.argv), "machine": machine(), "seed": config["seed"],
              "observations": {"count": len(obs), "pixel_mean": float(pixels.mean()), "pixel_min": float(pixels.min())},
              "rows": rows}
    out = ROOT / "experiments" / "results" / f"first_layer_{args.name}.json"
    out.write_text(json.dumps(result, indent=1) + "\n")
    for row in rows:
        sums = row["filter_weight_sums"]
        print(f"step {row['step']:>8}: weight mean {row['weight_mean']:+.4f} std {row['weight_std']:.4f}, filter sums "
              f"{min(sums):+.2f}..{max(sums):+.2f}, filters that fire {row['filters_that_fire']} of {len(sums)}, "
              f"positive {row['positive_share']:.3f}")
    print(f"wrote {out}")
