"""One entry point for event recordings on disk, and the MCTS surfaces the networks take.

:func:`load_recording` reads, by what the path is:

* ``*.npz``: neurofeat's own recording file (arrays ``t`` [µs], ``x``, ``y``, ``p`` and scalars
  ``height``, ``width``), the format of the shipped sample (:mod:`neurofeat.input.sample`);
* an ECD sequence folder, or its ``events.txt`` (``t x y p``, seconds; 180x240);
* an EDS sequence folder, or its ``events.h5`` (480x640);
* a DSEC or TUM-VIE event file (``*.h5``; their layouts are detected);
* a camera-native file: Prophesee ``.raw`` (EVT 2.0 / 2.1 / 3.0) and ``.dat``, ``.aedat4``,
  Event Stream ``.es``, CSV (:mod:`neurofeat.data.camera`, the ``camera`` extra).

Only the events in ``[t_start_us, t_end_us)`` are read, streaming, so a multi-GB file is never
loaded whole. Timestamps stay int64 microseconds.
"""

from __future__ import annotations

import zipfile
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from neurofeat.atomic import atomic_savez
from neurofeat.data import (
    DSEC_LAYOUT,
    TUMVIE_LAYOUT,
    DatasetFormatError,
    ECDSequence,
    EventChunk,
    H5EventFile,
)
from neurofeat.data.camera import (
    CAMERA_FORMATS,
    CameraFile,
    CameraScan,
    camera_format,
    scan_chunks,
)
from neurofeat.data.detect import detect_layout
from neurofeat.data.eds import detect_eds_layout
from neurofeat.input.crop import center_crop, check_size
from neurofeat.input.mcts import DEFAULT_WINDOWS_MS, MCTSAccumulator, window_surface
from neurofeat.input.memory import MemoryLimitError, check_memory
from neurofeat.input.sizes import parse_resolution
from neurofeat.input.validation import validate_events

__all__ = [
    "H5Windows",
    "NpzWindows",
    "Recording",
    "load_recording",
    "load_windows",
    "open_windows",
    "parse_resolution",
    "reference_times",
]

NPZ_FIELDS = ("t", "x", "y", "p", "height", "width")


