"""The spike coster: what reading a spike tensor costs a linear operator, exactly.

``c(n)`` is the convention's per-element cost of a count ``n`` (``count``: ``|n|``;
``bitplane``: ``popcount(|n|)``, plus ``P_+ + P_- - 1`` plane-combining additions per output
element). :class:`SpikeCoster` evaluates ``Σ_i c(n_i)·fanout_i`` by the cheapest exact route:
from the tensor's histogram where it is known (no pass), else one pass in 1- or 4-byte
integers; for convolutions, a constant fan-out needs only the total, a stride-1 fan-out that
is constant but for a few border rows and columns reads only those
(``F = (m_h − δ_h) ⊗ (m_w − δ_w)``), and CPU 4-D inputs take one fused pass
(:func:`neurons.energy_kernels.spike_cost_map`). Its caches are typed: level tables by count range,
popcount tables by magnitude, histogram summaries by histogram; conv fan-out maps by geometry
(shared by every profile).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch

from neurons.energy_kernels import spike_cost_map

from .spikes import SpikeInfo, element_costs, level_tables, popcount_table

__all__ = ["FanOut", "SpikeCoster", "conv_fanout_1d", "conv_macs", "fanout_map"]

Count = Any  # a Python int or a 0-dim integer tensor (no device sync per operator)


def conv_macs(
    x_shape: Sequence[int], w_shape: Sequence[int], out_shape: Sequence[int], transposed: bool
) -> int:
    """Dense MACs of one convolution (``FlopCounterMode``'s FLOPs / 2, bias excluded).

    Args:
        x_shape: input ``[N, C_in, *S_in]``.
        w_shape: weight ``[C_out, C_in/G, *K]`` (transposed: ``[C_in, C_out/G, *K]``).
        out_shape: output ``[N, C_out, *S_out]``.
        transposed: whether the conv is transposed.
    """
    spatial = x_shape[2:] if transposed else out_shape[2:]
    return x_shape[0] * math.prod(spatial) * math.prod(w_shape)


def conv_fanout_1d(in_size: int, out_size: int, kernel: int, stride: int, padding: int,
                   dilation: int, transposed: bool) -> list[int]:  # fmt: skip
    """How many (output position, kernel tap) pairs each input position reaches, along one dim.

    Regular conv: ``f(i) = #{(o, k): o·stride + k·dilation − padding = i}``; transposed conv:
    ``f(i) = #{k: 0 <= i·stride + k·dilation − padding < out_size}``; ``0 <= o < out_size``,
    ``0 <= k < kernel``.
    """
    fan = [0] * in_size
    if transposed:
        for i in range(in_size):
            base = i * stride - padding
            fan[i] = sum(1 for k in range(kernel) if 0 <= base + k * dilation < out_size)
        return fan
    for o in range(out_size):
        base = o * stride - padding
        for k in range(kernel):
            i = base + k * dilation
            if 0 <= i < in_size:
                fan[i] += 1
    return fan


_Border = tuple[int, torch.Tensor | None, torch.Tensor | None]


@dataclass
class FanOut:
    """A conv's input fan-out ``F = f_0 ⊗ f_1 ⊗ …`` in the forms the coster uses.

    Attributes:
        map: the full map ``F`` (float64, the input's spatial shape).
        constant: its value where it is the same at every position, else None.
        border: 2-D only, ``f_d = m_d − δ_d`` with ``m_d = max f_d``: per dim ``(m_d,
            positions where δ_d ≠ 0, δ_d there)`` (int64), when those rows and columns hold
            fewer elements than the map; else None.
    """

    map: torch.Tensor
    constant: int | None
    border: tuple[_Border, _Border] | None

    @classmethod
    def build(cls, vectors: list[list[int]], device: torch.device) -> FanOut:
        fan_map = torch.ones((), dtype=torch.float64, device=device)
        for f in vectors:
            fan_map = fan_map.unsqueeze(-1) * torch.tensor(f, dtype=torch.float64, device=device)
        constant: int | None = None
        if all(f and min(f) == max(f) for f in vectors):
            constant = math.prod(f[0] for f in vectors)
        border = None
        if constant is None and len(vectors) == 2 and all(vectors):
            parts: list[_Border] = []
            for f in vectors:
                top = max(f)
                where = [i for i, v in enumerate(f) if v != top]
                if where:
                    idx = torch.tensor(where, dtype=torch.int64, device=device)
                    deficit = torch.tensor([top - f[i] for i in where], device=device)
                    parts.append((top, idx, deficit))
                else:
                    parts.append((top, None, None))
            height, width = len(vectors[0]), len(vectors[1])
            n_rows = 0 if parts[0][1] is None else parts[0][1].numel()
            n_cols = 0 if parts[1][1] is None else parts[1][1].numel()
            if n_rows * width + height * n_cols < height * width:
                border = (parts[0], parts[1])
        return cls(fan_map, constant, border)


#: Fan-out maps by conv geometry and device, shared by every profile (a network's geometries
#: repeat from one pass to the next; building them took a visible share of a small pass).
_FANOUTS: dict[tuple[Any, ...], FanOut] = {}
_FANOUT_CACHE_SIZE = 512


def fanout_map(in_spatial: Sequence[int], out_spatial: Sequence[int], kernel: Sequence[int],
               stride: Sequence[int], padding: Sequence[int], dilation: Sequence[int],
               transposed: bool, device: torch.device) -> FanOut:  # fmt: skip
    """The fan-out ``F[pos] = Π_d f_d(pos_d)`` of a conv's input positions (cached)."""
    key = (tuple(in_spatial), tuple(out_spatial), tuple(kernel), tuple(stride), tuple(padding),
           tuple(dilation), transposed, device)  # fmt: skip
    fan = _FANOUTS.get(key)
    if fan is None:

        def per_dim(values: Sequence[int], d: int) -> int:
            return values[d] if len(values) > 1 else values[0]

        vectors = [
            conv_fanout_1d(in_spatial[d], out_spatial[d], kernel[d], per_dim(stride, d),
                           per_dim(padding, d), per_dim(dilation, d), transposed)
            for d in range(len(in_spatial))
        ]  # fmt: skip
        if len(_FANOUTS) >= _FANOUT_CACHE_SIZE:
            _FANOUTS.clear()
        fan = _FANOUTS[key] = FanOut.build(vectors, device)
    return fan


def _counts_select(x: torch.Tensor, info: SpikeInfo, dim: int, index: torch.Tensor) -> torch.Tensor:
    """The counts of ``x.index_select(dim, index)``, without the counts of the whole tensor."""
    if info.counts is not None:
        return info.counts.index_select(dim, index)
    part = x.index_select(dim, index)
    return part if info.step == 1 else torch.round(part / info.step)


def _largest(values: list[Any]) -> Any:
    """max() of Python integers and 0-dim tensors (a tensor as soon as one is)."""
    if all(isinstance(v, int) for v in values):
        return max(values, default=0)
    result = torch.as_tensor(values[0])
    for v in values[1:]:
        result = torch.maximum(result, torch.as_tensor(v, device=result.device))
    return result


class SpikeCoster:
    """Exact spike costs under one convention, with the pass's typed caches."""

    def __init__(self, convention: str) -> None:
        self.convention = convention
        self._levels: dict[tuple[int, int, torch.device], Any] = {}
        self._popcounts: dict[tuple[int, torch.device], torch.Tensor] = {}
        self._abs_levels: dict[tuple[int, int, torch.device], torch.Tensor] = {}
        self._summaries: dict[int, tuple[torch.Tensor, int, tuple[int, int, int, int]]] = {}

    def level_tables(self, info: SpikeInfo, device: torch.device) -> Any:
        """:func:`energy.spikes.level_tables` for ``info``'s count range (cached)."""
        key = (info.count_min, info.count_max, device)
        tables = self._levels.get(key)
        if tables is None:
            tables = level_tables(info.count_min, info.count_max, self.convention, device)
            self._levels[key] = tables
        return tables

    def element_costs(self, counts: torch.Tensor, info: SpikeInfo) -> torch.Tensor:
        """Per-element cost ``c(n)`` of ``counts`` (the counts of ``info``'s tensor, or a part)."""
        popcounts = None
        if self.convention == "bitplane":
            key = (info.level_max, counts.device)
            popcounts = self._popcounts.get(key)
            if popcounts is None:
                popcounts = popcount_table(info.level_max, counts.device).to(torch.uint8)
                self._popcounts[key] = popcounts
        return element_costs(counts, info.level_max, self.convention, popcounts)

    def _sum_dtype(self, info: SpikeInfo, terms: int) -> torch.dtype:
        """int32 where a sum of ``terms`` element costs cannot overflow it, else int64."""
        top = info.level_max if self.convention == "count" else info.level_max.bit_length()
        return torch.int32 if terms * top < 2**31 else torch.int64

    def summary(self, info: SpikeInfo) -> tuple[int, int, int, int]:
        """``(Σ h·|n|, Σ h·popcount(|n|), P_+, P_-)`` of a CPU histogram, in Python integers (a
        few levels: cheaper than a handful of tiny torch ops). Cached per histogram: views of
        a spike tensor share it."""
        hist = info.histogram
        assert hist is not None
        cached = self._summaries.get(id(hist))
        if cached is None or cached[0] is not hist or cached[1] != info.count_min:
            counts = hist.tolist()
            levels = range(info.count_min, info.count_min + len(counts))
            pairs = [(h, n) for h, n in zip(counts, levels, strict=True) if h]
            top = max((n for _, n in pairs), default=0)
            bottom = min((n for _, n in pairs), default=0)
            values = (
                sum(h * abs(n) for h, n in pairs),
                sum(h * abs(n).bit_count() for h, n in pairs),
                max(top, 0).bit_length(),
                max(-bottom, 0).bit_length(),
            )
            cached = self._summaries[id(hist)] = (hist, info.count_min, values)
        return cached[2]

    def total(self, t: torch.Tensor, info: SpikeInfo) -> Count:
        """``Σ_i c(n_i)`` over the whole tensor: a Python int from a CPU histogram, else a
        0-dim int64 tensor (from the histogram's levels, or one pass; no device sync)."""
        hist = info.histogram
        if hist is not None:
            if hist.is_cpu:
                return self.summary(info)[0 if self.convention == "count" else 1]
            cost, _, _ = self.level_tables(info, hist.device)
            return (hist * cost).sum()
        counts = info.counts_of(t)
        return self.element_costs(counts, info).sum(dtype=torch.int64)

    def cost_map(self, counts: torch.Tensor, info: SpikeInfo, dim: tuple[int, ...]) -> torch.Tensor:
        """``Σ c(n)`` of ``counts`` over ``dim`` (integer tensor of the remaining dims)."""
        per = self.element_costs(counts, info)
        terms = math.prod(counts.shape[d] for d in dim)
        return per.sum(dim=dim, dtype=self._sum_dtype(info, terms))

    def abs_total(self, t: torch.Tensor, info: SpikeInfo) -> Count:
        """``Σ_i |n_i|``: the spike count of a tensor (a Python int or a 0-dim int64)."""
        if self.convention == "count":
            return self.total(t, info)
        hist = info.histogram
        if hist is not None and hist.is_cpu:
            return self.summary(info)[0]
        if hist is not None:
            key = (info.count_min, info.count_max, hist.device)
            levels = self._abs_levels.get(key)
            if levels is None:
                levels = torch.arange(info.count_min, info.count_max + 1, device=hist.device).abs()
                self._abs_levels[key] = levels
            return (hist * levels).sum()
        return info.counts_of(t).detach().abs().sum(dtype=torch.float64).round().to(torch.int64)

    def _plane_pair(self, t: torch.Tensor, info: SpikeInfo) -> tuple[Any, Any]:
        """``(P_+, P_-)`` = ``(bit_length(max n^+), bit_length(max n^-))`` of a spike tensor:
        Python integers from a CPU histogram, else 0-dim tensors from the levels present in its
        histogram or from its min and max (no sync)."""
        hist = info.histogram
        if hist is not None and hist.is_cpu:
            return self.summary(info)[2:]
        if hist is not None:  # the levels present
            _, planes_pos, planes_neg = self.level_tables(info, hist.device)
            present = hist > 0
            return (planes_pos * present).max(), (planes_neg * present).max()
        counts = info.counts_of(t).detach()
        if counts.numel() == 0:
            return 0, 0
        lo, hi = torch.aminmax(counts)
        _, planes_pos, planes_neg = self.level_tables(info, counts.device)
        top = info.count_max - info.count_min
        # planes_* are indexed by level - count_min; max n^+ and max n^- lie in the range.
        hi_index = (hi.clamp_min(0) - info.count_min).clamp(0, top).long()
        lo_index = (lo.clamp_max(0) - info.count_min).clamp(0, top).long()
        return planes_pos[hi_index], planes_neg[lo_index]

    def shift_adds(self, t: torch.Tensor, info: SpikeInfo, outputs: int) -> Count:
        """Plane-combining additions: ``(P_+ + P_- - 1)·outputs`` (0 under ``count``).

        ``P_± = bit_length(max n^±)`` over the whole tensor, as ``neurons.bitplane`` splits the
        positive and negative parts into the planes the data needs. A concatenation kept as
        parts takes the largest of its spike parts' planes.
        """
        if self.convention != "bitplane":
            return 0
        if info.parts is not None:
            pairs = [self._plane_pair(p, i) for p, i in info.parts if i is not None]
            pos = _largest([p for p, _ in pairs])
            neg = _largest([n for _, n in pairs])
        else:
            pos, neg = self._plane_pair(t, info)
        planes = pos + neg
        if isinstance(planes, int):
            return max(planes - 1, 0) * outputs
        return (planes - 1).clamp_min(0) * outputs

    def conv_synops(self, x: torch.Tensor, info: SpikeInfo, fan: FanOut) -> Count:
        """``Σ_i c(n_i)·F[pos_i]`` over the conv input (times ``C_out/G`` by the caller).

        Three exact evaluations, the cheapest that applies: a constant fan-out (1x1 convs,
        non-overlapping kernels) needs only the total ``Σ c``; a 2-D fan-out that is constant
        but for a few border rows and columns (stride-1 convs: ``f_d = m_d − δ_d``) needs the
        total and the costs of those rows and columns only, by

        ``Σ S·F = m_h·m_w·Σ S − m_w·Σ_h δ_h·R_h − m_h·Σ_w δ_w·C_w + Σ_{h,w} δ_h·δ_w·S``

        with ``S`` the per-position costs summed over batch and channels, ``R``/``C`` its row and
        column sums; otherwise the per-position costs ``S`` weighted by the full map. The first
        two read the total from the histogram where it is known.
        """
        if fan.constant is not None:
            return self.total(x, info) * fan.constant
        values, step = (x, info.step) if info.counts is None else (info.counts, 1.0)
        if step is not None:  # CPU, 4-D: one fused pass over the values (neurons.kernels)
            fused = spike_cost_map(values, step, info.level_max, self.convention == "bitplane")
            if fused is not None:
                return (fused.to(torch.float64) * fan.map).sum()
        border = fan.border
        if border is not None and info.histogram is not None:
            (m_h, rows, d_rows), (m_w, cols, d_cols) = border
            synops = self.total(x, info) * (m_h * m_w)
            if rows is not None:
                s_rows = self.cost_map(_counts_select(x, info, 2, rows), info, (0, 1))  # [r, W]
                r_sums = s_rows.sum(1, dtype=torch.int64)
                synops = synops - m_w * (d_rows * r_sums).sum()
                if cols is not None:
                    corner = s_rows.index_select(1, cols).to(torch.int64)
                    synops = synops + (d_rows.unsqueeze(1) * corner * d_cols).sum()
            if cols is not None:
                s_cols = self.cost_map(_counts_select(x, info, 3, cols), info, (0, 1))  # [H, c]
                c_sums = s_cols.sum(0, dtype=torch.int64)
                synops = synops - m_h * (d_cols * c_sums).sum()
            return synops
        spatial = self.cost_map(info.counts_of(x), info, (0, 1))
        return (spatial.to(torch.float64) * fan.map).sum()


def mixed_conv_macs(x: torch.Tensor, dense: torch.Tensor, fan: FanOut, macs: int,
                    c_out_per_group: int) -> torch.Tensor:  # fmt: skip
    """MACs of the dense elements of a mixed conv input (0-dim int64, no sync).

    Where the dense part is whole channels (a concatenation along channels), they are the
    dense MACs of those channels, padding taps included, as for a dense input:
    ``macs · dense channels / C_in``. Otherwise each dense element costs its fan-out.
    """
    reduce = (0, *range(2, x.dim()))
    whole = dense.amin(dim=reduce)  # 1 for a channel that is dense everywhere
    channel_split = torch.equal(whole, dense.amax(dim=reduce)) if x.numel() else True
    if channel_split:
        per_channel = macs // x.shape[1]
        return (whole.sum() * per_channel).round().to(torch.int64)
    spatial = dense.sum(dim=(0, 1), dtype=torch.float64)
    return ((spatial * fan.map).sum() * c_out_per_group).round().to(torch.int64)
