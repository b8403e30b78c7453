"""TD math against hand-computed numbers, and the networks' shapes and scaling."""

from __future__ import annotations

import pytest
import torch

from dqn_core.networks import DuelingHead, NatureCNN, QNetwork, build_q_network, describe
from dqn_core.schedules import linear_schedule
from dqn_core.td import double_td_target, dqn_loss, td_target

REWARD = torch.tensor([1.0, 0.0, -1.0])
# Transition 0 continues, 1 is terminated, 2 is truncated by a time limit (still bootstraps):
# the discounts a 1-step batch carries with gamma = 0.5.
TERMINATED = torch.tensor([0.0, 1.0, 0.0])
DISCOUNTS = 0.5 * (1.0 - TERMINATED)
NEXT_Q_TARGET = torch.tensor([[2.0, 5.0], [3.0, 1.0], [4.0, -2.0]])
NEXT_Q_ONLINE = torch.tensor([[9.0, 1.0], [0.0, 1.0], [1.0, 0.0]])


def test_td_target_by_hand():
    y = td_target(REWARD, DISCOUNTS, NEXT_Q_TARGET)
    # 1 + 0.5 * 5 = 3.5 ; 0 (terminated) ; -1 + 0.5 * 4 = 1.0 (truncated still bootstraps)
    assert y.tolist() == [3.5, 0.0, 1.0]
    # a 3-step return R = 1 + 0.9 * 0 + 0.81 * 2 = 2.62 bootstraps with gamma^3 = 0.729
    y = td_target(torch.tensor([2.62]), torch.tensor([0.729]), torch.tensor([[1.0, 3.0]]))
    assert y.item() == pytest.approx(2.62 + 0.729 * 3.0)


def test_double_target_differs_from_dqn_target():
    y = double_td_target(REWARD, DISCOUNTS, NEXT_Q_ONLINE, NEXT_Q_TARGET)
    # online argmax of row 0 is action 0, valued 2.0 by the target net: 1 + 0.5 * 2 = 2.0
    assert y.tolist() == [2.0, 0.0, 1.0]
    assert y[0] != td_target(REWARD, DISCOUNTS, NEXT_Q_TARGET)[0]


def test_losses_by_hand_and_no_gradient_into_target():
    q_sa = torch.tensor([1.0, 0.0, 2.0], requires_grad=True)
    target = torch.tensor([3.0, 0.5, 2.0], requires_grad=True)
    mse = dqn_loss(q_sa, target, "mse")
    huber = dqn_loss(q_sa, target, "huber")
    assert mse.item() == pytest.approx((4.0 + 0.25 + 0.0) / 3)
    # errors 2 (linear part: 2 - 0.5) and 0.5 (quadratic part: 0.5 * 0.25)
    assert huber.item() == pytest.approx((1.5 + 0.125 + 0.0) / 3)
    mse.backward()
    assert target.grad is None and q_sa.grad is not None
    with pytest.raises(ValueError, match="mse"):
        dqn_loss(q_sa, target, "l1")
    # importance-sampling weights scale each transition's loss before the mean
    weights = torch.tensor([0.5, 1.0, 0.25])
    assert dqn_loss(q_sa, target, "mse", weights).item() == pytest.approx((0.5 * 4.0 + 0.25 + 0.0) / 3)
    assert dqn_loss(q_sa, target, "huber", torch.ones(3)).item() == pytest.approx(huber.item())


def test_targets_carry_no_graph():
    next_q = torch.randn(4, 3, requires_grad=True)
    assert not td_target(torch.zeros(4), torch.full((4,), 0.9), next_q).requires_grad
    assert not double_td_target(torch.zeros(4), torch.full((4,), 0.9), next_q, next_q).requires_grad


def test_mlp_shapes():
    net = QNetwork(4, 2)
    assert net(torch.zeros(7, 4)).shape == (7, 2)
    assert QNetwork(6, 3, hidden=(16,), dueling=True)(torch.zeros(2, 6)).shape == (2, 3)


def test_nature_cnn_shapes_and_scaling():
    torch.manual_seed(0)
    net = NatureCNN(6)
    frames = torch.randint(0, 256, (3, 4, 84, 84), dtype=torch.uint8)
    q = net(frames)
    assert q.shape == (3, 6)
    # uint8 in, the network divides by 255 itself: same as feeding the scaled floats to the layers
    by_hand = net.head(net.torso(frames.float() / 255.0))
    assert torch.allclose(q, by_hand)
    assert not torch.allclose(q, net.head(net.torso(frames.float())))
    assert NatureCNN(4, dueling=True)(frames).shape == (3, 4)


def test_dueling_advantages_have_zero_mean_and_value_is_identifiable():
    torch.manual_seed(0)
    head = DuelingHead(5, 4)
    features = torch.randn(8, 5)
    q = head(features)
    value = head.value(features)
    advantage = q - value
    assert torch.allclose(advantage.mean(dim=1), torch.zeros(8), atol=1e-6)
    assert torch.allclose(q.mean(dim=1, keepdim=True), value, atol=1e-6)
    # Q = V + A - mean(A), computed by hand
    a = head.advantage(features)
    assert torch.allclose(q, value + a - a.mean(dim=1, keepdim=True))


def test_linear_schedule():
    assert linear_schedule(1.0, 0.05, 100, 0) == 1.0
    assert linear_schedule(1.0, 0.05, 100, 50) == pytest.approx(0.525)
    assert linear_schedule(1.0, 0.05, 100, 100) == pytest.approx(0.05)
    assert linear_schedule(1.0, 0.05, 100, 10_000) == 0.05
    assert linear_schedule(1.0, 0.05, 0, 0) == 0.05


def test_nature_cnn_is_channels_last_and_computes_the_same_as_nchw():
    torch.manual_seed(0)
    net = NatureCNN(n_actions=6)
    convs = [m for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    assert all(c.weight.is_contiguous(memory_format=torch.channels_last) for c in convs)
    nchw = NatureCNN(n_actions=6)
    nchw.load_state_dict(net.state_dict())
    for c in nchw.modules():
        if isinstance(c, torch.nn.Conv2d):
            c.weight.data = c.weight.data.contiguous()
    obs = torch.randint(0, 256, (5, 4, 84, 84), dtype=torch.uint8)
    with torch.no_grad():
        torch.testing.assert_close(net(obs), nchw(obs), rtol=1e-5, atol=1e-5)


def test_channels_last_only_on_the_cpu():
    # "meta" stands in for any other device: torch's default (contiguous) layout is kept there
    net = NatureCNN(n_actions=6, device="meta")
    conv = next(m for m in net.modules() if isinstance(m, torch.nn.Conv2d))
    assert conv.weight.device.type == "meta" and conv.weight.is_contiguous()
    assert not conv.weight.is_contiguous(memory_format=torch.channels_last)


def test_network_configs_name_their_kind_and_rebuild():
    for net in (QNetwork(4, 2, hidden=(8,)), NatureCNN(n_actions=3, in_channels=2, dueling=True)):
        again = build_q_network(net.config)
        assert type(again) is type(net) and again.config == net.config
    assert QNetwork(4, 2).config["kind"] == "mlp" and NatureCNN(3).config["kind"] == "nature_cnn"
    assert describe(NatureCNN(6, dueling=True).config) == "a dueling NatureCNN with 4 input frames and 6 actions"
    with pytest.raises(ValueError, match="unknown network kind None"):
        build_q_network({"obs_dim": 4, "n_actions": 2})  # a config without a kind is not guessed at
