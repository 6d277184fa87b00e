"""Relative-pose evaluation of SuperEvent / E-S2Feat (paper Sec. IV, "Evaluation").

Protocol (SuperEvent's ``evaluate_pose_estimation.py``, followed by the paper):

1. **Pairs** (:func:`select_pairs`): from a reference pose, the later poses whose ground-truth
   relative rotation first reaches 1°, 2°, ..., 45° within 2 s.
2. **Relative pose** (:func:`estimate_relative_pose`): matched keypoints of the two views ->
   essential matrix by RANSAC (threshold 1.0 px on ECD, 3.0 px on EDS) -> ``cv2.recoverPose``.
3. **Error** (:func:`rotation_error_deg`): :math:`e = \\lVert \\operatorname{rotvec}(R_{est}
   R_{gt}^T) \\rVert` in degrees; a failed estimate counts as 180°.
4. **AUC** (:func:`pose_auc`): normalised area under the recall curve of the sorted errors up to
   5°, 10°, 20°.

Conventions
-----------
* Poses are numpy arrays ``[N, 8]`` with columns ``t, px, py, pz, qx, qy, qz, qw`` (time in
  seconds, position in metres, unit quaternion in scalar-last order), **camera-to-world**
  ``T_wc``: a point ``X_c`` in camera coordinates is ``X_w = R_wc X_c + p``. This is the layout of
  ECD's ``groundtruth.txt`` and EDS's ``stamped_groundtruth.txt``.
* The relative pose of a pair ``(a, b)`` maps camera-a coordinates to camera-b coordinates,
  ``X_b = R_ba X_a + t_ba`` with ``R_ba = R_wb^T R_wa`` and ``t_ba = R_wb^T (p_a - p_b)``. This is
  what ``cv2.recoverPose(E, pts_a, pts_b, K)`` returns (``t`` up to scale).
* Keypoints are pixel ``(x, y)`` = (column, row), as OpenCV takes them.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

__all__ = [
    "POSE_COLUMNS",
    "TimedPoses",
    "FAILURE_ERROR_DEG",
    "RelativePose",
    "PairMatches",
    "validate_poses",
    "relative_pose",
    "select_pairs",
    "estimate_relative_pose",
    "rotation_error_deg",
    "recall_curve",
    "pose_auc",
    "mean_pose_auc",
    "evaluate_pairs",
]


class TimedPoses(Protocol):
    """Anything with ``t_us`` ``[N]``, ``position`` ``[N, 3]``, ``quaternion`` ``[N, 4]`` (xyzw)."""

    t_us: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray


POSE_COLUMNS: tuple[str, ...] = ("t", "px", "py", "pz", "qx", "qy", "qz", "qw")
FAILURE_ERROR_DEG = 180.0
DEFAULT_AUC_THRESHOLDS_DEG: tuple[float, ...] = (5.0, 10.0, 20.0)


# --------------------------------------------------------------------------- poses


def validate_poses(poses: np.ndarray | TimedPoses, name: str = "poses") -> np.ndarray:
    """Check a ``[N, 8]`` pose array (``t, px, py, pz, qx, qy, qz, qw``) and return it as float64.

    Also accepts an object with ``t_us`` (microseconds), ``position`` ``[N, 3]`` and
    ``quaternion`` ``[N, 4]`` attributes (``neurofeat.data``'s ``PoseTrajectory``), converted to
    seconds. Raises ValueError for a wrong shape, non-finite values, zero quaternions or decreasing
    times. Quaternions are returned normalised.
    """
    if not isinstance(poses, np.ndarray) and all(
        hasattr(poses, k) for k in ("t_us", "position", "quaternion")
    ):
        t_s = np.asarray(poses.t_us, dtype=np.float64).reshape(-1, 1) * 1e-6
        position = np.asarray(poses.position, dtype=np.float64)
        quaternion = np.asarray(poses.quaternion, dtype=np.float64)
        try:
            poses = np.hstack([t_s, position, quaternion])
        except ValueError as exc:
            raise ValueError(f"{name}: t_us, position and quaternion lengths differ") from exc
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != len(POSE_COLUMNS):
        raise ValueError(
            f"{name} must have shape [N, 8] with columns {', '.join(POSE_COLUMNS)}, got {arr.shape}"
        )
    if not np.isfinite(arr).all():
        bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise ValueError(f"{name} row {bad} contains non-finite values: {arr[bad].tolist()}")
    qn = np.linalg.norm(arr[:, 4:8], axis=1)
    if (qn < 1e-9).any():
        bad = int(np.argmax(qn < 1e-9))
        raise ValueError(f"{name} row {bad} has a zero quaternion (qx, qy, qz, qw)")
    if arr.shape[0] > 1 and (np.diff(arr[:, 0]) < 0).any():
        bad = int(np.argmax(np.diff(arr[:, 0]) < 0)) + 1
        raise ValueError(
            f"{name} times must be non-decreasing; row {bad} has t={arr[bad, 0]} after "
            f"t={arr[bad - 1, 0]}"
        )
    out = arr.copy()
    out[:, 4:8] /= qn[:, None]
    return out


def relative_pose(pose_a: np.ndarray, pose_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Relative transform from camera a to camera b, given camera-to-world poses.

    .. math::

        R_{ba} = R_{wb}^T R_{wa}, \\qquad t_{ba} = R_{wb}^T (p_a - p_b),
        \\qquad X_b = R_{ba} X_a + t_{ba}.

    Args:
        pose_a, pose_b: ``[8]`` rows ``t, px, py, pz, qx, qy, qz, qw`` (or ``[7]`` without ``t``).

    Returns:
        ``(R_ba [3, 3], t_ba [3])``.
    """
    rows = []
    for name, p in (("pose_a", pose_a), ("pose_b", pose_b)):
        arr = np.asarray(p, dtype=np.float64).reshape(-1)
        if arr.shape[0] == 7:
            arr = np.concatenate([[0.0], arr])
        rows.append(validate_poses(arr[None], name)[0])
    a, b = rows
    r_wa = Rotation.from_quat(a[4:8]).as_matrix()
    r_wb = Rotation.from_quat(b[4:8]).as_matrix()
    return r_wb.T @ r_wa, r_wb.T @ (a[1:4] - b[1:4])


def select_pairs(
    poses: np.ndarray | TimedPoses,
    thresholds_deg: Sequence[float] | None = None,
    max_dt_s: float = 2.0,
    require_all_thresholds: bool = True,
    non_overlapping: bool = True,
) -> pd.DataFrame:
    """Evaluation pairs by ground-truth rotation (SuperEvent's protocol).

    From a reference pose ``i``, scan the later poses ``j`` with ``t_j - t_i <= max_dt_s``; for each
    threshold ``k`` (1°, 2°, ..., 45° by default) the pair ``(i, j)`` is the *first* ``j`` whose
    relative rotation angle ``|rotvec(R_wj^T R_wi)|`` is ``>= k``. Several thresholds reached at the
    same ``j`` give one pair (kept with the smallest threshold). SuperEvent's loop instead advances
    at most one threshold per pose, so after a jump of several degrees its later pairs come a few
    poses late; here each threshold gets its own first crossing.

    Args:
        poses: ``[N, 8]`` camera-to-world poses (see module docstring), time-ordered.
        thresholds_deg: increasing positive angles; default ``1, 2, ..., 45``.
        max_dt_s: time window after the reference, seconds (2.0).
        require_all_thresholds: as SuperEvent, use a reference only if the largest threshold is
            reached within the window; if False, keep the thresholds that are reached.
        non_overlapping: as SuperEvent, start the next reference after the last pose used by the
            previous one; if False, every pose is tried as a reference.

    Returns:
        DataFrame with one row per pair: ``ref``, ``query`` (row indices into ``poses``),
        ``threshold_deg``, ``angle_deg`` (ground-truth rotation of the pair), ``dt_s``.
    """
    arr = validate_poses(poses)
    thr = np.arange(1.0, 46.0) if thresholds_deg is None else np.asarray(thresholds_deg, float)
    if thr.ndim != 1 or thr.size == 0 or not np.isfinite(thr).all() or (thr <= 0).any():
        raise ValueError(f"thresholds_deg must be positive finite angles, got {thresholds_deg!r}")
    if (np.diff(thr) <= 0).any():
        raise ValueError(f"thresholds_deg must be strictly increasing, got {thr.tolist()}")
    if not (np.isfinite(max_dt_s) and max_dt_s > 0):
        raise ValueError(f"max_dt_s must be a positive number of seconds, got {max_dt_s!r}")
    t = arr[:, 0]
    rot = Rotation.from_quat(arr[:, 4:8])
    rows: list[tuple[int, int, float, float, float]] = []
    n = arr.shape[0]
    i = 0
    while i < n - 1:
        end = int(np.searchsorted(t, t[i] + max_dt_s, side="right"))
        if end <= i + 1:
            i += 1
            continue
        js = np.arange(i + 1, end)
        angles = np.degrees((rot[js].inv() * rot[i]).magnitude())
        # First index where the angle reaches each threshold: searchsorted on the running max.
        running = np.maximum.accumulate(angles)
        first = np.searchsorted(running, thr, side="left")  # len(js) where never reached
        reached = first < len(js)
        if require_all_thresholds and not reached.all():
            i += 1
            continue
        if not reached.any():
            i += 1
            continue
        seen: set[int] = set()
        for k, idx in zip(thr[reached], first[reached], strict=True):
            j = int(js[idx])
            if j in seen:
                continue
            seen.add(j)
            rows.append((i, j, float(k), float(angles[idx]), float(t[j] - t[i])))
        i = (max(seen) + 1) if non_overlapping else i + 1
    return pd.DataFrame(rows, columns=["ref", "query", "threshold_deg", "angle_deg", "dt_s"])


# --------------------------------------------------------------------------- estimation


@dataclass
class RelativePose:
    """Result of :func:`estimate_relative_pose`.

    Attributes:
        rotation: ``[3, 3]`` ``R_ba`` (camera a -> camera b), or None on failure.
        translation: ``[3]`` unit ``t_ba`` direction, or None on failure.
        inlier_mask: ``[M]`` bool, the matches that pass RANSAC and the cheirality check.
        num_inliers: ``inlier_mask.sum()``.
    """

    rotation: np.ndarray | None
    translation: np.ndarray | None
    inlier_mask: np.ndarray
    num_inliers: int

    @property
    def success(self) -> bool:
        return self.rotation is not None and self.num_inliers > 0


def _to_numpy(value: object) -> np.ndarray:
    """numpy view of an array-like; torch tensors (any device) are detached and copied to CPU."""
    if hasattr(value, "detach") and hasattr(value, "cpu"):
        value = value.detach().cpu().numpy()  # type: ignore[union-attr]
    return np.asarray(value)


def _as_points(value: object, name: str) -> np.ndarray:
    arr = _to_numpy(value).astype(np.float64)
    if arr.size == 0:
        return np.zeros((0, 2))
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape [M, 2] (pixel x, y), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains non-finite coordinates")
    return arr


def _check_camera(camera_matrix: object, dist_coeffs: object) -> tuple[np.ndarray, np.ndarray]:
    k = np.asarray(camera_matrix, dtype=np.float64)
    if k.shape != (3, 3) or not np.isfinite(k).all():
        raise ValueError(f"camera_matrix must be a finite 3x3 matrix, got shape {k.shape}")
    if not (k[0, 0] > 0 and k[1, 1] > 0 and np.allclose(k[2], [0, 0, 1])):
        raise ValueError(
            "camera_matrix must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got "
            f"{k.tolist()}"
        )
    if dist_coeffs is None:
        return k, np.zeros(0)
    d = np.asarray(dist_coeffs, dtype=np.float64).reshape(-1)
    if d.size not in (0, 4, 5, 8, 12, 14) or not np.isfinite(d).all():
        raise ValueError(
            "dist_coeffs must hold 4, 5, 8, 12 or 14 finite OpenCV coefficients "
            f"(k1 k2 p1 p2 [k3 ...]), got {d.size}: {d.tolist()}"
        )
    return k, d


def estimate_relative_pose(
    keypoints_a: np.ndarray,
    keypoints_b: np.ndarray,
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray | None = None,
    ransac_threshold_px: float = 1.0,
    confidence: float = 0.99999,
    seed: int | None = 0,
    max_depth_ratio: float = 50.0,
) -> RelativePose:
    """Relative pose of camera b w.r.t. camera a from matched keypoints.

    Points are first undistorted *into pixel coordinates of the same camera matrix*
    (``cv2.undistortPoints(..., P=K)``) when ``dist_coeffs`` is given, so that the RANSAC threshold
    stays in pixels; then ``cv2.findEssentialMat(..., cv2.RANSAC)`` and ``cv2.recoverPose`` (which
    may be handed several essential-matrix candidates; the one with most cheirality inliers wins).

    Args:
        keypoints_a, keypoints_b: ``[M, 2]`` pixel ``(x, y)``; row ``m`` of a matches row ``m``
            of b.
        camera_matrix: ``[3, 3]`` intrinsics ``K`` (both views).
        dist_coeffs: OpenCV distortion ``k1 k2 p1 p2 [k3 ...]`` or None (ECD's ``calib.txt``).
        ransac_threshold_px: max distance to the epipolar line, pixels (1.0 ECD, 3.0 EDS).
        confidence: RANSAC confidence.
        seed: seeds OpenCV's global RNG (``cv2.setRNGSeed``); None leaves it alone. Measured
            with OpenCV 4.x: ``findEssentialMat``'s RANSAC does not use that RNG (it starts its
            own at a fixed state on every call), so the same matches in the same order give the
            same pose whatever the seed; :func:`evaluate_pairs`'s ``ransac_draws`` re-draws
            the samples by reordering the matches.
        max_depth_ratio: ``distanceThresh`` of ``cv2.recoverPose``: triangulated points farther
            than this many baselines (``|t| = 1``) fail the cheirality check. 50 is OpenCV's
            default and what SuperEvent's evaluation uses; it makes nearly pure rotations (depth /
            baseline > 50, e.g. 2 cm of travel in front of a wall 2 m away) fail even on perfect
            matches. Raise it to score such pairs by their rotation.

    Returns:
        :class:`RelativePose`; fewer than 5 matches or a degenerate configuration give a failure
        (``rotation=None``), which :func:`rotation_error_deg` scores as 180°.
    """
    pa = _as_points(keypoints_a, "keypoints_a")
    pb = _as_points(keypoints_b, "keypoints_b")
    if pa.shape[0] != pb.shape[0]:
        raise ValueError(
            f"keypoints_a has {pa.shape[0]} points but keypoints_b has {pb.shape[0]}; "
            "pass the matched points row by row"
        )
    k, d = _check_camera(camera_matrix, dist_coeffs)
    if not (np.isfinite(ransac_threshold_px) and ransac_threshold_px > 0):
        raise ValueError(f"ransac_threshold_px must be > 0, got {ransac_threshold_px!r}")
    if not (0 < confidence < 1):
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    if not (np.isfinite(max_depth_ratio) and max_depth_ratio > 0):
        raise ValueError(f"max_depth_ratio must be > 0, got {max_depth_ratio!r}")
    m = pa.shape[0]
    failure = RelativePose(None, None, np.zeros(m, dtype=bool), 0)
    if m < 5:
        return failure
    if d.size and np.any(d != 0):
        pa = cv2.undistortPoints(pa.reshape(-1, 1, 2), k, d, P=k).reshape(-1, 2)
        pb = cv2.undistortPoints(pb.reshape(-1, 1, 2), k, d, P=k).reshape(-1, 2)
    if seed is not None:
        cv2.setRNGSeed(int(seed))
    try:
        e_mats, ransac_mask = cv2.findEssentialMat(
            pa, pb, k, method=cv2.RANSAC, prob=confidence, threshold=float(ransac_threshold_px)
        )
    except cv2.error:
        return failure
    if e_mats is None or ransac_mask is None or e_mats.shape[0] % 3 or e_mats.shape[1] != 3:
        return failure
    best: RelativePose = failure
    for e in np.split(e_mats, e_mats.shape[0] // 3):
        try:
            n_in, r, tvec, mask, _ = cv2.recoverPose(
                e, pa, pb, k, distanceThresh=float(max_depth_ratio), mask=ransac_mask.copy()
            )
        except cv2.error:
            continue
        if n_in > best.num_inliers:
            best = RelativePose(r.copy(), tvec.reshape(3).copy(), mask.reshape(-1) > 0, int(n_in))
    return best


def rotation_error_deg(rotation_est: np.ndarray | None, rotation_gt: np.ndarray) -> float:
    """Angle of the rotation ``R_est R_gt^T`` in degrees; 180° if ``rotation_est`` is None.

    .. math:: e = \\lVert \\operatorname{rotvec}(R_{est} R_{gt}^T) \\rVert \\cdot 180 / \\pi
    """
    r_gt = np.asarray(rotation_gt, dtype=np.float64)
    if r_gt.shape != (3, 3):
        raise ValueError(f"rotation_gt must be 3x3, got {r_gt.shape}")
    if rotation_est is None:
        return FAILURE_ERROR_DEG
    r_est = np.asarray(rotation_est, dtype=np.float64)
    if r_est.shape != (3, 3):
        raise ValueError(f"rotation_est must be 3x3 or None, got {r_est.shape}")
    return float(np.degrees(Rotation.from_matrix(r_est @ r_gt.T).magnitude()))


# --------------------------------------------------------------------------- AUC


def _check_errors(errors: object) -> np.ndarray:
    arr = np.asarray(errors, dtype=np.float64).reshape(-1)
    if arr.size == 0:
        raise ValueError("errors is empty: the AUC needs at least one pair")
    if not np.isfinite(arr).all() or (arr < 0).any():
        raise ValueError(
            "errors must be finite and >= 0 degrees (score failures as 180), got "
            f"min={np.nanmin(arr) if np.isfinite(arr).any() else arr[0]}"
        )
    return arr


def recall_curve(errors: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The recall curve the AUC integrates: ``(0, e_(1), ..., e_(n))`` vs ``(0, 1/n, ..., 1)``.

    Returns ``(errors_sorted [n+1], recall [n+1])`` with ``(0, 0)`` prepended.
    """
    arr = np.sort(_check_errors(errors))
    n = arr.size
    return np.concatenate([[0.0], arr]), np.concatenate([[0.0], np.arange(1, n + 1) / n])


def pose_auc(
    errors: Sequence[float] | np.ndarray,
    thresholds_deg: Sequence[float] = DEFAULT_AUC_THRESHOLDS_DEG,
) -> dict[float, float]:
    """Normalised area under the recall curve up to each threshold (SuperGlue's ``pose_auc``).

    .. math::

        \\mathrm{AUC}@\\tau = \\frac{1}{\\tau} \\int_0^{\\tau} r(e)\\, de,

    with ``r`` the piecewise-linear curve through ``(0, 0)`` and ``(e_(i), i / n)`` for the sorted
    errors, held flat from the last error below ``τ`` up to ``τ`` (trapezoid rule). Values in
    ``[0, 1]``; multiply by 100 for the paper's percentages.

    Returns:
        ``{threshold: auc}``.
    """
    x, y = recall_curve(errors)
    out: dict[float, float] = {}
    for tau in thresholds_deg:
        tau = float(tau)
        if not (np.isfinite(tau) and tau > 0):
            raise ValueError(f"thresholds_deg must be positive, got {tau!r}")
        last = int(np.searchsorted(x, tau))  # x[:last] < tau
        xs = np.concatenate([x[:last], [tau]])
        ys = np.concatenate([y[:last], [y[last - 1]]])
        out[tau] = float(np.trapezoid(ys, xs) / tau)
    return out


def mean_pose_auc(
    table: pd.DataFrame, thresholds_deg: Sequence[float] = DEFAULT_AUC_THRESHOLDS_DEG
) -> dict[float, float]:
    """:func:`pose_auc` of a per-pair table's ``rotation_error_deg``; with several RANSAC draws
    per pair (``ransac_draw``), the mean of the draws' AUCs. (Pooling the draws' errors into one
    curve is not the same: the trapezoid rule scores repeated errors lower.)"""
    if "ransac_draw" not in table.columns or table["ransac_draw"].nunique() < 2:
        return pose_auc(table["rotation_error_deg"].to_numpy(), thresholds_deg)
    per_draw = [pose_auc(g["rotation_error_deg"].to_numpy(), thresholds_deg)
                for _, g in table.groupby("ransac_draw", sort=True)]  # fmt: skip
    return {t: float(np.mean([a[t] for a in per_draw])) for t in per_draw[0]}


# --------------------------------------------------------------------------- evaluation


@dataclass
class PairMatches:
    """Keypoints and matches of one evaluation pair (from the learned or the classical pipeline).

    Attributes:
        ref, query: row indices of the two views in the pose array.
        keypoints_a, keypoints_b: ``[Na, 2]``, ``[Nb, 2]`` pixel ``(x, y)`` (numpy, or torch
            tensors such as ``neurofeat.features.keypoints.Keypoints.xy``).
        matches: ``[M, 2]`` int, ``(index into keypoints_a, index into keypoints_b)`` (numpy or
            torch, e.g. ``neurofeat.features.matching.mutual_nearest_neighbours``).
    """

    ref: int
    query: int
    keypoints_a: np.ndarray
    keypoints_b: np.ndarray
    matches: np.ndarray

    def matched_points(self) -> tuple[np.ndarray, np.ndarray]:
        """``([M, 2], [M, 2])`` matched pixel coordinates in views a and b."""
        ka = _as_points(self.keypoints_a, "keypoints_a")
        kb = _as_points(self.keypoints_b, "keypoints_b")
        mt = _to_numpy(self.matches)
        if mt.size == 0:
            return np.zeros((0, 2)), np.zeros((0, 2))
        if mt.ndim != 2 or mt.shape[1] != 2 or not np.issubdtype(mt.dtype, np.integer):
            raise ValueError(
                f"pair ({self.ref}, {self.query}): matches must be an int array [M, 2], "
                f"got {mt.dtype} {mt.shape}"
            )
        if mt.min() < 0 or mt[:, 0].max() >= len(ka) or mt[:, 1].max() >= len(kb):
            raise ValueError(
                f"pair ({self.ref}, {self.query}): match indices out of range for "
                f"{len(ka)} / {len(kb)} keypoints"
            )
        return ka[mt[:, 0]], kb[mt[:, 1]]


def evaluate_pairs(
    pairs: Iterable[PairMatches],
    poses: np.ndarray | TimedPoses,
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray | None = None,
    ransac_threshold_px: float = 1.0,
    auc_thresholds_deg: Sequence[float] = DEFAULT_AUC_THRESHOLDS_DEG,
    confidence: float = 0.99999,
    seed: int | None = 0,
    max_depth_ratio: float = 50.0,
    ransac_draws: int = 1,
) -> tuple[pd.DataFrame, dict[str, float]]:
    """Relative pose, rotation error and inlier ratio of every pair, and the AUCs.

    Args:
        pairs: :class:`PairMatches` per pair (``ref``/``query`` index ``poses``).
        poses: ``[N, 8]`` camera-to-world ground truth.
        camera_matrix, dist_coeffs, ransac_threshold_px, confidence, seed, max_depth_ratio: see
            :func:`estimate_relative_pose`.
        auc_thresholds_deg: AUC thresholds (5, 10, 20).
        ransac_draws: RANSAC runs per pair: draw 0 on the matches as given (SuperEvent's
            protocol), draw ``d`` on them in an order seeded by ``(seed, d)``. RANSAC's minimal
            samples follow the matches, so any change of the matches (one flipped spike count)
            re-draws them, and a pair's error can move by degrees; the AUC of ``K`` draws is
            the mean of the per-draw AUCs (:func:`mean_pose_auc`), whose RANSAC variance falls
            as ``1 / K``.

    Returns:
        ``(table, summary)``. ``table`` has one row per pair and draw: ``ref``, ``query``,
        ``ransac_draw``, ``dt_s``,
        ``gt_angle_deg``, ``num_keypoints_a``, ``num_keypoints_b``, ``num_matches``,
        ``num_inliers``, ``inlier_ratio`` (inliers / matches, 0 without matches), ``success``,
        ``rotation_error_deg`` (180 on failure). ``summary`` has ``"auc@5"`` etc. (fractions in
        [0, 1]), ``"mean_inlier_ratio"``, ``"improved_ratio"`` (SuperEvent's share of pairs whose
        error is below the ground-truth rotation itself), ``"failure_ratio"`` and ``"num_pairs"``.
    """
    arr = validate_poses(poses)
    k, d = _check_camera(camera_matrix, dist_coeffs)
    if isinstance(ransac_draws, bool) or not isinstance(ransac_draws, int) or ransac_draws < 1:
        raise ValueError(f"ransac_draws must be a positive int, got {ransac_draws!r}")
    rows = []
    for pair in pairs:
        if not isinstance(pair, PairMatches):
            raise TypeError(f"pairs must hold PairMatches, got {type(pair).__name__}")
        for name, idx in (("ref", pair.ref), ("query", pair.query)):
            if not (0 <= int(idx) < arr.shape[0]):
                raise ValueError(f"pair {name} index {idx} is outside the {arr.shape[0]} poses")
        pa, pb = pair.matched_points()
        r_gt, _ = relative_pose(arr[pair.ref], arr[pair.query])
        n_match = int(pa.shape[0])
        common = {  # the pair's own columns, the same for every draw
            "ref": int(pair.ref),
            "query": int(pair.query),
            "dt_s": float(arr[pair.query, 0] - arr[pair.ref, 0]),
            "gt_angle_deg": float(np.degrees(Rotation.from_matrix(r_gt).magnitude())),
            "num_keypoints_a": int(len(_as_points(pair.keypoints_a, "keypoints_a"))),
            "num_keypoints_b": int(len(_as_points(pair.keypoints_b, "keypoints_b"))),
            "num_matches": n_match,
        }
        for draw in range(ransac_draws):
            # OpenCV's RANSAC draws its samples from an RNG of its own that no seed reaches
            # (cv2.setRNGSeed leaves it alone): draw d > 0 hands it the matches in an order
            # seeded by (seed, d), which re-draws its minimal samples; draw 0 is the given order
            order = (
                np.random.default_rng([seed or 0, draw]).permutation(len(pa))
                if draw
                else slice(None)
            )
            est = estimate_relative_pose(
                pa[order], pb[order], k, d if d.size else None, ransac_threshold_px, confidence,
                seed, max_depth_ratio,
            )  # fmt: skip
            rows.append(
                {
                    **common,
                    "ransac_draw": draw,
                    "num_inliers": int(est.num_inliers),
                    "inlier_ratio": est.num_inliers / n_match if n_match else 0.0,
                    "success": bool(est.success),
                    "rotation_error_deg": rotation_error_deg(
                        est.rotation if est.success else None, r_gt
                    ),
                }
            )
    table = pd.DataFrame(
        rows,
        columns=[
            "ref",
            "query",
            "ransac_draw",
            "dt_s",
            "gt_angle_deg",
            "num_keypoints_a",
            "num_keypoints_b",
            "num_matches",
            "num_inliers",
            "inlier_ratio",
            "success",
            "rotation_error_deg",
        ],
    )
    if table.empty:
        raise ValueError("pairs is empty: nothing to evaluate")
    summary: dict[str, float] = {
        f"auc@{tau:g}": v for tau, v in mean_pose_auc(table, auc_thresholds_deg).items()
    }
    summary["mean_inlier_ratio"] = float(table["inlier_ratio"].mean())
    summary["improved_ratio"] = float((table["rotation_error_deg"] < table["gt_angle_deg"]).mean())
    summary["failure_ratio"] = float((~table["success"]).mean())
    summary["num_pairs"] = float(len(table) // ransac_draws)
    return table, summary
