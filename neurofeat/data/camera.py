"""Camera-native event files: Prophesee RAW (EVT 2.0 / 2.1 / 3.0) and DAT, AEDAT 4, Event Stream
(``.es``) and CSV, decoded by `faery <https://github.com/aestream/faery>`_ (an optional extra:
``pip install 'neurofeat[camera]'``).

Why faery: one Rust decoder for every format above, streaming (chunks of a few thousand events),
numpy output, a manylinux wheel whose only dependency is numpy (it installs beside the pinned
CPU torch); on the shared real recordings it gives the event counts, durations and resolutions
that an independent EVT 3.0 decoder gives. expelliarmus reads only Prophesee formats, ``aedat``
and ``dv-processing`` only AEDAT.

What each format gives (canonical form of :mod:`neurofeat.data.events`):

========== ======================= ====================================== ==================
format     sensor size             time (int64 µs)                        polarity
========== ======================= ====================================== ==================
RAW, DAT   the header's            the sensor's clock, as stored          ON = 1, OFF = 0
           ``% geometry`` /
           ``% format ...;width=``
           / ``% Width``; else the
           sensor named by
           ``% plugin_name``; else
           ``sensor_hw``
AEDAT 4    the event stream's      Unix time (the camera's clock), as     ON = 1, OFF = 0
           header                  stored
ES         the header              from the file's start (t = 0)          ON = 1, OFF = 0
CSV        ``sensor_hw`` (needed)  column ``t``, µs                       ``on`` or ``p`` > 0
========== ======================= ====================================== ==================

AEDAT 2 and 3.1 are not read: faery decodes AEDAT 4 only; such a file ends in a
:class:`DatasetFormatError` that says so.

Sizes are (height, width) here, as everywhere in neurofeat's API; only the files store
width first.

CSV files are read by pandas in chunks (a header line naming ``t``, ``x``, ``y`` and ``on`` or
``p``): faery's CSV decoder raises a timestamp that goes back to its predecessor's, which would
hide a broken file. faery does the same in the binary decoders (it makes time non-decreasing as
it decodes), where the formats store time as increments and a step back is not representable.

Reading streams: :meth:`CameraFile.iter_events` holds one decoded chunk at a time and stops at
the end of the requested window, :meth:`CameraFile.read_events` keeps only the events of the
window, and :meth:`CameraFile.scan` (first/last time, count) keeps three numbers. A corrupt,
truncated or unknown file, or events outside the sensor, end in :class:`DatasetFormatError`
naming the file and the problem, never in a decoder traceback.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ._bodies import check_body, prophesee_header_length
from ._raw_stream import iter_dat, iter_es_dvs, iter_evt2, iter_evt3
from .events import DatasetFormatError, EventChunk, concatenate_events

__all__ = ["CAMERA_FORMATS", "CameraFile", "CameraScan", "camera_format"]

#: File suffix -> (faery file type, description).
CAMERA_FORMATS: dict[str, tuple[str, str]] = {
    ".raw": ("evt", "Prophesee RAW (EVT 2.0 / 2.1 / 3.0)"),
    ".dat": ("dat", "Prophesee DAT"),
    ".aedat4": ("aedat", "AEDAT 4"),
    ".es": ("es", "Event Stream"),
    ".csv": ("csv", "CSV with columns t (µs), x, y, on"),
}

# Prophesee sensors by the plugin that recorded them, for RAW/DAT headers without a geometry.
# (height, width) from Prophesee's sensor documentation: Gen3/Gen3.1 VGA, Gen4/Gen4.1 HD,
# Sony IMX636 (Gen4.1's production sensor) HD, GenX320 320x320.
_PLUGIN_SENSORS: tuple[tuple[str, tuple[int, int]], ...] = (
    ("gen41", (720, 1280)),
    ("gen4", (720, 1280)),
    ("imx636", (720, 1280)),
    ("gen31", (480, 640)),
    ("gen3", (480, 640)),
    ("genx320", (320, 320)),
)

_HEADER_LIMIT = 1 << 16  # a Prophesee ASCII header is a few hundred bytes


def camera_format(path: str | Path) -> str | None:
    """The faery file type of ``path`` by its suffix (``evt``, ``dat``, ``aedat``, ``es``,
    ``csv``), or None where it is not a camera-native format."""
    entry = CAMERA_FORMATS.get(Path(path).suffix.lower())
    return None if entry is None else entry[0]


@dataclass(frozen=True)
class CameraScan:
    """What one streaming pass over a file's timestamps gives."""

    events: int
    t_first_us: int
    t_last_us: int

    @property
    def duration_us(self) -> int:
        return self.t_last_us - self.t_first_us