@dataclass(frozen=True)
class Recording:
    """Events of one sensor, in canonical form (int64 µs, int32 x/y, int8 p in {0, 1}).

    Attributes:
        events: the time-sorted events.
        height, width: sensor size in pixels.
        source: where they came from (a path, or a description).
        spans_us: where ``events`` holds only parts of a longer file (:func:`load_windows`):
            the ``[start, end]`` spans it holds in full, and ``time_range_us`` the file's first
            and last event; None where ``events`` is the whole recording.
        time_range_us: see ``spans_us``.
    """

    events: EventChunk
    height: int
    width: int
    source: str
    spans_us: tuple[tuple[int, int], ...] | None = None
    time_range_us: tuple[int, int] | None = None
    surfaces_by_time: Any = None  # {t_us: MCTSAccumulator} of load_windows (events not kept)

    def __post_init__(self) -> None:
        if len(self.events) == 0 and self.surfaces_by_time is None:
            raise ValueError(f"{self.source}: the recording holds no events")

    @property
    def t_range_us(self) -> tuple[int, int]:
        """First and last event time, µs."""
        if self.time_range_us is not None:
            return self.time_range_us
        return int(self.events.t[0]), int(self.events.t[-1])

    def surface(
        self,
        t_ref_us: int,
        resolution: tuple[int, int] | None = None,
        windows_ms: tuple[float, ...] = DEFAULT_WINDOWS_MS,
    ) -> np.ndarray:
        """MCTS ``[10, h, w]`` float32 at ``t_ref_us``, centre-cropped to ``resolution``.

        Only events up to ``t_ref_us`` contribute; events older than the longest window have
        decayed to 0 and are skipped without changing the result.
        """
        t0, t1 = self.t_range_us
        if not t0 <= t_ref_us <= t1:
            raise ValueError(
                f"{self.source}: t_ref={t_ref_us} us is outside the recording [{t0}, {t1}] us"
            )
        if self.spans_us is not None:
            need = t_ref_us - int(max(windows_ms) * 1000)
            if not any(a <= max(need, t0) and t_ref_us <= b for a, b in self.spans_us):
                raise ValueError(
                    f"{self.source}: only the windows before {self._span_text()} were read, "
                    f"not the {max(windows_ms):g} ms before t_ref={t_ref_us} us"
                )
        if self.surfaces_by_time is not None:
            acc = self.surfaces_by_time.get(int(t_ref_us))
            if acc is None or tuple(acc.windows_ms) != tuple(windows_ms):
                raise ValueError(
                    f"{self.source}: only the surfaces at {self._span_text()} were made while "
                    f"the file was read, not one at t_ref={t_ref_us} us"
                )
            surf = acc.surface(int(t_ref_us))
        else:
            surf = window_surface(self.events, t_ref_us, self.height, self.width, windows_ms)
        if resolution is None or tuple(resolution) == (self.height, self.width):
            return surf
        self._check_fits(resolution)
        return center_crop(surf, tuple(resolution))

    def _span_text(self) -> str:
        if self.surfaces_by_time is not None:
            return ", ".join(f"t={t}" for t in sorted(self.surfaces_by_time))
        return ", ".join(f"t={b}" for _, b in self.spans_us or ())

    def _check_fits(self, resolution: tuple[int, int]) -> None:
        h, w = resolution
        if h > self.height or w > self.width:
            raise ValueError(
                f"resolution {h}x{w} is larger than the recording's sensor "
                f"{self.height}x{self.width} ({self.source}); choose a resolution of at most "
                f"{self.height}x{self.width} (multiples of 40)"
            )

    def reference_times(self, count: int) -> list[int]:
        """``count`` reference times spread evenly up to the last event, from 100 ms (the
        longest MCTS window) after the first event; a recording shorter than that starts
        halfway through, so that the times still differ (they coincide only where every event
        has one timestamp)."""
        return reference_times(*self.t_range_us, count)

    def calibration_times(self, count: int) -> list[int]:
        """The times of :meth:`calibration_surfaces`: ``count`` reference times before the last
        event (equal to it only where the recording spans one timestamp)."""
        return self.reference_times(count + 1)[:-1]

    def surfaces(self, count: int, resolution: tuple[int, int] | None = None) -> torch.Tensor:
        """``[count, 10, h, w]`` float32 tensor of surfaces at :meth:`reference_times`."""
        return self.surfaces_at(self.reference_times(count), resolution)

    def calibration_surfaces(
        self, count: int, resolution: tuple[int, int] | None = None
    ) -> torch.Tensor:
        """``count`` surfaces spread over the recording but none at its last event, the time the
        commands profile and detect at, so that a report's input was not seen in calibration."""
        return self.surfaces_at(self.calibration_times(count), resolution)

    def surfaces_at(
        self, times_us: list[int], resolution: tuple[int, int] | None = None
    ) -> torch.Tensor:
        """``[len(times_us), 10, h, w]`` float32 tensor of the surfaces at ``times_us``."""
        if resolution is not None:
            check_size(*resolution, what="resolution")
            self._check_fits(resolution)
        return torch.from_numpy(np.stack([self.surface(t, resolution) for t in times_us]))


