"""Which ReLU units of a trained network still fire, and whether its layers tell states apart.

    python scripts/dead_units.py --model runs/<run>/best_model/best_model.pt
    python scripts/dead_units.py --model runs/<run>/checkpoints/<file>.pt --steps 2000 --every 20

Plays ``--steps`` steps with random actions in the model's env, keeps every ``--every``-th
observation, runs the noise-free network (eval mode) on them and prints one row per ReLU:

- alive: units that are positive for at least one of the observations. A unit that is zero for
  all of them passes no gradient back and stays dead; a layer with 0 alive cuts everything
  after it off from learning.
- spread: how much the layer's output varies from observation to observation, relative to its
  size (mean over units of the std across observations, divided by the mean absolute output).
  Near 0 means the layer gives (almost) the same output for every state, up to a small variation
  on top of a large common part: what follows it sees nearly the same input everywhere.
- mean output: that mean absolute output, to tell a shrinking variation from a growing common part.

Works for the model files and checkpoints of every feed-forward training file. The counting is
``dqn_core.monitors.relu_report``, which the training files' live ``dead_units`` monitor uses too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dqn_core.errors import UsageError
from dqn_core.experiment import env_for_model, load_model
from dqn_core.monitors import relu_report  # the counting the training files' live dead_units monitor does too
from dqn_core.run import parse_args, within


@dataclass
class Args:
    model: str
    """model file or checkpoint to inspect"""
    steps: within(int, 1) = 1000
    """random-action steps to play"""
    every: within(int, 1) = 10
    """keep every this many observations"""
    seed: within(int, 0, 2**32 - 1) = 0
    """seed of the env and the random actions"""


def observations(env, steps: int, every: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    kept = []
    for t in range(steps):
        if t % every == 0:
            kept.append(np.array(obs))
        obs, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
        if terminated or truncated:
            obs, _ = env.reset()
    return np.stack(kept)


if __name__ == "__main__":
    args = parse_args(Args)
    q_network, saved = load_model(args.model)
    if getattr(q_network, "recurrent", False):
        raise UsageError(f"{args.model} holds a recurrent network; this script reads feed-forward ones")
    env = env_for_model(args.model, saved, seed=args.seed)
    obs = torch.from_numpy(observations(env, args.steps, args.every, args.seed))
    env.close()
    print(f"{args.model}: step {saved.get('step', '?')}, {len(obs)} observations of {saved['env_id']}")
    print("| ReLU | alive units | spread across states | mean output |")
    print("|---|---|---|---|")
    for name, alive, units, spread, size in relu_report(q_network, obs):
        print(f"| {name} | {alive} of {units} | {spread:.4f} | {size:.4f} |")
