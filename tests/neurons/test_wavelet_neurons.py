import math

import pytest
import torch
import torch.nn.functional as F
from spikingjelly.activation_based import functional as sjf

from neurons import (
    NotCalibratedError,
    SpikingGELU,
    SpikingSiLU,
    functional,
    load_gelu_params,
    load_silu_params,
)
from neurons.fitting import gelu_max_error, silu_max_error


def test_shipped_gelu_constants_meet_paper_constraints_and_error_target():
    p = load_gelu_params()
    assert (p.w0, p.c) == (0.5, 0.5)
    assert abs(p.b0) <= 0.05 and p.delta > 0 and all(s > 0 for s in p.sigma)
    assert gelu_max_error(p) <= 5e-3


def test_shipped_silu_constants_meet_constraints_and_error_target():
    p = load_silu_params()
    assert p.num_bases == 3 and all(s > 0 for s in p.sigma)
    assert abs(float(functional.tcw_residual(torch.zeros(1, dtype=torch.float64), p))) < 1e-12
    assert silu_max_error(p) <= 1e-3


def test_eps_constants_are_the_minima_of_gelu_and_silu():
    x = torch.linspace(-3, 0, 600001, dtype=torch.float64)
    assert functional.EPS_GELU == pytest.approx(-F.gelu(x).min().item(), abs=1e-9)
    assert functional.EPS_SILU == pytest.approx(-F.silu(x).min().item(), abs=1e-9)


def test_symmetric_round_ties_away_from_zero():
    z = torch.tensor([-2.5, -1.5, -0.5, -0.49, 0.0, 0.49, 0.5, 1.5, 2.5])
    assert functional.symmetric_round(z).tolist() == [-3, -2, -1, 0, 0, 0, 1, 2, 3]


def test_spiking_gelu_count_range_is_m2_and_ceil_ymax_over_gamma():
    node = SpikingGELU(gamma=0.1, y_max=1.23)
    assert (node.m_g, node.M_g) == (2, 13)
    assert (node.count_min, node.count_max, node.signed) == (-2, 13, True)
    assert SpikingGELU(gamma=0.1, y_max=1.0).M_g == 10


def test_spiking_silu_count_range_is_m3_and_ceil_xmax_over_gamma():
    node = SpikingSiLU(gamma=0.1, x_max=2.01)
    assert (node.count_min, node.count_max) == (-3, 21)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_spiking_gelu_table_forward_equals_closed_form_eq6(dtype):
    node = SpikingGELU(y_max=3.0)
    x = torch.cat([torch.randn(20000) * 3, torch.linspace(-80, 80, 20001)]).to(dtype)
    out = node(x)
    ref = functional.spiking_gelu_counts(x.double(), node.params, 0.1, 2, node.M_g)
    assert torch.equal(node.last_counts.double(), ref)
    assert torch.equal(out, node.step * node.last_counts)
    assert out.dtype == dtype


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_spiking_silu_table_forward_equals_closed_form_eq12(dtype):
    node = SpikingSiLU(x_max=4.0)
    x = torch.cat([torch.randn(20000) * 3, torch.linspace(-80, 80, 20001)]).to(dtype)
    out = node(x)
    ref = functional.spiking_silu_counts(x.double(), node.params, 0.1, 3, node.M_s)
    assert torch.equal(node.last_counts.double(), ref)
    assert torch.equal(out, node.step * node.last_counts)


def test_spiking_gelu_output_within_half_step_plus_fit_error_of_gelu():
    node = SpikingGELU(y_max=4.0)
    x = torch.linspace(-20, 4.0, 50001, dtype=torch.float64)
    err = (node(x) - F.gelu(x)).abs().max().item()
    assert err <= 0.05 + 5e-3


def test_spiking_silu_output_within_half_step_plus_fit_error_of_silu():
    node = SpikingSiLU(x_max=4.0)
    x = torch.linspace(-20, 4.0, 50001, dtype=torch.float64)
    assert (node(x) - F.silu(x)).abs().max().item() <= 0.05 + 1e-3


