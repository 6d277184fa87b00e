"""Tensor marks: the :class:`~energy.spikes.SpikeInfo` of every spike tensor of a pass.

Marks are kept in a weak dictionary keyed by tensor identity (a tensor that dies takes its mark
with it). An in-place operator changes values behind its marks: :meth:`Marks.mutated` looks
again at every marked tensor that shares the written memory, as the operator's rule declares
(``inplace`` of :class:`energy.rules.Rule`): a scalar rescaling folds into the step, a copy of
spike tensors into an uninitialised buffer makes it a *pending* spike tensor, a fill with a
value on the grid keeps it, anything else is checked by value (still integer multiples of the
step, or dense). A pending tensor (an uninitialised buffer, or the result of an operator
without a spike rule) is checked by value when a linear operator reads it (:meth:`validate`).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch.utils.weak import WeakIdKeyDictionary

from .semantics import MAX_LEVELS, on_grid, rescaled, scalar_value
from .spikes import SpikeInfo, grid_histogram

__all__ = ["Marks", "observed_range"]


def observed_range(values: torch.Tensor, step: float) -> tuple[int, int]:
    """The count range seen in ``values`` (in steps), widened to include ``[0, 1]``."""
    lo_t, hi_t = torch.aminmax(values.detach().float() if values.dtype == torch.bool else values)
    lo_v, hi_v = float(lo_t) / step, float(hi_t) / step
    if not (math.isfinite(lo_v) and math.isfinite(hi_v)):
        return 0, MAX_LEVELS + 1  # NaN / inf: refused as analog by the span

    def level(value: float, outward: Any) -> int:
        # a value on the grid is step * k up to the float rounding of value / step
        near = round(value)
        return near if abs(value - near) < 1e-3 else outward(value)

    return min(0, level(lo_v, math.floor)), max(1, level(hi_v, math.ceil))


class Marks:
    """The spike marks of one pass."""

    def __init__(self) -> None:
        self._marks: WeakIdKeyDictionary = WeakIdKeyDictionary()
        self.any = False  # WeakIdKeyDictionary.__len__ is slow: test this flag instead
        self._storages: set[int] = set()  # storages holding a marked tensor (in-place)

    def mark(self, t: torch.Tensor, info: SpikeInfo) -> None:
        self._marks[t] = info
        self.any = True
        self._storages.add(t.untyped_storage().data_ptr())

    def __contains__(self, t: Any) -> bool:
        return self.any and isinstance(t, torch.Tensor) and t in self._marks

    def raw(self, t: Any) -> SpikeInfo | None:
        """The tensor's info as marked (a concatenation kept as parts; None for a dense or a
        pending tensor)."""
        if not self.any or not isinstance(t, torch.Tensor):
            return None
        info = self._marks.get(t)
        return None if info is None or info.pending is not None else info

    def lookup(self, t: Any) -> SpikeInfo | None:
        """The tensor's info, a concatenation kept as parts made explicit."""
        info = self.raw(t)
        return info if info is None or info.parts is None else info.materialized(t)

    def pending(self, t: Any) -> SpikeInfo | None:
        """The info of a pending tensor (None otherwise)."""
        if not self.any or not isinstance(t, torch.Tensor):
            return None
        info = self._marks.get(t)
        return info if info is not None and info.pending is not None else None

    def validate(self, t: torch.Tensor, info: SpikeInfo) -> SpikeInfo | None:
        """A pending tensor checked by value: every value an integer multiple of its step, in
        at most ``MAX_LEVELS`` levels, gives a spike tensor (with its histogram); else None."""
        if info.step is None or not t.is_floating_point() or t.numel() == 0:
            return None
        lo, hi = observed_range(t, info.step)
        if hi - lo > MAX_LEVELS:
            return None
        hist, _, off = grid_histogram(t, info.step, lo, hi)
        if int(off):
            return None
        return SpikeInfo(None, lo, hi, info.source, hist, info.step)

    def drop(self, t: torch.Tensor) -> None:
        self._marks.pop(t, None)

    def mutated(self, func: Any, args: tuple, kwargs: dict, written: list[tuple[int, str]],
                inplace: str) -> None:  # fmt: skip
        """An in-place op changed values: every marked tensor that shares the written memory
        is looked at again (module docstring)."""
        if not self.any:
            return
        for index, arg_name in written:
            target = args[index] if index < len(args) else kwargs.get(arg_name)
            if not isinstance(target, torch.Tensor):
                continue
            storage = target.untyped_storage().data_ptr()
            if storage not in self._storages:
                continue
            for t, info in list(self._marks.items()):
                if t.untyped_storage().data_ptr() != storage:
                    continue
                if t is target and arg_name == "out":
                    continue  # the op's result, marked (or not) by the op's own rule
                new = self._after(func, args, inplace, t is target, t, info)
                if new is None:
                    del self._marks[t]
                else:
                    self._marks[t] = new

    def _after(self, func: Any, args: tuple, inplace: str, is_target: bool, t: torch.Tensor,
               info: SpikeInfo) -> SpikeInfo | None:  # fmt: skip
        if info.pending == "buffer":
            return self._written(args, inplace, info, t)
        factor = None  # an in-place rescaling by a nonzero scalar: values · factor
        name = func._overloadpacket.__name__
        if inplace == "rescale" and len(args) > 1:
            value = scalar_value(args[1], self.lookup)
            if value:
                factor = value if name.startswith("mul") else 1 / value
        plain = info.dense is None and info.parts is None and info.step is not None
        if is_target and factor is not None and plain:
            return rescaled(info, factor)  # the whole tensor: no pass needed
        if info.step is None or info.dense is not None or info.parts is not None or not t.numel():
            return None
        v = t.detach()
        if not v.is_floating_point():
            v = v.float()
        steps = [info.step]
        if factor is not None:  # a view of the scaled memory: on the scaled grid first
            steps.insert(0, info.step * abs(factor))
        for step in steps:
            counts = v if step == 1 else torch.round(v / step)
            on = torch.round(v) == v if step == 1 else counts * step == v
            if bool(on.all()):
                lo_t, hi_t = torch.aminmax(counts)
                lo = min(info.count_min, math.floor(float(lo_t)))
                hi = max(info.count_max, math.ceil(float(hi_t)))
                return SpikeInfo(None, lo, hi, info.source, None, step)
        return None

    def _written(self, args: tuple, inplace: str, info: SpikeInfo,
                 t: torch.Tensor) -> SpikeInfo | None:  # fmt: skip
        """A buffer (or a spike tensor) written through a view: a copy of a spike tensor keeps
        it pending on that tensor's step (checked by value when read); a fill with a value on
        its grid keeps it; anything else makes it dense."""
        if inplace == "copy" and len(args) > 1:
            src = self.raw(args[1])
            if src is None and info.pending == "buffer" and _same_memory(args[1], t):
                return info  # within the buffer (circular padding's wrap): checked when read
            if src is None or src.dense is not None or src.parts is not None or src.step is None:
                return None
            if info.step is not None and info.step != src.step and info.pending is None:
                return None
            step = src.step if info.step is None or info.step == src.step else None
            if step is None:
                return None
            lo, hi = min(info.count_min, src.count_min), max(info.count_max, src.count_max)
            return SpikeInfo(None, lo, hi, src.source, None, step, pending="buffer")
        if inplace == "fill":
            value = scalar_value(args[1], self.lookup) if len(args) > 1 else 0.0
            k = None if value is None else on_grid(value, info.step or 1.0, t.dtype)
            if k is None:
                return None
            return info.with_(histogram=None, count_min=min(info.count_min, k),
                              count_max=max(info.count_max, k))  # fmt: skip
        return None


def _same_memory(a: Any, b: torch.Tensor) -> bool:
    return (
        isinstance(a, torch.Tensor)
        and a.untyped_storage().data_ptr() == b.untyped_storage().data_ptr()
    )
