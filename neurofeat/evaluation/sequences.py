"""End-to-end relative-pose evaluation: sequences -> pairs -> keypoints / matches -> AUC.

The SuperEvent / E-S2Feat protocol (REFERENCE §4, :mod:`~neurofeat.evaluation.pose`), for several
methods on the same pairs and the same MCTS views, on ECD, EDS and TUM-VIE sequences (folders are
read by :func:`neurofeat.data.open_sequence`, which detects the layout; DSEC, without 6-DoF poses,
is refused):

1. pairs by ground-truth rotation (:func:`~neurofeat.evaluation.select_pairs`: the first pose past
   1°, 2°, ... within 2 s of a reference);
2. the MCTS of every view at its pose time, streamed once through the events
   (:func:`neurofeat.input.mcts.surfaces_at_times`), centre-cropped to a multiple of 40
   (ECD 180x240 -> 160x240; EDS 480x640 stays; TUM-VIE 720x1280 -> 720x1280);
3. per method, keypoints and matches:

   * ``superevent`` / ``ann`` / ``snn``: 5x5 NMS + top-k (``max(H, W) / 2``) on the network's
     probability, descriptors read at the keypoint pixels, mutual nearest neighbours (L2);
   * ``orb`` / ``sift``: OpenCV on the event frame (the sum of the MCTS channels), cross-check
     brute-force matching (:mod:`neurofeat.evaluation.classical`);
   * ``oracle``: ground-truth correspondences, for sequences with depth (simulated): pixels of
     the frame nearest the reference view are back-projected with its depth and pose and
     projected into both views. It measures the protocol itself: its error is the floor that
     RANSAC + ``recoverPose`` reach with perfect matches;

4. ``cv2.recoverPose`` with RANSAC, rotation error, AUC@5/10/20 and inlier ratio
   (:func:`~neurofeat.evaluation.evaluate_pairs`), per sequence and pooled over all pairs. The
   RANSAC threshold is the dataset's (ECD 1.0 px, EDS 3.0 px; REFERENCE §4) unless the configuration
   sets one; TUM-VIE, for which the protocol gives none, uses :data:`DEFAULT_RANSAC_THRESHOLD_PX`.

Keypoints found in the crop are shifted back to full-frame pixels before pose estimation, so the
sequence's camera matrix applies unchanged. Radial-tangential distortion (ECD, EDS) is removed by
:func:`~neurofeat.evaluation.estimate_relative_pose`; Kannala-Brandt cameras (TUM-VIE) map their
points to the pinhole camera with the same ``K`` first. Coordinates are ``(x, y)`` = (column, row).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import torch
from scipy.spatial.transform import Rotation
from torch import nn

from neurofeat._progress import bar
from neurofeat.data import ECDSequence, EDSSequence, TUMVIESequence, open_sequence
from neurofeat.evaluation.classical import ClassicalConfig, detect_and_describe, match_features
from neurofeat.evaluation.config import (
    CLASSICAL_METHODS,
    DEFAULT_RANSAC_THRESHOLD_PX,
    LEARNED_METHODS,
    METHODS,
    EvalConfig,
)
from neurofeat.evaluation.pose import (
    PairMatches,
    evaluate_pairs,
    select_pairs,
    validate_poses,
)
from neurofeat.evaluation.results import EvalResult, _summary_row
from neurofeat.features.keypoints import (
    detect_keypoints_batch,
    sample_descriptors,
)
from neurofeat.features.matching import mutual_nearest_neighbours
from neurofeat.input.crop import crop_offset, valid_crop_size
from neurofeat.input.mcts import surfaces_at_times
from neurofeat.models import (
    RANDOM_WEIGHTS,
    SHIPPED_GATED_WEIGHTS,
    SHIPPED_WEIGHTS,
    LoadedModel,
    load_model,
)

__all__ = [
    "CLASSICAL_METHODS",
    "DEFAULT_RANSAC_THRESHOLD_PX",
    "EvalConfig",
    "EvalResult",
    "LEARNED_METHODS",
    "METHODS",
    "evaluate_sequences",
    "calibration_surfaces",
    "load_eval_models",
]

SequenceReader = ECDSequence | EDSSequence | TUMVIESequence
_READERS = (ECDSequence, EDSSequence, TUMVIESequence)


# --------------------------------------------------------------------------- models


def load_eval_models(
    methods: Sequence[str],
    weights: Mapping[str, str | os.PathLike[str]] | None = None,
    calibrate_on: Iterable[torch.Tensor] | Callable[[], Iterable[torch.Tensor]] | None = None,
    *,
    seed: int = 0,
    D: int = 32,
    gamma: float = 0.1,
    sites: str = "paper",
    gated: bool = False,
) -> dict[str, LoadedModel]:
    """The networks of the learned methods among ``methods``, from
    :func:`~neurofeat.models.load_model`.

    ``weights[method]`` is ``"shipped"``, ``"random"`` or a checkpoint; a method without an entry
    gets the resolver's default, the shipped weights (SuperEvent: seeded random, none ship).
    ``snn`` without an entry converts ``weights["ann"]`` when that is given. An ``snn`` converted
    here is calibrated on ``calibrate_on`` (batches, or a function returning them, e.g.
    :func:`calibration_surfaces` of the first sequence), converted with ``D``, ``gamma`` and
    ``sites`` (:func:`neurofeat.models.convert_to_snn`). Each result says which weights it holds.
    ``gated`` gates the E-S2Feat networks (``ann``, ``snn``) by their input's event activity
    (:mod:`neurofeat.models.gating`); SuperEvent stays ungated.
    """
    weights = dict(weights or {})
    unknown = [k for k in weights if k not in LEARNED_METHODS]
    if unknown:
        raise ValueError(
            f"weights given for {unknown}; only {', '.join(LEARNED_METHODS)} take weights"
        )
    for name, path in weights.items():
        named = (SHIPPED_WEIGHTS, SHIPPED_GATED_WEIGHTS, RANDOM_WEIGHTS)
        if str(path) not in named and not Path(path).is_file():
            raise FileNotFoundError(f"checkpoint for {name!r} not found: {path}")
    if "snn" not in weights and "ann" in weights:
        weights["snn"] = weights["ann"]
    return {
        name: load_model(
            name,
            weights.get(name),
            seed=seed,
            calibrate_on=calibrate_on,
            D=D,
            gamma=gamma,
            sites=sites,
            gated=gated and name in ("ann", "snn"),
        )
        for name in methods
        if name in LEARNED_METHODS
    }


# --------------------------------------------------------------------------- surfaces


def calibration_surfaces(
    sequence: SequenceReader | str | os.PathLike[str],
    count: int = 4,
    crop: tuple[int, int] | None = None,
    *,
    sensor_hw: tuple[int, int] = (180, 240),
    calibration: str | os.PathLike[str] | None = None,
) -> list[torch.Tensor]:
    """``count`` centre-cropped MCTS ``[1, 10, h, w]`` at evenly spaced ground-truth pose times
    (skipping the first 100 ms), to calibrate an SNN converted for evaluation. ``sensor_hw``
    and ``calibration`` as in :func:`evaluate_sequences`."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    seq = _as_sequence(sequence, sensor_hw, calibration)
    t_gt = seq.groundtruth.t_us
    t0 = int(t_gt[0]) + 100_000
    times = np.linspace(min(t0, int(t_gt[-1])), int(t_gt[-1]), count).round().astype(np.int64)
    h_full, w_full = seq.height, seq.width
    crop = valid_crop_size(h_full, w_full) if crop is None else tuple(crop)
    x0, y0 = crop_offset((h_full, w_full), crop)
    return [
        torch.from_numpy(np.ascontiguousarray(s[None, :, y0 : y0 + crop[0], x0 : x0 + crop[1]]))
        for _, s in surfaces_at_times(seq.iter_events(), times.tolist(), h_full, w_full)
    ]


