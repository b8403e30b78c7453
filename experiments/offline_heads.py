"""Fresh networks trained offline on one checkpoint's replay data: does each head learn to tell states apart?

    python experiments/offline_heads.py --checkpoint <run>/checkpoints/rainbow_atari_100000_steps.pt \
        --heads dqn c51 --updates 8000

The checkpoint must hold its replay buffer (``--save-buffer``) and be a ``rainbow_atari.py`` one
(a prioritized 3-step frame buffer). From that fixed data, each head trains a freshly initialized
Nature CNN (seed 0) with the same optimizer, Rainbow's (Adam, lr 6.25e-5, eps 1.5e-4, clip 10;
``--lr`` and ``--adam-eps`` change the first two), batch 32 sampled by priority (the heads run one
after the other on one sampler, so their batches differ), the target network copied every
``--target-every`` updates (2,000):

- ``dqn``: scalar Q-values, Huber loss on the 3-step TD target;
- ``dqn_dueling``: the same with the dueling head (a value and an advantage stream);
- ``c51``: a 51-atom distribution on [-10, 10], the projected target and cross-entropy, double
  action selection as in Rainbow (no dueling, no noise);
- ``c51_dueling``: the same with the dueling head; ``rainbow``: with dueling and noisy layers
  (``--sigma0``), the noise resampled after every update. ``--advantage-scale`` multiplies the
  initial weights and biases of their advantage stream's output layer.

Every ``--every`` updates it prints, on 96 fixed observations of the buffer: the standard deviation
of max_a Q(s, a) across them (how much the head's values tell states apart), that of
Q(s, a) - mean_a Q(s, a) across them averaged over the actions (how much the actions' relative
values depend on the state: what a greedy policy needs), for the distributional
heads the mean entropy of their return distributions (ln 51 = 3.93 is uniform over the support),
and for the conv torso's last layer and the head's hidden layer(s) what ``scripts/dead_units.py``
prints (alive units, spread across states, mean output). With no env in the loop, a head that stays at a low
spread does so on data that holds what the other heads learn from. Writes
``experiments/results/<--name>.json``.
"""

from __future__ import annotations

import copy
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
import tyro

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from classic_control import machine  # noqa: E402
from dead_units import relu_report  # noqa: E402

from dqn_core.checkpoint import load_checkpoint  # noqa: E402
from dqn_core.experiment import _numpy  # noqa: E402
from dqn_core.networks import NatureCNN, RainbowNatureCNN, scaled_pixels  # noqa: E402
from dqn_core.replay.prioritized import PrioritizedFrameReplayBuffer  # noqa: E402
from dqn_core.run import clip_grad_norm  # noqa: E402
from dqn_core.td import categorical_loss, categorical_target, dqn_loss, td_target  # noqa: E402

HEADS = ("dqn", "dqn_dueling", "c51", "c51_dueling", "rainbow")


@dataclass
class Args:
    checkpoint: str
    """a rainbow_atari.py checkpoint written with --save-buffer"""
    heads: list[str] = field(default_factory=lambda: list(HEADS))
    """which heads to train, one after the other: dqn, dqn_dueling, c51, c51_dueling, rainbow"""
    updates: int = 8000
    """gradient steps per head"""
    every: int = 500
    """updates between two reports"""
    sigma0: float = 0.5
    """noise scale of the rainbow head's noisy layers"""
    target_every: int = 2000
    """updates between copies of the online network into the target network"""
    lr: float = 6.25e-5
    """Adam's learning rate (Rainbow's)"""
    adam_eps: float = 1.5e-4
    """Adam's epsilon (Rainbow's; torch's default is 1e-8)"""
    warmup: int = 0
    """updates over which Adam's learning rate rises linearly to ``lr``, from ``lr / warmup`` (0: no warmup)"""
    head_lr_scale: float = 1.0
    """the head's learning rate is ``lr`` times this; the torso keeps ``lr`` (1: one rate for the whole network)"""
    hidden_bias: float | None = None
    """start the head's hidden-layer biases at this value instead of torch's uniform draw (None: as built)"""
    advantage_scale: float = 1.0
    """the dueling heads' advantage output layer starts with its weights and biases times this (1: as built)"""
    name: str = "offline_heads"
    """results file name, without .json"""


class C51NatureCNN(RainbowNatureCNN):
    """The ``c51`` head: Rainbow's Nature network without its dueling streams and noise, one stream of
    ``n_actions * 51`` logits (dqn_core built it as ``RainbowNatureCNN(..., dueling=False)`` up to commit 6fba10b;
    its initial weights now come from other draws of the same seed)."""

    def __init__(self, n_actions: int):
        super().__init__(n_actions, atoms=51, noisy=False)
        self.head = torch.nn.Sequential(torch.nn.Linear(3136, 512), torch.nn.ReLU(),
                                        torch.nn.Linear(512, n_actions * 51))

    def log_probs(self, obs: torch.Tensor) -> torch.Tensor:
        logits = self.head(self.torso(scaled_pixels(obs))).view(-1, self.n_actions, self.atoms)
        return torch.nn.functional.log_softmax(logits, dim=-1)


