r"""The dense descriptors of the compiled networks in one pass: bilinear ×cell, then L2-normalised.

:func:`~neurofeat.models.heads.dense_descriptors` upsamples the cell descriptors
``[B, D, Hc, Wc]`` bilinearly (``align_corners=False``) and divides each full-resolution vector
by its norm plus ``eps``:

.. math::
    d(y, x) = \sum_{i, j \in \{0, 1\}} w^y_i\, w^x_j\, d_c(y_i, x_j), \qquad
    \hat d(y, x) = \frac{d(y, x)}{\lVert d(y, x) \rVert_2 + \epsilon}

with the source row :math:`s_y = \max(0, (y + 1/2)/\text{cell} - 1/2)`, :math:`y_0 = \lfloor s_y
\rfloor`, :math:`y_1 = \min(y_0 + 1, H_c - 1)`, :math:`w^y_1 = s_y - y_0`, :math:`w^y_0 = 1 -
w^y_1` (ATen's source index and weights), and the same along x. With torch ops that is three
passes over the full-resolution map (the upsampling writes it, the norm reads it, the division
reads and writes it): 315 MB at 480x640, the largest tensor of the forward. This kernel blends
each output vector, sums its squares while it is in cache and writes it once, scaled: 2.1-2.5x
faster than those torch ops here, 1.4-1.6x at two threads on a 160x240 map
(``benchmarks/dense_descriptors.py``). The values agree with them within float rounding (the
sums run in another order): within 2e-7 for the ×8 of the networks (other factors reorder
more: up to 4e-7 was seen at ×3, ×5, ×7).

It serves the compiled networks' opaque ``neurofeat::dense_descriptors`` (CPU, float32 or
float64, numba importable, ``NEUROFEAT_KERNELS`` not off); the eager networks keep the torch
ops, which the energy counter bills and autograd differentiates. Rows are split over
``torch.get_num_threads()`` Python threads (the kernel releases the GIL) when the map is large.
"""

from __future__ import annotations

import functools
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch

__all__ = ["serves_dense_descriptors", "dense_descriptors_fused"]

#: Fewest output values per thread (below this, one thread: a thread hand-off costs more).
_VALUES_PER_THREAD = 1 << 20


def serves_dense_descriptors(desc_raw: torch.Tensor) -> bool:
    """Whether :func:`dense_descriptors_fused` takes ``desc_raw``: a plain CPU float32/float64
    ``[B, D, Hc, Wc]`` tensor, the neurons' fused kernels enabled (numba imports and
    ``NEUROFEAT_KERNELS`` is not off)."""
    from neurons.kernels import kernels_enabled

    return (
        type(desc_raw) is torch.Tensor
        and desc_raw.is_cpu
        and desc_raw.dtype in (torch.float32, torch.float64)
        and desc_raw.ndim == 4
        and desc_raw.numel() > 0
        and kernels_enabled()
    )


def dense_descriptors_fused(desc_raw: torch.Tensor, cell: int, eps: float) -> torch.Tensor:
    """``[B, D, Hc, Wc]`` -> ``[B, D, Hc·cell, Wc·cell]`` unit descriptors, channels-last, as
    the module docstring describes (check :func:`serves_dense_descriptors` first)."""
    b, d, hc, wc = desc_raw.shape
    src = desc_raw.detach().permute(0, 2, 3, 1).contiguous()  # [B, Hc, Wc, D]
    out = torch.empty((b, hc * cell, wc * cell, d), dtype=desc_raw.dtype)
    src_np, out_np = src.numpy(), out.numpy()
    eps = src_np.dtype.type(eps)
    ys, xs = _sources(hc, cell, src_np.dtype), _sources(wc, cell, src_np.dtype)
    rows = b * hc * cell
    threads = max(1, min(torch.get_num_threads(), out.numel() // _VALUES_PER_THREAD, rows))
    kernel = _kernel()
    if threads == 1:
        kernel(src_np, ys, xs, eps, out_np, 0, rows)
    else:
        parts = [rows * t // threads for t in range(threads + 1)]
        pool = _pool(threads - 1)
        rest = [
            pool.submit(kernel, src_np, ys, xs, eps, out_np, parts[t], parts[t + 1])
            for t in range(1, threads)
        ]
        kernel(src_np, ys, xs, eps, out_np, parts[0], parts[1])
        for job in rest:
            job.result()
    return out.permute(0, 3, 1, 2)


def _sources(size: int, cell: int, dtype: np.dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ATen's bilinear sources along one axis of ``size`` cells upsampled ``cell`` times:
    ``(i0, i1, w1)`` per output index, in the input's dtype (the module docstring's formula)."""
    one, half = dtype.type(1.0), dtype.type(0.5)
    inv = one / dtype.type(cell)
    s = np.maximum((np.arange(size * cell).astype(dtype) + half) * inv - half, dtype.type(0))
    i0 = s.astype(np.int64)  # s >= 0: truncation is the floor
    return i0, np.minimum(i0 + 1, size - 1), s - i0.astype(dtype)


@functools.cache
def _pool(workers: int) -> ThreadPoolExecutor:
    return ThreadPoolExecutor(workers, thread_name_prefix="neurofeat-descriptors")


# A forked child inherits the pool without its threads (a submit there would wait forever).
os.register_at_fork(after_in_child=_pool.cache_clear)


@functools.cache
def _kernel():
    import numba

    # reassoc: the sum of squares vectorises (its order is not torch's anyway); no other fast
    # math, so NaN and inf propagate as in torch.
    options = {"nogil": True, "boundscheck": False, "error_model": "numpy"}
    options["fastmath"] = {"reassoc"}
    try:
        return numba.njit(cache=True, **options)(_rows)
    except RuntimeError:  # no writable cache location
        return numba.njit(cache=False, **options)(_rows)


def _rows(src, ys, xs, eps, out, row_start, row_stop):  # pragma: no cover - compiled by numba
    """Output rows ``[row_start, row_stop)`` of the flattened ``B·H`` rows; ``src`` is
    ``[B, Hc, Wc, D]``, ``out`` ``[B, H, W, D]``, ``ys`` / ``xs`` the :func:`_sources` of the
    two axes."""
    depth = src.shape[3]
    h, w = out.shape[1], out.shape[2]
    (y0s, y1s, lys), (x0s, x1s, lxs) = ys, xs
    one, zero = src.dtype.type(1.0), src.dtype.type(0.0)
    for r in range(row_start, row_stop):
        bi = r // h
        y = r - bi * h
        y0, y1, ly = y0s[y], y1s[y], lys[y]
        for x in range(w):
            x0, x1, lx = x0s[x], x1s[x], lxs[x]
            w00, w01 = (one - ly) * (one - lx), (one - ly) * lx
            w10, w11 = ly * (one - lx), ly * lx
            total = zero
            for k in range(depth):
                v = (
                    w00 * src[bi, y0, x0, k]
                    + w01 * src[bi, y0, x1, k]
                    + w10 * src[bi, y1, x0, k]
                    + w11 * src[bi, y1, x1, k]
                )
                out[bi, y, x, k] = v
                total += v * v
            scale = one / (np.sqrt(total) + eps)
            for k in range(depth):
                out[bi, y, x, k] *= scale
