r"""Offline fitting of the wavelet parameters of spiking GELU (Eq. 4) and spiking SiLU (Eq. 11).

Run ``python -m neurons.fitting`` to refit, print the approximation errors and rewrite the shipped
``neurons/wavelet_params.json`` (atomically). Fits are deterministic (fixed seeds, multi-start).

GELU (Eq. 4), constraints of the paper: ``w0 = c = 0.5`` (exact asymptotic slopes), ``b0`` near 0.
Extra constraints, and why:

* ``|b0| <= 0.005``: ``Z_wide(x) - GELU(x) -> b0`` as ``x -> -inf``, so ``b0`` *is* the error on
  the tail beyond the fitting range; with the looser bound 0.05 (tried first) the fit parks b0 at
  -0.05 = -gamma/2, which makes large negative inputs fire -1 spikes.
* The fit runs on [0, 48] (not only [0, 16]) and ``sigma_j <= 30``: the sqrt term leaves a
  ``delta / (4|x|)`` tail that only a wide hat can cancel, and a hat fitted on [0, 16] alone turns
  negative just outside it (H < 0 for |u| > 1), giving errors of several 1e-2 and spurious spikes
  near |x| = 37. Fitting on [0, 48] keeps the error bounded on the whole line.
* ``delta > 0`` and ``sigma_j > 0`` by log-parameterisation.

Choice of B (max |Z_wide - GELU| on [-16, 16], measured with this module under the constraints
above, best of 8 deterministic starts):

=====  ===========================================
B      max error
=====  ===========================================
3      1.3e-2  (misses the 5e-3 target)
4      5.5e-3  (misses it narrowly)
5      2.5e-3  (shipped; also 2.5e-3 on [-48, 48], 5.0e-3 on [-1000, 1000])
=====  ===========================================

We ship **B = 5**, the smallest B that meets 5e-3 (with a 2x margin), i.e. far below the
quantisation error gamma/2 = 0.05. B costs nothing at inference: the neuron evaluates its
piecewise-constant output with a breakpoint table (see ``neurons.signed``), so only the backward
pass evaluates the B bases. The fit minimises a least-squares error then refines toward minimax
with L^p objectives (p = 4 ... 32) (the error is even in x because ``0.5*x*erf(x/sqrt 2)`` and the
hats are even, so [0, 48] covers [-48, 48]).

SiLU TCW residual (Eq. 11): B = 3, ``r_hat(0) = 0`` exactly by eliminating ``kappa_3``
(``kappa_3 = -(kappa_1 H(-mu_1/sigma_1) + kappa_2 H(-mu_2/sigma_2)) / H(-mu_3/sigma_3)``),
``sigma_j > 0`` by log-parameterisation, objective the L2 integral of Eq. (11) on [0, 16]
(trapezoid grid). The L2 optimum already meets max |r_hat - r| <= 1e-3 (measured 7.7e-4).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from scipy.optimize import least_squares
from scipy.special import erf, expit

from .functional import tcw_residual, z_wide
from .wavelet_params import GeluWaveletParams, SiluWaveletParams

__all__ = [
    "fit_gelu",
    "fit_silu",
    "gelu_max_error",
    "silu_max_error",
    "write_params",
    "main",
]

_GELU_B0_MAX = 0.005
_GELU_SIGMA_MAX = 30.0
_GELU_FIT_RANGE = 48.0
_GELU_SIGMA_MIN = 0.05


def _np_hat(u: np.ndarray) -> np.ndarray:
    u2 = u * u
    return (1.0 - u2) * np.exp(-0.5 * u2)


def gelu_max_error(params: GeluWaveletParams, x_max: float = 16.0, num: int = 64001) -> float:
    """max |Z_wide(x) - GELU(x)| on ``[-x_max, x_max]`` evaluated with ``neurons.functional``."""
    x = torch.linspace(-x_max, x_max, num, dtype=torch.float64)
    return float((z_wide(x, params) - torch.nn.functional.gelu(x)).abs().max())


def silu_max_error(params: SiluWaveletParams, u_max: float = 16.0, num: int = 32001) -> float:
    """max |r_hat(u) - r(u)| on ``[0, u_max]``, ``r(u) = -u sigmoid(-u)``."""
    u = torch.linspace(0.0, u_max, num, dtype=torch.float64)
    return float((tcw_residual(u, params) + u * torch.sigmoid(-u)).abs().max())


def _gelu_model(p: np.ndarray, B: int, x: np.ndarray) -> np.ndarray:
    z = 0.5 * np.sqrt(x * x + np.exp(p[0])) + p[1]
    for j in range(B):
        z = z + p[2 + j] * _np_hat(x / np.exp(p[2 + B + j]))
    return z


def fit_gelu(B: int = 5, num_starts: int = 8, seed: int = 0) -> GeluWaveletParams:
    """Fit Eq. (4) with ``B`` bases under the constraints in the module docstring."""
    x = np.linspace(0.0, _GELU_FIT_RANGE, 4801)
    target = 0.5 * x * erf(x / math.sqrt(2.0))
    lo = [-10.0, -_GELU_B0_MAX] + [-5.0] * B + [math.log(_GELU_SIGMA_MIN)] * B
    hi = [5.0, _GELU_B0_MAX] + [5.0] * B + [math.log(_GELU_SIGMA_MAX)] * B
    rng = np.random.default_rng(seed)
    best: tuple[float, np.ndarray] | None = None
    for _ in range(num_starts):
        p = np.concatenate(
            [
                [math.log(rng.uniform(0.1, 2.0)), 0.0],
                rng.normal(0.0, 0.1, B),
                np.log(rng.uniform(0.3, 3.0, B)),
            ]
        )
        p = least_squares(lambda q: _gelu_model(q, B, x) - target, p, bounds=(lo, hi)).x
        for power in (4, 8, 16, 32):
            scale = np.abs(_gelu_model(p, B, x) - target).max()

            def lp(q: np.ndarray, power: int = power, scale: float = scale) -> np.ndarray:
                d = (_gelu_model(q, B, x) - target) / scale
                return np.sign(d) * np.abs(d) ** (power / 2)

            p = least_squares(lp, p, bounds=(lo, hi)).x
        err = float(np.abs(_gelu_model(p, B, x) - target).max())
        if best is None or err < best[0]:
            best = (err, p)
    assert best is not None
    p = best[1]
    return GeluWaveletParams(
        delta=float(np.exp(p[0])),
        b0=float(p[1]),
        kappa=tuple(float(v) for v in p[2 : 2 + B]),
        sigma=tuple(float(v) for v in np.exp(p[2 + B :])),
    )


def _silu_unpack(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    mu = p[2:5]
    sigma = np.exp(p[5:8])
    h0 = _np_hat(-mu / sigma)
    kappa3 = -(p[0] * h0[0] + p[1] * h0[1]) / h0[2]  # r_hat(0) = 0 (Eq. 11 constraint)
    return np.array([p[0], p[1], kappa3]), mu, sigma


def _silu_model(p: np.ndarray, u: np.ndarray) -> np.ndarray:
    kappa, mu, sigma = _silu_unpack(p)
    return sum(kappa[j] * _np_hat((u - mu[j]) / sigma[j]) for j in range(3))


def fit_silu(num_starts: int = 40, seed: int = 1) -> SiluWaveletParams:
    """Fit Eq. (11): B = 3, L2 on [0, 16], ``r_hat(0) = 0`` exactly, ``sigma_j > 0``."""
    u = np.linspace(0.0, 16.0, 1601)
    w = np.full_like(u, math.sqrt(u[1] - u[0]))  # trapezoid weights: sum of squares ~ integral
    w[0] = w[-1] = w[0] / math.sqrt(2.0)
    r = -u * expit(-u)
    rng = np.random.default_rng(seed)
    best: tuple[float, np.ndarray] | None = None
    with np.errstate(all="ignore"):
        for _ in range(num_starts):
            p0 = np.concatenate(
                [rng.normal(0.0, 0.5, 2), rng.uniform(-2.0, 5.0, 3), np.log(rng.uniform(0.2, 4, 3))]
            )
            if abs(_np_hat(-p0[4] / np.exp(p0[7]))) < 0.2:  # kappa_3 elimination ill-posed
                continue
            res = least_squares(lambda q: w * (_silu_model(q, u) - r), p0, max_nfev=2000)
            if not np.all(np.isfinite(res.x)):
                continue
            cost = float(res.cost)
            if math.isfinite(cost) and (best is None or cost < best[0]):
                best = (cost, res.x)
    if best is None:
        raise RuntimeError("SiLU fit: no start converged")
    kappa, mu, sigma = _silu_unpack(best[1])
    return SiluWaveletParams(kappa=tuple(kappa), mu=tuple(mu), sigma=tuple(sigma))


def write_params(path: Path, gelu: GeluWaveletParams, silu: SiluWaveletParams) -> None:
    """Write both parameter sets as JSON, atomically (tmp file + ``os.replace``)."""
    g = asdict(gelu)
    payload = {
        "generated_by": "python -m neurons.fitting",
        "gelu": {k: g[k] for k in ("delta", "b0", "kappa", "sigma", "w0", "c")}
        | {"max_abs_error_on_[-16,16]": gelu_max_error(gelu)},
        "silu": asdict(silu) | {"max_abs_error_on_[0,16]": silu_max_error(silu)},
    }
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(payload, f, indent=2)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def main(argv: list[str] | None = None) -> None:
    """Refit, print errors (per B for GELU), and rewrite the shipped parameters."""
    parser = argparse.ArgumentParser(prog="python -m neurons.fitting", description=__doc__)
    parser.add_argument("--gelu-bases", type=int, default=5)
    parser.add_argument("--scan", action="store_true", help="also report GELU errors, B=3..5")
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("wavelet_params.json"))
    parser.add_argument("--dry-run", action="store_true", help="print errors, write nothing")
    args = parser.parse_args(argv)
    if args.scan:
        for B in (3, 4, 5):
            print(f"GELU B={B}: max|Z_wide-GELU| on [-16,16] = {gelu_max_error(fit_gelu(B)):.3e}")
    gelu = fit_gelu(args.gelu_bases)
    silu = fit_silu()
    print(f"GELU B={gelu.num_bases}: {gelu}")
    print(f"  max|Z_wide - GELU| on [-16,16] = {gelu_max_error(gelu):.3e} (target 5e-3)")
    print(f"SiLU B=3: {silu}")
    print(f"  max|r_hat - r| on [0,16] = {silu_max_error(silu):.3e} (target 1e-3)")
    print(f"  r_hat(0) = {float(tcw_residual(torch.zeros(1, dtype=torch.float64), silu)):.3e}")
    if not args.dry_run:
        write_params(args.out, gelu, silu)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
