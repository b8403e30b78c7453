"""Q-networks: one output per discrete action; plain ones for DQN and its variants, Rainbow's, and DRQN's.

Every class here is the network and nothing else; ``for_speed(network, device)`` (at the end of this file) puts it
on its device and applies the measures that make it fast there without changing its outputs. The training files
and ``build_q_network`` call it on every network they build.

The plain networks (``dqn_*``, ``double_*``, ``dueling_*``, ``nstep_*``, ``per_*`` files): a torso, then a head
of linear layers; ``dueling=True`` makes the head a ``DuelingHead``.

- ``QNetwork(obs_dim, n_actions, hidden=(120, 84), dueling=False)``: an MLP for low-dimensional observations
  (CleanRL's CartPole sizes by default). Input: ``(B, obs_dim)``, or a stack of vectors ``(B, k, n)`` with
  ``obs_dim = k * n`` (flattened); any dtype, cast to float.
- ``NatureCNN(n_actions, in_channels=4, dueling=False, frame_size=(84, 84))``: the Nature-DQN torso (conv 32@8x8
  s4, 64@4x4 s2, 64@3x3 s1, fc 512). Input: the uint8 frame stack ``(B, C, H, W)`` as stored by the env and the
  replay buffer (a stack of color frames ``(B, k, 3, H, W)`` is read as ``3k`` channels), ``(H, W) = frame_size``
  (at least 36x36; ``nature_features`` gives the flat size, 3136 for 84x84), scaled by 1/255 inside.
- ``DataEfficientCNN(...)``: ``NatureCNN`` with data-efficient Rainbow's torso (van Hasselt et al. 2019, for
  Atari 100k): conv 32@5x5 stride 5, 64@5x5 stride 5, then 256 hidden units (576 features for 84x84).
- ``MinAtarCNN(n_actions, in_channels, hidden=128, frame_size=(10, 10), dueling=False)``: MinAtar's network (conv
  16@3x3 stride 1, fc ``hidden``, as the package's own DQN; ``hidden=0``: the conv features feed the output layer,
  as Dopamine's MinAtar networks). Input: ``(B, k, C, 10, 10)`` cells of 0 and 1, any dtype; the ``k`` stacked
  frames' channels are read side by side.
- ``DuelingHead(in_features, n_actions, hidden=None)``: ``Q = V + A - mean(A)`` (Wang et al. 2016). Subtracting
  the mean advantage makes V identifiable: ``V(s) == Q(s, .).mean()``.

Rainbow's (``rainbow_*`` files): ``RainbowMLP``, ``RainbowNatureCNN`` (``RainbowDataEfficientCNN``: the same class
with the data-efficient torso) and ``RainbowMinAtarCNN`` take their plain network's arguments and ``atoms=51,
v_min=-10, v_max=10, noisy=True, sigma0=0.5``. Each is its plain network's torso under a ``RainbowHead``:

- dueling: a value and an advantage stream, combined per atom as in ``DuelingHead``.
- distributional (C51, Bellemare et al. 2017): the streams give ``atoms`` logits per action over the support
  ``linspace(v_min, v_max, atoms)`` (the buffer ``support``); ``log_probs(obs)`` returns their log-softmax
  ``(B, n_actions, atoms)``, and ``forward`` the expected values ``sum_z z p(z)``, so acting and evaluation do
  not change.
- noisy: the streams' layers are ``NoisyLinear(in_features, out_features, sigma0)``, with factorized Gaussian noise
  (Fortunato et al. 2018): ``w = mu_w + sigma_w * f(eps_out) f(eps_in)^T``, ``b = mu_b + sigma_b * f(eps_out)``,
  ``f(x) = sign(x) sqrt(|x|)``, ``mu`` drawn from ``U(-1/sqrt(in), 1/sqrt(in))``, ``sigma`` set to
  ``sigma0 / sqrt(in)``. The noise changes only when ``reset_noise()`` is called; in eval mode (``.eval()``) the
  layer is noise-free, ``w = mu_w``. The noise is a buffer, so checkpoints hold it and resume stays exact. The
  forward computes ``mu_w x + f(eps_out) * (sigma_w (f(eps_in) * x)) + b``, the same thing without building the
  noisy weight matrix. ``noisy=False`` uses ``nn.Linear`` layers instead (a dueling C51 network).

DRQN's (``drqn_*`` files):

- ``RecurrentQNetwork(n_actions, obs_shape, encoder="mlp", hidden=(128,), lstm_size=128, forget_bias=0.0, ...)``:
  DRQN (Hausknecht & Stone 2015): an encoder (an MLP over the flattened observation, or the Nature torso
  for ``(C, H, W)`` uint8 frames, scaled by 1/255) -> a one-layer LSTM -> a linear Q head, per step.
  ``forget_bias`` is added to the LSTM's forget-gate bias at initialization (torch draws it near 0, a forget
  gate near 0.5 that halves what the cell holds every step; 1.0 is Keras's and TensorFlow's default, after
  Gers et al. 2000 and Jozefowicz et al. 2015), so that early in training the cell keeps what it saw for longer.
  ``sequence(obs, state, resets)`` runs ``(B, T, *obs_shape)`` and returns ``(B, T, n_actions)`` and
  the final state; ``resets`` ``(B, T)`` zeroes the state before the steps where it is 1 (an
  episode's start). ``step(obs, state)`` is one step ``(B, *obs_shape)``; ``initial_state(batch)``
  is zeros; ``forward(obs)`` is one step from zeros (what a stateless caller gets).
  ``recurrent = True`` tells ``dqn_core.evaluation`` to carry the state between steps.
  ``HiddenState(network)`` is the LSTM state a training loop carries (``h``, ``c``; not replay memory), with
  ``reset()`` and a state dict (a checkpoint part, so resume continues mid-episode with the same state).

``for_speed(network, device)`` moves the network to ``device`` and then:

- its output layers (the last layer of the head, or of the head's value and advantage streams) compute in fp32 even
  under bf16 autocast (``--bf16``): bf16 keeps 8 bits of mantissa, which would leave Q-values near -100
  (Acrobot's returns) in steps of 0.5, coarser than the gaps between actions. Without autocast they compute
  exactly as before, with the same parameter names.
- on the CPU, the pixel CNNs' conv weights (``NatureCNN``, ``DataEfficientCNN`` and their Rainbow versions) are
  stored channels-last (NHWC), the layout oneDNN computes convolutions in.

All carry their kind and constructor arguments in ``self.config`` (``{"kind": "mlp", ...}`` or
``{"kind": "nature_cnn", ...}``; Rainbow's add ``atoms``, ``v_min``, ``v_max`` and, when noisy, ``noisy`` and
``sigma0``), so checkpoints say which architecture they hold; ``build_q_network(config, device)`` makes a fresh
network from such a config, ``for_speed`` applied. Their parameter names and initialization order are those of
the networks that wrote the model files of earlier versions (``tests/fixtures/old_networks.pt``).
"""

