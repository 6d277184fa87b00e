"""Network input sizes: multiples of 40, checked and parsed without torch (the command line
checks ``--resolution`` before it loads a network)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["SIZE_MULTIPLE", "check_size", "parse_resolution", "valid_crop_size"]

SIZE_MULTIPLE = 40
"""Height and width of a network input must be multiples of this."""


def _check_pair(name: str, size: Any) -> tuple[int, int]:
    if (
        not isinstance(size, (tuple, list))
        or len(size) != 2
        or any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) for v in size)
    ):
        raise TypeError(f"{name} must be a (height, width) pair of ints, got {size!r}")
    h, w = int(size[0]), int(size[1])
    if h <= 0 or w <= 0:
        raise ValueError(f"{name} must be positive, got {h}x{w}")
    return h, w


def _neighbours(n: int) -> str:
    below = (n // SIZE_MULTIPLE) * SIZE_MULTIPLE
    above = below + SIZE_MULTIPLE
    return f"{below} or {above}" if below > 0 else f"{above}"


def valid_crop_size(height: int, width: int) -> tuple[int, int]:
    """Largest ``(h, w)``, multiples of 40, that fit in ``height x width`` (180x240 -> 160x240).

    Raises:
        ValueError: a side shorter than 40 pixels.
    """
    h, w = _check_pair("size", (height, width))
    if h < SIZE_MULTIPLE or w < SIZE_MULTIPLE:
        raise ValueError(
            f"a {h}x{w} frame is too small: the network needs at least "
            f"{SIZE_MULTIPLE}x{SIZE_MULTIPLE} (height and width multiples of {SIZE_MULTIPLE})"
        )
    return (h // SIZE_MULTIPLE) * SIZE_MULTIPLE, (w // SIZE_MULTIPLE) * SIZE_MULTIPLE


def check_size(height: int, width: int, *, what: str = "input") -> None:
    """Raise ``ValueError`` unless both sides are multiples of 40; the message names the
    nearest valid sizes and the largest centre crop that fits.

    Args:
        height, width: the size to check, in pixels.
        what: how to call the size in the message (e.g. ``"crop size"``, ``"model input"``).
    """
    h, w = _check_pair(what, (height, width))
    bad = [
        f"{side} {n} is not a multiple of {SIZE_MULTIPLE} (nearest valid: {_neighbours(n)})"
        for side, n in (("height", h), ("width", w))
        if n % SIZE_MULTIPLE
    ]
    if not bad:
        return
    hint = ""
    if h >= SIZE_MULTIPLE and w >= SIZE_MULTIPLE:
        ch, cw = valid_crop_size(h, w)
        hint = f"; centre-crop {h}x{w} to {ch}x{cw} with neurofeat.input.crop.center_crop"
    raise ValueError(f"{what} {h}x{w}: " + "; ".join(bad) + hint)


def parse_resolution(text: str) -> tuple[int, int]:
    """``"480x640"`` -> ``(480, 640)`` (height x width), both multiples of 40."""
    parts = str(text).lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ValueError(f"resolution {text!r} is not HEIGHTxWIDTH, e.g. 480x640")
    h, w = (int(p) for p in parts)
    check_size(h, w, what="resolution")
    return h, w
