"""Supervision labels: keypoints per frame, matches between frame pairs, semantic masks.

The paper makes its pseudo-labels with SuperPoint + SuperGlue (keypoints, matches) and ODISE
(semantic masks); those weights are not available here. This module gives

* a **file interface** (:class:`LabelStore`), so labels made elsewhere can be plugged in::

      <root>/keypoints/<frame:08d>.npz          xy [K, 2] float (x = column, y = row),
                                                score [K] float (optional)
      <root>/matches/<f0:08d>_<f1:08d>.npz      xy0 [M, 2], xy1 [M, 2] float, score [M] (optional)
      <root>/semantic/<frame:08d>.npz           mask [H, W] uint8/bool, 1 = geometrically
                                                unreliable (sky), 0 = reliable

  ``frame`` is the index of the frame in the sequence (the line of ECD's ``images.txt``). Files
  are written atomically and read back with ``allow_pickle=False``; every field is validated.
* a **built-in labeller without weights** (:class:`ClassicalLabeller`): Shi–Tomasi corners
  (``cv2.goodFeaturesToTrack``) on the frames; matches verified by ground-truth geometry when
  depth and poses are known (the simulator), otherwise by SIFT descriptors + mutual nearest
  neighbours + RANSAC (``cv2.findEssentialMat`` with intrinsics, ``cv2.findFundamentalMat``
  without). The semantic label is the simulator's sky mask or a mask the user supplies.
"""

from __future__ import annotations

import re
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from neurofeat.atomic import atomic_savez

from .events import DatasetFormatError
from .sequence import CameraIntrinsics

__all__ = [
    "ClassicalLabeller",
    "KeypointLabels",
    "LabelStore",
    "LabellerConfig",
    "MatchLabels",
    "detect_corners",
    "match_by_geometry",
    "match_by_ransac",
    "project_with_depth",
]


def _as_xy(name: str, value: np.ndarray) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiu":
        raise TypeError(f"{name} must be numeric, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape [N, 2] (x = column, y = row), got {arr.shape}")
    arr = arr.astype(np.float32)
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains non-finite coordinates")
    return arr


def _as_score(name: str, value: np.ndarray | None, n: int) -> np.ndarray | None:
    if value is None:
        return None
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiu" or arr.shape != (n,):
        raise ValueError(
            f"{name} must be a numeric array of shape [{n}], got {arr.dtype} {arr.shape}"
        )
    return arr.astype(np.float32)


@dataclass(frozen=True)
class KeypointLabels:
    """Keypoints of one frame.

    Attributes:
        xy: ``[K, 2]`` float32 pixel coordinates (x = column, y = row).
        score: ``[K]`` float32 detector scores, or None.
    """

    xy: np.ndarray
    score: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "xy", _as_xy("KeypointLabels.xy", self.xy))
        object.__setattr__(
            self, "score", _as_score("KeypointLabels.score", self.score, len(self.xy))
        )

    def __len__(self) -> int:
        return len(self.xy)