# --------------------------------------------------------------------------- per-view features


@dataclass
class _Features:
    xy: np.ndarray  # [N, 2] full-frame pixels
    desc: Any  # torch [N, C] or ClassicalFeatures


def _learned_features(
    model: nn.Module, views: torch.Tensor, offset: tuple[int, int], cfg: EvalConfig
) -> list[_Features]:
    is_snn = getattr(model, "model_name", None) == "snn"
    if is_snn:
        from spikingjelly.activation_based import functional as sj_functional

        sj_functional.reset_net(model)
    device = next(model.parameters()).device
    with torch.no_grad():
        out = model(views.to(device))
    if is_snn:
        sj_functional.reset_net(model)
    kps = detect_keypoints_batch(
        out.prob, threshold=cfg.detection_threshold, nms_size=cfg.nms_size, top_k=cfg.top_k
    )
    result = []
    for b, kp in enumerate(kps):
        desc = sample_descriptors(out.desc[b], kp.xy).float().cpu()
        xy = kp.xy.cpu().numpy().astype(np.float64) + np.asarray(offset, dtype=np.float64)
        result.append(_Features(xy, desc))
    return result


def _classical_features(surface: np.ndarray, method: str, offset, cfg: EvalConfig) -> _Features:
    ccfg = ClassicalConfig(**{**asdict(cfg.classical), "method": method})
    if ccfg.max_keypoints is None:
        ccfg = ClassicalConfig(**{**asdict(ccfg), "max_keypoints": cfg.top_k})
    feats = detect_and_describe(surface.sum(axis=0), ccfg)
    return _Features(feats.keypoints.astype(np.float64) + np.asarray(offset, np.float64), feats)


