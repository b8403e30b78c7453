"""E10: how much of MemoryS9's cue still reaches the choice in a fresh DRQN network, by the forget gate's bias?

    python experiments/lstm_forget_bias.py

Two episodes of MiniGrid-MemoryS9-v0 (3x3 view, one-hot cells) that differ only in the cue: the agent starts beside
it at x = 1, walks 6 cells to the junction and turns to face the upper object (8 views). For networks as
``drqn_minigrid.py --one-hot`` builds them (MLP 64, LSTM 64), ``--nets`` initial draws each, this measures after
every view the distance between the two episodes' LSTM outputs h, relative to h's mean norm: what a gradient at the
choice can see of the cue before training. Writes ``experiments/results/lstm_forget_bias.json`` with the machine.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
from classic_control import machine  # noqa: E402

from dqn_core.envs.minigrid import make_minigrid_env  # noqa: E402
from dqn_core.networks import RecurrentQNetwork  # noqa: E402
from dqn_core.run import parse_args, within  # noqa: E402

FORWARD, LEFT = 2, 0


@dataclass
class Args:
    forget_biases: tuple[float, ...] = (0.0, 1.0, 2.0)
    """values of --forget-bias to compare"""
    nets: within(int, 1) = 30
    """initial draws (torch seeds 0..nets-1) per value"""


def two_episodes() -> torch.Tensor:
    """(2, 8, 180) uint8: the views of the walk to the junction with a key, then a ball, as the cue."""
    env = make_minigrid_env("MiniGrid-MemoryS9-v0", 0, view_size=3, one_hot=True)
    walks = {}
    for seed in range(1000):
        obs, _ = env.reset(seed=seed)
        base = env.unwrapped
        cue, upper = base.grid.get(1, base.height // 2 - 1).type, base.grid.get(base.width - 2, 2).type
        if base.agent_pos[0] != 1 or upper != "key" or cue in walks:
            continue
        views = [obs]
        for action in [FORWARD] * 6 + [LEFT]:
            obs, *_ = env.step(action)
            views.append(obs)
        walks[cue] = np.stack(views)
        if len(walks) == 2:
            break
    assert np.array_equal(walks["key"][1:], walks["ball"][1:]), "only the first view may differ"
    return torch.as_tensor(np.stack([walks["key"], walks["ball"]]))


if __name__ == "__main__":
    args = parse_args(Args)
    views = two_episodes()
    rows = []
    for forget_bias in args.forget_biases:
        per_step = []
        for seed in range(args.nets):
            torch.manual_seed(seed)
            net = RecurrentQNetwork(3, (views.shape[-1],), hidden=(64,), lstm_size=64, forget_bias=forget_bias)
            state, distances = net.initial_state(2), []
            with torch.no_grad():
                for t in range(views.shape[1]):
                    _, state = net.step(views[:, t], state)
                    h = state[0]
                    distances.append(((h[0] - h[1]).norm() / h.norm(dim=1).mean()).item())
            per_step.append(distances)
        mean = np.mean(per_step, axis=0)
        rows.append({"forget_bias": forget_bias, "relative_distance_by_view": [round(float(v), 5) for v in mean]})
        print(f"forget bias {forget_bias}: " + " ".join(f"{v:.4f}" for v in mean))
    out = ROOT / "experiments" / "results" / "lstm_forget_bias.json"
    out.write_text(json.dumps({"command": " ".join(["python", "experiments/lstm_forget_bias.py", *sys.argv[1:]]),
                               "machine": machine(), "args": vars(args), "rows": rows}, indent=1) + "\n")
    print(f"wrote {out.relative_to(ROOT)}")
