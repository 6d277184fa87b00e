"""Classical baseline for the pose evaluation: OpenCV ORB or SIFT on event frames.

An *event frame* is any 2-D image made from events -- an event-count image, the sum of the MCTS
channels, one time-surface channel -- passed in as a 2-D array ``[H, W]``. It is scaled to 8 bits
(:func:`event_frame_to_uint8`), ORB or SIFT keypoints and descriptors are computed by OpenCV, and
descriptors are matched by brute force with cross-check (mutual nearest neighbours; Hamming norm
for ORB, L2 for SIFT), the same matching rule as the learned pipeline. :func:`classical_pair`
returns a :class:`~neurofeat.evaluation.PairMatches`, so
:func:`~neurofeat.evaluation.evaluate_pairs` scores both pipelines the same way.

Keypoints are pixel ``(x, y)`` = (column, row), float32, as OpenCV's ``KeyPoint.pt``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from neurofeat.evaluation.pose import PairMatches

__all__ = [
    "ClassicalConfig",
    "ClassicalFeatures",
    "event_frame_to_uint8",
    "detect_and_describe",
    "match_features",
    "classical_pair",
]

Method = Literal["orb", "sift"]


@dataclass(frozen=True)
class ClassicalConfig:
    """Settings of the classical baseline.

    Attributes:
        method: ``"orb"`` (binary 32-byte descriptors) or ``"sift"`` (128 floats).
        max_keypoints: keep at most this many keypoints, strongest response first; None uses the
            learned pipeline's top-k, ``max(H, W) // 2``.
        percentile: the frame is divided by this percentile of its non-zero values before the
            8-bit scaling, so a few hot pixels do not crush the contrast (100 = plain max).
        blur_sigma_px: optional Gaussian blur (pixels) before detection; sparse event frames
            often give steadier corners after a little smoothing. 0 = none.
        orb_fast_threshold: FAST threshold of ORB (OpenCV default 20).
        orb_edge_threshold: ORB's border without keypoints, pixels (OpenCV default 31).
    """

    method: Method = "orb"
    max_keypoints: int | None = None
    percentile: float = 99.0
    blur_sigma_px: float = 0.0
    orb_fast_threshold: int = 20
    orb_edge_threshold: int = 31

    def __post_init__(self) -> None:
        if self.method not in ("orb", "sift"):
            raise ValueError(f"ClassicalConfig.method must be 'orb' or 'sift', got {self.method!r}")
        if self.max_keypoints is not None and (
            not isinstance(self.max_keypoints, int) or self.max_keypoints < 1
        ):
            raise ValueError(
                f"ClassicalConfig.max_keypoints must be a positive int or None, "
                f"got {self.max_keypoints!r}"
            )
        if not (0 < self.percentile <= 100):
            raise ValueError(
                f"ClassicalConfig.percentile must lie in (0, 100], got {self.percentile!r}"
            )
        if not (np.isfinite(self.blur_sigma_px) and self.blur_sigma_px >= 0):
            raise ValueError(
                f"ClassicalConfig.blur_sigma_px must be >= 0, got {self.blur_sigma_px!r}"
            )
        if self.orb_fast_threshold < 1 or self.orb_edge_threshold < 1:
            raise ValueError(
                "ClassicalConfig.orb_fast_threshold and orb_edge_threshold must be >= 1, got "
                f"{self.orb_fast_threshold!r}, {self.orb_edge_threshold!r}"
            )


@dataclass
class ClassicalFeatures:
    """Keypoints of one frame.

    Attributes:
        keypoints: ``[N, 2]`` float32 pixel ``(x, y)``.
        descriptors: ``[N, 32]`` uint8 (ORB) or ``[N, 128]`` float32 (SIFT).
        scores: ``[N]`` float32 detector responses, decreasing.
        method: ``"orb"`` or ``"sift"``.
    """

    keypoints: np.ndarray
    descriptors: np.ndarray
    scores: np.ndarray
    method: Method

    def __len__(self) -> int:
        return int(self.keypoints.shape[0])


def _check_frame(frame: object, name: str) -> np.ndarray:
    if hasattr(frame, "detach"):  # a torch tensor: accept it on any device
        frame = frame.detach().cpu().numpy()  # type: ignore[union-attr]
    arr = np.asarray(frame)
    if arr.ndim != 2:
        raise ValueError(
            f"{name} must be a 2-D event frame [H, W] (e.g. an event-count image or the MCTS "
            f"channel sum), got shape {arr.shape}"
        )
    if arr.shape[0] < 8 or arr.shape[1] < 8:
        raise ValueError(f"{name} is too small for feature detection: {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise TypeError(f"{name} must be numeric, got dtype {arr.dtype}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def event_frame_to_uint8(frame: np.ndarray, percentile: float = 99.0) -> np.ndarray:
    """Scale an event frame to ``uint8`` ``[H, W]`` for OpenCV.

    ``uint8`` input is returned unchanged. Otherwise the frame is shifted so its minimum is 0,
    divided by the ``percentile``-th percentile of its non-zero values (the maximum for 100),
    clipped to ``[0, 1]`` and scaled to ``0..255``. An all-constant frame gives zeros.
    """
    arr = _check_frame(frame, "frame")
    if arr.dtype == np.uint8:
        return arr
    if not (0 < percentile <= 100):
        raise ValueError(f"percentile must lie in (0, 100], got {percentile!r}")
    x = arr.astype(np.float64)
    x = x - x.min()
    nonzero = x[x > 0]
    if nonzero.size == 0:
        return np.zeros(arr.shape, dtype=np.uint8)
    scale = np.percentile(nonzero, percentile) if percentile < 100 else nonzero.max()
    return np.round(np.clip(x / scale, 0.0, 1.0) * 255.0).astype(np.uint8)


def detect_and_describe(
    frame: np.ndarray, config: ClassicalConfig | None = None
) -> ClassicalFeatures:
    """ORB or SIFT keypoints and descriptors of one event frame ``[H, W]``."""
    cfg = config or ClassicalConfig()
    img = event_frame_to_uint8(frame, cfg.percentile)
    if cfg.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), cfg.blur_sigma_px)
    h, w = img.shape
    top_k = cfg.max_keypoints or max(h, w) // 2
    if cfg.method == "orb":
        detector = cv2.ORB_create(
            nfeatures=top_k,
            fastThreshold=cfg.orb_fast_threshold,
            edgeThreshold=cfg.orb_edge_threshold,
            patchSize=cfg.orb_edge_threshold,
        )
        dim, dtype = 32, np.uint8
    else:
        detector = cv2.SIFT_create(nfeatures=top_k)
        dim, dtype = 128, np.float32
    kps, desc = detector.detectAndCompute(img, None)
    if not kps or desc is None:
        return ClassicalFeatures(
            np.zeros((0, 2), np.float32),
            np.zeros((0, dim), dtype),
            np.zeros(0, np.float32),
            cfg.method,
        )
    xy = np.array([k.pt for k in kps], dtype=np.float32)
    scores = np.array([k.response for k in kps], dtype=np.float32)
    order = np.argsort(-scores, kind="stable")[:top_k]
    return ClassicalFeatures(xy[order], desc[order].astype(dtype), scores[order], cfg.method)


def match_features(features_a: ClassicalFeatures, features_b: ClassicalFeatures) -> np.ndarray:
    """Brute-force matching with cross-check (mutual nearest neighbours).

    Hamming norm for ORB, L2 for SIFT. Returns ``[M, 2]`` int64 ``(index in a, index in b)``,
    sorted by the index in a.
    """
    for name, f in (("features_a", features_a), ("features_b", features_b)):
        if not isinstance(f, ClassicalFeatures):
            raise TypeError(f"{name} must be ClassicalFeatures, got {type(f).__name__}")
    if features_a.method != features_b.method:
        raise ValueError(
            f"cannot match {features_a.method} descriptors against {features_b.method} ones"
        )
    if len(features_a) == 0 or len(features_b) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    norm = cv2.NORM_HAMMING if features_a.method == "orb" else cv2.NORM_L2
    matcher = cv2.BFMatcher(norm, crossCheck=True)
    found = matcher.match(features_a.descriptors, features_b.descriptors)
    pairs = np.array([(m.queryIdx, m.trainIdx) for m in found], dtype=np.int64).reshape(-1, 2)
    return pairs[np.argsort(pairs[:, 0], kind="stable")]


def classical_pair(
    frame_a: np.ndarray,
    frame_b: np.ndarray,
    ref: int = 0,
    query: int = 1,
    config: ClassicalConfig | None = None,
) -> PairMatches:
    """Detect, describe and match two event frames; the result feeds ``evaluate_pairs``.

    Args:
        frame_a, frame_b: ``[H, W]`` event frames of the reference and query views.
        ref, query: their row indices in the pose array.
        config: :class:`ClassicalConfig` (ORB by default).
    """
    cfg = config or ClassicalConfig()
    fa = detect_and_describe(_check_frame(frame_a, "frame_a"), cfg)
    fb = detect_and_describe(_check_frame(frame_b, "frame_b"), cfg)
    return PairMatches(int(ref), int(query), fa.keypoints, fb.keypoints, match_features(fa, fb))
