r"""Pure maths of the multi-level spiking neurons (paper Sec. III-B), as functions of tensors.

Every function here is stateless and works on any shape, dtype and device (taken from the input).
Equation numbers refer to the E-S2Feat paper.
"""

from __future__ import annotations

import math

import torch

from .wavelet_params import GeluWaveletParams, SiluWaveletParams

__all__ = [
    "EPS_GELU",
    "EPS_SILU",
    "check_positive",
    "check_num_levels",
    "msf_counts",
    "msf_reconstruct",
    "symmetric_round",
    "mexican_hat",
    "mexican_hat_derivative",
    "z_wide",
    "z_wide_derivative",
    "tcw_residual",
    "z_tcw",
    "z_tcw_derivative",
    "negative_count_range",
    "positive_count_range",
    "spiking_gelu_counts",
    "spiking_silu_counts",
]

#: ``eps_G = -min_x GELU(x)`` (attained at x = -0.75179...), used for ``m_G`` in Eq. (7).
EPS_GELU: float = 0.1699712074798549
#: ``eps_S = -min_u r(u) = -min_x SiLU(x)`` (at u = 1.27846...), used for ``m_S`` in Eq. (13).
EPS_SILU: float = 0.27846454276105104


def check_positive(name: str, value: float) -> float:
    """Return ``float(value)``; ``ValueError`` naming ``name`` unless it is finite and > 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be finite and > 0, got {value}")
    return value


def check_num_levels(name: str, value: int) -> int:
    """Return ``value`` or raise ``ValueError`` naming ``name`` if it is not an integer >= 1."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an integer >= 1, got {type(value).__name__} {value!r}")
    if value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value}")
    return value


def msf_counts(x: torch.Tensor, step: float, D: int) -> torch.Tensor:
    r"""MSF spike count, Eq. (1).

    :math:`n_D(x) = \mathrm{clip}(\lfloor x/\Delta + 1/2 \rfloor, 0, D)`.

    Equivalent to summing the D branch spikes :math:`s^d = \Theta(x - (d - 1/2)\Delta)`.

    Args:
        x: input (membrane potential), any shape ``[*]``, floating dtype.
        step: the quantisation step :math:`\Delta = x_{max} / D` (> 0).
        D: number of synaptic branches (>= 1).

    Returns:
        ``[*]`` integer-valued counts in ``[0, D]``, same dtype as ``x``.
    """
    return x.div(step).add_(0.5).floor_().clamp_(0, D)


def msf_reconstruct(x: torch.Tensor, step: float, D: int) -> torch.Tensor:
    r"""MSF output, Eq. (2): :math:`\hat x_D = \Delta \cdot n_D(x)`; ``[*] -> [*]``.

    Eq. (3): :math:`|\hat x_D - x| \le \Delta/2` for :math:`x \in [0, x_{max}]`.
    """
    return msf_counts(x, step, D).mul_(step)


def symmetric_round(z: torch.Tensor) -> torch.Tensor:
    r"""Symmetric round-to-nearest, Eq. (5).

    :math:`R(z) = \mathrm{sgn}(z)\lfloor |z| + 1/2 \rfloor`.

    Ties go away from zero (``R(0.5) = 1``, ``R(-0.5) = -1``), unlike ``torch.round`` (half-even).
    """
    return torch.sign(z) * torch.floor(z.abs() + 0.5)


def mexican_hat(u: torch.Tensor) -> torch.Tensor:
    r"""Mexican-hat (Ricker) wavelet of Eq. (4): :math:`H(u) = (1 - u^2)\exp(-u^2/2)`."""
    u2 = u * u
    return (1.0 - u2) * torch.exp(-0.5 * u2)


def mexican_hat_derivative(u: torch.Tensor) -> torch.Tensor:
    r""":math:`H'(u) = (u^3 - 3u)\exp(-u^2/2)`."""
    u2 = u * u
    return u * (u2 - 3.0) * torch.exp(-0.5 * u2)


def z_wide(x: torch.Tensor, params: GeluWaveletParams) -> torch.Tensor:
    r"""Continuous GELU approximation, Eq. (4), ``[*] -> [*]``:

    .. math::
        Z_{wide}(x) = w_0 x + c\sqrt{x^2 + \delta} + b_0 + \sum_{j=1}^{B} \kappa_j H(x / \sigma_j)
    """
    z = params.w0 * x + params.c * torch.sqrt(x * x + params.delta) + params.b0
    for kappa, sigma in zip(params.kappa, params.sigma, strict=True):
        z = z + kappa * mexican_hat(x / sigma)
    return z


def z_wide_derivative(x: torch.Tensor, params: GeluWaveletParams) -> torch.Tensor:
    r"""Derivative of Eq. (4).

    :math:`dZ_{wide}/dx = w_0 + c\,x/\sqrt{x^2+\delta} + \sum_j (\kappa_j/\sigma_j) H'(x/\sigma_j)`.
    """
    g = params.w0 + params.c * x / torch.sqrt(x * x + params.delta)
    for kappa, sigma in zip(params.kappa, params.sigma, strict=True):
        g = g + (kappa / sigma) * mexican_hat_derivative(x / sigma)
    return g


