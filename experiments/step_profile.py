"""One learning step of the Atari 100k files, part by part in ms, beside the FLOP floor of its network.

    python experiments/step_profile.py                      # both: data-efficient Rainbow and every-step DQN
    python experiments/step_profile.py --algo rainbow_der --steps 300

What is timed is the training file's own step, call for call, replayed here on the objects the file builds (its
network through ``build_q_network``, its buffer class and settings, Adam and the clip as the file sets them): one
env step with its ``add``, then the update. The buffer is first filled with ``--fill`` transitions of random play
on RoadRunner (the 100k preset keeps up to 100k; the tree and the ring cost the same at any fill for a batch of
32), priorities spread as a run's are (drawn from a log-normal, so the tree is not flat). Each part's time is
``perf_counter`` around its calls (the CPU backend runs synchronously), summed over ``--steps`` steps after
``--warmup``, one torch thread (as ``benchmarks/learning_cpu.py`` measures), divided by the steps.

The FLOP floor counts the multiply-adds of every layer (2 FLOPs each) for one frame stack, times the batch: a
forward is 1x, a backward 2x (input and weight gradients; 1x for the first layer, which needs no input gradient).
"peak" is one core's fp32 peak at ``--ghz`` (2 x 16-float FMA units: 64 FLOPs per cycle with AVX-512, 32 with
AVX2). Writes ``experiments/results/step_profile_<simd>.json`` with the machine. Run it on an idle machine.
"""

from __future__ import annotations

import copy
import json
import os
import sys
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))
from classic_control import machine  # noqa: E402

from dqn_core.envs.atari import make_atari_env  # noqa: E402
from dqn_core.evaluation import greedy_action  # noqa: E402
from dqn_core.networks import build_q_network  # noqa: E402
from dqn_core.replay.buffers import FrameReplayBuffer  # noqa: E402
from dqn_core.replay.prioritized import PrioritizedFrameReplayBuffer  # noqa: E402
from dqn_core.run import clip_grad_norm  # noqa: E402
from dqn_core.td import categorical_loss, categorical_target, dqn_loss, td_target  # noqa: E402


@dataclass
class Args:
    algo: tuple[str, ...] = ("rainbow_der", "dqn_every_step")
    """rainbow_der (rainbow_atari.py, the docs/atari100k.md preset) and/or dqn_every_step (dqn_atari.py)"""
    env_id: str = "RoadRunnerNoFrameskip-v4"
    """the game played to fill the buffer and to time env.step"""
    fill: int = 20_000
    """transitions of random play stored before timing (at most --buffer-size)"""
    buffer_size: int = 100_000
    """the preset's --buffer-size"""
    steps: int = 400
    """timed learning steps per algo"""
    warmup: int = 50
    """untimed learning steps first"""
    ghz: float = 2.4
    """clock for the FLOP floor's peak (this EPYC's base clock; the turbo clock makes the floor lower)"""
    name: str | None = None
    """results file name without .json (None: step_profile_<simd>)"""


ALGOS = {  # the network config and update settings of each preset (docs/atari100k.md, "Commands")
    "rainbow_der": dict(config={"kind": "data_efficient_cnn", "n_actions": 18, "in_channels": 4, "dueling": True,
                                "atoms": 51, "v_min": -10.0, "v_max": 10.0, "noisy": True, "sigma0": 0.1},
                        n_step=20, lr=1e-4, eps=1.5e-4, prioritized=True),
    "dqn_every_step": dict(config={"kind": "nature_cnn", "n_actions": 18, "in_channels": 4, "dueling": False},
                           n_step=1, lr=1e-4, eps=1e-8, prioritized=False),
}


