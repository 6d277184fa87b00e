"""Reader for EDS (Event-aided Direct Sparse Odometry, Hidalgo-Carrió et al. 2022) sequences.

A sequence folder holds (the layout DEVO's ``scripts/pp_eds.py`` and ``utils/load_utils.py``
read, tum-vision/DEVO)::

    events.h5                 datasets t (µs), x, y, p at the root or under events/;
                              optional ms_to_idx (processed copies)
    stamped_groundtruth.txt   # timestamp tx ty tz qx qy qz qw   (seconds, camera-to-world)
    images/                   the RGB frames, PNG, 640 x 480, in file-name order
    images_timestamps.txt     one frame time per line, µs, same clock as the events

and a Kalibr camchain calibration (:mod:`neurofeat.data.kalibr`), which EDS distributes once for
all sequences (uzh-rpg/bundles-eds ``config/data/dual_setup/03_calib``): ``cam0`` is the RGB
camera, ``cam1`` the event camera, ``cam1.T_cn_cnm1`` the transform from cam0 into cam1. The
two cameras look through a beam splitter with different lenses, so the frames are *not* in the
event camera's pixel grid: :meth:`EDSSequence.frame` resamples a frame into it (undistort the
event pixel, rotate into cam0, distort with cam0, sample bilinearly). The beam splitter's
few-millimetre baseline is ignored (as DEVO's joint rectification does), which is exact for the
rotation and below a pixel beyond about 2.5 m. The ``flip: True`` that the recording camchain
carries for cam0 is a driver setting; the stored frames are used as they are (DEVO rectifies them
with this calibration without flipping).

The calibration file is looked for as ``calib.yaml`` or ``camchain*.yaml`` in the sequence folder,
then in its parent (where the one shared download usually sits); pass ``calibration=`` to choose.

Like ECD folders written by :mod:`neurofeat.data.simulator`, a folder may also hold the
simulator's extras, absent from real EDS sequences: ``depth/<frame>.npy`` (float32 metres) and
``sky_masks/<frame>.png`` (255 = sky), named after the frame files. They enable the ``oracle``
evaluation and geometric training labels.
"""

from __future__ import annotations

from functools import cached_property
from pathlib import Path

import cv2
import h5py
import numpy as np

from ._text import read_numeric_table
from .base import FrameIndexMixin, H5EventsMixin
from .ecd import read_groundtruth_txt
from .events import DatasetFormatError
from .hdf5_events import H5EventFile, H5EventLayout
from .kalibr import KalibrCamera, read_kalibr_camchain
from .sequence import CameraIntrinsics, PoseTrajectory

__all__ = ["EDSSequence", "detect_eds_layout", "find_eds_calibration"]

EDS_WIDTH = 640
EDS_HEIGHT = 480
#: RANSAC threshold of the pose protocol on EDS (REFERENCE §4).
EDS_RANSAC_THRESHOLD_PX = 3.0
CALIBRATION_PATTERNS = ("calib.yaml", "camchain*.yaml")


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


def find_eds_calibration(root: str | Path) -> Path:
    """The camchain of an EDS sequence: ``calib.yaml`` / ``camchain*.yaml`` in ``root``, then in
    its parent. Raises ``FileNotFoundError`` naming both places, or for several candidates in
    one place."""
    root = Path(root)
    for folder in (root, root.parent):
        found = sorted({p for pattern in CALIBRATION_PATTERNS for p in folder.glob(pattern)})
        if len(found) == 1:
            return found[0]
        if len(found) > 1:
            raise FileNotFoundError(
                f"{folder}: several calibration files ({', '.join(p.name for p in found)}); "
                "choose one (calibration=... or --camera-calibration FILE)"
            )
    raise FileNotFoundError(
        f"{root}: no EDS calibration (a Kalibr camchain named calib.yaml or camchain*.yaml) in "
        f"the sequence folder or in {root.parent}; download EDS's calibration there or pass "
        "calibration=... (--camera-calibration FILE)"
    )


