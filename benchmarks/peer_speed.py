"""Learning-phase speed next to CleanRL and SB3: the marginal cost of more learning steps, interleaved rounds.

    python benchmarks/peer_speed.py --cleanrl-dir /root/cleanrl_scratch/cleanrl \
        --cleanrl-python /root/cleanrl_scratch/venv/bin/python

Each implementation trains twice per task with the same settings, once short and once long; the
difference of the two wall times is what the extra learning steps cost, so start-up, imports,
the random warm-up and the end of a run cancel out. Learning-phase steps/s = extra steps / extra
seconds. A round runs every implementation's pair one after the other; ``--rounds`` rounds are
interleaved, and the table gives each implementation's median and the median of the per-round
ratios to CleanRL.

- pong: PongNoFrameskip-v4, runs of ``--pong-steps`` (4k and 7k), learning from step 1k, buffer
  10k, batch 32, a gradient step every 4 env steps; every other flag is the implementation's own
  default (ours: ``algos/dqn_atari.py``; CleanRL: ``cleanrl/dqn_atari.py``; SB3: ``DQN("CnnPolicy")``
  on its own Atari wrappers with the same settings).
- cartpole: CartPole-v1 with each file's defaults (CleanRL's settings: learning from 10k, a step
  every 10), runs of ``--cartpole-steps`` (20k and 80k: 60k more learning steps).

``--impls rainbow`` adds our ``rainbow_atari.py`` on Pong with the same flags as ours: a row of its
own (what Rainbow's additions cost per learning step), not a peer.

Ours runs with ``--eval-episodes 1 --eval-max-steps 1``: its one evaluation at the end of a run is
then a single step, as CleanRL's files evaluate nothing unless asked to save the model. Neither
changes training. CleanRL's files run unchanged from a checkout outside this repository (it is
never copied in), in their own venv with their pinned gymnasium (0.29.1); its ALE envs need
``--env-id ale_py:PongNoFrameskip-v4`` there, gymnasium's way of importing ale_py first. Run it on
an idle machine: every process uses torch's default threads. Writes
``benchmarks/results/<name>.json``.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from classic_control import machine  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = "/tmp/dqn_peer_speed"

SB3 = """
import sys, ale_py, gymnasium as gym
if hasattr(gym, "register_envs"):  # gymnasium >= 1.0; with 0.29 the import registers the envs
    gym.register_envs(ale_py)
from stable_baselines3 import DQN
task, steps = sys.argv[1], int(sys.argv[2])
if task == "pong":
    from stable_baselines3.common.env_util import make_atari_env
    from stable_baselines3.common.vec_env import VecFrameStack
    env = VecFrameStack(make_atari_env("PongNoFrameskip-v4", n_envs=1, seed=1), 4)
    model = DQN("CnnPolicy", env, buffer_size=10_000, learning_starts=1_000, batch_size=32, train_freq=4,
                optimize_memory_usage=False, seed=1, device="cpu", verbose=0)
else:
    model = DQN("MlpPolicy", gym.make("CartPole-v1"), learning_rate=2.5e-4, buffer_size=10_000,
                learning_starts=10_000, batch_size=128, target_update_interval=500, train_freq=10,
                exploration_fraction=0.5, exploration_final_eps=0.05, policy_kwargs={"net_arch": [120, 84]},
                seed=1, device="cpu", verbose=0)
model.learn(total_timesteps=steps)
"""


@dataclass
class Args:
    cleanrl_dir: str
    """a checkout of CleanRL (holds cleanrl/dqn_atari.py and cleanrl/dqn.py)"""
    cleanrl_python: str
    """the python of CleanRL's own venv"""
    sb3_python: str | None = None
    """a python with stable-baselines3 (None: --cleanrl-python)"""
    tasks: list[str] = field(default_factory=lambda: ["pong", "cartpole"])
    """pong and/or cartpole"""
    impls: list[str] = field(default_factory=lambda: ["ours", "cleanrl", "sb3"])
    """which implementations to time: ours (dqn_atari.py, dqn_cartpole.py), cleanrl, sb3, and rainbow (our
    rainbow_atari.py with the same settings, Pong only: a row of its own, not a peer)"""
    rounds: int = 3
    """interleaved rounds, >= 1"""
    pong_steps: tuple[int, int] = (4_000, 7_000)
    """total steps of the short and the long Pong run"""
    cartpole_steps: tuple[int, int] = (20_000, 80_000)
    """total steps of the short and the long CartPole run"""
    name: str = "peer_speed"
    """results file name (benchmarks/results/<name>.json)"""


