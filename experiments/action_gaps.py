"""E12: which action does a MemoryS9 model's greedy policy take, and by how much does its best action lead?

    python experiments/action_gaps.py runs/memory_s9/<run>/final_model.pt [...] --name <file suffix>

Plays random actions (seeded) through the model's own env for --steps steps, feeding every observation to the
model (a recurrent memory is carried and reset at each episode start), and counts the greedy action at each
step, the gap between the largest and the second largest Q-value, and each action's mean Q-value. A model whose
argmax is one action in almost every state has a greedy policy that cannot reach an object (it walks into a wall
and times out), whatever its return under random actions. Writes ``experiments/results/action_gaps_<--name>.json``
with the machine.
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.append(str(ROOT / "benchmarks"))  # after site-packages: benchmarks/minatar.py must not hide the package
from classic_control import machine  # noqa: E402

from dqn_core.evaluation import Policy  # noqa: E402
from dqn_core.experiment import env_for_model, load_model  # noqa: E402
from dqn_core.run import parse_args, pick_device, within  # noqa: E402


@dataclass
class Args:
    models: tyro.conf.Positional[list[str]]
    """final_model.pt files or checkpoints of runs (MiniGrid's, MinAtar's, any family's)"""
    steps: within(int, 1) = 2000
    """random steps to play per model"""
    seed: within(int, 0, 2**32 - 1) = 5
    """seed of the env and of the random actions"""
    name: str = "run"
    """results file suffix: experiments/results/action_gaps_<name>.json"""


if __name__ == "__main__":
    args = parse_args(Args)
    device = pick_device("cpu")
    results = {}
    for model in args.models:
        q_network, saved = load_model(model, device)
        q_network.eval()
        env = env_for_model(model, saved, saved["env_id"], seed=args.seed)
        policy = Policy(q_network, device)
        rng = np.random.default_rng(args.seed)
        obs, _ = env.reset(seed=args.seed)
        greedy, gaps, values = Counter(), [], []
        for _ in range(args.steps):
            q = policy.q_values(obs)  # every observation moves a recurrent memory on
            top2 = q.sort(descending=True).values[:2]
            greedy[int(q.argmax())] += 1
            gaps.append(float(top2[0] - top2[1]))
            values.append(q.float().numpy())
            obs, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
            if terminated or truncated:
                policy.reset()
                obs, _ = env.reset()
        path = Path(model)  # a run's checkpoints are named by their run folder and step
        run = f"{path.parents[1].name}/{path.stem}" if path.parent.name == "checkpoints" else path.parent.name
        results[run] = {"greedy_action_share": {a: round(n / args.steps, 4) for a, n in sorted(greedy.items())},
                        "median_gap": float(np.median(gaps)), "mean_gap": float(np.mean(gaps)),
                        "mean_q_per_action": [round(float(v), 4) for v in np.mean(values, axis=0)]}
        print(f"{run}: greedy action shares {results[run]['greedy_action_share']}, "
              f"median gap {results[run]['median_gap']:.4f}")
    out = ROOT / "experiments" / "results" / f"action_gaps_{args.name}.json"
    out.write_text(json.dumps({"command": " ".join(["python", "experiments/action_gaps.py", *sys.argv[1:]]),
                               "machine": machine(), "args": vars(args), "runs": results}, indent=1) + "\n")
    print(f"wrote {out.relative_to(ROOT)}")
