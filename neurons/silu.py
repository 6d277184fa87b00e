r"""Spiking SiLU, tail-corrected wavelet (TCW) form, replacing SiLU in the FPN (Eq. 8-13)."""

from __future__ import annotations

import torch

from .functional import (
    EPS_SILU,
    negative_count_range,
    positive_count_range,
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

    def __init__(
        self,
        gamma: float = 0.1,
        x_max: float | None = None,
        step_mode: str = "s",
        params: SiluWaveletParams | None = None,
    ) -> None:
        if params is not None and not isinstance(params, SiluWaveletParams):
            raise TypeError(f"params must be SiluWaveletParams, got {type(params).__name__}")
        self.params = load_silu_params() if params is None else params
        super().__init__(gamma=gamma, bound=x_max, step_mode=step_mode)

    @property
    def x_max(self) -> float | None:
        """Calibrated positive output bound; ``M_S = ceil(x_max / gamma)``."""
        return self._bound

    @x_max.setter
    def x_max(self, value: float) -> None:
        self._set_bound(value)

    @property
    def m_s(self) -> int:
        """:math:`m_S`, the largest negative count magnitude."""
        return negative_count_range(EPS_SILU, self.gamma)

    @property
    def M_s(self) -> int:
        """:math:`M_S`, the largest positive count."""
        if self._bound is None:
            raise AttributeError("SpikingSiLU.M_s is undefined until x_max is set (calibrate)")
        return positive_count_range(self._bound, self.gamma)

    @property
    def count_min(self) -> int:
        return -self.m_s

    @property
    def count_max(self) -> int:
        return self.M_s

    def _positive_range(self, bound: float) -> int:
        return positive_count_range(bound, self.gamma)

    def z_fn(self, x: torch.Tensor) -> torch.Tensor:
        return z_tcw(x, self.params)

    def dz_fn(self, x: torch.Tensor) -> torch.Tensor:
        return z_tcw_derivative(x, self.params)

    def count_fn(self, x: torch.Tensor) -> torch.Tensor:
        M = positive_count_range(self._bound, self.gamma)  # type: ignore[arg-type]
        return spiking_silu_counts(x, self.params, self.gamma, self.m_s, M)

    def ann_activation(self, x: torch.Tensor) -> torch.Tensor:
        return torch.nn.functional.silu(x)
