"""Q-networks: one output per discrete action, optionally distributional and noisy.

- ``QNetwork(obs_dim, n_actions, hidden=(120, 84), dueling=False, ...)``: an MLP for
  low-dimensional observations (CleanRL's CartPole sizes by default). Input: ``(B, obs_dim)``, or
  a stack of vectors ``(B, k, n)`` with ``obs_dim = k * n`` (flattened); any dtype, cast to float.
- ``NatureCNN(n_actions, in_channels=4, dueling=False, ..., frame_size=(84, 84), device="cpu")``: the
  Nature-DQN torso (conv 32@8x8 s4, 64@4x4 s2, 64@3x3 s1, fc 512). Input: the uint8 frame stack
  ``(B, C, H, W)`` as stored by the env and the replay buffer, ``(H, W) = frame_size`` (at least
  36x36; ``nature_features`` gives the flat size, 3136 for 84x84); ``forward`` casts to float and
  scales by 1/255 itself. It is built on ``device``; on the CPU its conv weights are stored
  channels-last, the layout oneDNN computes convolutions in (measured faster there; other devices
  keep torch's default layout), and the scaled input batch is then written channels-last too.
- ``MinAtarCNN(n_actions, in_channels, hidden=128, frame_size=(10, 10), ...)``: MinAtar's network (conv 16@3x3
  stride 1, fc ``hidden``, as the package's own DQN; ``hidden=0``: the conv features feed the output
  layer, as Dopamine's MinAtar networks). Input: ``(B, k, C, 10, 10)`` cells of 0 and 1, any dtype;
  the ``k`` stacked frames' channels are read side by side.
- ``DataEfficientCNN(n_actions, in_channels=4, ...)``: ``NatureCNN`` with data-efficient
  Rainbow's torso (van Hasselt et al. 2019, for Atari 100k): conv 32@5x5 stride 5, 64@5x5 stride
  5, then 256 hidden units (576 features for 84x84).
- ``DuelingHead(in_features, n_actions, hidden=None, atoms=1)``: ``Q = V + A - mean(A)`` (Wang et
  al. 2016), per atom when distributional. Subtracting the mean advantage makes V identifiable:
  ``V(s) == Q(s, .).mean()``.
- ``NoisyLinear(in_features, out_features, sigma0=0.5)``: a linear layer with factorized Gaussian
  noise (Fortunato et al. 2018): ``w = mu_w + sigma_w * f(eps_out) f(eps_in)^T``,
  ``b = mu_b + sigma_b * f(eps_out)``, ``f(x) = sign(x) sqrt(|x|)``, with ``mu`` drawn from
  ``U(-1/sqrt(in), 1/sqrt(in))`` and ``sigma`` set to ``sigma0 / sqrt(in)``. The noise changes only
  when ``reset_noise()`` is called; in eval mode (``.eval()``) the layer is noise-free, ``w = mu_w``.
  The noise is a buffer, so checkpoints hold it and resume stays exact. The forward computes
  ``mu_w x + f(eps_out) * (sigma_w (f(eps_in) * x)) + b``, the same thing without building the noisy
  weight matrix.

The MLP and both CNNs take the same options:

- ``atoms > 1`` makes them distributional (C51, Bellemare et al. 2017): the head gives ``atoms``
  logits per action over the support ``linspace(v_min, v_max, atoms)`` (the buffer ``support``);
  ``log_probs(obs)`` returns their log-softmax ``(B, n_actions, atoms)``, and ``forward`` returns
  the expected values ``sum_z z p(z)``, so acting and evaluation do not change.
- ``noisy=True`` puts ``NoisyLinear`` layers (with ``sigma0``) in the head, the fully connected part
  after the torso; ``reset_noise()`` resamples them all.

- ``RecurrentQNetwork(n_actions, obs_shape, encoder="mlp", hidden=(128,), lstm_size=128, ...)``: DRQN
  (Hausknecht & Stone 2015): an encoder (an MLP over the flattened observation, or the Nature torso
  for ``(C, H, W)`` uint8 frames, scaled by 1/255) -> a one-layer LSTM -> a linear Q head, per step.
  ``sequence(obs, state, resets)`` runs ``(B, T, *obs_shape)`` and returns ``(B, T, n_actions)`` and
  the final state; ``resets`` ``(B, T)`` zeroes the state before the steps where it is 1 (an
  episode's start). ``step(obs, state)`` is one step ``(B, *obs_shape)``; ``initial_state(batch)``
  is zeros; ``forward(obs)`` is one step from zeros (what a stateless caller gets).
  ``recurrent = True`` tells ``dqn_core.evaluation`` to carry the state between steps.
  ``HiddenState(network)`` is that state for a training loop, with ``reset()`` and a state dict (a
  checkpoint part, so resume continues mid-episode with the same memory).

Every network's last layer (``OutputLinear``, ``NoisyOutputLinear``) computes in fp32 even under
bf16 autocast (``--bf16``): bf16 keeps 8 bits of mantissa, which would leave Q-values near -100
(Acrobot's returns) in steps of 0.5, coarser than the gaps between actions. Without autocast it is
exactly ``nn.Linear`` / ``NoisyLinear``, with the same parameter names.

All carry their kind and constructor arguments in ``self.config`` (``{"kind": "mlp", ...}`` or
``{"kind": "nature_cnn", ...}``; the distributional and noisy options appear only when used), so
checkpoints say which architecture they hold; ``build_q_network(config, device)`` makes a fresh
network from such a config.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn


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
        return x.sign() * x.abs().sqrt()

    def reset_noise(self) -> None:
        self.eps_in.copy_(self._scaled(self.in_features, self.eps_in.device))
        self.eps_out.copy_(self._scaled(self.out_features, self.eps_out.device))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.linear(x, self.weight_mu, self.bias_mu)
        if not self.training:
            return out
        # (sigma * outer(eps_out, eps_in)) x == eps_out * (sigma (eps_in * x)): the same noisy layer without building
        # its 3136 x 512 noisy weight matrix, which cost more here than the two matrix products.
        return out + (F.linear(x * self.eps_in, self.weight_sigma) + self.bias_sigma) * self.eps_out


class _Fp32Output:
    """A network's last layer: under autocast it still computes in fp32 (see the module docstring)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if torch.is_autocast_enabled(x.device.type):
            with torch.autocast(x.device.type, enabled=False):
                return super().forward(x.float())  # type: ignore[misc]
        return super().forward(x)  # type: ignore[misc]


