"""Reader for TUM-VIE (Klenk et al. 2021, "TUM-VIE: The TUM Stereo Visual-Inertial Event
Dataset") sequences, for pose evaluation.

A sequence folder holds (the files DEVO's ``scripts/pp_tumvie.py`` and ``utils/load_utils.py``
read, tum-vision/DEVO)::

    <name>-events_left.h5     events/x, events/y, events/p, events/t (µs), ms_to_idx; 1280 x 720
    <name>-events_right.h5    the same for the right event camera
    mocap_data.txt            a header line, then  t tx ty tz qx qy qz qw  (t in µs)
    left_images/, right_images/   the grayscale frame cameras (not used here)

and a Basalt calibration JSON (``camera-calibrationA.json`` / ``camera-calibrationB.json``, one
per recording period, next to the sequence folders)::

    {"value0": {"T_imu_cam": [{"px", "py", "pz", "qx", "qy", "qz", "qw"}, ...],
                "intrinsics": [{"camera_type": "kb4",
                                "intrinsics": {"fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"}},
                               ...],
                "resolution": [[width, height], ...], ...}}

with the cameras in the order left frame, right frame, left events, right events (indices 0-3).
The event cameras use the Kannala-Brandt model (``kb4``, OpenCV's ``cv2.fisheye``), so a
:class:`KannalaBrandtCamera` rather than a :class:`~neurofeat.data.CameraIntrinsics` describes
them; its :meth:`~KannalaBrandtCamera.undistort_points` maps pixels to the pinhole camera with
the same ``K`` for pose estimation.

Ground truth: the motion-capture poses of ``mocap_data.txt`` are taken as the IMU's pose in the
world, ``T_world_imu``, and composed with the calibration's ``T_imu_cam`` of the chosen event
camera: ``T_world_cam = T_world_imu · T_imu_cam`` (camera-to-world, as everywhere in
:mod:`neurofeat.data`). TUM-VIE's mocap poses cover only the start and the end of most
sequences; pairs are selected where poses exist.

TUM-VIE's frames come from separate cameras with their own optics and a baseline, so they cannot
be resampled into the event camera without depth: these sequences are for evaluation, not for
training with frame labels.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from .base import H5EventsMixin
from .events import DatasetFormatError
from .hdf5_events import TUMVIE_LAYOUT, H5EventFile
from .sequence import PoseTrajectory

__all__ = [
    "KannalaBrandtCamera",
    "TUMVIESequence",
    "find_tumvie_calibration",
    "read_basalt_calibration",
    "read_mocap_txt",
]

#: Basalt camera index of each TUM-VIE event camera.
EVENT_CAMERA_INDEX = {"left": 2, "right": 3}
CALIBRATION_PATTERNS = ("calibration.json", "camera-calibration*.json")


@dataclass(frozen=True)
class KannalaBrandtCamera:
    """Kannala-Brandt (``kb4``) intrinsics, OpenCV's fisheye model.

    Attributes:
        fx, fy, cx, cy: pinhole part in pixels.
        k: ``(k1, k2, k3, k4)`` of ``theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8)``.
        width, height: sensor size in pixels.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    k: tuple[float, float, float, float]
    width: int
    height: int

    @property
    def matrix(self) -> np.ndarray:
        """``[3, 3]`` float64 camera matrix ``K``."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    @property
    def dist_coeffs(self) -> None:
        """No OpenCV pinhole distortion applies: points go through :meth:`undistort_points`."""
        return None

    def undistort_points(self, xy: np.ndarray) -> np.ndarray:
        """``[N, 2]`` pixels -> ``[N, 2]`` pixels of the distortion-free camera with the same K."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 1, 2)
        if len(pts) == 0:
            return np.zeros((0, 2), np.float64)
        k = self.matrix
        out = cv2.fisheye.undistortPoints(pts, k, np.asarray(self.k, np.float64), P=k)
        return out.reshape(-1, 2)

    def distort_points(self, xy: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`undistort_points`."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 1, 2)
        if len(pts) == 0:
            return np.zeros((0, 2), np.float64)
        norm = (pts - (self.cx, self.cy)) / (self.fx, self.fy)
        out = cv2.fisheye.distortPoints(norm, self.matrix, np.asarray(self.k, np.float64))
        return out.reshape(-1, 2)


def _field(path: Path, where: str, obj: object, key: str) -> object:
    if not isinstance(obj, dict) or key not in obj:
        raise DatasetFormatError(f"{path}: field {where}.{key} is missing")
    return obj[key]


def _number(path: Path, where: str, obj: object, key: str) -> float:
    value = _field(path, where, obj, key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise DatasetFormatError(
            f"{path}: field {where}.{key} must be a finite number, got {value!r}"
        )
    return float(value)


def read_basalt_calibration(
    path: str | Path, camera: int
) -> tuple[KannalaBrandtCamera, np.ndarray, np.ndarray]:
    """Camera ``camera`` of a Basalt calibration JSON: ``(intrinsics, R_imu_cam [3, 3],
    p_imu_cam [3])`` (see the module docstring for the fields).

    Raises:
        FileNotFoundError: no such file.
        DatasetFormatError: not JSON, a missing or malformed field (named by its JSON path), a
            camera type other than ``kb4``, or fewer cameras than ``camera + 1``.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: calibration file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DatasetFormatError(f"{path}: not a JSON file ({err})") from None
    root = _field(path, "", doc, "value0")
    lists = {}
    for key in ("intrinsics", "resolution", "T_imu_cam"):
        value = _field(path, "value0", root, key)
        if not isinstance(value, list) or len(value) <= camera:
            count = len(value) if isinstance(value, list) else "no list"
            raise DatasetFormatError(
                f"{path}: value0.{key} must list at least {camera + 1} cameras, got {count}"
            )
        lists[key] = value[camera]
    where = f"value0.intrinsics[{camera}]"
    kind = lists["intrinsics"].get("camera_type") if isinstance(lists["intrinsics"], dict) else None
    if kind is not None and kind != "kb4":
        raise DatasetFormatError(
            f"{path}: {where}.camera_type is {kind!r}; TUM-VIE's event cameras are 'kb4'"
        )
    values = _field(path, where, lists["intrinsics"], "intrinsics")
    fx, fy, cx, cy, k1, k2, k3, k4 = (
        _number(path, f"{where}.intrinsics", values, key)
        for key in ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4")
    )
    size = lists["resolution"]
    if (
        not isinstance(size, list)
        or len(size) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size)
    ):
        raise DatasetFormatError(
            f"{path}: value0.resolution[{camera}] must be [width, height] positive integers, "
            f"got {size!r}"
        )
    if not (fx > 0 and fy > 0):
        raise DatasetFormatError(f"{path}: {where}: focal lengths must be positive, got {fx}, {fy}")
    where = f"value0.T_imu_cam[{camera}]"
    pose = lists["T_imu_cam"]
    p = np.array([_number(path, where, pose, key) for key in ("px", "py", "pz")])
    q = np.array([_number(path, where, pose, key) for key in ("qx", "qy", "qz", "qw")])
    if np.linalg.norm(q) < 1e-9:
        raise DatasetFormatError(f"{path}: {where} has a zero quaternion")
    camera_model = KannalaBrandtCamera(fx, fy, cx, cy, (k1, k2, k3, k4), size[0], size[1])
    return camera_model, Rotation.from_quat(q / np.linalg.norm(q)).as_matrix(), p


def read_mocap_txt(path: str | Path) -> PoseTrajectory:
    """Read TUM-VIE's ``mocap_data.txt``: an optional header line, then
    ``t tx ty tz qx qy qz qw`` with ``t`` in microseconds."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: file not found") from None
    rows, numbers = [], []
    for number, line in enumerate(text, start=1):
        fields = line.replace(",", " ").split()
        if not fields or fields[0].startswith("#"):
            continue
        try:
            values = [float(v) for v in fields]
        except ValueError:
            if not rows and not numbers:  # the header line
                numbers.append(number)
                continue
            raise DatasetFormatError(
                f"{path}, line {number}: expected 8 numbers (t tx ty tz qx qy qz qw): "
                f"{line.strip()[:80]!r}"
            ) from None
        if len(values) != 8 or not np.all(np.isfinite(values)):
            raise DatasetFormatError(
                f"{path}, line {number}: expected 8 finite numbers (t tx ty tz qx qy qz qw), "
                f"got {len(values)}: {line.strip()[:80]!r}"
            )
        rows.append(values)
        numbers.append(number)
    if not rows:
        raise DatasetFormatError(f"{path}: no poses found")
    table = np.asarray(rows, dtype=np.float64)
    t_us = np.rint(table[:, 0]).astype(np.int64)
    if np.any(np.diff(t_us) <= 0):
        i = int(np.argmax(np.diff(t_us) <= 0)) + 1
        raise DatasetFormatError(
            f"{path}: pose {i + 1} has timestamp {t_us[i]} us, not after the previous one "
            "(timestamps must be strictly increasing)"
        )
    quat = table[:, 4:8]
    norms = np.linalg.norm(quat, axis=1)
    if np.any(norms < 1e-9):
        raise DatasetFormatError(
            f"{path}: pose {int(np.argmax(norms < 1e-9)) + 1} has a zero quaternion"
        )
    return PoseTrajectory(t_us, table[:, 1:4].copy(), quat / norms[:, None])


def find_tumvie_calibration(root: str | Path) -> Path:
    """``calibration.json`` / ``camera-calibration*.json`` in ``root``, else in its parent;
    ``FileNotFoundError`` naming the places (or the candidates, when there are several)."""
    root = Path(root)
    for folder in (root, root.parent):
        found = sorted({p for pattern in CALIBRATION_PATTERNS for p in folder.glob(pattern)})
        if len(found) == 1:
            return found[0]
        if len(found) > 1:
            raise FileNotFoundError(
                f"{folder}: several calibration files ({', '.join(p.name for p in found)}): "
                "TUM-VIE's A and B calibrations belong to different recording periods; choose "
                "the sequence's one (calibration=... or --camera-calibration FILE)"
            )
    raise FileNotFoundError(
        f"{root}: no TUM-VIE calibration (calibration.json or camera-calibration*.json) in the "
        f"sequence folder or in {root.parent}; pass calibration=... (--camera-calibration FILE)"
    )


class TUMVIESequence(H5EventsMixin):
    """One TUM-VIE sequence folder, one of its two event cameras (see the module docstring).

    Args:
        root: the sequence folder.
        side: ``"left"`` or ``"right"`` event camera.
        calibration: the Basalt calibration JSON; None = search
            (:func:`find_tumvie_calibration`).
        chunk_events: events per chunk when streaming.
    """

    #: REFERENCE gives no TUM-VIE threshold; evaluation falls back to its default.
    ransac_threshold_px: float | None = None
    has_depth = False
    has_sky_masks = False
    has_frames = False

    def __init__(
        self,
        root: str | Path,
        *,
        side: str = "left",
        calibration: str | Path | None = None,
        chunk_events: int = 1_000_000,
    ) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: TUM-VIE sequence folder not found")
        if side not in EVENT_CAMERA_INDEX:
            raise ValueError(f"TUMVIESequence: side must be 'left' or 'right', got {side!r}")
        if isinstance(chunk_events, bool) or not isinstance(chunk_events, int) or chunk_events < 1:
            raise ValueError(
                f"TUMVIESequence: chunk_events must be a positive integer, got {chunk_events!r}"
            )
        self.side = side
        self._calibration_arg = None if calibration is None else Path(calibration)
        self.chunk_events = chunk_events

    def __repr__(self) -> str:
        return f"TUMVIESequence({str(self.root)!r}, side={self.side!r})"

    @cached_property
    def events_path(self) -> Path:
        found = sorted(self.root.glob(f"*events_{self.side}.h5"))
        if len(found) != 1:
            what = "no" if not found else f"{len(found)}"
            raise FileNotFoundError(
                f"{self.root}: {what} '*-events_{self.side}.h5' file(s); expected exactly one"
            )
        return found[0]

    @cached_property
    def calibration_path(self) -> Path:
        if self._calibration_arg is not None:
            if not self._calibration_arg.is_file():
                raise FileNotFoundError(f"{self._calibration_arg}: calibration file not found")
            return self._calibration_arg
        return find_tumvie_calibration(self.root)

    @cached_property
    def _calibration(self) -> tuple[KannalaBrandtCamera, np.ndarray, np.ndarray]:
        return read_basalt_calibration(self.calibration_path, EVENT_CAMERA_INDEX[self.side])

    @property
    def calibration(self) -> KannalaBrandtCamera:
        """The event camera's Kannala-Brandt intrinsics."""
        return self._calibration[0]

    @property
    def width(self) -> int:
        return self.calibration.width

    @property
    def height(self) -> int:
        return self.calibration.height

    @property
    def groundtruth_path(self) -> Path:
        return self.root / "mocap_data.txt"

    @cached_property
    def imu_groundtruth(self) -> PoseTrajectory:
        """``T_world_imu`` as ``mocap_data.txt`` stores it."""
        return read_mocap_txt(self.groundtruth_path)

    @cached_property
    def groundtruth(self) -> PoseTrajectory:
        """Event-camera-to-world poses ``T_world_imu · T_imu_cam``."""
        imu = self.imu_groundtruth
        _, r_ic, p_ic = self._calibration
        r_wi = imu.rotation_matrices
        position = imu.position + np.einsum("nij,j->ni", r_wi, p_ic)
        quat = Rotation.from_matrix(r_wi @ r_ic).as_quat()
        return PoseTrajectory(imu.t_us.copy(), position, quat)

    def open_events(self) -> H5EventFile:
        """Open the event file for streaming (use as a context manager)."""
        return H5EventFile(
            self.events_path,
            TUMVIE_LAYOUT,
            width=self.width,
            height=self.height,
            chunk_events=self.chunk_events,
        )
