"""Atomic file writes: write to a temporary file in the same folder, then ``os.replace``.

Everything ``neurofeat`` writes for a user (checkpoints, reports, logs, plots, recordings,
simulated sequences, labels) goes through :func:`atomic_write`, so a crash or a kill never leaves
a half-written file under the final name, and an existing file is replaced only by a complete one.
The parent folder is created if missing.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import cv2
import numpy as np

__all__ = [
    "atomic_imwrite",
    "atomic_save_figure",
    "atomic_save_npy",
    "atomic_savez",
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_text",
]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], None]) -> Path:
    """Call ``write(handle)`` on a temporary binary file next to ``path``, then rename it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp creates 0600; give the file the mode a plain open() would (0666 & ~umask).
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return atomic_write(path, lambda handle: handle.write(data))


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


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
