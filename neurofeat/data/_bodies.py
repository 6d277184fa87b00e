"""Whether a camera file's body ends on a whole word, record or event (a cut file does not).

faery's decoders drop a last partial word or event in silence, so a file cut by a failed copy
reads as a shorter recording. The checks here run when a :class:`~neurofeat.data.camera.
CameraFile` opens:

- **EVT 2.0 / 2.1 / 3.0** (Prophesee RAW): the body after the ``%`` header is a sequence of
  4-, 8- or 2-byte words, so its length must be a multiple of the word size.
- **DAT**: after the header, one byte of event type and one of event size, then records of
  that size (8 bytes). A DAT file cut on a record boundary cannot be told from a shorter file.
- **Event Stream** DVS / ATIS / color: events are 5 (8 for color) bytes long, between one-byte
  *overflow* and *reset* codes; the byte stream's state machine (specification 2.0,
  github.com/neuromorphic-paris/event_stream) must end idle. It is run over the body in 16 MiB
  pieces (numba; about a second per gigabyte). Generic Event Stream files are not checked.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._raw_stream import jitted
from .events import DatasetFormatError

__all__ = ["check_body", "prophesee_header_length"]

_PIECE = 1 << 24
_EVT_WORD = {"evt2": 4, "evt2.1": 8, "evt3": 2}
#: Event Stream type byte -> (event length in bytes, the mask and value of one-byte codes)
_ES_TYPES = {1: (5, 0xFE, 0xFE, "DVS"), 2: (5, 0xFC, 0xFC, "ATIS"), 4: (8, 0xFE, 0xFE, "color")}


def prophesee_header_length(path: Path) -> int:
    """Bytes of the ``%`` header lines at the start of a Prophesee RAW/DAT file."""
    with path.open("rb") as f:
        offset = 0
        while f.read(1) == b"%":
            line = f.readline()
            offset += 1 + len(line)
            if not line.endswith(b"\n"):
                break
        return offset


def _ends(message: str, path: Path, offset: int, size: int) -> DatasetFormatError:
    article = "an" if message[0] in "8aeiou" else "a"
    return DatasetFormatError(
        f"{path}: the file ends inside {article} {message} at byte offset {offset} (of {size} "
        "bytes): truncated"
    )


def check_body(path: Path, kind: str, evt_version: str | None = None) -> None:
    """Raise :class:`DatasetFormatError` (file, byte offset) where ``path``'s body does not
    end on a whole word, record or event of its format (module docstring)."""
    size = path.stat().st_size
    if kind == "evt" and evt_version in _EVT_WORD:
        word = _EVT_WORD[evt_version]
        head = prophesee_header_length(path)
        if (size - head) % word:
            last = size - (size - head) % word
            raise _ends(f"{word}-byte {evt_version.upper()} word", path, last, size)
    elif kind == "dat":
        head = prophesee_header_length(path)
        with path.open("rb") as f:
            f.seek(head)
            kind_size = f.read(2)
        record = kind_size[1] if len(kind_size) == 2 and kind_size[1] else 8
        body = size - head - 2
        if body < 0:
            raise _ends("event type and size after the header", path, head, size)
        if body % record:
            raise _ends(f"{record}-byte DAT record", path, size - body % record, size)
    elif kind == "es":
        _check_event_stream(path, size)


def _check_event_stream(path: Path, size: int) -> None:
    with path.open("rb") as f:
        head = f.read(20)
        if len(head) < 16 or head[:12] != b"Event Stream" or head[12] != 2:
            return  # not version 2: faery's own error names it
        spec = _ES_TYPES.get(head[15])
        if spec is None:
            return
        length, mask, code, name = spec
        f.seek(20)
        scan = jitted(_scan_py)
        pending, last, offset = 0, -1, 20
        while piece := f.read(_PIECE):
            buf = np.frombuffer(piece, dtype=np.uint8)
            pending, start = scan(buf, pending, length - 1, mask, code)
            if start >= 0:
                last = offset + int(start)
            offset += len(piece)
    if pending:
        raise _ends(f"{length}-byte {name} event ({pending} bytes missing)", path, last, size)


def _scan_py(buf: np.ndarray, pending: int, tail: int, mask: int, code: int) -> tuple[int, int]:
    """``(bytes still expected at the end, offset of the last event start in buf or -1)``."""
    last = -1
    for i in range(buf.shape[0]):
        if pending:
            pending -= 1
        elif (buf[i] & mask) != code:  # not an overflow / reset code: an event starts
            pending = tail
            last = i
    return pending, last