class EDSSequence(FrameIndexMixin, H5EventsMixin):
    """One EDS sequence folder (see the module docstring for the files).

    Args:
        root: the folder holding ``events.h5`` and ``stamped_groundtruth.txt``.
        calibration: the camchain file; None = search (see :func:`find_eds_calibration`).
        event_camera, frame_camera: camchain keys of the event and the RGB camera (EDS: cam1,
            cam0).
        width, height: sensor size; None = the event camera's ``resolution`` in the calibration,
            or EDS's 640 x 480 when no calibration file is found (reading events needs none).
        chunk_events: events per chunk when streaming.
    """

    #: Default RANSAC threshold of the pose protocol on this dataset.
    ransac_threshold_px = EDS_RANSAC_THRESHOLD_PX

    def __init__(
        self,
        root: str | Path,
        *,
        calibration: str | Path | None = None,
        event_camera: str = "cam1",
        frame_camera: str = "cam0",
        width: int | None = None,
        height: int | None = None,
        chunk_events: int = 1_000_000,
    ) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: EDS sequence folder not found")
        for name, value in (("width", width), ("height", height), ("chunk_events", chunk_events)):
            if value is None and name != "chunk_events":
                continue
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"EDSSequence: {name} must be a positive integer, got {value!r}")
        if (width is None) != (height is None):
            raise ValueError("EDSSequence: give both width and height, or neither")
        self._size = None if width is None else (int(width), int(height))
        self._calibration_arg = None if calibration is None else Path(calibration)
        self.event_camera, self.frame_camera = event_camera, frame_camera
        self.chunk_events = chunk_events

    def __repr__(self) -> str:
        return f"EDSSequence({str(self.root)!r})"

    # ----- calibration -------------------------------------------------------------------------
    @cached_property
    def calibration_path(self) -> Path:
        if self._calibration_arg is not None:
            if not self._calibration_arg.is_file():
                raise FileNotFoundError(f"{self._calibration_arg}: calibration file not found")
            return self._calibration_arg
        return find_eds_calibration(self.root)

    @cached_property
    def camchain(self) -> dict[str, KalibrCamera]:
        """Every camera of the calibration file."""
        return read_kalibr_camchain(self.calibration_path)

    def _camera(self, name: str, role: str) -> KalibrCamera:
        if name not in self.camchain:
            raise DatasetFormatError(
                f"{self.calibration_path}: no {role} camera {name!r}; cameras: "
                f"{sorted(self.camchain)}"
            )
        return self.camchain[name]

    @cached_property
    def calibration(self) -> CameraIntrinsics:
        """Intrinsics of the event camera (pinhole, radtan distortion)."""
        intrinsics = self._camera(self.event_camera, "event").intrinsics
        if self._size is not None and self._size != (intrinsics.width, intrinsics.height):
            raise DatasetFormatError(
                f"{self.calibration_path}: {self.event_camera}.resolution is "
                f"{intrinsics.width}x{intrinsics.height}, but the sensor was given as "
                f"{self._size[0]}x{self._size[1]}"
            )
        return intrinsics

    @cached_property
    def _sensor_size(self) -> tuple[int, int]:
        if self._size is not None:
            return self._size
        try:
            _ = self.calibration_path
        except FileNotFoundError:
            return EDS_WIDTH, EDS_HEIGHT
        return self.calibration.width, self.calibration.height

    @property
    def width(self) -> int:
        return self._sensor_size[0]

    @property
    def height(self) -> int:
        return self._sensor_size[1]

    # ----- ground truth ------------------------------------------------------------------------
    @property
    def groundtruth_path(self) -> Path:
        return self.root / "stamped_groundtruth.txt"

    @cached_property
    def groundtruth(self) -> PoseTrajectory:
        """Camera-to-world poses from ``stamped_groundtruth.txt``."""
        return read_groundtruth_txt(self.groundtruth_path)

    # ----- events ------------------------------------------------------------------------------
    @property
    def events_path(self) -> Path:
        return self.root / "events.h5"

    def open_events(self) -> H5EventFile:
        """Open ``events.h5`` for streaming (use as a context manager)."""
        return H5EventFile(
            self.events_path,
            detect_eds_layout(self.events_path),
            width=self.width,
            height=self.height,
            chunk_events=self.chunk_events,
        )

    # ----- frames ------------------------------------------------------------------------------
    @property
    def has_frames(self) -> bool:
        return (self.root / "images_timestamps.txt").is_file() and (self.root / "images").is_dir()

    @cached_property
    def _frames(self) -> tuple[np.ndarray, list[Path]]:
        stamps_path = self.root / "images_timestamps.txt"
        table = read_numeric_table(stamps_path, ("t_us",))
        t_us = np.rint(table[:, 0]).astype(np.int64)
        if len(t_us) > 1 and np.any(np.diff(t_us) <= 0):
            i = int(np.argmax(np.diff(t_us) <= 0)) + 1
            raise DatasetFormatError(
                f"{stamps_path}: frame {i + 1} has timestamp {t_us[i]} us, not after the previous "
                f"one ({t_us[i - 1]} us)"
            )
        folder = self.root / "images"
        if not folder.is_dir():
            raise FileNotFoundError(f"{folder}: EDS frame folder not found")
        paths = sorted(folder.glob("*.png"))
        if len(paths) != len(t_us):
            raise DatasetFormatError(
                f"{stamps_path} lists {len(t_us)} frame times but {folder} holds {len(paths)} PNG "
                "frames; they must correspond one to one (frames in file-name order)"
            )
        return t_us, paths

    @property
    def frame_t_us(self) -> np.ndarray:
        """``[F]`` int64 frame timestamps in microseconds (``images_timestamps.txt``)."""
        return self._frames[0]

    @property
    def frame_paths(self) -> list[Path]:
        return self._frames[1]

    def raw_frame(self, index: int) -> np.ndarray:
        """Frame ``index`` as stored (RGB camera geometry), ``[h, w]`` uint8 grayscale."""
        path = self.frame_paths[self._check_index(index)]
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise DatasetFormatError(f"{path}: missing or not a readable image")
        cam = self._camera(self.frame_camera, "frame").intrinsics
        if image.shape != (cam.height, cam.width):
            raise DatasetFormatError(
                f"{path}: image is {image.shape[1]}x{image.shape[0]}, the calibration of "
                f"{self.frame_camera} says {cam.width}x{cam.height} (width x height)"
            )
        return image

    @cached_property
    def _frame_map(self) -> tuple[np.ndarray, np.ndarray] | None:
        """For every event pixel, where it lies in the stored frame (``None``: same camera)."""
        if self.frame_camera == self.event_camera:
            return None
        event = self._camera(self.event_camera, "event")
        frame = self._camera(self.frame_camera, "frame")
        r_frame_event = _rotation_frame_from_event(
            self.calibration_path, self.camchain, event, frame
        )
        return frame_lookup_map(event.intrinsics, frame.intrinsics, r_frame_event)

    def frame(self, index: int) -> np.ndarray:
        """Frame ``index`` resampled into the event camera's pixel grid, ``[H, W]`` uint8
        (0 where the RGB camera does not see)."""
        image = self.raw_frame(index)
        lookup = self._frame_map
        if lookup is None:
            return image
        return cv2.remap(image, lookup[0], lookup[1], cv2.INTER_LINEAR, cv2.BORDER_CONSTANT, 0)