from __future__ import annotations

import itertools
import math
import sys
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

# -- plain networks ---------------------------------------------------------------------------------------------------

class DuelingHead(nn.Module):
    """Splits features into a state value V(s) and advantages A(s, a); Q = V + A - mean_a A."""

    def __init__(self, in_features: int, n_actions: int, hidden: int | None = None):
        super().__init__()

        def stream(out: int) -> nn.Module:
            if hidden is None:
                return nn.Linear(in_features, out)
            return nn.Sequential(nn.Linear(in_features, hidden), nn.ReLU(), nn.Linear(hidden, out))

        self.value = stream(1)
        self.advantage = stream(n_actions)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        value, advantage = self.value(features), self.advantage(features)
        return value + advantage - advantage.mean(dim=1, keepdim=True)


def mlp_torso(obs_dim: int, hidden: Sequence[int]) -> tuple[nn.Sequential, int]:
    """ReLU layers of the ``hidden`` sizes, and the width of their output."""
    layers: list[nn.Module] = []
    width = obs_dim
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        width = h
    return nn.Sequential(*layers), width


class QNetwork(nn.Module):
    """MLP Q-network for vector observations: ReLU layers of the ``hidden`` sizes, then one Q-value per action."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: Sequence[int] = (120, 84), dueling: bool = False):
        super().__init__()
        self.n_actions = n_actions
        self.config = {"kind": "mlp", "obs_dim": obs_dim, "n_actions": n_actions, "hidden": list(hidden),
                       "dueling": dueling}
        self.torso, width = mlp_torso(obs_dim, hidden)
        self.head = DuelingHead(width, n_actions) if dueling else nn.Linear(width, n_actions)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.torso(obs.float().flatten(1)))  # (B, obs_dim), or a stack (B, k, n) read as k * n


def scaled_pixels(obs: torch.Tensor, channels_last: bool = False) -> torch.Tensor:
    """uint8 pixels as float32 in [0, 1]: the numbers of ``obs.float() / 255``, divided in place in a fresh copy.

    It saves the second batch-sized tensor of the out-of-place division: a batch-32 Nature-CNN update took 17.44
    instead of 18.50 ms here (experiments/pixel_scaling.py). The input is never modified; the copy keeps its
    layout. ``channels_last`` writes the copy of a ``(B, C, H, W)`` batch in NHWC order (the same values)."""
    if channels_last and obs.dim() == 4:
        return _channels_last_float(obs).div_(255.0)
    return obs.to(torch.float32, copy=True).div_(255.0)


_WORDS = {2: torch.int16, 4: torch.int32, 8: torch.int64}  # C uint8 channels of one pixel as one integer


def _channels_last_float(obs: torch.Tensor) -> torch.Tensor:
    """``obs`` (B, C, H, W) as float32 in NHWC memory order, the same values. torch's copy across the channel axis
    is slow for uint8 with a few channels, so for C = 2, 4 or 8 the C bytes of a pixel are first packed into one
    integer with shifts (whole-plane operations), which laid out in memory are the pixel's NHWC bytes; then one
    plain float copy. The update in this layout: experiments/results/step_choices_avx512.json."""
    batch, channels, height, width = obs.shape
    word = _WORDS.get(channels)
    if obs.dtype != torch.uint8 or word is None or sys.byteorder != "little" or not obs.is_contiguous():
        return torch.empty(obs.shape, dtype=torch.float32, device=obs.device,
                           memory_format=torch.channels_last).copy_(obs)
    planes = obs.view(batch, channels, height * width).to(word)
    packed = planes[:, 0].clone()
    for channel in range(1, channels):  # little-endian: channel k lands in byte k of the word
        packed |= planes[:, channel] << (8 * channel)
    nhwc = packed.view(torch.uint8).view(batch, height, width, channels)
    return nhwc.to(torch.float32).permute(0, 3, 1, 2)  # (B, C, H, W) indexing over NHWC memory


def conv_features(frame_size: tuple[int, int] | list[int], convs: Sequence[tuple[int, int, int]], name: str) -> int:
    """Flat feature size of unpadded convolutions ``(channels, kernel, stride)`` over ``(height, width)`` frames."""
    height, width = frame_size
    for _, kernel, stride in convs:
        height, width = (height - kernel) // stride + 1, (width - kernel) // stride + 1
    if height < 1 or width < 1:
        smallest = 1
        for _, kernel, stride in reversed(convs):
            smallest = (smallest - 1) * stride + kernel
        raise ValueError(f"the {name} needs frames of at least {smallest}x{smallest} pixels; got "
                         f"{frame_size[0]}x{frame_size[1]}")
    return convs[-1][0] * height * width


NATURE_CONVS = ((32, 8, 4), (64, 4, 2), (64, 3, 1))  # (channels, kernel, stride): 84 -> 20 -> 9 -> 7 spatially
DATA_EFFICIENT_CONVS = ((32, 5, 5), (64, 5, 5))  # 84 -> 16 -> 3


def nature_features(frame_size: tuple[int, int] | list[int]) -> int:
    """Flat feature size of the Nature torso for ``(height, width)`` frames (at least 36x36): 3136 for 84x84."""
    return conv_features(frame_size, NATURE_CONVS, "Nature CNN")


def conv_torso(in_channels: int, convs: Sequence[tuple[int, int, int]]) -> nn.Sequential:
    """ReLU convolutions ``(channels, kernel, stride)``, unpadded, then flattened."""
    layers: list[nn.Module] = []
    for channels, kernel, stride in convs:
        layers += [nn.Conv2d(in_channels, channels, kernel_size=kernel, stride=stride), nn.ReLU()]
        in_channels = channels
    return nn.Sequential(*layers, nn.Flatten())


def pixel_config(kind: str, n_actions: int, in_channels: int, dueling: bool,
                 frame_size: tuple[int, int] | list[int]) -> dict[str, Any]:
    config = {"kind": kind, "n_actions": n_actions, "in_channels": in_channels, "dueling": dueling}
    if tuple(frame_size) != (84, 84):  # only then: model files of 84x84 networks stay as they were
        config["frame_size"] = [int(frame_size[0]), int(frame_size[1])]
    return config


class NatureCNN(nn.Module):
    """Nature-DQN convolutional Q-network for stacks of uint8 frames, 84x84 unless ``frame_size`` says."""

    kind, label, convs, hidden = "nature_cnn", "Nature CNN", NATURE_CONVS, 512
    channels_last = False  # the scaled input's layout; for_speed sets it to its conv weights' (NHWC on the CPU)

    def __init__(self, n_actions: int, in_channels: int = 4, dueling: bool = False,
                 frame_size: tuple[int, int] | list[int] = (84, 84)):
        super().__init__()
        self.n_actions = n_actions
        self.config = pixel_config(self.kind, n_actions, in_channels, dueling, frame_size)
        features = conv_features(frame_size, self.convs, self.label)  # Nature: 64 * 7 * 7 = 3136
        self.torso = conv_torso(in_channels, self.convs)
        if dueling:
            self.head: nn.Module = DuelingHead(features, n_actions, hidden=self.hidden)
        else:
            self.head = nn.Sequential(nn.Linear(features, self.hidden), nn.ReLU(), nn.Linear(self.hidden, n_actions))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        pixels = scaled_pixels(obs.flatten(1, -3), self.channels_last)  # uint8 (B, C, H, W), scaled by 1/255
        return self.head(self.torso(pixels))


class DataEfficientCNN(NatureCNN):
    """Data-efficient Rainbow's network (van Hasselt et al. 2019): conv 32@5x5 s5, 64@5x5 s5, fc 256.

    Built for the Atari 100k benchmark, which updates every step: 84 -> 16 -> 3 spatially, so 576 features
    reach the fully connected layer (3136 in the Nature network)."""

    kind, label, convs, hidden = "data_efficient_cnn", "DataEfficientCNN", DATA_EFFICIENT_CONVS, 256


class MinAtarCNN(nn.Module):
    """MinAtar's Q-network (Young & Tian 2019): one conv 16@3x3 stride 1 over the 10x10 grid, a hidden layer, Q."""

    def __init__(self, n_actions: int, in_channels: int, hidden: int = 128,
                 frame_size: tuple[int, int] | list[int] = (10, 10), dueling: bool = False):
        super().__init__()
        self.n_actions = n_actions
        height, width = (int(x) for x in frame_size)
        self.config = {"kind": "minatar_cnn", "n_actions": n_actions, "in_channels": in_channels, "hidden": hidden,
                       "frame_size": [height, width], "dueling": dueling}
        features = conv_features((height, width), ((16, 3, 1),), "MinAtarCNN")  # no padding: 10x10 -> 8x8
        self.torso = nn.Sequential(nn.Conv2d(in_channels, 16, kernel_size=3, stride=1), nn.ReLU(), nn.Flatten())
        if dueling:
            self.head: nn.Module = DuelingHead(features, n_actions, hidden=hidden or None)
        elif hidden:
            self.head = nn.Sequential(nn.Linear(features, hidden), nn.ReLU(), nn.Linear(hidden, n_actions))
        else:  # Dopamine's MinAtar networks: the conv features straight into the output layer
            self.head = nn.Linear(features, n_actions)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        # (B, k, C, 10, 10) 0/1 cells: the k stacked frames' channels side by side, no scaling
        return self.head(self.torso(obs.flatten(1, 2).float()))