def layers_timed(network: torch.nn.Module, obs: torch.Tensor, calls: int = 50) -> dict[str, dict[str, float]]:
    """Per conv and linear layer, in call order: the FLOPs of its forward for one frame stack, and the ms its own
    forward takes on the batch ``obs`` (train mode, no gradient; timed by hooks around the layer)."""
    found: dict[str, dict[str, float]] = {}
    hooks = []
    for name, module in network.named_modules():
        if isinstance(module, torch.nn.Conv2d):
            def flops(m, out):
                return 2.0 * out[0].numel() * m.in_channels * m.kernel_size[0] * m.kernel_size[1]
        elif hasattr(module, "weight_mu") or isinstance(module, torch.nn.Linear):
            def flops(m, out):
                noisy = 2 if hasattr(m, "weight_sigma") and m.training else 1  # the noisy weight's product too
                return 2.0 * noisy * m.in_features * m.out_features
        else:
            continue

        def before(m, inputs, name=name):
            found.setdefault(name, {"flops_per_frame_stack": 0.0, "ms": 0.0})["start"] = time.perf_counter()

        def after(m, inputs, out, name=name, flops=flops):
            found[name]["ms"] += (time.perf_counter() - found[name].pop("start")) * 1e3 / calls
            found[name]["flops_per_frame_stack"] = flops(m, out)
        hooks += [module.register_forward_pre_hook(before), module.register_forward_hook(after)]
    with torch.no_grad():
        for _ in range(calls):
            network(obs)
    for hook in hooks:
        hook.remove()
    return found


class Clock:
    """Sums perf_counter time per named part."""

    def __init__(self) -> None:
        self.ms: dict[str, float] = defaultdict(float)
        self.last = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.ms[name] += (now - self.last) * 1e3
        self.last = now


def fill_buffer(rb, env, n: int, rng: np.random.Generator) -> np.ndarray:
    obs, _ = env.reset(seed=0)
    for _ in range(n):
        next_obs, reward, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
        rb.add(obs, next_obs, 0, reward, terminated, truncated)
        obs = env.reset()[0] if terminated or truncated else next_obs
    return obs


