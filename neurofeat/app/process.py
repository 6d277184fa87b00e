"""How a ``neurofeat`` process behaves around its command: Ctrl-C, other libraries' warnings
and option values that start with ``-`` (issue 26: one line on stderr, always)."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["join_negative_values", "once_on_ctrl_c", "own_warnings_only", "quiet_teardown"]


def once_on_ctrl_c() -> Any:
    """The first Ctrl-C raises KeyboardInterrupt (one line, exit 130, atomic writes undone);
    later ones are ignored, so that cleanup and the interpreter's exit (torch's atexit
    callbacks) are not interrupted into a traceback."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def interrupt(signum: int, frame: Any) -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, interrupt)

    def restore() -> None:  # unless it fired: then the process is on its way out
        if signal.getsignal(signal.SIGINT) is interrupt:
            signal.signal(signal.SIGINT, previous)

    return restore


def quiet_teardown() -> None:
    """After a Ctrl-C the process is on its way out: an object that the signal caught half-built
    (a ``ZipFile`` inside ``np.load`` whose ``__init__`` was cut before ``_writing`` was set)
    fails in its ``__del__`` when the traceback's frames are freed, and Python prints that as
    "Exception ignored in ..." plus a traceback. Those are not the user's business: drop them,
    so that the one line "interrupted" stays the only one."""
    sys.unraisablehook = lambda unraisable: None


@contextlib.contextmanager
def own_warnings_only(command: str):
    """Show this project's warnings as one line each and drop other libraries' (a torch
    ``FutureWarning`` is not the user's business and broke the one-line rule)."""
    import os
    import warnings

    # neurofeat, energy and neurons are sibling packages of one distribution
    base = Path(sys.modules["neurofeat"].__file__).resolve().parent.parent  # type: ignore[arg-type]
    roots = tuple(str(base / name) + os.sep for name in ("neurofeat", "energy", "neurons"))
    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):  # noqa: ARG001
        if os.path.abspath(str(filename)).startswith(roots):
            print(f"neurofeat {command}: warning: {message}", file=sys.stderr)

    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = shown


def join_negative_values(argv: Sequence[str]) -> list[str]:
    """``--opt -40x80`` as ``--opt=-40x80``: argparse takes a value that starts with ``-`` and
    is not a plain number for an option, and says only "expected one argument"; joined, the
    option's own check names the value and what is allowed."""
    import re

    out: list[str] = []
    it = iter(range(len(argv)))
    for i in it:
        token = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if (token.startswith("--") and "=" not in token and nxt is not None
                and re.match(r"-[\d.]", nxt)):  # fmt: skip
            out.append(f"{token}={nxt}")
            next(it, None)
        else:
            out.append(token)
    return out
