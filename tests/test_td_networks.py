"""TD math against hand-computed numbers, and the networks' shapes and scaling."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from dqn_core.checkpoint import load_checkpoint
from dqn_core.networks import (
    NETWORKS,
    NOISY_WEIGHT_ROWS,
    RAINBOW,
    DataEfficientCNN,
    DuelingHead,
    MinAtarCNN,
    NatureCNN,
    NoisyLinear,
    NoisyOutputLinear,
    OutputLinear,
    QNetwork,
    RainbowDataEfficientCNN,
    RainbowMinAtarCNN,
    RainbowMLP,
    RainbowNatureCNN,
    RecurrentQNetwork,
    build_q_network,
    describe,
    for_speed,
    scaled_pixels,
)
from dqn_core.schedules import linear_schedule
from dqn_core.td import categorical_loss, categorical_target, double_td_target, dqn_loss, td_target, window_nstep_target
from tests.helpers import ATARI_TINY, run_in_process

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


def test_scaled_pixels_are_exactly_the_out_of_place_division_and_leave_the_input_alone():
    frames = torch.arange(256, dtype=torch.uint8).repeat(2, 4, 1)
    assert torch.equal(scaled_pixels(frames), frames.float() / 255.0)  # bit for bit, every byte value
    floats = frames.float()
    kept = floats.clone()
    scaled_pixels(floats)  # already float32: a copy is divided, never the caller's tensor
    assert torch.equal(floats, kept)


def test_channels_last_scaling_gives_the_nchw_network_exactly():
    generator = torch.Generator().manual_seed(0)
    for channels in (1, 2, 3, 4, 8, 12):  # packed into one integer per pixel for 2, 4 and 8; copied otherwise
        frames = torch.randint(0, 256, (5, channels, 84, 84), dtype=torch.uint8, generator=generator)
        for batch in (frames, frames[:, :, ::2]):  # contiguous, and a strided view
            nhwc = scaled_pixels(batch, channels_last=True)
            assert nhwc.is_contiguous(memory_format=torch.channels_last), channels
            assert torch.equal(nhwc, batch.float() / 255.0), channels
    frames = torch.randint(0, 256, (5, 4, 84, 84), dtype=torch.uint8, generator=generator)
    torch.manual_seed(0)
    net = for_speed(NatureCNN(6))
    assert net.torso[0].weight.is_contiguous(memory_format=torch.channels_last)  # the CPU layout

    def q_and_grads(q: torch.Tensor) -> list[torch.Tensor]:
        net.zero_grad()
        q.square().sum().backward()
        return [q.detach()] + [p.grad.clone() for p in net.parameters()]

    assert net.channels_last  # so the network scales its uint8 input into NHWC itself
    fast = q_and_grads(net(frames))
    plain = q_and_grads(net.head(net.torso(frames.float() / 255.0)))  # an NCHW batch, which the conv reorders
    assert all(torch.equal(a, b) for a, b in zip(fast, plain, strict=True))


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


def test_channels_last_only_on_the_cpu():
    net = for_speed(NatureCNN(n_actions=6))
    assert all(c.weight.is_contiguous(memory_format=torch.channels_last) for c in net.torso if hasattr(c, "weight"))
    assert not any(p.is_contiguous(memory_format=torch.channels_last) and not p.is_contiguous()
                   for p in NatureCNN(6).parameters())  # the class alone keeps torch's layout
    # "meta" stands in for any other device: torch's default (contiguous) layout is kept there
    net = for_speed(NatureCNN(n_actions=6), "meta")
    conv = next(m for m in net.modules() if isinstance(m, torch.nn.Conv2d))
    assert conv.weight.device.type == "meta" and conv.weight.is_contiguous()
    assert not conv.weight.is_contiguous(memory_format=torch.channels_last)


def test_network_configs_name_their_kind_and_rebuild():
    for net in (QNetwork(4, 2, hidden=(8,)), NatureCNN(n_actions=3, in_channels=2, dueling=True),
                MinAtarCNN(6, 4), MinAtarCNN(3, 7, hidden=0, frame_size=(10, 12)), DataEfficientCNN(5, dueling=True)):
        again = build_q_network(net.config)
        assert type(again) is type(net) and again.config == net.config
    assert QNetwork(4, 2).config["kind"] == "mlp" and NatureCNN(3).config["kind"] == "nature_cnn"
    assert describe(NatureCNN(6, dueling=True).config) == "a dueling NatureCNN with 4 input frames and 6 actions"
    with pytest.raises(ValueError, match="unknown network kind None"):
        build_q_network({"obs_dim": 4, "n_actions": 2})  # a config without a kind is not guessed at


def test_the_data_efficient_network_is_the_papers_layers_on_the_nature_path():
    net = for_speed(RainbowDataEfficientCNN(6, noisy=True, sigma0=0.1, atoms=51))
    convs = [m for m in net.torso if isinstance(m, torch.nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size, c.stride) for c in convs] == [(32, (5, 5), (5, 5)), (64, (5, 5), (5, 5))]
    assert net.head.value[0].in_features == 576 and net.head.value[0].out_features == 256  # 84 -> 16 -> 3: 64 * 3 * 3
    frames = torch.randint(0, 256, (2, 4, 84, 84), dtype=torch.uint8)
    assert net(frames).shape == (2, 6) and convs[0].weight.is_contiguous(memory_format=torch.channels_last)
    assert describe(net.config).endswith("DataEfficientCNN with 4 input frames and 6 actions")
    with pytest.raises(ValueError, match="needs frames of at least 25x25 pixels; got 20x20"):
        DataEfficientCNN(6, frame_size=(20, 20))
    with pytest.raises(ValueError, match="the Nature CNN needs frames of at least 36x36 pixels; got 30x30"):
        NatureCNN(6, frame_size=(30, 30))
    # the Nature network keeps its parameter names: its model files load as before
    assert [k for k in NatureCNN(6).state_dict() if k.startswith("torso")] == [
        "torso.0.weight", "torso.0.bias", "torso.2.weight", "torso.2.bias", "torso.4.weight", "torso.4.bias"]


def test_minatar_cnn_is_the_papers_layers_and_reads_stacked_frames_as_channels():
    torch.manual_seed(0)
    net = MinAtarCNN(6, in_channels=8)  # two stacked frames of 4 channels
    conv, linear = net.torso[0], net.head[0]
    assert (conv.out_channels, conv.kernel_size, conv.stride, conv.padding) == (16, (3, 3), (1, 1), (0, 0))
    assert (linear.in_features, linear.out_features, net.head[2].out_features) == (16 * 8 * 8, 128, 6)
    cells = torch.randint(0, 2, (3, 2, 4, 10, 10), dtype=torch.uint8)
    by_hand = net.head(torch.relu(F.conv2d(cells.view(3, 8, 10, 10).float(), conv.weight, conv.bias)).flatten(1))
    torch.testing.assert_close(net(cells), by_hand)  # 0/1 cells are not scaled like pixels
    assert MinAtarCNN(6, 4, hidden=0).head.in_features == 1024  # Dopamine's form: conv features into the output


# -- C51 and noisy layers ---------------------------------------------------------------------------------------------

SUPPORT = torch.tensor([0.0, 1.0, 2.0])


def test_categorical_target_by_hand():
    next_probs = torch.tensor([[0.2, 0.5, 0.3], [0.2, 0.5, 0.3], [0.2, 0.5, 0.3]])
    # row 0: atoms move to 0.5 + 0.5 * [0, 1, 2] = [0.5, 1.0, 1.5]: 0.2 splits 0.1 / 0.1 between atoms 0 and 1,
    #        0.5 lands on atom 1, 0.3 splits 0.15 / 0.15 between atoms 1 and 2
    # row 1: R = 2, discount 0.5: [2, 2.5, 3] clipped to 2: everything on the last atom
    # row 2: a termination (discount 0): every atom moves to R = 0.25: 0.75 to atom 0, 0.25 to atom 1
    target = categorical_target(torch.tensor([0.5, 2.0, 0.25]), torch.tensor([0.5, 0.5, 0.0]), next_probs, SUPPORT)
    torch.testing.assert_close(target, torch.tensor([[0.1, 0.75, 0.15], [0.0, 0.0, 1.0], [0.75, 0.25, 0.0]]))
    # nothing clipped in row 0: its mean is the scalar TD target 0.5 + 0.5 * E[z] = 0.5 + 0.5 * 1.1 = 1.05
    assert (target[0] * SUPPORT).sum().item() == pytest.approx(1.05)


def naive_projection(rewards, discounts, next_probs, support):
    v_min, v_max = support[0].item(), support[-1].item()
    delta = (v_max - v_min) / (len(support) - 1)
    target = torch.zeros_like(next_probs)
    for i in range(len(rewards)):
        for j, z in enumerate(support.tolist()):
            moved = min(max(rewards[i].item() + discounts[i].item() * z, v_min), v_max)
            position = (moved - v_min) / delta
            low, high = math.floor(position), math.ceil(position)
            if low == high:
                target[i, low] += next_probs[i, j]
            else:
                target[i, low] += next_probs[i, j] * (high - position)
                target[i, high] += next_probs[i, j] * (position - low)
    return target


@pytest.mark.parametrize("atoms", [2, 5, 51])
def test_categorical_target_matches_a_naive_loop_and_keeps_the_mean(atoms):
    gen = torch.Generator().manual_seed(atoms)
    support = torch.linspace(-10, 10, atoms)
    next_probs = torch.softmax(torch.randn(64, atoms, generator=gen), dim=1)
    rewards = torch.randn(64, generator=gen) * 3
    discounts = torch.rand(64, generator=gen) * (torch.rand(64, generator=gen) > 0.2)  # some terminations
    target = categorical_target(rewards, discounts, next_probs, support)
    torch.testing.assert_close(target, naive_projection(rewards, discounts, next_probs, support), atol=1e-5, rtol=0)
    torch.testing.assert_close(target.sum(1), torch.ones(64))
    unclipped = ((rewards[:, None] + discounts[:, None] * support).abs() <= 10).all(dim=1)
    scalar = rewards + discounts * (next_probs * support).sum(1)
    torch.testing.assert_close((target * support).sum(1)[unclipped], scalar[unclipped], atol=1e-4, rtol=0)


@st.composite
def supports(draw):
    """A support the flags allow (``--v-min`` < ``--v-max`` in [-1e6, 1e6], 2 to 1001 atoms): asymmetric, narrow or
    wide, with the values typed on a command line (a few decimals) as often as arbitrary floats."""
    atoms = draw(st.sampled_from([2, 3, 11, 51, 101, 1001]) | st.integers(2, 1001))
    scale = draw(st.sampled_from([1e-2, 1.0, 10.0, 100.0, 1e4, 1e6]))
    a = draw(st.floats(-scale, scale, allow_nan=False).map(lambda x: round(x, 1) if scale >= 1 else x))
    b = draw(st.floats(-scale, scale, allow_nan=False).map(lambda x: round(x, 1) if scale >= 1 else x))
    v_min, v_max = min(a, b), max(a, b)
    assume(v_max - v_min > 1e-3 * max(1.0, abs(v_min), abs(v_max)))
    return torch.linspace(v_min, v_max, atoms)


@settings(max_examples=300, deadline=None)
@given(support=supports(), seed=st.integers(0, 2**31 - 1))
def test_categorical_target_stays_on_any_support_the_flags_allow(support, seed):
    """No index past the last atom (float rounding once put the top atom at atoms - 1 + eps), each target sums to
    1, and where nothing is clipped its mean is the scalar TD target."""
    gen = torch.Generator().manual_seed(seed)
    atoms, v_min, v_max = support.numel(), support[0].item(), support[-1].item()
    width = v_max - v_min
    next_probs = torch.softmax(3 * torch.randn(32, atoms, generator=gen), dim=1)
    next_probs[0] = 0
    next_probs[0, -1] = 1  # all on the top atom: the case that indexed past the end
    discounts = torch.rand(32, generator=gen) * (torch.rand(32, generator=gen) > 0.2)
    discounts[:4] = torch.tensor([1.0, 1.0, 0.99, 0.0])
    rewards = v_min + width * (torch.rand(32, generator=gen) * 1.4 - 0.2)  # some clipped at either end
    rewards[1] = 0.0  # discount 1 and reward 0: the support maps onto itself
    target = categorical_target(rewards, discounts, next_probs, support)
    assert target.shape == (32, atoms) and (target >= 0).all()
    torch.testing.assert_close(target.sum(1), torch.ones(32), atol=1e-5, rtol=0)
    moved = rewards.double()[:, None] + discounts.double()[:, None] * support.double()
    unclipped = ((moved >= v_min) & (moved <= v_max)).all(dim=1)
    scalar = rewards.double() + discounts.double() * (next_probs.double() * support.double()).sum(1)
    mean = (target.double() * support.double()).sum(1)
    scale = max(abs(v_min), abs(v_max))
    torch.testing.assert_close(mean[unclipped], scalar[unclipped], atol=1e-4 * scale + 1e-5, rtol=0)


def test_categorical_target_on_the_support_that_indexed_past_its_end():
    support = torch.linspace(-28.8, 1.0, 51)
    next_probs = torch.zeros(1, 51)
    next_probs[0, -1] = 1.0
    target = categorical_target(torch.tensor([0.0]), torch.tensor([1.0]), next_probs, support)
    assert target[0, -1].item() == pytest.approx(1.0, abs=1e-5)


def test_a_one_atom_distribution_gives_the_scalar_td_target():
    """With all the next state's probability on one atom z, and R + discount * z on an atom, the target is a
    one-atom distribution at exactly the scalar TD target."""
    support = torch.linspace(-10, 10, 21)  # atoms 1 apart
    next_probs = torch.zeros(2, 21)
    next_probs[0, 15], next_probs[1, 3] = 1.0, 1.0  # z = 5 and z = -7
    rewards, discounts = torch.tensor([1.0, -3.0]), torch.tensor([0.8, 1.0])
    target = categorical_target(rewards, discounts, next_probs, support)
    scalar = td_target(rewards, discounts, torch.tensor([[5.0], [-7.0]]))  # one action worth z
    assert scalar.tolist() == [5.0, -10.0]
    assert torch.equal(target.argmax(1), ((scalar + 10) / 1).long()) and torch.equal(target.max(1).values,
                                                                                       torch.ones(2))
    assert (target * support).sum(1).tolist() == scalar.tolist()


def test_categorical_loss_is_the_cross_entropy():
    target = torch.tensor([[0.1, 0.75, 0.15]])
    log_probs = torch.log(torch.tensor([[0.2, 0.5, 0.3]]))
    expected = -(0.1 * math.log(0.2) + 0.75 * math.log(0.5) + 0.15 * math.log(0.3))
    assert categorical_loss(log_probs, target).item() == pytest.approx(expected)


def test_noisy_linear_resamples_its_noise_and_is_noise_free_in_eval_mode():
    torch.manual_seed(0)
    layer = NoisyLinear(16, 4, sigma0=0.5)
    assert torch.all(layer.weight_sigma == 0.5 / 4) and layer.weight_mu.abs().max() <= 1 / 4
    x = torch.randn(3, 16)
    first = layer(x)
    assert torch.equal(layer(x), first)  # the noise changes only when asked to
    layer.reset_noise()
    assert not torch.allclose(layer(x), first)
    layer.eval()
    clean = layer(x)
    torch.testing.assert_close(clean, x @ layer.weight_mu.T + layer.bias_mu)
    layer.reset_noise()
    assert torch.equal(layer(x), clean)  # eval mode ignores the noise
    assert {"eps_in", "eps_out"} <= set(layer.state_dict())  # the noise is saved: exact resume


def test_distributional_noisy_networks():
    torch.manual_seed(0)
    for net, obs in ((RainbowNatureCNN(6, atoms=51), torch.randint(0, 256, (2, 4, 84, 84), dtype=torch.uint8)),
                     (RainbowMinAtarCNN(6, 4, atoms=51, v_max=100),
                      torch.randint(0, 2, (2, 1, 4, 10, 10), dtype=torch.uint8)),
                     (RainbowMLP(4, 2, atoms=11, v_min=-5, v_max=5), torch.randn(2, 4))):
        log_probs = net.log_probs(obs)
        assert log_probs.shape == (2, net.n_actions, net.atoms)
        torch.testing.assert_close(log_probs.exp().sum(-1), torch.ones(2, net.n_actions))
        torch.testing.assert_close(net(obs), (log_probs.exp() * net.support).sum(-1))  # Q = E[z]
        again = build_q_network(net.config)
        assert type(again) is type(net) and again.config == net.config and again.config["noisy"]
        assert again.config["dueling"]  # Rainbow's head is dueling; model files have always said so
        before = net(obs)
        net.reset_noise()
        assert not torch.allclose(net(obs), before)
        net.eval()
        assert torch.equal(net(obs), net(obs))


@pytest.mark.parametrize("rows", [1, NOISY_WEIGHT_ROWS - 1, NOISY_WEIGHT_ROWS, 32])  # two products / built weight
def test_noisy_linear_computes_the_factorized_noisy_weights(rows):
    """Both ways of computing the layer (two products for a few rows, the built noisy weight for a batch) give the
    naive formula's outputs and gradients."""
    torch.manual_seed(1)
    layer = NoisyLinear(8, 3)
    x = torch.randn(rows, 8, requires_grad=True)
    mu_w, sigma_w, mu_b, sigma_b = (p.detach().clone().requires_grad_() for p in
                                    (layer.weight_mu, layer.weight_sigma, layer.bias_mu, layer.bias_sigma))
    x_ref = x.detach().clone().requires_grad_()
    weight = mu_w + sigma_w * torch.outer(layer.eps_out, layer.eps_in)
    reference = x_ref @ weight.T + (mu_b + sigma_b * layer.eps_out)
    out = layer(x)
    torch.testing.assert_close(out, reference)
    out.square().sum().backward()
    reference.square().sum().backward()
    for mine, naive in zip((x, layer.weight_mu, layer.weight_sigma, layer.bias_mu, layer.bias_sigma),
                           (x_ref, mu_w, sigma_w, mu_b, sigma_b), strict=True):
        torch.testing.assert_close(mine.grad, naive.grad)


