"""An SB3 DQN Q-network saved by `experiments/sb3_pong.py` as a model file of ours, for `scripts/dead_units.py`.

    python experiments/sb3_to_model.py <out>/sb3_q_net_250000.pt --output <out>/sb3_250000_model.pt
    python scripts/dead_units.py --model <out>/sb3_250000_model.pt

SB3's CnnPolicy for DQN is the Nature network with a linear Q head: `features_extractor.cnn` (three
ReLU convolutions, 32@8x8/4, 64@4x4/2, 64@3x3/1, then flatten), `features_extractor.linear` (3136 -> 512, ReLU)
and `q_net` (512 -> actions), dividing the uint8 frames by 255 first. `dqn_core.networks.NatureCNN`
is the same function with other names (torso.0/2/4, head.0, head.2), so the weights load into it
unchanged; the check below runs both on the same frames and compares their Q-values.
"""

from __future__ import annotations

import argparse

import torch

from dqn_core.checkpoint import save_checkpoint
from dqn_core.experiment import FORMAT
from dqn_core.networks import NatureCNN

NAMES = {"features_extractor.cnn.0": "torso.0", "features_extractor.cnn.2": "torso.2",
         "features_extractor.cnn.4": "torso.4", "features_extractor.linear.0": "head.0", "q_net.0": "head.2"}


def ours(sb3_state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """SB3's q_net state dict under our NatureCNN's names (its target network's copy, q_net_target, is not read)."""
    renamed = {}
    for name, tensor in sb3_state.items():
        layer, _, kind = name.rpartition(".")
        if layer not in NAMES:
            raise SystemExit(f"error: {name} is not a layer of SB3's Nature CnnPolicy ({', '.join(NAMES)})")
        renamed[f"{NAMES[layer]}.{kind}"] = tensor
    return renamed


def sb3_forward(state: dict[str, torch.Tensor], obs: torch.Tensor) -> torch.Tensor:
    """SB3's CnnPolicy computed from its own names, to check the renaming against."""
    x = obs.float() / 255.0
    for i, stride in ((0, 4), (2, 2), (4, 1)):
        x = torch.relu(torch.nn.functional.conv2d(x, state[f"features_extractor.cnn.{i}.weight"],
                                                  state[f"features_extractor.cnn.{i}.bias"], stride=stride))
    x = torch.relu(torch.nn.functional.linear(x.flatten(1), state["features_extractor.linear.0.weight"],
                                              state["features_extractor.linear.0.bias"]))
    return torch.nn.functional.linear(x, state["q_net.0.weight"], state["q_net.0.bias"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("saved", help="a sb3_q_net_<step>.pt of experiments/sb3_pong.py")
    parser.add_argument("--output", required=True)
    args = parser.parse_args()
    saved = torch.load(args.saved, map_location="cpu", weights_only=False)
    n_actions = saved["q_net"]["q_net.0.weight"].shape[0]
    in_channels = saved["q_net"]["features_extractor.cnn.0.weight"].shape[1]
    network = NatureCNN(n_actions, in_channels)
    network.load_state_dict(ours(saved["q_net"]))
    frames = torch.randint(0, 256, (8, in_channels, 84, 84), dtype=torch.uint8)
    with torch.no_grad():
        gap = float((network(frames) - sb3_forward(saved["q_net"], frames)).abs().max())
    if gap > 1e-4:
        raise SystemExit(f"error: the renamed network's Q-values differ from SB3's by {gap}")
    settings = saved["settings"]
    payload = {"format": FORMAT, "q_network": network.state_dict(), "network": network.config,
               "env_id": settings["env_id"], "algo": "dqn_atari", "step": saved["step"],
               "args": {"env_id": settings["env_id"], "frame_stack": in_channels, "seed": settings["seed"],
                        "sb3": settings}}
    save_checkpoint(args.output, payload)
    print(f"wrote {args.output} (step {saved['step']}; Q-values as SB3's to {gap:.1e})")


if __name__ == "__main__":
    main()