def scan_chunks(chunks: Iterator[EventChunk], path: str | Path) -> CameraScan:
    """Count and first/last time of a stream of time-sorted chunks (one pass, one chunk held)."""
    count, first, last = 0, None, None
    for chunk in chunks:
        if not len(chunk):
            continue
        count += len(chunk)
        first = int(chunk.t[0]) if first is None else first
        last = int(chunk.t[-1])
    if first is None or last is None:
        raise DatasetFormatError(f"{path}: the file holds no events")
    return CameraScan(count, first, last)


def read_spans_of(chunks: Iterator[EventChunk], spans_us: list[tuple[int, int]]) -> EventChunk:
    """The events of a stream of time-sorted chunks inside the closed time spans ``[(start,
    end), ...]``; reading stops after the last span, and only those events are kept."""
    spans = sorted((int(a), int(b)) for a, b in spans_us)
    kept: list[EventChunk] = []
    for chunk in chunks if spans else ():
        for a, b in spans:
            lo, hi = np.searchsorted(chunk.t, [a, b + 1], side="left")
            if hi > lo:
                kept.append(chunk.slice(int(lo), int(hi)))
        if len(chunk) and chunk.t[-1] > spans[-1][1]:
            break
    return concatenate_events(kept)


def _faery():
    try:
        import faery
    except ImportError as exc:  # an optional extra
        raise ImportError(
            "reading camera-native event files needs faery: pip install 'neurofeat[camera]'"
        ) from exc
    return faery


def _prophesee_header(path: Path) -> dict[str, str]:
    """The ``% key value`` lines at the start of a Prophesee RAW/DAT file (keys lower-case)."""
    with path.open("rb") as f:
        head = f.read(_HEADER_LIMIT)
    fields: dict[str, str] = {}
    for line in head.split(b"\n"):
        if not line.startswith(b"%"):
            break
        text = line[1:].decode("ascii", errors="replace").strip()
        if text == "end":
            break
        key, _, value = text.partition(" ")
        if key:
            fields[key.lower()] = value.strip()
    return fields


def _header_size(fields: dict[str, str]) -> tuple[tuple[int, int] | None, str]:
    """(height, width) from a Prophesee header, and where it came from."""
    geometry = fields.get("geometry")
    if geometry and re.fullmatch(r"\d+x\d+", geometry):
        w, h = (int(v) for v in geometry.split("x"))
        return (h, w), "header (% geometry)"
    fmt = fields.get("format", "")
    width = re.search(r"width=(\d+)", fmt)
    height = re.search(r"height=(\d+)", fmt)
    if width and height:
        return (int(height.group(1)), int(width.group(1))), "header (% format)"
    if fields.get("width", "").isdigit() and fields.get("height", "").isdigit():
        return (int(fields["height"]), int(fields["width"])), "header (% Width, % Height)"
    plugin = fields.get("plugin_name", "").lower()
    for name, size in _PLUGIN_SENSORS:
        if name in plugin:
            return size, f"sensor of plugin {fields['plugin_name']}"
    return None, ""