@pytest.mark.parametrize("max_norm", [1e-3, 0.5, 1e3])  # clipped hard, clipped, left alone
def test_clip_grad_norm_gives_torchs_gradients_bit_for_bit(max_norm):
    from dqn_core.run import clip_grad_norm

    torch.manual_seed(0)
    nets = [QNetwork(4, 2), QNetwork(4, 2)]
    nets[1].load_state_dict(nets[0].state_dict())
    x = torch.randn(16, 4)
    for net in nets:
        net(x).pow(2).sum().backward()
    grads_before = [p.grad.clone() for p in nets[0].parameters()]
    ours = clip_grad_norm(nets[0].parameters(), max_norm)
    theirs = torch.nn.utils.clip_grad_norm_(nets[1].parameters(), max_norm)
    assert torch.equal(ours, theirs)
    for mine, torchs, before in zip(nets[0].parameters(), nets[1].parameters(), grads_before, strict=True):
        assert torch.equal(mine.grad, torchs.grad)
        assert torch.equal(mine.grad, before) == (max_norm == 1e3)  # changed only when the norm was too large


def test_clip_grad_norm_returns_the_norm_before_and_zero_leaves_the_gradients():
    from dqn_core.run import clip_grad_norm

    a, b = torch.nn.Parameter(torch.zeros(2)), torch.nn.Parameter(torch.zeros(1))
    a.grad, b.grad = torch.tensor([30.0, 0.0]), torch.tensor([40.0])
    assert clip_grad_norm([a, b], 0.0) is None  # 0: no clipping
    assert a.grad.tolist() == [30.0, 0.0] and b.grad.tolist() == [40.0]
    assert float(clip_grad_norm([a, b], 10.0)) == 50.0  # the norm before clipping, sqrt(30^2 + 40^2) ...
    assert torch.allclose(a.grad, torch.tensor([6.0, 0.0])) and torch.allclose(b.grad, torch.tensor([8.0]))  # ... to 10


