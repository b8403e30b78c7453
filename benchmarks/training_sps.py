"""Training speed: our training files vs Stable-Baselines3's DQN with the same hyperparameters.

    python benchmarks/training_sps.py                      # CartPole and Pong
    python benchmarks/training_sps.py --tasks cartpole

- cartpole: CleanRL's CartPole settings (lr 2.5e-4, buffer 10k, batch 128, train every 10, target
  every 500, learning starts 10k, epsilon 1 -> 0.05 over half the run), ``--cartpole-steps`` in all.
  SPS over the whole run, warm-up included, as a user experiences it.
- pong: the Atari pipeline in its learning phase: PongNoFrameskip-v4, buffer 10k, batch 32, train
  every 4, target every 1000, lr 1e-4; ``--pong-warmup`` random steps, then ``--pong-steps``
  learning steps timed on their own. Ours in fp32 and with ``--bf16``.

Each measurement runs in its own process, one after the other, with torch's default threads.
SB3 uses its own Atari wrappers and its Huber loss with gradient clipping at 10; ours the same
loss and clipping (`--loss huber --max-grad-norm 10` are dqn_atari's defaults). For CartPole SB3
has no MSE option, so its loss is Huber there while ours is MSE (CleanRL's choice): the network
sizes, batch and update counts are identical. Needs ``pip install -e ".[bench]"``.
Writes ``benchmarks/results/training_sps.json``.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from classic_control import machine  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

SB3_CARTPOLE = """
import sys, time, gymnasium as gym
from stable_baselines3 import DQN
steps = int(sys.argv[1])
model = DQN("MlpPolicy", gym.make("CartPole-v1"), learning_rate=2.5e-4, buffer_size=10_000, learning_starts=10_000,
            batch_size=128, gamma=0.99, target_update_interval=500, train_freq=10, gradient_steps=1,
            exploration_fraction=0.5, exploration_initial_eps=1.0, exploration_final_eps=0.05,
            policy_kwargs={"net_arch": [120, 84]}, seed=1, device="cpu", verbose=0)
start = time.time()
model.learn(total_timesteps=steps)
print(f"SPS {steps / (time.time() - start):.1f}")
"""

SB3_PONG = """
import sys, time, ale_py, gymnasium as gym
gym.register_envs(ale_py)
from stable_baselines3 import DQN
from stable_baselines3.common.env_util import make_atari_env
from stable_baselines3.common.vec_env import VecFrameStack
warmup, steps = int(sys.argv[1]), int(sys.argv[2])
env = VecFrameStack(make_atari_env("PongNoFrameskip-v4", n_envs=1, seed=1), 4)
model = DQN("CnnPolicy", env, learning_rate=1e-4, buffer_size=10_000, learning_starts=warmup, batch_size=32,
            gamma=0.99, target_update_interval=1000, train_freq=4, gradient_steps=1, exploration_fraction=0.1,
            exploration_final_eps=0.01, optimize_memory_usage=False, seed=1, device="cpu", verbose=0)
model.learn(total_timesteps=warmup)
start = time.time()
model.learn(total_timesteps=steps, reset_num_timesteps=False)
print(f"SPS {steps / (time.time() - start):.1f}")
"""


@dataclass
class Args:
    tasks: list[str] = field(default_factory=lambda: ["cartpole", "pong"])
    """cartpole and/or pong"""
    cartpole_steps: int = 100_000
    """CartPole steps per run (learning starts at 10k)"""
    pong_warmup: int = 2_000
    """Pong steps before learning starts (not timed)"""
    pong_steps: int = 4_000
    """Pong learning-phase steps timed"""


def ours(script: str, *flags: str) -> tuple[float, float]:
    """(SPS over the whole loop, SPS while learning) from the line the training file prints."""
    out = subprocess.run([sys.executable, script, *flags, "--eval-freq", "0", "--eval-episodes", "1",
                          "--checkpoint-freq", "0", "--output-dir", "/tmp/dqn_benchmarks", "--device", "cpu"],
                         cwd=ROOT, capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    match = re.search(r"trained \d+ steps in [\d.]+ s \((\d+) sps; (\d+) sps while learning\)", out.stdout)
    if not match:
        raise RuntimeError(out.stdout[-1000:] + out.stderr[-2000:])
    return float(match.group(1)), float(match.group(2))


def sb3(code: str, *argv: str) -> float:
    out = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True)
    match = re.search(r"SPS ([\d.]+)", out.stdout)
    if not match:
        raise RuntimeError(out.stderr[-2000:])
    return float(match.group(1))


if __name__ == "__main__":
    args = tyro.cli(Args)
    rows = []
    if "cartpole" in args.tasks:
        start = time.time()
        whole, _ = ours("algos/dqn_cartpole.py", "--total-timesteps", str(args.cartpole_steps))
        rows.append({"task": "CartPole-v1", "impl": "ours (dqn_cartpole.py)", "sps": round(whole)})
        theirs = sb3(SB3_CARTPOLE, str(args.cartpole_steps))
        rows.append({"task": "CartPole-v1", "impl": "SB3 DQN", "sps": round(theirs)})
        print(rows[-2:], f"({time.time() - start:.0f} s)", flush=True)
    if "pong" in args.tasks:
        total = str(args.pong_warmup + args.pong_steps)
        flags = ["--total-timesteps", total, "--learning-starts", str(args.pong_warmup)]
        for name, extra in (("ours (dqn_atari.py)", []), ("ours (dqn_atari.py --bf16)", ["--bf16"])):
            _, learning = ours("algos/dqn_atari.py", *flags, *extra)
            rows.append({"task": "PongNoFrameskip-v4 (learning phase)", "impl": name, "sps": round(learning)})
            print(rows[-1], flush=True)
        rows.append({"task": "PongNoFrameskip-v4 (learning phase)", "impl": "SB3 DQN",
                     "sps": round(sb3(SB3_PONG, str(args.pong_warmup), str(args.pong_steps)))})
        print(rows[-1], flush=True)
    print("\n| task | implementation | steps / s | vs SB3 |\n|---|---|---|---|")
    for row in rows:
        base = next(r["sps"] for r in rows if r["task"] == row["task"] and r["impl"] == "SB3 DQN")
        print(f"| {row['task']} | {row['impl']} | {row['sps']} | {row['sps'] / base:.2f}x |")
    out = ROOT / "benchmarks" / "results" / "training_sps.json"
    out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "machine": machine(), "rows": rows},
                              indent=2) + "\n")
    print(f"\nwrote {out}")
