"""Where a training cycle of ``algos/dqn_atari.py`` (or ``dqn_cartpole.py``) spends its time, part by part.

    python experiments/loop_profile.py                 # Pong, peer_speed's settings, fp32
    python experiments/loop_profile.py --bf16
    python experiments/loop_profile.py --task cartpole

1. In the loop: the training file runs unchanged, in this process, with peer_speed.py's settings
   (pong: learning from step 1k, buffer 10k, batch 32, a gradient step every 4 env steps;
   cartpole: the file's defaults, CleanRL's, learning from 10k, a step every 10). Each part it
   calls is wrapped in a timer that counts its own time, without the time of the parts it calls
   (a forward pass inside ``greedy_action`` counts once, as the forward pass). A cycle is the env
   steps of one gradient step; each part's time is its total over the learning phase divided by
   the cycles in it. "loop body" is what is left of the measured wall time: the lines of the loop
   itself between the calls, and the timers' own cost (under a microsecond a call).
2. On its own: the same parts with the same objects, each in a tight loop after the run (the env
   on random actions, acting on one fixed frame stack, a full update on one fixed batch, ...).

A part that costs more in the loop than on its own loses time to what runs around it (caches,
sleeping threads), not to its own code. Run it on an idle machine. Writes
``experiments/results/<name>.json``.
"""

from __future__ import annotations

import gc
import json
import resource
import runpy
import sys
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from classic_control import machine  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import dqn_core.envs.atari  # noqa: E402
import dqn_core.envs.classic  # noqa: E402
import dqn_core.evaluation  # noqa: E402
import dqn_core.run  # noqa: E402
import dqn_core.td  # noqa: E402
from dqn_core.experiment import Experiment  # noqa: E402
from dqn_core.networks import NatureCNN, QNetwork  # noqa: E402
from dqn_core.replay.buffers import FrameReplayBuffer, ReplayBuffer  # noqa: E402

TASKS = {  # training file, its flags, and the default length of the run
    "pong": ("dqn_atari.py", ["--env-id", "PongNoFrameskip-v4", "--buffer-size", "10000", "--batch-size", "32",
                              "--train-frequency", "4"], 7_000, 1_000),
    "cartpole": ("dqn_cartpole.py", ["--env-id", "CartPole-v1"], 40_000, 10_000),
}


@dataclass
class Args:
    task: str = "pong"
    """pong (dqn_atari.py) or cartpole (dqn_cartpole.py)"""
    total_timesteps: int | None = None
    """agent steps of the run (None: pong 7k, cartpole 40k)"""
    learning_starts: int | None = None
    """steps before the first gradient step (None: pong 1k, cartpole 10k)"""
    bf16: bool = False
    """run the training file with --bf16"""
    repeats: int = 300
    """calls per part when it is timed on its own"""
    name: str | None = None
    """results file name without .json (None: loop_profile_<task>, with _bf16 for --bf16)"""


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

    def gc_callback(self, phase: str, info: dict) -> None:
        """Python's garbage collector as a part of its own, taken out of the part it interrupted."""
        if phase == "start":
            self.gc_start = time.perf_counter()
        elif self.on:
            elapsed = time.perf_counter() - self.gc_start
            self.total[f"python gc (generation {info['generation']})"] += elapsed
            self.calls[f"python gc (generation {info['generation']})"] += 1
            if self.stack:
                self.stack[-1][1] += elapsed


def forward_name(obs: torch.Tensor) -> str:
    if obs.shape[0] == 1:
        return "forward, batch 1 (act)"
    return "forward, batch (update)" if torch.is_grad_enabled() else "forward, batch (target, no grad)"


