"""Activity gating: positions without recent events send nothing (an architecture option).

In an event-free region the MCTS is 0, but convolution biases and LayerNorm offsets make the
features there constant and non-zero, so a spiking network pays for them, and from the first
grid-attention block on every token carries the whole scene. With ``gated=True``
(:func:`neurofeat.models.load_model`), the network carries the event-activity mask of its input
through the backbone, the FPN and the heads:

* **the mask**: a pixel is active where the MCTS has an event of either polarity in its longest
  window (100 ms), :func:`activity_mask`;
* **at each resolution** a cell is active where more than :data:`MIN_FRACTION` (20 %) of its
  pixels are (isolated noise events do not light a cell), dilated by one cell (3x3): the
  receptive field of the 3x3 convolution that reads the next map, so that an active cell's
  neighbourhood is computed as the ungated network computes it;
* **where it acts**: after every norm and every bias (the downsampling LayerNorm of each stage,
  both norms of every attention block, the qkv and MLP-in projections, the block outputs, and
  every convolution / BatchNorm output of the FPN and heads), features of inactive positions are
  set to 0, so they send no spike and cost no synaptic operation;
* **attention**: inactive tokens are masked out as keys (their logits get -1e4 before the
  softmax, whose weight underflows to exactly 0) and their own outputs are zeroed, so that the
  grid attention cannot re-light them.

The gate is a runtime setting of a network (no weights): the shipped weights run gated or not.
The gated network's features in active regions lose the context of the inactive ones, which a
fine-tune can recover: ``neurofeat train --finetune snn --gated`` (its losses are taken where
the gate is open, :func:`neurofeat.training.step.compute_loss`; the checkpoint records the gate
and loads gated). Measured in ``benchmarks/README.md``, "Activity gating".
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
import torch.nn.functional as F

__all__ = [
    "ActivityGate",
    "activity_mask",
    "cells_to_pixels",
    "check_mask",
    "check_threshold",
    "current_gate",
    "gate_output",
    "gating",
    "select",
]

MIN_FRACTION = 0.2
"""A cell below the input's resolution is active where more than this share of its pixels is.

