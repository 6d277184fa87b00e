"""Shared machinery of the signed wavelet neurons (spiking GELU and spiking SiLU).

Both neurons output ``gamma * clip(round(Z(x) / gamma), -m, M)`` for a fixed smooth ``Z``: a
piecewise-constant function of ``x`` with finitely many breakpoints ``b_1 < ... < b_K``, found
once per bound by bisection in float64 from the closed form (Eq. 6 / Eq. 12). The forward pass
evaluates it exactly, at the same cost for any number of wavelet bases B, with a *cell table*:

* **Breakpoints in the working dtype.** ``b'_k`` is the smallest value of the dtype that is
  ``>= b_k``. For every ``x`` of that dtype, ``x >= b'_k <=> x >= b_k``: if ``x >= b_k`` then
  ``x`` is a dtype value ``>= b_k``, hence ``>= b'_k`` (the smallest such); conversely
  ``x >= b'_k >= b_k``. So ``counts[#{k: b'_k <= x}]`` equals the float64 closed form at every
  ``x`` of the dtype.
* **Cells.** The cell of ``x`` is the 16-bit pattern ``c`` of ``x`` rounded to a 16-bit float,
  bfloat16 (7 mantissa bits, few cells, so the hot part of the table stays in L1) or, when two
  breakpoints would share a bfloat16 cell, float16 (10 mantissa bits). Rounding is monotone, so
  every cell is an interval of inputs; each holds at most one ``b'_k`` (checked when the table is
  built). Per cell the table stores the bit pattern ``T_c`` of its breakpoint and the outputs on
  either side, already multiplied by ``gamma``, in the working dtype.
* **Comparison in the integer domain.** With ``u`` the bits of ``x`` as a signed integer,
  ``s = clamp(u - T_c, -1, 0)`` is ``-1`` iff ``u < T_c``. Inside one cell ``u`` and ``T_c`` have
  the same sign bit, so the subtraction cannot overflow; for positive floats the integer order is
  the float order (``s = -1 <=> x < b'``), for negative floats it is reversed, which
  ``T_c = bits(b') + 1`` turns into ``s = -1 <=> x >= b'``. The output is ``values[2 c + s]``
  (``s`` is -1 or 0 whatever ``u`` is, so the index is always in range).

That is seven plain aten ops per element (``copy_`` to the 16-bit float, ``copy_`` to int32,
``index_select``, ``sub``, ``clamp_``, ``add_``, ``index_select``), run on chunks that stay in
cache. NaN inputs fall into the NaN cells, whose values are NaN, so NaN propagates as in MSF;
``+-inf`` give the limits of the output (the closed form itself is NaN there: ``H(inf) =
-inf * 0``). If neither key separates the breakpoints (bounds above ~128 with ``gamma = 0.1``)
the forward falls back to ``torch.bucketize`` on the dtype breakpoints, equally exact and
slower. Every table is checked against the closed form at each breakpoint and its lower
neighbour when it is built.

This torch path serves every device and dtype. CPU float32 / float64 inputs take the fused numba
kernel of :mod:`neurons.kernels` instead: the same function, bit for bit, in one pass (the seven
passes above cost 4-5x ``F.gelu``; the kernel about 1.6-2.2x).

The backward pass is a straight-through estimator through the rounding inside the unclipped
range times the exact derivative of the continuous ``Z``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch

from ._grid import round_up_to
from .base import MultiLevelNode
from .functional import (
    breakpoint_table,
    check_positive,
    negative_count_range,
    positive_count_range,
)
from .kernels import (
    KernelTable,
    _lookup_served,
    build_kernel_table,
    dense_views,
    kernel_lookup,
    kernels_enabled,
    serves,
    wavelet_grad_fused,
)
from .ops import op_key

__all__ = [
    "SignedWaveletNode",
    "CellTable",
    "KEY_DTYPES",
    "build_cell_table",
    "cell_table_lookup",
    "round_up_to",
]

_LOW_PRECISION = (torch.float16, torch.bfloat16)
#: Signed integer dtype with the bit width of each floating dtype (for the bit-pattern view).
_BITS_DTYPE = {
    torch.float64: torch.int64,
    torch.float32: torch.int32,
    torch.float16: torch.int16,
    torch.bfloat16: torch.int16,
}
#: 16-bit float formats whose bit patterns name the cells, in order of preference.
KEY_DTYPES = (torch.bfloat16, torch.float16)
_NUM_CELLS = 1 << 16
#: Elements per chunk of the lookup: the chunk's temporaries (~18 bytes / element) stay in L2.
_CHUNK = 1 << 16


MIN_GAMMA = 1e-3
"""Finest output step gamma of the signed neurons (the breakpoint scan is gamma / 100 fine)."""


@dataclass(frozen=True)
class CellTable:
    """Exact lookup table of a piecewise-constant activation for one (dtype, device).

    Attributes:
        key_dtype: ``torch.bfloat16`` or ``torch.float16``; a cell is one bit pattern of it.
        thresholds: ``[65536]`` signed integers (int64 for float64 inputs, else int32): per cell
            the bit pattern of its breakpoint (``+1`` in negative cells), or 0 / -1 in cells
            without one.
        values: ``[131072]`` outputs (already ``gamma * count``) in the input dtype; cell ``c``
            uses ``values[2c - 1]`` and ``values[2c]``.
        breakpoints: ``[K]`` the breakpoints rounded up to the input dtype (increasing).
    """

    key_dtype: torch.dtype
    thresholds: torch.Tensor
    values: torch.Tensor
    breakpoints: torch.Tensor


def _cells(x: torch.Tensor, key_dtype: torch.dtype) -> torch.Tensor:
    """``[*]`` floating -> ``[*]`` int64: the bit pattern of ``x.to(key_dtype)``, 0..65535."""
    return x.to(key_dtype).view(torch.uint16).to(torch.int64)


def build_cell_table(
    boundaries: torch.Tensor,
    counts: torch.Tensor,
    gamma: float,
    dtype: torch.dtype,
    device: torch.device | str = "cpu",
    key_dtypes: tuple[torch.dtype, ...] = KEY_DTYPES,
) -> CellTable | None:
    """Build the cell table of ``x -> counts[#{k: b_k <= x}] * gamma`` (see the module doc).

    Args:
        boundaries: ``[K]`` float64 increasing breakpoints ``b_k`` (from ``breakpoint_table``).
        counts: ``[K + 1]`` float64 counts left of ``b_1``, between breakpoints, right of ``b_K``.
        gamma: output step.
        dtype: input dtype (float16 / bfloat16 / float32 / float64).
        device: where the table lives (the conversions run there, as in the forward).
        key_dtypes: cell formats to try, in order.

    Returns:
        The table with the first key that puts at most one breakpoint in each cell and none in
        the +0 cell, or ``None`` if no key does.
    """
    if dtype not in _BITS_DTYPE:
        raise TypeError(f"no cell table for dtype {dtype}; expected one of {list(_BITS_DTYPE)}")
    boundaries = boundaries.to(device=device, dtype=torch.float64)
    counts = counts.to(device=device, dtype=torch.float64)
    b = round_up_to(boundaries, dtype)
    for key_dtype in key_dtypes:
        codes = _cells(b, key_dtype)
        if not (bool((codes[1:] == codes[:-1]).any()) or bool((codes == 0).any())):
            break
    else:
        return None
    bits_dtype = torch.int64 if dtype == torch.float64 else torch.int32
    b_bits = b.view(_BITS_DTYPE[dtype]).to(bits_dtype)  # sign-extended bit patterns
    negative = codes >= 0x8000

    # Output values as ``counts.to(dtype) * gamma``: the same float operation as
    # ``step * last_counts``, so the output is exactly step times its integer counts.
    out_values = counts.to(dtype) * gamma
    # A cell without a breakpoint takes the count at its own key value, which lies in the cell
    # (as a real number) while no b'_k does, so the count is constant on the cell.
    all_codes = torch.arange(_NUM_CELLS, device=device, dtype=torch.int32)
    cell_x = all_codes.to(torch.uint16).view(key_dtype).double()
    cell_values = out_values[torch.searchsorted(b.double(), cell_x, right=True)]
    cell_values[torch.isnan(cell_x)] = float("nan")
    values = torch.full((2 * _NUM_CELLS,), float("nan"), device=device, dtype=dtype)
    values[0::2] = cell_values  # values[2c]
    values[1:-1:2] = cell_values[1:]  # values[2c - 1] for c >= 1 (cell 0 never has s = -1)

    thresholds = torch.where(all_codes >= 0x8000, -1, 0).to(bits_dtype)
    thresholds[codes] = torch.where(negative, b_bits + 1, b_bits)
    # s = -1 means x < b' in positive cells and x >= b' in negative cells.
    left, right = out_values[:-1], out_values[1:]
    values[2 * codes - 1] = torch.where(negative, right, left)
    values[2 * codes] = torch.where(negative, left, right)
    return CellTable(key_dtype=key_dtype, thresholds=thresholds, values=values, breakpoints=b)


def cell_table_lookup(x: torch.Tensor, table: CellTable, chunk: int | None = None) -> torch.Tensor:
    """Evaluate ``table`` at ``x``: ``[*] -> [*]``, dtype and device of ``x``, in ``x``'s memory
    format when ``x`` is dense (as the fused kernel does), else contiguous.

    ``chunk``: elements per pass; default 65536 per CPU thread (so each thread's share of every
    op stays in its L2 cache), one pass on other devices.
    """
    x, out, flat, flat_out = dense_views(x)
    n = flat.numel()
    if n == 0:
        return out
    if chunk is None:
        chunk = _CHUNK * torch.get_num_threads() if x.device.type == "cpu" else n
    bits = flat.view(_BITS_DTYPE[x.dtype])
    m = min(n, max(1, chunk))
    key_buf = torch.empty(m, dtype=table.key_dtype, device=x.device)
    cell_buf = torch.empty(m, dtype=torch.int32, device=x.device)
    index_buf = torch.empty(m, dtype=table.thresholds.dtype, device=x.device)
    for start in range(0, n, m):
        stop = min(start + m, n)
        k, c, s = key_buf[: stop - start], cell_buf[: stop - start], index_buf[: stop - start]
        k.copy_(flat[start:stop])
        c.copy_(k.view(torch.uint16))
        torch.index_select(table.thresholds, 0, c, out=s)
        torch.sub(bits[start:stop], s, out=s)
        s.clamp_(-1, 0)
        s.add_(c, alpha=2)
        torch.index_select(table.values, 0, s, out=flat_out[start:stop])
    return out


def cell_table_lookup_traced(x: torch.Tensor, table: CellTable) -> torch.Tensor:
    """:func:`cell_table_lookup` as whole-tensor functional ops, for ``torch.export`` (no
    chunks, no ``out=`` buffers; the same integer arithmetic, so the same outputs)."""
    bits = x.contiguous().view(_BITS_DTYPE[x.dtype]).reshape(-1)
    cells = x.contiguous().to(table.key_dtype).view(torch.uint16).to(torch.int32).reshape(-1)
    side = (bits - torch.index_select(table.thresholds, 0, cells)).clamp(-1, 0)
    index = side + cells.to(side.dtype) * 2
    return torch.index_select(table.values, 0, index).reshape(x.shape)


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
        if serves(x) and grad_output.is_cpu:  # one fused pass instead of ~40 aten ops
            coef, table = node._surrogate_coefficients(x.dtype)
            return wavelet_grad_fused(x, grad_output, coef, table), None
        xc = x.float() if x.dtype in _LOW_PRECISION else x
        z = node.z_fn(xc) / node.gamma
        inside = (z >= node.count_min - 0.5) & (z <= node.count_max + 0.5)
        grad = (node.dz_fn(xc) * inside).to(x.dtype)
        return grad_output * grad, None


class SignedWaveletNode(MultiLevelNode):
    """Base of ``SpikingGELU`` / ``SpikingSiLU``: memoryless, signed counts, table forward.

    A subclass is configuration only: it names its bound (``bound_name``), its wavelet
    parameters (``params_type``, ``load_params``), the noise floor ``eps`` of its negative range
    (Eq. 7 / Eq. 13: ``m = max(1, ceil(eps / gamma))``), the continuous ``Z`` and its derivative
    (``z``, ``dz``), the closed-form counts (``counts``: Eq. 6 / Eq. 12) and the ANN activation it
    replaces (``ann``), all as class attributes. Positive range (Eq. 7 / Eq. 13):
    ``M = ceil(bound / gamma)``.
    """

    #: x range scanned for breakpoints below 0 (the fitted Z is checked constant beyond it).
    scan_x_min: float = -64.0
    #: the parameter dataclass a ``params=`` argument must be, and the loader of the shipped fit.
    params_type: ClassVar[type]
    load_params: ClassVar[Callable[[], object]]
    #: noise floor of the negative range (``EPS_GELU`` / ``EPS_SILU``).
    eps: ClassVar[float]
    #: Z as the fused backward's one form: params -> ((w0, c, delta, b0, relu, use_abs),
    #: kappa, mu, sigma), see the ``wavelet_grad`` kernel of :mod:`neurons._numba`.
    kernel_form: ClassVar[Callable[[object], tuple]]
    #: Z(x, params), dZ/dx(x, params), counts(x, params, gamma, m, M) and the ANN activation.
    z: ClassVar[Callable[..., torch.Tensor]]
    dz: ClassVar[Callable[..., torch.Tensor]]
    counts: ClassVar[Callable[..., torch.Tensor]]
    ann: ClassVar[Callable[[torch.Tensor], torch.Tensor]]
    #: names of the positive range property in messages (``M_g`` / ``M_s``).
    positive_range_name: ClassVar[str] = "M"
    #: whether ``repr`` shows the number of wavelet bases.
    repr_bases: ClassVar[bool] = False

    def __init__(
        self, gamma: float, bound: float | None, step_mode: str, params: object | None = None
    ) -> None:
        if params is not None and not isinstance(params, self.params_type):
            raise TypeError(
                f"params must be {self.params_type.__name__}, got {type(params).__name__}"
            )
        self.params = type(self).load_params() if params is None else params
        super().__init__(step_mode=step_mode)
        self.gamma = check_positive("gamma", gamma)
        if self.gamma < MIN_GAMMA:
            raise ValueError(
                f"gamma={gamma} is below {MIN_GAMMA}, the finest output step the exact lookup "
                "supports (the paper uses 0.1)"
            )
        self._bound: float | None = None
        self._boundaries: torch.Tensor | None = None
        self._counts: torch.Tensor | None = None
        self._tables: dict[tuple[torch.device, torch.dtype], CellTable | torch.Tensor] = {}
        self._kernel_tables: dict[torch.dtype, KernelTable | None] = {}
        self._grad_coefficients: dict[torch.dtype, tuple[np.ndarray, np.ndarray]] = {}
        op_key(self)  # names this neuron to neurons::table_spike under torch.compile
        if bound is not None:
            self._set_bound(bound)

    # the configured maths ----------------------------------------------------------------
    @property
    def negative_range(self) -> int:
        """The largest negative count magnitude m (Eq. 7 / Eq. 13)."""
        return negative_count_range(self.eps, self.gamma)

    @property
    def positive_range(self) -> int:
        """The largest positive count M (Eq. 7 / Eq. 13); undefined until calibrated."""
        if self._bound is None:
            raise AttributeError(
                f"{type(self).__name__}.{self.positive_range_name} is undefined until "
                f"{self.bound_name} is set (calibrate)"
            )
        return positive_count_range(self._bound, self.gamma)

    @property
    def count_min(self) -> int:
        return -self.negative_range

    @property
    def count_max(self) -> int:
        return self.positive_range

    def z_fn(self, x: torch.Tensor) -> torch.Tensor:
        """The continuous approximation Z (Eq. 4 / Eq. 10)."""
        return type(self).z(x, self.params)

    def dz_fn(self, x: torch.Tensor) -> torch.Tensor:
        """dZ/dx, for the straight-through backward."""
        return type(self).dz(x, self.params)

    def _surrogate_coefficients(self, dtype: torch.dtype) -> tuple[np.ndarray, np.ndarray]:
        """``(coef, table)`` of the fused backward (:func:`neurons.kernels.wavelet_grad_fused`)
        in ``dtype``, built on first use and cached until the bound changes: the subclass's Z
        as the kernel's one form, the unclipped range and, for float32, dZ/dx tabulated on a
        grid of step 2**-7 from ``scan_x_min`` to the clip (float64 keeps the closed form)."""
        cached = self._grad_coefficients.get(dtype)
        if cached is None:
            np_dtype = torch.empty((), dtype=dtype).numpy().dtype
            form, kappa, mu, sigma = type(self).kernel_form(self.params)
            z_lo, z_hi = self.count_min - 0.5, self.count_max + 0.5
            ratio = tuple(k / s for k, s in zip(kappa, sigma, strict=True))
            inverse = tuple(1.0 / s for s in sigma)
            grid = self._slope_table(z_lo, z_hi) if dtype == torch.float32 else None
            x_lo, inv_h, x_cut, table = grid or (0.0, 0.0, 0.0, np.empty(0))
            values = (x_lo, inv_h, x_cut, *form, self.gamma, z_lo, z_hi, len(kappa))
            coef = np.asarray((*values, *kappa, *mu, *ratio, *inverse), dtype=np_dtype)
            cached = (coef, np.ascontiguousarray(table, dtype=np_dtype))
            self._grad_coefficients[dtype] = cached
        return cached

    def _slope_table(
        self, z_lo: float, z_hi: float
    ) -> tuple[float, float, float, np.ndarray] | None:
        """``(x_lo, 1/h, x_cut, the one-sided dZ/dx at both ends of each grid interval)`` for
        the float32 backward (layout: the ``wavelet_grad`` kernel of :mod:`neurons._numba`), or
        None where the unclipped range is not one interval ``[x_lo, x_cut]`` of the grid or the
        linear interpolation would be off by more than 1e-4 (then the closed form serves)."""
        h = 2.0**-7
        x_lo = self.scan_x_min
        x_hi = (self.count_max + 1) * self.gamma + 8.0
        xs = torch.arange(int((x_hi - x_lo) / h) + 2, dtype=torch.float64) * h + x_lo
        q = self.z_fn(xs) / self.gamma
        inside = (q >= z_lo) & (q <= z_hi)
        out = int(torch.argmin(inside.to(torch.int8))) if not bool(inside.all()) else -1
        if out < 1 or bool(inside[out:].any()) or not bool(inside[:out].all()):
            return None
        lo, hi = float(xs[out - 1]), float(xs[out])  # the clip lies between: bisect it
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            inside_mid = float(self.z_fn(torch.tensor(mid, dtype=torch.float64))) / self.gamma
            lo, hi = (mid, hi) if inside_mid <= z_hi else (lo, mid)
        ends = xs[: out + 1]
        inner = 1e-9 * h  # one-sided limits at the ends of each interval
        table = torch.stack([self.dz_fn(ends[:-1] + inner), self.dz_fn(ends[1:] - inner)], 1)
        mids = xs[:out] + h / 2
        error = (table.mean(1) - self.dz_fn(mids)).abs().max()
        if not float(error) <= 1e-4:
            return None
        x_cut = float(np.float32(lo)) if np.float32(lo) <= lo else float(np.nextafter(
            np.float32(lo), np.float32(-np.inf)))  # fmt: skip
        return x_lo, 1.0 / h, x_cut, table.flatten().numpy()

    def count_fn(self, x: torch.Tensor) -> torch.Tensor:
        """Closed-form counts (Eq. 6 / Eq. 12) for the current bound."""
        M = positive_count_range(self._bound, self.gamma)  # type: ignore[arg-type]
        return type(self).counts(x, self.params, self.gamma, self.negative_range, M)

    def ann_activation(self, x: torch.Tensor) -> torch.Tensor:
        return type(self).ann(x)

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
        self._drop_tables()
        M = positive_count_range(value, self.gamma)
        x_hi = (M + 1) * self.gamma + 8.0
        # The scan must resolve every breakpoint: 1e-3 for the paper's gamma = 0.1, finer for
        # finer steps (the slopes of Z are below 1.2).
        grid_step = min(1e-3, self.gamma / 100.0)
        boundaries, counts = breakpoint_table(self.count_fn, self.scan_x_min, x_hi, grid_step)
        far = torch.cat(
            [
                -torch.logspace(1, 8, 200, dtype=torch.float64) + self.scan_x_min + 10.0,
                torch.logspace(0, 8, 200, dtype=torch.float64) + x_hi,
            ]
        )
        expected = torch.where(far < 0, counts[0], counts[-1])
        if not torch.equal(self.count_fn(far), expected):
            raise ValueError(
                f"{self._get_name()}: at gamma={self.gamma} the spike counts still change beyond "
                f"[{self.scan_x_min}, {x_hi}] (the expansion's tail crosses rounding thresholds "
                "there), so no exact finite lookup exists; use a larger gamma (the paper uses 0.1)"
            )
        self._boundaries, self._counts = boundaries, counts

    def _table(self, x: torch.Tensor) -> CellTable | torch.Tensor:
        """The cell table for ``x``'s (device, dtype), built on first use and cached on the
        module (dropped when the bound changes or the module moves); where no cell table
        exists, the ``[K]`` breakpoints rounded up to the dtype (for ``bucketize``)."""
        key = (x.device, x.dtype)
        table = self._tables.get(key)
        if table is None:
            assert self._boundaries is not None and self._counts is not None
            table = build_cell_table(self._boundaries, self._counts, self.gamma, x.dtype, x.device)
            if table is None:
                table = round_up_to(self._boundaries.to(x.device), x.dtype)
            self._check_table(table, x.dtype, x.device)
            self._tables[key] = table
        return table

    def _kernel_table(self, dtype: torch.dtype) -> KernelTable | None:
        """The fused CPU kernel's table for ``dtype`` (built, checked and cached on first use),
        or ``None`` where the kernel does not apply (see :mod:`neurons.kernels`)."""
        if dtype not in self._kernel_tables:
            assert self._boundaries is not None and self._counts is not None
            table = None
            if dtype in (torch.float32, torch.float64):
                table = build_kernel_table(self._boundaries, self._counts, self.gamma, dtype)
            if table is not None:
                self._check_table(table, dtype, torch.device("cpu"))
            self._kernel_tables[dtype] = table
        return self._kernel_tables[dtype]

    def _drop_tables(self) -> None:
        self._tables = {}
        self._kernel_tables = {}
        self._grad_coefficients: dict[torch.dtype, tuple[np.ndarray, np.ndarray]] = {}

    def _check_table(self, table: CellTable | KernelTable | torch.Tensor, dtype, device) -> None:
        """Compare the lookup with the closed form at every breakpoint and its lower neighbour
        (in ``dtype``) and at 0, and with the limits at +-inf (where the closed form is NaN:
        ``H(inf) = -inf * 0``): the table is exact there or this raises ``RuntimeError``."""
        assert self._counts is not None
        b = table.breakpoints if isinstance(table, (CellTable, KernelTable)) else table
        zero = torch.zeros(1, dtype=dtype, device=device)
        probe = torch.cat([b, torch.nextafter(b, torch.full_like(b, float("-inf"))), zero])
        infs = torch.tensor([float("-inf"), float("inf")], dtype=dtype, device=device)
        got = self._evaluate(torch.cat([probe, infs]), table)
        want = (
            torch.cat([self.count_fn(probe.double()), self._counts[[0, -1]].to(device)]).to(dtype)
            * self.gamma
        )
        if not torch.equal(got, want):
            bad = torch.cat([probe, infs])[got != want][:5].tolist()
            raise RuntimeError(
                f"{self._get_name()}: the {dtype} lookup table disagrees with the closed form "
                f"at x = {bad}; please report this with the wavelet parameters and bound"
            )

    def _evaluate(
        self, x: torch.Tensor, table: CellTable | KernelTable | torch.Tensor
    ) -> torch.Tensor:
        if isinstance(table, KernelTable):
            return kernel_lookup(x, table)
        if isinstance(table, CellTable):
            if torch.compiler.is_exporting():  # a chunk loop would unroll into the graph
                return cell_table_lookup_traced(x, table)
            return cell_table_lookup(x, table)
        # Fallback: bucketize on the dtype breakpoints (exact by the same rounding argument).
        assert self._counts is not None
        values = self._counts.to(device=x.device, dtype=x.dtype) * self.gamma
        out = values[torch.bucketize(x.contiguous(), table, right=True)]
        return out.masked_fill_(torch.isnan(x), float("nan"))

    def _lookup(self, x: torch.Tensor) -> torch.Tensor:
        table = self._served_table(x)
        return _lookup_served(x, table) if table is not None else self._evaluate(x, self._table(x))

    def _served_table(self, x: torch.Tensor) -> KernelTable | None:
        """The fused kernel's table if it takes ``x`` (:func:`serves`), else ``None``."""
        return self._kernel_table(x.dtype) if serves(x) else None

    def prepare_tables(self, dtype: torch.dtype = torch.float32, device="cpu") -> None:
        """Build (and check) the torch-path table for ``dtype`` on ``device`` now, as
        ``torch.export`` needs: building it inside a traced graph would branch on data."""
        if self._boundaries is not None:
            self._table(torch.empty(0, dtype=dtype, device=device))

    def uses_kernel(self, dtype: torch.dtype = torch.float32) -> bool:
        """Whether CPU inputs of ``dtype`` take the fused numba kernel (:mod:`neurons.kernels`)."""
        return kernels_enabled() and self._kernel_table(dtype) is not None

    def uses_cell_table(self, dtype: torch.dtype = torch.float32, device="cpu") -> bool:
        """Whether inputs of ``dtype`` on ``device`` take the fast cell-table path (``False``:
        the exact ``bucketize`` fallback, when two breakpoints share even a float16 cell)."""
        return isinstance(self._table(torch.empty(0, dtype=dtype, device=device)), CellTable)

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
        if torch.compiler.is_compiling():
            out = self._compiled_forward(x)
            if out is not None:
                return out
        table = self._direct_table(x)
        out = _lookup_served(x, table) if table is not None else super().forward(x)
        if not self.calibrating:
            self._keep_output(out)
        return out

    def _compiled_spike(self, x: torch.Tensor) -> torch.Tensor:
        return torch.ops.neurons.table_spike(x, self._op_key)

    def __setstate__(self, state: dict) -> None:
        # A copy (deepcopy, pickle) is another neuron: it gets its own operator key.
        super().__setstate__(state)
        op_key(self, fresh=True)

    def _direct_table(self, x: object) -> KernelTable | None:
        """The kernel table when ``x`` can go straight to the fused kernel, else ``None``.

        That is a calibrated single-step inference (no graph to build, no voltage sequence to
        store) on a tensor the kernels serve: the node is memoryless, so SpikingJelly's step
        plumbing (five more Python calls per forward) would pass ``x`` through unchanged. A
        subclass that overrides ``single_step_forward``, ``_spike`` or ``_lookup`` should
        override this to return ``None``.
        """
        if self.calibrating or self.step_mode != "s" or self.store_v_seq or self.bound is None:
            return None
        if not isinstance(x, torch.Tensor) or (x.requires_grad and torch.is_grad_enabled()):
            return None
        return self._served_table(x)

    def _apply(self, fn: Callable, *args, **kwargs):  # noqa: D102
        self._drop_tables()
        return super()._apply(fn, *args, **kwargs)

    def extra_repr(self) -> str:
        bound = "None" if self._bound is None else f"{self._bound:.6g}"
        counts = "None" if self._bound is None else f"[{self.count_min}, {self.count_max}]"
        return (
            f"gamma={self.gamma}, {self.bound_name}={bound}, counts={counts}, "
            f"step_mode={self.step_mode}"
        ) + (f", B={self.params.num_bases}" if self.repr_bases else "")