def profile(name: str, args: Args) -> dict:
    preset = ALGOS[name]
    torch.manual_seed(1)
    rng = np.random.default_rng(1)
    env = make_atari_env(args.env_id, seed=1, frame_stack=4)
    q_network = build_q_network(preset["config"])
    target_network = copy.deepcopy(q_network).requires_grad_(False)
    optimizer = torch.optim.Adam(q_network.parameters(), lr=preset["lr"], eps=preset["eps"], fused=True)
    if preset["prioritized"]:
        rb = PrioritizedFrameReplayBuffer(args.buffer_size, stack=4, gamma=0.99, n_step=preset["n_step"], alpha=0.5,
                                          eps=1e-6, seed=1)
    else:
        rb = FrameReplayBuffer(args.buffer_size, stack=4, gamma=0.99, n_step=1, seed=1)
    obs = fill_buffer(rb, env, min(args.fill, args.buffer_size), rng)
    if preset["prioritized"]:  # a run's priorities are spread out, not all at the max
        valid = rb.valid_indices()
        rb.update_priorities(valid, rng.lognormal(0.0, 1.0, len(valid)))
    distributional = "atoms" in preset["config"]
    batch = torch.arange(32)
    clock = Clock()

    def step() -> None:
        nonlocal obs
        clock.last = time.perf_counter()
        action = greedy_action(q_network, obs, torch.device("cpu"))
        clock.lap("act (forward, batch 1)")
        next_obs, reward, terminated, truncated, _ = env.step(action)
        clock.lap("env.step")
        rb.add(obs, next_obs, action, reward, terminated, truncated)
        clock.lap("buffer.add")
        obs = env.reset()[0] if terminated or truncated else next_obs
        clock.last = time.perf_counter()
        data = rb.sample(32, 0.5) if preset["prioritized"] else rb.sample(32)
        clock.lap("buffer.sample (tree, windows, frame gather)")
        with torch.no_grad():
            if distributional:
                next_action = q_network(data.next_obs).argmax(dim=1)
                clock.lap("forward s' online, no grad (double)")
                next_probs = target_network.log_probs(data.next_obs)[batch, next_action].exp()
                clock.lap("forward s' target, no grad")
                target = categorical_target(data.rewards, data.discounts, next_probs, q_network.support)
                clock.lap("C51 projection")
            else:
                target = td_target(data.rewards, data.discounts, target_network(data.next_obs))
                clock.lap("forward s' target, no grad")
        if distributional:
            log_probs = q_network.log_probs(data.obs)[batch, data.actions]
            clock.lap("forward s online (grad)")
            losses = categorical_loss(log_probs, target)
            loss = (data.weights * losses).mean()
            clock.lap("loss")
            rb.update_priorities(data.indices, losses.detach())
            clock.lap("priority update")
        else:
            q_sa = q_network(data.obs).gather(1, data.actions.unsqueeze(1)).squeeze(1)
            clock.lap("forward s online (grad)")
            loss = dqn_loss(q_sa, target, "huber")
            clock.lap("loss")
        optimizer.zero_grad()
        clock.lap("zero_grad")
        loss.backward()
        clock.lap("backward")
        clip_grad_norm(q_network.parameters(), 10.0)
        clock.lap("clip_grad_norm")
        optimizer.step()
        clock.lap("Adam step")
        if distributional:
            q_network.reset_noise()
            target_network.reset_noise()
            clock.lap("reset_noise (both networks)")

    for _ in range(args.warmup):
        step()
    clock.ms.clear()
    sync = time.perf_counter()
    target_network.load_state_dict(q_network.state_dict())
    sync_ms = (time.perf_counter() - sync) * 1e3
    start = time.process_time()
    wall = time.perf_counter()
    for _ in range(args.steps):
        step()
    cpu_ms = (time.process_time() - start) * 1e3 / args.steps
    wall_ms = (time.perf_counter() - wall) * 1e3 / args.steps
    parts = {part: ms / args.steps for part, ms in clock.ms.items()}
    parts["target sync (every 2,000 steps, amortized)"] = sync_ms / 2000
    env.close()

    peak = args.ghz * 1e9 * (64 if torch.backends.cpu.get_cpu_capability() == "AVX512" else 32)
    layers = layers_timed(q_network, (rb.sample(32, 0.5) if preset["prioritized"] else rb.sample(32)).obs)
    for layer in layers.values():
        layer["floor_ms"] = layer["flops_per_frame_stack"] * 32 / peak * 1e3
        layer["ms / floor"] = round(layer["ms"] / layer["floor_ms"], 2)
    per_stack = [layer["flops_per_frame_stack"] for layer in layers.values()]
    forward = sum(per_stack) * 32
    backward = 2 * forward - per_stack[0] * 32  # no input gradient for the first layer
    n_forwards = 3 if distributional else 2  # s' online + s' target + s online (DQN: s' target + s online)
    network_flops = n_forwards * forward + backward
    network_ms = sum(parts[p] for p in parts if p.startswith(("forward s", "backward", "Adam")))
    return {
        "preset": {k: v for k, v in preset.items()},
        "parts_ms": {k: round(v, 4) for k, v in parts.items()},
        "sum_of_parts_ms": round(sum(parts.values()), 3),
        "wall_ms_per_step": round(wall_ms, 3), "cpu_ms_per_step": round(cpu_ms, 3),
        "layers (forward, batch 32)": {k: {key: round(v, 4) for key, v in layer.items()}
                                       for k, layer in layers.items()},
        "network_gflop_per_update": round(network_flops / 1e9, 4),
        "floor_ms_at_peak": round(network_flops / peak * 1e3, 3),
        "network_ms (batch forwards, backward, Adam)": round(network_ms, 3),
        "cpu_ms_per_step / network_ms": round(cpu_ms / network_ms, 3),
        "network_ms / floor": round(network_ms / (network_flops / peak * 1e3), 2),
    }


def main(args: Args) -> None:
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    results = {}
    for name in args.algo:
        if name not in ALGOS:
            raise SystemExit(f"error: --algo must be among {', '.join(ALGOS)}, got {name!r}")
        results[name] = profile(name, args)
        r = results[name]
        print(f"\n{name}: {r['wall_ms_per_step']:.2f} ms wall, {r['cpu_ms_per_step']:.2f} ms CPU per step; "
              f"network {r['network_gflop_per_update']} GFLOP/update, floor {r['floor_ms_at_peak']} ms, measured "
              f"{r['network_ms (batch forwards, backward, Adam)']} ms (forwards, backward, Adam)")
        print("| part | ms per step | share |\n|---|---|---|")
        for part, ms in sorted(r["parts_ms"].items(), key=lambda kv: -kv[1]):
            print(f"| {part} | {ms:.3f} | {ms / r['sum_of_parts_ms']:.1%} |")
    out = ROOT / "experiments" / "results" / f"{args.name or 'step_profile_' + machine()['simd'].lower()}.json"
    out.write_text(json.dumps({"command": "python experiments/step_profile.py " + " ".join(sys.argv[1:]),
                               "machine": machine(), "load": os.getloadavg(), "threads": 1, "args": vars(args),
                               "results": results}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main(tyro.cli(Args))
