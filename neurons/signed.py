"""Shared machinery of the signed wavelet neurons (spiking GELU and spiking SiLU).

Both neurons output ``gamma * clip(round(Z(x) / gamma), -m, M)`` for a fixed smooth ``Z``: a
piecewise-constant function of ``x`` with finitely many breakpoints. The forward pass evaluates
it exactly as a lookup (``bucketize`` on the breakpoints, found once per bound by bisection in
float64 from the closed form), which costs the same for any number of wavelet bases B; the
closed forms stay available in ``neurons.functional`` and the tests check both agree. The
backward pass is a straight-through estimator through the rounding inside the unclipped range
times the exact derivative of the continuous ``Z``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from .base import MultiLevelNode
from .functional import breakpoint_table, check_positive

__all__ = ["SignedWaveletNode"]

_LOW_PRECISION = (torch.float16, torch.bfloat16)


class _TableSpike(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, node):  # noqa: D102
        ctx.save_for_backward(x)
        ctx.node = node
        return node._lookup(x)

    @staticmethod
    def backward(ctx, grad_output):  # noqa: D102
        (x,) = ctx.saved_tensors
        node = ctx.node
        xc = x.float() if x.dtype in _LOW_PRECISION else x
        z = node.z_fn(xc) / node.gamma
        inside = (z >= node.count_min - 0.5) & (z <= node.count_max + 0.5)
        grad = (node.dz_fn(xc) * inside).to(x.dtype)
        return grad_output * grad, None


class SignedWaveletNode(MultiLevelNode):
    """Base of ``SpikingGELU`` / ``SpikingSiLU``: memoryless, signed counts, table forward."""

    #: x range scanned for breakpoints below 0 (the fitted Z is checked constant beyond it).
    scan_x_min: float = -64.0

    def __init__(self, gamma: float, bound: float | None, step_mode: str) -> None:
        super().__init__(step_mode=step_mode)
        self.gamma = check_positive("gamma", gamma)
        self._bound: float | None = None
        self._boundaries: torch.Tensor | None = None
        self._counts: torch.Tensor | None = None
        self._tables: dict[tuple[torch.device, torch.dtype], tuple[torch.Tensor, torch.Tensor]] = {}
        if bound is not None:
            self._set_bound(bound)

    # subclasses: z_fn, dz_fn, count_fn, negative range ----------------------------------
    def z_fn(self, x: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def dz_fn(self, x: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def count_fn(self, x: torch.Tensor) -> torch.Tensor:
        """Closed-form counts (Eq. 6 / Eq. 12) for the current bound."""
        raise NotImplementedError

    def _positive_range(self, bound: float) -> int:
        raise NotImplementedError

    # bounds and tables -------------------------------------------------------------------
    @property
    def bound(self) -> float | None:
        return self._bound

    @property
    def step(self) -> float:
        """The output quantisation step gamma."""
        return self.gamma

    def _set_bound(self, value: float) -> None:
        value = check_positive(self.bound_name, value)
        self._bound = value
        self._tables = {}
        M = self._positive_range(value)
        x_hi = (M + 1) * self.gamma + 8.0
        boundaries, counts = breakpoint_table(self.count_fn, self.scan_x_min, x_hi)
        far = torch.cat(
            [
                -torch.logspace(1, 8, 200, dtype=torch.float64) + self.scan_x_min + 10.0,
                torch.logspace(0, 8, 200, dtype=torch.float64) + x_hi,
            ]
        )
        expected = torch.where(far < 0, counts[0], counts[-1])
        if not torch.equal(self.count_fn(far), expected):
            raise RuntimeError(
                f"{self._get_name()}: the wavelet parameters give counts that are not constant "
                f"outside [{self.scan_x_min}, {x_hi}]; refit them (python -m neurons.fitting)"
            )
        self._boundaries, self._counts = boundaries, counts

    def _table(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        key = (x.device, x.dtype)
        table = self._tables.get(key)
        if table is None:
            assert self._boundaries is not None and self._counts is not None
            bdtype = torch.float32 if x.dtype in _LOW_PRECISION else x.dtype
            boundaries = self._boundaries.to(device=x.device, dtype=bdtype)
            values = self._counts.to(device=x.device, dtype=x.dtype) * self.gamma
            table = (boundaries, values)
            self._tables[key] = table
        return table

    def _lookup(self, x: torch.Tensor) -> torch.Tensor:
        boundaries, values = self._table(x)
        xb = x.float() if x.dtype in _LOW_PRECISION else x
        idx = torch.bucketize(xb, boundaries, right=True)
        return values[idx]

    @property
    def num_breakpoints(self) -> int:
        """Number of input values at which the output changes (size of the lookup table - 1)."""
        return 0 if self._boundaries is None else int(self._boundaries.numel())

    # forward -----------------------------------------------------------------------------
    def _spike(self, x: torch.Tensor) -> torch.Tensor:
        if torch.is_grad_enabled() and x.requires_grad:
            return _TableSpike.apply(x, self)
        return self._lookup(x.detach())

    def single_step_functional_forward(self, inputs, states, **kwargs):  # noqa: D102
        return (self._spike(inputs[0]),), states

    def multi_step_functional_forward(self, inputs, states, **kwargs):  # noqa: D102
        # Memoryless: every time step is the same elementwise map.
        return (self._spike(inputs[0]),), states

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = super().forward(x)
        if not self.calibrating:
            self._keep_output(out)
        return out

    def _apply(self, fn: Callable, *args, **kwargs):  # noqa: D102
        self._tables = {}
        return super()._apply(fn, *args, **kwargs)

    def extra_repr(self) -> str:
        bound = "None" if self._bound is None else f"{self._bound:.6g}"
        counts = "None" if self._bound is None else f"[{self.count_min}, {self.count_max}]"
        return (
            f"gamma={self.gamma}, {self.bound_name}={bound}, counts={counts}, "
            f"step_mode={self.step_mode}"
        )
