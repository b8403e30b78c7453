"""The training-time instruments (dqn_core.monitors) against hand-computed cases, and the harness's hook."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from torch import nn

from dqn_core import experiment as experiment_module
from dqn_core.experiment import Experiment
from dqn_core.monitors import AdamEpsilonBound, DeadUnits, FirstLayer, PriorityWeights, build, layer_labels, short_step
from dqn_core.networks import DataEfficientCNN, MinAtarCNN, NatureCNN, QNetwork, RainbowMLP, RainbowNatureCNN
from dqn_core.replay.buffers import ReplayBuffer
from dqn_core.replay.prioritized import PrioritizedReplayBuffer
from dqn_core.run import RunLogger
from tests.helpers import run_in_process

# -- Adam's epsilon ---------------------------------------------------------------------------------------------------

class TorsoHead(nn.Module):
    def __init__(self):
        super().__init__()
        self.torso = nn.Linear(1, 4, bias=False)  # a (4, 1) weight: 4 elements
        self.head = nn.Linear(1, 2, bias=False)  # 2 elements
        self.unused = nn.Linear(1, 3, bias=False)  # never gets a gradient: no Adam state, not counted


@pytest.mark.parametrize("fused", [False, True])
def test_adam_epsilon_bound_against_a_hand_computed_case(fused):
    """betas (0.9, 0.99), eps 1e-3, two steps. The second moment after them is
    v = 0.99 * 0.01 * g1^2 + 0.01 * g2^2 and its bias correction 1 - 0.99^2 = 0.0199, so
    sqrt(v_hat) = sqrt((0.0099 g1^2 + 0.01 g2^2) / 0.0199):

    torso g1 = (2e-3, 1e-4, 0, 5e-4), g2 = (2e-3, 1e-4, 1e-2, 1e-3):
        sqrt(v_hat) = 2e-3, 1e-4, 7.09e-3, 7.92e-4  ->  bound: 1e-4 and 7.92e-4, 2 of 4
    head  g1 = (1e-5, 3e-3), g2 = (1e-5, 0):
        sqrt(v_hat) = 1e-5, 2.12e-3  ->  bound: 1 of 2
    all: 3 of 6 (the unused layer has no state)."""
    net = TorsoHead()
    optimizer = torch.optim.Adam([p for n, p in net.named_parameters() if not n.startswith("unused")],
                                 lr=1e-3, betas=(0.9, 0.99), eps=1e-3, fused=fused)
    optimizer.add_param_group({"params": net.unused.parameters()})
    grads = [((2e-3, 1e-4, 0.0, 5e-4), (1e-5, 3e-3)), ((2e-3, 1e-4, 1e-2, 1e-3), (1e-5, 0.0))]
    for torso_grad, head_grad in grads:
        net.torso.weight.grad = torch.tensor(torso_grad).reshape(4, 1)
        net.head.weight.grad = torch.tensor(head_grad).reshape(2, 1)
        optimizer.step()
    monitor = AdamEpsilonBound(optimizer, net)
    values = monitor.read(2)
    assert values == pytest.approx({"adam/eps_bound": 3 / 6, "adam/eps_bound_torso": 2 / 4,
                                    "adam/eps_bound_head": 1 / 2})
    assert monitor.summary() == "adam eps-bound 50 % (torso 50 %, head 50 %)"
    # the same state, read from the formula Adam itself uses: sqrt(v / (1 - beta2^t)) < eps
    v = optimizer.state[net.torso.weight]["exp_avg_sq"].flatten()
    assert (v.sqrt() / math.sqrt(1 - 0.99**2) < 1e-3).tolist() == [False, True, False, True]

    optimizer.state[net.head.weight]["exp_avg_sq"][0, 0] = float("nan")
    values = monitor.read(3)
    assert math.isnan(values["adam/eps_bound"]) and math.isnan(values["adam/eps_bound_head"])
    assert values["adam/eps_bound_torso"] == 0.5


def test_adam_epsilon_bound_reads_nothing_before_the_first_step():
    net = TorsoHead()
    assert AdamEpsilonBound(torch.optim.Adam(net.parameters()), net).read(0) == {}
    with pytest.raises(TypeError, match="RMSprop"):
        AdamEpsilonBound(torch.optim.RMSprop(net.parameters()))


# -- prioritized replay -----------------------------------------------------------------------------------------------

def priority_buffer(errors, alpha=0.5, weights="batch-max"):
    buffer = PrioritizedReplayBuffer(16, (1,), alpha=alpha, eps=1e-6, weights=weights, seed=3)
    for i in range(len(errors)):
        buffer.add(np.array([i]), np.array([i + 1]), 0, 0.0, False, False)
    buffer.update_priorities(np.arange(len(errors)), np.array(errors))
    return buffer


def test_priority_weights_against_set_priorities():
    """|TD errors| 1, 4, 9, 16 with alpha 0.5: p = 1, 2, 3, 4 (+ a 1e-6 epsilon): p_min / mean(p) = 1 / 2.5."""
    buffer = priority_buffer([1.0, -4.0, 9.0, 16.0])
    monitor = PriorityWeights(buffer)
    assert monitor.read(0) == {"per/p_min_over_mean": pytest.approx(0.4, rel=1e-5)}  # no batch sampled yet
    batch = buffer.sample(4, beta=1.0)
    # the mean of the weights the batch carried: (p_min / p_i)^beta, i.e. 1, 1/2, 1/3 or 1/4 each
    values = monitor.read(1)
    assert values["per/mean_weight"] == pytest.approx(float(batch.weights.mean()))
    expected = np.mean(1.0 / np.array([1.0, 2.0, 3.0, 4.0])[batch.indices])
    assert values["per/mean_weight"] == pytest.approx(expected, rel=1e-5)
    assert monitor.summary() == f"IS weight {values['per/mean_weight']:.3g}, p_min/mean 0.4"


def test_mean_weight_at_beta_1_averages_to_p_min_over_mean():
    """With beta 1 and the buffer's p_min, the expected weight of a draw is sum_i P(i) p_min / p_i = N p_min / sum p:
    the ratio. Divided by the batch's largest weight instead, every batch's mean is above it."""
    errors = np.random.default_rng(5).exponential(size=12)
    buffer = priority_buffer(errors, alpha=0.6, weights="buffer-min")
    monitor = PriorityWeights(buffer)
    means = []
    for _ in range(400):
        buffer.sample(8, beta=1.0)
        means.append(monitor.read(0)["per/mean_weight"])
    p = (errors + 1e-6) ** 0.6
    assert monitor.read(0)["per/p_min_over_mean"] == pytest.approx(p.min() / p.mean(), rel=1e-9)
    assert np.mean(means) == pytest.approx(p.min() / p.mean(), rel=0.03)
    batch_max = priority_buffer(errors, alpha=0.6)
    monitor = PriorityWeights(batch_max)
    for _ in range(50):
        batch_max.sample(8, beta=1.0)
        assert monitor.read(0)["per/mean_weight"] >= p.min() / p.mean()


# -- dead units -------------------------------------------------------------------------------------------------------

class TwoLayers(nn.Module):
    """fc1: 3 units, the third dead on purpose (weights 0, bias -1); fc2: 2 units, both dead (bias -100)."""

    def __init__(self):
        super().__init__()
        self.torso = nn.Sequential(nn.Linear(2, 3), nn.ReLU(), nn.Linear(3, 2), nn.ReLU())
        self.head = nn.Linear(2, 1)
        with torch.no_grad():
            self.torso[0].weight.copy_(torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]))
            self.torso[0].bias.copy_(torch.tensor([0.0, 0.0, -1.0]))
            self.torso[2].bias.fill_(-100.0)

    def forward(self, obs):
        return self.head(self.torso(obs.float()))


def vector_buffer(n=20):
    buffer = ReplayBuffer(32, (2,), seed=11)
    rng = np.random.default_rng(0)
    for _ in range(n):  # positive inputs: fc1's first two units fire on every state
        buffer.add(rng.uniform(0.5, 1.0, 2), rng.uniform(0.5, 1.0, 2), 0, 0.0, False, False)
    return buffer


def test_dead_units_against_a_network_dead_on_purpose():
    net, buffer = TwoLayers(), vector_buffer()
    buffer_rng = buffer.rng.bit_generator.state
    monitor = DeadUnits(net, buffer, probe_size=8, threshold=0.9)
    assert monitor.read(180_000) == pytest.approx({"dead_units/fc1": 1 / 3, "dead_units/fc2": 1.0})
    assert monitor.summary() == "fc2: 100 % dead since step 180k"
    assert monitor.probe.shape == (8, 2)
    monitor.read(190_000)
    assert monitor.summary() == "fc2: 100 % dead since step 180k"  # since the first reading of the stretch
    with torch.no_grad():
        net.torso[2].bias.fill_(1.0)  # fc2 fires again
    assert monitor.read(200_000)["dead_units/fc2"] == 0.0 and monitor.summary() == ""
    # reading changed nothing the run uses: the buffer's random stream, the network's mode
    assert buffer.rng.bit_generator.state == buffer_rng and net.training
    net.eval()
    monitor.read(210_000)
    assert not net.training


def test_dead_units_names_the_layers_of_every_plain_and_rainbow_network():
    networks = [QNetwork(4, 2), QNetwork(4, 2, dueling=True), NatureCNN(6), NatureCNN(6, dueling=True),
                DataEfficientCNN(6), MinAtarCNN(6, 4), RainbowMLP(4, 2), RainbowNatureCNN(6)]
    for net in networks:
        labels = layer_labels(net)
        relus = [n for n, m in net.named_modules() if isinstance(m, nn.ReLU)]
        assert sorted(labels) == sorted(relus) and len(set(labels.values())) == len(relus), (net, labels)
    assert list(layer_labels(NatureCNN(6)).values())[:3] == ["conv1", "conv2", "conv3"]
    assert list(layer_labels(QNetwork(4, 2)).values()) == ["fc1", "fc2"]
    assert [short_step(s) for s in (950, 1_000, 180_000, 1_250_000)] == ["950", "1k", "180k", "1.25M"]


# -- the first layer --------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("fused", [False, True])
def test_first_layer_against_a_hand_computed_case(fused):
    """First layer weight [[1, 2], [3, -4]], bias [0.5, -0.5]: mean 0.5, unit sums 3 and -1, bias mean 0. Its
    gradient [[1, 1], [1, -1]] (the rest of the network none): norm 2, mean 0.5 over an RMS of 1. After one Adam
    step, m_hat = g and v_hat = g^2, so the next step's direction is -g / (|g| + eps) = [[-1, -1], [-1, 1]]:
    mean -0.5, agreement |sum| / sum |.| = 2 / 4; the step itself moved each weight by -lr sign(g), lr 0.1."""
    net = nn.Sequential(nn.Linear(2, 2), nn.ReLU(), nn.Linear(2, 1))
    with torch.no_grad():
        net[0].weight.copy_(torch.tensor([[1.0, 2.0], [3.0, -4.0]]))
        net[0].bias.copy_(torch.tensor([0.5, -0.5]))
    optimizer = torch.optim.Adam(net.parameters(), lr=0.1, eps=1e-8, fused=fused)
    monitor = build("first_layer", {"q_network": net, "optimizer": optimizer})
    assert monitor.layer is net[0]
    assert monitor.read(0) == pytest.approx({"first_layer/weight_mean": 0.5, "first_layer/unit_sum_min": -1.0,
                                             "first_layer/unit_sum_max": 3.0, "first_layer/bias_mean": 0.0})
    (net[0].weight * torch.tensor([[1.0, 1.0], [1.0, -1.0]])).sum().backward()
    optimizer.step()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    values = monitor.read(1)
    assert values == pytest.approx({"first_layer/weight_mean": 0.45, "first_layer/unit_sum_min": -1.0,
                                    "first_layer/unit_sum_max": 2.8, "first_layer/bias_mean": 0.0,
                                    "first_layer/adam_direction": -0.5, "first_layer/adam_agreement": 0.5,
                                    "grad/norm": 2.0, "first_layer/grad_mean_over_rms": 0.5}, rel=1e-6)
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())  # reading changed nothing
    assert monitor.summary() == ""


def test_first_layer_is_the_first_convolution_of_every_pixel_network():
    for net in (NatureCNN(6), DataEfficientCNN(6), MinAtarCNN(6, 4), RainbowNatureCNN(6)):
        assert isinstance(FirstLayer(net).layer, nn.Conv2d) and FirstLayer(net).layer_name.startswith("torso")
    assert FirstLayer(QNetwork(4, 2)).layer.in_features == 4
    assert FirstLayer(NatureCNN(6)).read(0).keys() == {"first_layer/weight_mean", "first_layer/unit_sum_min",
                                                       "first_layer/unit_sum_max", "first_layer/bias_mean"}
    with pytest.raises(TypeError, match="has none"):
        FirstLayer(nn.Sequential(nn.ReLU()))


# -- the harness's hook -----------------------------------------------------------------------------------------------

def hooked_experiment(tmp_path, net, buffer):
    args = SimpleNamespace(eval_freq=0, checkpoint_freq=0, learning_starts=100, total_timesteps=10_000)
    experiment = Experiment(args, "test", {"q_network": net, "buffer": buffer, "env": None}, None, torch.device("cpu"))
    experiment.monitor("dead_units")
    experiment.log = RunLogger(tmp_path, args.total_timesteps)
    experiment.log.every_s = 0.0  # a progress line at every step
    experiment.learning_since = (0, 0.0)
    return experiment


def test_a_nan_in_a_layer_output_is_one_line_and_the_run_goes_on(tmp_path, capsys):
    net, buffer = TwoLayers(), vector_buffer()
    experiment = hooked_experiment(tmp_path, net, buffer)
    experiment.after_step(1000, None, 0.1)
    with torch.no_grad():
        net.torso[2].weight[0, 0] = float("nan")  # fc2's first unit: NaN on every state
    experiment.after_step(2000, None, 0.1)
    experiment.after_step(3000, None, 0.1)  # still NaN: not said again
    out = capsys.readouterr().out
    said = [line for line in out.splitlines() if "NaN" in line]
    assert said == ["step 2000: dead_units/fc2 = nan: the layer's output on the probe batch holds NaN or inf; "
                    "logged as read, the run goes on"], out
    assert out.splitlines()[0].endswith("| fc2: 100 % dead since step 1k")  # the progress line names the layer
    experiment.log.close()
    events = EventAccumulator(str(tmp_path / "tb"))
    events.Reload()
    assert [(e.step, e.value) for e in events.Scalars("dead_units/fc1")] == [(s, pytest.approx(1 / 3))
                                                                           for s in (1000, 2000, 3000)]
    fc2 = [e.value for e in events.Scalars("dead_units/fc2")]
    assert fc2[0] == 1.0 and all(math.isnan(v) for v in fc2[1:])


def test_monitors_wait_for_the_first_update(tmp_path, capsys):
    experiment = hooked_experiment(tmp_path, TwoLayers(), vector_buffer())
    experiment.learning_since = None
    experiment.after_step(1000, None, 0.1)
    experiment.log.close()
    assert "dead" not in capsys.readouterr().out
    assert "dead_units/fc1" not in EventAccumulator(str(tmp_path / "tb")).Reload().Tags()["scalars"]


def test_a_run_that_ends_before_learning_says_once_that_nothing_was_measured(tmp_path, capsys):
    """A resume without the buffer refills it first: one that ends before that makes no update."""
    common = ["--learning-starts", "200", "--buffer-size", "500", "--batch-size", "32", "--eval-episodes", "1",
              "--eval-freq", "0", "--output-dir", str(tmp_path)]
    run_in_process("algos/dqn_cartpole.py", *common, "--total-timesteps", "250", "--checkpoint-freq", "250",
                   "--run-name", "a")
    assert "nothing measured" not in capsys.readouterr().out
    run_in_process("algos/dqn_cartpole.py", *common, "--total-timesteps", "300", "--run-name", "b",
                   "--resume", str(tmp_path / "a" / "checkpoints" / "dqn_cartpole_250_steps.pt"))
    out = capsys.readouterr().out
    said = [line for line in out.splitlines() if "nothing measured" in line]
    assert said == ["monitors (dead_units, first_layer): nothing measured, this run made no update (it ended at "
                    "step 300, learning starts at step 450)"], out  # 250 + the 200 transitions it refills
    events = EventAccumulator(str(tmp_path / "b" / "tb")).Reload()
    assert not [tag for tag in events.Tags()["scalars"] if tag.startswith("dead_units/")]


def test_per_training_run_logs_the_instruments_to_tensorboard(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(experiment_module, "MONITOR_EVERY", 200)
    run_in_process("algos/per_dqn_cartpole.py", "--total-timesteps", "600", "--learning-starts", "200",
                   "--buffer-size", "500", "--batch-size", "32", "--eval-freq", "0", "--eval-episodes", "1",
                   "--output-dir", str(tmp_path), "--run-name", "r")
    events = EventAccumulator(str(tmp_path / "r" / "tb")).Reload()
    tags = events.Tags()["scalars"]
    for tag in ("adam/eps_bound", "adam/eps_bound_torso", "adam/eps_bound_head", "per/mean_weight",
                "per/p_min_over_mean", "dead_units/fc1", "dead_units/fc2"):
        assert tag in tags, tags
        values = events.Scalars(tag)
        assert [e.step for e in values] == [400, 600], tag  # the first update is at step 200
        assert all(0.0 <= e.value <= 1.0 for e in values), tag
    for tag in ("first_layer/weight_mean", "first_layer/adam_direction", "grad/norm"):
        assert [e.step for e in events.Scalars(tag)] == [400, 600], tag
