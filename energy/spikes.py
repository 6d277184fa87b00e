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

from dataclasses import dataclass, field, replace
from typing import Any

import torch

from neurons.energy_kernels import _grid_histogram_served, count_histogram_fused
from neurons.kernels import serves, serves_step

__all__ = [
    "SpikeInfo",
    "count_histogram",
    "grid_histogram",
    "element_costs",
    "level_tables",
    "popcount_table",
]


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
        pending: not yet known to be spikes, checked by value when a linear operator reads
            it (:mod:`energy.counting`): ``"buffer"`` for an uninitialised buffer that spike
            tensors were copied into (circular padding; ``step`` is theirs, None until the
            first copy), or the name of an operator without a spike rule whose inputs were
            spikes (the safety net). None for a spike tensor.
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
    pending: str | None = None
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
