r"""Surrogate gradients of the MSF neuron.

The MSF count is a sum of D Heaviside branches, :math:`n = \sum_{d=1}^{D}\Theta(z - (d - 1/2))`
with :math:`z = u/\Delta`, so its surrogate derivative is the sum of one window per threshold:

.. math::
    \frac{\partial \hat x}{\partial u}
    = \sum_{d=1}^{D} g\!\left(\frac{u}{\Delta} - d + \frac12\right)

With the default rectangular window of width 1 (``g = 1`` on ``[-1/2, 1/2]``) the windows tile
``[0, D]`` and the sum is a straight-through estimator over the firing range ``u in [0, x_max]``
(closed form, O(1) per element). Any SpikingJelly surrogate (``surrogate.Sigmoid()``,
``surrogate.ATan()``, ...) can be used as ``g`` instead; its derivative is taken from the
surrogate's own backward and summed over the D thresholds (O(D) work in backward only).
"""

from __future__ import annotations

import torch
from spikingjelly.activation_based import surrogate as sj_surrogate

from .functional import msf_reconstruct
from .kernels import _msf_served, serves_step

__all__ = ["msf_surrogate_grad", "MSFSpike", "msf_spike"]


def _surrogate_derivative(sg: sj_surrogate.SurrogateFunctionBase, t: torch.Tensor) -> torch.Tensor:
    with torch.enable_grad():
        t = t.detach().requires_grad_(True)
        s = sg(t)
        (g,) = torch.autograd.grad(s, t, torch.ones_like(s))
    return g


def msf_surrogate_grad(
    u: torch.Tensor,
    step: float,
    D: int,
    surrogate_function: sj_surrogate.SurrogateFunctionBase | None = None,
) -> torch.Tensor:
    r""":math:`\partial \hat x / \partial u` of the MSF output (module docstring); ``[*]``."""
    z = u / step
    if surrogate_function is None:
        return ((z >= 0) & (z <= D)).to(u.dtype)
    grad = torch.zeros_like(u)
    for d in range(1, D + 1):
        grad += _surrogate_derivative(surrogate_function, z - (d - 0.5))
    return grad


class MSFSpike(torch.autograd.Function):
    """MSF output ``step * n(u)`` (Eq. 1-2) with the summed per-threshold surrogate gradient."""

    @staticmethod
    def forward(ctx, u, step, D, surrogate_function):  # noqa: D102
        ctx.save_for_backward(u)
        ctx.step, ctx.D, ctx.surrogate_function = step, D, surrogate_function
        return _reconstruct(u, step, D)

    @staticmethod
    def backward(ctx, grad_output):  # noqa: D102
        (u,) = ctx.saved_tensors
        grad = msf_surrogate_grad(u, ctx.step, ctx.D, ctx.surrogate_function)
        return grad_output * grad, None, None, None


def msf_spike(
    u: torch.Tensor,
    step: float,
    D: int,
    surrogate_function: sj_surrogate.SurrogateFunctionBase | None = None,
) -> torch.Tensor:
    """``step * n(u)``, differentiable through the surrogate when autograd needs it."""
    if torch.is_grad_enabled() and u.requires_grad:
        return MSFSpike.apply(u, step, D, surrogate_function)
    return _reconstruct(u, step, D)


def _reconstruct(u: torch.Tensor, step: float, D: int) -> torch.Tensor:
    # One fused pass on CPU float32/float64 (bit for bit msf_reconstruct), else the torch ops.
    if serves_step(u, step):
        return _msf_served(u, step, D)
    return msf_reconstruct(u, step, D)
