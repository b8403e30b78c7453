"""Adam's step on CPU with denormal floats in its state, with and without flush-to-zero.

    python experiments/denormals.py                                  # synthetic state
    python experiments/denormals.py --checkpoint runs/<run>/checkpoints/dqn_atari_500000_steps.pt

Why: in a long Atari run many weights get exactly zero gradient on most updates (inputs from dead
ReLU units). Adam's moment estimates for them decay by 0.9 and 0.999 per step and spend thousands
of steps as denormal (subnormal) floats, which x86 CPUs compute with slowly. The training files
therefore call ``torch.set_flush_denormal(True)`` first thing.

Each case runs in a fresh process (the flag must be set before torch starts its worker threads):
a Nature-CNN (6 actions) and its Adam, either the optimizer state of a real checkpoint or a
synthetic one in which half the entries of the moments are denormal and get zero gradient. The
gradient elsewhere is random. The script times ``optimizer.step()`` (median of 30) for SB3's
default Adam and for ours (``fused=True``), flush off and on.
Writes ``experiments/results/denormals.json`` (``denormals_checkpoint.json`` with ``--checkpoint``).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import tyro

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from classic_control import machine  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

CASE = """
import sys, time, numpy as np, torch
fused, flush, checkpoint = sys.argv[1] == "fused", sys.argv[2] == "on", sys.argv[3]
torch.set_flush_denormal(flush)
from dqn_core.networks import NatureCNN, for_speed
torch.manual_seed(0)
q = for_speed(NatureCNN(6))
opt = torch.optim.Adam(q.parameters(), lr=1e-4, fused=fused)
tiny = torch.finfo(torch.float32).tiny
if checkpoint:
    saved = torch.load(checkpoint, map_location="cpu", weights_only=True)
    saved = saved.get("parts", saved)  # checkpoints before format 2 kept the parts at the top level
    q.load_state_dict(saved["q_network"])
    flags = {key: opt.param_groups[0][key] for key in ("fused", "foreach")}
    opt.load_state_dict(saved["optimizer"])
    opt.param_groups[0].update(flags)  # keep the implementation asked for, not the saved one
else:
    for p in q.parameters():
        p.grad = torch.randn_like(p) * 1e-3
    opt.step()
    for p in q.parameters():
        dead = torch.rand_like(p) < 0.5
        for name in ("exp_avg", "exp_avg_sq"):
            opt.state[p][name][dead] = 1e-39
for p in q.parameters():
    dead = opt.state[p]["exp_avg"].abs() < tiny
    p.grad = torch.where(dead, torch.zeros_like(p), torch.randn_like(p) * 1e-3)
times = []
for _ in range(30):
    start = time.perf_counter()
    opt.step()
    times.append(time.perf_counter() - start)
moments = [s["exp_avg_sq"] for s in opt.state.values()]
share = np.mean([((v != 0) & (v.abs() < tiny)).float().mean().item() for v in moments])
print(f"MS {np.median(times) * 1e3:.3f} DENORMAL {share:.3f}")
"""


@dataclass
class Args:
    checkpoint: str = ""
    """a dqn_atari checkpoint whose optimizer state to use (default: a synthetic state)"""


def case(optimizer: str, flush: str, checkpoint: str) -> tuple[float, float]:
    out = subprocess.run([sys.executable, "-c", CASE, optimizer, flush, checkpoint], cwd=ROOT,
                         capture_output=True, text=True)
    match = re.search(r"MS ([\d.]+) DENORMAL ([\d.]+)", out.stdout)
    if not match:
        raise RuntimeError(out.stderr[-2000:])
    return float(match.group(1)), float(match.group(2))


if __name__ == "__main__":
    args = tyro.cli(Args)
    rows = []
    for optimizer, label in (("default", "torch.optim.Adam (SB3's default)"), ("fused", "Adam(fused=True) (ours)")):
        for flush in ("off", "on"):
            ms, share = case(optimizer, flush, args.checkpoint)
            rows.append({"optimizer": label, "flush_denormal": flush, "step_ms": ms, "denormal_share_after": share})
            print(rows[-1], flush=True)
    state = args.checkpoint or "synthetic (half the moments denormal)"
    print(f"\nstate: {state}\n\n| optimizer | flush denormal | step (ms) |\n|---|---|---|")
    for row in rows:
        print(f"| {row['optimizer']} | {row['flush_denormal']} | {row['step_ms']:.2f} |")
    out = ROOT / "experiments" / "results" / ("denormals_checkpoint.json" if args.checkpoint else "denormals.json")
    out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "machine": machine(), "state": state,
                               "rows": rows}, indent=2) + "\n")
    print(f"\nwrote {out}")
