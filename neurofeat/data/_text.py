"""Line-oriented parsing helpers for the whitespace-separated text formats (ECD, EDS ground truth).

Errors are :class:`~neurofeat.data.events.DatasetFormatError` naming the file and the 1-based line.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd

from .events import DatasetFormatError, EventChunk

__all__ = ["read_numeric_table", "read_stamped_strings", "iter_events_txt"]


def _data_lines(path: Path) -> Iterator[tuple[int, str]]:
    """``(line_number, stripped_text)`` of non-blank, non-comment lines."""
    try:
        handle = open(path, encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: file not found") from None
    with handle:
        for number, line in enumerate(handle, start=1):
            text = line.strip()
            if text and not text.startswith("#"):
                yield number, text


def read_numeric_table(
    path: Path, columns: tuple[str, ...], min_columns: int | None = None
) -> np.ndarray:
    """Read a small whitespace-separated numeric table into ``[N, len(columns)]`` float64.

    ``min_columns`` allows trailing optional columns (missing ones are NaN). Comment lines
    (``#``) and blank lines are skipped.
    """
    path = Path(path)
    need = len(columns) if min_columns is None else min_columns
    rows = []
    for number, text in _data_lines(path):
        fields = text.replace(",", " ").split()
        if not need <= len(fields) <= len(columns):
            expected = f"{need}" if need == len(columns) else f"{need} to {len(columns)}"
            raise DatasetFormatError(
                f"{path}, line {number}: expected {expected} columns "
                f"({' '.join(columns)}), got {len(fields)}: {text[:80]!r}"
            )
        row = [np.nan] * len(columns)
        for k, value in enumerate(fields):
            try:
                row[k] = float(value)
            except ValueError:
                raise DatasetFormatError(
                    f"{path}, line {number}: column {k + 1} ({columns[k]}) is not a number: "
                    f"{value!r}"
                ) from None
            if not np.isfinite(row[k]):
                raise DatasetFormatError(
                    f"{path}, line {number}: column {k + 1} ({columns[k]}) is not finite: {value!r}"
                )
        rows.append(row)
    return np.asarray(rows, dtype=np.float64).reshape(len(rows), len(columns))


def read_stamped_strings(path: Path) -> tuple[np.ndarray, list[str], list[int]]:
    """Read ``t value`` lines (``images.txt``).

    Returns ``(t_seconds [N] float64, values, line_numbers)``.
    """
    path = Path(path)
    stamps, values, numbers = [], [], []
    for number, text in _data_lines(path):
        fields = text.split(maxsplit=1)
        if len(fields) != 2:
            raise DatasetFormatError(
                f"{path}, line {number}: expected 2 columns (t path), "
                f"got {len(fields)}: {text[:80]!r}"
            )
        try:
            stamp = float(fields[0])
        except ValueError:
            raise DatasetFormatError(
                f"{path}, line {number}: column 1 (t) is not a number: {fields[0]!r}"
            ) from None
        stamps.append(stamp)
        values.append(fields[1].strip())
        numbers.append(number)
    return np.asarray(stamps, dtype=np.float64), values, numbers


def seconds_to_us(t_seconds: np.ndarray) -> np.ndarray:
    """Round float seconds to int64 microseconds."""
    return np.rint(np.asarray(t_seconds, dtype=np.float64) * 1e6).astype(np.int64)


def _line_of_event(path: Path, event_index: int) -> tuple[int, str]:
    """Physical line number and text of the ``event_index``-th (0-based) data line."""
    for k, (number, text) in enumerate(_data_lines(path)):
        if k == event_index:
            return number, text
    return -1, ""


def _first_malformed_line(path: Path, columns: tuple[str, ...]) -> str:
    """Describe the first line that does not hold exactly ``len(columns)`` numbers."""
    for number, text in _data_lines(path):
        fields = text.split()
        if len(fields) != len(columns):
            return (
                f"{path}, line {number}: expected {len(columns)} columns ({' '.join(columns)}), "
                f"got {len(fields)}: {text[:80]!r}"
            )
        for k, value in enumerate(fields):
            try:
                float(value)
            except ValueError:
                return (
                    f"{path}, line {number}: column {k + 1} ({columns[k]}) is not a number: "
                    f"{value!r}"
                )
    return f"{path}: malformed content (could not locate the line)"


EVENT_COLUMNS = ("t", "x", "y", "p")

MAX_T_SECONDS = 9e12
"""The latest timestamp an ``events.txt`` may hold: int64 microseconds end at 9.22e12 s."""


def iter_events_txt(path: Path, chunk_events: int, width: int, height: int) -> Iterator[EventChunk]:
    """Stream ``t x y p`` lines (t in seconds) as canonical :class:`EventChunk` of at most
    ``chunk_events`` events, validating every value (see ``ECDSequence.iter_events``)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: events file not found")
    handle = _LineGuard(path)
    reader = pd.read_csv(
        handle,
        sep=r"\s+",
        header=None,
        names=list(EVENT_COLUMNS),
        dtype=np.float64,
        chunksize=chunk_events,
        comment="#",
        engine="c",
    )
    seen = 0
    t_prev = None
    encoding: str | None = None
    with handle, reader:
        while True:
            try:
                frame = next(reader)
            except StopIteration:
                return
            except DatasetFormatError:
                raise
            except (ValueError, pd.errors.ParserError):
                raise DatasetFormatError(_first_malformed_line(path, EVENT_COLUMNS)) from None
            if not isinstance(frame.index, pd.RangeIndex):  # extra columns became the index
                raise DatasetFormatError(_first_malformed_line(path, EVENT_COLUMNS))
            values = frame.to_numpy(dtype=np.float64, copy=False)
            if len(values) == 0:  # an empty file or a chunk of comment lines only
                continue
            bad = ~np.isfinite(values).all(axis=1)
            if bad.any():  # a missing column (NaN) or a nan / inf in the text: name the line
                number, text = _line_of_event(path, seen + int(np.argmax(bad)))
                if len(text.split()) != len(EVENT_COLUMNS):
                    raise DatasetFormatError(_first_malformed_line(path, EVENT_COLUMNS))
                raise DatasetFormatError(
                    f"{path}, line {number}: every value must be a finite number (t x y p): "
                    f"{text[:80]!r}"
                )
            x, y, p = values[:, 1], values[:, 2], values[:, 3]
            checks = (
                (values[:, 0] < 0, "t must be >= 0 (seconds from the recording's start)"),
                (
                    values[:, 0] > MAX_T_SECONDS,
                    f"t must be at most {MAX_T_SECONDS:.0e} s (microseconds must fit in int64)",
                ),
                (
                    (x != np.floor(x)) | (x < 0) | (x >= width),
                    f"x must be an integer in [0, {width})",
                ),
                (
                    (y != np.floor(y)) | (y < 0) | (y >= height),
                    f"y must be an integer in [0, {height})",
                ),
                (~np.isin(p, (-1.0, 0.0, 1.0)), "p must be 0 or 1 (or -1 for OFF)"),
            )
            for mask, expectation in checks:
                if mask.any():
                    number, text = _line_of_event(path, seen + int(np.argmax(mask)))
                    raise DatasetFormatError(f"{path}, line {number}: {expectation}: {text[:80]!r}")
            t = seconds_to_us(values[:, 0])
            # One polarity encoding per file: {0, 1} or {-1, 1}, never both.
            zero, minus = np.flatnonzero(p == 0), np.flatnonzero(p == -1)
            if encoding is None and len(zero) and len(minus):
                encoding = "0/1" if zero[0] < minus[0] else "-1/1"
            elif encoding is None and (len(zero) or len(minus)):
                encoding = "0/1" if len(zero) else "-1/1"
            clash = minus if encoding == "0/1" else zero
            if len(clash):
                number, text = _line_of_event(path, seen + int(clash[0]))
                raise DatasetFormatError(
                    f"{path}, line {number}: p mixes encodings: the file uses {encoding} for "
                    f"OFF/ON earlier, this line {'-1' if encoding == '0/1' else '0'}: {text[:80]!r}"
                )
            decreasing = np.diff(t, prepend=t[0] if t_prev is None else t_prev) < 0
            if decreasing.any():
                number, text = _line_of_event(path, seen + int(np.argmax(decreasing)))
                raise DatasetFormatError(
                    f"{path}, line {number}: timestamps must be non-decreasing: {text[:80]!r}"
                )
            t_prev = int(t[-1])
            seen += len(t)
            yield EventChunk.from_arrays(t, x, y, p)


#: Longest line an ``events.txt`` may hold: four numbers take well under 100 characters.
MAX_LINE_BYTES = 1 << 12


class _LineGuard:
    """The file as pandas reads it, refusing a NUL byte or a line longer than
    :data:`MAX_LINE_BYTES` as soon as it is read: pandas' tokenizer holds a whole line, so a
    1 GB file without a newline (a sparse or binary file) took 10 GB before its error."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._f = path.open("rb")
        self._offset = 0  # bytes read so far
        self._run = 0  # bytes since the last newline

    def read(self, size: int = -1) -> bytes:
        data = self._f.read(size if size is not None and size > 0 else 1 << 20)
        nul = data.find(b"\0")
        if nul >= 0:
            raise DatasetFormatError(
                f"{self.path}: byte offset {self._offset + nul} holds a NUL byte; events.txt is "
                "text (a sparse, binary or partly written file?)"
            )
        ends = np.flatnonzero(np.frombuffer(data, dtype=np.uint8) == 10)
        if len(ends):
            longest = max(self._run + int(ends[0]), int(np.diff(ends).max(initial=1)) - 1)
            self._run = len(data) - int(ends[-1]) - 1
        else:
            longest = self._run = self._run + len(data)
        if longest > MAX_LINE_BYTES:
            raise DatasetFormatError(
                f"{self.path}: a line near byte offset {self._offset} is longer than "
                f"{MAX_LINE_BYTES} bytes; events.txt holds one event (t x y p) per line"
            )
        self._offset += len(data)
        return data

    def __iter__(self) -> _LineGuard:  # pandas takes an object with read() and __iter__
        return self

    def __next__(self) -> bytes:
        line = self._f.readline()
        if not line:
            raise StopIteration
        return line

    def __enter__(self) -> _LineGuard:
        return self

    def __exit__(self, *exc: object) -> None:
        self._f.close()
