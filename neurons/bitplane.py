r"""Bit-plane decomposition of integer spike counts and exact spike-driven evaluation of a layer.

A count :math:`n \in [-N, N]` is written as :math:`n = \mathrm{sgn}(n) \sum_{b=0}^{P-1} 2^b
\beta_b(|n|)` with binary planes :math:`\beta_b \in \{0, 1\}` and :math:`P` = ``num_planes``.
A following linear map :math:`W` (``nn.Linear`` or ``nn.ConvNd``) applied to the neuron output
:math:`\Delta n` is then

.. math::
    W(\Delta n) + b = \Delta \sum_{b=0}^{P-1} 2^b \left(W\beta_b(n^+) - W\beta_b(n^-)\right) + b,
    \qquad n^{\pm} = \max(\pm n, 0).

``W beta`` for a {0, 1} plane is an accumulation of the weights selected by the spikes (additions
only: every product is weight x 1 or weight x 0); :func:`bitplane_linear` computes it by applying
the layer's own linear map to the plane, which is that sum evaluated by torch, so it matches the
dense result to float tolerance. The planes are combined by multiplying by :math:`2^b` (a shift,
exact in floating point) and the step :math:`\Delta` is applied once per output (an accelerator
folds it into the weights or the next threshold).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["num_planes", "split_planes", "merge_planes", "popcount", "bitplane_linear"]


def num_planes(count_min: int, count_max: int) -> int:
    """Binary planes needed for magnitudes up to ``max(|count_min|, |count_max|)``.

    E.g. MSF D = 32 (counts 0..32) -> 6, D = 4 -> 3, spiking GELU (-2..M) -> bits of max(2, M).
    """
    for name, v in (("count_min", count_min), ("count_max", count_max)):
        if isinstance(v, bool) or not isinstance(v, int):
            raise TypeError(f"{name} must be an int, got {type(v).__name__} {v!r}")
    if count_min > count_max:
        raise ValueError(f"count_min ({count_min}) must be <= count_max ({count_max})")
    return max(1, max(abs(count_min), abs(count_max)).bit_length())


def _check_counts(counts: torch.Tensor) -> None:
    if not isinstance(counts, torch.Tensor):
        raise TypeError(f"counts must be a torch.Tensor, got {type(counts).__name__}")
    if counts.is_floating_point():
        if not bool(torch.isfinite(counts).all()) or not torch.equal(counts, counts.round()):
            raise ValueError("counts must hold integer values (got non-integer or non-finite)")
    elif counts.dtype == torch.bool or counts.is_complex():
        raise TypeError(f"counts must be an integer or float tensor, got dtype {counts.dtype}")


def split_planes(
    counts: torch.Tensor, planes: int | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Split integer counts ``[*]`` into ``sign [*]`` (-1, 0 or +1) and ``planes [P, *]``.

    ``planes[b]`` holds bit ``b`` of ``|counts|`` as 0/1 in the dtype of ``counts``.
    ``planes`` defaults to the bits of ``max |counts|``; a given value that is too small raises
    ``ValueError``.
    """
    _check_counts(counts)
    mag = counts.abs().to(torch.int64)
    needed = max(1, int(mag.max()).bit_length()) if mag.numel() else 1
    if planes is None:
        planes = needed
    elif planes < needed:
        raise ValueError(f"planes={planes} cannot hold |counts| up to {int(mag.max())}")
    shifts = torch.arange(planes, device=counts.device).view(-1, *([1] * counts.dim()))
    bits = (mag.unsqueeze(0) >> shifts) & 1
    return torch.sign(counts), bits.to(counts.dtype)


def merge_planes(sign: torch.Tensor, planes: torch.Tensor) -> torch.Tensor:
    r"""Inverse of :func:`split_planes`.

    :math:`\mathrm{sign} \cdot \sum_b 2^b\,\mathrm{planes}[b]`.
    """
    weights = (2 ** torch.arange(planes.shape[0], device=planes.device)).to(planes.dtype)
    mag = (planes * weights.view(-1, *([1] * (planes.dim() - 1)))).sum(0)
    return sign.to(planes.dtype) * mag


def popcount(counts: torch.Tensor) -> torch.Tensor:
    """Number of set bits of ``|counts|`` per element (the additions a bit-plane engine issues)."""
    _check_counts(counts)
    mag = counts.abs().to(torch.int64)
    total = torch.zeros_like(mag)
    while bool((mag > 0).any()):
        total += mag & 1
        mag = mag >> 1
    return total


def _linear_part(layer: nn.Module, plane: torch.Tensor) -> torch.Tensor:
    if isinstance(layer, nn.Linear):
        return torch.nn.functional.linear(plane, layer.weight)
    if isinstance(layer, nn.modules.conv._ConvNd) and not isinstance(
        layer, nn.modules.conv._ConvTransposeNd
    ):
        return layer._conv_forward(plane, layer.weight, None)
    raise TypeError(f"layer must be nn.Linear or nn.Conv1d/2d/3d, got {type(layer).__name__}")


def bitplane_linear(counts: torch.Tensor, step: float, layer: nn.Module) -> torch.Tensor:
    """Evaluate ``layer(step * counts)`` spike-driven, plane by plane (module docstring).

    Args:
        counts: integer-valued counts, the layer's input shape (e.g. ``[B, C, H, W]``).
        step: the neuron's step (output = step * counts).
        layer: ``nn.Linear`` or ``nn.Conv1d/2d/3d`` (any stride/padding/groups/padding mode).

    Returns:
        The layer output, equal to ``layer(step * counts)`` to float tolerance.
    """
    _check_counts(counts)
    if not isinstance(layer, nn.Module):
        raise TypeError(f"layer must be an nn.Module, got {type(layer).__name__}")
    pos, neg = counts.clamp(min=0), (-counts).clamp(min=0)
    total: torch.Tensor | None = None
    for part, sign in ((pos, 1.0), (neg, -1.0)):
        if not bool((part > 0).any()):
            continue
        _, planes = split_planes(part)
        for b in range(planes.shape[0]):
            contribution = _linear_part(layer, planes[b]) * (sign * 2.0**b)
            total = contribution if total is None else total + contribution
    if total is None:
        total = _linear_part(layer, torch.zeros_like(counts))
    total = total * step
    if layer.bias is not None:
        shape = [1] * total.dim()
        shape[-1 if isinstance(layer, nn.Linear) else 1] = -1
        total = total + layer.bias.view(shape)
    return total
