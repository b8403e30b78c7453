"""Where a training cycle of ``algos/dqn_atari.py`` spends its time, next to each part on its own.

    python benchmarks/loop_profile.py                 # Pong, peer_speed's settings, fp32
    python benchmarks/loop_profile.py --bf16

1. In the loop: the training file runs unchanged, in this process, with peer_speed.py's Pong
   settings (learning from step 1k, buffer 10k, batch 32, a gradient step every 4 env steps). Each
   part it calls is wrapped in a timer that counts its own time, without the time of the parts
   it calls (a forward pass inside ``greedy_action`` counts once, as the forward pass). A cycle is
   the 4 env steps of one gradient step; each part's time is its total over the learning phase
   divided by the cycles in it. "loop body" is what is left of the measured wall time: the lines
   of the loop itself between the calls.
2. On its own: the same parts with the same objects, each in a tight loop after the run (the env
   on random actions, acting on one fixed frame stack, a full update on one fixed batch, ...).

A part that costs more in the loop than on its own loses time to what runs around it (caches,
sleeping threads), not to its own code. Run it on an idle machine. Writes
``benchmarks/results/<name>.json``.
"""

from __future__ import annotations

import json
import runpy
import sys
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parent))
from classic_control import machine  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import dqn_core.atari  # noqa: E402
import dqn_core.evaluation  # noqa: E402
import dqn_core.td  # noqa: E402
from dqn_core.buffers import FrameReplayBuffer  # noqa: E402
from dqn_core.experiment import Experiment  # noqa: E402
from dqn_core.networks import NatureCNN  # noqa: E402


@dataclass
class Args:
    total_timesteps: int = 7_000
    """agent steps of the run (learning from step --learning-starts)"""
    learning_starts: int = 1_000
    """random steps before the first gradient step"""
    bf16: bool = False
    """run the training file with --bf16"""
    repeats: int = 300
    """calls per part when it is timed on its own"""
    name: str | None = None
    """results file name without .json (None: loop_profile, or loop_profile_bf16)"""