def instrument(timers: Timers, envs: list, buffers: list, optimizers: list, networks: list) -> None:
    """Wraps every part the training file calls; the objects it builds are collected into the lists."""
    def timed_env(make):
        def make_env(*args, **kwargs):
            env = make(*args, **kwargs)
            if not envs:  # the first env is the training env; the second, for evaluation, is left alone
                env.step = timers.wrap("env.step", env.step)
                env.reset = timers.wrap("env.reset", env.reset)
            envs.append(env)
            return env
        return make_env
    dqn_core.envs.atari.make_atari_env = timed_env(dqn_core.envs.atari.make_atari_env)
    dqn_core.envs.classic.make_classic_env = timed_env(dqn_core.envs.classic.make_classic_env)

    dqn_core.evaluation.greedy_action = timers.wrap("greedy_action (rest)", dqn_core.evaluation.greedy_action)
    dqn_core.td.td_target = timers.wrap("td_target", dqn_core.td.td_target)
    dqn_core.td.dqn_loss = timers.wrap("dqn_loss", dqn_core.td.dqn_loss)
    for cls, method, name in ((FrameReplayBuffer, "add", "buffer.add"),
                              (FrameReplayBuffer, "sample", "buffer.sample"),
                              (ReplayBuffer, "add", "buffer.add"), (ReplayBuffer, "sample", "buffer.sample"),
                              (QNetwork, "load_state_dict", "target sync"),
                              (Experiment, "log_episode", "run.log_episode"),
                              (Experiment, "log_train", "run.log_train"),
                              (Experiment, "after_step", "run.after_step"),
                              (NatureCNN, "load_state_dict", "target sync")):
        setattr(cls, method, timers.wrap(name, getattr(cls, method)))
    for cls in (FrameReplayBuffer, ReplayBuffer):
        def buffer_init(self, *args, __init=cls.__init__, **kwargs):
            __init(self, *args, **kwargs)
            buffers.append(self)
        cls.__init__ = buffer_init

    for cls in (NatureCNN, QNetwork):
        def timed_forward(self, obs, __forward=cls.forward):
            if all(n is not self for n in networks):
                networks.append(self)
            return timers.wrap(forward_name(obs), __forward)(self, obs)
        cls.forward = timed_forward

    backward = torch.Tensor.backward
    torch.Tensor.backward = timers.wrap("backward", backward)
    dqn_core.run.clip_grad_norm = timers.wrap("clip_grad_norm", dqn_core.run.clip_grad_norm)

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


def isolated(env, rb, q_network, target_network, optimizer, run_args, repeats: int) -> dict[str, float]:
    """Each part on its own, in a tight loop, per call (ms), with the settings of the run."""
    from dqn_core.run import bf16_autocast
    from dqn_core.td import dqn_loss, td_target

    device = torch.device("cpu")
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    n_actions = int(env.action_space.n)
    steps = repeats * run_args.train_frequency

    def env_step():
        nonlocal obs
        obs, _, terminated, truncated, _ = env.step(int(rng.integers(n_actions)))
        if terminated or truncated:
            obs, _ = env.reset()
    fixed = np.array(obs)
    stream, last = [], env.reset(seed=1)[0]  # real transitions of a new episode, copied, stored in order
    for _ in range(steps):
        next_obs, reward, terminated, truncated, _ = env.step(int(rng.integers(n_actions)))
        stream.append((np.array(last), np.array(next_obs), float(reward), bool(terminated), bool(truncated)))
        last = env.reset()[0] if terminated or truncated else next_obs
    rb.end_episode()

    def add_stream() -> float:
        start = time.perf_counter()
        for o, n, r, term, trunc in stream:
            rb.add(o, n, 0, r, term, trunc)
        return (time.perf_counter() - start) / len(stream) * 1e3
    data = rb.sample(run_args.batch_size)

    def update():  # the loop's update, on one fixed batch
        with bf16_autocast(device, run_args.bf16):
            with torch.no_grad():
                target = td_target(data.rewards, data.discounts, target_network(data.next_obs))
            q_sa = q_network(data.obs).gather(1, data.actions.unsqueeze(1)).squeeze(1)
            loss = dqn_loss(q_sa, target, run_args.loss)
        optimizer.zero_grad()
        loss.backward()
        if run_args.max_grad_norm > 0:
            dqn_core.run.clip_grad_norm(q_network.parameters(), run_args.max_grad_norm)
        optimizer.step()
    return {
        "env.step": per_call_ms(env_step, steps),
        "greedy_action": per_call_ms(lambda: dqn_core.evaluation.greedy_action(q_network, fixed, device), steps),
        "buffer.add": add_stream(),
        "buffer.sample": per_call_ms(lambda: rb.sample(run_args.batch_size), repeats),
        UPDATE: per_call_ms(update, repeats),
    }


UPDATE = "update (target, forward, loss, backward, clip, Adam)"
UPDATE_PARTS = ("forward, batch (target, no grad)", "forward, batch (update)", "td_target", "dqn_loss", "backward",
                "clip_grad_norm", "optimizer.step", "optimizer.zero_grad")


