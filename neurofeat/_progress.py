"""Progress bars on stderr for the long steps (evaluation, SNN calibration, labelling, export).

Off by default in the library; the command line turns them on (``--no-progress`` turns them
off) with :func:`progress_bars`. A bar is tqdm's, on stderr when it is a terminal, and leaves no
line behind.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any, TypeVar

__all__ = ["bar", "progress_bars"]

T = TypeVar("T")
_ON: ContextVar[bool] = ContextVar("neurofeat_progress", default=False)


@contextmanager
def progress_bars(on: bool = True) -> Iterator[None]:
    """Show (or hide) the progress bars of the steps run inside the block."""
    token = _ON.set(bool(on))
    try:
        yield
    finally:
        _ON.reset(token)


def bar(iterable: Iterable[T], *, desc: str, total: int | None = None, unit: str = "it") -> Any:
    """``iterable`` itself, or a tqdm bar over it when bars are on and stderr is a terminal (a
    log file or a pipe gets no bar: its lines would break the one-line errors)."""
    if not _ON.get() or not getattr(sys.stderr, "isatty", lambda: False)():
        return iterable
    from tqdm.auto import tqdm

    return tqdm(iterable, desc=desc, total=total, unit=unit, file=sys.stderr, leave=False)
