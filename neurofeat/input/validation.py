"""Event streams: validation of ``(t, x, y, p)`` arrays.

An event camera reports *events* ``(t, x, y, p)``: a timestamp, a pixel column ``x``, a pixel row
``y`` and a polarity ``p`` (brightness went up or down). This module checks such arrays once, with
errors that name the offending field, index and value, so that everything downstream (``mcts``,
the command line) can trust them. The container for events read from files is
:class:`neurofeat.data.EventChunk` (int64 µs); this module validates whatever arrays it is given.

Conventions
-----------
- Coordinates: ``x`` is the column in ``[0, width)``, ``y`` the row in ``[0, height)``.
- Timestamps are kept at full precision, in a unit that the caller states explicitly with
  ``time_unit`` -- never guessed:

  * ``time_unit="us"``: integer microseconds (any integer dtype; stored as ``int64``), as in EDS,
    TUM-VIE and DSEC HDF5 files.
  * ``time_unit="s"``: ``float64`` seconds, as in ECD ``events.txt``. ``float32`` is refused: its
    spacing is 0.12 ms at t = 1000 s and 1 ms at 10^4 s, coarser than the 1 ms MCTS window.

  Integers with ``"s"`` and floats with ``"us"`` are refused too: that mix-up is the usual way a
  microsecond stream is read as seconds (or the reverse), and it would silently saturate or empty
  every time surface.
- Polarity is either ``{0, 1}`` or ``{-1, 1}``; which set is detected from the values (a stream of
  only ``1`` is valid in both). ``0``/``-1`` mean negative (brightness decreased), ``1`` positive.
  Mixing the sets (e.g. ``{-1, 0, 1}``) is refused.
- Timestamps must not decrease. Pass ``sort=True`` to accept an unsorted stream (see each function
  for what it does with it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

__all__ = [
    "TimeUnit",
    "PolarityConvention",
    "TIME_UNITS",
    "ValidatedEvents",
    "validate_events",
    "detect_polarity_convention",
]

TimeUnit = Literal["us", "s"]
"""Unit of event timestamps: ``"us"`` integer microseconds or ``"s"`` float64 seconds."""

PolarityConvention = Literal["01", "pm1"]
"""Polarity value set: ``"01"`` for ``{0, 1}``, ``"pm1"`` for ``{-1, 1}``."""

TIME_UNITS: tuple[str, ...] = ("us", "s")


def check_time_unit(time_unit: Any) -> TimeUnit:
    """Return ``time_unit`` if it is ``"us"`` or ``"s"``, else raise ``ValueError``."""
    if time_unit not in TIME_UNITS:
        raise ValueError(
            f"time_unit={time_unit!r} is not supported: pass time_unit='us' for integer "
            "microseconds or time_unit='s' for float64 seconds"
        )
    return time_unit


def check_sensor_size(height: Any, width: Any) -> tuple[int, int]:
    """Return ``(height, width)`` as ints after checking that both are positive integers."""
    out = []
    for name, value in (("height", height), ("width", width)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise TypeError(f"{name} must be a positive int (pixels), got {value!r}")
        if value <= 0:
            raise ValueError(f"{name} must be a positive number of pixels, got {value}")
        out.append(int(value))
    return out[0], out[1]


def _as_1d(name: str, values: Any) -> np.ndarray:
    if isinstance(values, (str, bytes)) or values is None:
        raise TypeError(f"{name} must be a 1-D numeric array, got {type(values).__name__}")
    array = np.asarray(values)
    if array.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array, got shape {array.shape}")
    if array.dtype.kind not in "biuf":
        raise TypeError(f"{name} must be numeric, got dtype {array.dtype}")
    return array


def _first_index(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def _check_timestamps(t: np.ndarray, time_unit: TimeUnit) -> np.ndarray:
    """Return timestamps as int64 microseconds or float64 seconds; refuse unit/dtype mix-ups."""
    if time_unit == "us":
        if t.dtype.kind not in "iu":
            raise TypeError(
                f"t has dtype {t.dtype} but time_unit='us' expects integer microseconds; if these "
                "are seconds pass time_unit='s', if they are microseconds stored as floats convert "
                "them first with np.rint(t).astype(np.int64)"
            )
        if t.dtype == np.uint64 and t.size and t.max() > np.iinfo(np.int64).max:
            i = int(np.argmax(t))
            raise ValueError(f"t[{i}] = {t[i]} us does not fit in int64 microseconds")
        t = t.astype(np.int64, copy=False)
        if t.size and t.min() == np.iinfo(np.int64).min:
            i = int(np.argmin(t))
            raise ValueError(f"t[{i}] = {t[i]} us is the int64 minimum, reserved for 'never hit'")
        return t
    if t.dtype.kind != "f":
        raise TypeError(
            f"t has dtype {t.dtype} but time_unit='s' expects float64 seconds; if these are "
            "integer microseconds pass time_unit='us'"
        )
    if t.dtype != np.float64:
        raise TypeError(
            f"t has dtype {t.dtype}: time_unit='s' needs float64 seconds, because {t.dtype} "
            "seconds lose sub-millisecond resolution on long recordings; read the timestamps as "
            "float64 (or as integer microseconds with time_unit='us')"
        )
    finite = np.isfinite(t)
    if not finite.all():
        i = _first_index(~finite)
        raise ValueError(f"t[{i}] = {t[i]} is not a finite timestamp (NaN or inf)")
    return t


def _check_coordinate(name: str, values: np.ndarray, size: int, size_name: str) -> np.ndarray:
    if values.dtype.kind == "b":
        raise TypeError(f"{name} must hold integer pixel coordinates, got dtype bool")
    if values.dtype.kind == "f":
        finite = np.isfinite(values)
        if not finite.all():
            i = _first_index(~finite)
            raise ValueError(f"{name}[{i}] = {values[i]} is not a finite pixel coordinate")
        fractional = values != np.floor(values)
        if fractional.any():
            i = _first_index(fractional)
            raise ValueError(f"{name}[{i}] = {values[i]} is not an integer pixel coordinate")
    if values.size:
        low, high = values.min(), values.max()
        if low < 0 or high >= size:
            bad = (values < 0) | (values >= size)
            i = _first_index(bad)
            raise ValueError(
                f"{name}[{i}] = {values[i]} is outside the sensor: expected 0 <= {name} < {size} "
                f"({size_name}={size}); {int(bad.sum())} of {values.size} events are outside"
            )
    if values.dtype.kind == "f" or values.dtype == np.uint64:
        # Pixel indices stay integer (and uint64 + int64 would promote to float64 in NumPy).
        values = values.astype(np.int64)
    return values


def detect_polarity_convention(p: Any) -> PolarityConvention | None:
    """Detect whether polarities use ``{0, 1}`` or ``{-1, 1}``; refuse anything else.

    Args:
        p: polarities, shape ``[N]``, any numeric or bool dtype.

    Returns:
        ``"01"`` or ``"pm1"``; ``None`` when the values cannot tell (empty, or only ``1``), in
        which case both conventions give the same result (``1`` is positive in both).

    Raises:
        ValueError: a value outside both sets, or values from both sets (``0`` and ``-1``).
    """
    p = _as_1d("p", p)
    if p.size == 0:
        return None
    if p.dtype.kind == "b":
        return None if p.all() else "01"
    if p.dtype.kind == "f":
        nan = np.isnan(p)
        if nan.any():
            _refuse_values_outside(p, ~nan)
    low, high = p.min(), p.max()
    if low == 1 and high == 1:
        return None
    if low == 0 and high <= 1:
        # For integer dtypes min/max already prove every value is 0 or 1; floats may hold 0.5.
        if p.dtype.kind == "f":
            _refuse_values_outside(p, (p == 0) | (p == 1))
        return "01"
    if low == -1 and high <= 1:
        valid = (p == -1) | (p == 1)
        if not valid.all():
            zero = p == 0
            if zero.any():
                raise ValueError(
                    f"p mixes the polarity conventions {{0, 1}} and {{-1, 1}}: "
                    f"p[{_first_index(zero)}] = 0 and p[{_first_index(p == -1)}] = -1; "
                    "use one of the two sets"
                )
            _refuse_values_outside(p, valid)
        return "pm1"
    _refuse_values_outside(p, (p == -1) | (p == 0) | (p == 1))
    raise AssertionError("unreachable: min/max outside both polarity sets")


def _refuse_values_outside(p: np.ndarray, valid: np.ndarray) -> None:
    if not valid.all():
        i = _first_index(~valid)
        raise ValueError(
            f"p[{i}] = {p[i]} is not a valid polarity: expected values in {{0, 1}} or {{-1, 1}}"
        )


@dataclass(frozen=True, eq=False)
class ValidatedEvents:
    """Event arrays after :func:`validate_events`.

    Attributes:
        t: timestamps ``[N]``, ``int64`` microseconds or ``float64`` seconds (see ``time_unit``).
        x: columns ``[N]``, integer dtype, ``0 <= x < width``.
        y: rows ``[N]``, integer dtype, ``0 <= y < height``.
        positive: ``[N]`` bool, True for positive polarity (``p == 1``).
        polarity_convention: ``"01"``, ``"pm1"``, or None when the values could not tell.
        time_unit: ``"us"`` or ``"s"``.
        is_sorted: whether ``t`` is non-decreasing (always True unless ``sort=True`` was passed).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    positive: np.ndarray
    polarity_convention: PolarityConvention | None
    time_unit: TimeUnit
    is_sorted: bool


