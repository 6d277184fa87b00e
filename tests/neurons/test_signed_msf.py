"""The signed MSF neuron: counts in [-D, D], identity calibration on |x|, MSF dynamics per sign."""

import pytest
import torch
from spikingjelly.activation_based import functional as sj_functional

import neurons
from neurons import MSFNode, SignedMSFNode


def test_counts_are_symmetric_round_half_away_from_zero_clipped_at_D():
    node = SignedMSFNode(D=4, x_max=2.0)  # step 0.5
    x = torch.tensor([-3.0, -2.0, -0.75, -0.25, -0.2, 0.0, 0.2, 0.25, 0.75, 1.1, 2.0, 9.0])
    out = node(x)
    assert torch.equal(node.last_counts, torch.tensor([-4.0, -4, -2, -1, 0, 0, 0, 1, 2, 2, 4, 4]))
    assert torch.equal(out, 0.5 * node.last_counts)
    assert (node.count_min, node.count_max, node.signed) == (-4, 4, True)
    assert "counts=[-4, 4]" in repr(node)


def test_positive_inputs_give_exactly_the_msf_counts():
    x = torch.rand(1000) * 3
    signed, msf = SignedMSFNode(D=8, x_max=2.5), MSFNode(D=8, x_max=2.5)
    assert torch.equal(signed(x), msf(x))
    for node in (signed, msf):  # single-step calls carry the membrane until reset_net
        sj_functional.reset_net(node)
    assert torch.equal(signed(-x), -msf(x))


def test_calibration_bounds_the_absolute_value():
    model = torch.nn.Sequential(torch.nn.Identity(), SignedMSFNode(D=16))
    batches = [torch.tensor([-3.5, 1.0, 0.5]), torch.tensor([2.0, -1.0])]
    bounds = neurons.calibrate(model, batches)
    assert bounds == {"1": 3.5}
    # in calibration mode the node computes the identity it stands for
    node = model[1]
    node.calibrating = True
    x = torch.randn(7)
    assert torch.equal(node(x), x)


def test_straight_through_gradient_over_both_signs():
    node = SignedMSFNode(D=4, x_max=1.0)
    x = torch.tensor([-2.0, -0.9, -0.1, 0.0, 0.3, 0.99, 1.5], requires_grad=True)
    node(x).sum().backward()
    assert torch.equal(x.grad, torch.tensor([0.0, 1, 1, 2, 1, 1, 0]))


def test_multistep_hard_reset_resets_after_a_spike_of_either_sign():
    node = SignedMSFNode(D=4, x_max=1.0, step_mode="m")  # step 0.25, leak 0.25
    x = torch.tensor([[-0.6], [0.05], [0.05]])
    out = node(x)
    # t0: u=-0.6 -> -2 spikes (reset); t1: u=0.05 -> 0; t2: u=0.25*0.05+0.05=0.0625 -> 0
    assert torch.allclose(out.flatten(), torch.tensor([-0.5, 0.0, 0.0]))
    sj_functional.reset_net(node)
    soft = SignedMSFNode(D=4, x_max=1.0, step_mode="m", reset_mode="soft")
    out = soft(torch.tensor([[-0.6], [0.0]]))
    # soft: u1 = 0.25 * (-0.6 + 0.5) = -0.025 -> 0
    assert torch.allclose(out.flatten(), torch.tensor([-0.5, 0.0]))


def test_uncalibrated_signed_msf_refuses_to_run():
    with pytest.raises(neurons.NotCalibratedError, match="x_max"):
        SignedMSFNode(D=4)(torch.zeros(2))
