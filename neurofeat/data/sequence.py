"""Camera geometry shared by the readers, the simulator and the labeller.

Conventions (the ones ECD and EDS use):

* Camera frame as in OpenCV: ``x`` right, ``y`` down, ``z`` forward (optical axis).
* A pose is camera-to-world, ``T_wc = [R_wc | t_wc]``: a point ``X_c`` in the camera frame is at
  ``X_w = R_wc·X_c + t_wc`` in the world. ``position`` is ``t_wc`` (the camera centre in metres),
  ``quaternion`` is ``R_wc`` as ``(qx, qy, qz, qw)`` (scalar last, unit norm).
* Pixel coordinates ``(x, y)`` = (column, row); the centre of the top-left pixel is ``(0, 0)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

__all__ = ["CameraIntrinsics", "PoseTrajectory"]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics with the radial-tangential distortion of ECD's ``calib.txt``.

    Attributes:
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels (column, row).
        width, height: sensor size in pixels.
        distortion: ``(k1, k2, p1, p2, k3)``, OpenCV order; zeros for an ideal pinhole.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: tuple[float, float, float, float, float] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(
                    f"CameraIntrinsics.{name} must be a positive focal length, got {value}"
                )
        for name in ("cx", "cy"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(
                    f"CameraIntrinsics.{name} must be finite, got {getattr(self, name)}"
                )
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
                raise ValueError(
                    f"CameraIntrinsics.{name} must be a positive integer, got {value!r}"
                )
        if len(self.distortion) != 5:
            raise ValueError(
                f"CameraIntrinsics.distortion must be (k1, k2, p1, p2, k3), got {self.distortion!r}"
            )

    @property
    def matrix(self) -> np.ndarray:
        """``[3, 3]`` float64 camera matrix ``K``."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    @property
    def dist_coeffs(self) -> np.ndarray:
        """``[5]`` float64 distortion coefficients in OpenCV order."""
        return np.asarray(self.distortion, dtype=np.float64)


@dataclass(frozen=True)
class PoseTrajectory:
    """Time-stamped camera-to-world poses.

    Attributes:
        t_us: ``[N]`` int64 timestamps in microseconds, strictly increasing.
        position: ``[N, 3]`` float64 camera centres ``t_wc`` in metres.
        quaternion: ``[N, 4]`` float64 rotations ``R_wc`` as ``(qx, qy, qz, qw)``, unit norm.
    """

    t_us: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.t_us)
        if self.t_us.ndim != 1 or self.t_us.dtype != np.int64:
            raise TypeError(f"PoseTrajectory.t_us must be a 1-D int64 array, got {self.t_us.dtype}")
        if self.position.shape != (n, 3):
            raise ValueError(f"PoseTrajectory.position must be [{n}, 3], got {self.position.shape}")
        if self.quaternion.shape != (n, 4):
            raise ValueError(
                f"PoseTrajectory.quaternion must be [{n}, 4], got {self.quaternion.shape}"
            )
        if n > 1 and np.any(np.diff(self.t_us) <= 0):
            i = int(np.argmax(np.diff(self.t_us) <= 0))
            raise ValueError(
                f"PoseTrajectory.t_us must be strictly increasing; t_us[{i}]={self.t_us[i]} "
                f">= t_us[{i + 1}]={self.t_us[i + 1]}"
            )
        norms = np.linalg.norm(self.quaternion, axis=1)
        if n and np.any(np.abs(norms - 1.0) > 1e-3):
            i = int(np.argmax(np.abs(norms - 1.0)))
            raise ValueError(f"PoseTrajectory.quaternion[{i}] has norm {norms[i]:.6f}, expected 1")

    def __len__(self) -> int:
        return len(self.t_us)

    @property
    def rotation_matrices(self) -> np.ndarray:
        """``[N, 3, 3]`` rotation matrices ``R_wc``."""
        return Rotation.from_quat(self.quaternion).as_matrix()

    def interpolate(self, t_us: np.ndarray | int) -> PoseTrajectory:
        """Poses at ``t_us`` (linear in position, slerp in rotation), inside the covered range.

        Raises:
            ValueError: a requested time lies outside ``[t_us[0], t_us[-1]]``.
        """
        t_query = np.atleast_1d(np.asarray(t_us, dtype=np.int64))
        if len(self) < 2:
            raise ValueError("PoseTrajectory.interpolate needs at least two poses")
        outside = (t_query < self.t_us[0]) | (t_query > self.t_us[-1])
        if np.any(outside):
            bad = int(t_query[np.argmax(outside)])
            raise ValueError(
                f"t_us={bad} is outside the trajectory's range "
                f"[{int(self.t_us[0])}, {int(self.t_us[-1])}] µs"
            )
        tq = t_query.astype(np.float64)
        ts = self.t_us.astype(np.float64)
        position = np.stack([np.interp(tq, ts, self.position[:, k]) for k in range(3)], axis=1)
        rotation = Slerp(ts, Rotation.from_quat(self.quaternion))(tq)
        return PoseTrajectory(t_query, position, rotation.as_quat())

    def world_to_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """``(R_cw [N, 3, 3], t_cw [N, 3])``, the inverse poses: ``X_c = R_cw·X_w + t_cw``."""
        r_cw = np.transpose(self.rotation_matrices, (0, 2, 1))
        t_cw = -np.einsum("nij,nj->ni", r_cw, self.position)
        return r_cw, t_cw
