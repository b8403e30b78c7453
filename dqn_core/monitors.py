"""Instruments read during training, off the hot path: the harness reads them every ``MONITOR_EVERY`` steps.

    experiment.monitor("dead_units", "adam_epsilon_bound", "priority_weights")  # built from the run's parts

``Experiment.monitor`` (``dqn_core.experiment``) takes these names or any object with ``name``,
``read(step) -> {tag: value}`` and ``summary() -> str``. Each value goes to TensorBoard under its tag,
each non-empty summary into the progress line. The instruments here:

- ``adam_epsilon_bound``: the fraction of the optimizer's parameter elements whose Adam step is bound by
  epsilon, ``sqrt(v_hat) < eps`` (``adam_epsilon_bound``'s docstring), overall and per top-level part
  of the network (``torso``, ``head``).
- ``priority_weights``: prioritized replay's mean importance weight over the latest batch, and
  ``p_min / mean(p)`` over the transitions that can be sampled (``p`` = ``p_i^alpha``, the tree's leaves).
- ``first_layer``: the network's first weight layer (the first convolution of a CNN, the first linear layer of an
  MLP), which sees the raw input: its weights' mean and the smallest and largest per-unit weight sum (a unit's
  response to a uniform input of 1), its bias mean, the direction of Adam's next step on its weights (the mean
  of ``-m_hat / (sqrt(v_hat) + eps)``: -1 when every weight is about to move down by a full ``lr``) and how much
  its elements agree on it, and the latest gradient (after clipping): its norm over the whole network, and the
  first layer's mean over its RMS (near +1 or -1: a push of every weight the same way).
- ``dead_units``: per ReLU layer, the fraction of units that are 0 on every state of a probe batch,
  chosen once from the replay buffer at the first reading; a layer at or above ``threshold`` is named in
  the progress line with the first reading since which it has stayed there ("conv1: 100 % dead since
  step 180k"). ``relu_report`` does the counting, for ``scripts/dead_units.py`` too.

Guarantees: reading an instrument changes nothing the run computes: it draws from none of the run's random
streams (the probe is chosen by a generator of its own), writes no parameter, optimizer state or buffer
content, and leaves the network in the mode it found it in. An instrument with nothing to read yet returns
``{}``. A non-finite reading is returned as it is; the harness logs it and says so in one line.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn


class Monitor(Protocol):
    name: str
    nonfinite_means: str  # what a non-finite reading says, for the harness's one line

    def read(self, step: int) -> dict[str, float]: ...

    def summary(self) -> str: ...


def short_step(step: int) -> str:
    """180000 -> '180k', 1250000 -> '1.25M', 950 -> '950'."""
    for size, unit in ((1_000_000, "M"), (1_000, "k")):
        if step >= size:
            return f"{step / size:.3g}{unit}"
    return str(step)


def percent(fraction: float) -> str:
    """'100 %' only when all of it; otherwise rounded, at most '99 %'."""
    if not math.isfinite(fraction):
        return f"{fraction} %"
    return "100 %" if fraction >= 1 else f"{min(99, round(100 * fraction))} %"


# -- Adam's epsilon ---------------------------------------------------------------------------------
def adam_root_v_hat(state: dict[str, Any], beta2: float) -> torch.Tensor:
    """``sqrt(v_hat)`` per element, ``v_hat = exp_avg_sq / (1 - beta2^t)``: what Adam adds its epsilon to, from one
    parameter's optimizer state (a live one or a checkpoint's)."""
    return (state["exp_avg_sq"] / (1.0 - beta2 ** float(state["step"]))).sqrt()


def adam_epsilon_bound(optimizer: torch.optim.Optimizer,
                       part_of: dict[int, str] | None = None) -> dict[str, tuple[int, int]]:
    """(epsilon-bound elements, elements) over the parameters that hold Adam state, under ``"all"`` and, with
    ``part_of`` (``id(parameter) -> name``), under each name.

    An element is epsilon-bound when ``sqrt(v_hat) < eps``, with ``v_hat = v / (1 - beta2^t)`` the
    bias-corrected second moment (``v`` = the state's ``exp_avg_sq``, ``max_exp_avg_sq`` with amsgrad: what
    Adam divides by), ``t`` the parameter's step count, ``beta2`` and ``eps`` its group's. Adam's step is
    ``lr * m_hat / (sqrt(v_hat) + eps)``: for such an element eps is more than half the denominator, so its
    step is less than half the normalized one and scales with the gradient instead of being normalized.
    A parameter without state yet (never stepped) is not counted. A non-finite ``v`` in a name's
    parameters makes its counts ``(-1, elements)``."""
    counts: Counter[str] = Counter()
    sizes: Counter[str] = Counter()
    nonfinite: set[str] = set()
    for group in optimizer.param_groups:
        beta2, eps = group["betas"][1], group["eps"]
        for param in group["params"]:
            state = optimizer.state.get(param)
            if not state or "exp_avg_sq" not in state:
                continue
            v = state["max_exp_avg_sq"] if group.get("amsgrad") else state["exp_avg_sq"]
            t = float(state["step"])
            # sqrt(v / (1 - beta2^t)) < eps  <=>  v < eps^2 (1 - beta2^t), as v >= 0: no sqrt, no division
            bound = int((v < eps * eps * (1.0 - beta2**t)).sum())
            finite = bool(torch.isfinite(v).all())
            names = ["all"] if part_of is None else ["all", part_of.get(id(param), "other")]
            for name in names:
                counts[name] += bound
                sizes[name] += v.numel()
                if not finite:
                    nonfinite.add(name)
    return {name: (-1 if name in nonfinite else counts[name], sizes[name]) for name in sizes}


class AdamEpsilonBound:
    """``adam_epsilon_bound`` as fractions: ``adam/eps_bound`` and, for a network of several top-level parts,
    ``adam/eps_bound_<part>`` (a NaN fraction where Adam's state is not finite)."""

    name = "adam_epsilon_bound"
    nonfinite_means = "Adam's second moments hold NaN or inf"

    def __init__(self, optimizer: torch.optim.Optimizer, network: nn.Module | None = None):
        if not all("betas" in group and "eps" in group for group in optimizer.param_groups):
            raise TypeError(f"adam_epsilon_bound reads Adam's state; this optimizer is {type(optimizer).__name__}")
        self.optimizer = optimizer
        parts = {id(p): name.partition(".")[0] for name, p in network.named_parameters()} if network else {}
        self.part_of = parts if len(set(parts.values())) > 1 else None
        self.latest: dict[str, float] = {}

    def read(self, step: int) -> dict[str, float]:
        counts = adam_epsilon_bound(self.optimizer, self.part_of)
        self.latest = {name: (bound / size if bound >= 0 else math.nan) for name, (bound, size) in counts.items()}
        return {("adam/eps_bound" if name == "all" else f"adam/eps_bound_{name}"): value
                for name, value in self.latest.items()}

    def summary(self) -> str:
        if not self.latest:
            return ""
        parts = [f"{name} {percent(value)}" for name, value in self.latest.items() if name != "all"]
        return f"adam eps-bound {percent(self.latest['all'])}" + (f" ({', '.join(parts)})" if parts else "")


# -- prioritized replay -----------------------------------------------------------------------------
class PriorityWeights:
    """``per/mean_weight``: the mean importance weight of the latest batch sampled; ``per/p_min_over_mean``:
    the smallest priority over the mean one, among the transitions that can be sampled (the tree's positive
    leaves ``p_i^alpha``). With beta = 1 and weights divided by the buffer's largest (``weights="buffer-min"``)
    the expected weight of a batch is exactly that ratio (N * P_min); divided by the batch's, it stays above."""

    name = "priority_weights"
    nonfinite_means = "the priorities or the batch's weights are not finite"

    def __init__(self, buffer: Any):
        if not hasattr(buffer, "tree"):
            raise TypeError(f"priority_weights reads a prioritized buffer; this one is {type(buffer).__name__}")
        self.buffer = buffer
        self.latest: dict[str, float] = {}

    def read(self, step: int) -> dict[str, float]:
        values = {}
        tree, n = self.buffer.tree, self.buffer.sampleable
        total = tree.total
        if n > 0 and total > 0:
            values["per/p_min_over_mean"] = tree.min * n / total
        weights = self.buffer.last_weights
        if weights is not None:
            values["per/mean_weight"] = float(np.mean(weights, dtype=np.float64))
        self.latest = values
        return values

    def summary(self) -> str:
        parts = []
        if "per/mean_weight" in self.latest:
            parts.append(f"IS weight {self.latest['per/mean_weight']:.3g}")
        if "per/p_min_over_mean" in self.latest:
            parts.append(f"p_min/mean {self.latest['per/p_min_over_mean']:.3g}")
        return ", ".join(parts)


# -- the first layer --------------------------------------------------------------------------------
def first_weight_layer(network: nn.Module) -> tuple[str, nn.Module]:
    """(name, module) of the first convolution or linear layer in ``network.named_modules()`` order."""
    for name, module in network.named_modules():
        if isinstance(module, (nn.Conv2d, nn.Linear)):
            return name, module
    raise TypeError(f"first_layer reads a network with a convolution or linear layer; {type(network).__name__} "
                    "has none")


class FirstLayer:
    """``first_layer/*`` (the module docstring says what each is) and ``grad/norm``, read from the parameters, their
    ``.grad`` and the optimizer's state as the latest update left them."""

    name = "first_layer"
    nonfinite_means = "the first layer's weights, gradient or Adam state hold NaN or inf"

    def __init__(self, network: nn.Module, optimizer: torch.optim.Optimizer | None = None):
        self.network, self.optimizer = network, optimizer
        self.layer_name, self.layer = first_weight_layer(network)

    def adam_direction(self, param: torch.Tensor) -> torch.Tensor | None:
        """``-m_hat / (sqrt(v_hat) + eps)`` per element: Adam's next step on ``param`` in units of its ``lr``."""
        if self.optimizer is None:
            return None
        state = self.optimizer.state.get(param)
        group = next((g for g in self.optimizer.param_groups if any(p is param for p in g["params"])), None)
        if not state or "exp_avg" not in state or group is None or "betas" not in group:
            return None
        (beta1, beta2), t = group["betas"], float(state["step"])
        m_hat = state["exp_avg"] / (1.0 - beta1**t)
        return -m_hat / (adam_root_v_hat(state, beta2) + group["eps"])

    def read(self, step: int) -> dict[str, float]:
        weight = self.layer.weight.detach().float()
        sums = weight.flatten(1).sum(dim=1)
        values = {"first_layer/weight_mean": float(weight.mean()),
                  "first_layer/unit_sum_min": float(sums.min()), "first_layer/unit_sum_max": float(sums.max())}
        if self.layer.bias is not None:
            values["first_layer/bias_mean"] = float(self.layer.bias.detach().float().mean())
        direction = self.adam_direction(self.layer.weight)
        if direction is not None:
            values["first_layer/adam_direction"] = float(direction.mean())
            total = float(direction.abs().sum())
            values["first_layer/adam_agreement"] = abs(float(direction.sum())) / total if total > 0 else 0.0
        grads = [p.grad for p in self.network.parameters() if p.grad is not None]
        if grads and self.layer.weight.grad is not None:
            values["grad/norm"] = float(torch.nn.utils.get_total_norm(grads))  # the norm clip_grad_norm computes
            g = self.layer.weight.grad.detach().float()
            rms = float(g.pow(2).mean().sqrt())
            values["first_layer/grad_mean_over_rms"] = float(g.mean()) / rms if rms > 0 else 0.0
        return values

    def summary(self) -> str:
        return ""


# -- dead units -------------------------------------------------------------------------------------
def relu_outputs(network: nn.Module, obs: torch.Tensor) -> list[tuple[str, torch.Tensor]]:
    """(ReLU module name, its output flattened to (observations, units)) for every ReLU, in forward order; a
    conv layer's units are its channel-positions. The network runs once, as it is (set its mode first)."""
    outputs: list[tuple[str, torch.Tensor]] = []
    hooks = [module.register_forward_hook(lambda m, i, out, name=name: outputs.append((name, out.detach())))
             for name, module in network.named_modules() if isinstance(module, nn.ReLU)]
    try:
        with torch.no_grad():
            network(obs)
    finally:
        for hook in hooks:
            hook.remove()
    return [(name, out.flatten(1).float()) for name, out in outputs]


def relu_report(network: nn.Module, obs: torch.Tensor) -> list[tuple[str, int, int, float, float]]:
    """(ReLU module name, alive units, units, spread, mean output) for every ReLU, in forward order.

    alive: units positive for at least one observation (the others are dead on all of them); spread: the mean
    over units of the std across observations, divided by the mean absolute output (0 when that is 0); mean
    output: that mean absolute output, non-finite when the layer's output holds NaN or inf."""
    rows = []
    for name, flat in relu_outputs(network, obs):
        alive = int((flat > 0).any(dim=0).sum())
        size = float(flat.abs().mean())
        spread = float(flat.std(dim=0).mean()) / size if size > 0 else 0.0
        rows.append((name, alive, flat.shape[1], spread, size))
    return rows


def layer_labels(network: nn.Module) -> dict[str, str]:
    """A short label per ReLU module: ``conv<k>`` or ``fc<k>`` after the kind of layer that feeds it, numbered
    within its container, which prefixes the label unless it is the torso: ``conv1``, ``fc2`` (an MLP torso),
    ``head.fc1``, ``head.advantage.fc1``."""
    labels: dict[str, str] = {}
    counts: Counter[tuple[str, str]] = Counter()
    kind = "fc"
    for name, module in network.named_modules():
        if isinstance(module, nn.Conv2d):
            kind = "conv"
        elif hasattr(module, "in_features"):  # nn.Linear and the noisy linear layer
            kind = "fc"
        elif isinstance(module, nn.ReLU):
            parent = name.rpartition(".")[0]
            counts[parent, kind] += 1
            prefix = "" if parent in ("", "torso") else parent + "."
            labels[name] = f"{prefix}{kind}{counts[parent, kind]}"
    return labels


DEAD_WARNING = 0.9  # DeadUnits' default threshold: a layer at least this dead is named in the progress line


class DeadUnits:
    """``dead_units/<layer>``: the fraction of the layer's units that are 0 on every state of the probe batch
    (NaN where the layer's output holds NaN or inf), the network in eval mode (noise-free)."""

    name = "dead_units"
    nonfinite_means = "the layer's output on the probe batch holds NaN or inf"

    def __init__(self, network: nn.Module, buffer: Any, probe_size: int = 128, threshold: float = DEAD_WARNING,
                 seed: int = 0):
        if getattr(network, "recurrent", False):
            raise TypeError("dead_units reads feed-forward networks; this one is recurrent")
        self.network, self.buffer = network, buffer
        self.probe_size, self.threshold = probe_size, threshold
        self.rng = np.random.default_rng(seed)  # its own: the buffer's generator is the run's
        self.labels = layer_labels(network)
        self.probe: torch.Tensor | None = None
        self.since: dict[str, int] = {}  # layer -> first reading of its current stretch at or above threshold
        self.latest: dict[str, float] = {}

    def draw_probe(self) -> None:
        slots = self.buffer.valid_indices()
        chosen = self.rng.choice(slots, size=min(self.probe_size, len(slots)), replace=False)
        self.probe = self.buffer.get(np.sort(chosen)).obs

    def read(self, step: int) -> dict[str, float]:
        if self.probe is None:
            if self.buffer.sampleable == 0:
                return {}
            self.draw_probe()
        training = self.network.training
        self.network.eval()
        try:
            rows = relu_report(self.network, self.probe)
        finally:
            self.network.train(training)
        self.latest = {}
        for name, alive, units, _, size in rows:
            label = self.labels.get(name, name)
            fraction = 1.0 - alive / units if math.isfinite(size) else math.nan
            self.latest[label] = fraction
            if fraction >= self.threshold:
                self.since.setdefault(label, step)
            else:
                self.since.pop(label, None)
        return {f"dead_units/{label}": value for label, value in self.latest.items()}

    def summary(self) -> str:
        return ", ".join(f"{label}: {percent(self.latest[label])} dead since step {short_step(step)}"
                         for label, step in self.since.items() if label in self.latest)

    def state_dict(self) -> dict[str, Any]:
        return {"since": dict(self.since)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.since = {str(k): int(v) for k, v in state["since"].items()}


def build(name: str, parts: dict[str, Any]) -> Monitor:
    """The instrument ``name`` on a run's checkpoint parts (``q_network``, ``buffer``, ``optimizer``)."""
    if name == "dead_units":
        return DeadUnits(parts["q_network"], parts["buffer"])
    if name == "adam_epsilon_bound":
        return AdamEpsilonBound(parts["optimizer"], parts["q_network"])
    if name == "priority_weights":
        return PriorityWeights(parts["buffer"])
    if name == "first_layer":
        return FirstLayer(parts["q_network"], parts.get("optimizer"))
    raise ValueError(f"no monitor named {name!r}; dqn_core.monitors has dead_units, first_layer, "
                     "adam_epsilon_bound and priority_weights")