def _match(method: str, fa: _Features, fb: _Features) -> np.ndarray:
    if method in CLASSICAL_METHODS:
        return match_features(fa.desc, fb.desc)
    if len(fa.xy) == 0 or len(fb.xy) == 0:
        return np.zeros((0, 2), np.int64)
    return mutual_nearest_neighbours(fa.desc, fb.desc).numpy()


def _oracle_pair(
    seq: ECDSequence | EDSSequence,
    poses: np.ndarray,
    ref: int,
    query: int,
    crop_box: tuple[int, int, int, int],
    cfg: EvalConfig,
) -> PairMatches:
    """Ground-truth correspondences of a pair from the depth of the frame nearest ``ref``."""
    t_ref_us = int(round(poses[ref, 0] * 1e6))
    f = int(np.argmin(np.abs(seq.frame_t_us - t_ref_us)))
    depth = seq.depth(f)
    sky = seq.sky_mask(f) if seq.has_sky_masks else np.zeros(depth.shape, bool)
    x0, y0, w, h = crop_box
    rows, cols = np.nonzero(
        ~sky[y0 : y0 + h, x0 : x0 + w] & np.isfinite(depth[y0 : y0 + h, x0 : x0 + w])
    )
    rng = np.random.default_rng([cfg.seed, ref, query])
    pick = rng.choice(len(rows), size=min(cfg.oracle_points, len(rows)), replace=False)
    u, v = cols[pick] + x0, rows[pick] + y0
    k = seq.calibration
    z = depth[v, u].astype(np.float64)
    p_c = np.stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z], axis=1)
    gt = seq.groundtruth.interpolate(seq.frame_t_us[f : f + 1])
    p_w = p_c @ gt.rotation_matrices[0].T + gt.position[0]
    projected = []
    for row in (ref, query):
        r_wc = Rotation.from_quat(poses[row, 4:8]).as_matrix()
        p_cam = (p_w - poses[row, 1:4]) @ r_wc
        xy, _ = cv2.projectPoints(p_cam, np.zeros(3), np.zeros(3), k.matrix, k.dist_coeffs)
        projected.append((xy.reshape(-1, 2), p_cam[:, 2]))
    (xa, za), (xb, zb) = projected
    inside = (za > 0) & (zb > 0)
    for xy in (xa, xb):
        inside &= (
            (xy[:, 0] >= 0)
            & (xy[:, 0] <= k.width - 1)
            & (xy[:, 1] >= 0)
            & (xy[:, 1] <= k.height - 1)
        )
    n = int(inside.sum())
    return PairMatches(ref, query, xa[inside], xb[inside], np.stack([np.arange(n)] * 2, axis=1))


# --------------------------------------------------------------------------- pipeline


def _as_sequence(
    item: SequenceReader | str | os.PathLike[str],
    sensor_hw: tuple[int, int],
    calibration: str | os.PathLike[str] | None = None,
) -> SequenceReader:
    if isinstance(item, _READERS):
        return item
    return open_sequence(
        item, calibration=calibration, ecd_sensor_hw=sensor_hw, purpose="evaluation"
    )


def _ransac_threshold(seq: SequenceReader, cfg: EvalConfig) -> float:
    if cfg.ransac_threshold_px is not None:
        return float(cfg.ransac_threshold_px)
    own = getattr(seq, "ransac_threshold_px", None)
    return DEFAULT_RANSAC_THRESHOLD_PX if own is None else float(own)


