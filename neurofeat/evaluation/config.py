"""The settings of the sequence evaluator (:class:`EvalConfig`, defaults: the SuperEvent protocol),
of the match-quality protocol on prepared data (:class:`MatchesConfig`), and the methods they know.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from neurofeat.evaluation.classical import ClassicalConfig
from neurofeat.features.keypoints import DEFAULT_THRESHOLD
from neurofeat.input.crop import check_size

__all__ = [
    "CLASSICAL_METHODS",
    "DEFAULT_RANSAC_THRESHOLD_PX",
    "LEARNED_METHODS",
    "METHODS",
    "EvalConfig",
    "MatchesConfig",
]

LEARNED_METHODS = ("superevent", "ann", "snn")
CLASSICAL_METHODS = ("orb", "sift")
METHODS = LEARNED_METHODS + CLASSICAL_METHODS + ("oracle",)
#: RANSAC threshold for datasets without one in the protocol (TUM-VIE): ECD's.
DEFAULT_RANSAC_THRESHOLD_PX = 1.0


@dataclass(frozen=True)
class EvalConfig:
    """Settings of :func:`evaluate_sequences` (defaults: the SuperEvent protocol).

    Attributes:
        methods: which of :data:`METHODS` to run, in table order.
        crop: ``(h, w)`` network input (multiples of 40); None = the largest valid crop.
        ransac_threshold_px: RANSAC threshold in pixels; None = each sequence's dataset default
            (ECD 1.0, EDS 3.0, others :data:`DEFAULT_RANSAC_THRESHOLD_PX`).
        max_depth_ratio: ``cv2.recoverPose``'s ``distanceThresh`` (see
            :func:`neurofeat.evaluation.pose.estimate_relative_pose`).
        top_k: keypoints per view; None = ``max(h, w) // 2``.
        nms_size: NMS window (5).
        detection_threshold: probability threshold before top-k.
        thresholds_deg: pair-selection rotation thresholds (1..45°).
        max_dt_s: pair-selection window (2 s).
        require_all_thresholds: use a reference only if it reaches every threshold (SuperEvent);
            False keeps the thresholds that are reached (short or slow sequences).
        max_pairs_per_sequence: evenly subsample the pairs of each sequence; None = all.
        skip_start_s: drop pairs whose reference lies within this time of the first pose: the
            MCTS needs 100 ms of history before it is complete.
        batch_size: views per network forward.
        oracle_points: ground-truth correspondences per pair for ``oracle``.
        classical: ORB / SIFT settings (the method name overrides ``classical.method``).
        seed: RANSAC and oracle sampling seed.
        ransac_draws: RANSAC runs per pair (draw 0 on the matches as given, draw ``d`` on them
            in an order seeded by ``(seed, d)``), the AUC their mean:
            a pair's error under one draw moves by degrees when its matches change at all, which
            swamps small differences between networks (see
            :func:`~neurofeat.evaluation.pose.evaluate_pairs`). 1: SuperEvent's protocol.
    """

    methods: tuple[str, ...] = ("superevent", "ann", "snn", "orb")
    crop: tuple[int, int] | None = None
    ransac_threshold_px: float | None = None
    max_depth_ratio: float = 50.0
    top_k: int | None = None
    nms_size: int = 5
    detection_threshold: float = DEFAULT_THRESHOLD
    thresholds_deg: tuple[float, ...] = tuple(float(k) for k in range(1, 46))
    max_dt_s: float = 2.0
    require_all_thresholds: bool = True
    max_pairs_per_sequence: int | None = None
    skip_start_s: float = 0.1
    batch_size: int = 4
    oracle_points: int = 300
    classical: ClassicalConfig = field(default_factory=ClassicalConfig)
    seed: int = 0
    ransac_draws: int = 1

    def __post_init__(self) -> None:
        methods = tuple(self.methods)
        object.__setattr__(self, "methods", methods)
        object.__setattr__(self, "thresholds_deg", tuple(float(t) for t in self.thresholds_deg))
        if not methods:
            raise ValueError("EvalConfig.methods is empty; choose from " + ", ".join(METHODS))
        bad = [m for m in methods if m not in METHODS]
        if bad:
            raise ValueError(
                f"EvalConfig.methods has unknown method(s) {bad}; expected some of "
                + ", ".join(METHODS)
            )
        if len(set(methods)) != len(methods):
            raise ValueError(f"EvalConfig.methods lists a method twice: {list(methods)}")
        if self.crop is not None:
            if len(self.crop) != 2:
                raise ValueError(f"EvalConfig.crop must be (height, width), got {self.crop!r}")
            check_size(int(self.crop[0]), int(self.crop[1]), what="EvalConfig.crop")
        for name in ("ransac_threshold_px", "max_depth_ratio", "max_dt_s"):
            value = getattr(self, name)
            if value is None and name == "ransac_threshold_px":
                continue
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"EvalConfig.{name} must be > 0, got {value!r}")
        if not (np.isfinite(self.skip_start_s) and self.skip_start_s >= 0):
            raise ValueError(f"EvalConfig.skip_start_s must be >= 0, got {self.skip_start_s!r}")
        for name in ("batch_size", "oracle_points", "ransac_draws"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"EvalConfig.{name} must be a positive int, got {value!r}")
        if self.max_pairs_per_sequence is not None and self.max_pairs_per_sequence < 1:
            raise ValueError(
                "EvalConfig.max_pairs_per_sequence must be >= 1 or None, got "
                f"{self.max_pairs_per_sequence!r}"
            )


@dataclass(frozen=True)
class MatchesConfig:
    """Settings of :func:`neurofeat.evaluation.matches.evaluate_prepared`, the match-quality
    protocol on SuperEvent's prepared data (SuperGlue's matches as the pseudo ground truth).

    Keypoints and matches are made as in the pose protocol (:class:`EvalConfig`'s ``crop``,
    ``top_k``, ``nms_size``, ``detection_threshold``, ``classical``); then per pair:

    Attributes:
        methods: which of :data:`LEARNED_METHODS` and :data:`CLASSICAL_METHODS` to score.
        crop, top_k, nms_size, detection_threshold, batch_size, classical: as in
            :class:`EvalConfig`.
        max_pairs_per_sequence: evenly subsample each sequence's pairs; None = all.
        sampson_threshold_px: a match is epipolar-consistent when its Sampson distance under
            the pseudo-ground-truth fundamental matrix is below this (2 px).
        agreement_px: a match agrees with a SuperGlue match when both ends lie within this
            distance of that match's ends (3 px).
        fundamental_ransac_px: RANSAC threshold of ``cv2.findFundamentalMat(FM_RANSAC)`` when
            fitting F to SuperGlue's matches (1 px).
        fundamental_confidence: its confidence (0.999).
        min_sg_matches: pairs with fewer SuperGlue matches get no F (8: the 8-point minimum).
        seed: seed of OpenCV's RNG for the RANSAC fits (results are reproducible).
    """

    methods: tuple[str, ...] = ("ann", "snn", "orb")
    crop: tuple[int, int] | None = None
    top_k: int | None = None
    nms_size: int = 5
    detection_threshold: float = DEFAULT_THRESHOLD
    batch_size: int = 4
    classical: ClassicalConfig = field(default_factory=ClassicalConfig)
    max_pairs_per_sequence: int | None = None
    sampson_threshold_px: float = 2.0
    agreement_px: float = 3.0
    fundamental_ransac_px: float = 1.0
    fundamental_confidence: float = 0.999
    min_sg_matches: int = 8
    seed: int = 0

    def __post_init__(self) -> None:
        methods = tuple(self.methods)
        object.__setattr__(self, "methods", methods)
        allowed = LEARNED_METHODS + CLASSICAL_METHODS
        bad = [m for m in methods if m not in allowed]
        if not methods or bad:
            raise ValueError(
                f"MatchesConfig.methods must be some of {', '.join(allowed)} (oracle needs "
                f"depth, which prepared data lacks); got {list(methods)}"
            )
        if len(set(methods)) != len(methods):
            raise ValueError(f"MatchesConfig.methods lists a method twice: {list(methods)}")
        for name in ("sampson_threshold_px", "agreement_px", "fundamental_ransac_px"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"MatchesConfig.{name} must be > 0, got {value!r}")
        if not 0 < self.fundamental_confidence < 1:
            raise ValueError(
                f"MatchesConfig.fundamental_confidence must be in (0, 1), got "
                f"{self.fundamental_confidence!r}"
            )
        if self.min_sg_matches < 8:
            raise ValueError(
                f"MatchesConfig.min_sg_matches must be >= 8 (F needs 8 matches), got "
                f"{self.min_sg_matches!r}"
            )
        if self.max_pairs_per_sequence is not None and self.max_pairs_per_sequence < 1:
            raise ValueError("MatchesConfig.max_pairs_per_sequence must be >= 1 or None")
        self.detection()  # crop, top_k, batch_size checked as EvalConfig checks them

    def detection(self) -> EvalConfig:
        """The keypoint and matching settings as the pose protocol's :class:`EvalConfig`."""
        return EvalConfig(
            methods=self.methods, crop=self.crop, top_k=self.top_k, nms_size=self.nms_size,
            detection_threshold=self.detection_threshold, batch_size=self.batch_size,
            classical=self.classical, seed=self.seed,
        )  # fmt: skip