def train(head: str, rb: PrioritizedFrameReplayBuffer, probe: torch.Tensor, args: Args, n_actions: int) -> list[dict]:
    torch.manual_seed(0)
    scalar, dueling = head in ("dqn", "dqn_dueling"), head not in ("dqn", "c51")
    if scalar:
        net = NatureCNN(n_actions, dueling=dueling)
    else:
        net = RainbowNatureCNN(n_actions, atoms=51, noisy=head == "rainbow", sigma0=args.sigma0)
        if not dueling:
            net = C51NatureCNN(n_actions)
    if dueling and args.advantage_scale != 1.0:
        with torch.no_grad():
            for p in net.head.advantage[-1].parameters():
                p.mul_(args.advantage_scale)
    if args.hidden_bias is not None:
        hidden = [net.head.value[0], net.head.advantage[0]] if dueling else [net.head[0]]
        with torch.no_grad():
            for layer in hidden:
                (layer.bias_mu if head == "rainbow" else layer.bias).fill_(args.hidden_bias)
    target_net = copy.deepcopy(net).requires_grad_(False)
    groups = [{"params": list(net.torso.parameters()), "base_lr": args.lr},
              {"params": list(net.head.parameters()), "base_lr": args.lr * args.head_lr_scale}]
    optimizer = torch.optim.Adam([{**g, "lr": g["base_lr"]} for g in groups], lr=args.lr, eps=args.adam_eps,
                                 fused=True)
    batch = torch.arange(32)
    rows = []

    def report(update: int) -> None:
        net.eval()
        layers = [r for r in relu_report(net, probe) if r[0] == "torso.5" or r[0].startswith("head")]
        with torch.no_grad():
            q_values = net(probe)
            value_std = float(q_values.max(dim=1).values.std())  # how much max_a Q differs between states
            advantages = q_values - q_values.mean(dim=1, keepdim=True)
            advantage_std = float(advantages.std(dim=0).mean())  # how much the actions' ranking differs by state
            log_probs = None if scalar else net.log_probs(probe)
            entropy = None if log_probs is None else float(-(log_probs.exp() * log_probs).sum(-1).mean())
        net.train()
        rows.append({"update": update, "value_std": round(value_std, 4), "advantage_std": round(advantage_std, 4),
                     "entropy": None if entropy is None else round(entropy, 3),
                     "layers": {n: {"alive": a, "units": u, "spread": round(s, 4), "mean_output": round(m, 4)}
                                for n, a, u, s, m in layers}})
        shape = "" if entropy is None else f" entropy {entropy:.2f}"
        print(f"{head:12s} {update:6d} value std {value_std:.4f} advantage std {advantage_std:.4f}{shape}  "
              + "  ".join(f"{n} {a}/{u} spread {s:.3f} mean {m:.3f}" for n, a, u, s, m in layers), flush=True)

    report(0)
    for update in range(1, args.updates + 1):
        data = rb.sample(32, 0.4)
        if scalar:
            with torch.no_grad():
                target = td_target(data.rewards, data.discounts, target_net(data.next_obs))
            loss = dqn_loss(net(data.obs)[batch, data.actions], target, "huber")
        else:
            with torch.no_grad():
                next_action = net(data.next_obs).argmax(dim=1)
                next_probs = target_net.log_probs(data.next_obs)[batch, next_action].exp()
                target = categorical_target(data.rewards, data.discounts, next_probs, net.support)
            loss = categorical_loss(net.log_probs(data.obs)[batch, data.actions], target).mean()
        if args.warmup:
            for group in optimizer.param_groups:
                group["lr"] = group["base_lr"] * min(1.0, update / args.warmup)
        optimizer.zero_grad()
        loss.backward()
        clip_grad_norm(net.parameters(), 10.0)
        optimizer.step()
        if head == "rainbow":
            net.reset_noise()
            target_net.reset_noise()
        if update % args.target_every == 0:
            target_net.load_state_dict(net.state_dict())
        if update % args.every == 0:
            report(update)
    return rows


if __name__ == "__main__":
    torch.set_flush_denormal(True)
    args = tyro.cli(Args)
    unknown = sorted(set(args.heads) - set(HEADS))
    if unknown:
        sys.exit(f"error: unknown head(s) {unknown}; choose from {list(HEADS)}")
    saved = load_checkpoint(args.checkpoint)
    state = saved.get("parts", {}).get("buffer")
    if state is None or "priorities" not in state:
        sys.exit(f"error: {args.checkpoint} holds no prioritized replay buffer; use a rainbow_atari.py checkpoint "
                 "written with --save-buffer")
    state = _numpy(state)
    rb = PrioritizedFrameReplayBuffer(int(state["capacity"]), stack=4, gamma=0.99, n_step=3, alpha=0.5, eps=1e-6,
                                      seed=0)
    rb.load_state_dict(state)
    probe = rb.sample(96, 0.4).obs
    results = {}
    for head in args.heads:
        start = time.perf_counter()
        reports = train(head, rb, probe, args, int(saved["network"]["n_actions"]))
        results[head] = {"reports": reports, "seconds": round(time.perf_counter() - start, 1)}
    out = ROOT / "experiments" / "results" / f"{args.name}.json"
    out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "machine": machine(),
                               "checkpoint_step": int(saved["step"]), "updates": args.updates, "results": results},
                              indent=2) + "\n")
    print(f"wrote {out}")
