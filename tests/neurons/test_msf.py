import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from spikingjelly.activation_based import functional as sjf
from spikingjelly.activation_based import monitor, neuron, surrogate

from neurons import MSFNode, MultiLevelNode, NotCalibratedError, msf_counts


def reference_counts(x: float, step: float, D: int) -> int:
    return min(max(math.floor(x / step + 0.5), 0), D)


def test_msf_count_matches_closed_form_on_ties_negatives_and_beyond_bounds():
    node = MSFNode(D=4, x_max=1.0)  # step 0.25: every half-step tie is exact in binary
    x = torch.tensor([-3.0, -0.125, 0.0, 0.124, 0.125, 0.375, 0.625, 0.875, 1.0, 1.125, 7.0])
    out = node(x)
    expected = torch.tensor([0, 0, 0, 0, 1, 2, 3, 4, 4, 4, 4], dtype=torch.float32)
    assert torch.equal(node.last_counts, expected)  # ties round half up, as floor(x/step + 1/2)
    assert torch.equal(out, 0.25 * expected)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("D", [1, 3, 32, 100])
def test_msf_counts_equal_reference_for_random_inputs(dtype, D):
    x = (torch.randn(2000, dtype=dtype) * 2.0).tolist()
    node = MSFNode(D=D, x_max=1.7)
    out = node(torch.tensor(x, dtype=dtype))
    step = node.step
    ref = torch.tensor([reference_counts(v, step, D) for v in x], dtype=dtype)
    assert torch.equal(node.last_counts, ref)
    assert torch.equal(out, node.step * node.last_counts)
    assert out.dtype == dtype


@settings(max_examples=200, deadline=None)
@given(
    x_max=st.floats(0.01, 100.0),
    D=st.integers(1, 64),
    frac=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=20),
)
def test_msf_reconstruction_error_at_most_half_step_in_range(x_max, D, frac):
    node = MSFNode(D=D, x_max=x_max)
    x = torch.tensor(frac, dtype=torch.float64) * x_max
    err = (node(x) - x).abs()
    assert bool((err <= node.step / 2 * (1 + 1e-9)).all())


def test_msf_d1_hard_reset_equals_spikingjelly_lif():
    x_max = 0.8
    msf = MSFNode(D=1, x_max=x_max, step_mode="m")
    lif = neuron.LIFNode(
        tau=4.0 / 3.0, decay_input=False, v_threshold=x_max / 2, v_reset=0.0, step_mode="m"
    )
    x = torch.rand(12, 3, 50, dtype=torch.float64) * 0.9 - 0.1
    out = msf(x)
    spikes = lif(x)
    assert torch.equal(out, x_max * spikes)


def test_msf_soft_reset_equals_spikingjelly_ilif_with_multilevel_count():
    D, x_max = 5, 2.0
    msf = MSFNode(D=D, x_max=x_max, step_mode="m", reset_mode="soft")
    ilif = neuron.ILIFNode(
        v_threshold=x_max / D, surrogate_function=surrogate.MultiLevelSpikeCount(D), step_mode="m"
    )
    x = torch.rand(10, 4, 64, dtype=torch.float64) * 1.5
    assert torch.allclose(msf(x), ilif(x) * (x_max / D), atol=1e-12)


def test_msf_multistep_hard_reset_matches_hand_computed_trace():
    node = MSFNode(D=4, x_max=1.0, step_mode="m")  # step 0.25, first threshold 0.125
    x = torch.tensor([[0.1], [0.1], [0.6], [-0.2], [0.2]])
    # u0 = 0.1 (no spike) -> u1 = 0.025 + 0.1 = 0.125 (fires 1) -> hard reset:
    # u2 = 0 + 0.6 (fires 2) -> u3 = 0 - 0.2 (silent) -> u4 = -0.05 + 0.2 = 0.15 (fires 1)
    out = node(x)
    assert torch.allclose(out.flatten(), torch.tensor([0.0, 0.25, 0.5, 0.0, 0.25]))
    assert torch.allclose(node.v, torch.tensor([0.15]))  # u_T before reset


def test_msf_multistep_soft_reset_matches_hand_computed_trace():
    node = MSFNode(D=4, x_max=1.0, step_mode="m", reset_mode="soft")
    x = torch.tensor([[0.6], [0.1], [0.0], [1.5]])
    # u0 = 0.6 -> n 2, keep 0.1 -> u1 = 0.025 + 0.1 = 0.125 -> n 1, keep -0.125
    # u2 = -0.03125 -> n 0 -> u3 = -0.0078125 + 1.5 = 1.4921875 -> n 4 (clipped)
    out = node(x)
    assert torch.allclose(out.flatten(), torch.tensor([0.5, 0.25, 0.0, 1.0]))
    assert torch.allclose(node.v, torch.tensor([1.4921875]))


