"""E11: can the DRQN network learn MemoryS9's choice at all, given the cue and the answer? Supervised, no RL.

    python experiments/memory_supervised.py

The walk of experiments/lstm_forget_bias.py for every start at x = 1 among MiniGrid-MemoryS9-v0's seeds 0..2999
(3x3 view; the agent sees the cue at its first view, walks 6 cells, turns to face the upper object, 8 views), and
as the label whether stepping forward then succeeds: the upper object is the cue's kind or not, an XOR of the
first view and the last. A network as ``drqn_minigrid.py`` builds it (MLP 64, LSTM 64) regresses that label with
its forward Q-value at the last view (mean squared error, Adam, batches of 16 episodes): the target a TD update
gets at that step, without the rest of the task. For each view encoding (MiniGrid's integers or ``--one-hot``),
forget-gate bias and learning rate, and each seed, it reports the first update (checked every 250, up to
``--updates``) after which every episode's label is predicted right (forward Q above or below 0.5). Writes
``experiments/results/memory_supervised.json`` with the machine.
"""

from __future__ import annotations

import itertools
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
    updates: within(int, 250) = 6000
    """most updates per network"""
    seeds: tuple[int, ...] = (0, 1)
    """torch seeds (initial weights and batches)"""
    forget_biases: tuple[float, ...] = (0.0, 1.0)
    """values of --forget-bias"""
    learning_rates: tuple[float, ...] = (1e-4, 1e-3)
    """Adam learning rates"""


def episodes(one_hot: bool) -> tuple[torch.Tensor, torch.Tensor]:
    env = make_minigrid_env("MiniGrid-MemoryS9-v0", 0, view_size=3, one_hot=one_hot)
    views, labels = [], []
    for seed in range(3000):
        obs, _ = env.reset(seed=seed)
        if env.unwrapped.agent_pos[0] != 1:
            continue
        walk = [obs]
        for action in [FORWARD] * 6 + [LEFT]:
            obs, *_ = env.step(action)
            walk.append(obs)
        _, reward, terminated, _, _ = env.step(FORWARD)
        assert terminated  # forward from there always ends the episode, on the right object or the wrong one
        views.append(np.stack(walk))
        labels.append(float(reward > 0))
    return torch.as_tensor(np.stack(views)), torch.tensor(labels)


def updates_to_learn(views: torch.Tensor, labels: torch.Tensor, forget_bias: float, lr: float, seed: int,
                     most: int) -> int | None:
    torch.manual_seed(seed)
    net = RecurrentQNetwork(3, (views.shape[-1],), hidden=(64,), lstm_size=64, forget_bias=forget_bias)
    optimizer = torch.optim.Adam(net.parameters(), lr=lr)
    for update in range(1, most + 1):
        batch = torch.randint(len(views), (16,))
        q, _ = net.sequence(views[batch])
        loss = ((q[:, -1, FORWARD] - labels[batch]) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if update % 250 == 0:
            with torch.no_grad():
                right = ((net.sequence(views)[0][:, -1, FORWARD] > 0.5).float() == labels).float().mean().item()
            if right == 1.0:
                return update
    return None


if __name__ == "__main__":
    args = parse_args(Args)
    rows = []
    for one_hot in (False, True):
        views, labels = episodes(one_hot)
        for forget_bias, lr in itertools.product(args.forget_biases, args.learning_rates):
            found = [updates_to_learn(views, labels, forget_bias, lr, seed, args.updates) for seed in args.seeds]
            rows.append({"view": "one-hot" if one_hot else "integers", "forget_bias": forget_bias,
                         "learning_rate": lr, "updates_to_learn_by_seed": found})
            print(rows[-1], flush=True)
    out = ROOT / "experiments" / "results" / "memory_supervised.json"
    out.write_text(json.dumps({"command": " ".join(["python", "experiments/memory_supervised.py", *sys.argv[1:]]),
                               "machine": machine(), "args": vars(args), "episodes": len(labels),
                               "share_right_by_guessing": round(max(labels.mean().item(), 1 - labels.mean().item()), 3),
                               "rows": rows}, indent=1) + "\n")
    print(f"wrote {out.relative_to(ROOT)}")
