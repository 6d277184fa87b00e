"""Spike semantics: what an operator does to the spike tensors it reads.

Every operator's rule in :mod:`energy.rules` names one of these as its ``spikes``: a function
``(func, args, kwargs, out, lookup) -> [(output tensor, SpikeInfo)]`` that returns the outputs
that are spike tensors (empty: the output is dense). ``lookup(t)`` is the counter's
:class:`~energy.spikes.SpikeInfo` of ``t`` (None for a dense tensor).

**Moving** (:mod:`energy.movement`): the output's elements are input elements (or zeros of a
padding): views, copies, permutations, indexing, gathering, pooling by selection, ``where``.

**Value arithmetic**: the output's level range is derived from the inputs' ranges, so that the
bit-plane convention stays exact:

- ``a + b`` / ``a - b`` of spike tensors on one grid: ``[lo_a ± .., hi_a ± ..]`` (SEW-ResNet's
  ADD of binary spikes is a 0..2 spike tensor); ``x ± c`` for a scalar ``c`` on the grid shifts
  the range; ``c - x`` mirrors it;
- ``maximum`` / ``minimum`` of spike tensors on one grid, ``abs``, ``sign``, ``neg``;
- ``sum`` (and ``cumsum``) over dimensions: the range times the number of summed elements;
- ``x · c`` / ``x / c`` by a nonzero scalar (the factor folds into the step), the product of
  two spike tensors (the counts multiply), ``x · mask`` by a bool tensor;
- ``where``, ``masked_fill``, ``clamp`` / ``relu`` / ``hardtanh`` with bounds on the grid,
  comparisons (a binary tensor), dtype conversions that hold every count, ``round`` family on
  an integer grid, dropout's ``x · mask / (1 - p)`` and ``native_dropout``.

Where a value rule cannot keep the output on one grid (steps that do not align, a scalar off
the grid), the output is dense; the counter then checks it once by value if a linear operator
reads it (:mod:`energy.counting`, the safety net).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch
from torch.utils._pytree import tree_flatten

from .spikes import SpikeInfo

__all__ = [
    "Lookup",
    "Marks",
    "Propagation",
    "align_histogram",
    "float_outputs",
    "on_grid",
    "rescaled",
    "scalar_value",
]

Lookup = Callable[[Any], "SpikeInfo | None"]
Marks = list[tuple[torch.Tensor, SpikeInfo]]
#: ``(func, args, kwargs, out, lookup) -> Marks``: a rule's spike semantics.
Propagation = Callable[[Any, tuple, dict, Any, Lookup], Marks]

#: Most levels a derived spike tensor may span (wider: treated as dense values).
MAX_LEVELS = 1 << 16


# --------------------------------------------------------------------------- helpers
def align_histogram(histogram: torch.Tensor, count_min: int, lo: int, hi: int) -> torch.Tensor:
    """A histogram over ``count_min..`` re-indexed over the wider range ``lo..hi``."""
    before = count_min - lo
    after = (hi - lo + 1) - before - histogram.numel()
    return torch.nn.functional.pad(histogram, (before, after))


def on_grid(value: float, step: float | None, dtype: torch.dtype) -> int | None:
    """The count ``k`` with ``dtype(step · k) == dtype(value)``, or None if there is none.

    A scalar that a spike tensor is shifted by, filled with or selected against keeps it a
    spike tensor only if it lies on the tensor's grid of values.
    """
    if step is None or not math.isfinite(value):
        return None
    k = round(value / step)
    if not dtype.is_floating_point:
        return k if step == 1 and k == value else None
    probe = torch.tensor([k * step, value], dtype=torch.float64).to(dtype)
    return k if bool(probe[0] == probe[1]) else None


def scalar_value(a: Any, lookup: Lookup) -> float | None:
    """A Python number or an unmarked 0-dim real tensor as a float (else None)."""
    if isinstance(a, bool):
        return float(a)
    if isinstance(a, (int, float)):
        return float(a)
    if isinstance(a, torch.Tensor) and a.dim() == 0 and not a.is_complex() and lookup(a) is None:
        return float(a.item())  # one sync, rare
    return None


def float_outputs(out: Any) -> list[torch.Tensor]:
    flat, _ = tree_flatten(out)
    return [o for o in flat if isinstance(o, torch.Tensor) and o.is_floating_point()]


def _first(out: Any) -> torch.Tensor | None:
    result = out[0] if isinstance(out, (tuple, list)) and out else out
    return result if isinstance(result, torch.Tensor) else None


def _plain(info: SpikeInfo) -> bool:
    return info.counts is None and info.dense is None and info.parts is None


def _ranged(counts: torch.Tensor | None, lo: int, hi: int, like: SpikeInfo, step: Any,
            hist: torch.Tensor | None = None) -> SpikeInfo | None:  # fmt: skip
    """A derived info, or None where its range is too wide to be spikes."""
    if hi - lo > MAX_LEVELS:
        return None
    return SpikeInfo(counts, lo, hi, like.source, hist, step)


def _common_step(a: SpikeInfo, b: SpikeInfo) -> tuple[float | None, int, int]:
    """``(step, ka, kb)``: one grid for two spike tensors, ``values_x = step · k_x · counts_x``
    (a step that is an integer multiple of the other's joins the finer grid); step None if
    they share none."""
    if a.step is None or b.step is None:
        return None, 0, 0
    if a.step == b.step:
        return a.step, 1, 1
    for fine, coarse, swap in ((a.step, b.step, False), (b.step, a.step, True)):
        k = round(coarse / fine)
        if k >= 1 and abs(k * fine - coarse) <= 1e-12 * coarse:
            return fine, *((k, 1) if swap else (1, k))
    return None, 0, 0


# --------------------------------------------------------------------------- value rules
def _unary(rule: Callable[[Any, tuple, dict, torch.Tensor, torch.Tensor, SpikeInfo, Lookup],
                          Marks]) -> Propagation:  # fmt: skip
    """A value rule on a plain spike first argument (mixed inputs stay dense)."""

    def wrapped(func: Any, args: tuple, kwargs: dict, out: Any, lookup: Lookup) -> Marks:
        result = _first(out)
        x = args[0] if args else None
        info = lookup(x)
        if result is None or info is None or not isinstance(x, torch.Tensor):
            return []
        if info.dense is not None:
            return []
        return rule(func, args, kwargs, result, x, info, lookup)

    wrapped.__name__ = rule.__name__
    return wrapped


def _negated(info: SpikeInfo) -> SpikeInfo:
    hist = None if info.histogram is None else info.histogram.flip(0)
    counts = None if info.counts is None else -info.counts
    return SpikeInfo(counts, -info.count_max, -info.count_min, info.source, hist, info.step,
                     info.dense)  # fmt: skip


def negated(func: Any, args: tuple, kwargs: dict, out: Any, lookup: Lookup) -> Marks:
    """``neg``: the counts mirror (a mixed tensor stays mixed)."""
    info = lookup(args[0]) if args else None
    result = _first(out)
    return [] if info is None or result is None else [(result, _negated(info))]


def rescaled(info: SpikeInfo, factor: float) -> SpikeInfo:
    """The info of ``values · factor`` (``factor != 0``): the factor's magnitude folds into the
    step, its sign mirrors the counts."""
    step = None if info.step is None else info.step * abs(factor)
    scaled = info.with_(step=step)
    return _negated(scaled) if factor < 0 else scaled


def converted(func: Any, args: tuple, kwargs: dict, out: Any, lookup: Lookup) -> Marks:
    """``_to_copy``: the same numbers in another floating dtype; a bool conversion is the
    binary tensor ``x != 0``; an integer dtype that holds every count keeps them."""
    info = lookup(args[0]) if args else None
    result = _first(out)
    if info is None or result is None:
        return []
    if result.is_floating_point():
        return [(result, info.with_())]
    if result.dtype == torch.bool and info.dense is None:
        return [(result, _binary(info))]
    if result.dtype.is_complex:
        return []
    limits = torch.iinfo(result.dtype)
    fits = limits.min <= info.count_min and info.count_max <= limits.max
    if info.step == 1 and _plain(info) and fits:
        return [(result, info.with_())]
    return []


def _binary(info: SpikeInfo) -> SpikeInfo:
    """``x != 0`` as a binary spike tensor (a bool conversion): counts 0 stay 0, others are 1."""
    hist = None
    if info.histogram is not None and info.count_min <= 0 <= info.count_max:
        zeros = info.histogram[-info.count_min]
        hist = torch.stack((zeros, info.histogram.sum() - zeros))
    return SpikeInfo(None, 0, 1, info.source, hist)


def compared(func: Any, args: tuple, kwargs: dict, out: Any, lookup: Lookup) -> Marks:
    """Comparisons (``gt``, ``eq``, ...) of a spike tensor with a scalar or another spike
    tensor, and logical ops of bool spike tensors: a binary tensor."""
    result = _first(out)
    if result is None or result.dtype != torch.bool:
        return []
    tensors = [a for a in args if isinstance(a, torch.Tensor)]
    infos = [lookup(t) for t in tensors]
    if not tensors or any(i is None or i.dense is not None for i in infos):
        return []
    others = [a for a in args[1:2] if not isinstance(a, torch.Tensor)]
    if others and scalar_value(others[0], lookup) is None:
        return []
    return [(result, SpikeInfo(None, 0, 1, infos[0].source))]  # type: ignore[union-attr]


@_unary
def shifted_or_summed(func: Any, args: tuple, kwargs: dict, out: torch.Tensor, x: torch.Tensor,
                      info: SpikeInfo, lookup: Lookup) -> Marks:  # fmt: skip
    """``add`` / ``sub`` / ``rsub``: of two spike tensors on one grid (the ranges add), or by a
    scalar on the grid (the range shifts; ``c - x`` mirrors it)."""
    name = func._overloadpacket.__name__.rstrip("_")
    other = args[1] if len(args) > 1 else kwargs.get("other")
    alpha = args[2] if len(args) > 2 else kwargs.get("alpha", 1)
    if not isinstance(alpha, (int, float)) or isinstance(alpha, bool):
        return []
    other_info = lookup(other) if isinstance(other, torch.Tensor) else None
    if other_info is not None:
        return _summed(name, x, info, other, other_info, alpha, out)
    value = scalar_value(other, lookup)
    if value is None:
        return []
    if name == "rsub":  # other - alpha * x
        if alpha != 1:
            return []
        k = on_grid(value, info.step, x.dtype)
        if k is None:
            return []
        hist = None if info.histogram is None else info.histogram.flip(0)
        counts = None if info.counts is None else k - info.counts
        return [(out, SpikeInfo(counts, k - info.count_max, k - info.count_min, info.source, hist,
                                info.step))]  # fmt: skip
    shift = value * alpha * (1 if name == "add" else -1)
    k = on_grid(shift, info.step, x.dtype)
    if k is None:
        return []
    counts = None if info.counts is None else info.counts + k
    return [(out, SpikeInfo(counts, info.count_min + k, info.count_max + k, info.source,
                            info.histogram, info.step))]  # fmt: skip


def _summed(name: str, a: torch.Tensor, ia: SpikeInfo, b: torch.Tensor, ib: SpikeInfo,
            alpha: float, out: torch.Tensor) -> Marks:  # fmt: skip
    """``a ± alpha·b`` of two spike tensors: ``counts = ka·n_a ± alpha·kb·n_b`` on the finer
    grid, the range from the ranges' ends (``rsub``: ``b - alpha·a``)."""
    if ib.dense is not None or ib.parts is not None or alpha != int(alpha):
        return []
    if name == "rsub":
        a, ia, b, ib = b, ib, a, ia
        name = "sub"
    step, ka, kb = _common_step(ia, ib)
    if step is None:
        return []
    sign = int(alpha) * (1 if name == "add" else -1)
    ends_b = sorted((sign * kb * ib.count_min, sign * kb * ib.count_max))
    lo, hi = ka * ia.count_min + ends_b[0], ka * ia.count_max + ends_b[1]
    counts = None
    if not (_plain(ia) and _plain(ib) and ka == kb == 1):
        counts = ka * ia.counts_of(a) + sign * kb * ib.counts_of(b)
        counts = counts.expand(out.shape) if counts.shape != out.shape else counts
    info = _ranged(counts, lo, hi, ia, step)
    return [] if info is None else [(out, info)]


def extremum(func: Any, args: tuple, kwargs: dict, out: Any, lookup: Lookup) -> Marks:
    """``maximum`` / ``minimum`` (and ``fmax`` / ``fmin``) of two spike tensors on one grid."""
    result = _first(out)
    if result is None or len(args) < 2:
        return []
    a, b = args[0], args[1]
    ia, ib = lookup(a), lookup(b)
    if ia is None or ib is None or ia.dense is not None or ib.dense is not None:
        return []
    step, ka, kb = _common_step(ia, ib)
    if step is None:
        return []
    low = func._overloadpacket.__name__.rstrip("_") in ("minimum", "fmin")
    pick = min if low else max
    lo = pick(ka * ia.count_min, kb * ib.count_min)
    hi = pick(ka * ia.count_max, kb * ib.count_max)
    counts = None
    if not (_plain(ia) and _plain(ib) and ka == kb == 1):
        both = (ka * ia.counts_of(a), kb * ib.counts_of(b))
        counts = torch.minimum(*both) if low else torch.maximum(*both)
    info = _ranged(counts, lo, hi, ia, step)
    return [] if info is None else [(result, info)]


@_unary
def absolute(func: Any, args: tuple, kwargs: dict, out: torch.Tensor, x: torch.Tensor,
             info: SpikeInfo, lookup: Lookup) -> Marks:  # fmt: skip
    """``abs``: the counts' magnitudes, the histogram folded onto ``0..max|n|``."""
    lo, hi = info.count_min, info.count_max
    top = max(abs(lo), abs(hi))
    bottom = 0 if lo <= 0 <= hi else min(abs(lo), abs(hi))
    hist = None
    if info.histogram is not None:
        folded = torch.zeros(top - bottom + 1, dtype=info.histogram.dtype)
        levels = torch.arange(lo, hi + 1).abs() - bottom
        hist = folded.index_add_(0, levels, info.histogram.cpu()).to(info.histogram.device)
    counts = None if info.counts is None else info.counts.abs()
    return [(out, SpikeInfo(counts, bottom, top, info.source, hist, info.step))]


@_unary
def signum(func: Any, args: tuple, kwargs: dict, out: torch.Tensor, x: torch.Tensor,
           info: SpikeInfo, lookup: Lookup) -> Marks:  # fmt: skip
    """``sign`` / ``sgn``: counts in ``{-1, 0, 1}`` of step 1, histogram by sign."""
    lo, hi = info.count_min, info.count_max
    new_lo, new_hi = (lo > 0) - (lo < 0), (hi > 0) - (hi < 0)
    hist = None
    if info.histogram is not None:
        h = info.histogram
        levels = torch.arange(lo, hi + 1, device=h.device)
        parts = [h[levels < 0].sum(), h[levels == 0].sum(), h[levels > 0].sum()]
        hist = torch.stack(parts)[new_lo + 1 : new_hi + 2]
    counts = None if info.counts is None else torch.sign(info.counts)
    return [(out, SpikeInfo(counts, new_lo, new_hi, info.source, hist, 1.0))]


@_unary
def summed(func: Any, args: tuple, kwargs: dict, out: torch.Tensor, x: torch.Tensor,
           info: SpikeInfo, lookup: Lookup) -> Marks:  # fmt: skip
    """``sum`` / ``cumsum`` over dimensions: integer counts, the range times the number of
    elements summed into one output."""
    if not out.is_floating_point() or out.numel() == 0:
        return []
    terms = max(1, x.numel() // out.numel())
    if func._overloadpacket.__name__.rstrip("_") == "cumsum":
        dim = args[1] if len(args) > 1 else kwargs.get("dim")
        terms = x.shape[int(dim)] if x.dim() else 1
    lo, hi = info.count_min * terms, info.count_max * terms
    lo, hi = min(lo, info.count_min, 0), max(hi, info.count_max)
    counts = None
    if info.counts is not None:
        counts = func(info.counts, *args[1:], **kwargs)
    result = _ranged(counts, lo, hi, info, info.step)
    return [] if result is None else [(out, result)]


@_unary
def rounded(func: Any, args: tuple, kwargs: dict, out: torch.Tensor, x: torch.Tensor,
            info: SpikeInfo, lookup: Lookup) -> Marks:  # fmt: skip
    """``round`` / ``floor`` / ``ceil`` / ``trunc`` of values on an integer grid: unchanged."""
    if info.step is None or info.step != int(info.step) or len(args) > 1:
        return []
    return [(out, info.with_())]


def product(func: Any, args: tuple, kwargs: dict, out: Any, lookup: Lookup) -> Marks:
    """``x · c`` and ``x / c`` by a nonzero scalar (the factor folds into the step; a negative
    one mirrors the counts), the product of two spike tensors (the counts multiply), and
    ``x · mask`` by a bool tensor (counts kept or zeroed)."""
    result = _first(out)
    if result is None or len(args) < 2:
        return []
    name = func._overloadpacket.__name__.rstrip("_")
    a, b = args[0], args[1]
    info_a, info_b = lookup(a), lookup(b)
    if info_a is not None and info_b is not None:
        if name != "mul" or info_a.dense is not None or info_b.dense is not None:
            return []
        ends = [p * q for p in (info_a.count_min, info_a.count_max)
                for q in (info_b.count_min, info_b.count_max)]  # fmt: skip
        step = None if info_a.step is None or info_b.step is None else info_a.step * info_b.step
        if info_a.counts is None and info_b.counts is None and step is not None:
            counts = None
        else:
            counts = info_a.counts_of(a) * info_b.counts_of(b)
        found = _ranged(counts, min(ends), max(ends), info_a, step)
        return [] if found is None else [(result, found)]
    if info_a is None and name == "mul":  # c * x
        a, b, info_a = b, a, info_b
    if info_a is None or not isinstance(a, torch.Tensor):
        return []
    if name == "mul" and isinstance(b, torch.Tensor) and b.dtype == torch.bool:
        if info_a.dense is not None or info_a.parts is not None:
            return []
        lo, hi = min(info_a.count_min, 0), max(info_a.count_max, 0)
        counts = None if info_a.counts is None else info_a.counts * b
        return [(result, SpikeInfo(counts, lo, hi, info_a.source, None, info_a.step))]
    factor = scalar_value(b, lookup)
    if factor is None or factor == 0 or result.numel() != a.numel():
        return []
    return [(result, rescaled(info_a, factor if name == "mul" else 1 / factor))]


def dropped(func: Any, args: tuple, kwargs: dict, out: Any, lookup: Lookup) -> Marks:
    """``native_dropout(x, p, train)``: ``x · mask / (1 - p)`` in training (the step scales,
    zeros join the range), ``x`` itself otherwise; the mask is a binary tensor."""
    info = lookup(args[0]) if args else None
    if info is None or info.dense is not None or info.parts is not None:
        return []
    values, mask = out[0], out[1]
    p = float(args[1]) if len(args) > 1 else float(kwargs.get("p", 0.5))
    train = args[2] if len(args) > 2 else kwargs.get("train", True)
    marks: Marks = [(mask, SpikeInfo(None, 0, 1, info.source))]
    if train is False or p == 0:
        return [(values, info.with_()), *marks]
    if p >= 1:
        return [(values, SpikeInfo(None, 0, 0, info.source, None, info.step)), *marks]
    lo, hi = min(info.count_min, 0), max(info.count_max, 0)
    counts = None if info.counts is None else info.counts * mask
    step = None if info.step is None else info.step / (1 - p)
    return [(values, SpikeInfo(counts, lo, hi, info.source, None, step)), *marks]


def bernoulli(func: Any, args: tuple, kwargs: dict, out: Any, lookup: Lookup) -> Marks:
    """``bernoulli`` draws 0 or 1 per element: a binary spike tensor by construction (dropout's
    mask), whatever its input."""
    result = _first(out)
    if result is None or not result.is_floating_point():
        return []
    return [(result, SpikeInfo(None, 0, 1, "bernoulli"))]


@_unary
def filled(func: Any, args: tuple, kwargs: dict, out: torch.Tensor, x: torch.Tensor,
           info: SpikeInfo, lookup: Lookup) -> Marks:  # fmt: skip
    """``masked_fill(x, mask, c)`` with ``c`` on the grid: the range gains ``c``."""
    value = scalar_value(args[2], lookup) if len(args) > 2 else None
    k = None if value is None else on_grid(value, info.step, x.dtype)
    if k is None:
        return []
    lo, hi = min(info.count_min, k), max(info.count_max, k)
    if info.counts is None:
        return [(out, SpikeInfo(None, lo, hi, info.source, None, info.step))]
    counts = info.counts.masked_fill(args[1], k)
    return [(out, SpikeInfo(counts, lo, hi, info.source, None, info.step))]


@_unary
def clamped(func: Any, args: tuple, kwargs: dict, out: torch.Tensor, x: torch.Tensor,
            info: SpikeInfo, lookup: Lookup) -> Marks:  # fmt: skip
    """``clamp`` / ``relu`` / ``hardtanh`` / ``threshold`` with bounds on the grid: the counts
    are clamped to ``bound / step``."""
    name = func._overloadpacket.__name__.rstrip("_")
    if name == "relu":
        bounds: list[Any] = [0.0, None]
    elif name == "clamp":
        bounds = [args[1] if len(args) > 1 else kwargs.get("min"),
                  args[2] if len(args) > 2 else kwargs.get("max")]  # fmt: skip
    elif name == "hardtanh":
        bounds = [args[1] if len(args) > 1 else -1.0, args[2] if len(args) > 2 else 1.0]
    elif name == "threshold":  # x if x > t else v: with t == v, a lower clamp at v
        t, v = scalar_value(args[1], lookup), scalar_value(args[2], lookup)
        if t is None or t != v:
            return []
        bounds = [v, None]
    else:
        bound = args[1] if len(args) > 1 else None
        bounds = [bound, None] if name == "clamp_min" else [None, bound]
    ks: list[int | None] = []
    for b in bounds:
        if b is None:
            ks.append(None)
            continue
        value = scalar_value(b, lookup)
        k = None if value is None else on_grid(value, info.step, x.dtype)
        if k is None:
            return []
        ks.append(k)
    lo_k, hi_k = ks
    lo = info.count_min if lo_k is None else min(max(info.count_min, lo_k), info.count_max)
    hi = info.count_max if hi_k is None else max(min(info.count_max, hi_k), info.count_min)
    if lo_k is not None and hi_k is not None and lo_k > hi_k:
        lo = hi = hi_k  # torch.clamp: max wins
    if info.counts is None:
        return [(out, SpikeInfo(None, lo, hi, info.source, None, info.step))]
    counts = info.counts.clamp(lo_k, hi_k)
    return [(out, SpikeInfo(counts, lo, hi, info.source, None, info.step))]
