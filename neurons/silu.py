r"""Spiking SiLU, tail-corrected wavelet (TCW) form, replacing SiLU in the FPN (Eq. 8-13)."""

from __future__ import annotations

import torch

from .functional import (
    EPS_SILU,
    spiking_silu_counts,
    z_tcw,
    z_tcw_derivative,
)
from .signed import SignedWaveletNode
from .wavelet_params import SiluWaveletParams, load_silu_params

__all__ = ["SpikingSiLU"]


class SpikingSiLU(SignedWaveletNode):
    r"""Spiking SiLU, TCW form (paper Eq. 8-13), memoryless, signed integer counts.

    .. math::
        \mathrm{SiLU}(x) = \mathrm{ReLU}(x) + r(|x|), \quad r(u) = -u\,\mathrm{sigmoid}(-u)
        \quad (8)

        \hat r(u) = \sum_{j=1}^{3}\kappa_j H((u-\mu_j)/\sigma_j) \quad (9), \qquad
        Z_{TCW}(x) = \mathrm{ReLU}(x) + \hat r(|x|) \quad (10)

        s(x) = \mathrm{clip}(\lfloor Z_{TCW}(x)/\gamma + 1/2 \rfloor, -m_S, M_S),
        \quad \hat y = \gamma s \quad (12)

        m_S = \max(1, \lceil \varepsilon_S/\gamma \rceil), \quad M_S = \lceil x_{max}/\gamma \rceil
        \quad (13)

    One shipped parameter set (``r_hat(0) = 0``, fitted on [0, 16]) is shared by all sites;
    ``gamma = 0.1`` gives ``m_S = 3``. Forward: exact table lookup of Eq. (12); gradients:
    straight-through through the rounding inside the unclipped range times :math:`dZ_{TCW}/dx`.

    Args:
        gamma: output step (> 0).
        x_max: calibrated upper bound of the positive output (> 0), or ``None``.
        step_mode: ``"s"`` or ``"m"`` (memoryless).
        params: TCW parameters; default the shipped fit.

    Shapes: ``[*] -> [*]``, output dtype = input dtype.
    """

    bound_name = "x_max"
    params_type = SiluWaveletParams
    load_params = staticmethod(load_silu_params)
    eps = EPS_SILU
    z = staticmethod(z_tcw)
    dz = staticmethod(z_tcw_derivative)
    kernel_form = staticmethod(lambda p: ((0.0, 0.0, 1.0, 0.0, 1.0, 1.0), p.kappa, p.mu, p.sigma))
    counts = staticmethod(spiking_silu_counts)
    ann = staticmethod(torch.nn.functional.silu)
    positive_range_name = "M_s"

    def __init__(
        self,
        gamma: float = 0.1,
        x_max: float | None = None,
        step_mode: str = "s",
        params: SiluWaveletParams | None = None,
    ) -> None:
        super().__init__(gamma=gamma, bound=x_max, step_mode=step_mode, params=params)

    @property
    def x_max(self) -> float | None:
        """Calibrated positive output bound; ``M_S = ceil(x_max / gamma)``."""
        return self._bound

    @x_max.setter
    def x_max(self, value: float) -> None:
        self._set_bound(value)

    #: :math:`m_S` and :math:`M_S`, the largest negative count magnitude and positive count.
    m_s = SignedWaveletNode.negative_range
    M_s = SignedWaveletNode.positive_range
