r"""Spiking GELU, the signed multi-synaptic replacement of GELU in the attention MLPs (Eq. 4-7)."""

from __future__ import annotations

import torch

from .functional import (
    EPS_GELU,
    spiking_gelu_counts,
    z_wide,
    z_wide_derivative,
)
from .signed import SignedWaveletNode
from .wavelet_params import GeluWaveletParams, load_gelu_params

__all__ = ["SpikingGELU"]


class SpikingGELU(SignedWaveletNode):
    r"""Spiking GELU (paper Eq. 4-7), memoryless, signed integer counts.

    .. math::
        Z_{wide}(x) = w_0 x + c\sqrt{x^2+\delta} + b_0 + \sum_{j=1}^{B}\kappa_j H(x/\sigma_j)
        \quad (4)

        s(x) = \mathrm{clip}(R(Z_{wide}(x)/\gamma), -m_G, M_G), \quad \hat y = \gamma s \quad (6)

        m_G = \max(1, \lceil \varepsilon_G/\gamma \rceil), \quad M_G = \lceil y_{max}/\gamma \rceil
        \quad (7)

    with ``R`` the symmetric rounding of Eq. (5), ``w0 = c = 0.5`` and the shipped fitted
    ``B, delta, b0, kappa, sigma`` (``neurons/wavelet_params.json``). ``gamma = 0.1`` gives
    ``m_G = 2``. The forward is an exact table lookup of Eq. (6) (see ``neurons.signed``);
    gradients: straight-through through ``R`` inside ``[-m_G - 1/2, M_G + 1/2]`` times
    :math:`dZ_{wide}/dx`.

    Args:
        gamma: output step (> 0).
        y_max: calibrated positive output bound (> 0) or ``None`` until calibrated.
        step_mode: ``"s"`` or ``"m"`` (memoryless, so both apply the same elementwise map).
        params: wavelet parameters; default the shipped fit.

    Shapes: ``[*] -> [*]``, output dtype = input dtype.
    """

    bound_name = "y_max"
    params_type = GeluWaveletParams
    load_params = staticmethod(load_gelu_params)
    eps = EPS_GELU
    z = staticmethod(z_wide)
    dz = staticmethod(z_wide_derivative)
    counts = staticmethod(spiking_gelu_counts)
    kernel_form = staticmethod(
        lambda p: ((p.w0, p.c, p.delta, p.b0, 0.0, 0.0), p.kappa, (0.0,) * len(p.kappa), p.sigma)
    )
    ann = staticmethod(torch.nn.functional.gelu)
    positive_range_name = "M_g"
    repr_bases = True

    def __init__(
        self,
        gamma: float = 0.1,
        y_max: float | None = None,
        step_mode: str = "s",
        params: GeluWaveletParams | None = None,
    ) -> None:
        super().__init__(gamma=gamma, bound=y_max, step_mode=step_mode, params=params)

    @property
    def y_max(self) -> float | None:
        """Calibrated positive output bound; ``M_G = ceil(y_max / gamma)``."""
        return self._bound

    @y_max.setter
    def y_max(self, value: float) -> None:
        self._set_bound(value)

    #: :math:`m_G` and :math:`M_G`, the largest negative count magnitude and positive count.
    m_g = SignedWaveletNode.negative_range
    M_g = SignedWaveletNode.positive_range