@pytest.mark.parametrize("kind", ["mlp", "mlp_dueling", "cnn", "cnn_rainbow", "recurrent"])
def test_the_last_layer_computes_in_fp32_under_bf16_autocast(kind):
    torch.manual_seed(0)
    if kind.startswith("mlp"):
        net, obs = QNetwork(4, 3, dueling=kind == "mlp_dueling"), torch.randn(8, 4) * 50
    elif kind == "recurrent":
        net, obs = RecurrentQNetwork(3, (4,)), torch.randn(8, 4) * 50
    else:
        net = RainbowNatureCNN(3, atoms=11) if kind == "cnn_rainbow" else NatureCNN(3)
        obs = torch.randint(0, 256, (8, 4, 84, 84), dtype=torch.uint8)
    assert not any(isinstance(m, (OutputLinear, NoisyOutputLinear)) for m in net.modules())  # the class: plain layers
    net = for_speed(net)
    outputs = [m for m in net.modules() if isinstance(m, (OutputLinear, NoisyOutputLinear))]
    assert len(outputs) == (2 if "dueling" in kind or kind == "cnn_rainbow" else 1)
    inputs = []
    hooks = [m.register_forward_hook(lambda m, i, o: inputs.append((i[0], o))) for m in outputs]
    with torch.no_grad():
        fp32 = net(obs)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            bf16 = net(obs)
    for h in hooks:
        h.remove()
    assert fp32.dtype == bf16.dtype == torch.float32
    for x, out in inputs[len(outputs):]:  # the autocast pass: bf16 features in, fp32 Q-values (or logits) out
        assert out.dtype == torch.float32
        if kind in ("mlp", "mlp_dueling", "cnn"):  # the layers before ran in bf16 (an LSTM cell or a noisy layer's
            assert x.dtype == torch.bfloat16     # sum with fp32 noise gives fp32)
    for m in outputs:  # without autocast: the plain layer's numbers, bit for bit
        x = torch.randn(5, m.in_features)
        plain = (torch.nn.Linear if isinstance(m, OutputLinear) else NoisyLinear).forward(m, x)
        assert torch.equal(m(x), plain)