class CameraFile:
    """One camera-native event file (see the module docstring).

    Args:
        path: the file; its suffix picks the format (:data:`CAMERA_FORMATS`).
        sensor_hw: (height, width) of the sensor, for files that do not store it (CSV, RAW/DAT
            without a geometry or a known sensor); a file that stores its size refuses a
            different one.

    Attributes:
        sensor_hw: (height, width) of the sensor.
        size_source: where ``sensor_hw`` came from (``"header"``, a plugin, ``"sensor_hw"``).
        kind: the faery file type.

    Raises:
        FileNotFoundError: no such file.
        DatasetFormatError: not a camera-native format, a header that cannot be read, a size
            that is missing or contradicts the file's.
        ImportError: faery is not installed.
    """

    def __init__(self, path: str | Path, *, sensor_hw: tuple[int, int] | None = None):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such file")
        kind = camera_format(self.path)
        if kind is None:
            expected = ", ".join(CAMERA_FORMATS)
            raise DatasetFormatError(
                f"{self.path}: not a camera-native event file (suffix "
                f"{self.path.suffix!r}; expected one of {expected})"
            )
        if sensor_hw is not None:
            h, w = sensor_hw
            if not (isinstance(h, int) and isinstance(w, int) and h > 0 and w > 0):
                raise ValueError(f"{self.path}: sensor_hw={sensor_hw!r}; expected (height, width)")
        self.kind = kind
        self._faery = None if kind == "csv" else _faery()  # CSV is read by pandas
        self._evt_version: str | None = None  # the RAW header's encoding, read once
        stored, source = self._stored_size()
        check_body(self.path, kind, self._evt_version)  # a cut file is not a shorter recording
        if stored is not None and sensor_hw is not None and tuple(sensor_hw) != stored:
            raise DatasetFormatError(
                f"{self.path}: the file's sensor is {stored[0]}x{stored[1]} (HxW, {source}); "
                f"the given sensor size {sensor_hw[0]}x{sensor_hw[1]} contradicts it"
            )
        if stored is None:
            if sensor_hw is None:
                raise DatasetFormatError(
                    f"{self.path}: the file does not store its sensor size; give it "
                    "(--sensor-size HxW, or sensor_hw=(height, width))"
                )
            stored, source = (int(sensor_hw[0]), int(sensor_hw[1])), "sensor_hw"
        self.sensor_hw: tuple[int, int] = stored
        self.size_source = source
        self._scan: CameraScan | None = None

    # ------------------------------------------------------------------ metadata
    def _stored_size(self) -> tuple[tuple[int, int] | None, str]:
        if self.kind in ("evt", "dat"):
            fields = _prophesee_header(self.path)
            if not fields:
                raise DatasetFormatError(
                    f"{self.path}: no Prophesee header (a RAW/DAT file starts with '%' lines)"
                )
            self._evt_version = _evt_version(fields) if self.kind == "evt" else None
            if self.kind == "evt" and not self._evt_version:
                raise DatasetFormatError(
                    f"{self.path}: the header names no EVT encoding ('% evt 2.0', '% evt 3.0' "
                    "or '% format EVT3;...'), so its words cannot be decoded"
                )
            return _header_size(fields)
        if self.kind == "csv":
            return None, ""
        stream = self._open()
        try:
            w, h = stream.dimensions()
        except Exception as exc:  # faery raises RuntimeError with its decoder's message
            raise self._error(exc) from exc
        return (int(h), int(w)), "header"

    def _open(self, fallback_hw: tuple[int, int] | None = None):
        kwargs: dict = {"file_type": self.kind}
        if fallback_hw is not None and self.kind in ("evt", "dat"):
            kwargs["dimensions_fallback"] = (fallback_hw[1], fallback_hw[0])
        if self._evt_version:
            kwargs["version_fallback"] = self._evt_version
        try:
            return self._faery.events_stream_from_file(self.path, **kwargs)
        except Exception as exc:
            raise self._error(exc) from exc

    def _error(self, exc: BaseException) -> DatasetFormatError:
        what = CAMERA_FORMATS[self.path.suffix.lower()][1]
        message = str(exc).strip() or type(exc).__name__
        if "fill whole buffer" in message:
            message = "the file ends inside a record (truncated or not this format)"
        return DatasetFormatError(f"{self.path}: cannot be read as {what}: {message}")

    # ------------------------------------------------------------------ events
    def iter_events(
        self, t_start_us: int | None = None, t_end_us: int | None = None
    ) -> Iterator[EventChunk]:
        """The events with ``t_start_us <= t < t_end_us``, in time order, one decoded chunk at
        a time (memory: one chunk); stops reading at the first event at or after
        ``t_end_us``."""
        h, w = self.sensor_hw
        if self.kind == "csv":
            stream = self._csv_chunks()
        elif self.kind == "dat" or (self.kind == "evt" and self._evt_version in ("evt2", "evt3")):
            # decoded here in pieces: faery holds the whole file while it decodes these
            decode = {"evt2": iter_evt2, "evt3": iter_evt3}.get(self._evt_version, iter_dat)
            stream = decode(self.path, prophesee_header_length(self.path))
        elif self.kind == "es" and _is_event_stream_dvs(self.path):
            stream = iter_es_dvs(self.path)
        else:
            stream = self._open(self.sensor_hw)
        seen = 0
        last = None
        try:
            for raw in stream:
                n = len(raw)
                if n == 0:
                    continue
                t = raw["t"].astype(np.int64)
                back = np.flatnonzero(np.diff(t, prepend=t[0] if last is None else last) < 0)
                if len(back):
                    bad = seen + int(back[0])
                    raise DatasetFormatError(
                        f"{self.path}: event {bad} goes back in time; camera files must be "
                        "time-ordered"
                    )
                last = int(t[-1])
                x, y = raw["x"], raw["y"]
                if n and (int(x.max()) >= w or int(y.max()) >= h):
                    i = int(np.flatnonzero((x >= w) | (y >= h))[0])
                    raise DatasetFormatError(
                        f"{self.path}: event {seen + i} at (x={int(x[i])}, y={int(y[i])}) lies "
                        f"outside the {h}x{w} (HxW) sensor ({self.size_source})"
                    )
                lo = 0 if t_start_us is None else int(np.searchsorted(t, t_start_us, "left"))
                hi = n if t_end_us is None else int(np.searchsorted(t, t_end_us, "left"))
                if hi > lo:
                    yield EventChunk(
                        t[lo:hi],
                        x[lo:hi].astype(np.int32),
                        y[lo:hi].astype(np.int32),
                        raw["on"][lo:hi].astype(np.int8),
                    )
                seen += n
                if t_end_us is not None and hi < n:
                    return
        except DatasetFormatError:
            raise
        except Exception as exc:  # the decoder's own errors
            raise self._error(exc) from exc

    def _csv_chunks(self) -> Iterator[dict[str, np.ndarray]]:
        """CSV rows in chunks, by pandas (faery's CSV decoder silently raises a timestamp that
        goes back to its predecessor's, which must be an error here)."""
        import pandas as pd

        with self.path.open("r", encoding="utf-8", errors="replace") as f:
            header = f.readline()
        names = [c.strip().lower() for c in header.split(",")]
        polarity = "on" if "on" in names else "p"
        missing = [c for c in ("t", "x", "y", polarity) if c not in names]
        if missing:
            raise DatasetFormatError(
                f"{self.path}: line 1 ({header.strip()!r}) must name the columns t, x, y and on "
                f"(or p); missing {missing}"
            )
        extra = [c for c in names if c not in ("t", "x", "y", polarity)]
        if extra:  # one rule for every text format: a column we do not read is an error
            raise DatasetFormatError(
                f"{self.path}: line 1 names the column(s) {extra} besides t, x, y and "
                f"{polarity}; an event CSV has exactly those four"
            )
        line = 2
        reader = pd.read_csv(
            self.path, chunksize=1 << 20, dtype=str, skipinitialspace=True, index_col=False,
        )  # fmt: skip
        for frame in _strict_frames(reader, self.path, names):
            frame.columns = [c.strip().lower() for c in frame.columns]
            out: dict[str, np.ndarray] = {}
            for name in ("t", "x", "y", polarity):
                values = pd.to_numeric(frame[name], errors="coerce")
                bad = values.isna()
                if name != polarity:  # time and coordinates: non-negative
                    bad |= values < 0
                if bool(bad.any()):
                    i = int(np.flatnonzero(bad.to_numpy())[0])
                    raise DatasetFormatError(
                        f"{self.path}: line {line + i}: field {name} = {frame[name].iloc[i]!r} "
                        "is not a number" + ("" if name == polarity else " >= 0")
                    )
                out[name] = values.to_numpy()
            out["on"] = out.pop(polarity) > 0
            line += len(frame)
            yield out

    def read_events(self, t_start_us: int | None = None, t_end_us: int | None = None) -> EventChunk:
        """The events with ``t_start_us <= t < t_end_us`` as one chunk (only those are kept)."""
        return concatenate_events(list(self.iter_events(t_start_us, t_end_us)))

    def read_spans(self, spans_us: list[tuple[int, int]]) -> EventChunk:
        """The events inside the closed time spans ``[(start, end), ...]`` (sorted, disjoint),
        in one streaming pass that stops after the last span; only those events are kept."""
        spans = sorted((int(a), int(b)) for a, b in spans_us)
        if not spans:
            return EventChunk.empty()
        return read_spans_of(self.iter_events(spans[0][0], spans[-1][1] + 1), spans)

    def scan(self) -> CameraScan:
        """Event count and first/last time, from one streaming pass (cached)."""
        if self._scan is None:
            self._scan = scan_chunks(self.iter_events(), self.path)
        return self._scan

    def __repr__(self) -> str:
        h, w = self.sensor_hw
        return f"CameraFile({str(self.path)!r}, kind={self.kind!r}, sensor_hw=({h}, {w}))"


