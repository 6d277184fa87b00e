"""The built-in labeller without network weights (:class:`ClassicalLabeller`): Shi-Tomasi corners
(``cv2.goodFeaturesToTrack``) on the frames; matches verified by ground-truth geometry when depth
and poses are known (the simulator), otherwise by SIFT descriptors + mutual nearest neighbours +
RANSAC (``cv2.findEssentialMat`` with intrinsics, ``cv2.findFundamentalMat`` without). The
semantic label is the simulator's sky mask or a mask the user supplies. Labels go to a
:class:`~neurofeat.data.labels.LabelStore`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from neurofeat._progress import bar

from .labels import KeypointLabels, LabelStore, MatchLabels, _as_xy
from .sequence import CameraIntrinsics

__all__ = [
    "LABELLER_VERSION",
    "ClassicalLabeller",
    "LabellerConfig",
    "detect_corners",
    "match_by_geometry",
    "match_by_ransac",
    "project_with_depth",
]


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


LABELLER_VERSION = 1
"""Bumped whenever :class:`ClassicalLabeller` would write other labels for the same input, so that
label folders made by an earlier version are relabelled (their manifest records the version)."""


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
        for i, frame in enumerate(bar(frames, desc="labelling: keypoints", unit="frame")):
            mask = None
            if semantic_masks is not None:
                mask = np.asarray(semantic_masks[i]).astype(bool)
                store.save_semantic(i, mask)
            kp = detect_corners(frame, cfg, mask if cfg.exclude_sky else None)
            store.save_keypoints(i, kp)
            keypoints.append(kp)
        pair_list = self.default_pairs(n) if pairs is None else list(pairs)
        num_matches = 0
        for a, b in bar(pair_list, desc="labelling: matches", unit="pair"):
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