# -- Rainbow's networks -----------------------------------------------------------------------------------------------

# From this many input rows on, NoisyLinear builds its noisy weight: one product instead of two, faster with a
# backward pass from 16 rows on for data-efficient Rainbow's layers (experiments/results/step_choices_avx512.json)
NOISY_WEIGHT_ROWS = 16


class NoisyLinear(nn.Module):
    """A linear layer whose weights and biases carry factorized Gaussian noise (see the module docstring)."""

    def __init__(self, in_features: int, out_features: int, sigma0: float = 0.5):
        super().__init__()
        self.in_features, self.out_features = in_features, out_features
        bound = 1.0 / math.sqrt(in_features)
        self.weight_mu = nn.Parameter(torch.empty(out_features, in_features).uniform_(-bound, bound))
        self.weight_sigma = nn.Parameter(torch.full((out_features, in_features), sigma0 * bound))
        self.bias_mu = nn.Parameter(torch.empty(out_features).uniform_(-bound, bound))
        self.bias_sigma = nn.Parameter(torch.full((out_features,), sigma0 * bound))
        self.register_buffer("eps_in", torch.zeros(in_features))
        self.register_buffer("eps_out", torch.zeros(out_features))
        self.reset_noise()

    @staticmethod
    def _scaled(n: int, device: torch.device) -> torch.Tensor:
        x = torch.randn(n, device=device)
        return x.sign() * x.abs().sqrt()  # f(x) = sign(x) sqrt(|x|)

    def reset_noise(self) -> None:
        self.eps_in.copy_(self._scaled(self.in_features, self.eps_in.device))
        self.eps_out.copy_(self._scaled(self.out_features, self.eps_out.device))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return F.linear(x, self.weight_mu, self.bias_mu)
        bias = self.bias_mu + self.bias_sigma * self.eps_out
        if x.numel() >= NOISY_WEIGHT_ROWS * self.in_features:  # a batch: build the noisy weight, one product
            return F.linear(x, torch.addcmul(self.weight_mu, self.weight_sigma, torch.outer(self.eps_out, self.eps_in)),
                            bias)
        # a few rows (acting): (sigma * outer(eps_out, eps_in)) x == eps_out * (sigma (eps_in * x)), two products
        # cost less than building the out x in noisy weight
        return F.linear(x, self.weight_mu, bias) + F.linear(x * self.eps_in, self.weight_sigma) * self.eps_out