def test_spiking_activations_saturate_at_their_count_bounds():
    gelu, silu = SpikingGELU(y_max=1.0), SpikingSiLU(x_max=1.0)
    big = torch.tensor([5.0, 1e6])
    assert gelu(big).tolist() == pytest.approx([1.0, 1.0])
    assert silu(big).tolist() == pytest.approx([1.0, 1.0])
    assert gelu(torch.tensor([-1e6])).item() == 0.0 and silu(torch.tensor([-1e6])).item() == 0.0
    assert silu(torch.tensor([-1.28])).item() == pytest.approx(-0.3)  # SiLU min -0.278 -> -3


@pytest.mark.parametrize("cls, ann", [(SpikingGELU, F.gelu), (SpikingSiLU, F.silu)])
def test_wavelet_neuron_gradient_is_ste_times_dz_inside_range(cls, ann):
    node = cls(gamma=0.1, **{cls.bound_name: 2.0})
    x = torch.tensor([-3.0, -0.5, 0.3, 1.0, 10.0], dtype=torch.float64, requires_grad=True)
    node(x).sum().backward()
    xd = x.detach()
    dz = node.dz_fn(xd)
    assert torch.allclose(x.grad[:4], dz[:4])
    assert x.grad[4] == 0.0  # clipped at M: no gradient
    ref = torch.autograd.functional.jacobian(lambda t: ann(t).sum(), xd)
    assert torch.allclose(x.grad[:4], ref[:4], atol=0.1)  # close to the ANN derivative


@pytest.mark.parametrize("cls", [SpikingGELU, SpikingSiLU])
def test_wavelet_neuron_multistep_is_elementwise_and_reset_clears_counts(cls):
    node = cls(**{cls.bound_name: 2.0}, step_mode="m")
    x = torch.randn(3, 2, 5)
    out = node(x)
    assert out.shape == x.shape and node.last_counts.shape == x.shape
    single = cls(**{cls.bound_name: 2.0})
    assert torch.equal(out, torch.stack([single(t) for t in x]))
    sjf.reset_net(node)
    assert node.last_counts is None


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_wavelet_neurons_support_low_precision(dtype):
    node = SpikingGELU(y_max=2.0)
    x = torch.linspace(-4, 4, 999)
    out = node(x.to(dtype))
    assert out.dtype == dtype
    ref = functional.spiking_gelu_counts(x.to(dtype).double(), node.params, 0.1, 2, node.M_g)
    assert (node.last_counts.double() - ref).abs().max() <= 1  # boundaries rounded to float32
    assert torch.equal(node.last_counts.double(), node.last_counts.double().round())


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: SpikingGELU(gamma=0.0), "gamma"),
        (lambda: SpikingGELU(gamma=-0.1), "gamma"),
        (lambda: SpikingGELU(y_max=0.0), "y_max"),
        (lambda: SpikingGELU(y_max=float("inf")), "y_max"),
        (lambda: SpikingSiLU(gamma=float("nan")), "gamma"),
        (lambda: SpikingSiLU(x_max=-2.0), "x_max"),
    ],
)
def test_wavelet_neuron_bad_parameters_raise_value_error_naming_them(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_uncalibrated_wavelet_neurons_raise_not_calibrated_error():
    with pytest.raises(NotCalibratedError, match="y_max"):
        SpikingGELU()(torch.ones(1))
    with pytest.raises(NotCalibratedError, match="x_max"):
        SpikingSiLU()(torch.ones(1))


def test_repr_shows_gamma_bound_and_count_range():
    text = repr(SpikingGELU(y_max=1.5))
    assert "gamma=0.1" in text and "y_max=1.5" in text and "counts=[-2, 15]" in text
    assert "counts=[-3, 5]" in repr(SpikingSiLU(x_max=0.5))


def test_breakpoint_table_reproduces_a_step_function():
    def count_fn(x):
        return torch.floor(x / 0.3 + 0.5).clamp(-2, 4)

    boundaries, counts = functional.breakpoint_table(count_fn, -5.0, 5.0)
    assert boundaries.numel() == 6
    x = torch.linspace(-5, 5, 10001, dtype=torch.float64)
    assert torch.equal(counts[torch.bucketize(x, boundaries, right=True)], count_fn(x))
    assert math.isclose(boundaries[0].item(), -0.45, abs_tol=1e-12)
