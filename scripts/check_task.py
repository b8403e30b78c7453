"""Does a task suit DQN? A probe of the four conditions, to run before training.

    python scripts/check_task.py --env-id MountainCar-v0
    python scripts/check_task.py --env-id PongNoFrameskip-v4 --steps 20000

The conditions (the rubric DQN tasks are chosen by):

1. **Discrete actions**: DQN picks the argmax over a finite set of actions.
2. **Observations sufficient for the decision**: what the network sees must show the state. Read
   from the observation space: a vector of state variables usually is; one image frame hides
   motion (stack frames); a discrete cell index is a full state (one-hot it).
3. **Rewards within reasonable time**: TD targets only propagate signals that arrive. Measured with
   a random policy: how often the reward differs from its most common value, how many steps until
   that first happens, and whether episodes end by termination (an outcome) or only by truncation
   (a time limit).
4. **Epsilon-greedy reaches useful experience**: if a random policy meets such a signal within the
   budget, early training has something to learn from.

It plays ``--steps`` random steps on the raw env (no preprocessing), prints what it measured, a
verdict per condition, and the training file and flags to start from. Nothing here trains.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from dqn_core.envs import family_for, owner
from dqn_core.envs.common import flattenable, gym_make
from dqn_core.run import parse_args, within


@dataclass
class Args:
    env_id: str
    """gymnasium id to probe"""
    steps: within(int, 1) = 10_000
    """random-policy steps to play"""
    seed: within(int, 0, 2**32 - 1) = 0
    """seed of the env and the random actions"""


def make(env_id: str) -> gym.Env:
    family = owner(env_id) or family_for(env_id, pixels=False)
    if family.register is not None:
        family.register()  # its ids into gymnasium's registry
    return gym_make(env_id)


def observation_kind(space: gym.Space) -> str:
    if isinstance(space, spaces.Discrete):
        return "discrete"
    if isinstance(space, spaces.Box) and len(space.shape) == 1:
        return "vector"
    if isinstance(space, spaces.Box) and len(space.shape) in (2, 3):
        return "image"
    return "parts" if flattenable(space) else "other"


def play(env: gym.Env, steps: int, seed: int) -> dict:
    """Random play: rewards, episode lengths and how episodes ended."""
    env.action_space.seed(seed)
    env.reset(seed=seed)
    rewards, lengths, ends = [], [], Counter()
    length = 0
    for _ in range(steps):
        _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        rewards.append(float(reward))
        length += 1
        if terminated or truncated:
            ends["terminated" if terminated else "truncated"] += 1
            lengths.append(length)
            length = 0
            env.reset()
    rewards = np.array(rewards)
    usual, count = Counter(rewards.tolist()).most_common(1)[0]
    if count < steps / 2:  # a dense, shaped reward (LunarLander, Pendulum): every step carries a signal
        usual = None
    # steps whose reward says something beyond the usual value
    signal = np.arange(steps) if usual is None else np.flatnonzero(rewards != usual)
    nonzero = np.flatnonzero(rewards != 0)
    return {"usual": usual, "mean": float(rewards.mean()), "min": float(rewards.min()), "max": float(rewards.max()),
            "signal_rate": len(signal) / steps,
            "first_signal": int(signal[0]) + 1 if len(signal) else None,
            "nonzero_rate": len(nonzero) / steps, "first_nonzero": int(nonzero[0]) + 1 if len(nonzero) else None,
            "lengths": lengths, "ends": ends, "unfinished": length}


def verdicts(env_id: str, env: gym.Env, stats: dict, steps: int) -> list[tuple[str, str, str]]:
    """(condition, ok / warn / no, why) for each of the four conditions."""
    out = []
    actions = env.action_space
    if isinstance(actions, spaces.Discrete):
        out.append(("discrete actions", "ok", f"Discrete({actions.n})"))
    else:
        out.append(("discrete actions", "no", f"{actions}: DQN needs a finite action set (discretize it, or use an "
                                              "algorithm for continuous actions such as SAC or TD3)"))
    kind = observation_kind(env.observation_space)
    shape = getattr(env.observation_space, "shape", None)
    if kind == "vector":
        out.append(("observation sufficient", "ok", f"a vector of {shape[0]} numbers: an MLP, if they hold the whole "
                                                    "state (positions and velocities)"))
    elif kind == "discrete":
        out.append(("observation sufficient", "ok", f"a cell index of {env.observation_space.n}: the whole state; "
                                                    "one-hot it (the vector file does)"))
    elif kind == "parts":
        out.append(("observation sufficient", "ok", f"{type(env.observation_space).__name__} of parts that the vector "
                    f"file flattens into {spaces.flatdim(env.observation_space)} numbers (gymnasium's "
                    "FlattenObservation, one-hot for the discrete ones)"))
    elif kind == "image":
        out.append(("observation sufficient", "warn", f"image frames {shape}: one frame shows no motion; stack "
                                                      "frames (the Atari file stacks 4) or add memory"))
    else:
        out.append(("observation sufficient", "no", f"{env.observation_space}: not a vector, image or index"))
    episodes = sum(stats["ends"].values())
    terminated = stats["ends"]["terminated"]
    first = stats["first_signal"]
    if stats["usual"] is None:
        out.append(("rewards within reasonable time", "ok",
                    f"the reward changes from step to step (a dense reward, in [{stats['min']:g}, {stats['max']:g}]); "
                    f"{terminated} of {episodes} episodes end by termination"))
    elif first is not None:
        out.append(("rewards within reasonable time", "ok" if first < steps // 10 or terminated else "warn",
                    f"the reward first differs from its usual {stats['usual']:g} after {first} steps; "
                    f"{terminated} of {episodes} episodes end by termination"))
    elif terminated:
        out.append(("rewards within reasonable time", "ok",
                    f"the reward is always {stats['usual']:g}, but {terminated} of {episodes} episodes end by "
                    "termination: the outcome carries the signal"))
    else:
        out.append(("rewards within reasonable time", "no", f"the reward is always {stats['usual']:g} and no episode "
                                                            "terminates: only the time limit ends them"))
    useful = stats["signal_rate"] > 0 or terminated > 0
    met = ("the reward varies on every step" if stats["usual"] is None else
           f"random play met a reward other than {stats['usual']:g} on {100 * stats['signal_rate']:.2f} % of steps")
    out.append(("epsilon-greedy reaches useful experience", "ok" if useful and stats["signal_rate"] + terminated / steps
                > 1e-3 else "warn" if useful else "no",
                f"{met} and a termination in {terminated} of {episodes} episodes"))
    return out


def advice(env_id: str, env: gym.Env, results: list[tuple[str, str, str]]) -> str:
    if results[0][1] == "no":
        return "not a DQN task as it stands: its actions are not discrete"
    kind = observation_kind(env.observation_space)
    family = owner(env_id) or (family_for(env_id, pixels=False) if kind in ("vector", "discrete", "parts") else None)
    if family is None or not family.training_file:
        return "image observations outside the env families: the Nature CNN needs a frame pipeline for this env first"
    start = f"python {family.training_file} --env-id {env_id}"
    hard = [name for name, verdict, _ in results[2:] if verdict != "ok"]
    if hard:
        start += (f"\n              not ok: {', '.join(hard)}. For a sparse or rare signal try longer exploration "
                  "(--exploration-fraction), n-step returns (algos/nstep_dqn_*.py) or prioritized replay "
                  "(algos/per_dqn_*.py)")
    return start


if __name__ == "__main__":
    args = parse_args(Args)
    env = make(args.env_id)
    stats = play(env, args.steps, args.seed)
    lengths = stats["lengths"]
    family = owner(args.env_id)
    unit = f" ({family.raw_steps})" if family is not None and family.raw_steps else ""
    print(f"# {args.env_id}: {args.steps} random steps{unit}")
    print(f"actions       {env.action_space}")
    print(f"observations  {env.observation_space} ({observation_kind(env.observation_space)})")
    if lengths:
        print(f"episodes      {len(lengths)} finished, length {np.mean(lengths):.1f} on average "
              f"(min {min(lengths)}, max {max(lengths)}); {dict(stats['ends'])}")
    else:
        print(f"episodes      none finished in {args.steps} steps")
    first = stats["first_nonzero"]
    usual = ("none (dense)" if stats["usual"] is None else f"{stats['usual']:g}")
    print(f"rewards       nonzero on {100 * stats['nonzero_rate']:.2f} % of steps, the first after "
          f"{first if first is not None else 'never'} steps; usual value {usual}; mean {stats['mean']:.3g}, "
          f"range [{stats['min']:g}, {stats['max']:g}]")
    results = verdicts(args.env_id, env, stats, args.steps)
    for name, verdict, why in results:
        print(f"[{verdict:>4}] {name}: {why}")
    print(f"start from    {advice(args.env_id, env, results)}")
    env.close()