def _pinhole_points(seq: SequenceReader, xy: np.ndarray) -> np.ndarray:
    """Points in the pixels that ``seq.calibration.matrix`` with its ``dist_coeffs`` describes
    (a Kannala-Brandt camera undistorts them to its pinhole camera)."""
    undistort = getattr(seq.calibration, "undistort_points", None)
    return xy if undistort is None else undistort(xy)


def _select(seq: SequenceReader, poses: np.ndarray, cfg: EvalConfig) -> pd.DataFrame:
    pairs = select_pairs(
        poses, cfg.thresholds_deg, cfg.max_dt_s, require_all_thresholds=cfg.require_all_thresholds
    )
    if pairs.empty:
        return pairs
    start = poses[0, 0] + cfg.skip_start_s
    pairs = pairs[poses[pairs["ref"].to_numpy(dtype=np.int64), 0] >= start].reset_index(drop=True)
    if cfg.max_pairs_per_sequence is not None and len(pairs) > cfg.max_pairs_per_sequence:
        idx = np.unique(
            np.linspace(0, len(pairs) - 1, cfg.max_pairs_per_sequence).round().astype(int)
        )
        pairs = pairs.iloc[idx].reset_index(drop=True)
    return pairs


def evaluate_sequences(
    sequences: Sequence[SequenceReader | str | os.PathLike[str]],
    config: EvalConfig | None = None,
    models: Mapping[str, nn.Module | LoadedModel] | None = None,
    *,
    sensor_hw: tuple[int, int] = (180, 240),
    calibration: str | os.PathLike[str] | None = None,
) -> EvalResult:
    """Run the protocol (module docstring) on sequences for ``config.methods``.

    Args:
        sequences: sequence folders of ECD, EDS or TUM-VIE layout (detected by
            :func:`neurofeat.data.open_sequence`; ``depth/`` for ``oracle``), or readers
            (:class:`~neurofeat.data.ECDSequence`, :class:`~neurofeat.data.EDSSequence`,
            :class:`~neurofeat.data.TUMVIESequence`).
        config: the settings.
        models: networks (or :class:`~neurofeat.models.LoadedModel`, as
            :func:`load_eval_models` returns them) for the learned methods; every learned method
            in ``config.methods`` needs one.
        sensor_hw: ``(height, width)`` of ECD folders given as paths (ECD: 180 x 240); EDS and
            TUM-VIE take theirs from their calibration.
        calibration: calibration file for EDS / TUM-VIE folders given as paths; None = each
            reader's search.

    Raises:
        FileNotFoundError: a missing folder or file.
        ValueError: a learned method without a model, ``oracle`` on a sequence without depth, a
            sequence with no pairs under the thresholds, a folder of no known layout, a DSEC
            folder (:class:`neurofeat.data.UnsupportedSequenceError`).
    """
    cfg = config or EvalConfig()
    models = _networks(models, cfg.methods)
    if not sequences:
        raise ValueError("no sequences given")
    seqs = [_as_sequence(s, sensor_hw, calibration) for s in sequences]
    names = _unique_names([s.root.name or str(s.root) for s in seqs])
    tables = []
    thresholds: dict[str, float] = {}
    for name, seq in zip(names, seqs, strict=True):
        poses = validate_poses(seq.groundtruth, str(seq.groundtruth_path))
        thresholds[name] = _ransac_threshold(seq, cfg)
        if "oracle" in cfg.methods and not seq.has_depth:
            raise ValueError(f"method 'oracle' needs ground-truth depth; {seq.root} has no depth/")
        pairs = _select(seq, poses, cfg)
        if pairs.empty:
            raise ValueError(
                f"{seq.root}: no pose pairs reach the rotation thresholds "
                f"{cfg.thresholds_deg[0]:g}..{cfg.thresholds_deg[-1]:g} deg within "
                f"{cfg.max_dt_s:g} s; lower the thresholds or allow partial references"
            )
        h_full, w_full = seq.height, seq.width
        crop = valid_crop_size(h_full, w_full) if cfg.crop is None else tuple(cfg.crop)
        if crop[0] > h_full or crop[1] > w_full:
            raise ValueError(
                f"crop {crop} is larger than the {h_full}x{w_full} sensor of {seq.root}"
            )
        x0, y0 = crop_offset((h_full, w_full), crop)
        rows = sorted(set(pairs["ref"]).union(pairs["query"]))
        t_rows = {r: int(round(poses[r, 0] * 1e6)) for r in rows}
        by_time: dict[int, list[int]] = {}
        for r, t in t_rows.items():
            by_time.setdefault(t, []).append(r)
        feats: dict[str, dict[int, _Features]] = {m: {} for m in cfg.methods if m != "oracle"}
        pending: list[tuple[list[int], torch.Tensor]] = []

        surfaces = surfaces_at_times(seq.iter_events(), list(by_time), h_full, w_full)
        for t, surface in bar(surfaces, desc=f"eval {name}", total=len(by_time), unit="frame"):
            cropped = np.ascontiguousarray(surface[:, y0 : y0 + crop[0], x0 : x0 + crop[1]])
            for m in cfg.methods:
                if m in CLASSICAL_METHODS:
                    f = _classical_features(cropped, m, (x0, y0), cfg)
                    for r in by_time[t]:
                        feats[m][r] = f
            pending.append((by_time[t], torch.from_numpy(cropped)))
            if len(pending) >= cfg.batch_size:
                _flush(pending, models, feats, (x0, y0), cfg)
        _flush(pending, models, feats, (x0, y0), cfg)

        k = seq.calibration
        for m in cfg.methods:
            if m == "oracle":
                matches = [
                    _oracle_pair(seq, poses, int(a), int(b), (x0, y0, crop[1], crop[0]), cfg)
                    for a, b in zip(pairs["ref"], pairs["query"], strict=True)
                ]
            else:
                pinhole = {r: _pinhole_points(seq, f.xy) for r, f in feats[m].items()}
                matches = [
                    PairMatches(int(a), int(b), pinhole[a], pinhole[b],
                                _match(m, feats[m][a], feats[m][b]))
                    for a, b in zip(pairs["ref"], pairs["query"], strict=True)
                ]  # fmt: skip
            table, _ = evaluate_pairs(
                matches, poses, k.matrix, k.dist_coeffs, thresholds[name],
                seed=cfg.seed, max_depth_ratio=cfg.max_depth_ratio, ransac_draws=cfg.ransac_draws,
            )  # fmt: skip
            table.insert(0, "method", m)
            table.insert(0, "sequence", name)
            tables.append(table)
    all_pairs = pd.concat(tables, ignore_index=True)
    per_seq = [
        {"sequence": s, "method": m, **_summary_row(g), "ransac_threshold_px": thresholds[s]}
        for (s, m), g in all_pairs.groupby(["sequence", "method"], sort=False)
    ]
    pooled = [
        {"method": m, **_summary_row(all_pairs[all_pairs["method"] == m])} for m in cfg.methods
    ]
    return EvalResult(all_pairs, pd.DataFrame(per_seq), pd.DataFrame(pooled), cfg)