def tcw_residual(u: torch.Tensor, params: SiluWaveletParams) -> torch.Tensor:
    r"""TCW residual, Eq. (9): :math:`\hat r(u) = \sum_{j=1}^{B} \kappa_j H((u - \mu_j)/\sigma_j)`.

    Approximates :math:`r(u) = -u\,\mathrm{sigmoid}(-u)` of Eq. (8) for :math:`u \ge 0`.
    """
    r = torch.zeros_like(u)
    for kappa, mu, sigma in zip(params.kappa, params.mu, params.sigma, strict=True):
        r = r + kappa * mexican_hat((u - mu) / sigma)
    return r


def z_tcw(x: torch.Tensor, params: SiluWaveletParams) -> torch.Tensor:
    r"""Tail-corrected continuous SiLU, Eq. (10).

    :math:`Z_{TCW}(x) = \mathrm{ReLU}(x) + \hat r(|x|)`.
    """
    return torch.relu(x) + tcw_residual(x.abs(), params)


def z_tcw_derivative(x: torch.Tensor, params: SiluWaveletParams) -> torch.Tensor:
    r"""Derivative of Eq. (10).

    :math:`dZ_{TCW}/dx = 1[x > 0]
    + \mathrm{sgn}(x) \sum_j (\kappa_j/\sigma_j) H'((|x|-\mu_j)/\sigma_j)`.
    """
    u = x.abs()
    dr = torch.zeros_like(x)
    for kappa, mu, sigma in zip(params.kappa, params.mu, params.sigma, strict=True):
        dr = dr + (kappa / sigma) * mexican_hat_derivative((u - mu) / sigma)
    return (x > 0).to(x.dtype) + torch.sign(x) * dr


def negative_count_range(eps: float, gamma: float) -> int:
    r""":math:`m = \max(1, \lceil \varepsilon / \gamma \rceil)`, Eq. (7) and (13)."""
    return max(1, math.ceil(eps / gamma))


def positive_count_range(bound: float, gamma: float) -> int:
    r""":math:`M = \lceil \mathrm{bound} / \gamma \rceil`, Eq. (7) (``y_max``) and (13) (``x_max``).

    A relative slack of 1e-9 keeps ``bound = k * gamma`` (e.g. 1.0 / 0.1) from becoming ``k + 1``
    through floating-point division.
    """
    return max(1, math.ceil(bound / gamma * (1.0 - 1e-9)))


def spiking_gelu_counts(
    x: torch.Tensor, params: GeluWaveletParams, gamma: float, m_g: int, M_g: int
) -> torch.Tensor:
    r"""Spiking-GELU counts by the closed form, Eq. (6):
    :math:`s = \mathrm{clip}(R(Z_{wide}(x)/\gamma), -m_G, M_G)`; ``[*] -> [*]``, dtype of ``x``.
    """
    return symmetric_round(z_wide(x, params) / gamma).clamp_(-m_g, M_g)


def spiking_silu_counts(
    x: torch.Tensor, params: SiluWaveletParams, gamma: float, m_s: int, M_s: int
) -> torch.Tensor:
    r"""Spiking-SiLU counts by the closed form, Eq. (12):
    :math:`s = \mathrm{clip}(\lfloor Z_{TCW}(x)/\gamma + 1/2 \rfloor, -m_S, M_S)`; ``[*] -> [*]``.

    Eq. (12) writes the floor form while the text says the symmetric operator R of Eq. (5) is
    reused; the two differ only at exact negative ties ``Z/gamma = -k - 1/2``. We follow the
    printed equation.
    """
    return torch.floor(z_tcw(x, params) / gamma + 0.5).clamp_(-m_s, M_s)


def breakpoint_table(
    count_fn, x_lo: float, x_hi: float, grid_step: float = 1e-3
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Breakpoints of a piecewise-constant count function, for evaluation by ``bucketize``.

    ``count_fn`` maps a float64 tensor to integer-valued counts (e.g. Eq. 6 or Eq. 12); it must be
    constant below ``x_lo`` and above ``x_hi`` and change by at most one count per
    ``grid_step`` (true for the neurons here, whose slopes are below 1.2 and steps 0.1).
    Each change is located by 60 bisection steps in float64 (to ~1 ulp).

    Returns:
        ``boundaries [K]`` (float64, increasing) and ``counts [K + 1]`` (float64) such that
        ``counts[torch.bucketize(x, boundaries, right=True)] == count_fn(x)`` for every x except
        possibly within one float64 ulp of a boundary.
    """
    num = int(math.ceil((x_hi - x_lo) / grid_step)) + 1
    grid = torch.linspace(x_lo, x_hi, num, dtype=torch.float64)
    c = count_fn(grid)
    change = torch.nonzero(c[1:] != c[:-1]).flatten()
    lo, hi = grid[change].clone(), grid[change + 1].clone()
    c_lo = c[change]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        same = count_fn(mid) == c_lo
        lo = torch.where(same, mid, lo)
        hi = torch.where(same, hi, mid)
    counts = torch.cat([c[:1], c[change + 1]])
    return hi, counts