def _rotation_frame_from_event(
    path: Path, chain: dict[str, KalibrCamera], event: KalibrCamera, frame: KalibrCamera
) -> np.ndarray:
    """``R`` with ``X_frame = R X_event`` from the chain's ``T_cn_cnm1`` (adjacent cameras)."""
    names = list(chain)
    i, j = names.index(frame.name), names.index(event.name)
    if abs(i - j) != 1:
        raise DatasetFormatError(
            f"{path}: cameras {frame.name!r} and {event.name!r} are not adjacent in the chain; "
            "their relative pose is not stored"
        )
    later = chain[names[max(i, j)]]
    if later.T_cn_cnm1 is None:
        raise DatasetFormatError(f"{path}: {later.name}.T_cn_cnm1 is missing")
    r_later_earlier = later.T_cn_cnm1[:3, :3]
    # X_later = R X_earlier (+ t, ignored: see the module docstring)
    return r_later_earlier.T if j > i else r_later_earlier


def frame_lookup_map(
    event: CameraIntrinsics, frame: CameraIntrinsics, r_frame_event: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(map_x, map_y)`` float32 ``[H, W]`` for ``cv2.remap``: the frame pixel seen by each event
    pixel along the same ray (``-1`` where the frame camera does not see it)."""
    v, u = np.mgrid[0 : event.height, 0 : event.width]
    pixels = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_MAX_ITER | cv2.TERM_CRITERIA_EPS, 100, 1e-9)
    normalised = cv2.undistortPoints(
        pixels, event.matrix, event.dist_coeffs, criteria=criteria
    ).reshape(-1, 2)
    rays = np.column_stack([normalised, np.ones(len(normalised))]) @ r_frame_event.T
    in_front = rays[:, 2] > 1e-9
    rays[~in_front] = (0.0, 0.0, 1.0)
    xy, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), frame.matrix, frame.dist_coeffs)
    xy = xy.reshape(-1, 2)
    inside = (
        in_front
        & (xy[:, 0] >= 0) & (xy[:, 0] <= frame.width - 1)
        & (xy[:, 1] >= 0) & (xy[:, 1] <= frame.height - 1)
    )  # fmt: skip
    xy[~inside] = -1.0
    shape = (event.height, event.width)
    return (
        xy[:, 0].reshape(shape).astype(np.float32),
        xy[:, 1].reshape(shape).astype(np.float32),
    )