class RainbowHead(nn.Module):
    """Rainbow's head: a value and an advantage stream of noisy layers, ``atoms`` logits per action, log-softmax.

    Input: features ``(B, in_features)``; output: log-probabilities ``(B, n_actions, atoms)`` over the network's
    support. ``hidden``: the streams' hidden units (None or 0: one layer per stream)."""

    def __init__(self, in_features: int, n_actions: int, hidden: int | None, atoms: int, noisy: bool = True,
                 sigma0: float = 0.5):
        super().__init__()
        self.n_actions, self.atoms = n_actions, atoms

        def layer(n_in: int, n_out: int) -> nn.Module:
            return NoisyLinear(n_in, n_out, sigma0) if noisy else nn.Linear(n_in, n_out)

        def stream(out: int) -> nn.Module:
            if not hidden:
                return layer(in_features, out)
            return nn.Sequential(layer(in_features, hidden), nn.ReLU(), layer(hidden, out))

        self.value = stream(atoms)  # V(s, z): one logit per atom
        self.advantage = stream(n_actions * atoms)  # A(s, a, z)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        value = self.value(features).view(-1, 1, self.atoms)
        advantage = self.advantage(features).view(-1, self.n_actions, self.atoms)
        logits = value + advantage - advantage.mean(dim=1, keepdim=True)  # dueling, per atom
        return F.log_softmax(logits.float(), dim=-1)  # over the atoms: each action's return distribution

    def reset_noise(self) -> None:
        for module in self.modules():
            if isinstance(module, NoisyLinear):
                module.reset_noise()


