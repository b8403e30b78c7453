"""What a trained network thinks each action is worth, step by step through one episode.

    python scripts/q_values.py --model runs/<run>/final_model.pt --output q.png
    python scripts/q_values.py --model runs/<run>/best_model/best_model.pt --max-steps 2000

Plays one greedy episode (``--epsilon`` for random actions) with the model's env, records the
Q-value of every action at every step (for a distributional model, its expected value) and draws one
line per action, with the action taken marked below. The actions are named by the family that
built the env (``Family.action_names``: the ALE's names, a control task's pushes, ...) where it
names them, else "action 0", "action 1", .... Also writes
the values as CSV next to the image (``step, action, reward, q_<action>...``). Needs matplotlib
(``pip install -e ".[plot]"``). Works for every training file's model files and checkpoints.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dqn_core.envs import family_for
from dqn_core.errors import UsageError
from dqn_core.evaluation import Policy
from dqn_core.experiment import env_for_model, load_model
from dqn_core.networks import reads_pixels
from dqn_core.run import parse_args, pick_device, within


@dataclass
class Args:
    model: str
    """model file or checkpoint to play"""
    output: str = "q_values.png"
    """image to write (.png, .svg, .pdf); the CSV goes beside it"""
    env_id: str | None = None
    """env to play; None: the one the model was trained on"""
    max_steps: within(int, 1) = 1000
    """agent steps at most"""
    epsilon: within(float, 0, 1) = 0.0
    """probability of a random action (0: greedy)"""
    seed: within(int, 0, 2**32 - 1) = 0
    """seed of the env and the random actions"""
    device: str = "cpu"
    """auto, cpu, cuda, cuda:N or mps"""


def action_names(env, env_id: str, pixels: bool) -> list[str]:
    """The family's name for each action of ``env`` (the one ``env_for_model`` built), else "action i"."""
    n = int(env.action_space.n)
    family = family_for(env_id, pixels)
    names = family.action_names(env_id, env) if family.action_names is not None else None
    return list(names) if names is not None and len(names) == n else [f"action {i}" for i in range(n)]


if __name__ == "__main__":
    args = parse_args(Args)
    if Path(args.output).suffix.lower() not in (".png", ".svg", ".pdf"):
        raise UsageError(f"--output must end in .png, .svg or .pdf, got {args.output!r}")
    device = pick_device(args.device)
    q_network, saved = load_model(args.model, device)
    env_id = args.env_id or saved["env_id"]
    env = env_for_model(args.model, saved, env_id, seed=args.seed)
    n_actions = int(env.action_space.n)
    names = action_names(env, env_id, reads_pixels(saved["network"]))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise UsageError('plotting needs matplotlib: pip install -e ".[plot]"') from None

    rng = np.random.default_rng(args.seed)
    rows = []
    policy = Policy(q_network, device)  # carries a recurrent network's memory through the episode
    obs, _ = env.reset(seed=args.seed)
    for step in range(args.max_steps):
        q = policy.q_values(obs).float().cpu().numpy()
        action = int(rng.integers(n_actions)) if rng.random() < args.epsilon else int(q.argmax())
        obs, reward, terminated, truncated, info = env.step(action)
        rows.append((step, action, float(reward), *q.tolist()))
        if "episode" in info:  # the real end of the episode (all lives, for Atari)
            break
        if terminated or truncated:  # a life lost: the game goes on
            obs, _ = env.reset()
    values = np.array([r[3:] for r in rows])
    taken = np.array([r[1] for r in rows])
    ret = sum(r[2] for r in rows)

    fig, (ax, bar) = plt.subplots(2, 1, figsize=(8, 4.6), sharex=True, gridspec_kw={"height_ratios": [5, 1]})
    for a in range(n_actions):
        line, = ax.plot(values[:, a], label=names[a], linewidth=1)
        bar.scatter(np.flatnonzero(taken == a), np.full((taken == a).sum(), a), s=4, color=line.get_color())
    ax.set_ylabel("Q(s, a)")
    ax.set_title(f"{env_id}: Q-values over one episode ({len(rows)} steps, return {ret:+.1f})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=min(n_actions, 4))
    bar.set_yticks(range(n_actions), [n[:12] for n in names], fontsize=6)
    bar.set_xlabel("step")
    bar.set_ylabel("taken", fontsize=8)
    fig.tight_layout()
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    with out.with_suffix(".csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["step", "action", "reward", *[f"q_{n.replace(' ', '_')}" for n in names]])
        writer.writerows(rows)
    print(f"wrote {out} and {out.with_suffix('.csv')} ({len(rows)} steps, return {ret:+.1f})")
    env.close()