class OutputLinear(_Fp32Output, nn.Linear):
    """``nn.Linear`` that computes in fp32 under autocast: the last layer of every Q-network here."""


class NoisyOutputLinear(_Fp32Output, NoisyLinear):
    """``NoisyLinear`` that computes in fp32 under autocast."""


Linear = Callable[..., nn.Module]  # (in_features, out_features, output=False) -> layer


def _linear(noisy: bool, sigma0: float) -> Linear:
    def make(in_features: int, out_features: int, output: bool = False) -> nn.Module:
        if noisy:
            return (NoisyOutputLinear if output else NoisyLinear)(in_features, out_features, sigma0)
        return (OutputLinear if output else nn.Linear)(in_features, out_features)
    return make


class DuelingHead(nn.Module):
    """Splits features into a state value V(s) and advantages A(s, a); Q = V + A - mean_a A (per atom)."""

    def __init__(self, in_features: int, n_actions: int, hidden: int | None = None, atoms: int = 1,
                 linear: Linear | None = None):
        super().__init__()
        self.n_actions, self.atoms = n_actions, atoms
        linear = linear or _linear(noisy=False, sigma0=0.0)

        def stream(out: int) -> nn.Module:
            if hidden is None:
                return linear(in_features, out, output=True)
            return nn.Sequential(linear(in_features, hidden), nn.ReLU(), linear(hidden, out, output=True))

        self.value = stream(atoms)
        self.advantage = stream(n_actions * atoms)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        value = self.value(features).view(-1, 1, self.atoms)
        advantage = self.advantage(features).view(-1, self.n_actions, self.atoms)
        out = value + advantage - advantage.mean(dim=1, keepdim=True)
        return out.squeeze(-1) if self.atoms == 1 else out


