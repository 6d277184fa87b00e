"""The memory a request needs, estimated before anything is allocated.

A file whose header claims billions of values, a 48000x64000 sensor, ``--calibration-samples
100000`` or ``--sim-duration 1e6`` used to run until the machine swapped or Python raised
``MemoryError`` from deep inside numpy or torch. Each of those requests is now estimated first
(:func:`check_memory`) and refused with a :class:`MemoryLimitError` that gives the estimate and
the limit when it exceeds the memory this machine has available (``MemAvailable`` of
``/proc/meminfo``; the physical memory where that is not readable).

People with bigger machines, or a swap file they accept, raise the limit: ``--memory-limit
SIZE`` on the commands, :func:`set_memory_limit` in Python, or the environment variable
``NEUROFEAT_MEMORY_LIMIT`` (``64G``, ``512M``, a number of bytes, or ``none`` for no check).
The estimates are upper-bound style (the arrays the request holds at once, with the factors
below), not measurements of every temporary.
"""

from __future__ import annotations

import os
import re

__all__ = [
    "MemoryLimitError",
    "activation_bytes",
    "available_bytes",
    "check_memory",
    "format_bytes",
    "memory_limit",
    "parse_size",
    "set_memory_limit",
    "simulation_bytes",
]

ENV_VAR = "NEUROFEAT_MEMORY_LIMIT"

#: Peak bytes per input pixel of one network forward under the energy counter: the slope of
#: the peak RSS of ``neurofeat energy`` between 160x240 and 320x480, measured by
#: ``python benchmarks/memory.py`` (SNN 3327, ANN 2705, SuperEvent 2742 B/pixel), rounded up.
ACTIVATION_BYTES_PER_PIXEL = 4_000

#: Bytes per sensor pixel and simulated second: 25 frames/s of uint8 frame, float32 depth and
#: bool sky mask (6 B) and up to 10 events per pixel per second (8 + 4 + 4 + 1 B), held twice
#: (the sequence and the training source made from it).
SIMULATION_BYTES_PER_PIXEL_SECOND = 2 * (25 * 6 + 10 * 17)

_override: int | None | str = "env"


class MemoryLimitError(ValueError):
    """A request would need more memory than the machine has available (or the set limit)."""


def parse_size(text: str) -> int | None:
    """``"64G"``, ``"512M"``, ``"1.5T"``, ``"123456"`` (bytes) -> bytes; ``"none"`` -> None."""
    value = str(text).strip()
    if value.lower() in ("none", "off", "unlimited"):
        return None
    match = re.fullmatch(r"(\d+(?:\.\d+)?)\s*([kKmMgGtT]?)i?[bB]?", value)
    if not match:
        raise ValueError(
            f"memory limit {text!r}: expected a size such as 64G, 512M or a number of bytes, "
            "or none"
        )
    scale = {"": 1, "k": 2**10, "m": 2**20, "g": 2**30, "t": 2**40}[match.group(2).lower()]
    return int(float(match.group(1)) * scale)


def set_memory_limit(limit: int | str | None) -> None:
    """Set the limit for this process: bytes, a size string, None for no check, or ``"env"``
    for the default (``NEUROFEAT_MEMORY_LIMIT``, else what the machine has available)."""
    global _override
    if limit == "env":
        _override = "env"
    else:
        _override = parse_size(limit) if isinstance(limit, str) else limit


def available_bytes() -> int:
    """Memory available to a new allocation now: ``MemAvailable``, else the physical memory."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 2**63 - 1  # cannot tell: never refuse


def memory_limit() -> int | None:
    """The limit requests are checked against (None: no check)."""
    if _override != "env":
        return _override  # type: ignore[return-value]
    env = os.environ.get(ENV_VAR)
    if env:
        return parse_size(env)
    return available_bytes()


def format_bytes(n: float) -> str:
    for unit, scale in (("TB", 2**40), ("GB", 2**30), ("MB", 2**20), ("kB", 2**10)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{int(n)} B"


def check_memory(estimate_bytes: float, what: str) -> None:
    """Raise :class:`MemoryLimitError` if ``estimate_bytes`` exceeds :func:`memory_limit`."""
    limit = memory_limit()
    if limit is not None and estimate_bytes > limit:
        overridden = _override != "env" or bool(os.environ.get(ENV_VAR))
        source = "set as the limit" if overridden else "available on this machine"
        raise MemoryLimitError(
            f"{what} needs about {format_bytes(estimate_bytes)} of memory, more than the "
            f"{format_bytes(limit)} {source}; ask for less, or raise the limit with "
            f"--memory-limit SIZE (or {ENV_VAR}=SIZE, 'none' to skip the check)"
        )


def activation_bytes(height: int, width: int, batch: int = 1) -> float:
    """Estimated peak of ``batch`` network forwards at ``height x width`` (see the constant)."""
    return float(ACTIVATION_BYTES_PER_PIXEL) * height * width * batch


def simulation_bytes(height: int, width: int, duration_s: float) -> float:
    """Estimated memory of simulating ``duration_s`` seconds of a ``height x width`` sensor."""
    return float(SIMULATION_BYTES_PER_PIXEL_SECOND) * height * width * duration_s