def support(atoms: int, v_min: float, v_max: float) -> torch.Tensor:
    """The returns the atoms stand for: ``atoms`` points evenly spaced from ``v_min`` to ``v_max``."""
    if atoms < 2 or not v_min < v_max:
        raise ValueError(f"a distributional network needs atoms >= 2 and v_min < v_max, got {atoms}, {v_min}, {v_max}")
    return torch.linspace(v_min, v_max, atoms)


def rainbow_config(config: dict[str, Any], atoms: int, v_min: float, v_max: float, noisy: bool,
                   sigma0: float) -> dict[str, Any]:
    """A plain dueling network's config with Rainbow's arguments added (the keys model files have always had)."""
    config = {**config, "atoms": atoms, "v_min": v_min, "v_max": v_max}
    return {**config, "noisy": True, "sigma0": sigma0} if noisy else config


def skip_plain_head_draws(in_features: int, n_actions: int, hidden: int | None) -> None:
    """Draws, and drops, the random numbers that a plain ``DuelingHead`` of these sizes draws when it is built.

    Until commit 6fba10b a Rainbow network was built as its plain dueling network, whose head was then replaced
    by Rainbow's; drawing those numbers here keeps ``torch.manual_seed(s)`` giving the initial weights it gave
    then, so a seeded run starts where the recorded runs started."""
    for out in (1, n_actions):  # the value stream, then the advantage stream: a weight and a bias per layer
        for n_out, n_in in ([(hidden, in_features), (out, hidden)] if hidden else [(out, in_features)]):
            torch.empty(n_out, n_in).uniform_()
            torch.empty(n_out).uniform_()


class RainbowMLP(nn.Module):
    """Rainbow for vector observations: ``QNetwork``'s torso under a ``RainbowHead``."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: Sequence[int] = (120, 84), atoms: int = 51,
                 v_min: float = -10.0, v_max: float = 10.0, noisy: bool = True, sigma0: float = 0.5):
        super().__init__()
        self.n_actions, self.atoms = n_actions, atoms
        self.config = rainbow_config({"kind": "mlp", "obs_dim": obs_dim, "n_actions": n_actions,
                                      "hidden": list(hidden), "dueling": True}, atoms, v_min, v_max, noisy, sigma0)
        self.torso, width = mlp_torso(obs_dim, hidden)
        skip_plain_head_draws(width, n_actions, hidden=None)  # seeded runs start as before (see its docstring)
        self.head = RainbowHead(width, n_actions, hidden=None, atoms=atoms, noisy=noisy, sigma0=sigma0)
        self.register_buffer("support", support(atoms, v_min, v_max))

    def log_probs(self, obs: torch.Tensor) -> torch.Tensor:
        """Log-probabilities of each action's return over the support, ``(B, n_actions, atoms)``."""
        return self.head(self.torso(obs.float().flatten(1)))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return (self.log_probs(obs).exp() * self.support).sum(dim=-1)  # Q(s, a) = E[Z(s, a)]

    def reset_noise(self) -> None:
        self.head.reset_noise()


