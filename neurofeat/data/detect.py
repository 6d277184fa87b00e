"""Which dataset a sequence folder belongs to, and the reader for it.

=========  ==============================================================  ======================
layout     recognised by                                                   reader
=========  ==============================================================  ======================
ECD        ``events.txt``                                                  :class:`ECDSequence`
EDS        ``events.h5`` + ``stamped_groundtruth.txt``                     :class:`EDSSequence`
TUM-VIE    ``*-events_left.h5`` or ``*-events_right.h5``                   :class:`TUMVIESequence`
DSEC       ``events/left/events.h5`` (or an ``events.h5`` with            none (see below)
           ``t_offset``), as DSEC's ``*_events.zip`` unpack
=========  ==============================================================  ======================

DSEC has depth and optical flow but no 6-DoF ground-truth poses, so the relative-pose protocol
cannot score it, and its frames come from separate cameras 1440 x 1080, so frame labels do not
apply to its events either: :func:`open_sequence` refuses it with a one-line reason.
"""

from __future__ import annotations

from pathlib import Path

import h5py

from .ecd import ECDSequence
from .eds import EDSSequence
from .events import DatasetFormatError
from .tumvie import TUMVIESequence

__all__ = [
    "LAYOUTS",
    "Sequence",
    "UnsupportedSequenceError",
    "detect_layout",
    "open_sequence",
]

LAYOUTS = ("ecd", "eds", "tumvie", "dsec")
Sequence = ECDSequence | EDSSequence | TUMVIESequence

_EXPECTED = (
    "expected one of: ECD (events.txt, groundtruth.txt, calib.txt, images.txt), "
    "EDS (events.h5, stamped_groundtruth.txt, a camchain calib.yaml), "
    "TUM-VIE (<name>-events_left.h5 / -events_right.h5, mocap_data.txt, a Basalt calibration "
    "JSON)"
)


class UnsupportedSequenceError(ValueError):
    """A recognised dataset that the requested use cannot take (DSEC)."""


def _is_dsec_file(path: Path) -> bool:
    try:
        with h5py.File(path, "r") as f:
            return "t_offset" in f and "events/t" in f
    except OSError:
        return False


def detect_layout(path: str | Path, *, events_only: bool = False) -> str:
    """``"ecd"``, ``"eds"``, ``"tumvie"`` or ``"dsec"`` for the sequence folder ``path``.

    The one place that tells a folder's format from its files, for the sequence readers
    (:func:`open_sequence`) and for event recordings (:func:`neurofeat.input.load_recording`).
    ``events_only``: the caller needs only the events, so an ``events.h5`` without EDS's
    ground truth is read as EDS events.

    Raises:
        FileNotFoundError: ``path`` is not a folder.
        DatasetFormatError: none of the layouts (the message names the folder and what each
            layout needs).
    """
    root = Path(path)
    if not root.is_dir():
        raise FileNotFoundError(f"sequence folder not found: {root}")
    if (root / "events.txt").is_file():
        return "ecd"
    if (root / "events.h5").is_file() and (root / "stamped_groundtruth.txt").is_file():
        return "eds"
    if any(root.glob("*events_left.h5")) or any(root.glob("*events_right.h5")):
        return "tumvie"
    if any((root / "events" / side / "events.h5").is_file() for side in ("left", "right")):
        return "dsec"
    if (root / "events.h5").is_file() and _is_dsec_file(root / "events.h5"):
        return "dsec"
    if (root / "events.h5").is_file() and events_only:
        return "eds"
    if (root / "events.h5").is_file():
        raise DatasetFormatError(
            f"{root}: has events.h5 but no stamped_groundtruth.txt (EDS needs both); {_EXPECTED}"
        )
    raise DatasetFormatError(f"{root}: not a recognised sequence folder; {_EXPECTED}")


def open_sequence(
    path: str | Path,
    *,
    calibration: str | Path | None = None,
    ecd_sensor_hw: tuple[int, int] = (180, 240),
    tumvie_side: str = "left",
    purpose: str = "evaluation",
) -> Sequence:
    """The reader for the sequence folder ``path`` (see the module table).

    Args:
        path: the folder.
        calibration: calibration file of an EDS (Kalibr camchain) or TUM-VIE (Basalt JSON)
            folder; None = the reader's search. ECD folders always use their ``calib.txt``.
        ecd_sensor_hw: ``(height, width)`` of ECD folders (``calib.txt`` does not store it).
        tumvie_side: event camera of TUM-VIE folders.
        purpose: what the caller wants the sequence for, used in the DSEC refusal.

    Raises:
        FileNotFoundError, DatasetFormatError: see :func:`detect_layout`.
        UnsupportedSequenceError: a DSEC folder.
    """
    layout = detect_layout(path)
    if layout == "ecd":
        height, width = ecd_sensor_hw
        return ECDSequence(path, width=width, height=height)
    if layout == "eds":
        return EDSSequence(path, calibration=calibration)
    if layout == "tumvie":
        return TUMVIESequence(path, side=tumvie_side, calibration=calibration)
    reason = (
        "DSEC has no 6-DoF ground-truth poses, so the relative-pose protocol cannot score it"
        if purpose == "evaluation"
        else "DSEC's frames come from separate 1440x1080 cameras, so frame labels do not fit its "
        "events"
    )
    raise UnsupportedSequenceError(f"{Path(path)} is a DSEC sequence: {reason} ({purpose})")