def command(args: Args, impl: str, task: str, steps: int) -> tuple[list[str], str]:
    """The command line of one run and the folder it runs in."""
    n = str(steps)
    if impl in ("ours", "rainbow"):
        script = {("ours", "pong"): "algos/dqn_atari.py", ("ours", "cartpole"): "algos/dqn_cartpole.py",
                  ("rainbow", "pong"): "algos/rainbow_atari.py"}[impl, task]
        flags = ["--learning-starts", "1000", "--buffer-size", "10000"] if task == "pong" else []
        return [sys.executable, script, "--total-timesteps", n, *flags, "--eval-episodes", "1", "--eval-max-steps",
                "1", "--output-dir", OUT], str(ROOT)
    if impl == "cleanrl":
        if task == "pong":
            return [args.cleanrl_python, "cleanrl/dqn_atari.py", "--env-id", "ale_py:PongNoFrameskip-v4",
                    "--total-timesteps", n, "--learning-starts", "1000", "--buffer-size", "10000"], args.cleanrl_dir
        return [args.cleanrl_python, "cleanrl/dqn.py", "--total-timesteps", n], args.cleanrl_dir
    return [args.sb3_python or args.cleanrl_python, "-c", SB3, task, n], OUT


def timed(cmd: list[str], cwd: str) -> float:
    start = time.perf_counter()
    done = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=str(ROOT) if cwd == str(ROOT) else ""))
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[:3])} failed:\n{done.stderr[-2000:]}")
    return time.perf_counter() - start


if __name__ == "__main__":
    args = tyro.cli(Args)
    for name, given, known in (("--tasks", args.tasks, ("pong", "cartpole")),
                               ("--impls", args.impls, ("ours", "cleanrl", "sb3", "rainbow"))):
        if set(given) - set(known):
            raise SystemExit(f"error: {name} takes {', '.join(known)}; got {' '.join(given)}")
    Path(OUT).mkdir(parents=True, exist_ok=True)
    lengths = {"pong": args.pong_steps, "cartpole": args.cartpole_steps}
    runs = []
    for r in range(args.rounds):
        for task in args.tasks:
            for impl in args.impls:
                if impl == "rainbow" and task != "pong":
                    continue
                short, long = (timed(*command(args, impl, task, steps)) for steps in lengths[task])
                extra = lengths[task][1] - lengths[task][0]
                runs.append({"round": r + 1, "task": task, "impl": impl, "short_s": round(short, 2),
                             "long_s": round(long, 2), "learning_sps": round(extra / (long - short), 1)})
                print(runs[-1], flush=True)

    rows = []
    print("\n| task | implementation | learning-phase steps/s (median) | per round | vs CleanRL (median of rounds) |")
    print("|---|---|---|---|---|")
    for task in args.tasks:
        for impl in args.impls:
            mine = [x for x in runs if x["task"] == task and x["impl"] == impl]
            if not mine:
                continue
            sps = [x["learning_sps"] for x in mine]
            ratio = None
            if "cleanrl" in args.impls:
                theirs = {x["round"]: x["learning_sps"] for x in runs if x["task"] == task and x["impl"] == "cleanrl"}
                ratio = statistics.median(x["learning_sps"] / theirs[x["round"]] for x in mine)
            rows.append({"task": task, "impl": impl, "median_sps": statistics.median(sps), "per_round": sps,
                         "vs_cleanrl": None if ratio is None else round(ratio, 3)})
            print(f"| {task} | {impl} | {statistics.median(sps):.1f} | {', '.join(f'{s:.0f}' for s in sps)} | "
                  + ("" if ratio is None else f"{ratio:.2f}x") + " |")
    out = ROOT / "benchmarks" / "results" / f"{args.name}.json"
    out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "machine": machine(), "rows": rows,
                               "runs": runs}, indent=2) + "\n")
    print(f"\nwrote {out}")
