"""Moving semantics: operators whose outputs are elements of their inputs.

Views, copies, permutations, indexing, gathering, pooling by selection, padding with zeros,
concatenation and ``where`` (:mod:`energy.semantics` has the value rules). Every
floating-point tensor argument of a move must be a spike tensor (integer and bool arguments are
indices, masks and conditions), except for the mixing ops (``cat``, ``stack``, ``where``), whose
dense inputs make a mixed output. The histogram of the counts follows as the move declares:
``"keep"`` (a permutation), ``"subset"`` (kept only when every element survives), ``"repeat"``
(a uniform repetition: times the factor), ``"nearest"`` (nearest upsampling by integer factors),
``"gather"`` (the inputs' histograms add), ``"pad"`` (zeros added).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch.utils._pytree import tree_flatten, tree_map

from .semantics import (
    Lookup,
    Marks,
    Propagation,
    align_histogram,
    float_outputs,
    on_grid,
    scalar_value,
)
from .spikes import SpikeInfo

__all__ = ["concatenated", "moves", "padded", "selected"]


# --------------------------------------------------------------------------- moves
def _nearest_multiplicity(args: tuple[Any, ...], x: torch.Tensor, out: torch.Tensor) -> int | None:
    """Copies of each input element in a nearest upsampling, if the same for all of them.

    Nearest (and nearest-exact) upsampling reads input index ``floor(o / s)`` (or
    ``floor((o + 1/2) / s)``) with ``s = out/in`` unless a scale is given; each input element is
    read exactly ``r`` times when every output size is ``r_d · in_d`` and any given scale is
    ``r_d``.
    """
    in_sizes, out_sizes = list(x.shape[2:]), list(out.shape[2:])
    if len(in_sizes) != len(out_sizes) or any(i <= 0 for i in in_sizes):
        return None
    ratios = []
    for i, o in zip(in_sizes, out_sizes, strict=True):
        if o % i:
            return None
        ratios.append(o // i)
    scales: list[Any] = []
    for a in args[2:]:
        scales.extend(a if isinstance(a, (list, tuple)) else [a])
    given = [float(sc) for sc in scales if sc is not None]
    if given and given != [float(r) for r in ratios]:
        return None
    return math.prod(ratios)


def _moved_histogram(
    policy: str,
    args: tuple,
    infos: list[SpikeInfo],
    inputs: list,
    outs: list,
    count_min: int,
    count_max: int,
) -> torch.Tensor | None:
    """The exact histogram of the (single) output under the move's ``policy``, or None."""
    if len(outs) != 1 or any(info.histogram is None for info in infos):
        return None
    out = outs[0]
    if policy == "gather":
        hists = [align_histogram(i.histogram, i.count_min, count_min, count_max) for i in infos]  # type: ignore[arg-type]
        return torch.stack(hists).sum(0) if len(hists) > 1 else hists[0]
    if len(infos) != 1:
        return None
    hist, x = infos[0].histogram, inputs[0]
    assert hist is not None
    if policy in ("keep", "subset"):
        return hist if out.numel() == x.numel() else None
    if policy == "repeat":
        if x.numel() == 0 or out.numel() % x.numel():
            return None
        return hist * (out.numel() // x.numel())
    if policy == "nearest":
        times = _nearest_multiplicity(args, x, out)
        return None if times is None else hist * times
    if policy == "pad":
        pads = args[1] if len(args) > 1 else ()
        if any(int(p) < 0 for p in pads) or not count_min <= 0 <= count_max:
            return None
        zero = torch.zeros_like(hist)
        zero[-count_min] = out.numel() - x.numel()
        return hist + zero
    return None


def moves(histogram: str = "subset", mixing: bool = False) -> Propagation:
    """The semantics of an operator whose outputs are input elements (module docstring);
    ``mixing``: dense inputs make a mixed output instead of a dense one."""
    if histogram not in ("keep", "subset", "repeat", "nearest", "gather", "pad"):
        raise ValueError(f"moves(histogram={histogram!r}): unknown histogram policy")

    def rule(func: Any, args: tuple, kwargs: dict, out: Any, lookup: Lookup) -> Marks:
        return _moved(histogram, mixing, func, args, kwargs, out, lookup)

    rule.__name__ = f"moves_{histogram}"
    return rule


def _moved(policy: str, mixing: bool, func: Any, args: tuple[Any, ...], kwargs: dict[str, Any],
           out: Any, lookup: Lookup) -> Marks:  # fmt: skip
    kwargs = {k: v for k, v in kwargs.items() if k != "out"}  # an out= buffer is the result
    flat_args, _ = tree_flatten((args, kwargs))
    infos: list[SpikeInfo] = []
    inputs: list[torch.Tensor] = []
    dense_inputs = 0
    for a in flat_args:
        if not isinstance(a, torch.Tensor) or not a.is_floating_point():
            continue
        info = lookup(a)
        if info is None:
            if not mixing:
                return []
            dense_inputs += 1
            continue
        infos.append(info)
        inputs.append(a)
    if not infos:
        return []
    outs = float_outputs(out)
    count_min = min(info.count_min for info in infos)
    count_max = max(info.count_max for info in infos)
    source = infos[0].source
    steps = {info.step for info in infos}
    step = steps.pop() if len(steps) == 1 else None
    hist = _moved_histogram(policy, args, infos, inputs, outs, count_min, count_max)
    simple = all(info.counts is None and info.dense is None for info in infos)
    if simple and step is not None and not dense_inputs:
        return [(o, SpikeInfo(None, count_min, count_max, source, hist, step)) for o in outs]
    # Explicit counts (and, for a mixed result, the dense mask): the same op on them.
    mixed = bool(dense_inputs) or any(info.dense is not None for info in infos)

    def counts_arg(a: Any) -> Any:
        if isinstance(a, torch.Tensor) and a.is_floating_point():
            info = lookup(a)
            return torch.zeros_like(a) if info is None else info.counts_of(a)
        return a

    def mask_arg(a: Any) -> Any:
        if isinstance(a, torch.Tensor) and a.is_floating_point():
            info = lookup(a)
            if info is None:
                return torch.ones_like(a)
            return torch.zeros_like(a) if info.dense is None else info.dense
        return a

    new_args, new_kwargs = tree_map(counts_arg, (args, kwargs))
    counts_out = float_outputs(func(*new_args, **new_kwargs))
    masks_out: list[Any] = [None] * len(counts_out)
    if mixed:
        new_args, new_kwargs = tree_map(mask_arg, (args, kwargs))
        masks_out = float_outputs(func(*new_args, **new_kwargs))
    return [
        (o, SpikeInfo(c, count_min, count_max, source, hist, step, m))
        for o, c, m in zip(outs, counts_out, masks_out, strict=True)
    ]


def concatenated(func: Any, args: tuple, kwargs: dict, out: Any, lookup: Lookup) -> Marks:
    """``cat``: a concatenation with a dense input, or of inputs with different steps, kept as
    its parts (linear consumers bill each part by its kind); otherwise a gathering move."""
    tensors = args[0] if args else kwargs.get("tensors")
    if isinstance(out, torch.Tensor) and isinstance(tensors, (list, tuple)):
        kept = _cat_parts(tensors, args, kwargs, out, lookup)
        if kept is not None:
            return kept
    return _moved("gather", True, func, args, kwargs, out, _materializing(lookup))


def _materializing(lookup: Lookup) -> Lookup:
    def inner(t: Any) -> SpikeInfo | None:
        info = lookup(t)
        return info if info is None or info.parts is None else info.materialized(t)

    return inner


def _cat_parts(tensors: Any, args: tuple, kwargs: dict, out: torch.Tensor,
               lookup: Lookup) -> Marks | None:  # fmt: skip
    infos = [lookup(t) if isinstance(t, torch.Tensor) else None for t in tensors]
    spikes = [i for i in infos if i is not None]
    if not spikes or len(tensors) < 2 or not out.is_floating_point():
        return None
    steps = {i.step for i in spikes}
    if any(i.dense is not None or i.parts is not None for i in spikes):
        return None  # a part is itself mixed: the explicit form carries its mask
    plain = all(i.counts is None for i in spikes)
    if plain and len(spikes) == len(infos) and len(steps) == 1 and None not in steps:
        return None  # a spike tensor of one step: the plain path keeps its histogram
    dim = args[1] if len(args) > 1 else kwargs.get("dim", 0)
    dim = int(dim) % out.dim()
    lo = min(i.count_min for i in spikes)
    hi = max(i.count_max for i in spikes)
    hist = None
    if all(i.histogram is not None for i in spikes):
        aligned = [align_histogram(i.histogram, i.count_min, lo, hi) for i in spikes]  # type: ignore[arg-type]
        hist = torch.stack(aligned).sum(0)
    step = steps.pop() if len(steps) == 1 else None
    # The parts are views of the output (its own memory: an input edited in place later must
    # not change what the concatenation holds).
    parts = []
    offset = 0
    for t, info in zip(tensors, infos, strict=True):
        size = t.shape[dim] if t.dim() else 1
        parts.append((out.narrow(dim, offset, size), info))
        offset += size
    return [(out, SpikeInfo(None, lo, hi, spikes[0].source, hist, step, None, tuple(parts), dim))]


def padded(func: Any, args: tuple, kwargs: dict, out: Any, lookup: Lookup) -> Marks:
    """``constant_pad_nd``: a move when the padding value is 0 (the histogram gains zeros)."""
    value = args[2] if len(args) > 2 else kwargs.get("value", 0)
    if value != 0:
        return []
    return _moved("pad", False, func, args, kwargs, out, lookup)


def selected(func: Any, args: tuple, kwargs: dict, out: Any, lookup: Lookup) -> Marks:
    """``where(cond, a, b)``: a spike tensor where both sides are spike tensors or scalars on
    their grid; a mixed tensor where one side is dense."""
    if len(args) < 3 or not isinstance(args[0], torch.Tensor) or not isinstance(out, torch.Tensor):
        return []
    cond, sides = args[0], list(args[1:3])
    infos = [lookup(s) for s in sides]
    spikes = [i for i in infos if i is not None]
    if not spikes:  # where(s > 0, c, 0): an indicator of a spike condition, scaled by c
        condition = lookup(cond)
        values = [scalar_value(s, lookup) for s in sides]
        if condition is None or None in values or 0.0 not in values:
            return []
        c = values[0] if values[1] == 0.0 else values[1]
        if c == 0.0:
            return [(out, SpikeInfo(None, 0, 1, condition.source, None, 1.0))]
        lo, hi = (0, 1) if c > 0 else (-1, 0)  # type: ignore[operator]
        return [(out, SpikeInfo(None, lo, hi, condition.source, None, abs(c)))]  # type: ignore[arg-type]
    steps = {i.step for i in spikes}
    step = steps.pop() if len(steps) == 1 else None
    constants: dict[int, int] = {}
    for j, (s, i) in enumerate(zip(sides, infos, strict=True)):
        if i is None:
            value = scalar_value(s, lookup)
            if value is not None:
                k = on_grid(value, step, out.dtype)
                if k is None:
                    return []
                constants[j] = k
    if not constants:  # two spike tensors, or a spike and a dense tensor
        return _moved("subset", True, func, args, kwargs, out, lookup)
    spike = spikes[0]
    k = next(iter(constants.values()))
    lo, hi = min(spike.count_min, k), max(spike.count_max, k)
    if len(spikes) == 1 and spike.counts is None and spike.dense is None:
        return [(out, SpikeInfo(None, lo, hi, spike.source, None, step))]
    parts = [
        constants[j] if j in constants else i.counts_of(s)  # type: ignore[union-attr]
        for j, (s, i) in enumerate(zip(sides, infos, strict=True))
    ]
    counts = torch.where(cond, *parts)
    dense = None
    if spike.dense is not None:  # one side is a constant: no dense values there
        zero = torch.zeros((), dtype=out.dtype)
        masks = [zero if j in constants else spike.dense for j in range(2)]
        dense = torch.where(cond, *masks)
    return [(out, SpikeInfo(counts, lo, hi, spike.source, None, step, dense))]
