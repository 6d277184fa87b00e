"""Wavelet parameters of the spiking GELU (Eq. 4) and spiking SiLU (Eq. 9), shipped as JSON.

The constants in ``wavelet_params.json`` are produced by ``python -m neurons.fitting`` (which also
prints the approximation errors); this module only loads and validates them, so importing the
neurons never needs scipy.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib import resources

__all__ = ["GeluWaveletParams", "SiluWaveletParams", "load_gelu_params", "load_silu_params"]

_PARAMS_FILE = "wavelet_params.json"


def _check_finite(name: str, values: tuple[float, ...]) -> None:
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {values}")


@dataclass(frozen=True)
class GeluWaveletParams:
    """Parameters of ``Z_wide`` (Eq. 4).

    ``Z_wide(x) = w0*x + c*sqrt(x^2 + delta) + b0 + sum_j kappa_j H(x/sigma_j)``;

    ``w0 = c = 0.5`` fix the asymptotic slopes to GELU's (1 at +inf, 0 at -inf).
    """

    delta: float
    b0: float
    kappa: tuple[float, ...]
    sigma: tuple[float, ...]
    w0: float = 0.5
    c: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, "kappa", tuple(float(k) for k in self.kappa))
        object.__setattr__(self, "sigma", tuple(float(s) for s in self.sigma))
        if len(self.kappa) != len(self.sigma) or not self.kappa:
            raise ValueError(
                f"kappa and sigma must have the same length B >= 1, got {len(self.kappa)} "
                f"and {len(self.sigma)}"
            )
        _check_finite("kappa", self.kappa)
        _check_finite("sigma", self.sigma)
        _check_finite("delta/b0/w0/c", (self.delta, self.b0, self.w0, self.c))
        if self.delta <= 0:
            raise ValueError(f"delta must be > 0, got {self.delta}")
        if any(s <= 0 for s in self.sigma):
            raise ValueError(f"sigma must all be > 0, got {self.sigma}")

    @property
    def num_bases(self) -> int:
        """B, the number of Mexican-hat bases."""
        return len(self.kappa)


@dataclass(frozen=True)
class SiluWaveletParams:
    """Parameters of the TCW residual (Eq. 9): ``sum_j kappa_j H((u - mu_j)/sigma_j)``."""

    kappa: tuple[float, ...]
    mu: tuple[float, ...]
    sigma: tuple[float, ...]

    def __post_init__(self) -> None:
        for name in ("kappa", "mu", "sigma"):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
            _check_finite(name, getattr(self, name))
        if not (len(self.kappa) == len(self.mu) == len(self.sigma)) or not self.kappa:
            raise ValueError(
                f"kappa, mu and sigma must have the same length B >= 1, got "
                f"{len(self.kappa)}, {len(self.mu)}, {len(self.sigma)}"
            )
        if any(s <= 0 for s in self.sigma):
            raise ValueError(f"sigma must all be > 0, got {self.sigma}")

    @property
    def num_bases(self) -> int:
        """B, the number of Mexican-hat bases."""
        return len(self.kappa)


def _load() -> dict:
    text = resources.files("neurons").joinpath(_PARAMS_FILE).read_text(encoding="utf-8")
    return json.loads(text)


def load_gelu_params() -> GeluWaveletParams:
    """The shipped spiking-GELU parameters (fitted by ``python -m neurons.fitting``)."""
    d = _load()["gelu"]
    return GeluWaveletParams(
        delta=d["delta"], b0=d["b0"], kappa=tuple(d["kappa"]), sigma=tuple(d["sigma"])
    )


def load_silu_params() -> SiluWaveletParams:
    """The shipped spiking-SiLU TCW parameters, one set shared by all SiLU sites."""
    d = _load()["silu"]
    return SiluWaveletParams(kappa=tuple(d["kappa"]), mu=tuple(d["mu"]), sigma=tuple(d["sigma"]))
