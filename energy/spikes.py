"""Spike tensors: known by origin and by value, followed through spike-preserving operators.

A tensor is a spike tensor because of where it comes from *and* what it holds: it is the output
of a spike source (a :class:`spikingjelly.activation_based.neuron.BaseNode`, which includes
every ``neurons`` neuron, or a module type registered with :func:`energy.register_spike_source`,
or a model input under ``spike_inputs=...``) whose values are all integer multiples of the
source's step, or it was derived from one by an operator that moves, selects or compares
elements, or rescales or shifts them onto the same grid. A source whose output is off its grid
(an analog ``IFNode(surrogate_function=Sigmoid(spiking=False))``, a ``LIAFNode``) emits a dense
tensor. A dense tensor of 0/1 values that did not come from a spike source is dense.

Each spike tensor carries a :class:`SpikeInfo`: its count range, its ``step`` (``values = step ·
counts``; the counts are then ``round(values / step)``, the values themselves when ``step`` is
1) or an explicit counts tensor where no single step describes it (a concatenation of tensors
with different steps, a mixed tensor). A *mixed* tensor (a concatenation or ``torch.where`` of
spike and dense tensors) also carries the mask of its dense elements; its counts are 0 there.

A spike tensor may also carry the exact histogram of its counts (elements per level). The source
neuron's histogram is computed once (it gives the firing statistics), and it stays exact through
operators that move every element a known number of times: a permutation of the elements
(view, permute, copy, pixel shuffle, flip ...), concatenation (the histograms add), a uniform
repetition (expand, repeat, nearest upsampling by integer factors: times the factor), zero
padding (zeros added), negation (mirrored) and scalar shifts (moved). An operator that keeps
only some elements (slicing, max pooling, indexing) drops it. Every cost that depends on the
multiset of counts only (a Linear's synaptic operations, the bit planes a layer needs) is then
read from the histogram instead of a pass over the tensor.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import torch
from torch.utils._pytree import tree_flatten, tree_map

from neurons.kernels import _grid_histogram_served, count_histogram_fused, serves, serves_step

__all__ = [
    "SpikeInfo",
    "count_histogram",
    "grid_histogram",
    "element_costs",
    "level_tables",
    "popcount_table",
    "spike_preserving_ops",
]

aten = torch.ops.aten


@dataclass(frozen=True)
class SpikeInfo:
    """What the counter knows about one spike tensor.

    Attributes:
        counts: integer-valued counts, same shape as the spike tensor; ``None`` means the
            counts are ``values / step`` (the values themselves when ``step`` is 1), which keeps
            no second tensor alive and costs nothing to propagate.
        count_min: lowest count the tensor can hold (< 0 for signed neurons).
        count_max: highest count the tensor can hold.
        source: qualified name of the spike source it came from.
        histogram: elements of this tensor per count level, ``histogram[i]`` = number of
            elements whose count is ``count_min + i`` (int64, ``count_max - count_min + 1``
            levels), or ``None`` where an operator selected a subset of the elements.
        step: value of one count (``values = step · counts``, ``step > 0``), or ``None`` where
            no single step describes the values (``counts`` is then given).
        dense: for a mixed tensor, 1 where the element is a dense value and 0 where it is a
            spike (same shape, the values' dtype; ``counts`` is given and 0 there); ``None``
            when every element is a spike.
        parts: a concatenation along ``part_dim`` kept as its inputs and their infos (None for
            a dense input): linear consumers bill each part by its kind without building the
            counts and mask of the whole, which :meth:`materialized` builds for other ops.
        part_dim: the dimension of that concatenation.
    """

    counts: torch.Tensor | None
    count_min: int
    count_max: int
    source: str
    histogram: torch.Tensor | None = None
    step: float | None = 1.0
    dense: torch.Tensor | None = None
    parts: tuple[tuple[torch.Tensor, SpikeInfo | None], ...] | None = None
    part_dim: int = 0
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def dense_parts(self) -> int:
        """Elements of the dense parts of a concatenation kept as parts (0 otherwise)."""
        if self.parts is None:
            return 0
        return sum(t.numel() for t, info in self.parts if info is None)

    def materialized(self, values: torch.Tensor) -> SpikeInfo:
        """This info with explicit counts and dense mask instead of ``parts`` (itself if it has
        none): what every operator other than a linear consumer needs."""
        if self.parts is None:
            return self
        cached = self._cache.get("materialized")
        if cached is None or cached[0] is not values:
            dim = self.part_dim
            counts = torch.cat(
                [torch.zeros_like(t) if i is None else i.counts_of(t) for t, i in self.parts], dim
            )
            dense = None
            if any(i is None or i.dense is not None for _, i in self.parts):
                dense = torch.cat(
                    [
                        torch.ones_like(t)
                        if i is None
                        else (torch.zeros_like(t) if i.dense is None else i.dense)
                        for t, i in self.parts
                    ],
                    dim,
                )
            flat = SpikeInfo(counts, self.count_min, self.count_max, self.source, self.histogram,
                             self.step, dense)  # fmt: skip
            cached = self._cache["materialized"] = (values, flat)
        return cached[1]

    def counts_of(self, values: torch.Tensor) -> torch.Tensor:
        """The integer-valued counts of the spike tensor ``values`` (whose info this is)."""
        if self.counts is not None:
            return self.counts
        if self.parts is not None:
            return self.materialized(values).counts_of(values)
        if self.step == 1:
            return values
        cached = self._cache.get("counts")
        if cached is None or cached[0] is not values:
            counts = torch.round(values.detach() / self.step)
            cached = self._cache["counts"] = (values, counts)
        return cached[1]

    def with_(self, **changes: Any) -> SpikeInfo:
        """A copy with ``changes`` (a fresh counts cache)."""
        return replace(self, **changes, _cache={})

    @property
    def level_max(self) -> int:
        """Largest spike magnitude, ``max(|count_min|, count_max)``."""
        return max(-self.count_min, self.count_max, 1)

    @property
    def label(self) -> str:
        """``spike[lo..hi]``: the kind shown in reports."""
        return f"spike[{self.count_min}..{self.count_max}]"

    @property
    def storage_bits(self) -> int:
        """Bits needed to store one count, ``ceil(log2(count_max - count_min + 1))``."""
        return max(1, (self.count_max - self.count_min).bit_length())


def popcount_table(level_max: int, device: torch.device) -> torch.Tensor:
    """``table[k] = popcount(k)`` for ``k = 0..level_max``, float64 on ``device``."""
    return torch.tensor(
        [bin(k).count("1") for k in range(level_max + 1)], dtype=torch.float64, device=device
    )


def level_tables(
    count_min: int, count_max: int, convention: str, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-level tables over the counts ``n = count_min .. count_max`` (int64 on ``device``).

    Returns:
        ``(cost, planes_pos, planes_neg)``: ``cost[i] = c(n)`` under the convention (``|n|``
        for ``"count"``, ``popcount(|n|)`` for ``"bitplane"``), ``planes_pos[i] =
        bit_length(max(n, 0))`` and ``planes_neg[i] = bit_length(max(-n, 0))``, so that for a
        histogram ``h`` over the same levels ``Σ h·cost`` is the tensor's ``Σ_i c(n_i)`` and
        ``max(planes_pos[h > 0])`` is ``P_+ = bit_length(max n^+)``.
    """
    levels = range(count_min, count_max + 1)
    if convention == "count":
        cost = [abs(n) for n in levels]
    else:
        cost = [bin(abs(n)).count("1") for n in levels]
    rows = [
        cost,
        [max(n, 0).bit_length() for n in levels],
        [max(-n, 0).bit_length() for n in levels],
    ]
    table = torch.tensor(rows, dtype=torch.int64, device=device)
    return table[0], table[1], table[2]


def element_costs(
    counts: torch.Tensor, level_max: int, convention: str, popcounts: torch.Tensor | None = None
) -> torch.Tensor:
    """Per-element cost ``c(n)`` of integer-valued counts, as an integer tensor (exact).

    ``c(n) = |n|`` (``"count"``) or ``popcount(|n|)`` (``"bitplane"``); magnitudes are clipped
    to ``level_max``. Works on a 4-byte integer copy of the counts (no float64 temporaries).

    Args:
        counts: integer-valued counts, any shape and dtype.
        level_max: largest magnitude the counts can reach.
        convention: ``"count"`` or ``"bitplane"``.
        popcounts: ``popcount(k)`` for ``k = 0..level_max`` (uint8 on the counts' device), to
            reuse a table; built when ``None``.

    Returns:
        int32 (``"count"``) or uint8 (``"bitplane"``) tensor of the counts' shape.
    """
    magnitude = counts.detach().to(torch.int32).abs_().clamp_max_(level_max)
    if convention == "count":
        return magnitude
    if popcounts is None:
        popcounts = popcount_table(level_max, counts.device).to(torch.uint8)
    return popcounts.index_select(0, magnitude.reshape(-1)).reshape(counts.shape)


def count_histogram(
    counts: torch.Tensor, count_min: int, count_max: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Elements per count level, in one ``bincount`` (no device sync).

    Counts whose range fits int8 are converted to int8 and counted through their uint8 view
    (two's complement puts ``n < 0`` in bin ``256 + n``): the narrowest index is the fastest
    bincount, and no offset pass is needed. Wider ranges use an int32 index with one bin below
    and one above the range.

    Args:
        counts: integer-valued counts, any shape and dtype.
        count_min: lowest level.
        count_max: highest level.

    Returns:
        ``(histogram, outside)``: int64 ``[count_max - count_min + 1]``, ``histogram[i]`` =
        elements equal to ``count_min + i``; and a 0-dim int64 count of elements outside the
        range (0 for a neuron that keeps its contract; int8 conversion of a float outside
        [-128, 127] is not defined, so for narrow ranges this check is best effort).
    """
    if serves(counts):  # CPU float32/float64: one fused pass (neurons.kernels)
        return count_histogram_fused(counts.detach(), count_min, count_max)
    flat = counts.detach().reshape(-1)
    levels = count_max - count_min + 1
    if -128 <= count_min and count_max <= 127:
        full = torch.bincount(flat.to(torch.int8).view(torch.uint8), minlength=256)
        if count_max < 0:
            hist = full[256 + count_min : 256 + count_max + 1]
        elif count_min < 0:
            hist = torch.cat((full[256 + count_min :], full[: count_max + 1]))
        else:
            hist = full[count_min : count_max + 1]
        return hist, flat.numel() - hist.sum()
    idx = flat.to(torch.int32).sub_(count_min - 1).clamp_(0, levels + 1)
    full = torch.bincount(idx, minlength=levels + 2)
    return full[1 : levels + 1], full[0] + full[levels + 1]


def grid_histogram(
    values: torch.Tensor, step: float, count_min: int, count_max: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Histogram of the counts ``round(values / step)``, and whether the values are on the grid.

    Returns:
        ``(histogram, outside, off_grid)``: as :func:`count_histogram`, plus a 0-dim int64
        count of the elements that are not ``step`` times an integer (``round(v / step) · step
        != v`` in the values' dtype, NaN included). A spike source with ``off_grid > 0``
        emitted analog values: its output is dense. One fused pass on CPU float32/float64.
    """
    if serves_step(values, step):  # CPU float32/float64: one fused pass (neurons.kernels)
        return _grid_histogram_served(values, step, count_min, count_max)
    v = values.detach()
    if not v.is_floating_point():
        v = v.to(torch.float64 if v.dtype == torch.int64 else torch.float32)
    if step == 1:
        counts = v
        off = torch.round(v) != v
    else:
        counts = torch.round(v / step)
        off = counts * step != v
    bounded = counts.nan_to_num(nan=count_max + 1.0).clamp(count_min - 1, count_max + 1)
    hist, outside = count_histogram(bounded, count_min, count_max)
    return hist, outside, off.sum()


def _constant_pad_is_zero(args: tuple[Any, ...], kwargs: dict[str, Any]) -> bool:
    value = args[2] if len(args) > 2 else kwargs.get("value", 0)
    return value == 0


#: Operators that move, copy or select elements (their spike inputs' counts follow them).
_MOVING = (
    "view _unsafe_view reshape _reshape_alias permute transpose t expand squeeze unsqueeze "
    "flatten unflatten slice select narrow split split_with_sizes unbind chunk clone contiguous "
    "detach alias cat stack upsample_nearest1d upsample_nearest2d upsample_nearest3d "
    "_upsample_nearest_exact1d _upsample_nearest_exact2d _upsample_nearest_exact3d "
    "pixel_shuffle pixel_unshuffle max_pool1d max_pool2d max_pool3d max_pool2d_with_indices "
    "max_pool3d_with_indices adaptive_max_pool1d adaptive_max_pool2d adaptive_max_pool3d "
    "channel_shuffle native_channel_shuffle repeat roll flip movedim index index_select gather "
    "take take_along_dim reflection_pad1d reflection_pad2d reflection_pad3d replication_pad1d "
    "replication_pad2d replication_pad3d _unsafe_index unfold diagonal tril triu"
).split()
#: Operators whose output is a spike tensor under a condition on their operands, handled one by
#: one in :func:`propagate`: rescaling, negation, products of spikes, shifts and fills by a
#: value on the grid, selection between spike tensors, dtype conversions and comparisons.
_VALUED = (
    "mul div neg add sub rsub where masked_fill _to_copy gt ge lt le eq ne constant_pad_nd "
    "clamp clamp_min clamp_max relu"
).split()
_COMPARISONS = frozenset("gt ge lt le eq ne".split())
#: Operators whose inputs may be partly dense (the output is then a mixed tensor).
_MIXING = frozenset(("cat", "stack", "where"))


def spike_preserving_ops() -> dict[Any, Callable[[tuple[Any, ...], dict[str, Any]], bool] | None]:
    """aten overload packets whose output can be a spike tensor, with an optional condition.

    Shape-only ops (view, reshape, permute, transpose, expand, squeeze/unsqueeze, flatten,
    slicing, select, split, unbind), copies (clone, contiguous, ``_to_copy``, detach), gathering
    (cat, stack), indexing (``index``, ``index_select``, ``gather``, ``take``), padding (zeros,
    reflect, replicate), nearest upsampling, pixel (un)shuffle, max and adaptive max pooling,
    ``where``, ``masked_fill``, comparisons with a scalar, negation, multiplication / division
    by a nonzero scalar, the product of two spike tensors, and adding or subtracting a scalar
    on the spike grid. :func:`propagate` decides from the operands whether the output is one.
    """
    ops: dict[Any, Callable[[tuple[Any, ...], dict[str, Any]], bool] | None] = {}
    for name in (*_MOVING, *_VALUED):
        packet = getattr(aten, name, None)
        if packet is not None:
            ops[packet] = None
    ops[aten.constant_pad_nd] = _constant_pad_is_zero
    return ops


# How an operator maps the multiset of its input counts onto its output (see the module doc).
_PERMUTING = frozenset(
    "view _unsafe_view reshape _reshape_alias permute transpose t squeeze unsqueeze flatten "
    "unflatten clone contiguous _to_copy detach alias pixel_shuffle pixel_unshuffle "
    "channel_shuffle native_channel_shuffle roll flip movedim".split()
)
_SELECTING = frozenset("slice select narrow split split_with_sizes unbind chunk".split())
_GATHERING = frozenset(("cat", "stack"))
_REPEATING = frozenset(("expand", "repeat"))
_NEAREST = frozenset(
    f"{kind}{d}d" for kind in ("upsample_nearest", "_upsample_nearest_exact") for d in (1, 2, 3)
)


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


def align_histogram(histogram: torch.Tensor, count_min: int, lo: int, hi: int) -> torch.Tensor:
    """A histogram over ``count_min..`` re-indexed over the wider range ``lo..hi``."""
    before = count_min - lo
    after = (hi - lo + 1) - before - histogram.numel()
    return torch.nn.functional.pad(histogram, (before, after))


def _propagated_histogram(
    name: str,
    args: tuple[Any, ...],
    infos: list[SpikeInfo],
    inputs: list[torch.Tensor],
    outs: list[torch.Tensor],
    count_min: int,
    count_max: int,
) -> torch.Tensor | None:
    """The exact histogram of the (single) output, or None where it is not known exactly."""
    if len(outs) != 1 or any(info.histogram is None for info in infos):
        return None
    out = outs[0]
    if name in _GATHERING:
        hists = [align_histogram(i.histogram, i.count_min, count_min, count_max) for i in infos]  # type: ignore[arg-type]
        return torch.stack(hists).sum(0) if len(hists) > 1 else hists[0]
    if len(infos) != 1:
        return None
    hist, x = infos[0].histogram, inputs[0]
    assert hist is not None
    if name in _PERMUTING or (name in _SELECTING and out.numel() == x.numel()):
        return hist if out.numel() == x.numel() else None
    if name in _REPEATING:
        if x.numel() == 0 or out.numel() % x.numel():
            return None
        return hist * (out.numel() // x.numel())
    if name in _NEAREST:
        times = _nearest_multiplicity(args, x, out)
        return None if times is None else hist * times
    if name == "constant_pad_nd":
        pads = args[1] if len(args) > 1 else ()
        if any(int(p) < 0 for p in pads) or not count_min <= 0 <= count_max:
            return None
        zero = torch.zeros_like(hist)
        zero[-count_min] = out.numel() - x.numel()
        return hist + zero
    return None


Lookup = Callable[[Any], "SpikeInfo | None"]
Marks = list[tuple[torch.Tensor, SpikeInfo]]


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


def _float_outputs(out: Any) -> list[torch.Tensor]:
    flat, _ = tree_flatten(out)
    return [o for o in flat if isinstance(o, torch.Tensor) and o.is_floating_point()]


def propagate(func: Any, args: tuple[Any, ...], kwargs: dict[str, Any], out: Any,
              lookup: Lookup) -> Marks:  # fmt: skip
    """The spike tensors among ``out`` of a spike-preserving op, with their :class:`SpikeInfo`.

    Moving ops (views, copies, gathering, indexing, padding, pooling) need every floating-point
    tensor argument to be a spike tensor (integer and bool arguments are indices, masks and
    conditions); ``cat``, ``stack`` and ``where`` also take dense tensors and give a mixed
    tensor. The valued ops are decided by :func:`_valued`.

    Returns:
        ``(output tensor, SpikeInfo)`` pairs to mark; empty if no output is a spike tensor.
    """
    name = func._overloadpacket.__name__
    raw = lookup

    def lookup(t: Any) -> SpikeInfo | None:  # noqa: F811 - a concatenation kept as parts
        info = raw(t)
        return info if info is None or info.parts is None else info.materialized(t)

    if name == "cat":
        kept = _cat_parts(args, kwargs, out, raw)
        if kept is not None:
            return kept
    if name in _VALUED_SET:
        return _valued(name, func, args, kwargs, out, lookup)
    return _moved(name, func, args, kwargs, out, lookup)


def _cat_parts(
    args: tuple[Any, ...], kwargs: dict[str, Any], out: Any, lookup: Lookup
) -> Marks | None:
    """A concatenation with a dense input, or of inputs with different steps, kept as its
    parts (None: the plain path applies)."""
    tensors = args[0] if args else kwargs.get("tensors")
    if not isinstance(out, torch.Tensor) or not isinstance(tensors, (list, tuple)):
        return None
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
    hists = [i.histogram for i in spikes]
    lo = min(i.count_min for i in spikes)
    hi = max(i.count_max for i in spikes)
    hist = None
    if all(h is not None for h in hists):
        hist = torch.stack([align_histogram(i.histogram, i.count_min, lo, hi) for i in spikes]).sum(
            0
        )  # type: ignore[arg-type]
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


def _moved(name: str, func: Any, args: tuple[Any, ...], kwargs: dict[str, Any], out: Any,
           lookup: Lookup) -> Marks:  # fmt: skip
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
            if name not in _MIXING:
                return []
            dense_inputs += 1
            continue
        infos.append(info)
        inputs.append(a)
    if not infos:
        return []
    outs = _float_outputs(out)
    count_min = min(info.count_min for info in infos)
    count_max = max(info.count_max for info in infos)
    source = infos[0].source
    steps = {info.step for info in infos}
    step = steps.pop() if len(steps) == 1 else None
    hist = _propagated_histogram(name, args, infos, inputs, outs, count_min, count_max)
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
    counts_out = _float_outputs(func(*new_args, **new_kwargs))
    masks_out: list[Any] = [None] * len(counts_out)
    if mixed:
        new_args, new_kwargs = tree_map(mask_arg, (args, kwargs))
        masks_out = _float_outputs(func(*new_args, **new_kwargs))
    return [
        (o, SpikeInfo(c, count_min, count_max, source, hist, step, m))
        for o, c, m in zip(outs, counts_out, masks_out, strict=True)
    ]


def _valued(name: str, func: Any, args: tuple[Any, ...], kwargs: dict[str, Any], out: Any,
            lookup: Lookup) -> Marks:  # fmt: skip
    """Ops that keep spikes spikes depending on their operands (see spike_preserving_ops)."""
    if not isinstance(out, torch.Tensor):
        return []
    x = args[0] if args else None
    info = lookup(x)
    if name == "where":
        return _where(func, args, kwargs, out, lookup)
    if name in ("mul", "div"):
        return _product(name, args, out, lookup)
    if info is None or not isinstance(x, torch.Tensor):
        return []
    if name == "constant_pad_nd":
        return _moved(name, func, args, kwargs, out, lookup)
    if name == "_to_copy" and out.is_floating_point():  # the same numbers in another dtype
        return [(out, info.with_())]
    if name == "neg":
        return [(out, _negated(info))]
    if name == "_to_copy":
        if out.dtype == torch.bool and info.dense is None:
            return [(out, _binary(info))]
        limits = torch.iinfo(out.dtype)
        fits = limits.min <= info.count_min and info.count_max <= limits.max
        if info.step == 1 and info.counts is None and info.dense is None and fits:
            return [(out, info.with_())]  # an integer dtype that holds every count
        return []
    if info.dense is not None:
        return []
    if name in _COMPARISONS:
        other = scalar_value(args[1], lookup) if len(args) > 1 else None
        if other is None or not out.dtype == torch.bool:
            return []
        return [(out, SpikeInfo(None, 0, 1, info.source))]
    if name in ("add", "sub", "rsub"):
        return _shifted(name, args, kwargs, x, info, out, lookup)
    if name in ("clamp", "clamp_min", "clamp_max", "relu"):
        return _clamped(name, args, kwargs, x, info, out, lookup)
    if name == "masked_fill":
        value = scalar_value(args[2], lookup) if len(args) > 2 else None
        k = None if value is None else on_grid(value, info.step, x.dtype)
        if k is None:
            return []
        lo, hi = min(info.count_min, k), max(info.count_max, k)
        if info.counts is None:
            return [(out, SpikeInfo(None, lo, hi, info.source, None, info.step))]
        counts = info.counts.masked_fill(args[1], k)
        return [(out, SpikeInfo(counts, lo, hi, info.source, None, info.step))]
    return []


def _negated(info: SpikeInfo) -> SpikeInfo:
    hist = None if info.histogram is None else info.histogram.flip(0)
    counts = None if info.counts is None else -info.counts
    return SpikeInfo(counts, -info.count_max, -info.count_min, info.source, hist, info.step,
                     info.dense)  # fmt: skip


def _binary(info: SpikeInfo) -> SpikeInfo:
    """``x != 0`` as a binary spike tensor (a bool conversion): counts 0 stay 0, others are 1."""
    hist = None
    if info.histogram is not None and info.count_min <= 0 <= info.count_max:
        zeros = info.histogram[-info.count_min]
        hist = torch.stack((zeros, info.histogram.sum() - zeros))
    return SpikeInfo(None, 0, 1, info.source, hist)


def _shifted(name: str, args: tuple[Any, ...], kwargs: dict[str, Any], x: torch.Tensor,
             info: SpikeInfo, out: torch.Tensor, lookup: Lookup) -> Marks:  # fmt: skip
    """``x ± c`` and ``c − x`` for a scalar ``c`` on the grid: the counts shift by ``c/step``."""
    other = scalar_value(args[1], lookup) if len(args) > 1 else None
    alpha = args[2] if len(args) > 2 else kwargs.get("alpha", 1)
    if other is None or not isinstance(alpha, (int, float)):
        return []
    if name == "rsub":  # other - alpha * x
        if alpha != 1:
            return []
        k = on_grid(other, info.step, x.dtype)
        if k is None:
            return []
        hist = None if info.histogram is None else info.histogram.flip(0)
        counts = None if info.counts is None else k - info.counts
        return [(out, SpikeInfo(counts, k - info.count_max, k - info.count_min, info.source, hist,
                                info.step))]  # fmt: skip
    shift = other * alpha * (1 if name == "add" else -1)
    k = on_grid(shift, info.step, x.dtype)
    if k is None:
        return []
    counts = None if info.counts is None else info.counts + k
    return [(out, SpikeInfo(counts, info.count_min + k, info.count_max + k, info.source,
                            info.histogram, info.step))]  # fmt: skip


def _clamped(name: str, args: tuple[Any, ...], kwargs: dict[str, Any], x: torch.Tensor,
              info: SpikeInfo, out: torch.Tensor, lookup: Lookup) -> Marks:  # fmt: skip
    """``clamp`` / ``relu`` with bounds on the grid: the counts are clamped to ``bound/step``."""
    if name == "relu":
        bounds: list[Any] = [0.0, None]
    elif name == "clamp":
        bounds = [args[1] if len(args) > 1 else kwargs.get("min"),
                  args[2] if len(args) > 2 else kwargs.get("max")]  # fmt: skip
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


def _product(name: str, args: tuple[Any, ...], out: torch.Tensor, lookup: Lookup) -> Marks:
    """``x · c`` and ``x / c`` by a nonzero scalar (the factor folds into the step; a negative
    one mirrors the counts), and the product of two spike tensors (the counts multiply)."""
    if len(args) < 2:
        return []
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
        return [(out, SpikeInfo(counts, min(ends), max(ends), info_a.source, None, step))]
    if info_a is None and name == "mul":  # c * x
        a, b, info_a = b, a, info_b
    if info_a is None or not isinstance(a, torch.Tensor):
        return []
    factor = scalar_value(b, lookup)
    if factor is None or factor == 0 or out.numel() != a.numel():
        return []
    return [(out, rescaled(info_a, factor if name == "mul" else 1 / factor))]


def rescaled(info: SpikeInfo, factor: float) -> SpikeInfo:
    """The info of ``values · factor`` (``factor != 0``): the factor's magnitude folds into the
    step, its sign mirrors the counts."""
    step = None if info.step is None else info.step * abs(factor)
    scaled = info.with_(step=step)
    return _negated(scaled) if factor < 0 else scaled


def _where(func: Any, args: tuple[Any, ...], kwargs: dict[str, Any], out: torch.Tensor,
           lookup: Lookup) -> Marks:  # fmt: skip
    """``where(cond, a, b)``: a spike tensor where both sides are spike tensors or scalars on
    their grid; a mixed tensor where one side is dense."""
    if len(args) < 3 or not isinstance(args[0], torch.Tensor):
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
        lo, hi = (0, 1) if c > 0 else (-1, 0)
        return [(out, SpikeInfo(None, lo, hi, condition.source, None, abs(c)))]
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
        return _moved("where", func, args, kwargs, out, lookup)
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


_VALUED_SET = frozenset(_VALUED)