@dataclass(frozen=True)
class MatchLabels:
    """Correspondences between frames ``frame0`` and ``frame1``.

    Attributes:
        frame0, frame1: frame indices.
        xy0, xy1: ``[M, 2]`` float32 matched pixel coordinates (x = column, y = row).
        score: ``[M]`` float32 match confidences, or None.
    """

    frame0: int
    frame1: int
    xy0: np.ndarray
    xy1: np.ndarray
    score: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("frame0", "frame1"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(
                    f"MatchLabels.{name} must be a non-negative integer, got {value!r}"
                )
            object.__setattr__(self, name, int(value))
        xy0, xy1 = _as_xy("MatchLabels.xy0", self.xy0), _as_xy("MatchLabels.xy1", self.xy1)
        if len(xy0) != len(xy1):
            raise ValueError(f"MatchLabels.xy0 has {len(xy0)} points but xy1 has {len(xy1)}")
        object.__setattr__(self, "xy0", xy0)
        object.__setattr__(self, "xy1", xy1)
        object.__setattr__(self, "score", _as_score("MatchLabels.score", self.score, len(xy0)))

    def __len__(self) -> int:
        return len(self.xy0)


# ----- storage ----------------------------------------------------------------------------------
def _check_frame(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"{name} must be a non-negative integer frame index, got {value!r}")
    return int(value)


class LabelStore:
    """Labels of one sequence, one ``.npz`` file per frame or pair (layout in the module doc).

    Args:
        root: the label folder (created on the first save).
        image_hw: ``(height, width)``; when given, loaded keypoints must lie inside the image
            and masks must have this size.
    """

    def __init__(self, root: str | Path, image_hw: tuple[int, int] | None = None) -> None:
        self.root = Path(root)
        self.image_hw = None if image_hw is None else (int(image_hw[0]), int(image_hw[1]))

    def __repr__(self) -> str:
        return f"LabelStore({str(self.root)!r}, image_hw={self.image_hw})"

    def keypoints_path(self, frame: int) -> Path:
        return self.root / "keypoints" / f"{_check_frame('frame', frame):08d}.npz"

    def matches_path(self, frame0: int, frame1: int) -> Path:
        f0, f1 = _check_frame("frame0", frame0), _check_frame("frame1", frame1)
        return self.root / "matches" / f"{f0:08d}_{f1:08d}.npz"

    def semantic_path(self, frame: int) -> Path:
        return self.root / "semantic" / f"{_check_frame('frame', frame):08d}.npz"

    # -- writing
    def save_keypoints(self, frame: int, labels: KeypointLabels) -> Path:
        arrays = {"xy": labels.xy}
        if labels.score is not None:
            arrays["score"] = labels.score
        return atomic_savez(self.keypoints_path(frame), **arrays)

    def save_matches(self, labels: MatchLabels) -> Path:
        arrays = {"xy0": labels.xy0, "xy1": labels.xy1}
        if labels.score is not None:
            arrays["score"] = labels.score
        return atomic_savez(self.matches_path(labels.frame0, labels.frame1), **arrays)

    def save_semantic(self, frame: int, mask: np.ndarray) -> Path:
        """Save a binary mask (True/1 = geometrically unreliable, e.g. sky)."""
        mask = np.asarray(mask)
        if mask.ndim != 2 or not np.isin(mask, (0, 1)).all():
            raise ValueError(
                f"semantic mask must be a binary [H, W] array, got {mask.dtype} {mask.shape}"
            )
        return atomic_savez(self.semantic_path(frame), mask=mask.astype(np.uint8))

    # -- reading
    def _load(self, path: Path, required: tuple[str, ...], optional: tuple[str, ...]) -> dict:
        if not path.is_file():
            raise FileNotFoundError(f"{path}: label file not found")
        try:
            with np.load(path, allow_pickle=False) as data:
                keys = set(data.files)
                missing = [k for k in required if k not in keys]
                if missing:
                    raise DatasetFormatError(
                        f"{path}: missing field(s) {missing}; expected {list(required)}"
                        + (f" and optionally {list(optional)}" if optional else "")
                        + f", found {sorted(keys)}"
                    )
                return {k: data[k] for k in (*required, *optional) if k in keys}
        except (zipfile.BadZipFile, OSError, EOFError) as err:
            raise DatasetFormatError(f"{path}: not a readable .npz file ({err})") from None
        except ValueError as err:  # object arrays refused by allow_pickle=False, bad headers
            raise DatasetFormatError(f"{path}: invalid array data ({err})") from None

    def _check_inside(self, path: Path, field: str, xy: np.ndarray) -> None:
        if self.image_hw is None or len(xy) == 0:
            return
        height, width = self.image_hw
        bad = (
            (xy[:, 0] < -0.5)
            | (xy[:, 0] > width - 0.5)
            | (xy[:, 1] < -0.5)
            | (xy[:, 1] > height - 0.5)
        )
        if bad.any():
            i = int(np.argmax(bad))
            raise DatasetFormatError(
                f"{path}: field '{field}' row {i} = {xy[i].tolist()} lies outside the "
                f"{width}x{height} image"
            )

    def _convert(self, path: Path, build, **fields):
        try:
            return build(**fields)
        except (TypeError, ValueError) as err:
            raise DatasetFormatError(f"{path}: {err}") from None

    def load_keypoints(self, frame: int) -> KeypointLabels:
        path = self.keypoints_path(frame)
        data = self._load(path, ("xy",), ("score",))
        labels = self._convert(path, KeypointLabels, xy=data["xy"], score=data.get("score"))
        self._check_inside(path, "xy", labels.xy)
        return labels

    def load_matches(self, frame0: int, frame1: int) -> MatchLabels:
        path = self.matches_path(frame0, frame1)
        data = self._load(path, ("xy0", "xy1"), ("score",))
        labels = self._convert(
            path, MatchLabels, frame0=frame0, frame1=frame1,
            xy0=data["xy0"], xy1=data["xy1"], score=data.get("score"),
        )  # fmt: skip
        self._check_inside(path, "xy0", labels.xy0)
        self._check_inside(path, "xy1", labels.xy1)
        return labels

    def load_semantic(self, frame: int) -> np.ndarray:
        """``[H, W]`` bool mask, True = geometrically unreliable."""
        path = self.semantic_path(frame)
        mask = self._load(path, ("mask",), ())["mask"]
        if mask.ndim != 2 or mask.dtype.kind not in "biu" or not np.isin(mask, (0, 1)).all():
            raise DatasetFormatError(
                f"{path}: field 'mask' must be a binary [H, W] array, got {mask.dtype} {mask.shape}"
            )
        if self.image_hw is not None and mask.shape != self.image_hw:
            raise DatasetFormatError(
                f"{path}: field 'mask' has shape {mask.shape}, expected {self.image_hw}"
            )
        return mask.astype(bool)

    # -- listing
    def _indices(self, folder: str, pattern: str) -> list[tuple[int, ...]]:
        base = self.root / folder
        if not base.is_dir():
            return []
        regex = re.compile(pattern)
        found = []
        for path in base.iterdir():
            match = regex.fullmatch(path.name)
            if match:
                found.append(tuple(int(g) for g in match.groups()))
        return sorted(found)

    def keypoint_frames(self) -> list[int]:
        return [i for (i,) in self._indices("keypoints", r"(\d{8})\.npz")]

    def match_pairs(self) -> list[tuple[int, int]]:
        return [(a, b) for a, b in self._indices("matches", r"(\d{8})_(\d{8})\.npz")]

    def semantic_frames(self) -> list[int]:
        return [i for (i,) in self._indices("semantic", r"(\d{8})\.npz")]


# ----- built-in labeller ------------------------------------------------------------------------
@dataclass(frozen=True)
class LabellerConfig:
    """Settings of :class:`ClassicalLabeller`.

    Attributes:
        max_corners, quality_level, min_distance_px, block_size: ``cv2.goodFeaturesToTrack``.
        exclude_sky: do not detect keypoints inside the semantic (sky) mask.
        match_radius_px: a geometric match needs the reprojected keypoint within this distance.
        depth_tolerance: relative depth disagreement above which a reprojection is occluded.
        ransac_threshold_px: RANSAC threshold for the epipolar check (no geometry).
        sift_ratio: Lowe ratio for the descriptor matches (no geometry).
        pair_gaps: default pairs are ``(i, i + gap)`` for each gap.
    """

    max_corners: int = 300
    quality_level: float = 0.01
    min_distance_px: float = 5.0
    block_size: int = 3
    exclude_sky: bool = True
    match_radius_px: float = 2.0
    depth_tolerance: float = 0.05
    ransac_threshold_px: float = 1.0
    sift_ratio: float = 0.8
    pair_gaps: tuple[int, ...] = (1, 2)

    def __post_init__(self) -> None:
        if self.max_corners < 1:
            raise ValueError(f"LabellerConfig.max_corners must be >= 1, got {self.max_corners}")
        if not 0 < self.quality_level < 1:
            raise ValueError(
                f"LabellerConfig.quality_level must be in (0, 1), got {self.quality_level}"
            )
        for name in (
            "min_distance_px",
            "match_radius_px",
            "depth_tolerance",
            "ransac_threshold_px",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(
                    f"LabellerConfig.{name} must be positive, got {getattr(self, name)}"
                )
        if not 0 < self.sift_ratio <= 1:
            raise ValueError(f"LabellerConfig.sift_ratio must be in (0, 1], got {self.sift_ratio}")
        if not self.pair_gaps or any(g < 1 for g in self.pair_gaps):
            raise ValueError(f"LabellerConfig.pair_gaps must be positive, got {self.pair_gaps}")


def _check_frame_image(name: str, frame: np.ndarray) -> np.ndarray:
    frame = np.asarray(frame)
    if frame.ndim != 2 or frame.dtype != np.uint8:
        raise ValueError(
            f"{name} must be a [H, W] uint8 grayscale image, got {frame.dtype} {frame.shape}"
        )
    return frame


def detect_corners(
    frame: np.ndarray, config: LabellerConfig, exclude_mask: np.ndarray | None = None
) -> KeypointLabels:
    """Shi–Tomasi corners of a ``[H, W]`` uint8 frame; score = the minimum eigenvalue there.

    ``exclude_mask`` (``[H, W]`` bool, True = excluded) is dilated by ``block_size`` so that no
    corner sits on the boundary of the excluded region.
    """
    frame = _check_frame_image("frame", frame)
    mask = None
    if exclude_mask is not None:
        if exclude_mask.shape != frame.shape:
            raise ValueError(f"exclude_mask has shape {exclude_mask.shape}, frame {frame.shape}")
        kernel = np.ones((2 * config.block_size + 1,) * 2, np.uint8)
        mask = (cv2.dilate(exclude_mask.astype(np.uint8), kernel) == 0).astype(np.uint8) * 255
    corners = cv2.goodFeaturesToTrack(
        frame,
        maxCorners=config.max_corners,
        qualityLevel=config.quality_level,
        minDistance=config.min_distance_px,
        mask=mask,
        blockSize=config.block_size,
    )
    if corners is None:
        return KeypointLabels(np.zeros((0, 2), np.float32), np.zeros(0, np.float32))
    xy = corners.reshape(-1, 2)
    eig = cv2.cornerMinEigenVal(frame, config.block_size)
    cols = np.clip(np.rint(xy[:, 0]).astype(int), 0, frame.shape[1] - 1)
    rows = np.clip(np.rint(xy[:, 1]).astype(int), 0, frame.shape[0] - 1)
    return KeypointLabels(xy, eig[rows, cols])


def project_with_depth(
    xy0: np.ndarray,
    depth0: np.ndarray,
    pose0: tuple[np.ndarray, np.ndarray],
    pose1: tuple[np.ndarray, np.ndarray],
    intrinsics: CameraIntrinsics,
) -> tuple[np.ndarray, np.ndarray]:
    """Project pixels of frame 0 into frame 1 with frame 0's depth.

    Args:
        xy0: ``[N, 2]`` pixels (x = column, y = row) in frame 0.
        depth0: ``[H, W]`` z-depth of frame 0 (metres), read at the nearest pixel.
        pose0, pose1: camera-to-world ``(R_wc [3, 3], t_wc [3])`` of the two frames.
        intrinsics: pinhole intrinsics (distortion ignored: simulated frames have none).

    Returns:
        ``(xy1 [N, 2], z1 [N])``: pixel coordinates and z-depth in frame 1.
    """
    xy0 = _as_xy("xy0", xy0).astype(np.float64)
    k = intrinsics
    cols = np.clip(np.rint(xy0[:, 0]).astype(int), 0, depth0.shape[1] - 1)
    rows = np.clip(np.rint(xy0[:, 1]).astype(int), 0, depth0.shape[0] - 1)
    z0 = depth0[rows, cols].astype(np.float64)
    p_c0 = np.stack([(xy0[:, 0] - k.cx) / k.fx * z0, (xy0[:, 1] - k.cy) / k.fy * z0, z0], axis=1)
    r0, t0 = pose0
    r1, t1 = pose1
    p_w = p_c0 @ np.asarray(r0).T + np.asarray(t0)
    p_c1 = (p_w - np.asarray(t1)) @ np.asarray(r1)
    z1 = p_c1[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy1 = np.stack([k.fx * p_c1[:, 0] / z1 + k.cx, k.fy * p_c1[:, 1] / z1 + k.cy], axis=1)
    return xy1, z1


def _nearest_depth(depth: np.ndarray, xy: np.ndarray) -> np.ndarray:
    cols = np.clip(np.rint(xy[:, 0]).astype(int), 0, depth.shape[1] - 1)
    rows = np.clip(np.rint(xy[:, 1]).astype(int), 0, depth.shape[0] - 1)
    return depth[rows, cols].astype(np.float64)


def match_by_geometry(
    frame0: int,
    frame1: int,
    kp0: KeypointLabels,
    kp1: KeypointLabels,
    depth0: np.ndarray,
    depth1: np.ndarray,
    pose0: tuple[np.ndarray, np.ndarray],
    pose1: tuple[np.ndarray, np.ndarray],
    intrinsics: CameraIntrinsics,
    *,
    radius_px: float = 2.0,
    depth_tolerance: float = 0.05,
) -> MatchLabels:
    """Match keypoints whose ground-truth reprojections agree, in both directions.

    A pair ``(i, j)`` is kept when keypoint ``i`` of frame 0, reprojected with depth0, is visible
    in frame 1 (in the image, in front, not occluded: its depth agrees with depth1 within
    ``depth_tolerance``) and lands within ``radius_px`` of keypoint ``j``, ``j`` is its nearest
    keypoint, and keypoint ``j`` reprojected back into frame 0 has ``i`` as its nearest keypoint
    within ``radius_px`` (mutual). Score: ``1 - error / radius_px``.
    """
    width, height = intrinsics.width, intrinsics.height
    empty = MatchLabels(frame0, frame1, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
    if len(kp0) == 0 or len(kp1) == 0:
        return empty

    def visible(xy: np.ndarray, z: np.ndarray, depth: np.ndarray) -> np.ndarray:
        inside = (xy[:, 0] >= -0.5) & (xy[:, 0] <= width - 0.5) & (xy[:, 1] >= -0.5)
        inside &= (xy[:, 1] <= height - 0.5) & (z > 0) & np.isfinite(xy).all(axis=1)
        ok = np.zeros(len(xy), dtype=bool)
        d = _nearest_depth(depth, np.where(inside[:, None], xy, 0.0))
        ok[inside] = np.abs(d[inside] - z[inside]) <= depth_tolerance * z[inside]
        return ok

    xy01, z01 = project_with_depth(kp0.xy, depth0, pose0, pose1, intrinsics)
    xy10, z10 = project_with_depth(kp1.xy, depth1, pose1, pose0, intrinsics)
    vis0, vis1 = visible(xy01, z01, depth1), visible(xy10, z10, depth0)
    dist01, nn01 = cKDTree(kp1.xy).query(np.where(vis0[:, None], xy01, -1e6), k=1)
    dist10, nn10 = cKDTree(kp0.xy).query(np.where(vis1[:, None], xy10, -1e6), k=1)
    i = np.flatnonzero(vis0 & (dist01 <= radius_px))
    j = nn01[i]
    keep = vis1[j] & (dist10[j] <= radius_px) & (nn10[j] == i)
    i, j = i[keep], j[keep]
    if i.size == 0:
        return empty
    return MatchLabels(frame0, frame1, kp0.xy[i], kp1.xy[j], 1.0 - dist01[i] / radius_px)


def match_by_ransac(
    frame0: int,
    frame1: int,
    image0: np.ndarray,
    image1: np.ndarray,
    kp0: KeypointLabels,
    kp1: KeypointLabels,
    intrinsics: CameraIntrinsics | None = None,
    *,
    threshold_px: float = 1.0,
    ratio: float = 0.8,
    keypoint_size_px: float = 12.0,
) -> MatchLabels:
    """Match keypoints of two real frames: SIFT descriptors at the keypoints, Lowe ratio test,
    mutual nearest neighbours, then the RANSAC inliers of ``cv2.findEssentialMat`` (with
    intrinsics) or ``cv2.findFundamentalMat`` (without). Score: the descriptor ratio margin."""
    image0 = _check_frame_image("image0", image0)
    image1 = _check_frame_image("image1", image1)
    empty = MatchLabels(frame0, frame1, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
    if len(kp0) < 8 or len(kp1) < 8:
        return empty
    sift = cv2.SIFT_create()

    def describe(image: np.ndarray, kp: KeypointLabels) -> tuple[np.ndarray, np.ndarray]:
        cv_kp = [cv2.KeyPoint(float(x), float(y), keypoint_size_px) for x, y in kp.xy]
        cv_kp, desc = sift.compute(image, cv_kp)
        xy = np.array([k.pt for k in cv_kp], dtype=np.float32).reshape(-1, 2)
        return xy, desc

    xy0, d0 = describe(image0, kp0)
    xy1, d1 = describe(image1, kp1)
    if d0 is None or d1 is None or len(d0) < 8 or len(d1) < 8:
        return empty
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    forward = matcher.knnMatch(d0, d1, k=2)
    backward = {m[0].queryIdx: m[0].trainIdx for m in matcher.knnMatch(d1, d0, k=1) if m}
    pairs, margins = [], []
    for m in forward:
        if len(m) < 2:
            continue
        best, second = m
        if best.distance < ratio * second.distance and backward.get(best.trainIdx) == best.queryIdx:
            pairs.append((best.queryIdx, best.trainIdx))
            margins.append(1.0 - best.distance / max(second.distance, 1e-9))
    if len(pairs) < 8:
        return empty
    idx = np.asarray(pairs)
    p0, p1 = xy0[idx[:, 0]].astype(np.float64), xy1[idx[:, 1]].astype(np.float64)
    if intrinsics is not None:
        _, inliers = cv2.findEssentialMat(
            p0, p1, intrinsics.matrix, method=cv2.RANSAC, prob=0.999, threshold=threshold_px
        )
    else:
        _, inliers = cv2.findFundamentalMat(p0, p1, cv2.FM_RANSAC, threshold_px, 0.999)
    if inliers is None:
        return empty
    keep = inliers.ravel().astype(bool)
    return MatchLabels(frame0, frame1, p0[keep], p1[keep], np.asarray(margins)[keep])


class ClassicalLabeller:
    """Weight-free labeller: corners, verified matches, and the sky mask as the semantic label."""

    def __init__(self, config: LabellerConfig | None = None) -> None:
        self.config = LabellerConfig() if config is None else config

    def __repr__(self) -> str:
        return f"ClassicalLabeller({self.config})"

    def default_pairs(self, num_frames: int) -> list[tuple[int, int]]:
        return [
            (i, i + gap)
            for gap in self.config.pair_gaps
            for i in range(num_frames - gap)
        ]  # fmt: skip

    def label(
        self,
        store: LabelStore,
        frames: Sequence[np.ndarray],
        *,
        intrinsics: CameraIntrinsics | None = None,
        poses: Sequence[tuple[np.ndarray, np.ndarray]] | None = None,
        depths: Sequence[np.ndarray] | None = None,
        semantic_masks: Sequence[np.ndarray] | None = None,
        pairs: Iterable[tuple[int, int]] | None = None,
    ) -> dict[str, int]:
        """Detect, match and save labels for ``frames``; returns counts of what was written.

        With ``poses`` (camera-to-world per frame), ``depths`` and ``intrinsics``, matches are
        verified geometrically (:func:`match_by_geometry`); otherwise by RANSAC
        (:func:`match_by_ransac`). ``semantic_masks`` (True = unreliable) are saved as the
        semantic labels and, with ``exclude_sky``, keep keypoints out of those regions.
        """
        cfg = self.config
        n = len(frames)
        geometric = poses is not None and depths is not None
        if geometric and intrinsics is None:
            raise ValueError("geometric matching needs intrinsics")
        for name, seq in (("poses", poses), ("depths", depths), ("semantic_masks", semantic_masks)):
            if seq is not None and len(seq) != n:
                raise ValueError(f"{name} has {len(seq)} entries but there are {n} frames")
        keypoints = []
        for i, frame in enumerate(frames):
            mask = None
            if semantic_masks is not None:
                mask = np.asarray(semantic_masks[i]).astype(bool)
                store.save_semantic(i, mask)
            kp = detect_corners(frame, cfg, mask if cfg.exclude_sky else None)
            store.save_keypoints(i, kp)
            keypoints.append(kp)
        pair_list = self.default_pairs(n) if pairs is None else list(pairs)
        num_matches = 0
        for a, b in pair_list:
            if not (0 <= a < n and 0 <= b < n):
                raise ValueError(f"pair ({a}, {b}) is outside the {n} frames")
            if geometric:
                matches = match_by_geometry(
                    a, b, keypoints[a], keypoints[b], depths[a], depths[b], poses[a], poses[b],
                    intrinsics, radius_px=cfg.match_radius_px, depth_tolerance=cfg.depth_tolerance,
                )  # fmt: skip
            else:
                matches = match_by_ransac(
                    a, b, frames[a], frames[b], keypoints[a], keypoints[b], intrinsics,
                    threshold_px=cfg.ransac_threshold_px, ratio=cfg.sift_ratio,
                )  # fmt: skip
            store.save_matches(matches)
            num_matches += len(matches)
        return {
            "frames": n,
            "keypoints": sum(len(k) for k in keypoints),
            "pairs": len(pair_list),
            "matches": num_matches,
            "semantic": 0 if semantic_masks is None else n,
        }

    def label_simulated(self, sequence, store: LabelStore, pairs=None) -> dict[str, int]:
        """Label a :class:`~neurofeat.data.simulator.SimulatedSequence` (geometric matches,
        sky masks as semantic labels)."""
        if sequence.depths is None:
            raise ValueError("the simulated sequence has no depth: simulate with with_depth=True")
        rot = sequence.frame_poses.rotation_matrices
        poses = [(rot[i], sequence.frame_poses.position[i]) for i in range(len(rot))]
        return self.label(
            store, list(sequence.frames), intrinsics=sequence.intrinsics, poses=poses,
            depths=list(sequence.depths), semantic_masks=list(sequence.sky_masks), pairs=pairs,
        )  # fmt: skip

    def label_ecd(self, sequence, store: LabelStore, pairs=None) -> dict[str, int]:
        """Label an :class:`~neurofeat.data.ecd.ECDSequence`: geometric matches when it has
        ``depth/`` (simulated), RANSAC otherwise; ``sky_masks/`` become the semantic labels."""
        frames = [sequence.frame(i) for i in range(sequence.num_frames)]
        masks = (
            [sequence.sky_mask(i) for i in range(sequence.num_frames)]
            if sequence.has_sky_masks
            else None
        )
        poses = depths = None
        if sequence.has_depth:
            gt = sequence.groundtruth.interpolate(sequence.frame_t_us)
            rot = gt.rotation_matrices
            poses = [(rot[i], gt.position[i]) for i in range(len(rot))]
            depths = [sequence.depth(i) for i in range(sequence.num_frames)]
        return self.label(
            store, frames, intrinsics=sequence.calibration, poses=poses, depths=depths,
            semantic_masks=masks, pairs=pairs,
        )  # fmt: skip
