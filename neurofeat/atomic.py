"""Atomic file writes of neurofeat's file types, all through the one writer
:func:`energy.atomic.atomic_write` (temporary file, fsync, ``os.replace``, folder created, mode
from the umask like ``open``).

Everything ``neurofeat`` writes for a user (checkpoints, reports, logs, plots, recordings,
simulated sequences, labels) goes through it, so a crash or a kill never leaves a half-written
file under the final name, and an existing file is replaced only by a complete one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from energy.atomic import atomic_write, atomic_write_bytes, atomic_write_text

__all__ = [
    "atomic_imwrite",
    "atomic_save_figure",
    "atomic_save_npy",
    "atomic_savez",
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_text",
]


def atomic_save_figure(fig: Any, path: str | Path, **savefig_kwargs: Any) -> Path:
    """``fig.savefig`` atomically; the format follows ``path``'s suffix (``.png``, ``.pdf``...)."""
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    return atomic_write(path, lambda handle: fig.savefig(handle, format=fmt, **savefig_kwargs))


def atomic_imwrite(path: str | Path, image: np.ndarray) -> Path:
    """Encode ``image`` with OpenCV (format from ``path``'s suffix) and write it atomically."""
    path = Path(path)
    ok, buffer = cv2.imencode(path.suffix, image)
    if not ok:
        raise ValueError(f"{path}: OpenCV could not encode an image of shape {image.shape}")
    return atomic_write(path, lambda handle: handle.write(buffer.tobytes()))


def atomic_save_npy(path: str | Path, array: np.ndarray) -> Path:
    """``np.save`` atomically (no pickling)."""
    return atomic_write(path, lambda handle: np.save(handle, array, allow_pickle=False))


def atomic_savez(path: str | Path, **arrays: np.ndarray) -> Path:
    """``np.savez_compressed`` atomically (no pickling)."""
    return atomic_write(path, lambda handle: np.savez_compressed(handle, **arrays))