_EVT_VERSIONS = {
    "2.0": "evt2",
    "2": "evt2",
    "2.1": "evt2.1",
    "21": "evt2.1",
    "3.0": "evt3",
    "3": "evt3",
}


def _evt_version(fields: dict[str, str]) -> str | None:
    """faery's EVT version name from a RAW header (``evt2``, ``evt2.1``, ``evt3``), or None."""
    text = fields.get("evt") or fields.get("format", "").split(";")[0].upper().replace("EVT", "")
    return _EVT_VERSIONS.get(text.strip().lower())


def _strict_frames(reader: Any, path: Path, names: list[str]) -> Iterator[Any]:
    """pandas' chunks, where a row with more fields than the header is an error (pandas drops
    the extra fields with a warning, or reads a first one as an index)."""
    import warnings

    import pandas as pd

    it = iter(reader)
    while True:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", pd.errors.ParserWarning)
                frame = next(it)
        except StopIteration:
            return
        except (pd.errors.ParserError, pd.errors.ParserWarning) as err:
            detail = (
                str(err).strip().splitlines()[0].replace("Error tokenizing data. C error: ", "")
            )
            raise DatasetFormatError(
                f"{path}: every row must hold the header's {len(names)} fields "
                f"({', '.join(names)}): {detail}"
            ) from None
        yield frame


def _is_event_stream_dvs(path: Path) -> bool:
    """Whether ``path`` is an Event Stream 2.x file of DVS events (decoded here in pieces)."""
    with path.open("rb") as f:
        head = f.read(16)
    return len(head) == 16 and head[:12] == b"Event Stream" and head[12] == 2 and head[15] == 1