def _cue_batch(g: torch.Generator, size: int) -> tuple[torch.Tensor, ...]:
    """A two-stage task whose return distribution follows a cue c = +-1 seen in the observation [c, stage].

    Stage 1 ends the episode: action 0 pays +1 or -1 by a coin flip, action 1 pays 0.5 * c. Stage 0 pays
    nothing and leads to stage 1 with the same cue, discount 0.5: its return is 0.5 times stage 1's best."""
    cue = torch.randint(0, 2, (size,), generator=g).float() * 2 - 1
    stage = torch.randint(0, 2, (size,), generator=g).float()
    actions = torch.randint(0, 2, (size,), generator=g)
    coin = torch.randint(0, 2, (size,), generator=g).float() * 2 - 1
    final = torch.where(actions == 0, coin, 0.5 * cue)
    rewards = torch.where(stage == 1, final, torch.zeros(size))
    discounts = torch.where(stage == 1, torch.zeros(size), torch.full((size,), 0.5))
    obs = torch.stack([cue, stage], dim=1)
    next_obs = torch.stack([cue, torch.ones(size)], dim=1)
    return obs, actions, rewards, discounts, next_obs


@pytest.mark.slow
def test_the_c51_update_learns_a_return_distribution_that_follows_a_cue():
    """The distributional update as rainbow_atari.py composes it (double action choice, the target network's
    distribution projected, the cross-entropy) learns each state's distribution, not only its mean: the
    coin flip's two spikes, the cue's one spike, and stage 0's shrunk copy of stage 1's best action."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    net = RainbowMLP(2, 2, hidden=(32,), atoms=21, v_min=-2.0, v_max=2.0, noisy=False)  # atoms 0.2 apart
    target_net = RainbowMLP(2, 2, hidden=(32,), atoms=21, v_min=-2.0, v_max=2.0, noisy=False)
    target_net.load_state_dict(net.state_dict())
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-2)
    batch = torch.arange(64)
    for update in range(600):
        obs, actions, rewards, discounts, next_obs = _cue_batch(g, 64)
        with torch.no_grad():
            next_action = net(next_obs).argmax(dim=1)
            next_probs = target_net.log_probs(next_obs)[batch, next_action].exp()
            target = categorical_target(rewards, discounts, next_probs, net.support)
        loss = categorical_loss(net.log_probs(obs)[batch, actions], target).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if update % 50 == 0:
            target_net.load_state_dict(net.state_dict())
    probe = torch.tensor([[1.0, 1.0], [-1.0, 1.0], [1.0, 0.0], [-1.0, 0.0]])
    with torch.no_grad():
        probs, q = net.log_probs(probe).exp(), net(probe)

    def mass(p: torch.Tensor, at: float) -> float:  # the probability of the atoms within 0.2 of `at`
        return float(p[(net.support - at).abs() < 0.21].sum())

    for row in (0, 1):  # the coin flip: two spikes, at -1 and +1, whatever the cue (each batch's flips vary)
        assert mass(probs[row, 0], 1.0) > 0.3 and mass(probs[row, 0], -1.0) > 0.3
        assert mass(probs[row, 0], 1.0) + mass(probs[row, 0], -1.0) > 0.95
    assert mass(probs[0, 1], 0.5) > 0.9 and mass(probs[1, 1], -0.5) > 0.9  # the cue's spike
    assert q[:2, 1].tolist() == pytest.approx([0.5, -0.5], abs=0.05)
    assert q[:2].argmax(1).tolist() == [1, 0]
    # stage 0: cue +1 leads to action 1's spike at 0.5, halved; cue -1 to the coin flip, halved
    assert mass(probs[2].mean(0), 0.25) > 0.8
    assert mass(probs[3].mean(0), 0.5) == pytest.approx(0.5, abs=0.1)
    assert mass(probs[3].mean(0), -0.5) == pytest.approx(0.5, abs=0.1)
    assert q[2:].mean(1).tolist() == pytest.approx([0.25, 0.0], abs=0.1)


@pytest.mark.slow
def test_rainbow_head_lr_scale_gives_the_fully_connected_head_its_own_rate(tmp_path):
    run_in_process("algos/rainbow_atari.py", *ATARI_TINY, "--head-lr-scale", "0.25", "--output-dir", str(tmp_path),
                   "--run-name", "r")
    optimizer = load_checkpoint(tmp_path / "r" / "checkpoints" / "rainbow_atari_240_steps.pt")["parts"]["optimizer"]
    net = RainbowNatureCNN(6)
    torso, head = len(list(net.torso.parameters())), len(list(net.head.parameters()))
    groups = optimizer["param_groups"]
    assert [g["lr"] for g in groups] == [6.25e-5, 6.25e-5 * 0.25]
    assert [g["params"] for g in groups] == [list(range(torso)), list(range(torso, torso + head))]
    assert torso + head == len(list(net.parameters())) and len(optimizer["state"]) == torso + head


@pytest.mark.parametrize("plain, rainbow, obs", [
    (lambda: QNetwork(4, 2, hidden=(8,)), lambda: RainbowMLP(4, 2, hidden=(8,)), torch.randn(3, 4)),
    (lambda: NatureCNN(6), lambda: RainbowNatureCNN(6), torch.randint(0, 256, (3, 4, 84, 84), dtype=torch.uint8)),
    (lambda: DataEfficientCNN(6), lambda: RainbowDataEfficientCNN(6),
     torch.randint(0, 256, (3, 4, 84, 84), dtype=torch.uint8)),
    (lambda: MinAtarCNN(5, 4), lambda: RainbowMinAtarCNN(5, 4), torch.randint(0, 2, (3, 1, 4, 10, 10))),
])
def test_rainbow_networks_are_the_plain_torso_under_a_new_head(plain, rainbow, obs):
    torch.manual_seed(0)
    base = plain()
    torch.manual_seed(0)
    net = rainbow()
    assert not any(isinstance(m, NoisyLinear) for m in base.modules()) and not hasattr(base, "support")
    assert repr(net.torso) == repr(base.torso)  # the same layers, the same initial weights
    assert all(torch.equal(a, b) for a, b in zip(net.torso.state_dict().values(), base.torso.state_dict().values(),
                                                 strict=True))
    assert isinstance(build_q_network(net.config), type(net)) and isinstance(build_q_network(base.config), type(base))
    assert net(obs).shape == base(obs).shape == (3, base.n_actions)
    with pytest.raises(TypeError):
        type(base)(*([4, 2] if isinstance(base, QNetwork) else [6, 4]), atoms=51)  # no C51 option on the plain path


OLD = Path(__file__).parent / "fixtures" / "old_networks.pt"  # tests/fixtures/make_old_networks.py, at 6fba10b


def _outputs(net: torch.nn.Module, obs: torch.Tensor) -> dict[str, torch.Tensor]:
    """What the fixture recorded: train-mode Q, Q under bf16 autocast, log-probabilities, eval-mode Q."""
    with torch.no_grad():
        out = {"train": net.train()(obs)}
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out["bf16"] = net(obs)
        if hasattr(net, "log_probs"):
            out["log_probs"] = net.log_probs(obs)
        out["eval"] = net.eval()(obs)
    net.train()
    return out


@pytest.mark.parametrize("case", sorted(torch.load(OLD, weights_only=True)["cases"]))
def test_the_networks_of_the_commit_before_load_and_compute_the_same(case):
    """Every network as commit 6fba10b built it (before Rainbow's became one class each): its config rebuilds the
    same state-dict names and parameter order (what model files and optimizer states hold); a seeded build gives
    the same initial weights, bit for bit; a model file it wrote loads and computes the same outputs (bit for bit,
    or to float rounding for noisy networks, whose batches now build their noisy weight)."""
    from tests.fixtures.make_old_networks import inputs, sha

    old = torch.load(OLD, weights_only=True)["cases"][case]
    obs = inputs(old["input"])
    assert sha(obs) == old["input_sha"]
    torch.manual_seed(0)
    net = build_q_network(old["config"])
    state = net.state_dict()
    assert net.config == old["config"]
    assert [(k, tuple(v.shape), str(v.dtype)) for k, v in state.items()] == old["names"]
    assert [name for name, _ in net.named_parameters()] == old["parameters"]
    assert {k: sha(v) for k, v in state.items()} == old["sha"]  # the same draws in the same order
    if "state_dict" in old:  # a model file: loaded into a network built from another seed
        torch.manual_seed(1)
        net = build_q_network(old["config"])
        net.load_state_dict(old["state_dict"])
    for key, value in _outputs(net, obs).items():
        if not old["config"].get("noisy"):
            assert torch.equal(value, old[key]), key
        elif key == "bf16":  # a batch's noisy weight is now built before its one bf16 product: rounded once, not twice
            reference = old[key].float()
            torch.testing.assert_close(value, reference, rtol=2**-7, atol=2**-7 * reference.abs().max().item())
        else:  # the same sums in another order (NoisyLinear, NOISY_WEIGHT_ROWS)
            torch.testing.assert_close(value, old[key], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("case", sorted(torch.load(OLD, weights_only=True)["cases"]))
def test_for_speed_changes_no_output_beyond_float_rounding(case):
    """``for_speed`` against the same network without it, in fp32 and under bf16 autocast."""
    from tests.fixtures.make_old_networks import inputs

    old = torch.load(OLD, weights_only=True)["cases"][case]
    obs = inputs(old["input"])
    config = {k: v for k, v in old["config"].items() if not (k == "dueling" and "atoms" in old["config"])}
    kind = config.pop("kind")
    torch.manual_seed(0)
    plain = (RAINBOW if "atoms" in config else NETWORKS)[kind](**config)
    fast = for_speed(copy.deepcopy(plain))
    assert any(isinstance(m, (OutputLinear, NoisyOutputLinear)) for m in fast.modules())
    assert not any(isinstance(m, (OutputLinear, NoisyOutputLinear)) for m in plain.modules())
    target = copy.deepcopy(fast)  # what the training files do: the target network keeps the measures
    assert [type(m) for m in target.modules()] == [type(m) for m in fast.modules()]
    assert all(torch.equal(a, b) for a, b in zip(target.parameters(), fast.parameters(), strict=True))
    references = _outputs(plain, obs)
    for key, value in _outputs(fast, obs).items():
        reference = references[key].float()
        assert value.dtype == torch.float32, key
        if key == "bf16":  # the plain network's output layer rounds to bf16 too; for_speed's computes in fp32
            torch.testing.assert_close(value, reference, rtol=2**-6, atol=2**-6 * reference.abs().max().item())
        else:
            torch.testing.assert_close(value, reference, rtol=1e-5, atol=1e-5)
    assert all(torch.equal(a, b) for a, b in zip(fast.state_dict().values(), plain.state_dict().values(),
                                                 strict=True))


def test_a_distributional_config_without_the_dueling_head_is_refused_in_one_line():
    config = {**RainbowMLP(4, 2).config, "dueling": False}
    with pytest.raises(ValueError, match="without the dueling head; only dqn at commit 6fba10b or before") as error:
        build_q_network(config)
    assert "\n" not in str(error.value)


def _naive_window_nstep(rewards, discounts, next_values, n):
    """Each step's n-step target by a plain loop, stopping at the window's end."""
    windows, steps = rewards.shape
    out = torch.zeros(windows, steps)
    for w in range(windows):
        for t in range(steps):
            total, discount, m = 0.0, 1.0, min(n, steps - t)
            for k in range(m):
                total += discount * float(rewards[w, t + k])
                discount *= float(discounts[w, t + k])
            out[w, t] = total + discount * float(next_values[w, t + m - 1])
    return out


@settings(max_examples=60, deadline=None)
@given(windows=st.integers(1, 4), steps=st.integers(1, 12), n=st.integers(1, 15), seed=st.integers(0, 2**31 - 1))
def test_window_nstep_target_matches_a_naive_loop(windows, steps, n, seed):
    g = torch.Generator().manual_seed(seed)
    rewards = torch.randint(-2, 3, (windows, steps), generator=g).float()
    discounts = torch.full((windows, steps), 0.9)
    ends = torch.rand(windows, generator=g) < 0.5  # these windows end in a termination: discount 0 at the last step
    discounts[ends, -1] = 0.0
    padding = torch.randint(0, steps, (windows,), generator=g)  # left padding, as sequence windows have it
    for w in range(windows):
        rewards[w, : padding[w]] = 0.0
        discounts[w, : padding[w]] = 0.0
    next_values = torch.randn(windows, steps, generator=g)
    got = window_nstep_target(rewards, discounts, next_values, n)
    torch.testing.assert_close(got, _naive_window_nstep(rewards, discounts, next_values, n))


def test_window_nstep_target_by_hand_and_its_one_step_case():
    rewards = torch.tensor([[1.0, 2.0, 3.0]])
    discounts = torch.tensor([[0.5, 0.5, 0.0]])  # the window ends in a termination
    next_values = torch.tensor([[10.0, 20.0, 30.0]])  # V(o_1), V(o_2), V(o_3)
    # n = 2: t=0: 1 + 0.5*2 + 0.25*V(o_2) = 7; t=1: 2 + 0.5*3 + 0*V(o_3) = 3.5; t=2: 3 + 0*V(o_3) = 3
    assert window_nstep_target(rewards, discounts, next_values, 2).tolist() == [[7.0, 3.5, 3.0]]
    # n = 3 and more: t=0 sums all three rewards, 1 + 1 + 0.75, and its bootstrap is cut by the termination
    assert window_nstep_target(rewards, discounts, next_values, 5).tolist() == [[2.75, 3.5, 3.0]]
    g = torch.Generator().manual_seed(0)
    r, d, v = torch.randn(3, 7, generator=g), torch.rand(3, 7, generator=g), torch.randn(3, 7, 4, generator=g)
    one_step = td_target(r.flatten(), d.flatten(), v.flatten(0, 1)).view(3, 7)
    assert torch.equal(window_nstep_target(r, d, v.max(dim=2).values, 1), one_step)  # bit for bit
    with pytest.raises(ValueError, match="n >= 1"):
        window_nstep_target(r, d, v.max(dim=2).values, 0)


@pytest.mark.parametrize("algo", ["rainbow_der", "dqn_every_step"])
def test_one_learning_step_computes_what_the_commit_before_the_faster_step_did(algo):
    """The update of rainbow_atari.py (data-efficient preset) and dqn_atari.py on a seeded buffer, against what
    commit 75ce813 computed (tests/fixtures/make_update_reference.py): the same batch, loss, per-transition losses
    and priorities, clipped gradients and parameters after Adam. DQN's step is the same bit for bit; Rainbow's noisy
    layers now build their noisy weight for a batch, the same sums in another order."""
    from tests.fixtures.make_update_reference import update

    reference = torch.load(Path(__file__).parent / "fixtures" / "update_reference.pt", weights_only=True)[algo]
    ours = update(algo)
    assert ours.keys() == reference.keys()
    assert torch.equal(ours["indices"], reference["indices"])
    for key, value in reference.items():
        if algo == "dqn_every_step":
            assert torch.equal(ours[key], value), key
        else:
            torch.testing.assert_close(ours[key], value, rtol=1e-4, atol=1e-7, msg=key)