def reference_times(t_first_us: int, t_last_us: int, count: int) -> list[int]:
    """:meth:`Recording.reference_times` of a recording from ``t_first_us`` to ``t_last_us``."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    t0, t1 = t_first_us, t_last_us
    settle = int(max(DEFAULT_WINDOWS_MS) * 1000)
    start = t0 + settle if t1 - t0 > settle else t0 + (t1 - t0) // 2
    if count == 1:
        return [t1]
    return [int(round(v)) for v in np.linspace(start, t1, count)]


def load_windows(
    camera: Any, times_us: list[int], windows_ms: tuple[float, ...] = DEFAULT_WINDOWS_MS
) -> Recording:
    """The MCTS surfaces at ``times_us`` of a camera file or an ECD sequence, made while the
    file streams past once after its ``scan()``: each time's accumulator takes the events of
    the longest window before it, and no event is kept, so memory holds one chunk and one
    ``[2, H, W]`` timestamp store per time, whatever the file's length or density (a 1 GB file
    of events at one timestamp took 9 GB when the windows' events were held). Surfaces at
    other times are refused; each equals ``mcts`` of the whole stream at its time."""
    scan = camera.scan()
    h, w = camera.sensor_hw
    reach = int(max(windows_ms) * 1000)
    times = sorted({int(t) for t in times_us})
    check_memory(16 * h * w * len(times) + 40 * h * w,  # timestamp stores, then one surface
                 f"{len(times)} surfaces of a {h}x{w} sensor")  # fmt: skip
    accs = {t: MCTSAccumulator(height=h, width=w, time_unit="us", windows_ms=windows_ms)
            for t in times}  # fmt: skip
    start = max(times[0] - reach, scan.t_first_us)
    spans: list[list[int]] = []
    for t in times:
        lo = max(t - reach, scan.t_first_us)
        if spans and lo <= spans[-1][1] + 1:
            spans[-1][1] = max(spans[-1][1], t)
        else:
            spans.append([lo, t])
    chunks = (
        camera.iter_events(start, times[-1] + 1)
        if isinstance(camera, (CameraFile, H5Windows, NpzWindows))
        else camera.iter_events()  # an ECD events.txt: from its start
    )
    for chunk in chunks:
        if not len(chunk):
            continue
        for t in times:
            lo, hi = np.searchsorted(chunk.t, [t - reach, t + 1], side="left")
            if hi > lo:
                accs[t].update_events(chunk.slice(int(lo), int(hi)))
        if chunk.t[-1] > times[-1]:
            break
    return Recording(
        EventChunk.empty(),
        h,
        w,
        str(camera.path),
        spans_us=tuple((a, b) for a, b in spans),
        time_range_us=(scan.t_first_us, scan.t_last_us),
        surfaces_by_time=accs,
    )


def _read_npz(path: Path) -> Recording:
    if not zipfile.is_zipfile(path):
        raise DatasetFormatError(
            f"{path}: not a .npz recording (not a zip archive: truncated, or another format)"
        )
    try:
        with np.load(path, allow_pickle=False) as data:
            _check_fields(path, data.files)
            _check_claimed_size(path, data)
            arrays = {k: data[k] for k in NPZ_FIELDS}
    except (DatasetFormatError, MemoryLimitError):
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as err:
        reason = (
            "it holds pickled objects, which are never loaded"
            if "pickled" in str(err)
            else f"{type(err).__name__}: {str(err).splitlines()[0][:120] if str(err) else ''}"
        )
        raise DatasetFormatError(
            f"{path}: not a readable .npz recording ({reason}); the file may be truncated"
        ) from err
    height, width = (_positive_scalar(path, arrays[k], k) for k in ("height", "width"))
    chunk = _npz_events(path, arrays["t"], arrays["x"], arrays["y"], arrays["p"], height, width)
    return Recording(chunk, height, width, str(path))


def _npz_events(path: Path, t: Any, x: Any, y: Any, p: Any, height: int, width: int,
                first: bool = True) -> EventChunk:  # fmt: skip
    """The checks every event input gets (dtype, lengths, sensor bounds, polarity, time order),
    on the arrays of a ``.npz`` recording (or a chunk of them; ``first``: the file's first)."""
    try:
        events = validate_events(t, x, y, p, height=height, width=width, time_unit="us")
    except (TypeError, ValueError) as err:
        raise DatasetFormatError(f"{path}: {err}") from None
    if events.polarity_convention == "pm1":
        raise DatasetFormatError(f"{path}: field 'p' must hold only 0 and 1")
    t64 = events.t
    if first and len(t64) and int(t64[0]) < 0:  # one rule for every format (README)
        raise DatasetFormatError(
            f"{path}: field 't'[0] = {int(t64[0])} us is negative; timestamps are microseconds >= 0"
        )
    return EventChunk.from_arrays(t64, x, y, p)


def _check_fields(path: Path, files: list[str]) -> None:
    missing = [k for k in NPZ_FIELDS if k not in files]
    if missing:
        raise DatasetFormatError(
            f"{path}: missing field(s) {', '.join(missing)}; a neurofeat recording holds "
            f"{', '.join(NPZ_FIELDS)}"
        )


def _check_claimed_size(path: Path, data: Any) -> None:
    """Refuse a file whose array headers claim more than memory holds, before reading them:
    a 1.5 KB compressed file may claim 4e9 values. Validation holds about three copies."""
    claimed, count = 0, 0
    for name in ("t", "x", "y", "p"):
        with data.zip.open(f"{name}.npy") as f:
            version = np.lib.format.read_magic(f)
            read = (
                np.lib.format.read_array_header_1_0
                if version == (1, 0)
                else np.lib.format.read_array_header_2_0
            )
            shape, _, dtype = read(f)
        n = int(np.prod(shape, dtype=np.float64))
        count = max(count, n)
        claimed += n * max(dtype.itemsize, 8)
    check_memory(3 * claimed, f"{path}: its header claims {count:,} events, which")


def _positive_scalar(path: Path, value: np.ndarray, name: str) -> int:
    if value.ndim != 0 or not np.issubdtype(value.dtype, np.integer) or int(value) <= 0:
        raise DatasetFormatError(
            f"{path}: field {name!r} must be a positive integer scalar, got {value!r}"
        )
    return int(value)


def write_npz_recording(path: str | Path, events: EventChunk, height: int, width: int) -> Path:
    """Write ``events`` as a neurofeat ``.npz`` recording, atomically (compressed)."""
    return atomic_savez(
        path,
        t=events.t,
        x=events.x.astype(np.uint16),
        y=events.y.astype(np.uint16),
        p=events.p.astype(np.uint8),
        height=np.int64(height),
        width=np.int64(width),
    )


def _read_h5(
    path: Path,
    t_start_us: int | None,
    t_end_us: int | None,
    sensor_hw: tuple[int, int] | None,
    eds: bool = False,
    windows: bool = False,
) -> Recording:
    """An HDF5 event file: DSEC (has ``t_offset``), EDS (``t x y p`` at the root, or any layout
    inside an EDS folder) or TUM-VIE (``events/...`` without ``t_offset``); with ``windows``,
    the file opened for :func:`load_windows` (:class:`H5Windows`) instead of read whole."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            is_dsec = "t_offset" in f
            at_root = all(k in f for k in ("t", "x", "y", "p"))
    except OSError as err:
        raise DatasetFormatError(f"{path}: not a readable HDF5 file ({err})") from None
    if is_dsec:
        layout, default_size = DSEC_LAYOUT, (480, 640)
    elif eds or at_root:
        layout, default_size = detect_eds_layout(path), (480, 640)
    else:
        layout, default_size = TUMVIE_LAYOUT, (720, 1280)
    height, width = default_size if sensor_hw is None else sensor_hw
    if windows:
        return H5Windows(H5EventFile(path, layout, width=width, height=height))  # type: ignore[return-value]
    with H5EventFile(path, layout, width=width, height=height) as f:
        lo, hi = f.t_range_us
        start = lo if t_start_us is None else t_start_us
        end = hi + 1 if t_end_us is None else t_end_us
        chunk = f.read_events(start, end)
    return Recording(chunk, height, width, str(path))


class H5Windows:
    """An HDF5 event file as :func:`load_windows` reads it: its time range from the first and
    last timestamp (after the one chunked order check), and the events of a time span in
    chunks of ``chunk_events`` by index, so memory holds one chunk whatever the file's size."""

    def __init__(self, events: H5EventFile) -> None:
        self.events = events
        self.path = events.path
        self.sensor_hw = (events.height, events.width)
        self._scan: CameraScan | None = None

    def scan(self) -> CameraScan:
        if self._scan is None:
            first, last = self.events.t_range_us
            self._scan = CameraScan(len(self.events), first, last)
        return self._scan

    def iter_events(self, t_start_us: int, t_end_us: int) -> Iterator[EventChunk]:
        lo, hi = self.events.index_at(t_start_us), self.events.index_at(t_end_us)
        step = self.events.chunk_events
        for start in range(lo, hi, step):
            yield self.events.read_slice(start, min(start + step, hi))


class NpzWindows:
    """A neurofeat ``.npz`` recording as :func:`load_windows` reads it: the four arrays are
    streamed from their zip members in lockstep, ``chunk_events`` at a time (each member is
    decompressed as it is read), so memory holds one chunk whatever the file's size."""

    chunk_events = 1 << 20

    def __init__(self, path: Path) -> None:
        self.path = path
        rec_size = _read_npz_size(path)
        self.sensor_hw = rec_size
        self._scan: CameraScan | None = None

    def _members(self) -> Iterator[tuple[np.ndarray, ...]]:
        with zipfile.ZipFile(self.path) as z:
            streams, dtypes = [], []
            try:
                for name in ("t", "x", "y", "p"):
                    f = z.open(f"{name}.npy")
                    version = np.lib.format.read_magic(f)
                    read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                            else np.lib.format.read_array_header_2_0)  # fmt: skip
                    shape, _, dtype = read(f)
                    claimed = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
                    if claimed > z.getinfo(f"{name}.npy").file_size:  # the data is not there
                        raise DatasetFormatError(
                            f"{self.path}: its header claims {int(np.prod(shape)):,} events in "
                            f"'{name}', but the member holds {z.getinfo(f'{name}.npy').file_size:,}"
                            " bytes (truncated or not written by a recorder)"
                        )
                    streams.append(f)
                    dtypes.append(dtype)
                while True:
                    parts = []
                    for f, dtype in zip(streams, dtypes, strict=True):
                        raw = f.read(self.chunk_events * dtype.itemsize)
                        parts.append(np.frombuffer(raw, dtype=dtype))
                    if not len(parts[0]):
                        return
                    if len({len(a) for a in parts}) != 1:
                        raise DatasetFormatError(f"{self.path}: fields t, x, y, p differ in length")
                    yield tuple(parts)
            finally:
                for f in streams:
                    f.close()

    def _chunks(self) -> Iterator[EventChunk]:
        h, w = self.sensor_hw
        last = None
        for t, x, y, p in self._members():
            chunk = _npz_events(self.path, t, x, y, p, h, w, first=last is None)
            if last is not None and len(chunk) and int(chunk.t[0]) < last:
                raise DatasetFormatError(
                    f"{self.path}: field 't' decreases; events must be time-sorted"
                )
            last = int(chunk.t[-1]) if len(chunk) else last
            yield chunk

    def scan(self) -> CameraScan:
        if self._scan is None:
            self._scan = scan_chunks(self._chunks(), self.path)
        return self._scan

    def iter_events(self, t_start_us: int, t_end_us: int) -> Iterator[EventChunk]:
        for chunk in self._chunks():
            yield chunk.between(t_start_us, t_end_us)
            if len(chunk) and chunk.t[-1] >= t_end_us:
                return