class RainbowNatureCNN(nn.Module):
    """Rainbow for stacks of uint8 frames: ``NatureCNN``'s torso under a ``RainbowHead`` (its 512 hidden units)."""

    kind, label, convs, hidden = "nature_cnn", "Nature CNN", NATURE_CONVS, 512
    channels_last = False  # the scaled input's layout; for_speed sets it to its conv weights' (NHWC on the CPU)

    def __init__(self, n_actions: int, in_channels: int = 4, atoms: int = 51, v_min: float = -10.0,
                 v_max: float = 10.0, noisy: bool = True, sigma0: float = 0.5,
                 frame_size: tuple[int, int] | list[int] = (84, 84)):
        super().__init__()
        self.n_actions, self.atoms = n_actions, atoms
        self.config = rainbow_config(pixel_config(self.kind, n_actions, in_channels, True, frame_size),
                                     atoms, v_min, v_max, noisy, sigma0)
        features = conv_features(frame_size, self.convs, self.label)
        self.torso = conv_torso(in_channels, self.convs)
        skip_plain_head_draws(features, n_actions, self.hidden)  # seeded runs start as before (see its docstring)
        self.head = RainbowHead(features, n_actions, self.hidden, atoms=atoms, noisy=noisy, sigma0=sigma0)
        self.register_buffer("support", support(atoms, v_min, v_max))

    def log_probs(self, obs: torch.Tensor) -> torch.Tensor:
        """Log-probabilities of each action's return over the support, ``(B, n_actions, atoms)``."""
        pixels = scaled_pixels(obs.flatten(1, -3), self.channels_last)  # uint8 (B, C, H, W), scaled by 1/255
        return self.head(self.torso(pixels))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return (self.log_probs(obs).exp() * self.support).sum(dim=-1)  # Q(s, a) = E[Z(s, a)]

    def reset_noise(self) -> None:
        self.head.reset_noise()


class RainbowDataEfficientCNN(RainbowNatureCNN):
    """``RainbowNatureCNN`` with ``DataEfficientCNN``'s torso and its 256 hidden units (data-efficient Rainbow)."""

    kind, label, convs, hidden = "data_efficient_cnn", "DataEfficientCNN", DATA_EFFICIENT_CONVS, 256


class RainbowMinAtarCNN(nn.Module):
    """Rainbow for MinAtar: ``MinAtarCNN``'s torso under a ``RainbowHead`` (``hidden`` units per stream)."""

    def __init__(self, n_actions: int, in_channels: int, hidden: int = 128,
                 frame_size: tuple[int, int] | list[int] = (10, 10), atoms: int = 51, v_min: float = -10.0,
                 v_max: float = 10.0, noisy: bool = True, sigma0: float = 0.5):
        super().__init__()
        self.n_actions, self.atoms = n_actions, atoms
        height, width = (int(x) for x in frame_size)
        self.config = rainbow_config({"kind": "minatar_cnn", "n_actions": n_actions, "in_channels": in_channels,
                                      "hidden": hidden, "frame_size": [height, width], "dueling": True},
                                     atoms, v_min, v_max, noisy, sigma0)
        features = conv_features((height, width), ((16, 3, 1),), "MinAtarCNN")
        self.torso = nn.Sequential(nn.Conv2d(in_channels, 16, kernel_size=3, stride=1), nn.ReLU(), nn.Flatten())
        skip_plain_head_draws(features, n_actions, hidden or None)  # seeded runs start as before (see its docstring)
        self.head = RainbowHead(features, n_actions, hidden, atoms=atoms, noisy=noisy, sigma0=sigma0)
        self.register_buffer("support", support(atoms, v_min, v_max))

    def log_probs(self, obs: torch.Tensor) -> torch.Tensor:
        """Log-probabilities of each action's return over the support, ``(B, n_actions, atoms)``."""
        return self.head(self.torso(obs.flatten(1, 2).float()))  # (B, k, C, 10, 10) 0/1 cells, no scaling

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return (self.log_probs(obs).exp() * self.support).sum(dim=-1)  # Q(s, a) = E[Z(s, a)]

    def reset_noise(self) -> None:
        self.head.reset_noise()


# -- DRQN's network ---------------------------------------------------------------------------------------------------

def _lstm_cell_names(module: nn.Module, state_dict: dict, prefix: str, *args: Any) -> None:
    """Model files written when the network used ``nn.LSTMCell`` name its weights without ``_l0``; same shapes."""
    for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"):
        old = f"{prefix}lstm.{name}"
        if old in state_dict:
            state_dict[f"{old}_l0"] = state_dict.pop(old)


