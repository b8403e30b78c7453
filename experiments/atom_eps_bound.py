"""Which atoms of a Rainbow head have an epsilon-bound Adam step (E16)?

    python experiments/atom_eps_bound.py <run>/checkpoints/rainbow_minatar_<step>_steps.pt --name <name>

The ``adam_epsilon_bound`` monitor counts the elements whose Adam step is bound by epsilon:
``sqrt(v_hat) < eps``, with ``v_hat`` the bias-corrected mean of the squared gradients. This splits that count of the
dueling C51 head's weights (``weight_mu`` of the value and advantage streams) by atom, next to each atom's place
on the support: an atom whose target probability is 0 on every stored transition gets next to no gradient, and
all its weights count as bound whatever they would learn. Writes ``experiments/results/<name>.json``.
"""

from __future__ import annotations

import json
import platform
from dataclasses import dataclass
from pathlib import Path

import torch
import tyro

from dqn_core.monitors import adam_root_v_hat

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Args:
    checkpoint: tyro.conf.Positional[str]
    """a rainbow_*.py checkpoint (it holds the optimizer's state)"""
    name: str = "atom_eps_bound"
    """results file name, without .json"""


def main(args: Args) -> None:
    saved = torch.load(args.checkpoint, map_location="cpu", weights_only=False)
    weights, optimizer = saved["parts"]["q_network"], saved["parts"]["optimizer"]
    group = optimizer["param_groups"][0]
    eps, beta2 = group["eps"], group["betas"][1]
    # the optimizer's state is keyed by the position of each parameter; the state dict also holds buffers
    # (the support, the noise), so the positions are those of the entries that have optimizer state
    buffers = {"support", "eps_in", "eps_out"}
    names = [k for k in weights if k.rsplit(".", 1)[-1] not in buffers]
    support = weights["support"].tolist()
    atoms = len(support)
    result = {"checkpoint": args.checkpoint, "step": saved.get("step"), "adam_eps": eps, "support": support,
              "command": f"python experiments/atom_eps_bound.py {args.checkpoint} --name {args.name}",
              "machine": {"cpu": platform.processor() or platform.machine(), "torch": torch.__version__}}
    for index, name in enumerate(names):
        state = optimizer["state"][index]
        bound = (adam_root_v_hat(state, beta2) < eps).float()
        result.setdefault("parameters", {})[name] = round(float(bound.mean()), 4)
        if name.endswith("weight_mu"):  # rows: atoms (value), or actions x atoms (advantage)
            per_atom = bound.reshape(-1, atoms, bound.shape[-1]).mean(dim=(0, 2))
            result.setdefault("per_atom", {})[name] = [round(float(x), 4) for x in per_atom]
            result.setdefault("atoms_all_bound", {})[name] = int((per_atom == 1.0).sum())
    out = ROOT / "experiments" / "results" / f"{args.name}.json"
    out.write_text(json.dumps(result, indent=1) + "\n")
    for name, per_atom in result["per_atom"].items():
        used = [f"{z:g}: {b:.2f}" for z, b in zip(support, per_atom, strict=True) if b < 1.0]
        print(f"{name}: {result['atoms_all_bound'][name]} of {atoms} atoms all bound; the others (z: share bound) "
              + ", ".join(used))
    print(f"wrote {out}")


if __name__ == "__main__":
    main(tyro.cli(Args))
