"""Centre-crop to network-compatible sizes, and the inverse shift of keypoints.

The SuperEvent / E-S2Feat backbone needs height and width that are multiples of 40 (its deepest
stage is at stride 8 and its attention partitions that map into 5x5 windows: ``8 * 5 = 40``), so
evaluation centre-crops the sensor frame: ECD 180x240 -> 160x240, EDS 480x640 stays.

Offsets follow SuperEvent's evaluation: when the margin is odd the extra row/column is removed at
the top/left, i.e. ``offset = ceil((full - crop) / 2)``. Offsets are returned as ``(x, y)`` =
(column, row) like every coordinate in neurofeat; sizes are ``(height, width)`` like tensor
shapes.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

from .sizes import SIZE_MULTIPLE, _check_pair, check_size, valid_crop_size

__all__ = [
    "SIZE_MULTIPLE",
    "center_crop",
    "check_size",
    "crop_offset",
    "keypoints_to_crop",
    "keypoints_to_full",
    "valid_crop_size",
]

ArrayOrTensor = TypeVar("ArrayOrTensor", np.ndarray, torch.Tensor)


def crop_offset(full_size: tuple[int, int], crop_size: tuple[int, int]) -> tuple[int, int]:
    """``(x_offset, y_offset)`` of a centred ``crop_size`` window inside ``full_size``.

    ``offset = ceil((full - crop) / 2)`` per axis (SuperEvent's convention), so
    ``crop = full[y_off : y_off + h, x_off : x_off + w]``.

    Args:
        full_size: ``(height, width)`` of the uncropped frame.
        crop_size: ``(height, width)`` of the crop, at most ``full_size``.
    """
    fh, fw = _check_pair("full_size", full_size)
    ch, cw = _check_pair("crop_size", crop_size)
    if ch > fh or cw > fw:
        raise ValueError(f"crop_size {ch}x{cw} is larger than full_size {fh}x{fw}")
    return (fw - cw + 1) // 2, (fh - ch + 1) // 2


def center_crop(data: ArrayOrTensor, size: tuple[int, int] | None = None) -> ArrayOrTensor:
    """Centre-crop the last two dimensions of an array or tensor to ``size``.

    Args:
        data: ``[..., H, W]`` NumPy array or torch tensor (e.g. an MCTS ``[10, H, W]`` or a batch
            ``[B, 10, H, W]``).
        size: ``(h, w)``, both multiples of 40 and at most ``(H, W)``; default: the largest such
            size (:func:`valid_crop_size`).

    Returns:
        ``[..., h, w]``, a view of ``data`` (no copy), same type and dtype.

    Raises:
        ValueError: ``size`` not a multiple of 40 (the message gives the nearest valid sizes), or
            larger than the input.
    """
    if not isinstance(data, (np.ndarray, torch.Tensor)):
        raise TypeError(f"data must be a NumPy array or torch tensor, got {type(data).__name__}")
    if data.ndim < 2:
        raise ValueError(f"data must have at least 2 dimensions [..., H, W], got {data.ndim}")
    full = (int(data.shape[-2]), int(data.shape[-1]))
    if size is None:
        size = valid_crop_size(*full)
    h, w = _check_pair("size", size)
    check_size(h, w, what="crop size")
    if h > full[0] or w > full[1]:
        largest = valid_crop_size(*full)  # raises itself if the input is under 40x40
        raise ValueError(
            f"crop size {h}x{w} is larger than the input {full[0]}x{full[1]}; the largest valid "
            f"crop of this input is {largest[0]}x{largest[1]}"
        )
    x_off, y_off = crop_offset(full, (h, w))
    return data[..., y_off : y_off + h, x_off : x_off + w]


def _shift(xy: ArrayOrTensor, dx: int, dy: int) -> ArrayOrTensor:
    if not isinstance(xy, (np.ndarray, torch.Tensor)):
        raise TypeError(f"keypoints must be a NumPy array or torch tensor, got {type(xy).__name__}")
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"keypoints must have shape [N, 2] as (x, y), got {tuple(xy.shape)}")
    if isinstance(xy, torch.Tensor):
        offset = torch.tensor([dx, dy], dtype=xy.dtype, device=xy.device)
    else:
        offset = np.array([dx, dy], dtype=xy.dtype)
    return xy + offset


def keypoints_to_full(
    xy: ArrayOrTensor, full_size: tuple[int, int], crop_size: tuple[int, int]
) -> ArrayOrTensor:
    """Keypoints ``[N, 2]`` (x, y) found in the centre crop -> coordinates in the full frame."""
    dx, dy = crop_offset(full_size, crop_size)
    return _shift(xy, dx, dy)


def keypoints_to_crop(
    xy: ArrayOrTensor, full_size: tuple[int, int], crop_size: tuple[int, int]
) -> ArrayOrTensor:
    """Keypoints ``[N, 2]`` (x, y) in the full frame -> coordinates in the centre crop.

    Points outside the crop get coordinates outside ``[0, w) x [0, h)``; nothing is dropped.
    """
    dx, dy = crop_offset(full_size, crop_size)
    return _shift(xy, -dx, -dy)
