"""Event containers shared by every reader and by the simulator.

Canonical form of events in ``neurofeat`` (every reader returns it, whatever the file stores):

* ``t``: ``int64`` microseconds, non-decreasing. Text files in seconds (ECD) are rounded to the
  nearest microsecond, which is the resolution the sensors record. Integer microseconds keep full
  resolution on long recordings, which float32 seconds do not (REFERENCE §3).
* ``x``, ``y``: ``int32`` pixel column and row (``x`` = column, ``y`` = row).
* ``p``: ``int8`` polarity in ``{0, 1}``; 1 = brightness increase (ON), 0 = decrease (OFF).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

__all__ = [
    "DatasetFormatError",
    "EventChunk",
    "concatenate_events",
    "iter_time_windows",
]


class DatasetFormatError(ValueError):
    """A dataset file does not have the expected format.

    The message names the file and, where it applies, the line (1-based) or the HDF5 dataset.
    """


@dataclass(frozen=True)
class EventChunk:
    """A contiguous run of events in canonical form (see the module docstring).

    Attributes:
        t: ``[N]`` int64 timestamps in microseconds, non-decreasing.
        x: ``[N]`` int32 pixel columns.
        y: ``[N]`` int32 pixel rows.
        p: ``[N]`` int8 polarities in ``{0, 1}``.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    p: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.t)
        for name in ("t", "x", "y", "p"):
            arr = getattr(self, name)
            if not isinstance(arr, np.ndarray) or arr.ndim != 1:
                raise TypeError(f"EventChunk.{name} must be a 1-D numpy array, got {type(arr)}")
            if len(arr) != n:
                raise ValueError(
                    f"EventChunk fields must have equal lengths: len(t)={n}, len({name})={len(arr)}"
                )
        expected = {"t": np.int64, "x": np.int32, "y": np.int32, "p": np.int8}
        for name, dtype in expected.items():
            if getattr(self, name).dtype != dtype:
                raise TypeError(
                    f"EventChunk.{name} must have dtype {np.dtype(dtype).name}, "
                    f"got {getattr(self, name).dtype}; build chunks with EventChunk.from_arrays"
                )

    @classmethod
    def from_arrays(cls, t: np.ndarray, x: np.ndarray, y: np.ndarray, p: np.ndarray) -> EventChunk:
        """Build a chunk from arrays of any numeric dtype, casting to the canonical dtypes.

        ``p`` may be given as ``{-1, 1}`` (some formats store OFF as -1); it is mapped to
        ``{0, 1}``.
        """
        p_arr = np.asarray(p)
        p_arr = (p_arr > 0).astype(np.int8)
        return cls(
            t=np.asarray(t).astype(np.int64, copy=False),
            x=np.asarray(x).astype(np.int32, copy=False),
            y=np.asarray(y).astype(np.int32, copy=False),
            p=p_arr,
        )

    @classmethod
    def empty(cls) -> EventChunk:
        """A chunk with no events."""
        return cls(
            t=np.zeros(0, np.int64),
            x=np.zeros(0, np.int32),
            y=np.zeros(0, np.int32),
            p=np.zeros(0, np.int8),
        )

    def __len__(self) -> int:
        return len(self.t)

    @property
    def t_seconds(self) -> np.ndarray:
        """``[N]`` float64 timestamps in seconds."""
        return self.t.astype(np.float64) * 1e-6

    def slice(self, start: int, stop: int) -> EventChunk:
        """Events ``start:stop`` (by index)."""
        return EventChunk(
            self.t[start:stop], self.x[start:stop], self.y[start:stop], self.p[start:stop]
        )

    def between(self, t_start_us: int, t_end_us: int) -> EventChunk:
        """Events with ``t_start_us <= t < t_end_us`` (the chunk must be sorted in time)."""
        i0, i1 = np.searchsorted(self.t, [t_start_us, t_end_us], side="left")
        return self.slice(int(i0), int(i1))


def concatenate_events(chunks: Iterable[EventChunk]) -> EventChunk:
    """Concatenate chunks in the given order (no sorting)."""
    chunks = [c for c in chunks if len(c)]
    if not chunks:
        return EventChunk.empty()
    return EventChunk(
        t=np.concatenate([c.t for c in chunks]),
        x=np.concatenate([c.x for c in chunks]),
        y=np.concatenate([c.y for c in chunks]),
        p=np.concatenate([c.p for c in chunks]),
    )


def iter_time_windows(
    chunks: Iterable[EventChunk],
    window_us: int,
    t_start_us: int | None = None,
    t_end_us: int | None = None,
) -> Iterator[tuple[int, EventChunk]]:
    """Regroup a time-sorted stream of chunks into consecutive windows of ``window_us``.

    Yields ``(t_window_start_us, events)`` for the windows
    ``[t0 + k·window_us, t0 + (k+1)·window_us)``, ``t0 = t_start_us`` (default: the first event's
    time), empty windows included, until ``t_end_us`` (exclusive; default: just after the last
    event). A window is yielded as soon as an event at or after its end has been seen, so at most
    one window plus one chunk is held in memory.
    """
    if isinstance(window_us, bool) or not isinstance(window_us, (int, np.integer)):
        raise TypeError(f"window_us must be an integer number of microseconds, got {window_us!r}")
    if window_us <= 0:
        raise ValueError(f"window_us must be positive (microseconds), got {window_us}")
    window_us = int(window_us)
    w0: int | None = None if t_start_us is None else int(t_start_us)
    pending: list[EventChunk] = []
    for chunk in chunks:
        if len(chunk) == 0:
            continue
        if w0 is None:
            w0 = int(chunk.t[0])
        pending.append(chunk)
        if int(chunk.t[-1]) < w0 + window_us:
            continue
        buf = concatenate_events(pending)
        while int(buf.t[-1]) >= w0 + window_us:
            if t_end_us is not None and w0 >= t_end_us:
                return
            w1 = w0 + window_us
            yield w0, buf.between(w0, w1 if t_end_us is None else min(w1, int(t_end_us)))
            buf = buf.slice(int(np.searchsorted(buf.t, w1, side="left")), len(buf))
            w0 = w1
        pending = [buf]
    if w0 is None:
        return
    buf = concatenate_events(pending)
    end = int(t_end_us) if t_end_us is not None else (int(buf.t[-1]) + 1 if len(buf) else w0)
    while w0 < end:
        yield w0, buf.between(w0, min(w0 + window_us, end))
        w0 += window_us