def _flush(
    pending: list[tuple[list[int], torch.Tensor]],
    models: Mapping[str, nn.Module],
    feats: dict[str, dict[int, _Features]],
    offset: tuple[int, int],
    cfg: EvalConfig,
) -> None:
    """Run the learned methods on the pending views and store their features by pose row."""
    if not pending:
        return
    batch = torch.stack([v for _, v in pending])
    for m in cfg.methods:
        if m in LEARNED_METHODS:
            found = _learned_features(models[m], batch, offset, cfg)
            for (rows, _), f in zip(pending, found, strict=True):
                for r in rows:
                    feats[m][r] = f
    pending.clear()


def _networks(models: Mapping[str, Any] | None, methods: Sequence[str]) -> dict[str, nn.Module]:
    """The networks of ``models`` (a :class:`LoadedModel` gives its ``.model``), checked to
    cover every learned method of ``methods``."""
    networks = {
        name: m.model if isinstance(m, LoadedModel) else m for name, m in (models or {}).items()
    }
    missing = [m for m in methods if m in LEARNED_METHODS and m not in networks]
    if missing:
        raise ValueError(f"no model given for method(s) {missing}; see load_eval_models")
    return networks


def _unique_names(bases: Sequence[str]) -> list[str]:
    """``bases`` with ``#2``, ``#3``, ... added to repeats, so that every name is unique."""
    names: list[str] = []
    for base in bases:
        name, k = base, 2
        while name in names:
            name, k = f"{base}#{k}", k + 1
        names.append(name)
    return names
