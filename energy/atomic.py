"""The one atomic writer for files users keep: reports, plots, checkpoints, notebooks.

:func:`atomic_write` writes through a temporary file in the destination's folder, flushes and
fsyncs it, and moves it into place with ``os.replace``, so a crash or a kill never leaves a
half-written file under the final name and an existing file is replaced only by a complete one.
The folder is created if missing, and the file gets the mode a plain ``open()`` would give it
(``0o666 & ~umask``; ``mkstemp`` alone would leave it ``0600``).

It lives in ``energy``, the lowest package that writes user files, so that ``neurofeat`` (its
checkpoints, plots, recordings, labels) and the notebook builder reuse it without an import
against the ``neurofeat -> energy -> neurons`` direction.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO

__all__ = ["atomic_write", "atomic_write_bytes", "atomic_write_text"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[bytes]], object]) -> Path:
    """Call ``write(handle)`` on a temporary binary file next to ``path``, then rename it."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return target


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return atomic_write(path, lambda handle: handle.write(data))


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))
