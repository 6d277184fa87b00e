"""The one atomic writer for files users keep: reports, plots, checkpoints, notebooks.

:func:`atomic_write` writes through a temporary file in the destination's folder, flushes and
fsyncs it, and moves it into place with ``os.replace``, so a crash or a kill never leaves a
half-written file under the final name and an existing file is replaced only by a complete one.
The folder is created if missing, and fsynced after the rename, so the new name survives a
power cut too. A new file gets the mode a plain ``open()`` would give it (``0o666 & ~umask``;
``mkstemp`` alone would leave it ``0600``); a replaced file keeps its own mode (a ``0600`` file
stays ``0600``). A symbolic link is written through: its target is replaced, the link stays. A
destination that exists and is not a regular file (a folder, a device such as ``/dev/stdout``, a
FIFO) is refused with a ``ValueError`` naming it, before anything is written.

The temporary file is ``.NAME.nfPID.XXXXXXXX.tmp``. A process killed while writing (``kill
-9``, a power cut) cannot remove it, so each write first removes the temporary files of the
same ``NAME`` whose writer PID no longer runs on this machine.

It lives in ``energy``, the lowest package that writes user files, so that ``neurofeat`` (its
checkpoints, plots, recordings, labels) and the notebook builder reuse it without an import
against the ``neurofeat -> energy -> neurons`` direction.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO

__all__ = ["atomic_write", "atomic_write_bytes", "atomic_write_text", "process_alive"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` runs on this machine (True where that cannot be told)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):  # exists (another user's), or cannot tell: keep it
        return True
    return True


def _remove_stale_temporaries(folder: Path, name: str) -> None:
    """Remove ``.NAME.nfPID.*.tmp`` files whose writer (PID) is no longer running."""
    prefix = f".{name}.nf"
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return
    for entry in entries:
        if not (entry.name.startswith(prefix) and entry.name.endswith(".tmp")):
            continue
        pid = entry.name[len(prefix) :].split(".", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not process_alive(int(pid)):
            with contextlib.suppress(OSError):
                os.unlink(entry.path)


def _destination(path: str | os.PathLike[str]) -> tuple[Path, int | None]:
    """The file to replace (a link's target) and its mode if it exists; refuses non-files."""
    given = Path(path)
    target = Path(os.path.realpath(given)) if given.is_symlink() else given
    try:
        st = os.stat(target)
    except FileNotFoundError:
        return target, None
    if not stat.S_ISREG(st.st_mode):
        kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file"
        raise ValueError(
            f"{given}: {kind} (a device, FIFO or folder cannot be replaced by a written file); "
            "give the path of a file"
        )
    return target, stat.S_IMODE(st.st_mode)


def _fsync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # e.g. Windows, where folders cannot be opened
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[bytes]], object]) -> Path:
    """Call ``write(handle)`` on a temporary binary file next to ``path``, then rename it.

    Returns ``path`` as a Path (for a symbolic link: the link, whose target was replaced).

    Raises:
        ValueError: ``path`` exists and is not a regular file (or a link to one).
    """
    target, mode = _destination(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_temporaries(target.parent, target.name)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{target.name}.nf{os.getpid()}.", suffix=".tmp", dir=target.parent
    )
    try:
        os.fchmod(fd, mode if mode is not None else 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    _fsync_folder(target.parent)
    return Path(path)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return atomic_write(path, lambda handle: handle.write(data))


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))
