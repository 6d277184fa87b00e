"""Surfaces along a recording: the times to profile at, and the surfaces streamed in order.

* :func:`window_times` — every ``every_us`` (or ``count`` evenly spaced) from 100 ms after the
  first event (the longest MCTS window, so the first surface is complete) to the last event;
* :func:`stream_surfaces` — ``(t, surface, active_fraction)`` at those times, from one pass over
  the events through one :class:`~neurofeat.input.mcts.MCTSAccumulator` (an MCTS keeps only
  each pixel's latest timestamp), so memory holds one chunk and one ``[2, H, W]`` timestamp
  store whatever the recording's length;
* :func:`active_fraction` — the share of a surface's pixels with an event in its longest window
  (100 ms by default), the activity a window's cost is set against;
* :func:`parse_duration` — ``"50ms"``, ``"0.05s"``, ``"50000us"`` to microseconds.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from neurofeat.input.mcts import DEFAULT_WINDOWS_MS, surfaces_at_times

__all__ = ["active_fraction", "parse_duration", "stream_surfaces", "window_times"]

SETTLE_US = int(max(DEFAULT_WINDOWS_MS) * 1000)
_UNITS = {"us": 1, "ms": 1000, "s": 1_000_000}


def parse_duration(text: str) -> int:
    """``"50ms"`` / ``"0.05s"`` / ``"50000us"`` -> microseconds (a whole, positive number)."""
    match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:e[+-]?[0-9]+)?)\s*(us|ms|s)\s*", str(text).lower())
    if match is None:
        raise ValueError(f"duration {text!r} is not a number with a unit: e.g. 50ms, 0.05s, 500us")
    value = float(match.group(1)) * _UNITS[match.group(2)]
    if value < 1 or abs(value - round(value)) > 1e-6 * max(1.0, value):
        raise ValueError(
            f"duration {text!r} is {value:g} us: recordings count whole microseconds, so it must "
            "be a whole number of at least 1 us"
        )
    return int(round(value))


def window_times(
    t_first_us: int, t_last_us: int, *, every_us: int | None = None, count: int | None = None
) -> list[int]:
    """The times to take surfaces at: every ``every_us``, or ``count`` evenly spaced, from 100 ms
    after the first event (halfway through a shorter recording) to the last event.

    Raises:
        ValueError: both or neither of ``every_us`` / ``count``; ``every_us`` below 1 us (the
            recordings' resolution) or longer than the span it divides; ``count`` below 1.
    """
    if (every_us is None) == (count is None):
        raise ValueError("give one of every_us or count")
    span = t_last_us - t_first_us
    start = t_first_us + SETTLE_US if span > SETTLE_US else t_first_us + span // 2
    if count is not None:
        if count < 1:
            raise ValueError(f"count must be >= 1, got {count}")
        if count == 1:
            return [int(t_last_us)]
        return sorted({int(round(v)) for v in np.linspace(start, t_last_us, count)})
    assert every_us is not None
    if every_us < 1:
        raise ValueError(f"--every {every_us} us is below the recordings' resolution of 1 us")
    usable = t_last_us - start
    if every_us > max(usable, 0):
        raise ValueError(
            f"--every {every_us / 1e3:g} ms is longer than the recording's span to profile: "
            f"{usable / 1e3:g} ms from {(start - t_first_us) / 1e3:g} ms after its first event "
            f"to its last ({span / 1e3:g} ms in all)"
        )
    return list(range(int(start), int(t_last_us) + 1, int(every_us)))


def active_fraction(surface: np.ndarray) -> float:
    """Share of the pixels of ``surface`` ``[2K, H, W]`` with an event in its longest window
    (either polarity: channel ``K - 1`` or ``2K - 1`` above 0)."""
    k = surface.shape[0] // 2
    return float(((surface[k - 1] > 0) | (surface[2 * k - 1] > 0)).mean())


def stream_surfaces(
    chunks: Iterable[Any],
    times_us: list[int],
    sensor_hw: tuple[int, int],
    resolution: tuple[int, int] | None = None,
) -> Iterator[tuple[int, np.ndarray, float]]:
    """``(t, surface [10, h, w], active_fraction)`` at each time, in order, from time-sorted
    event ``chunks`` of a ``sensor_hw`` sensor; surfaces centre-cropped to ``resolution``."""
    from neurofeat.input.crop import center_crop

    h, w = sensor_hw
    for t, surface in surfaces_at_times(chunks, times_us, h, w):
        if resolution is not None and tuple(resolution) != (h, w):
            surface = np.ascontiguousarray(center_crop(surface, tuple(resolution)))
        yield t, surface, active_fraction(surface)
