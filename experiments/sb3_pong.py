"""Stable-Baselines3's DQN on Pong with the settings of our Pong seeds (issue 61), saving its network as it goes.

    # in a venv of its own with stable-baselines3 (never this project's): pip install stable-baselines3 ale-py
    python experiments/sb3_pong.py --seed 1 --stop 250000 --save-at 150000 250000 --out <folder>

The settings are those of `algos/dqn_atari.py`'s Pong runs and of the RL-Zoo Atari entry they follow:
buffer 10k, lr 1e-4, batch 32, learning from 100k steps, an update every 4 steps, target sync every
1,000 steps, Huber loss and gradient norm 10 (SB3's DQN always), epsilon 1 -> 0.01 over the first 10 %
of a 10M-step schedule (1M steps), `optimize_memory_usage` as our runs have it. The env is SB3's
`make_atari_env` (its AtariWrapper: 30 no-op starts, frame skip 4 with max over the last two frames,
episodic life, fire on reset, 84x84 grey, rewards clipped to their sign) and 4 stacked frames.
The schedule runs for 10M steps; a callback stops it at `--stop`.

At each step of `--save-at` it writes `<out>/sb3_q_net_<step>.pt`: the Q-network's state dict (SB3's
names) and the settings. `experiments/sb3_to_model.py` turns one into a model file of ours, so that
`scripts/dead_units.py` counts its dead units as it does ours. Training episodes' raw returns (SB3's
Monitor, one Pong game each) go to `<out>/episodes.csv`.

From the first learning step on, every 1,000 steps it also writes `<out>/dead_units.csv`: per ReLU layer the
share of its units that are 0 on all of a probe batch of 128 observations drawn once from the replay buffer
(our `dead_units` monitor's measure and probe size), with the first convolution's weight and bias means, so
the step a layer dies is known to 1,000 steps as it is for our runs.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import ale_py
import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_atari_env
from stable_baselines3.common.vec_env import VecFrameStack

SETTINGS = dict(buffer_size=10_000, learning_rate=1e-4, batch_size=32, learning_starts=100_000, train_freq=4,
                gradient_steps=1, target_update_interval=1_000, exploration_fraction=0.1,
                exploration_final_eps=0.01, optimize_memory_usage=True, replay_buffer_kwargs={
                    "handle_timeout_termination": False})  # SB3 refuses optimize_memory_usage without it
SCHEDULE = 10_000_000
LABELS = ("conv1", "conv2", "conv3", "head.fc1")  # our dead_units monitor's names for the Nature CNN's ReLUs


class SaveAndStop(BaseCallback):
    def __init__(self, out: Path, save_at: list[int], stop: int, settings: dict):
        super().__init__()
        self.out, self.save_at, self.stop, self.settings = out, set(save_at), stop, settings
        self.probe: torch.Tensor | None = None
        self.dead = csv.writer(dead_file := (out / "dead_units.csv").open("w", newline=""))
        self.dead_file = dead_file
        self.dead.writerow(["step", "layer", "dead_fraction", "units", "conv1_weight_mean", "conv1_bias_mean"])
        self.episodes = (out / "episodes.csv").open("w", newline="")
        self.writer = csv.writer(self.episodes)
        self.writer.writerow(["step", "return", "length"])
        self.started = time.time()

    def _on_step(self) -> bool:
        step = self.num_timesteps
        for info in self.locals.get("infos", []):
            if "episode" in info:
                self.writer.writerow([step, info["episode"]["r"], info["episode"]["l"]])
                self.episodes.flush()
        if step % 10_000 == 0:
            sps = step / (time.time() - self.started)
            print(f"step {step} | {sps:.0f} sps | eps {self.model.exploration_rate:.3f}", flush=True)
        if step >= self.model.learning_starts and step % 1_000 == 0:
            self.read_dead_units(step)
        if step in self.save_at:
            state = {k: v.detach().cpu().clone() for k, v in self.model.q_net.state_dict().items()}
            torch.save({"q_net": state, "step": step, "settings": self.settings},
                       self.out / f"sb3_q_net_{step}.pt")
        return step < self.stop

    def read_dead_units(self, step: int) -> None:
        q_net = self.model.q_net
        if self.probe is None:  # 128 stored observations, drawn once (numpy's generator with the run's seed)
            buffer = self.model.replay_buffer
            filled = buffer.buffer_size if buffer.full else buffer.pos
            slots = np.random.default_rng(self.settings["seed"]).choice(filled, size=min(128, filled), replace=False)
            self.probe = torch.as_tensor(buffer.observations[np.sort(slots), 0]).float()
        outputs = []
        relus = [m for m in q_net.modules() if isinstance(m, torch.nn.ReLU)]
        hooks = [m.register_forward_hook(lambda m, i, out: outputs.append(out.detach().flatten(1))) for m in relus]
        training = q_net.training
        q_net.eval()
        try:
            with torch.no_grad():
                q_net(self.probe)
        finally:
            q_net.train(training)
            for hook in hooks:
                hook.remove()
        conv1 = q_net.features_extractor.cnn[0]
        weight, bias = float(conv1.weight.detach().mean()), float(conv1.bias.detach().mean())
        for label, out in zip(LABELS, outputs, strict=True):
            dead = 1.0 - float((out > 0).any(dim=0).float().mean())
            self.dead.writerow([step, label, f"{dead:.4f}", out.shape[1], f"{weight:.6f}", f"{bias:.6f}"])
        self.dead_file.flush()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--stop", type=int, default=250_000)
    parser.add_argument("--save-at", type=int, nargs="+", default=[150_000, 250_000])
    parser.add_argument("--env-id", default="PongNoFrameskip-v4")
    parser.add_argument("--learning-starts", type=int, default=SETTINGS["learning_starts"],
                        help="only to try the script quickly; the runs keep the setting")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    out = Path(args.out).expanduser()
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    if hasattr(gym, "register_envs"):  # gymnasium >= 1.0 registers the ALE's ids only when asked
        gym.register_envs(ale_py)
    env = VecFrameStack(make_atari_env(args.env_id, n_envs=1, seed=args.seed), n_stack=4)
    settings = {"env_id": args.env_id, "seed": args.seed, "schedule": SCHEDULE,
                **SETTINGS, "learning_starts": args.learning_starts}
    model = DQN("CnnPolicy", env, seed=args.seed, device="cpu", verbose=0,
                **{k: v for k, v in settings.items() if k in SETTINGS})
    (out / "settings.json").write_text(json.dumps(settings, indent=1) + "\n")
    started = time.time()
    model.learn(total_timesteps=SCHEDULE, callback=SaveAndStop(out, args.save_at, args.stop, settings))
    print(f"stopped at {model.num_timesteps} steps after {time.time() - started:.0f} s")


if __name__ == "__main__":
    main()
