"""Reader for EDS (Event-aided Direct Sparse Odometry, Hidalgo-Carrió et al. 2022) sequences.

A sequence folder holds ``events.h5`` (datasets ``t`` in µs, ``x``, ``y``, ``p``, at the root or
under an ``events/`` group; an optional ``ms_to_idx``) and ``stamped_groundtruth.txt``
(``# timestamp tx ty tz qx qy qz qw``, seconds, camera-to-world). Sensor: 640 × 480.

Not read here (yet): EDS's frames and its calibration file; pass :class:`CameraIntrinsics`
yourself when evaluating.
"""

from __future__ import annotations

from functools import cached_property
from pathlib import Path

import h5py

from .ecd import read_groundtruth_txt
from .events import DatasetFormatError
from .hdf5_events import H5EventFile, H5EventLayout
from .sequence import PoseTrajectory

__all__ = ["EDSSequence", "detect_eds_layout"]

EDS_WIDTH = 640
EDS_HEIGHT = 480


def detect_eds_layout(path: str | Path) -> H5EventLayout:
    """The layout of an EDS ``events.h5``: fields at the root or under ``events/``."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            for prefix in ("", "events/"):
                if all(prefix + k in f for k in ("t", "x", "y", "p")):
                    return H5EventLayout(
                        t=prefix + "t", x=prefix + "x", y=prefix + "y", p=prefix + "p",
                        ms_to_idx="ms_to_idx", t_offset=None,
                    )  # fmt: skip
            keys = sorted(f)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: EDS events file not found") from None
    except OSError as err:
        raise DatasetFormatError(f"{path}: not a readable HDF5 file: {err}") from None
    raise DatasetFormatError(
        f"{path}: expected datasets t, x, y, p at the root or under 'events/'; "
        f"top-level keys: {keys}"
    )


class EDSSequence:
    """One EDS sequence folder.

    Args:
        root: the folder holding ``events.h5`` and ``stamped_groundtruth.txt``.
        width, height: sensor size (640 × 480).
        chunk_events: events per chunk when streaming.
    """

    def __init__(
        self,
        root: str | Path,
        *,
        width: int = EDS_WIDTH,
        height: int = EDS_HEIGHT,
        chunk_events: int = 1_000_000,
    ) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: EDS sequence folder not found")
        self.width, self.height, self.chunk_events = width, height, chunk_events

    def __repr__(self) -> str:
        return f"EDSSequence({str(self.root)!r})"

    def open_events(self) -> H5EventFile:
        """Open ``events.h5`` for streaming (use as a context manager)."""
        path = self.root / "events.h5"
        return H5EventFile(
            path,
            detect_eds_layout(path),
            width=self.width,
            height=self.height,
            chunk_events=self.chunk_events,
        )

    @cached_property
    def groundtruth(self) -> PoseTrajectory:
        """Camera-to-world poses from ``stamped_groundtruth.txt``."""
        return read_groundtruth_txt(self.root / "stamped_groundtruth.txt")