def main(args: Args) -> None:
    torch.set_flush_denormal(True)
    script, task_flags, default_steps, default_start = TASKS[args.task]
    total = args.total_timesteps or default_steps
    learning_starts = default_start if args.learning_starts is None else args.learning_starts
    timers, envs, buffers, optimizers, networks = Timers(), [], [], [], []
    instrument(timers, envs, buffers, optimizers, networks)
    gc.callbacks.append(timers.gc_callback)
    marks: dict[str, object] = {}
    after_step = Experiment.after_step

    def mark(self, step, obs, epsilon):  # switches the timers on for the learning phase only
        if step == learning_starts + 1:
            marks["start"], marks["args"], timers.on = time.perf_counter(), self.args, True
            marks["faults"] = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        after_step(self, step, obs, epsilon)
        if step == total - 1:
            marks["end"], timers.on = time.perf_counter(), False
            marks["faults"] = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - marks["faults"]
    Experiment.after_step = mark

    flags = [*task_flags, "--total-timesteps", str(total), "--learning-starts", str(learning_starts),
             "--eval-freq", "0", "--eval-episodes", "1", "--eval-max-steps", "1", "--checkpoint-freq", "0",
             "--output-dir", "/tmp/dqn_loop_profile", "--device", "cpu", "--seed", "1"] + (["--bf16"] * args.bf16)
    sys.argv = [str(ROOT / "algos" / script), *flags]
    runpy.run_path(sys.argv[0], run_name="__main__")

    run_args = marks["args"]
    every = run_args.train_frequency
    steps = total - 1 - (learning_starts + 1)
    cycles = steps / every
    wall_ms = (marks["end"] - marks["start"]) * 1e3 / cycles
    parts = {name: t * 1e3 / cycles for name, t in sorted(timers.total.items(), key=lambda kv: -kv[1])}
    parts["loop body (the rest of the wall time)"] = wall_ms - sum(parts.values())

    q_network = networks[0]
    target_network = next(n for n in networks if n is not q_network)
    alone = isolated(envs[0], buffers[0], q_network, target_network, optimizers[0], run_args, args.repeats)

    def per_call(names: tuple[str, ...], calls_of: str) -> float:
        return sum(timers.total[k] for k in names) * 1e3 / max(timers.calls[calls_of], 1)
    in_loop = {
        "env.step": per_call(("env.step", "env.reset"), "env.step"),
        "greedy_action": per_call(("greedy_action (rest)", "forward, batch 1 (act)"), "greedy_action (rest)"),
        "buffer.add": per_call(("buffer.add",), "buffer.add"),
        "buffer.sample": per_call(("buffer.sample",), "buffer.sample"),
        UPDATE: per_call(UPDATE_PARTS, "optimizer.step"),
    }

    sps = every * 1e3 / wall_ms
    faults = marks["faults"] / cycles  # minor page faults: fresh memory the kernel maps in and zeroes
    print(f"\n{script}, learning phase: {steps} steps, {cycles:.0f} cycles of {every} steps, {wall_ms:.3f} ms per "
          f"cycle = {sps:.1f} steps/s{' (bf16)' if args.bf16 else ''}, {torch.get_num_threads()} threads, "
          f"{faults:.0f} page faults per cycle\n")
    print("| part | ms per cycle | share |\n|---|---|---|")
    for name, ms in parts.items():
        print(f"| {name} | {ms:.3f} | {ms / wall_ms:.1%} |")
    print(f"| **cycle (measured wall time)** | **{wall_ms:.3f}** | 100 % |\n")
    print("| part | ms per call in the loop | ms per call on its own | loop / alone |\n|---|---|---|---|")
    for name, ms in alone.items():
        print(f"| {name} | {in_loop[name]:.4f} | {ms:.4f} | {in_loop[name] / ms:.2f}x |")

    name = args.name or f"loop_profile_{args.task}" + "_bf16" * args.bf16
    out = ROOT / "experiments" / "results" / f"{name}.json"
    out.write_text(json.dumps({
        "command": f"python experiments/loop_profile.py --task {args.task}" + " --bf16" * args.bf16,
        "machine": machine(), "threads": torch.get_num_threads(), "script": script, "flags": flags,
        "learning_steps": steps, "cycles": cycles, "cycle_ms": round(wall_ms, 4), "steps_per_s": round(sps, 1),
        "page_faults_per_cycle": round(faults, 1),
        "parts_ms_per_cycle": {k: round(v, 4) for k, v in parts.items()},
        "per_call_ms": {k: {"in_loop": round(in_loop[k], 4), "alone": round(v, 4)} for k, v in alone.items()},
    }, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    args = tyro.cli(Args)
    if args.task not in TASKS:
        raise SystemExit(f"error: --task must be one of {', '.join(TASKS)}, got {args.task!r}")
    main(args)