def test_msf_single_step_calls_carry_state_until_reset_net():
    net = torch.nn.Sequential(MSFNode(D=4, x_max=1.0))
    x = torch.tensor([0.1])
    assert net(x).item() == 0.0
    assert net(x).item() == 0.25  # 0.25 * 0.1 + 0.1 crosses the first threshold
    assert net[0].last_counts is not None
    sjf.reset_net(net)
    assert net[0].last_counts is None
    assert net[0].v == 0.0
    assert net(x).item() == 0.0


def test_msf_single_and_multi_step_agree():
    x = torch.randn(6, 2, 8)
    multi = MSFNode(D=8, x_max=1.5, step_mode="m")(x)
    single = MSFNode(D=8, x_max=1.5)
    assert torch.equal(multi, torch.stack([single(xt) for xt in x]))


def test_msf_rect_surrogate_is_straight_through_over_firing_range():
    node = MSFNode(D=4, x_max=1.0)
    x = torch.tensor([-0.5, 0.01, 0.5, 0.99, 1.5], requires_grad=True)
    node(x).sum().backward()
    assert torch.equal(x.grad, torch.tensor([0.0, 1.0, 1.0, 1.0, 0.0]))


def test_msf_spikingjelly_surrogate_shape_sums_per_threshold_windows():
    sg = surrogate.Sigmoid(alpha=4.0)
    D, x_max = 3, 3.0
    node = MSFNode(D=D, x_max=x_max, surrogate_function=sg)
    x = torch.tensor([0.2, 1.0, 2.6], dtype=torch.float64, requires_grad=True)
    node(x).sum().backward()
    z = x.detach() / (x_max / D)
    expected = sum(
        4.0 * torch.sigmoid(4.0 * (z - d + 0.5)) * (1 - torch.sigmoid(4.0 * (z - d + 0.5)))
        for d in range(1, D + 1)
    )
    assert torch.allclose(x.grad, expected)


def test_msf_gradient_flows_through_time_in_multistep_mode():
    node = MSFNode(D=4, x_max=1.0, step_mode="m")
    x = torch.full((3, 1), 0.05, requires_grad=True)
    node(x)[-1].sum().backward()
    # u2 = 0.0625 x0 + 0.25 x1 + x2 (no spikes before, no reset): gradient leaks back in time
    assert torch.allclose(x.grad.flatten(), torch.tensor([0.0625, 0.25, 1.0]))


def test_msf_is_a_spikingjelly_basenode_seen_by_monitors():
    net = torch.nn.Sequential(torch.nn.Linear(4, 4), MSFNode(D=4, x_max=1.0))
    assert isinstance(net[1], neuron.BaseNode) and isinstance(net[1], MultiLevelNode)
    mon = monitor.OutputMonitor(net, instance=neuron.BaseNode)
    net(torch.randn(2, 4))
    assert len(mon.records) == 1 and mon.records[0].shape == (2, 4)
    mon.remove_hooks()


def test_msf_count_range_step_and_repr():
    node = MSFNode(D=32, x_max=3.2)
    assert (node.count_min, node.count_max, node.signed) == (0, 32, False)
    assert node.step == pytest.approx(0.1)
    text = repr(node)
    assert "D=32" in text and "x_max=3.2" in text and "step=0.1" in text


def test_msf_uncalibrated_forward_raises_not_calibrated_error():
    with pytest.raises(NotCalibratedError, match="x_max"):
        MSFNode(D=4)(torch.ones(2))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"D": 0}, "D"),
        ({"D": 2.5}, "D"),
        ({"D": True}, "D"),
        ({"x_max": 0.0}, "x_max"),
        ({"x_max": -1.0}, "x_max"),
        ({"x_max": float("nan")}, "x_max"),
        ({"x_max": float("inf")}, "x_max"),
        ({"reset_mode": "none"}, "reset_mode"),
        ({"leak": 1.5}, "leak"),
    ],
)
def test_msf_bad_parameters_raise_value_error_naming_them(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MSFNode(**kwargs)


def test_msf_rejects_integer_input_with_type_error():
    with pytest.raises(TypeError, match="floating"):
        MSFNode(D=4, x_max=1.0)(torch.ones(3, dtype=torch.int64))


def test_msf_last_counts_refuses_after_in_place_change_of_output():
    node = MSFNode(D=4, x_max=1.0)
    out = node(torch.rand(5))
    out.add_(1.0)
    with pytest.raises(RuntimeError, match="in place"):
        _ = node.last_counts


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_msf_low_precision_counts_are_exact_integers(dtype):
    node = MSFNode(D=32, x_max=4.0)  # step 0.125, exact in both formats
    x = torch.linspace(-1, 5, 300).to(dtype)
    out = node(x)
    assert out.dtype == dtype
    ref = msf_counts(x.double(), 0.125, 32)
    assert torch.equal(node.last_counts.double(), ref)