class Timers:
    """Exclusive time per part: a part's own time, without the timed parts it calls."""

    def __init__(self) -> None:
        self.total: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self.stack: list[list[float]] = []  # per open call: [start, time of its timed children]
        self.on = False

    def wrap(self, name: str, fn):
        def timed(*args, **kwargs):
            if not self.on:
                return fn(*args, **kwargs)
            frame = [time.perf_counter(), 0.0]
            self.stack.append(frame)
            try:
                return fn(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - frame[0]
                self.stack.pop()
                self.total[name] += elapsed - frame[1]
                self.calls[name] += 1
                if self.stack:
                    self.stack[-1][1] += elapsed
        return timed


def forward_name(obs: torch.Tensor) -> str:
    if obs.shape[0] == 1:
        return "forward, batch 1 (act)"
    return "forward, batch (update)" if torch.is_grad_enabled() else "forward, batch (target, no grad)"


def instrument(timers: Timers, envs: list, buffers: list, optimizers: list, networks: list) -> None:
    """Wraps every part the training file calls; the objects it builds are collected into the lists."""
    make_env = dqn_core.atari.make_atari_env

    def make_atari_env(*args, **kwargs):
        env = make_env(*args, **kwargs)
        if not envs:  # the first env is the training env; the second, for evaluation, is left alone
            env.step = timers.wrap("env.step", env.step)
            env.reset = timers.wrap("env.reset", env.reset)
        envs.append(env)
        return env
    dqn_core.atari.make_atari_env = make_atari_env

    dqn_core.evaluation.greedy_action = timers.wrap("greedy_action (rest)", dqn_core.evaluation.greedy_action)
    dqn_core.td.td_target = timers.wrap("td_target", dqn_core.td.td_target)
    dqn_core.td.dqn_loss = timers.wrap("dqn_loss", dqn_core.td.dqn_loss)
    for cls, method, name in ((FrameReplayBuffer, "add", "buffer.add"),
                              (FrameReplayBuffer, "sample", "buffer.sample"),
                              (Experiment, "log_episode", "run.log_episode"),
                              (Experiment, "log_train", "run.log_train"),
                              (Experiment, "after_step", "run.after_step"),
                              (NatureCNN, "load_state_dict", "target sync")):
        setattr(cls, method, timers.wrap(name, getattr(cls, method)))
    init_buffer = FrameReplayBuffer.__init__

    def buffer_init(self, *args, **kwargs):
        init_buffer(self, *args, **kwargs)
        buffers.append(self)
    FrameReplayBuffer.__init__ = buffer_init

    forward = NatureCNN.forward

    def timed_forward(self, obs):
        if all(n is not self for n in networks):
            networks.append(self)
        return timers.wrap(forward_name(obs), forward)(self, obs)
    NatureCNN.forward = timed_forward

    backward = torch.Tensor.backward
    torch.Tensor.backward = timers.wrap("backward", backward)
    torch.nn.utils.clip_grad_norm_ = timers.wrap("clip_grad_norm_", torch.nn.utils.clip_grad_norm_)

    class TimedAdam(torch.optim.Adam):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.step = timers.wrap("optimizer.step", self.step)
            self.zero_grad = timers.wrap("optimizer.zero_grad", self.zero_grad)
            optimizers.append(self)
    torch.optim.Adam = TimedAdam


def per_call_ms(fn, repeats: int) -> float:
    fn()  # warm
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats * 1e3


def isolated(env, rb: FrameReplayBuffer, q_network, target_network, optimizer, repeats: int,
             bf16: bool) -> dict[str, float]:
    """Each part on its own, in a tight loop, per call (ms)."""
    from dqn_core.run import bf16_autocast
    from dqn_core.td import dqn_loss, td_target

    device = torch.device("cpu")
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    n_actions = int(env.action_space.n)

    def env_step():
        nonlocal obs
        obs, _, terminated, truncated, _ = env.step(int(rng.integers(n_actions)))
        if terminated or truncated:
            obs, _ = env.reset()
    fixed = np.array(obs)
    stream, last = [], env.reset(seed=1)[0]  # real transitions of a new episode, copied, stored in order
    for _ in range(repeats * 4):
        next_obs, reward, terminated, truncated, _ = env.step(int(rng.integers(n_actions)))
        stream.append((np.array(last), np.array(next_obs), float(reward), bool(terminated), bool(truncated)))
        last = env.reset()[0] if terminated or truncated else next_obs
    rb.end_episode()

    def add_stream() -> float:
        start = time.perf_counter()
        for o, n, r, term, trunc in stream:
            rb.add(o, n, 0, r, term, trunc)
        return (time.perf_counter() - start) / len(stream) * 1e3
    data = rb.sample(32)

    def update():
        with bf16_autocast(device, bf16):
            with torch.no_grad():
                target = td_target(data.rewards, data.discounts, target_network(data.next_obs))
            q_sa = q_network(data.obs).gather(1, data.actions.unsqueeze(1)).squeeze(1)
            loss = dqn_loss(q_sa, target, "huber")
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(q_network.parameters(), 10.0)
        optimizer.step()
    return {
        "env.step": per_call_ms(env_step, repeats * 4),
        "greedy_action": per_call_ms(lambda: dqn_core.evaluation.greedy_action(q_network, fixed, device), repeats * 4),
        "buffer.add": add_stream(),
        "buffer.sample": per_call_ms(lambda: rb.sample(32), repeats),
        "update (target + forward + loss + backward + clip + Adam)": per_call_ms(update, repeats),
    }


def main(args: Args) -> None:
    torch.set_flush_denormal(True)
    timers, envs, buffers, optimizers, networks = Timers(), [], [], [], []
    instrument(timers, envs, buffers, optimizers, networks)
    marks: dict[str, float] = {}
    after_step = Experiment.after_step

    def mark(self, step, obs, epsilon):  # switches the timers on for the learning phase only
        if step == args.learning_starts + 1:
            marks["start"], timers.on = time.perf_counter(), True
        after_step(self, step, obs, epsilon)
        if step == args.total_timesteps - 1:
            marks["end"], timers.on = time.perf_counter(), False
    Experiment.after_step = mark

    flags = ["--env-id", "PongNoFrameskip-v4", "--total-timesteps", str(args.total_timesteps), "--buffer-size",
             "10000", "--learning-starts", str(args.learning_starts), "--batch-size", "32", "--train-frequency",
             "4", "--eval-freq", "0", "--eval-episodes", "1", "--eval-max-steps", "1", "--checkpoint-freq", "0",
             "--output-dir", "/tmp/dqn_loop_profile", "--device", "cpu", "--seed", "1"] + (["--bf16"] * args.bf16)
    sys.argv = [str(ROOT / "algos" / "dqn_atari.py"), *flags]
    runpy.run_path(sys.argv[0], run_name="__main__")

    steps = args.total_timesteps - 1 - (args.learning_starts + 1)
    cycles = steps / 4
    wall_ms = (marks["end"] - marks["start"]) * 1e3 / cycles
    parts = {name: total * 1e3 / cycles for name, total in sorted(timers.total.items(), key=lambda kv: -kv[1])}
    parts["loop body (the rest of the wall time)"] = wall_ms - sum(parts.values())

    q_network = networks[0]
    target_network = next(n for n in networks if n is not q_network)
    alone = isolated(envs[0], buffers[0], q_network, target_network, optimizers[0], args.repeats, args.bf16)
    in_loop = {
        "env.step": (timers.total["env.step"] + timers.total["env.reset"]) * 1e3 / max(timers.calls["env.step"], 1),
        "greedy_action": (timers.total["greedy_action (rest)"] + timers.total["forward, batch 1 (act)"]) * 1e3
        / max(timers.calls["greedy_action (rest)"], 1),
        "buffer.add": timers.total["buffer.add"] * 1e3 / max(timers.calls["buffer.add"], 1),
        "buffer.sample": timers.total["buffer.sample"] * 1e3 / max(timers.calls["buffer.sample"], 1),
        "update (target + forward + loss + backward + clip + Adam)": sum(
            timers.total[k] for k in ("forward, batch (target, no grad)", "forward, batch (update)", "td_target",
                                      "dqn_loss", "backward", "clip_grad_norm_", "optimizer.step",
                                      "optimizer.zero_grad")) * 1e3 / max(timers.calls["optimizer.step"], 1),
    }

    print(f"\nlearning phase: {steps} steps, {cycles:.0f} cycles, {wall_ms:.2f} ms per cycle "
          f"= {4e3 / wall_ms:.1f} steps/s{' (bf16)' if args.bf16 else ''}\n")
    print("| part | ms per cycle | share |\n|---|---|---|")
    for name, ms in parts.items():
        print(f"| {name} | {ms:.3f} | {ms / wall_ms:.1%} |")
    print(f"| **cycle (measured wall time)** | **{wall_ms:.3f}** | 100 % |\n")
    print("| part | ms per call in the loop | ms per call on its own | loop / alone |\n|---|---|---|---|")
    for name, ms in alone.items():
        print(f"| {name} | {in_loop[name]:.3f} | {ms:.3f} | {in_loop[name] / ms:.2f}x |")

    name = args.name or ("loop_profile_bf16" if args.bf16 else "loop_profile")
    out = ROOT / "benchmarks" / "results" / f"{name}.json"
    out.write_text(json.dumps({
        "command": "python benchmarks/loop_profile.py" + " --bf16" * args.bf16,
        "machine": machine(), "threads": torch.get_num_threads(), "steps": steps, "cycles": cycles,
        "cycle_ms": round(wall_ms, 3), "steps_per_s": round(4e3 / wall_ms, 1),
        "parts_ms_per_cycle": {k: round(v, 4) for k, v in parts.items()},
        "per_call_ms": {k: {"in_loop": round(in_loop[k], 4), "alone": round(v, 4)} for k, v in alone.items()},
    }, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main(tyro.cli(Args))
