"""Argument checks shared by the losses and the cell correspondences."""

from __future__ import annotations

from torch import Tensor


def _check_tensor(value: object, name: str) -> Tensor:
    if not isinstance(value, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(value).__name__}")
    return value


def _check_map(value: object, name: str, cell_size: int) -> Tensor:
    t = _check_tensor(value, name)
    if t.dim() != 3:
        raise ValueError(f"{name} must have shape [B, H, W], got {tuple(t.shape)}")
    _, h, w = t.shape
    if h % cell_size or w % cell_size or h == 0 or w == 0:
        raise ValueError(
            f"{name} height and width must be positive multiples of cell_size={cell_size}, "
            f"got {h}x{w}"
        )
    return t
