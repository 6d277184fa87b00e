"""Rounding of float64 breakpoints onto the grid of a working dtype (a leaf module).

Both the torch cell tables (:mod:`neurons.signed`) and the fused kernel tables
(:mod:`neurons.kernels`) need it; it lives here so that neither imports the other for it.
"""

from __future__ import annotations

import torch

__all__ = ["round_up_to"]


def round_up_to(boundaries: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """``[K]`` float64 -> ``[K]`` dtype: the smallest value of ``dtype`` that is ``>= b``."""
    b = boundaries.to(dtype)
    below = b.double() < boundaries
    if bool(below.any()):
        b = torch.where(below, torch.nextafter(b, torch.full_like(b, float("inf"))), b)
    return b
