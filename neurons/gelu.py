r"""Spiking GELU, the signed multi-synaptic replacement of GELU in the attention MLPs (Eq. 4-7)."""

from __future__ import annotations

import torch

from .functional import (
    EPS_GELU,
    negative_count_range,
    positive_count_range,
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

    def __init__(
        self,
        gamma: float = 0.1,
        y_max: float | None = None,
        step_mode: str = "s",
        params: GeluWaveletParams | None = None,
    ) -> None:
        if params is not None and not isinstance(params, GeluWaveletParams):
            raise TypeError(f"params must be GeluWaveletParams, got {type(params).__name__}")
        self.params = load_gelu_params() if params is None else params
        super().__init__(gamma=gamma, bound=y_max, step_mode=step_mode)

    @property
    def y_max(self) -> float | None:
        """Calibrated positive output bound; ``M_G = ceil(y_max / gamma)``."""
        return self._bound

    @y_max.setter
    def y_max(self, value: float) -> None:
        self._set_bound(value)

    @property
    def m_g(self) -> int:
        """:math:`m_G`, the largest negative count magnitude."""
        return negative_count_range(EPS_GELU, self.gamma)

    @property
    def M_g(self) -> int:
        """:math:`M_G`, the largest positive count."""
        if self._bound is None:
            raise AttributeError("SpikingGELU.M_g is undefined until y_max is set (calibrate)")
        return positive_count_range(self._bound, self.gamma)

    @property
    def count_min(self) -> int:
        return -self.m_g

    @property
    def count_max(self) -> int:
        return self.M_g

    def _positive_range(self, bound: float) -> int:
        return positive_count_range(bound, self.gamma)

    def z_fn(self, x: torch.Tensor) -> torch.Tensor:
        return z_wide(x, self.params)

    def dz_fn(self, x: torch.Tensor) -> torch.Tensor:
        return z_wide_derivative(x, self.params)

    def count_fn(self, x: torch.Tensor) -> torch.Tensor:
        M = positive_count_range(self._bound, self.gamma)  # type: ignore[arg-type]
        return spiking_gelu_counts(x, self.params, self.gamma, self.m_g, M)

    def ann_activation(self, x: torch.Tensor) -> torch.Tensor:
        return torch.nn.functional.gelu(x)

    def extra_repr(self) -> str:
        return super().extra_repr() + f", B={self.params.num_bases}"