def _read_npz_size(path: Path) -> tuple[int, int]:
    """(height, width) of a ``.npz`` recording, reading only those two fields."""
    if not zipfile.is_zipfile(path):
        raise DatasetFormatError(
            f"{path}: not a .npz recording (not a zip archive: truncated, or another format)"
        )
    with np.load(path, allow_pickle=False) as data:
        _check_fields(path, data.files)
        return tuple(_positive_scalar(path, data[k], k) for k in ("height", "width"))  # type: ignore[return-value]


def open_windows(
    path: str | Path, sensor_hw: tuple[int, int] | None = None
) -> H5Windows | NpzWindows | None:
    """The recording of ``path`` opened for :func:`load_windows` (an HDF5 ``.h5`` / ``.hdf5``
    file or EDS folder, a ``.npz`` recording), or None for another kind of recording."""
    path = Path(path)
    if path.suffix.lower() == ".npz" and path.is_file():
        source = NpzWindows(path)
        if sensor_hw is not None and tuple(sensor_hw) != source.sensor_hw:
            h, w = source.sensor_hw
            raise DatasetFormatError(
                f"{path}: the file's sensor is {h}x{w} (HxW, its height and width fields); "
                f"the given sensor size {sensor_hw[0]}x{sensor_hw[1]} contradicts it"
            )
        return source
    if path.is_dir():
        if detect_layout(path, events_only=True) != "eds":
            return None
        return _read_h5(path / "events.h5", None, None, sensor_hw, eds=True, windows=True)  # type: ignore[return-value]
    if path.suffix.lower() in (".h5", ".hdf5") and path.is_file():
        return _read_h5(path, None, None, sensor_hw, windows=True)  # type: ignore[return-value]
    return None