class RecurrentQNetwork(nn.Module):
    """DRQN: an encoder, a one-layer LSTM and a linear head; Q-values for every step of a sequence."""

    recurrent = True

    def __init__(self, n_actions: int, obs_shape: Sequence[int], encoder: str = "mlp", hidden: Sequence[int] = (128,),
                 lstm_size: int = 128, forget_bias: float = 0.0):
        super().__init__()
        obs_shape = [int(d) for d in obs_shape]
        self.config = {"kind": "recurrent", "n_actions": n_actions, "obs_shape": obs_shape, "encoder": encoder,
                       "hidden": list(hidden), "lstm_size": lstm_size}
        self.n_actions, self.lstm_size, self.encoder_kind = n_actions, lstm_size, encoder
        if encoder == "mlp":
            layers: list[nn.Module] = [nn.Flatten()]
            width = math.prod(obs_shape)
            for h in hidden:
                layers += [nn.Linear(width, h), nn.ReLU()]
                width = h
        elif encoder == "nature_cnn":
            channels, *frame_size = obs_shape
            layers = [nn.Conv2d(channels, 32, kernel_size=8, stride=4), nn.ReLU(),
                      nn.Conv2d(32, 64, kernel_size=4, stride=2), nn.ReLU(),
                      nn.Conv2d(64, 64, kernel_size=3, stride=1), nn.ReLU(), nn.Flatten()]
            width = nature_features(frame_size)
        else:
            raise ValueError(f"unknown encoder {encoder!r}: mlp or nature_cnn")
        self.encoder = nn.Sequential(*layers)
        self.lstm = nn.LSTM(width, lstm_size, batch_first=True)
        with torch.no_grad():  # torch's gate order is input, forget, cell, output
            self.lstm.bias_ih_l0[lstm_size:2 * lstm_size] += forget_bias
        self.head = nn.Linear(lstm_size, n_actions)
        self.register_load_state_dict_pre_hook(_lstm_cell_names)

    def initial_state(self, batch: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
        zeros = torch.zeros(batch, self.lstm_size, device=self.head.weight.device)
        return zeros, zeros.clone()

    def _encode(self, obs: torch.Tensor) -> torch.Tensor:
        return self.encoder(scaled_pixels(obs) if self.encoder_kind == "nature_cnn" else obs.float())

    def sequence(self, obs: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None = None,
                 resets: torch.Tensor | None = None, reset_to: tuple[torch.Tensor, torch.Tensor] | None = None
                 ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """Q-values of every step of ``obs`` (B, T, ...) from ``state`` (zeros if None). Before a step where ``resets``
        (B, T) is 1, that sequence's state becomes its row of ``reset_to`` (B, lstm_size each; zeros if None)."""
        batch, steps = obs.shape[:2]
        h, c = state if state is not None else self.initial_state(batch)
        if steps == 0:  # an empty burn-in: the state as given
            return obs.new_zeros((batch, 0, self.n_actions), dtype=torch.float32), (h, c)
        features = self._encode(obs.flatten(0, 1)).view(batch, steps, -1)  # the encoder sees all steps at once
        # torch's LSTM loops over time in C++, far faster than a Python loop over an LSTMCell; a reset (zeroing a
        # sequence's state before a step) cuts time into runs that it goes through one call each
        cuts = [] if resets is None else resets.any(dim=0).nonzero().flatten().tolist()
        bounds = sorted({0, *cuts, steps})
        outputs = []
        for start, end in itertools.pairwise(bounds):
            if start in cuts:
                keep = (1.0 - resets[:, start].float()).unsqueeze(1)  # (B, 1): 0 for the sequences that reset
                h, c = h * keep, c * keep
                if reset_to is not None:
                    h, c = h + reset_to[0] * (1.0 - keep), c + reset_to[1] * (1.0 - keep)
            out, (h, c) = self.lstm(features[:, start:end], (h.unsqueeze(0), c.unsqueeze(0)))
            h, c = h[0], c[0]
            outputs.append(out)
        return self.head(torch.cat(outputs, dim=1)), (h, c)

    def step(self, obs: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None = None
             ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        q, state = self.sequence(obs.unsqueeze(1), state)
        return q[:, 0], state

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.step(obs)[0]


class HiddenState:
    """The recurrent state a training loop carries from step to step; a checkpoint part."""

    def __init__(self, network: RecurrentQNetwork):
        self.network = network
        self.reset()

    def reset(self) -> None:
        self.value = self.network.initial_state(1)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"h": self.value[0].detach().cpu(), "c": self.value[1].detach().cpu()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        device = self.network.head.weight.device
        self.value = (torch.as_tensor(state["h"]).to(device), torch.as_tensor(state["c"]).to(device))


# -- the speed measures -----------------------------------------------------------------------------------------------

class _Fp32Output:
    """A network's output layer: under autocast it still computes in fp32 (see the module docstring)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if torch.is_autocast_enabled(x.device.type):
            with torch.autocast(x.device.type, enabled=False):
                return super().forward(x.float())  # type: ignore[misc]
        return super().forward(x)  # type: ignore[misc]


class OutputLinear(_Fp32Output, nn.Linear):
    """``nn.Linear`` that computes in fp32 under autocast: what ``for_speed`` makes of a network's output layers."""


class NoisyOutputLinear(_Fp32Output, NoisyLinear):
    """``NoisyLinear`` that computes in fp32 under autocast."""


FP32_OUTPUT = {nn.Linear: OutputLinear, NoisyLinear: NoisyOutputLinear}


def output_layers(network: nn.Module) -> list[nn.Module]:
    """The layers whose outputs are the network's Q-values or logits: the last layer of ``network.head``, or of its
    value and advantage streams when it has them."""
    head = network.head
    streams = [head.value, head.advantage] if hasattr(head, "advantage") else [head]
    return [stream[-1] if isinstance(stream, nn.Sequential) else stream for stream in streams]


def for_speed(network: nn.Module, device: str | torch.device = "cpu") -> nn.Module:
    """Moves ``network`` to ``device``, its output layers computing in fp32 under autocast and, on the CPU, a pixel
    CNN's conv weights stored channels-last (see the module docstring); returns it. Outputs equal the plain
    network's up to float rounding (tests/test_td_networks.py); parameter names and values are unchanged.

    Channels-last weights make a batch-32 fp32 update of the Nature CNN take ~26 % less time on this project's
    CPU (experiments/update_time.py); without the fp32 output layers, ``--bf16`` would round Q-values to 8 bits of
    mantissa (experiments/bf16_precision.py)."""
    device = torch.device(device)
    for layer in output_layers(network):
        layer.__class__ = FP32_OUTPUT.get(type(layer), type(layer))  # the same layer, its forward in fp32
    network.to(device)
    if device.type == "cpu" and network.config.get("kind") in PIXEL_CNNS:
        network.to(memory_format=torch.channels_last)
        network.channels_last = True  # its input is scaled into NHWC too: the conv need not reorder it
    return network


# -- configs ----------------------------------------------------------------------------------------------------------

NETWORKS = {"mlp": QNetwork, "nature_cnn": NatureCNN, "data_efficient_cnn": DataEfficientCNN, "minatar_cnn": MinAtarCNN,
            "recurrent": RecurrentQNetwork}
RAINBOW = {"mlp": RainbowMLP, "nature_cnn": RainbowNatureCNN, "data_efficient_cnn": RainbowDataEfficientCNN,
           "minatar_cnn": RainbowMinAtarCNN}  # a config with atoms is one of these


PIXEL_CNNS = ("nature_cnn", "data_efficient_cnn")  # the kinds that read uint8 pixel frames


def reads_pixels(config: dict) -> bool:
    """True for a network config that reads uint8 pixel frames (a pixel family plays it when no family owns its env)."""
    return config.get("kind") in PIXEL_CNNS or config.get("encoder") == "nature_cnn"


def describe(config: dict) -> str:
    """'a dueling NatureCNN with 4 input frames and 6 actions', for error lines."""
    kind = ("dueling " if config.get("dueling") else "") + ("noisy " if config.get("noisy") else "")
    if config.get("atoms", 1) > 1:
        kind += f"distributional ({config['atoms']} atoms) "
    if config.get("kind") in PIXEL_CNNS:
        name = NETWORKS[config["kind"]].__name__
        return f"a {kind}{name} with {config['in_channels']} input frames and {config['n_actions']} actions"
    if config.get("kind") == "minatar_cnn":
        return f"a {kind}MinAtar CNN with {config['in_channels']} input channels and {config['n_actions']} actions"
    if config.get("kind") == "mlp":
        return f"a {kind}MLP for {config['obs_dim']}-dim observations with {config['n_actions']} actions"
    if config.get("kind") == "recurrent":
        return (f"a recurrent ({config['encoder']} + LSTM {config['lstm_size']}) network for observations "
                f"{tuple(config['obs_shape'])} with {config['n_actions']} actions")
    return f"a network of unknown kind {config.get('kind')!r}"


def build_q_network(config: dict, device: str | torch.device = "cpu") -> nn.Module:
    """Rebuilds a network from its ``config`` (as stored in model files and checkpoints); ``for_speed`` on ``device``.

    A distributional config without the dueling head (no training file wrote one) gets a one-line error."""
    kind = config.get("kind")
    if kind not in NETWORKS:
        raise ValueError(f"unknown network kind {kind!r} (known: {', '.join(NETWORKS)}); "
                         "the file was written by another version of dqn")
    args = {k: v for k, v in config.items() if k != "kind"}
    if "atoms" in config and kind in RAINBOW:
        if not args.pop("dueling", True):
            raise ValueError(f"{describe(config)}: a distributional network without the dueling head; only "
                             "dqn at commit 6fba10b or before builds it")
        args.setdefault("noisy", False)  # configs name noisy only when it is on
        return for_speed(RAINBOW[kind](**args), device)
    return for_speed(NETWORKS[kind](**args), device)
