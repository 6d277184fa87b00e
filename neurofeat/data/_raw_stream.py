"""Chunked decoders of Prophesee EVT 2.0 RAW and DAT files, in bounded memory.

faery's decoders hold a whole RAW or DAT file in memory while they decode it (measured: peak
RSS grows by the file's size), so a 4 GB recording needs 4 GB before the first event. These
two formats are simple enough to decode here, one piece of the file at a time, as numpy
vector operations (memory: one piece and its decoded events, about 60 bytes per word of
:data:`PIECE_WORDS`). Both yield structured arrays of faery's ``EVENTS_DTYPE`` layout
(``t`` u8, ``x`` u2, ``y`` u2, ``on`` bool), equal to faery's own decode (tested on files faery
writes and on the shared real recordings).

- **EVT 2.0**: little-endian 32-bit words, the type in bits 31..28. ``CD_OFF`` (0x0) and
  ``CD_ON`` (0x1): timestamp LSBs in bits 27..22, x in 21..11, y in 10..0; ``EVT_TIME_HIGH``
  (0x8): timestamp bits 33..6 in bits 27..0; ``EXT_TRIGGER`` (0xA), ``OTHERS`` (0xE) and
  ``CONTINUED`` (0xF) carry no CD event. ``t = time_high << 6 | lsb``, ``time_high`` 0 before
  the first ``EVT_TIME_HIGH``.
- **DAT** (CD, event type 0x0C): after the header, one byte of event type and one of event
  size (8), then records of a 32-bit timestamp and a 32-bit word: x in bits 13..0, y in
  27..14, polarity in 31..28.
- **Event Stream 2.x DVS** (type byte 1): after the 20-byte header, *overflow* bytes (0xFF: the
  time advances by 127 us), *reset* bytes (0xFE, ignored while idle) and 5-byte events: time
  delta (7 bits) and polarity, x (16 bits), y (16 bits, counted from the bottom row: faery,
  and so this reader, turn it into ``height - 1 - y``); the time starts at 0. Decoded by a
  numba loop over each piece (a pure-Python loop where numba is missing), the bytes of an
  event cut by a piece boundary carried to the next piece.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from pathlib import Path

import numpy as np

__all__ = [
    "EVENTS_DTYPE",
    "PIECE_WORDS",
    "iter_dat",
    "iter_es_dvs",
    "iter_evt2",
    "iter_evt3",
    "jitted",
]

EVENTS_DTYPE = np.dtype([("t", "<u8"), ("x", "<u2"), ("y", "<u2"), ("on", "?")])
#: 32-bit words decoded at a time (4 MiB of file).
PIECE_WORDS = 1 << 20


def _pieces(path: Path, offset: int, itemsize: int, words: int) -> Iterator[np.ndarray]:
    with path.open("rb") as f:
        f.seek(offset)
        while piece := f.read(words * itemsize):
            whole = len(piece) - len(piece) % itemsize  # a cut tail is refused on open
            yield np.frombuffer(piece[:whole], dtype=f"<u{itemsize}")


def iter_evt2(path: Path, header_bytes: int) -> Iterator[np.ndarray]:
    """The CD events of an EVT 2.0 RAW file, a piece at a time (module docstring)."""
    high = np.uint64(0)
    for w in _pieces(path, header_bytes, 4, PIECE_WORDS):
        kind = w >> 28
        is_high = kind == 8
        if is_high.any():
            # the time-high word in force at each word: the last one at or before it
            last = np.where(is_high, np.arange(len(w)), -1)
            np.maximum.accumulate(last, out=last)
            values = (w & 0x0FFFFFFF).astype(np.uint64)
            highs = np.where(last >= 0, values[np.maximum(last, 0)], high)
            high = highs[-1]
        else:
            highs = np.full(len(w), high, dtype=np.uint64)
        cd = kind <= 1
        if not cd.any():
            continue
        words = w[cd]
        out = np.empty(len(words), dtype=EVENTS_DTYPE)
        out["t"] = (highs[cd] << np.uint64(6)) | ((words >> 22) & 0x3F).astype(np.uint64)
        out["x"] = (words >> 11) & 0x7FF
        out["y"] = words & 0x7FF
        out["on"] = kind[cd] == 1
        yield out


def iter_dat(path: Path, header_bytes: int) -> Iterator[np.ndarray]:
    """The CD events of a DAT file, a piece at a time (module docstring)."""
    for pairs in _pieces(path, header_bytes + 2, 8, PIECE_WORDS // 2):
        t = (pairs & 0xFFFFFFFF).astype(np.uint64)
        data = (pairs >> 32).astype(np.uint32)
        out = np.empty(len(pairs), dtype=EVENTS_DTYPE)
        out["t"] = t
        out["x"] = data & 0x3FFF
        out["y"] = (data >> 14) & 0x3FFF
        out["on"] = (data >> 28) & 0xF != 0
        yield out


def _es_dvs_py(buf, t, out_t, out_x, out_y, out_on):  # pragma: no cover - compiled by numba
    """Decode whole DVS events of ``buf`` from time ``t``: ``(events, bytes used, t)``."""
    n = 0
    i = 0
    size = buf.shape[0]
    while i < size:
        b = buf[i]
        if b == 0xFF:
            t += 127
            i += 1
        elif b == 0xFE:
            i += 1
        elif i + 5 <= size:
            t += b >> 1
            out_t[n] = t
            out_on[n] = (b & 1) == 1
            out_x[n] = buf[i + 1] | (np.uint16(buf[i + 2]) << 8)
            out_y[n] = buf[i + 3] | (np.uint16(buf[i + 4]) << 8)
            n += 1
            i += 5
        else:
            break  # an event cut by the piece: its bytes start the next piece
    return n, i, t


@functools.cache
def jitted(fn):
    """``fn`` compiled by numba (once per process, cached on disk), or ``fn`` itself where
    numba cannot be imported: the same loop in Python."""
    try:
        import numba

        return numba.njit(cache=True, nogil=True)(fn)
    except Exception:  # numba missing or cannot compile here
        return fn


def iter_es_dvs(path: Path) -> Iterator[np.ndarray]:
    """The events of an Event Stream DVS file, a piece at a time (module docstring)."""
    decode = jitted(_es_dvs_py)
    t = np.uint64(0)
    carry = b""
    with path.open("rb") as f:
        header = f.read(20)
        top = np.uint16(int.from_bytes(header[18:20], "little") - 1)
        while piece := f.read(PIECE_WORDS * 4):
            buf = np.frombuffer(carry + piece, dtype=np.uint8)
            cap = len(buf) // 5 + 1
            ts = np.empty(cap, np.uint64)
            xs, ys = np.empty(cap, np.uint16), np.empty(cap, np.uint16)
            ons = np.empty(cap, np.bool_)
            n, used, t = decode(buf, t, ts, xs, ys, ons)
            carry = bytes(buf[used:])
            out = np.empty(n, dtype=EVENTS_DTYPE)
            out["t"], out["x"], out["y"], out["on"] = ts[:n], xs[:n], top - ys[:n], ons[:n]
            yield out


def _evt3_py(w, state, out_t, out_x, out_y, out_on):  # pragma: no cover - compiled by numba
    """Decode the 16-bit words ``w`` with ``state`` = [y, base_x, polarity, time_high,
    time_low, wraps, latest t]: the number of events, ``state`` updated in place. The time is
    that of the time words so far, held at its latest where one goes back (a ``TIME_LOW`` below
    the previous one, seen in real files), as faery does."""
    y, base, pol = state[0], state[1], state[2]
    high, low, wraps, latest = state[3], state[4], state[5], state[6]
    n = 0
    for i in range(w.shape[0]):
        word = w[i]
        kind = word >> 12
        if kind == 0x0:  # EVT_ADDR_Y
            y = word & 0x7FF
        elif kind == 0x2:  # EVT_ADDR_X: one event
            out_t[n] = latest
            out_x[n] = word & 0x7FF
            out_y[n] = y
            out_on[n] = (word >> 11) & 1
            n += 1
        elif kind == 0x3:  # VECT_BASE_X
            base = word & 0x7FF
            pol = (word >> 11) & 1
        elif kind == 0x4 or kind == 0x5:  # VECT_12 / VECT_8: events where the mask is set
            bits = 12 if kind == 0x4 else 8
            t = latest
            for b in range(bits):
                if (word >> b) & 1:
                    out_t[n] = t
                    out_x[n] = base + b
                    out_y[n] = y
                    out_on[n] = pol
                    n += 1
            base += bits
        elif kind == 0x6:  # EVT_TIME_LOW
            low = word & 0xFFF
            latest = max(latest, (wraps << 24) | (high << 12) | low)
        elif kind == 0x8:  # EVT_TIME_HIGH
            value = word & 0xFFF
            if value < high and high - value > 0x800:  # the 24-bit time wrapped
                wraps += 1
            high = value  # the time moves on at the next TIME_LOW
    state[0], state[1], state[2] = y, base, pol
    state[3], state[4], state[5], state[6] = high, low, wraps, latest
    return n


def iter_evt3(path: Path, header_bytes: int) -> Iterator[np.ndarray]:
    """The CD events of an EVT 3.0 RAW file, a piece at a time."""
    decode = jitted(_evt3_py)
    state = np.zeros(7, dtype=np.int64)
    for w in _pieces(path, header_bytes, 2, PIECE_WORDS * 2):
        cap = 12 * len(w)
        ts = np.empty(cap, np.int64)
        xs, ys = np.empty(cap, np.int64), np.empty(cap, np.int64)
        ons = np.empty(cap, np.int64)
        n = decode(w.astype(np.int64), state, ts, xs, ys, ons)
        out = np.empty(n, dtype=EVENTS_DTYPE)
        out["t"], out["x"], out["y"], out["on"] = ts[:n], xs[:n], ys[:n], ons[:n] == 1
        yield out
