r"""Multi-Channel Time Surfaces (MCTS), the input representation of SuperEvent and E-S2Feat.

Paper (E-S2Feat, Sec. III-A, following SuperEvent): five approximately logarithmically spaced
windows :math:`\Delta t \in \{1, 3, 10, 30, 100\}` ms and two polarities give a 10-channel
representation. For every pixel :math:`(x, y)` and polarity :math:`p` keep the timestamp of the
latest event, :math:`t_{last}(p, y, x)`; the surface taken at time :math:`t_{ref}` is

.. math::

    \mathrm{MCTS}_{p \cdot K + k}(y, x) =
        \max\Bigl(0,\ 1 - \frac{t_{ref} - t_{last}(p, y, x)}{\Delta t_k}\Bigr),
    \qquad k = 0 \dots K-1,

and 0 for a pixel/polarity that has never seen an event (the paper cites SuperEvent for this
representation and gives it no equation number; REFERENCE §3). Channel ``c = p * K + k`` with
``p = 0`` negative and ``p = 1`` positive (``K = 5`` by default: channels 0-4 negative, 5-9
positive, windows in increasing order). Values lie in ``[0, 1]``; the output is float32
``[2K, H, W]``.

Timestamps stay at full precision (int64 microseconds or float64 seconds, stated with
``time_unit``; see :mod:`neurofeat.input.validation`); only the final decay values are float32.

The per-pixel reduction "latest timestamp" is computed as a **maximum** with ``np.maximum.at``,
whose semantics are guaranteed for repeated indices (unbuffered, every index applied). NumPy
documents that a fancy assignment ``a[idx] = t`` with repeated indices gives an unspecified
winner, so it is not used. For a time-sorted stream the maximum *is* the last event; it is also
order independent, which is what makes the streaming accumulator equal to the batch function
for any chunking, bit for bit. ``benchmarks/mcts.py`` measures the alternatives.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from neurofeat.input.validation import (
    PolarityConvention,
    TimeUnit,
    check_sensor_size,
    check_time_unit,
    validate_events,
)

__all__ = [
    "DEFAULT_WINDOWS_MS",
    "MCTSAccumulator",
    "mcts",
    "mcts_batch",
    "mcts_num_channels",
    "sensor_hw",
    "structured_fields",
    "surfaces_at_times",
    "window_surface",
]

DEFAULT_WINDOWS_MS: tuple[float, ...] = (1.0, 3.0, 10.0, 30.0, 100.0)
"""The five MCTS windows of the paper, in milliseconds."""

_NEVER_US = np.iinfo(np.int64).min  # "never hit" marker for int64 microsecond timestamps


def mcts_num_channels(windows_ms: Sequence[float] = DEFAULT_WINDOWS_MS) -> int:
    """Number of MCTS channels, ``2 * len(windows_ms)`` (10 for the paper's windows)."""
    return 2 * len(_check_windows(windows_ms))


def _check_windows(windows_ms: Any) -> tuple[float, ...]:
    try:
        windows = tuple(float(w) for w in windows_ms)
    except (TypeError, ValueError):
        raise TypeError(
            f"windows_ms must be a sequence of positive numbers (ms), got {windows_ms!r}"
        ) from None
    if not windows:
        raise ValueError("windows_ms is empty: pass at least one window in milliseconds")
    for k, w in enumerate(windows):
        if not math.isfinite(w) or w <= 0:
            raise ValueError(f"windows_ms[{k}] = {w} ms: every window must be positive and finite")
    return windows


def _empty_last_timestamps(height: int, width: int, time_unit: TimeUnit) -> np.ndarray:
    """``[2 * H * W]`` latest-timestamp store, every pixel "never hit"."""
    if time_unit == "us":
        return np.full(2 * height * width, _NEVER_US, dtype=np.int64)
    return np.full(2 * height * width, -np.inf, dtype=np.float64)


def _reduce_latest(
    t_last: np.ndarray,
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    positive: np.ndarray,
    height: int,
    width: int,
) -> None:
    """In place: ``t_last[(p * H + y) * W + x] = max(t_last[...], t)`` over all events."""
    # Linear index (p * H + y) * W + x, polarity-major like the channel layout c = p * K + k.
    index = (positive * height + y) * width + x
    if index.dtype != np.int64:
        index = index.astype(np.int64)
    np.maximum.at(t_last, index, t)


def _check_t_ref(t_ref: Any, time_unit: TimeUnit) -> int | float:
    if isinstance(t_ref, bool) or not isinstance(t_ref, (int, float, np.integer, np.floating)):
        raise TypeError(f"t_ref must be a number in {time_unit}, got {t_ref!r}")
    if time_unit == "us":
        if isinstance(t_ref, (float, np.floating)):
            if not math.isfinite(t_ref) or not float(t_ref).is_integer():
                raise ValueError(
                    f"t_ref={t_ref} is not an integer number of microseconds (time_unit='us')"
                )
        return int(t_ref)
    t_ref = float(t_ref)
    if not math.isfinite(t_ref):
        raise ValueError(f"t_ref={t_ref} is not a finite time in seconds")
    return t_ref


def _decay(
    t_last: np.ndarray,
    t_ref: int | float,
    windows_ms: tuple[float, ...],
    time_unit: TimeUnit,
    height: int,
    width: int,
) -> np.ndarray:
    """Eq. of the module docstring: ``[2 * H * W]`` latest timestamps -> ``[2K, H, W]`` float32."""
    if time_unit == "us":
        hit = t_last != _NEVER_US
        # Age in exact int64 microseconds (never-hit pixels get age 0 and are masked below).
        age = (t_ref - np.where(hit, t_last, t_ref)).astype(np.float64)
        window_in_unit = [w * 1e3 for w in windows_ms]
    else:
        hit = np.isfinite(t_last)
        age = np.where(hit, t_ref - t_last, np.inf)
        window_in_unit = [w * 1e-3 for w in windows_ms]
    num_windows = len(windows_ms)
    out = np.empty((2, num_windows, height * width), dtype=np.float32)
    age = age.reshape(2, height * width)
    hit = hit.reshape(2, height * width)
    for k, window in enumerate(window_in_unit):
        value = np.maximum(0.0, 1.0 - age / window)
        value[~hit] = 0.0
        out[:, k] = value
    return out.reshape(2 * num_windows, height, width)


def structured_fields(events: Any) -> tuple[Any, Any, Any, Any] | None:
    """``(t, x, y, p)`` of a NumPy structured array with fields ``t``, ``x``, ``y``, ``p`` (the
    layout of Tonic, ``tonic.io.make_structured_array``), else None."""
    names = getattr(getattr(events, "dtype", None), "names", None)
    if not isinstance(events, np.ndarray) or not names:
        return None
    missing = [f for f in ("t", "x", "y", "p") if f not in names]
    if missing:
        raise ValueError(
            f"a structured event array needs the fields t, x, y, p (Tonic's layout); it has "
            f"{', '.join(names)}, missing {', '.join(missing)}"
        )
    return events["t"], events["x"], events["y"], events["p"]


def sensor_hw(
    height: int | None, width: int | None, sensor_size: Sequence[int] | None
) -> tuple[int, int]:
    """``(height, width)`` from ``height``/``width`` or from Tonic's ``sensor_size = (W, H, P)``
    (width first: Tonic's order; everything in neurofeat is height first)."""
    if sensor_size is not None:
        size = tuple(sensor_size)
        if len(size) not in (2, 3) or not all(isinstance(v, (int, np.integer)) for v in size):
            raise ValueError(f"sensor_size must be Tonic's (width, height, polarities), got {size}")
        if len(size) == 3 and int(size[2]) not in (1, 2):
            raise ValueError(f"sensor_size {size}: polarities must be 1 or 2, got {size[2]}")
        w, h = int(size[0]), int(size[1])
        if (height is not None and int(height) != h) or (width is not None and int(width) != w):
            raise ValueError(
                f"sensor_size {size} is width x height {w}x{h}, but height={height}, "
                f"width={width} were given; pass one of the two"
            )
        return h, w
    if height is None or width is None:
        raise TypeError("mcts needs height= and width=, or Tonic's sensor_size=(W, H, P)")
    return height, width


def mcts(
    t: Any,
    x: Any = None,
    y: Any = None,
    p: Any = None,
    *,
    height: int | None = None,
    width: int | None = None,
    sensor_size: Sequence[int] | None = None,
    time_unit: TimeUnit,
    t_ref: int | float | None = None,
    windows_ms: Sequence[float] = DEFAULT_WINDOWS_MS,
    sort: bool = False,
) -> np.ndarray:
    """MCTS of an event stream, taken at ``t_ref``.

    Args:
        t: timestamps ``[N]``: integer microseconds (``time_unit="us"``) or float64 seconds
            (``time_unit="s"``); or, alone, a structured array with fields ``t``, ``x``, ``y``,
            ``p`` (Tonic's events).
        x: pixel columns ``[N]`` in ``[0, width)``.
        y: pixel rows ``[N]`` in ``[0, height)``.
        p: polarities ``[N]`` in ``{0, 1}`` or ``{-1, 1}`` (detected).
        height: sensor rows; width: sensor columns; or ``sensor_size=(W, H, P)`` in Tonic's
            order (width first).
        time_unit: ``"us"`` or ``"s"``; required (never guessed).
        t_ref: time the surface is taken at, same unit as ``t``; default: the latest event.
            Must not be earlier than the latest event.
        windows_ms: decay windows in ms (default ``(1, 3, 10, 30, 100)``).
        sort: accept timestamps out of order. The result is the surface of the time-sorted
            stream; no sort is performed, because the per-pixel reduction is a maximum.

    Returns:
        ``[2K, H, W]`` float32 in ``[0, 1]``, channel ``c = p * K + k``.

    Raises:
        ValueError / TypeError: see :func:`neurofeat.input.validate_events`; also an empty
            stream and ``t_ref`` earlier than the latest event.
    """
    windows = _check_windows(windows_ms)
    fields = structured_fields(t)
    if fields is not None:
        if not (x is None and y is None and p is None):
            raise TypeError("mcts takes a structured event array alone, or t, x, y, p arrays")
        t, x, y, p = fields
    elif x is None or y is None or p is None:
        raise TypeError(
            "mcts needs the arrays t, x, y, p, or one structured array with fields t, x, y, p "
            f"(Tonic's events); got {type(t).__name__}"
        )
    height, width = sensor_hw(height, width, sensor_size)
    events = validate_events(t, x, y, p, height=height, width=width, time_unit=time_unit, sort=sort)
    height, width = int(height), int(width)
    t_last = _empty_last_timestamps(height, width, events.time_unit)
    _reduce_latest(t_last, events.t, events.x, events.y, events.positive, height, width)
    t_latest = events.t[-1] if events.is_sorted else events.t.max()
    return _decay(
        t_last,
        _resolve_t_ref(t_ref, t_latest, events.time_unit),
        windows,
        events.time_unit,
        height,
        width,
    )


def _resolve_t_ref(t_ref: Any, t_latest: Any, time_unit: TimeUnit) -> int | float:
    if t_ref is None:
        return int(t_latest) if time_unit == "us" else float(t_latest)
    t_ref = _check_t_ref(t_ref, time_unit)
    if t_ref < t_latest:
        raise ValueError(
            f"t_ref={t_ref} {time_unit} is earlier than the latest event (t={t_latest} "
            f"{time_unit}); a surface can only be taken at or after the events it contains"
        )
    return t_ref


def _stream_arrays(stream: Any, label: str) -> tuple[Any, Any, Any, Any]:
    fields = structured_fields(stream)
    if fields is not None:
        return fields
    if isinstance(stream, (tuple, list)):
        if len(stream) != 4:
            raise ValueError(f"{label} must be (t, x, y, p), got {len(stream)} items")
        return stream[0], stream[1], stream[2], stream[3]
    try:
        return stream.t, stream.x, stream.y, stream.p
    except AttributeError:
        raise TypeError(
            f"{label} must be a (t, x, y, p) tuple, a structured array with those fields (Tonic's "
            f"events) or have attributes t, x, y, p (like neurofeat.data.EventChunk), got "
            f"{type(stream).__name__}"
        ) from None


def mcts_batch(
    streams: Sequence[Any],
    *,
    height: int,
    width: int,
    time_unit: TimeUnit,
    t_refs: Sequence[int | float | None] | None = None,
    windows_ms: Sequence[float] = DEFAULT_WINDOWS_MS,
    sort: bool = False,
) -> np.ndarray:
    """MCTS of several event streams of one sensor, stacked: ``[B, 2K, H, W]`` float32.

    Args:
        streams: B streams, each a ``(t, x, y, p)`` tuple of arrays or an object with attributes
            ``t, x, y, p`` (e.g. :class:`neurofeat.data.EventChunk`, whose ``t`` is in µs).
        height, width, time_unit: shared by all streams (see :func:`mcts`).
        t_refs: B reference times (None entries: that stream's latest event), or None for all.
        windows_ms: decay windows in ms.
        sort: as in :func:`mcts`.

    The result can go to the network with ``torch.from_numpy`` (no copy).
    """
    if not isinstance(streams, Sequence) or isinstance(streams, (str, bytes)) or not streams:
        raise TypeError("streams must be a non-empty sequence of event streams")
    if t_refs is None:
        t_refs = [None] * len(streams)
    if len(t_refs) != len(streams):
        raise ValueError(f"t_refs has {len(t_refs)} entries but there are {len(streams)} streams")
    surfaces = []
    for i, (stream, t_ref) in enumerate(zip(streams, t_refs, strict=True)):
        t, x, y, p = _stream_arrays(stream, f"streams[{i}]")
        try:
            surfaces.append(
                mcts(
                    t,
                    x,
                    y,
                    p,
                    height=height,
                    width=width,
                    time_unit=time_unit,
                    t_ref=t_ref,
                    windows_ms=windows_ms,
                    sort=sort,
                )  # fmt: skip
            )
        except (ValueError, TypeError) as error:
            raise type(error)(f"streams[{i}]: {error}") from error
    return np.stack(surfaces)


class MCTSAccumulator:
    """Streaming MCTS: feed event chunks with :meth:`update`, read surfaces with :meth:`surface`.

    Keeps the ``[2, H, W]`` latest-timestamp store between calls (memory ``16 * H * W`` bytes), so
    surfaces can be taken at any time without keeping the events. For any split of a stream into
    chunks, ``surface(t_ref)`` equals ``mcts(<whole stream>, t_ref=t_ref)`` exactly.

    Args:
        height, width: sensor size in pixels.
        time_unit: ``"us"`` or ``"s"`` for every chunk.
        windows_ms: decay windows in ms.
        sort: accept events out of time order, within and across chunks (the reduction is a
            maximum, so the surface is that of the time-sorted stream). By default a chunk whose
            timestamps decrease, or that starts before the previous chunk's latest event, is
            refused.

    Empty chunks are accepted (a reader may return none for a time slice). The polarity set must
    stay the same across chunks.
    """

    def __init__(
        self,
        *,
        height: int,
        width: int,
        time_unit: TimeUnit,
        windows_ms: Sequence[float] = DEFAULT_WINDOWS_MS,
        sort: bool = False,
    ) -> None:
        self.height, self.width = check_sensor_size(height, width)
        self.time_unit: TimeUnit = check_time_unit(time_unit)
        self.windows_ms = _check_windows(windows_ms)
        self.sort = bool(sort)
        self.reset()

    def reset(self) -> None:
        """Forget every event (all pixels "never hit")."""
        self._t_last = _empty_last_timestamps(self.height, self.width, self.time_unit)
        self.num_events = 0
        self.t_latest: int | float | None = None
        self.polarity_convention: PolarityConvention | None = None

    @property
    def num_channels(self) -> int:
        """``2 * len(windows_ms)``."""
        return 2 * len(self.windows_ms)

    def update(self, t: Any, x: Any, y: Any, p: Any) -> None:
        """Add a chunk of events (arrays ``[N]``, same conventions as :func:`mcts`)."""
        events = validate_events(
            t,
            x,
            y,
            p,
            height=self.height,
            width=self.width,
            time_unit=self.time_unit,
            sort=self.sort,
            allow_empty=True,
        )
        n = events.t.shape[0]
        if n == 0:
            return
        convention = events.polarity_convention
        if (
            convention is not None
            and self.polarity_convention is not None
            and convention != self.polarity_convention
        ):
            raise ValueError(
                f"polarity convention changed between chunks: earlier chunks used "
                f"{_describe(self.polarity_convention)}, this one uses {_describe(convention)}"
            )
        chunk_first = events.t[0] if events.is_sorted else events.t.min()
        chunk_latest = events.t[-1] if events.is_sorted else events.t.max()
        if not self.sort and self.t_latest is not None and chunk_first < self.t_latest:
            raise ValueError(
                f"timestamps go backwards across chunks: this chunk starts at t={chunk_first} "
                f"{self.time_unit}, before the previous chunk's latest event t={self.t_latest} "
                f"{self.time_unit}; feed chunks in time order or create the accumulator with "
                "sort=True"
            )
        _reduce_latest(
            self._t_last, events.t, events.x, events.y, events.positive, self.height, self.width
        )
        self.num_events += n
        if convention is not None:
            self.polarity_convention = convention
        latest = int(chunk_latest) if self.time_unit == "us" else float(chunk_latest)
        self.t_latest = latest if self.t_latest is None else max(self.t_latest, latest)

    def update_events(self, events: Any) -> None:
        """Add a chunk given as an object with attributes ``t, x, y, p`` (e.g. an EventChunk)."""
        self.update(*_stream_arrays(events, "events"))

    def surface(self, t_ref: int | float | None = None) -> np.ndarray:
        """MCTS ``[2K, H, W]`` float32 at ``t_ref`` (default: the latest event seen).

        With no events yet, ``t_ref`` must be given and the surface is all zeros.
        """
        if self.t_latest is None:
            if t_ref is None:
                raise ValueError(
                    "surface(): no events have been added yet, so there is no latest event to "
                    "take the surface at; pass t_ref or call update() first"
                )
            resolved = _check_t_ref(t_ref, self.time_unit)
        else:
            resolved = _resolve_t_ref(t_ref, self.t_latest, self.time_unit)
        return _decay(
            self._t_last, resolved, self.windows_ms, self.time_unit, self.height, self.width
        )

    def __repr__(self) -> str:
        return (
            f"MCTSAccumulator(sensor={self.height}x{self.width}, time_unit={self.time_unit!r}, "
            f"windows_ms={self.windows_ms}, num_events={self.num_events}, "
            f"t_latest={self.t_latest}, sort={self.sort})"
        )


def _describe(convention: PolarityConvention) -> str:
    return "{0, 1}" if convention == "01" else "{-1, 1}"


def window_surface(
    events: Any,
    t_ref_us: int,
    height: int,
    width: int,
    windows_ms: Sequence[float] = DEFAULT_WINDOWS_MS,
) -> np.ndarray:
    """MCTS ``[2K, H, W]`` float32 at ``t_ref_us`` of time-sorted events (arrays ``t`` [µs], ``x``,
    ``y``, ``p``, e.g. an :class:`~neurofeat.data.EventChunk`): the one windowed surface.

    Only events in ``[t_ref - longest window, t_ref]`` are read: older ones have decayed to 0 and
    later ones have not happened yet at ``t_ref``, so the result is ``mcts(..., t_ref=t_ref_us)``
    of those events, and all zeros when there are none.
    """
    lo = int(np.searchsorted(events.t, t_ref_us - int(max(windows_ms) * 1000), side="left"))
    hi = int(np.searchsorted(events.t, t_ref_us, side="right"))
    if hi <= lo:
        return np.zeros((2 * len(windows_ms), height, width), dtype=np.float32)
    return mcts(
        events.t[lo:hi], events.x[lo:hi], events.y[lo:hi], events.p[lo:hi],
        height=height, width=width, time_unit="us", t_ref=int(t_ref_us), windows_ms=windows_ms,
    )  # fmt: skip


def surfaces_at_times(
    chunks: Iterable[Any], times_us: Sequence[int], height: int, width: int
) -> Iterable[tuple[int, np.ndarray]]:
    """Stream ``(t, MCTS [10, H, W])`` at increasing ``times_us`` from time-sorted chunks.

    Each surface holds the events with ``t <= t_ref``, exactly ``mcts(..., t_ref=t)`` of the
    whole stream (one pass, the accumulator keeps only the latest timestamps).
    """
    times = sorted({int(t) for t in times_us})
    acc = MCTSAccumulator(height=height, width=width, time_unit="us")
    k = 0
    for chunk in chunks:
        while k < len(times) and len(chunk) and int(chunk.t[-1]) > times[k]:
            cut = int(np.searchsorted(chunk.t, times[k], side="right"))
            acc.update_events(chunk.slice(0, cut))
            chunk = chunk.slice(cut, len(chunk))
            yield times[k], acc.surface(times[k])
            k += 1
        if k == len(times):
            return
        acc.update_events(chunk)
    for t in times[k:]:
        latest = acc.t_latest
        yield t, acc.surface(max(t, latest) if latest is not None else t)