class _QValues(nn.Module):
    """What both networks share: the head's output as Q-values, or as a distribution over a support."""

    head: nn.Module
    n_actions: int
    atoms: int

    def _options(self, n_actions: int, atoms: int, v_min: float, v_max: float, noisy: bool, sigma0: float,
                 config: dict[str, Any]) -> Linear:
        if atoms < 1 or (atoms > 1 and not v_min < v_max):
            raise ValueError(f"a distributional network needs atoms >= 1 and v_min < v_max, got {atoms}, "
                             f"{v_min}, {v_max}")
        self.n_actions, self.atoms = n_actions, atoms
        if atoms > 1:
            config.update(atoms=atoms, v_min=v_min, v_max=v_max)
            self.register_buffer("support", torch.linspace(v_min, v_max, atoms))
        if noisy:
            config.update(noisy=True, sigma0=sigma0)
        return _linear(noisy, sigma0)

    def _logits(self, obs: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def log_probs(self, obs: torch.Tensor) -> torch.Tensor:
        """Log-probabilities over the support, ``(B, n_actions, atoms)`` (distributional networks only)."""
        logits = self._logits(obs).view(-1, self.n_actions, self.atoms)
        return F.log_softmax(logits.float(), dim=-1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.atoms == 1:
            return self._logits(obs)
        return (self.log_probs(obs).exp() * self.support).sum(dim=-1)

    def reset_noise(self) -> None:
        for module in self.modules():
            if isinstance(module, NoisyLinear):
                module.reset_noise()


class QNetwork(_QValues):
    """MLP Q-network for vector observations."""

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        hidden: Sequence[int] = (120, 84),
        dueling: bool = False,
        atoms: int = 1,
        v_min: float = -10.0,
        v_max: float = 10.0,
        noisy: bool = False,
        sigma0: float = 0.5,
    ):
        super().__init__()
        self.config = {"kind": "mlp", "obs_dim": obs_dim, "n_actions": n_actions, "hidden": list(hidden),
                       "dueling": dueling}
        linear = self._options(n_actions, atoms, v_min, v_max, noisy, sigma0, self.config)
        layers: list[nn.Module] = []
        width = obs_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        self.torso = nn.Sequential(*layers)
        self.head = DuelingHead(width, n_actions, atoms=atoms, linear=linear) if dueling \
            else linear(width, n_actions * atoms, output=True)

    def _logits(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.torso(obs.float().flatten(1)))  # (B, obs_dim), or a stack (B, k, n) read as k * n


def scaled_pixels(obs: torch.Tensor, channels_last: bool = False) -> torch.Tensor:
    """uint8 pixels as float32 in [0, 1]: the numbers of ``obs.float() / 255``, divided in place in a fresh copy.

    It saves the second batch-sized tensor of the out-of-place division: a batch-32 Nature-CNN update took 17.44
    instead of 18.50 ms here (benchmarks/pixel_scaling.py). The input is never modified. ``channels_last`` writes
    the copy of a ``(B, C, H, W)`` batch in NHWC order: a convolution with channels-last weights would otherwise
    make that reordered copy itself, every call (the same values either way)."""
    if channels_last and obs.dim() == 4:
        return torch.empty(obs.shape, dtype=torch.float32, device=obs.device,
                           memory_format=torch.channels_last).copy_(obs).div_(255.0)
    return obs.to(torch.float32, copy=True).div_(255.0)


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


NATURE_CONVS = ((32, 8, 4), (64, 4, 2), (64, 3, 1))


def nature_features(frame_size: tuple[int, int] | list[int]) -> int:
    """Flat feature size of the Nature torso for ``(height, width)`` frames (at least 36x36): 3136 for 84x84."""
    return conv_features(frame_size, NATURE_CONVS, "Nature CNN")


class NatureCNN(_QValues):
    """Nature-DQN convolutional Q-network for stacks of uint8 frames, 84x84 unless ``frame_size`` says."""

    kind, label, convs, hidden = "nature_cnn", "Nature CNN", NATURE_CONVS, 512

    def __init__(self, n_actions: int, in_channels: int = 4, dueling: bool = False, atoms: int = 1,
                 v_min: float = -10.0, v_max: float = 10.0, noisy: bool = False, sigma0: float = 0.5,
                 frame_size: tuple[int, int] | list[int] = (84, 84), device: str | torch.device = "cpu"):
        super().__init__()
        features = conv_features(frame_size, self.convs, self.label)
        self.config = {"kind": self.kind, "n_actions": n_actions, "in_channels": in_channels, "dueling": dueling}
        if tuple(frame_size) != (84, 84):  # only then: model files of 84x84 networks stay as they were
            self.config["frame_size"] = [int(frame_size[0]), int(frame_size[1])]
        linear = self._options(n_actions, atoms, v_min, v_max, noisy, sigma0, self.config)
        layers: list[nn.Module] = []
        for channels, kernel, stride in self.convs:  # Nature: 32@8x8 s4, 64@4x4 s2, 64@3x3 s1
            layers += [nn.Conv2d(in_channels, channels, kernel_size=kernel, stride=stride), nn.ReLU()]
            in_channels = channels
        self.torso = nn.Sequential(*layers, nn.Flatten())
        # Nature: 84 -> 20 -> 9 -> 7 spatially, so the flat feature size is 64 * 7 * 7 = 3136.
        if dueling:
            self.head: nn.Module = DuelingHead(features, n_actions, hidden=self.hidden, atoms=atoms, linear=linear)
        else:
            self.head = nn.Sequential(linear(features, self.hidden), nn.ReLU(),
                                      linear(self.hidden, n_actions * atoms, output=True))
        self.to(device)
        if torch.device(device).type == "cpu":
            # Conv weights in channels-last (NHWC) layout, the one oneDNN computes in on CPU: a batch-32 fp32
            # update takes ~26 % less time (benchmarks/update_time.py). The values are unchanged.
            self.to(memory_format=torch.channels_last)

    def _logits(self, obs: torch.Tensor) -> torch.Tensor:
        if obs.dim() == 5:  # a stack of color frames (B, k, 3, H, W) is read as 3k channels
            obs = obs.flatten(1, 2)
        channels_last = self.torso[0].weight.is_contiguous(memory_format=torch.channels_last)
        return self.head(self.torso(scaled_pixels(obs, channels_last)))


class DataEfficientCNN(NatureCNN):
    """Data-efficient Rainbow's network (van Hasselt et al. 2019): conv 32@5x5 s5, 64@5x5 s5, fc 256.

    Built for the Atari 100k benchmark, which updates every step: 84 -> 16 -> 3 spatially, so 576 features
    reach the fully connected layer (3136 in the Nature network)."""

    kind, label, convs, hidden = "data_efficient_cnn", "DataEfficientCNN", ((32, 5, 5), (64, 5, 5)), 256


class MinAtarCNN(_QValues):
    """MinAtar's Q-network (Young & Tian 2019): one conv 16@3x3 stride 1 over the 10x10 grid, a hidden layer, Q."""

    def __init__(self, n_actions: int, in_channels: int, hidden: int = 128,
                 frame_size: tuple[int, int] | list[int] = (10, 10), dueling: bool = False, atoms: int = 1,
                 v_min: float = -10.0, v_max: float = 10.0, noisy: bool = False, sigma0: float = 0.5):
        super().__init__()
        height, width = (int(x) for x in frame_size)
        self.config = {"kind": "minatar_cnn", "n_actions": n_actions, "in_channels": in_channels, "hidden": hidden,
                       "frame_size": [height, width], "dueling": dueling}
        linear = self._options(n_actions, atoms, v_min, v_max, noisy, sigma0, self.config)
        features = conv_features((height, width), ((16, 3, 1),), "MinAtarCNN")  # no padding: 10x10 -> 8x8
        self.torso = nn.Sequential(nn.Conv2d(in_channels, 16, kernel_size=3, stride=1), nn.ReLU(), nn.Flatten())
        if dueling:
            self.head: nn.Module = DuelingHead(features, n_actions, hidden=hidden or None, atoms=atoms, linear=linear)
        elif hidden:
            self.head = nn.Sequential(linear(features, hidden), nn.ReLU(),
                                      linear(hidden, n_actions * atoms, output=True))
        else:  # Dopamine's MinAtar networks: the conv features straight into the output layer
            self.head = linear(features, n_actions * atoms, output=True)

    def _logits(self, obs: torch.Tensor) -> torch.Tensor:
        # (B, k, C, 10, 10) 0/1 cells: the k stacked frames' channels side by side, no scaling
        return self.head(self.torso(obs.flatten(1, 2).float()))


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
                 lstm_size: int = 128, device: str | torch.device = "cpu"):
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
        self.head = OutputLinear(lstm_size, n_actions)
        self.to(device)
        self.register_load_state_dict_pre_hook(_lstm_cell_names)

    def initial_state(self, batch: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
        zeros = torch.zeros(batch, self.lstm_size, device=self.head.weight.device)
        return zeros, zeros.clone()

    def _encode(self, obs: torch.Tensor) -> torch.Tensor:
        return self.encoder(scaled_pixels(obs) if self.encoder_kind == "nature_cnn" else obs.float())

    def sequence(self, obs: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None = None,
                 resets: torch.Tensor | None = None) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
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


NETWORKS = {"mlp": QNetwork, "nature_cnn": NatureCNN, "data_efficient_cnn": DataEfficientCNN, "minatar_cnn": MinAtarCNN,
            "recurrent": RecurrentQNetwork}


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
    """Rebuilds a network from its ``config`` (as stored in model files and checkpoints) on ``device``."""
    kind = config.get("kind")
    if kind not in NETWORKS:
        raise ValueError(f"unknown network kind {kind!r} (known: {', '.join(NETWORKS)}); "
                         "the file was written by another version of dqn")
    args = {k: v for k, v in config.items() if k != "kind"}
    if kind in (*PIXEL_CNNS, "recurrent"):
        return NETWORKS[kind](**args, device=device)
    return NETWORKS[kind](**args).to(device)
