"""scripts/dead_units.py's readout, side by side, on Rainbow networks trained by Kaixhin's PyTorch Rainbow and by ours.

    python experiments/peer_rainbow_units.py \\
        --peer "Kaixhin 25k=<results>/checkpoint_25000.pth" "Kaixhin 50k=<results>/checkpoint_50000.pth" \\
        --ours "ours 100k=<run>/checkpoints/rainbow_atari_100000_steps.pt"

Why: our Rainbow Pong runs lose the advantage stream of their dueling head early (README, "Rainbow"). This
asks whether a reference implementation does the same on the same game. Kaixhin/Rainbow runs from a fetched
snapshot in a scratch folder, never from this repository; it saves its online network's state dict
(``--checkpoint-interval``). Its network is the one ``rainbow_atari.py`` builds (the Nature torso, a dueling
head of noisy layers with 512 hidden units per stream, 51 atoms), so its parameters are renamed into a
``RainbowNatureCNN(n_actions, atoms=51, noisy=True)`` and read noise-free (eval mode), the noise
buffers left out. Every network sees the same observations, those dead_units.py plays: ``--steps`` random
steps of ``--env-id`` through our wrappers (``dqn_core.envs.atari``), every ``--every``-th kept. Kaixhin's env
max-pools its two last frames after resizing them rather than before; the observations here are ours.

Prints one table, a row per network and a column per ReLU, and writes ``experiments/results/<name>.json``.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from classic_control import machine  # noqa: E402
from dead_units import observations, relu_report  # noqa: E402

from dqn_core.envs.atari import make_atari_env  # noqa: E402
from dqn_core.errors import UsageError  # noqa: E402
from dqn_core.experiment import load_model  # noqa: E402
from dqn_core.networks import RainbowNatureCNN  # noqa: E402
from dqn_core.run import parse_args  # noqa: E402

# Kaixhin's module names -> ours (model.py of Kaixhin/Rainbow: convs, fc_h_v, fc_z_v, fc_h_a, fc_z_a)
PEER_NAMES = {"convs.0": "torso.0", "convs.2": "torso.2", "convs.4": "torso.4", "fc_h_v": "head.value.0",
              "fc_z_v": "head.value.2", "fc_h_a": "head.advantage.0", "fc_z_a": "head.advantage.2"}


@dataclass
class Args:
    peer: list[str] = field(default_factory=list)
    """LABEL=PATH: state dicts saved by Kaixhin/Rainbow's ``main.py --checkpoint-interval``"""
    ours: list[str] = field(default_factory=list)
    """LABEL=PATH: our model files or checkpoints of ``rainbow_atari.py``"""
    env_id: str = "PongNoFrameskip-v4"
    """the game the networks were trained on"""
    steps: int = 1400
    """random-action steps to play"""
    every: int = 20
    """keep every this many observations"""
    seed: int = 0
    """seed of the env and the random actions"""
    name: str = "peer_rainbow_units"
    """results file: experiments/results/<name>.json"""


def labelled(item: str) -> tuple[str, str]:
    label, sep, path = item.partition("=")
    if not sep or not label or not path:
        raise UsageError(f"expected LABEL=PATH, got {item!r}")
    if not Path(path).is_file():
        raise UsageError(f"{path}: no such file")
    return label, path


def peer_network(path: str, n_actions: int) -> torch.nn.Module:
    state = torch.load(path, map_location="cpu", weights_only=True)
    net = RainbowNatureCNN(n_actions, atoms=51, noisy=True)
    ours, filled = net.state_dict(), set()
    for name, value in state.items():
        module, leaf = name.rsplit(".", 1)
        if leaf.endswith("epsilon"):  # their noise samples; eval mode reads none
            continue
        if module not in PEER_NAMES or f"{PEER_NAMES[module]}.{leaf}" not in ours:
            raise UsageError(f"{path}: {name} is not a parameter of Kaixhin's canonical Rainbow network")
        ours[f"{PEER_NAMES[module]}.{leaf}"] = value
        filled.add(f"{PEER_NAMES[module]}.{leaf}")
    missing = sorted(name for name, _ in net.named_parameters() if name not in filled)
    if missing:
        raise UsageError(f"{path}: no value for {', '.join(missing)}; is it a canonical Rainbow network?")
    net.load_state_dict(ours)
    return net.eval()


if __name__ == "__main__":
    args = parse_args(Args)
    networks = [(label, "Kaixhin/Rainbow", path) for label, path in map(labelled, args.peer)]
    networks += [(label, "ours", path) for label, path in map(labelled, args.ours)]
    if not networks:
        raise UsageError("give at least one --peer or --ours LABEL=PATH")
    env = make_atari_env(args.env_id, seed=args.seed, frame_stack=4)
    n_actions = int(env.action_space.n)
    obs = torch.from_numpy(observations(env, args.steps, args.every, args.seed))
    env.close()
    rows = []
    for label, source, path in networks:
        net = peer_network(path, n_actions) if source != "ours" else load_model(path)[0]
        with torch.no_grad():
            greedy = net(obs).argmax(dim=1)
        rows.append({"label": label, "source": source, "path": path,
                     "greedy_actions": torch.bincount(greedy, minlength=n_actions).tolist(),
                     "layers": [{"relu": name, "alive": alive, "units": units, "spread": round(spread, 4),
                                 "mean_output": round(size, 4)} for name, alive, units, spread, size
                                in relu_report(net, obs)]})
    print(f"{len(obs)} observations of {args.env_id} (random play, seed {args.seed})\n")
    print("| network | " + " | ".join(layer["relu"] for layer in rows[0]["layers"]) + " | greedy actions |")
    print("|---|" + "---|" * (len(rows[0]["layers"]) + 1))
    for row in rows:
        cells = [f"{layer['alive']}, {layer['spread']:.4f}" for layer in row["layers"]]
        print(f"| {row['label']} | " + " | ".join(cells) + f" | {row['greedy_actions']} |")
    print("\n(each cell: units alive, spread across states)")
    out = ROOT / "experiments" / "results" / f"{args.name}.json"
    out.write_text(json.dumps({"command": " ".join(["python", "experiments/peer_rainbow_units.py", *sys.argv[1:]]),
                               "machine": machine(), "observations": len(obs), "networks": rows}, indent=2) + "\n")
    print(f"wrote {out}")