Real sensors fire isolated noise events everywhere: on the shared recordings with 2.9 % of the
pixels active, nearly every 8x8 cell holds one, so "any pixel" gates almost nothing at 1/8
(the sparsest / densest synops per pixel of the gated SNN: 0.94 with 0, 0.62 with 0.05, 0.58
with 0.1, 0.51 with 0.2; ``benchmarks/README.md``, "Activity gating"). The default of a gated
network; its own threshold is ``set_gated(threshold=)`` / ``train --gate-threshold``, recorded in
its checkpoint (at 1/2 resolution a cell is 2x2 pixels, so 0.2 means "any pixel" and 0.25 two:
the shipped gated SNN runs at 0.25, which cuts the sparsest recording's cost by 30 %)."""

# A plain module global, not a ContextVar: torch.compile traces a read of it (it cannot trace
# ContextVar.get), and an ungated compiled network keeps one graph. One gated pass at a time
# per process.
_GATE: ActivityGate | None = None


def activity_mask(x: torch.Tensor) -> torch.Tensor:
    """``[B, 1, H, W]`` float 0/1: pixels of the MCTS ``x`` ``[B, 2K, H, W]`` with an event of
    either polarity in the longest window (channels ``K - 1`` and ``2K - 1``)."""
    k = x.shape[1] // 2
    return ((x[:, k - 1 : k] > 0) | (x[:, 2 * k - 1 : 2 * k] > 0)).to(x.dtype)


class ActivityGate:
    """The activity mask of one input at every resolution the network reaches (cached)."""

    def __init__(self, mask: torch.Tensor, min_fraction: float | None = None) -> None:
        self.mask = mask
        self.min_fraction = float(MIN_FRACTION if min_fraction is None else min_fraction)
        self._cache: dict[tuple[int, int], torch.Tensor] = {}
        self._keep: dict[tuple[int, int], torch.Tensor] = {}

    def at(self, h: int, w: int) -> torch.Tensor:
        """``[B, 1, h, w]``: a cell is active where more than ``min_fraction`` of its pixels are
        (at the input's resolution: where the pixel is), dilated by one cell."""
        key = (int(h), int(w))
        if key not in self._cache:
            full_h, full_w = self.mask.shape[-2:]
            if (h, w) == (full_h, full_w):
                m = self.mask
            else:  # the share of a cell's pixels that are active, against the threshold
                share = F.adaptive_avg_pool2d(self.mask, (h, w))
                m = (share > self.min_fraction).to(self.mask.dtype)
            self._cache[key] = F.max_pool2d(m, 3, stride=1, padding=1)
        return self._cache[key]

    def keep(self, h: int, w: int) -> torch.Tensor:
        """``[B, 1, h, w]`` bool of :meth:`at` (True: active), what :func:`select` takes."""
        key = (int(h), int(w))
        if key not in self._keep:
            self._keep[key] = self.at(h, w) > 0
        return self._keep[key]

    def channels_last(self, h: int, w: int) -> torch.Tensor:
        """``[B, h, w, 1]`` bool of :meth:`keep`, for channels-last maps."""
        return self.keep(h, w).permute(0, 2, 3, 1)

    def gate(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` ``[B, C, h, w]`` with its inactive positions set to 0."""
        return select(x, self.keep(*x.shape[-2:]))


def cells_to_pixels(cells: torch.Tensor, cell: int) -> torch.Tensor:
    """A ``[..., Hc, Wc]`` cell map at pixel resolution ``[..., Hc*cell, Wc*cell]``: each cell's
    value on each of its ``cell x cell`` pixels."""
    return cells.repeat_interleave(cell, -2).repeat_interleave(cell, -1)


def select(x: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """``x`` where ``keep`` (bool, broadcast), else 0: the gate is a select, not a product, so
    the energy counter bills it by its ``where`` rule (one add per element, and spikes stay
    spikes) rather than as a multiplication by a 0/1 tensor (3.7 pJ a product at fp32-45nm,
    which cost the gated all D=4 SNN 27 M products on the sample, as much as it saved)."""
    return torch.where(keep, x, 0.0)


def check_mask(mask: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``mask`` as the gate takes it (float ``[B, 1, H, W]``), or ValueError naming both shapes."""
    if not isinstance(mask, torch.Tensor):
        raise ValueError(f"mask must be a tensor [B, 1, H, W], got {type(mask).__name__}")
    want = (x.shape[0], 1, *x.shape[-2:])
    if tuple(mask.shape) != want:
        raise ValueError(
            f"mask of shape {tuple(mask.shape)} does not fit the input {tuple(x.shape)}: "
            f"expected {want}"
        )
    return (mask > 0).to(x.dtype)


def gate_output(module: torch.nn.Module, args: tuple, out: torch.Tensor) -> torch.Tensor | None:
    """Forward hook: a ``[B, C, h, w]`` output with its inactive positions zeroed, when a gated
    pass is running (else the output as it is)."""
    gate = _GATE
    if gate is None or not isinstance(out, torch.Tensor) or out.ndim != 4:
        return None
    return gate.gate(out)


def current_gate() -> ActivityGate | None:
    """The gate of the forward pass running now, or None (ungated)."""
    return _GATE


def check_threshold(threshold: object, what: str = "gate threshold") -> float:
    """``threshold`` as a gate's :data:`MIN_FRACTION` (a number in [0, 1)), or ValueError
    naming it as ``what``."""
    number = not isinstance(threshold, bool) and isinstance(threshold, (int, float))
    if not (number and 0.0 <= float(threshold) < 1.0):
        raise ValueError(f"{what} must be a number in [0, 1), got {threshold!r}")
    return float(threshold)


@contextmanager
def gating(mask: torch.Tensor, min_fraction: float | None = None) -> Iterator[ActivityGate]:
    """Run the enclosed forward pass gated by ``mask`` ``[B, 1, H, W]`` (cells active above
    ``min_fraction``, default :data:`MIN_FRACTION`)."""
    global _GATE
    gate, before = ActivityGate(mask, min_fraction), _GATE
    _GATE = gate
    try:
        yield gate
    finally:
        _GATE = before