def _size_kwargs(sensor_hw: tuple[int, int] | None) -> dict[str, int]:
    return {} if sensor_hw is None else {"height": sensor_hw[0], "width": sensor_hw[1]}


def load_recording(
    path: str | Path,
    *,
    t_start_us: int | None = None,
    t_end_us: int | None = None,
    sensor_hw: tuple[int, int] | None = None,
) -> Recording:
    """Read the events in ``[t_start_us, t_end_us)`` of a recording (see the module docstring).

    ``sensor_hw`` (height, width) overrides a dataset's sensor size (ECD 180x240, EDS and DSEC
    480x640, TUM-VIE 720x1280); ``.npz`` recordings store their own; camera files take it from
    their header and need it where they have none (CSV, a RAW file of an unknown sensor).

    Raises:
        FileNotFoundError: the path does not exist.
        DatasetFormatError: the file is not in any supported format (the message says which).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file or folder")
    if path.is_dir():
        layout = detect_layout(path, events_only=True)
        if layout == "ecd":
            seq = ECDSequence(path, **_size_kwargs(sensor_hw))
            chunk = seq.read_events(t_start_us, t_end_us)
            return Recording(chunk, seq.height, seq.width, str(path))
        if layout == "eds":
            return _read_h5(path / "events.h5", t_start_us, t_end_us, sensor_hw, eds=True)
        raise DatasetFormatError(
            f"{path}: a {'TUM-VIE' if layout == 'tumvie' else 'DSEC'} sequence folder; give its "
            "event file (.h5) instead"
        )
    suffix = path.suffix.lower()
    if suffix == ".npz":
        rec = _read_npz(path)
        if sensor_hw is not None and tuple(sensor_hw) != (rec.height, rec.width):
            raise DatasetFormatError(
                f"{path}: the file's sensor is {rec.height}x{rec.width} (HxW, its height and "
                f"width fields); the given sensor size {sensor_hw[0]}x{sensor_hw[1]} "
                "contradicts it"
            )
        if t_start_us is None and t_end_us is None:
            return rec
        lo = np.iinfo(np.int64).min if t_start_us is None else t_start_us
        hi = np.iinfo(np.int64).max if t_end_us is None else t_end_us
        return Recording(rec.events.between(lo, hi), rec.height, rec.width, rec.source)
    if suffix == ".txt":
        if path.name != "events.txt":
            raise DatasetFormatError(f"{path}: a text recording must be an ECD events.txt")
        seq = ECDSequence(path.parent, **_size_kwargs(sensor_hw))
        chunk = seq.read_events(t_start_us, t_end_us)
        return Recording(chunk, seq.height, seq.width, str(path))
    if suffix in (".h5", ".hdf5"):
        return _read_h5(path, t_start_us, t_end_us, sensor_hw)
    if camera_format(path) is not None:
        camera = CameraFile(path, sensor_hw=sensor_hw)
        chunk = camera.read_events(t_start_us, t_end_us)
        return Recording(chunk, *camera.sensor_hw, str(path))
    raise DatasetFormatError(
        f"{path}: unknown recording format {suffix!r}; expected .npz, an ECD events.txt or "
        "folder, an EDS events.h5 or folder, a DSEC / TUM-VIE .h5 file, or a camera file ("
        + ", ".join(CAMERA_FORMATS)
        + ")"
    )
