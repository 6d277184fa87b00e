"""Spike tensors: known by origin, followed through spike-preserving operators.

A tensor is a spike tensor only because of where it comes from: it is the output of a
:class:`spikingjelly.activation_based.neuron.BaseNode` (this includes every ``neurons`` neuron),
or it was derived from one by an operator that moves, copies or selects elements without
computing new values. Values are never inspected to decide: a dense tensor of 0/1 values is dense.

Each spike tensor carries a :class:`SpikeInfo`: its integer counts (the count of every element, so
that ``output = step · counts`` for ``neurons``' multi-level neurons, ``counts = output`` for
SpikingJelly's binary ``IFNode``/``LIFNode`` and integer ``ILIFNode``) and its count range.
Propagation applies the same aten operator to the counts tensor, so the counts stay aligned with
the values element by element.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch.utils._pytree import tree_flatten, tree_map

__all__ = [
    "SpikeInfo",
    "bit_length_table",
    "bitplane_count",
    "count_range_of",
    "num_planes",
    "popcount_table",
    "spike_preserving_ops",
]

aten = torch.ops.aten


@dataclass(frozen=True)
class SpikeInfo:
    """What the counter knows about one spike tensor.

    Attributes:
        counts: integer-valued counts, same shape as the spike tensor; ``None`` means the spike
            tensor's own values are its counts (binary / integer SpikingJelly neurons), which
            avoids keeping a second reference to it alive.
        count_min: lowest count the source neuron can emit (< 0 for signed neurons).
        count_max: highest count the source neuron can emit.
        source: qualified name of the neuron module it came from.
    """

    counts: torch.Tensor | None
    count_min: int
    count_max: int
    source: str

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


def num_planes(level_max: int) -> int:
    """Number of bit planes P for counts of magnitude up to ``level_max``.

    ``P = bit_length(level_max)``, e.g. 6 for an MSF neuron with D = 32, 1 for binary spikes.
    """
    return max(1, int(level_max).bit_length())


def popcount_table(level_max: int, device: torch.device) -> torch.Tensor:
    """``table[k] = popcount(k)`` for ``k = 0..level_max``, float64 on ``device``."""
    return torch.tensor(
        [bin(k).count("1") for k in range(level_max + 1)], dtype=torch.float64, device=device
    )


def bit_length_table(level_max: int, device: torch.device) -> torch.Tensor:
    """``table[k] = bit_length(k)`` for ``k = 0..level_max``, float64 on ``device``."""
    return torch.tensor(
        [k.bit_length() for k in range(level_max + 1)], dtype=torch.float64, device=device
    )


def bitplane_count(counts: torch.Tensor, level_max: int) -> torch.Tensor:
    """Accumulations per element under the bit-plane convention: ``popcount(|n|)``.

    Args:
        counts: integer-valued counts, any shape.
        level_max: largest magnitude the counts can reach.

    Returns:
        float64 tensor of the same shape.
    """
    table = popcount_table(level_max, counts.device)
    return table[counts.abs().clamp_max(level_max).long()]


def count_range_of(module: torch.nn.Module, counts: torch.Tensor) -> tuple[int, int]:
    """The count range ``(count_min, count_max)`` a neuron module can emit.

    Order of evidence: the ``neurons`` contract (``count_min`` / ``count_max`` properties), then a
    SpikingJelly multi-level surrogate (``surrogate_function.max_spike_count``, ILIFNode), then
    the observed range of this call widened to include ``[0, 1]`` (binary IF/LIF neurons).
    """
    lo = getattr(module, "count_min", None)
    hi = getattr(module, "count_max", None)
    if isinstance(lo, int) and isinstance(hi, int):
        return lo, hi
    surrogate = getattr(module, "surrogate_function", None)
    max_count = getattr(surrogate, "max_spike_count", None)
    if isinstance(max_count, int):
        return 0, max_count
    if counts.numel() == 0:
        return 0, 1
    lo_t, hi_t = torch.aminmax(counts.detach())
    lo_v, hi_v = int(lo_t.floor().item()), int(hi_t.ceil().item())
    return min(0, lo_v), max(1, hi_v)


def _constant_pad_is_zero(args: tuple[Any, ...], kwargs: dict[str, Any]) -> bool:
    value = args[2] if len(args) > 2 else kwargs.get("value", 0)
    return value == 0


def _scalar_factor(args: tuple[Any, ...], kwargs: dict[str, Any]) -> bool:
    # Multiplying by a nonzero scalar keeps every count (the factor folds into the step), e.g. the
    # q·scale of a decomposed scaled_dot_product_attention.
    if len(args) < 2:
        return False
    other = args[1]
    if isinstance(other, torch.Tensor):
        return other.dim() == 0 and not other.is_complex()
    return isinstance(other, (int, float)) and other != 0


def spike_preserving_ops() -> dict[Any, Callable[[tuple[Any, ...], dict[str, Any]], bool] | None]:
    """aten overload packets that keep spikes spikes, with an optional condition on the args.

    Shape-only ops (view, reshape, permute, transpose, expand, squeeze/unsqueeze, flatten,
    slicing, select, split, unbind), copies (clone, contiguous, ``_to_copy``, detach), gathering
    (cat, stack), constant padding with zeros, nearest upsampling, pixel (un)shuffle, max
    pooling, and multiplication / division by a nonzero scalar.
    """
    ops: dict[Any, Callable[[tuple[Any, ...], dict[str, Any]], bool] | None] = {}
    for name in (
        "view",
        "_unsafe_view",
        "reshape",
        "_reshape_alias",
        "permute",
        "transpose",
        "t",
        "expand",
        "squeeze",
        "unsqueeze",
        "flatten",
        "unflatten",
        "slice",
        "select",
        "narrow",
        "split",
        "split_with_sizes",
        "unbind",
        "chunk",
        "clone",
        "contiguous",
        "_to_copy",
        "detach",
        "alias",
        "cat",
        "stack",
        "upsample_nearest1d",
        "upsample_nearest2d",
        "upsample_nearest3d",
        "_upsample_nearest_exact1d",
        "_upsample_nearest_exact2d",
        "_upsample_nearest_exact3d",
        "pixel_shuffle",
        "pixel_unshuffle",
        "max_pool1d",
        "max_pool2d",
        "max_pool3d",
        "max_pool2d_with_indices",
        "max_pool3d_with_indices",
        "channel_shuffle",
        "native_channel_shuffle",
        "repeat",
        "roll",
        "flip",
        "movedim",
    ):
        packet = getattr(aten, name, None)
        if packet is not None:
            ops[packet] = None
    ops[aten.constant_pad_nd] = _constant_pad_is_zero
    ops[aten.mul] = _scalar_factor
    ops[aten.div] = _scalar_factor
    return ops


def propagate(
    func: Any,
    args: tuple[Any, ...],
    kwargs: dict[str, Any],
    out: Any,
    lookup: Callable[[torch.Tensor], SpikeInfo | None],
) -> list[tuple[torch.Tensor, SpikeInfo]]:
    """Apply a spike-preserving op to the counts of its spike inputs.

    Every tensor argument must be a spike tensor (a cat of a spike tensor with a dense one is
    dense). ``mul``/``div`` by a scalar are the exception: the factor rescales the values, not
    the counts (its sign is applied, so counts keep the sign of the values; a zero factor gives a
    dense zero tensor).

    Returns:
        ``(output tensor, SpikeInfo)`` pairs to mark; empty if the output is not a spike tensor.
    """
    if func._overloadpacket in (aten.mul, aten.div):
        return _propagate_scaling(args, out, lookup)
    flat_args, _ = tree_flatten((args, kwargs))
    infos: list[SpikeInfo] = []
    for a in flat_args:
        if isinstance(a, torch.Tensor):
            info = lookup(a)
            if info is None:
                return []
            infos.append(info)
    if not infos:
        return []
    count_min = min(info.count_min for info in infos)
    count_max = max(info.count_max for info in infos)
    source = infos[0].source
    out_flat, _ = tree_flatten(out)
    if all(info.counts is None for info in infos):
        return [
            (o, SpikeInfo(None, count_min, count_max, source))
            for o in out_flat
            if isinstance(o, torch.Tensor) and o.is_floating_point()
        ]

    def substitute(a: Any) -> Any:
        if isinstance(a, torch.Tensor):
            info = lookup(a)
            if info is not None and info.counts is not None:
                return info.counts
        return a

    new_args, new_kwargs = tree_map(substitute, (args, kwargs))
    counts_flat, _ = tree_flatten(func(*new_args, **new_kwargs))
    return [
        (o, SpikeInfo(c, count_min, count_max, source))
        for o, c in zip(out_flat, counts_flat, strict=True)
        if isinstance(o, torch.Tensor) and o.is_floating_point() and isinstance(c, torch.Tensor)
    ]


def _propagate_scaling(
    args: tuple[Any, ...], out: Any, lookup: Callable[[torch.Tensor], SpikeInfo | None]
) -> list[tuple[torch.Tensor, SpikeInfo]]:
    x, factor = args[0], args[1]
    info = lookup(x) if isinstance(x, torch.Tensor) else None
    if info is None or not isinstance(out, torch.Tensor):
        return []
    if isinstance(factor, torch.Tensor):
        if lookup(factor) is not None:
            return []
        factor = factor.item()  # 0-dim by the op's condition; one sync, rare
    if factor == 0:
        return []
    counts = x if info.counts is None else info.counts  # out's values are no longer counts
    if factor > 0:
        return [(out, SpikeInfo(counts, info.count_min, info.count_max, info.source))]
    return [(out, SpikeInfo(-counts, -info.count_max, -info.count_min, info.source))]
