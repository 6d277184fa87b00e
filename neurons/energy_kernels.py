"""Fused CPU kernels (numba) of the energy profiler: the level histogram of a spike tensor and
its per-position cost map, in one pass each (threads and exactness as in :mod:`neurons.kernels`).
"""

from __future__ import annotations

import numpy as np
import torch

from .kernels import (
    _compiled,
    _dense,
    _float_word,
    _is_dense,
    _pass,
    _tensor_words,
    _threads,
    serves,
    serves_step,
)

__all__ = ["count_histogram_fused", "grid_histogram_fused", "spike_cost_map"]


def count_histogram_fused(counts: torch.Tensor, count_min: int, count_max: int):
    """``(histogram, outside)`` of integer-valued ``counts`` in one pass: int64
    ``[count_max - count_min + 1]`` elements per level, and a 0-dim int64 count of the elements
    outside the range (NaN included). Needs ``serves(counts)``."""
    if not serves(counts):
        raise ValueError("count_histogram_fused needs a plain CPU float32/float64 tensor")
    x = _dense(counts)  # read only: no output tensor
    bins = count_max - count_min + 2  # the last one collects the outside elements
    rows = _threads(x.numel())  # one per thread, summed
    hist = torch.zeros(rows, bins, dtype=torch.int64)
    low = _float_word(count_min, torch.float64)
    _pass("histogram", x, low, 0, *_tensor_words(hist), bins, 0, threads=rows)
    full = hist.sum(dim=0)
    return full[:-1], full[-1]


def grid_histogram_fused(values: torch.Tensor, step: float, count_min: int, count_max: int):
    """``(histogram, outside, off_grid)`` of the counts ``round(values / step)`` in one pass:
    int64 ``[count_max - count_min + 1]`` elements per level, a 0-dim count of the elements
    whose count lies outside the range, and one of the elements that are not ``step`` times an
    integer (``round(v / step) * step != v`` in the values' dtype; NaN included). Needs
    ``serves_step(values, step)``."""
    if not serves_step(values, step):
        raise ValueError(
            "grid_histogram_fused needs a plain CPU float32/float64 tensor and a number step"
        )
    return _grid_histogram_served(values, step, count_min, count_max)


def _grid_histogram_served(values: torch.Tensor, step: float, count_min: int, count_max: int):
    """:func:`grid_histogram_fused` where ``serves_step`` was checked. The per-thread rows are
    a numpy array (summing a tiny torch tensor costs more than the pass over a small input)."""
    x = _dense(values.detach())
    bins = count_max - count_min + 3
    rows = _threads(x.numel())
    hist = np.zeros((rows, 4, bins), dtype=np.int64)  # four per thread (see the kernel)
    low = _float_word(count_min, torch.float64)
    step_word = _float_word(step, x.dtype)
    _pass(
        "grid_histogram", x, step_word, 0, low, 0, hist.ctypes.data, hist.size, 4 * bins, 0,
        threads=rows,
    )  # fmt: skip
    full = torch.from_numpy(hist.sum(axis=(0, 1)))
    return full[:-2], full[-2], full[-1]


def spike_cost_map(
    values: torch.Tensor, step: float, level_max: int, popcount: bool
) -> torch.Tensor | None:
    """The energy counter's per-position cost of a 4-D spike tensor ``[N, C, H, W]`` in one
    pass (any dense memory format, CPU float32/float64): ``S[h, w] = Σ_{batch, channel} c(n)``
    (int64 ``[H, W]``) with ``n = round(values / step)`` and ``c(n) = popcount(min(|n|,
    level_max))`` or ``min(|n|, level_max)``. None where it does not serve (another dtype,
    device or rank, a gapped layout, counts beyond 2**24, numba missing): the caller then takes
    torch ops.
    """
    if values.dim() != 4 or not serves_step(values, step) or not _is_dense(values):
        return None
    kernels = _compiled()
    if kernels is None or not 0 <= level_max < 1 << 24:
        return None
    x = values.detach()
    if x.is_neg():
        x = x.resolve_neg()
    # memory order, outermost first (a size-1 dimension may have any stride: put it outside)
    order = sorted(range(4), key=lambda d: (x.shape[d] != 1, -x.stride(d), d))
    weight = {0: 0, 1: 0, 2: x.shape[3], 3: 1}
    memory = x.as_strided((x.numel(),), (1,)).numpy()
    sizes = np.array([x.shape[d] for d in order], dtype=np.int64)
    mult = np.array([weight[d] for d in order], dtype=np.int64)
    out = np.zeros(x.shape[2] * x.shape[3], dtype=np.int64)
    kernels.cost_map(memory, sizes, memory.dtype.type(step), level_max, popcount, mult, out)
    return torch.from_numpy(out).reshape(x.shape[2], x.shape[3])
