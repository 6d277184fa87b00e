"""Streaming readers for HDF5 event files: TUM-VIE, DSEC and the generic layout EDS uses.

Layouts (checked against the public readers of each dataset):

* **TUM-VIE** (Klenk et al. 2021), ``*-events_left.h5`` / ``*-events_right.h5``, 1280 × 720:
  ``events/x`` uint16, ``events/y`` uint16, ``events/p`` int8 ``{0, 1}``, ``events/t`` int64 µs
  from 0, ``ms_to_idx`` uint64.
* **DSEC** (Gehrig et al. 2021), ``events.h5``, 640 × 480, Blosc-compressed (``hdf5plugin``):
  ``events/{p, t, x, y}`` (t uint32 µs relative to ``t_offset``), ``ms_to_idx`` uint64,
  ``t_offset`` int64 scalar (absolute time = ``t + t_offset``).
* **EDS** (Hidalgo-Carrió et al. 2022), ``events.h5``, 640 × 480: ``t`` µs, ``x``, ``y``, ``p``,
  either at the root or under an ``events/`` group (processed copies add ``ms_to_idx``).

``ms_to_idx[k]`` is the index of the first event with ``t >= k·1000`` µs (t before ``t_offset``);
it makes a time lookup two small reads. Without it a lookup bisects the ``t`` dataset. Events are
read by h5py slicing, one chunk or window at a time, never the whole file.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import h5py
import hdf5plugin  # noqa: F401  (registers the Blosc filter DSEC's files need)
import numpy as np

from .events import DatasetFormatError, EventChunk

#: Most a real event file's datasets expand on reading (compressed DSEC files: about 3x).
_MAX_EXPANSION = 64

__all__ = [
    "DSEC_LAYOUT",
    "DSECEvents",
    "H5EventFile",
    "H5EventLayout",
    "TUMVIE_LAYOUT",
    "TUMVIEEvents",
]


@dataclass(frozen=True)
class H5EventLayout:
    """Where an HDF5 event file keeps each field (dataset paths inside the file).

    Attributes:
        t, x, y, p: 1-D datasets of equal length; ``t`` integer microseconds.
        ms_to_idx: optional millisecond index dataset (``None``: absent).
        t_offset: optional scalar dataset added to ``t`` for absolute time (``None``: absent).
    """

    t: str = "events/t"
    x: str = "events/x"
    y: str = "events/y"
    p: str = "events/p"
    ms_to_idx: str | None = "ms_to_idx"
    t_offset: str | None = None


TUMVIE_LAYOUT = H5EventLayout()
DSEC_LAYOUT = H5EventLayout(t_offset="t_offset")


def _check_count(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


class H5EventFile:
    """An HDF5 event file opened for streaming reads.

    Args:
        path: the ``.h5`` file.
        layout: dataset paths (see :class:`H5EventLayout`).
        width, height: sensor size; events outside it are a format error.
        chunk_events: events per chunk in :meth:`iter_events`.
        absolute_time: add ``t_offset`` (when the layout has one) to every timestamp.

    The file stays open until :meth:`close` (or the end of a ``with`` block).
    """

    def __init__(
        self,
        path: str | Path,
        layout: H5EventLayout,
        *,
        width: int,
        height: int,
        chunk_events: int = 1_000_000,
        absolute_time: bool = True,
    ) -> None:
        self.path = Path(path)
        self.layout = layout
        self.width = _check_count("width", width)
        self.height = _check_count("height", height)
        self.chunk_events = _check_count("chunk_events", chunk_events)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: HDF5 event file not found")
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as err:
            raise DatasetFormatError(
                f"{self.path}: not a readable HDF5 file (truncated or corrupt?): {err}"
            ) from None
        try:
            self._open_datasets(absolute_time)
        except BaseException:
            self._file.close()
            raise

    def _dataset(self, name: str) -> h5py.Dataset:
        obj = self._file.get(name)
        if obj is None:
            raise DatasetFormatError(
                f"{self.path}: dataset '{name}' not found; top-level keys: {sorted(self._file)}"
            )
        if not isinstance(obj, h5py.Dataset):
            raise DatasetFormatError(f"{self.path}: '{name}' is a group, expected a dataset")
        return obj

    def _open_datasets(self, absolute_time: bool) -> None:
        layout = self.layout
        self._t, self._x, self._y, self._p = (
            self._dataset(name) for name in (layout.t, layout.x, layout.y, layout.p)
        )
        n = None
        for name, ds in zip(
            (layout.t, layout.x, layout.y, layout.p),
            (self._t, self._x, self._y, self._p),
            strict=True,
        ):
            if ds.ndim != 1:
                raise DatasetFormatError(
                    f"{self.path}: dataset '{name}' must be 1-D, got shape {ds.shape}"
                )
            if ds.dtype.kind not in "iub":
                raise DatasetFormatError(
                    f"{self.path}: dataset '{name}' must hold integers, got dtype {ds.dtype}"
                    + (" (timestamps must be integer microseconds)" if name == layout.t else "")
                )
            if n is None:
                n = ds.shape[0]
            elif ds.shape[0] != n:
                raise DatasetFormatError(
                    f"{self.path}: dataset '{name}' has {ds.shape[0]} entries but "
                    f"'{layout.t}' has {n}; all event fields must have equal length"
                )
        self.num_events = int(n)
        self._check_declared_size()
        self.t_offset_us = 0
        if layout.t_offset is not None:
            ds = self._dataset(layout.t_offset)
            if ds.size != 1 or ds.dtype.kind not in "iu":
                raise DatasetFormatError(
                    f"{self.path}: dataset '{layout.t_offset}' must be one integer (µs), "
                    f"got dtype {ds.dtype} shape {ds.shape}"
                )
            if absolute_time:
                self.t_offset_us = int(np.asarray(ds[()]).reshape(-1)[0])
        self._ms_to_idx = None
        if layout.ms_to_idx is not None and layout.ms_to_idx in self._file:
            self._ms_to_idx = self._load_ms_to_idx(layout.ms_to_idx)
        self._order_checked = False

    def _check_declared_size(self) -> None:
        """Refuse, before reading, datasets that declare far more events than the file holds
        (HDF5 datasets may be declared at any length and stay unallocated): the order check
        alone would read 10^12 timestamps of fill values."""
        from neurofeat.input.memory import format_bytes

        per_event = sum(ds.dtype.itemsize for ds in (self._t, self._x, self._y, self._p))
        declared = self.num_events * per_event
        stored = self.path.stat().st_size
        if declared > _MAX_EXPANSION * stored + (1 << 20):
            raise DatasetFormatError(
                f"{self.path}: its datasets declare {self.num_events:,} events "
                f"({format_bytes(declared)} uncompressed) in a file of {format_bytes(stored)}; "
                f"no recording compresses {declared / stored:,.0f}x, so they are mostly "
                "unallocated (refused before reading)"
            )

    def _check_order(self) -> None:
        """One chunked pass over the timestamps, once per opened file, before the first time
        lookup: a lookup bisects (or trusts ``ms_to_idx``), which on unsorted data returns a
        wrong index silently; only the slices later read would otherwise be checked."""
        if self._order_checked:
            return
        last = None
        for start in range(0, self.num_events, self.chunk_events):
            t = self._read(self._t, self.layout.t, slice(start, start + self.chunk_events))
            t = t.astype(np.int64)
            if not len(t):
                continue
            steps = np.diff(t, prepend=t[0] if last is None else last)
            down = np.flatnonzero(steps < 0)
            if len(down):
                i = int(down[0])
                before = int(t[i - 1]) if i else int(last)  # type: ignore[arg-type]
                raise DatasetFormatError(
                    f"{self.path}: dataset '{self.layout.t}' decreases at index {start + i} "
                    f"({before} -> {int(t[i])}); events must be time-sorted (time lookups "
                    "bisect)"
                )
            last = int(t[-1])
        self._order_checked = True

    def _load_ms_to_idx(self, name: str) -> np.ndarray:
        ds = self._dataset(name)
        if ds.ndim != 1 or ds.dtype.kind not in "iu" or ds.shape[0] == 0:
            raise DatasetFormatError(
                f"{self.path}: dataset '{name}' must be a non-empty 1-D integer index, "
                f"got dtype {ds.dtype} shape {ds.shape}"
            )
        index = self._read(ds, name, slice(None)).astype(np.int64)
        if np.any(np.diff(index) < 0) or index[0] < 0 or index[-1] > self.num_events:
            raise DatasetFormatError(
                f"{self.path}: dataset '{name}' must be non-decreasing within "
                f"[0, {self.num_events}]"
            )
        # Spot-check the definition t[idx[k] - 1] < 1000·k <= t[idx[k]] at a few milliseconds.
        for k in np.unique(np.linspace(0, len(index) - 1, 9).astype(np.int64)):
            i = int(index[k])
            after = i >= self.num_events or int(self._t[i]) >= 1000 * k
            before = i == 0 or int(self._t[i - 1]) < 1000 * k
            if not (after and before):
                raise DatasetFormatError(
                    f"{self.path}: dataset '{name}' is inconsistent with '{self.layout.t}' at "
                    f"ms {int(k)} (index {i}); expected the first event with "
                    f"t >= {1000 * int(k)} µs"
                )
        return index

    # ----- context management ------------------------------------------------------------------
    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> H5EventFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __len__(self) -> int:
        return self.num_events

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}({str(self.path)!r}, events={self.num_events}, "
            f"{self.width}x{self.height}, ms_to_idx={self._ms_to_idx is not None})"
        )

    # ----- reading -----------------------------------------------------------------------------
    def _read(self, ds: h5py.Dataset, name: str, sel: slice) -> np.ndarray:
        try:
            return ds[sel]
        except OSError as err:
            raise DatasetFormatError(
                f"{self.path}: cannot read dataset '{name}' (corrupt data or missing HDF5 "
                f"filter): {err}"
            ) from None

    def read_slice(self, start: int, stop: int) -> EventChunk:
        """Events ``start:stop`` by index, validated and in canonical form."""
        start = max(0, int(start))
        stop = min(self.num_events, int(stop))
        if stop <= start:
            return EventChunk.empty()
        from neurofeat.input.memory import check_memory

        # t as int64 and the fields, held about three times over by validation and the caller
        check_memory(3 * 17 * (stop - start), f"{self.path}: reading its events {start}..{stop}")
        sel = slice(start, stop)
        layout = self.layout
        t = self._read(self._t, layout.t, sel).astype(np.int64)
        x = self._read(self._x, layout.x, sel)
        y = self._read(self._y, layout.y, sel)
        p = self._read(self._p, layout.p, sel)
        for name, values, limit in ((layout.x, x, self.width), (layout.y, y, self.height)):
            bad = (values < 0) | (values >= limit)
            if bad.any():
                i = int(np.argmax(bad))
                raise DatasetFormatError(
                    f"{self.path}: dataset '{name}'[{start + i}] = {values[i]} is outside "
                    f"[0, {limit})"
                )
        bad = ~np.isin(p, (-1, 0, 1))
        if bad.any():
            i = int(np.argmax(bad))
            raise DatasetFormatError(
                f"{self.path}: dataset '{layout.p}'[{start + i}] = {p[i]}, expected 0 or 1"
            )
        if len(t) > 1 and np.any(np.diff(t) < 0):
            i = int(np.argmax(np.diff(t) < 0)) + 1
            raise DatasetFormatError(
                f"{self.path}: dataset '{layout.t}' decreases at index {start + i} "
                f"({t[i - 1]} -> {t[i]}); events must be time-sorted"
            )
        t = t + self.t_offset_us
        if len(t) and int(t[0]) < 0:  # one rule for every format (README, "Event files")
            raise DatasetFormatError(
                f"{self.path}: dataset '{layout.t}'[{start}] gives t = {int(t[0])} us, negative; "
                "timestamps are microseconds >= 0"
            )
        return EventChunk.from_arrays(t, x, y, p)

    def iter_events(self, chunk_events: int | None = None) -> Iterator[EventChunk]:
        """Stream all events in chunks of at most ``chunk_events``."""
        n = (
            self.chunk_events
            if chunk_events is None
            else _check_count("chunk_events", chunk_events)
        )
        last = None
        for start in range(0, self.num_events, n):
            chunk = self.read_slice(start, start + n)
            if last is not None and len(chunk) and chunk.t[0] < last:
                raise DatasetFormatError(
                    f"{self.path}: dataset '{self.layout.t}' decreases at index {start}; "
                    "events must be time-sorted"
                )
            last = int(chunk.t[-1]) if len(chunk) else last
            yield chunk

    def index_at(self, t_us: int) -> int:
        """Index of the first event with ``t >= t_us`` (``t_us`` in the output clock)."""
        self._check_order()
        t_rel = int(t_us) - self.t_offset_us
        if self._ms_to_idx is not None:
            ms = t_rel // 1000
            if ms < 0:
                return 0
            if ms >= len(self._ms_to_idx):
                lo, hi = int(self._ms_to_idx[-1]), self.num_events
            else:
                lo = int(self._ms_to_idx[ms])
                hi = (
                    int(self._ms_to_idx[ms + 1])
                    if ms + 1 < len(self._ms_to_idx)
                    else self.num_events
                )
            t_block = self._read(self._t, self.layout.t, slice(lo, hi)).astype(np.int64)
            return lo + int(np.searchsorted(t_block, t_rel, side="left"))
        lo, hi = 0, self.num_events
        while hi - lo > 4096:
            mid = (lo + hi) // 2
            if int(self._t[mid]) < t_rel:
                lo = mid + 1
            else:
                hi = mid
        t_block = self._read(self._t, self.layout.t, slice(lo, hi)).astype(np.int64)
        return lo + int(np.searchsorted(t_block, t_rel, side="left"))

    def read_events(self, t_start_us: int, t_end_us: int) -> EventChunk:
        """Events with ``t_start_us <= t < t_end_us`` (µs, output clock)."""
        return self.read_slice(self.index_at(t_start_us), self.index_at(t_end_us))

    @property
    def t_range_us(self) -> tuple[int, int]:
        """``(first, last)`` event timestamp in the output clock."""
        if self.num_events == 0:
            raise DatasetFormatError(f"{self.path}: the file holds no events")
        first = int(self._t[0]) + self.t_offset_us
        last = int(self._t[self.num_events - 1]) + self.t_offset_us
        if last < first:  # time lookups bisect, which needs non-decreasing timestamps
            raise DatasetFormatError(
                f"{self.path}: dataset {self.layout.t!r} is not sorted in time (first event at "
                f"{first} us, last at {last} us)"
            )
        self._check_order()  # first <= last, but not necessarily sorted in between
        return first, last

    def iter_windows(
        self, window_us: int, t_start_us: int | None = None, t_end_us: int | None = None
    ) -> Iterator[tuple[int, EventChunk]]:
        """``(t_window_start_us, events)`` for consecutive windows of ``window_us``, each read with
        two index lookups; defaults cover the whole recording."""
        window_us = _check_count("window_us", window_us)
        if self.num_events == 0:
            return
        first, last = self.t_range_us
        w0 = first if t_start_us is None else int(t_start_us)
        end = last + 1 if t_end_us is None else int(t_end_us)
        i0 = self.index_at(w0)
        while w0 < end:
            w1 = min(w0 + window_us, end)
            i1 = self.index_at(w1)
            yield w0, self.read_slice(i0, i1)
            w0, i0 = w0 + window_us, i1


class TUMVIEEvents(H5EventFile):
    """A TUM-VIE event file (one camera), 1280 × 720 by default."""

    def __init__(
        self,
        path: str | Path,
        *,
        width: int = 1280,
        height: int = 720,
        chunk_events: int = 1_000_000,
    ) -> None:
        super().__init__(path, TUMVIE_LAYOUT, width=width, height=height, chunk_events=chunk_events)


class DSECEvents(H5EventFile):
    """A DSEC ``events.h5`` (Blosc-compressed), 640 × 480 by default.

    With ``absolute_time=True`` (default) timestamps include ``t_offset``, so they are on the
    clock of DSEC's image timestamps.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        width: int = 640,
        height: int = 480,
        chunk_events: int = 1_000_000,
        absolute_time: bool = True,
    ) -> None:
        super().__init__(
            path,
            DSEC_LAYOUT,
            width=width,
            height=height,
            chunk_events=chunk_events,
            absolute_time=absolute_time,
        )
