"""Reader for the Event Camera Dataset (ECD, Mueggler et al. 2017) sequence layout.

A sequence folder holds::

    events.txt        t x y p            (t in seconds, one event per line, time-sorted)
    images.txt        t images/frame_00000000.png
    images/           grayscale PNG frames
    groundtruth.txt   t px py pz qx qy qz qw   (camera-to-world, seconds, metres)
    calib.txt         fx fy cx cy k1 k2 p1 p2 [k3]

plus, for sequences written by :mod:`neurofeat.data.simulator`, two extra folders (absent from
real ECD sequences)::

    sky_masks/        frame_XXXXXXXX.png, 255 where the pixel sees the sky (geometrically
                      unreliable), 0 elsewhere; one per line of images.txt, same name as the frame
    depth/            frame_XXXXXXXX.npy, float32 [H, W] z-depth in metres (optional)

Events are streamed (``pandas.read_csv`` in chunks), never loaded whole; the small files are read
on first access. Timestamps come out as int64 microseconds (see :mod:`neurofeat.data.events`).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from neurofeat.atomic import atomic_imwrite, atomic_save_npy, atomic_write

from ._text import iter_events_txt, read_numeric_table, read_stamped_strings, seconds_to_us
from .base import FrameIndexMixin
from .camera import CameraScan, read_spans_of, scan_chunks
from .events import DatasetFormatError, EventChunk, concatenate_events, iter_time_windows
from .sequence import CameraIntrinsics, PoseTrajectory

if TYPE_CHECKING:
    from .simulator import SimulatedSequence

__all__ = ["ECDSequence", "read_calib_txt", "read_groundtruth_txt", "write_ecd_sequence"]

ECD_WIDTH = 240
ECD_HEIGHT = 180
#: RANSAC threshold of the pose protocol on ECD (REFERENCE §4).
ECD_RANSAC_THRESHOLD_PX = 1.0
POSE_COLUMNS = ("t", "px", "py", "pz", "qx", "qy", "qz", "qw")


def read_calib_txt(path: str | Path, width: int, height: int) -> CameraIntrinsics:
    """Read ``calib.txt`` (one line ``fx fy cx cy k1 k2 p1 p2 [k3]``)."""
    path = Path(path)
    table = read_numeric_table(path, ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"), 8)
    if len(table) != 1:
        raise DatasetFormatError(f"{path}: expected exactly one calibration line, got {len(table)}")
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = table[0]
    if not (fx > 0 and fy > 0):
        raise DatasetFormatError(f"{path}: focal lengths must be positive, got fx={fx}, fy={fy}")
    k3 = 0.0 if np.isnan(k3) else float(k3)
    return CameraIntrinsics(
        float(fx), float(fy), float(cx), float(cy), int(width), int(height),
        (float(k1), float(k2), float(p1), float(p2), k3),
    )  # fmt: skip


def read_groundtruth_txt(path: str | Path) -> PoseTrajectory:
    """Read ``t px py pz qx qy qz qw`` lines (t in seconds) into a :class:`PoseTrajectory`.

    Used for ECD's ``groundtruth.txt`` and EDS's ``stamped_groundtruth.txt`` (same columns,
    ``#`` header). Quaternions are normalised; a zero quaternion is an error.
    """
    path = Path(path)
    table = read_numeric_table(path, POSE_COLUMNS)
    if len(table) == 0:
        raise DatasetFormatError(f"{path}: no poses found")
    t_us = seconds_to_us(table[:, 0])
    if len(t_us) > 1 and np.any(np.diff(t_us) <= 0):
        i = int(np.argmax(np.diff(t_us) <= 0)) + 1
        raise DatasetFormatError(
            f"{path}: pose {i + 1} has timestamp {table[i, 0]!r} not after the previous one "
            "(timestamps must be strictly increasing)"
        )
    quat = table[:, 4:8]
    norms = np.linalg.norm(quat, axis=1)
    if np.any(norms < 1e-9):
        i = int(np.argmax(norms < 1e-9))
        raise DatasetFormatError(f"{path}: pose {i + 1} has a zero quaternion")
    return PoseTrajectory(t_us, table[:, 1:4].copy(), quat / norms[:, None])


class ECDSequence(FrameIndexMixin):
    """One ECD-layout sequence folder (see the module docstring for the files).

    Args:
        root: the sequence folder.
        width, height: sensor size in pixels (ECD's DAVIS240C: 240 × 180; calib.txt does not
            store it). Events outside it are a format error.
        chunk_events: events per chunk in :meth:`iter_events`.
    """

    #: Default RANSAC threshold of the pose protocol on this dataset.
    ransac_threshold_px = ECD_RANSAC_THRESHOLD_PX
    #: ECD sequences always list their frames (``images.txt``).
    has_frames = True

    def __init__(
        self,
        root: str | Path,
        *,
        width: int = ECD_WIDTH,
        height: int = ECD_HEIGHT,
        chunk_events: int = 1_000_000,
    ) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: ECD sequence folder not found")
        for name, value in (("width", width), ("height", height), ("chunk_events", chunk_events)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
                raise ValueError(f"ECDSequence: {name} must be a positive integer, got {value!r}")
        self.width = int(width)
        self.height = int(height)
        self.chunk_events = int(chunk_events)
        self._scan: CameraScan | None = None

    def __repr__(self) -> str:
        return f"ECDSequence({str(self.root)!r}, width={self.width}, height={self.height})"

    # ----- small files -------------------------------------------------------------------------
    @property
    def events_path(self) -> Path:
        return self.root / "events.txt"

    @cached_property
    def calibration(self) -> CameraIntrinsics:
        """Intrinsics from ``calib.txt``."""
        return read_calib_txt(self.root / "calib.txt", self.width, self.height)

    @property
    def groundtruth_path(self) -> Path:
        return self.root / "groundtruth.txt"

    @cached_property
    def groundtruth(self) -> PoseTrajectory:
        """Camera-to-world poses from ``groundtruth.txt``."""
        return read_groundtruth_txt(self.groundtruth_path)

    @cached_property
    def _images(self) -> tuple[np.ndarray, list[Path], list[int]]:
        path = self.root / "images.txt"
        t_s, names, numbers = read_stamped_strings(path)
        t_us = seconds_to_us(t_s)
        if len(t_us) > 1 and np.any(np.diff(t_us) < 0):
            i = int(np.argmax(np.diff(t_us) < 0)) + 1
            raise DatasetFormatError(
                f"{path}, line {numbers[i]}: image timestamps must be non-decreasing"
            )
        return t_us, [self.root / name for name in names], numbers

    @property
    def frame_t_us(self) -> np.ndarray:
        """``[F]`` int64 frame timestamps in microseconds (from ``images.txt``)."""
        return self._images[0]

    @property
    def frame_paths(self) -> list[Path]:
        """Frame files, in ``images.txt`` order."""
        return self._images[1]

    def frame(self, index: int) -> np.ndarray:
        """Frame ``index`` as ``[H, W]`` uint8 grayscale."""
        index = self._check_index(index)
        path = self.frame_paths[index]
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise DatasetFormatError(
                f"{self.root / 'images.txt'}, line {self._images[2][index]}: image {path} is "
                "missing or not a readable image"
            )
        if image.shape != (self.height, self.width):
            raise DatasetFormatError(
                f"{path}: image is {image.shape[1]}x{image.shape[0]}, expected "
                f"{self.width}x{self.height} (width x height)"
            )
        return image

    def iter_frames(self) -> Iterator[tuple[int, np.ndarray]]:
        """``(t_us, frame)`` for every frame, loaded one at a time."""
        for i in range(self.num_frames):
            yield int(self.frame_t_us[i]), self.frame(i)

    # ----- events ------------------------------------------------------------------------------
    def iter_events(self, chunk_events: int | None = None) -> Iterator[EventChunk]:
        """Stream ``events.txt`` in chunks of at most ``chunk_events`` events.

        Every value is checked: 4 numeric columns, integer ``x``/``y`` inside the sensor, ``p`` in
        ``{0, 1}`` (``-1`` is read as OFF), non-decreasing ``t``. A violation raises
        :class:`DatasetFormatError` naming the file and line.
        """
        n = self.chunk_events if chunk_events is None else chunk_events
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n <= 0:
            raise ValueError(f"chunk_events must be a positive integer, got {n!r}")
        return iter_events_txt(self.events_path, int(n), self.width, self.height)

    def iter_windows(
        self, window_us: int, t_start_us: int | None = None, t_end_us: int | None = None
    ) -> Iterator[tuple[int, EventChunk]]:
        """Stream events as consecutive time windows; see :func:`iter_time_windows`."""
        return iter_time_windows(self.iter_events(), window_us, t_start_us, t_end_us)

    def read_events(self, t_start_us: int | None = None, t_end_us: int | None = None) -> EventChunk:
        """Events with ``t_start_us <= t < t_end_us``, reading the file only up to ``t_end_us``."""
        lo = np.iinfo(np.int64).min if t_start_us is None else int(t_start_us)
        hi = np.iinfo(np.int64).max if t_end_us is None else int(t_end_us)
        parts = []
        for chunk in self.iter_events():
            parts.append(chunk.between(lo, hi))
            if len(chunk) and chunk.t[-1] >= hi:
                break
        return concatenate_events(parts)

    # ----- the two streaming passes the commands make (as CameraFile's) -------------------------
    @property
    def path(self) -> Path:
        """The events file, as :class:`~neurofeat.data.camera.CameraFile` names its file."""
        return self.events_path

    @property
    def sensor_hw(self) -> tuple[int, int]:
        return self.height, self.width

    def scan(self) -> CameraScan:
        """Event count and first/last time, from one streaming pass (cached): memory holds one
        chunk of ``chunk_events`` events, whatever the file's length."""
        if self._scan is None:
            self._scan = scan_chunks(self.iter_events(), self.events_path)
        return self._scan

    def read_spans(self, spans_us: list[tuple[int, int]]) -> EventChunk:
        """The events inside the closed time spans ``[(start, end), ...]``, in one streaming
        pass that stops after the last span; only those events are kept in memory."""
        return read_spans_of(self.iter_events(), spans_us)


# ----- writer: the ECD layout of a simulated sequence ---------------------------------------
def _write_lines(path: Path, lines: Sequence[str]) -> None:
    atomic_write(path, lambda handle: handle.write("".join(lines).encode("utf-8")))


def write_ecd_sequence(
    sequence: SimulatedSequence, root: str | Path, *, chunk_events: int = 500_000
) -> Path:
    """Write ``sequence`` in the ECD layout (see :mod:`neurofeat.data.ecd`), every file atomically.

    Files: ``events.txt`` (``t x y p``, t in seconds with 6 decimals: exact microseconds),
    ``images.txt`` + ``images/frame_XXXXXXXX.png``, ``groundtruth.txt``, ``calib.txt``
    (``fx fy cx cy k1 k2 p1 p2 k3``), and the extras ``sky_masks/frame_XXXXXXXX.png`` (255 = sky)
    and, when the sequence has depth, ``depth/frame_XXXXXXXX.npy`` (float32 metres).
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    events = sequence.events

    def write_events(handle) -> None:
        for start in range(0, len(events), chunk_events):
            part = events.slice(start, start + chunk_events)
            seconds = part.t // 1_000_000
            micros = part.t % 1_000_000
            text = "".join(
                f"{s}.{m:06d} {x} {y} {p}\n"
                for s, m, x, y, p in zip(
                    seconds.tolist(),
                    micros.tolist(),
                    part.x.tolist(),
                    part.y.tolist(),
                    part.p.tolist(),
                    strict=True,
                )
            )
            handle.write(text.encode("ascii"))

    atomic_write(root / "events.txt", write_events)
    names = [f"frame_{i:08d}.png" for i in range(len(sequence.frames))]
    for i, name in enumerate(names):
        atomic_imwrite(root / "images" / name, sequence.frames[i])
        atomic_imwrite(root / "sky_masks" / name, sequence.sky_masks[i].astype(np.uint8) * 255)
        if sequence.depths is not None:
            atomic_save_npy((root / "depth" / name).with_suffix(".npy"), sequence.depths[i])
    _write_lines(
        root / "images.txt",
        [
            f"{t * 1e-6:.6f} images/{name}\n"
            for t, name in zip(sequence.frame_t_us.tolist(), names, strict=True)
        ],
    )
    poses = sequence.poses
    _write_lines(
        root / "groundtruth.txt",
        [
            f"{t * 1e-6:.6f} " + " ".join(f"{v:.9f}" for v in (*pos, *quat)) + "\n"
            for t, pos, quat in zip(
                poses.t_us.tolist(), poses.position, poses.quaternion, strict=True
            )
        ],
    )
    k = sequence.intrinsics
    _write_lines(
        root / "calib.txt",
        [" ".join(f"{v:.9g}" for v in (k.fx, k.fy, k.cx, k.cy, *k.distortion)) + "\n"],
    )
    return root