def validate_events(
    t: Any,
    x: Any,
    y: Any,
    p: Any,
    *,
    height: int,
    width: int,
    time_unit: TimeUnit,
    sort: bool = False,
    allow_empty: bool = False,
) -> ValidatedEvents:
    """Check an event stream and return it in canonical dtypes.

    Args:
        t: timestamps ``[N]`` in ``time_unit`` (integer microseconds or float64 seconds).
        x: pixel columns ``[N]`` (integers, or floats holding integers).
        y: pixel rows ``[N]``.
        p: polarities ``[N]`` in ``{0, 1}`` or ``{-1, 1}``.
        height: sensor rows (pixels).
        width: sensor columns (pixels).
        time_unit: ``"us"`` or ``"s"``; required, never guessed.
        sort: if False (default) decreasing timestamps are an error; if True they are accepted and
            ``is_sorted`` in the result says whether ``t`` is in order (nothing is reordered here).
        allow_empty: accept ``N = 0`` (streaming chunks may be empty; a whole stream may not).

    Raises:
        ValueError: empty stream, mismatched lengths, coordinates outside the sensor, invalid
            polarity, NaN/inf timestamps, timestamps going backwards.
        TypeError: non-numeric arrays or a dtype that does not fit ``time_unit``.
    """
    time_unit = check_time_unit(time_unit)
    height, width = check_sensor_size(height, width)
    arrays = {name: _as_1d(name, v) for name, v in (("t", t), ("x", x), ("y", y), ("p", p))}
    lengths = {name: a.shape[0] for name, a in arrays.items()}
    if len(set(lengths.values())) != 1:
        described = ", ".join(f"len({name})={n}" for name, n in lengths.items())
        raise ValueError(f"t, x, y and p must have the same length, got {described}")
    n = lengths["t"]
    if n == 0 and not allow_empty:
        raise ValueError("empty event stream: t, x, y and p hold no events; pass at least one")
    t_checked = _check_timestamps(arrays["t"], time_unit)
    x_checked = _check_coordinate("x", arrays["x"], width, "width")
    y_checked = _check_coordinate("y", arrays["y"], height, "height")
    convention = detect_polarity_convention(arrays["p"])
    positive = arrays["p"] > 0
    is_sorted = True
    if n > 1:
        backwards = t_checked[1:] < t_checked[:-1]
        if backwards.any():
            if not sort:
                i = _first_index(backwards) + 1
                raise ValueError(
                    f"timestamps go backwards: t[{i}] = {t_checked[i]} < t[{i - 1}] = "
                    f"{t_checked[i - 1]} ({time_unit}); sort the events by time or pass sort=True"
                )
            is_sorted = False
    return ValidatedEvents(
        t=t_checked,
        x=x_checked,
        y=y_checked,
        positive=positive,
        polarity_convention=convention,
        time_unit=time_unit,
        is_sorted=is_sorted,
    )
