"""Match quality on SuperEvent's prepared data, with SuperGlue's matches as pseudo ground truth.

SuperEvent's test set (:mod:`neurofeat.data.prepared`) has no poses: per pair ``<id0>_<id1>`` it
holds the two time surfaces and SuperGlue's matches on the two grayscale frames. Per method and
pair, :func:`evaluate_prepared`

1. finds keypoints and mutual-NN matches on the two surfaces exactly as the pose protocol does
   (:mod:`neurofeat.evaluation.sequences`: centre crop to a multiple of 40, 5x5 NMS, top-k
   ``max(h, w) / 2``, descriptors at the keypoints; ORB/SIFT on the event frame), in full-frame
   pixels;
2. fits the pseudo-ground-truth fundamental matrix ``F`` to SuperGlue's matches with
   ``cv2.findFundamentalMat(FM_RANSAC)`` (:func:`fit_fundamental`); pairs with fewer than 8
   SuperGlue matches, or where RANSAC finds no F, have none and are counted apart;
3. scores the matches (:func:`score_matches`):

   * **epipolar share**: matches whose Sampson distance (:func:`sampson_distance`) is below
     2 px, among all matches of the pairs that have an F;
   * **agreement share**: matches with a SuperGlue match whose two ends both lie within 3 px of
     theirs;
   * **match counts**.

Pooled shares are match-weighted (total consistent / total matches), per sequence and over all
sequences; every pair's row is kept. Coordinates are ``(x, y)`` = (column, row).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import torch
from torch import nn

from neurofeat.atomic import atomic_write_text
from neurofeat.data.prepared import PreparedSequence, SuperGlueMatches
from neurofeat.evaluation.config import CLASSICAL_METHODS, LEARNED_METHODS, MatchesConfig
from neurofeat.evaluation.results import json_default
from neurofeat.evaluation.sequences import (
    _classical_features,
    _Features,
    _learned_features,
    _match,
    _networks,
    _unique_names,
)
from neurofeat.input.crop import crop_offset, valid_crop_size
from neurofeat.models import LoadedModel

__all__ = [
    "MatchesConfig",
    "MatchesResult",
    "evaluate_prepared",
    "fit_fundamental",
    "prepared_calibration_surfaces",
    "sampson_distance",
    "score_matches",
]

#: ``f_status`` of a pair: F fitted; too few SuperGlue matches; RANSAC found none.
F_OK, F_FEW_MATCHES, F_FAILED = "ok", "few_sg_matches", "ransac_failed"


# --------------------------------------------------------------------------- geometry


def fit_fundamental(
    sg: SuperGlueMatches, config: MatchesConfig | None = None
) -> tuple[np.ndarray | None, str]:
    """The pseudo-ground-truth ``F`` ``[3, 3]`` (``x1^T F x0 = 0``) of SuperGlue's matches.

    Returns:
        ``(F, "ok")``, or ``(None, "few_sg_matches")`` with fewer than
        ``config.min_sg_matches`` matches, or ``(None, "ransac_failed")``.
    """
    cfg = config or MatchesConfig()
    pairs = sg.pairs()
    if len(pairs) < cfg.min_sg_matches:
        return None, F_FEW_MATCHES
    p0 = sg.keypoints0[pairs[:, 0]].astype(np.float64)
    p1 = sg.keypoints1[pairs[:, 1]].astype(np.float64)
    cv2.setRNGSeed(int(cfg.seed))
    f, _ = cv2.findFundamentalMat(
        p0, p1, cv2.FM_RANSAC, cfg.fundamental_ransac_px, cfg.fundamental_confidence
    )
    if f is None or f.shape != (3, 3) or not np.isfinite(f).all():
        return None, F_FAILED
    return f, F_OK


def sampson_distance(f: np.ndarray, xy0: np.ndarray, xy1: np.ndarray) -> np.ndarray:
    """Sampson distance in pixels of matches ``xy0[m] <-> xy1[m]`` under ``F``:

    .. math::

        d_S = \\frac{|x_1^\\top F x_0|}
                    {\\sqrt{(F x_0)_1^2 + (F x_0)_2^2 + (F^\\top x_1)_1^2 + (F^\\top x_1)_2^2}}

    the square root of the first-order approximation of the squared reprojection error
    (Hartley & Zisserman, eq. 11.9), invariant to the scale of ``F``. For horizontal epipolar
    lines and a vertical offset ``d`` it is ``|d| / sqrt(2)``.

    Returns:
        ``[M]`` float64.
    """
    x0 = np.column_stack([np.asarray(xy0, np.float64).reshape(-1, 2), np.ones(len(xy0))])
    x1 = np.column_stack([np.asarray(xy1, np.float64).reshape(-1, 2), np.ones(len(xy1))])
    fx0 = x0 @ f.T  # rows: F x0
    ftx1 = x1 @ f  # rows: F^T x1
    num = np.abs(np.sum(x1 * fx0, axis=1))
    den = np.sqrt(fx0[:, 0] ** 2 + fx0[:, 1] ** 2 + ftx1[:, 0] ** 2 + ftx1[:, 1] ** 2)
    return num / np.maximum(den, 1e-300)


def score_matches(
    xy0: np.ndarray,
    xy1: np.ndarray,
    sg: SuperGlueMatches,
    f: np.ndarray | None,
    config: MatchesConfig | None = None,
) -> dict[str, int]:
    """Counts of one pair's matches ``xy0[m] <-> xy1[m]`` (full-frame pixels).

    Returns:
        ``matches``; ``epipolar_consistent`` (Sampson distance < ``sampson_threshold_px``
        under ``f``; 0 when ``f`` is None); ``agreeing`` (some SuperGlue match has both ends
        within ``agreement_px``).
    """
    cfg = config or MatchesConfig()
    xy0 = np.asarray(xy0, np.float64).reshape(-1, 2)
    xy1 = np.asarray(xy1, np.float64).reshape(-1, 2)
    if len(xy0) != len(xy1):
        raise ValueError(f"xy0 has {len(xy0)} points but xy1 has {len(xy1)}")
    consistent = 0
    if f is not None and len(xy0):
        consistent = int((sampson_distance(f, xy0, xy1) < cfg.sampson_threshold_px).sum())
    agreeing = 0
    pairs = sg.pairs()
    if len(xy0) and len(pairs):
        s0 = sg.keypoints0[pairs[:, 0]].astype(np.float64)
        s1 = sg.keypoints1[pairs[:, 1]].astype(np.float64)
        d0 = np.linalg.norm(xy0[:, None] - s0[None], axis=2)
        d1 = np.linalg.norm(xy1[:, None] - s1[None], axis=2)
        near = (d0 <= cfg.agreement_px) & (d1 <= cfg.agreement_px)
        agreeing = int(near.any(axis=1).sum())
    return {"matches": len(xy0), "epipolar_consistent": consistent, "agreeing": agreeing}


# --------------------------------------------------------------------------- result


@dataclass
class MatchesResult:
    """Per-pair rows and summaries of :func:`evaluate_prepared`.

    Attributes:
        pairs: one row per (sequence, method, pair): ``id0``, ``id1``, ``keypoints0/1``,
            ``matches``, ``sg_matches``, ``f_status`` (``ok``, ``few_sg_matches``,
            ``ransac_failed``), ``epipolar_consistent``, ``epipolar_share`` (NaN without F or
            matches), ``agreeing``, ``agreement_share`` (NaN without matches).
        per_sequence: one row per (sequence, method), pooled over its pairs (see
            :func:`_pooled`).
        summary: one row per method, pooled over all pairs.
        config: the settings used.
    """

    pairs: pd.DataFrame
    per_sequence: pd.DataFrame
    summary: pd.DataFrame
    config: MatchesConfig

    def format_table(self) -> str:
        """The pooled summary as a fixed-width text table (shares in %), and what they mean."""
        lines = [f"{'method':<11}{'epipolar':>9}{'agree':>8}{'matches':>9}{'pairs':>7}{'no F':>6}"]
        for _, r in self.summary.iterrows():
            epi = "-" if np.isnan(r["epipolar_share"]) else f"{100 * r['epipolar_share']:.2f}"
            agree = "-" if np.isnan(r["agreement_share"]) else f"{100 * r['agreement_share']:.2f}"
            lines.append(
                f"{r['method']:<11}{epi:>9}{agree:>8}{r['mean_matches']:>9.1f}"
                f"{int(r['num_pairs']):>7d}{int(r['pairs_without_f']):>6d}"
            )
        cfg = self.config
        lines.append(
            f"epipolar: % of matches with Sampson distance < {cfg.sampson_threshold_px:g} px "
            "under F fitted (RANSAC) to SuperGlue's matches; agree: % within "
            f"{cfg.agreement_px:g} px of a SuperGlue match at both ends; matches: per pair"
        )
        note = self.missing_f_note()
        if note:
            lines.append(note)
        return "\n".join(lines)

    def missing_f_note(self) -> str | None:
        """One line on the pairs without a pseudo-ground-truth F, or None when all have one."""
        if self.pairs.empty:
            return None
        first = self.pairs[self.pairs["method"] == self.pairs["method"].iloc[0]]
        few = int((first["f_status"] == F_FEW_MATCHES).sum())
        failed = int((first["f_status"] == F_FAILED).sum())
        if few + failed == 0:
            return None
        return (
            f"{few + failed} of {len(first)} pairs have no F ({few} with < "
            f"{self.config.min_sg_matches} SuperGlue matches, {failed} where RANSAC found "
            "none): their matches count for agree and matches, not for epipolar"
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready document: config, pooled summary, per-sequence summary, per-pair rows
        (a share without matches to count, NaN in the tables, is None here)."""
        return _nan_to_none({
            "protocol": "match quality against SuperGlue pseudo ground truth "
            "(neurofeat.evaluation.matches)",
            "config": asdict(self.config),
            "summary": self.summary.to_dict(orient="records"),
            "per_sequence": self.per_sequence.to_dict(orient="records"),
            "pairs": self.pairs.to_dict(orient="records"),
        })  # fmt: skip

    def write_json(self, path: str | os.PathLike[str]) -> Path:
        """Write :meth:`to_dict` atomically."""
        out = Path(path)
        if not out.parent.is_dir():
            raise FileNotFoundError(f"folder of the JSON output does not exist: {out.parent}")
        text = json.dumps(self.to_dict(), indent=1, default=json_default) + "\n"
        return atomic_write_text(out, text)


def _nan_to_none(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _nan_to_none(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_nan_to_none(v) for v in value]
    if isinstance(value, (float, np.floating)) and np.isnan(value):
        return None
    return value


def _share(num: float, den: float) -> float:
    return float(num) / float(den) if den > 0 else float("nan")


def _pooled(table: pd.DataFrame) -> dict[str, Any]:
    """Match-weighted shares over the rows of ``table``: the epipolar share over the pairs
    with an F, the agreement share over all pairs."""
    with_f = table["f_status"] == F_OK
    return {
        "epipolar_share": _share(
            table.loc[with_f, "epipolar_consistent"].sum(), table.loc[with_f, "matches"].sum()
        ),
        "agreement_share": _share(table["agreeing"].sum(), table["matches"].sum()),
        "mean_matches": float(table["matches"].mean()) if len(table) else 0.0,
        "total_matches": int(table["matches"].sum()),
        "num_pairs": int(len(table)),
        "pairs_without_f": int((~with_f).sum()),
    }


# --------------------------------------------------------------------------- pipeline


def prepared_calibration_surfaces(
    sequence: PreparedSequence, count: int = 4, crop: tuple[int, int] | None = None
) -> list[torch.Tensor]:
    """``count`` centre-cropped time surfaces ``[1, 10, h, w]`` of ``sequence``, evenly spaced
    over its frames, to calibrate an SNN converted for evaluation."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    ids = sorted({i for pair in sequence.pairs for i in pair})
    picked = [ids[k] for k in np.unique(np.linspace(0, len(ids) - 1, count).round().astype(int))]
    out = []
    for image_id in picked:
        surface = sequence.surface(image_id)
        h, w = surface.shape[-2:]
        size = valid_crop_size(h, w) if crop is None else tuple(crop)
        x0, y0 = crop_offset((h, w), size)
        view = surface[None, :, y0 : y0 + size[0], x0 : x0 + size[1]]
        out.append(torch.from_numpy(np.ascontiguousarray(view)))
    return out


def _pairs_of(seq: PreparedSequence, cfg: MatchesConfig) -> list[tuple[str, str]]:
    pairs = list(seq.pairs)
    n = cfg.max_pairs_per_sequence
    if n is not None and len(pairs) > n:
        pairs = [pairs[k] for k in np.unique(np.linspace(0, len(pairs) - 1, n).round().astype(int))]
    return pairs


def _features(
    seq: PreparedSequence,
    ids: list[str],
    models: Mapping[str, nn.Module],
    cfg: MatchesConfig,
) -> dict[str, dict[str, _Features]]:
    """Keypoints and descriptors of every method on the surfaces ``ids``, full-frame pixels."""
    det = cfg.detection()
    feats: dict[str, dict[str, _Features]] = {m: {} for m in cfg.methods}
    pending: list[tuple[str, tuple[int, int], torch.Tensor]] = []

    def flush() -> None:
        if not pending:
            return
        # one batch per crop box: surfaces of one sequence normally share a size
        by_box: dict[tuple[Any, ...], list[tuple[str, torch.Tensor]]] = {}
        for image_id, offset, view in pending:
            by_box.setdefault((offset, tuple(view.shape)), []).append((image_id, view))
        for (offset, _), group in by_box.items():
            batch = torch.stack([v for _, v in group])
            for m in cfg.methods:
                if m in LEARNED_METHODS:
                    found = _learned_features(models[m], batch, offset, det)
                    for (image_id, _), f in zip(group, found, strict=True):
                        feats[m][image_id] = f
        pending.clear()

    for image_id in ids:
        surface = seq.surface(image_id)
        h, w = surface.shape[-2:]
        crop = valid_crop_size(h, w) if cfg.crop is None else tuple(cfg.crop)
        if crop[0] > h or crop[1] > w:
            raise ValueError(
                f"{seq.surface_path(image_id)}: a {h}x{w} surface is smaller than the crop "
                f"{crop[0]}x{crop[1]}"
            )
        x0, y0 = crop_offset((h, w), crop)
        cropped = np.ascontiguousarray(surface[:, y0 : y0 + crop[0], x0 : x0 + crop[1]])
        for m in cfg.methods:
            if m in CLASSICAL_METHODS:
                feats[m][image_id] = _classical_features(cropped, m, (x0, y0), det)
        pending.append((image_id, (x0, y0), torch.from_numpy(cropped)))
        if len(pending) >= cfg.batch_size:
            flush()
    flush()
    return feats


def evaluate_prepared(
    sequences: Sequence[PreparedSequence | str | os.PathLike[str]],
    config: MatchesConfig | None = None,
    models: Mapping[str, nn.Module | LoadedModel] | None = None,
) -> MatchesResult:
    """Score ``config.methods`` on the pairs of prepared sequences (module docstring).

    Args:
        sequences: prepared sequence folders or readers.
        config: the settings.
        models: networks (or :class:`~neurofeat.models.LoadedModel`) for the learned methods.

    Raises:
        ValueError: no sequences, a learned method without a model, a crop larger than a
            surface.
        DatasetFormatError: a prepared file that cannot be read (the message names it).
    """
    cfg = config or MatchesConfig()
    models = _networks(models, cfg.methods)
    if not sequences:
        raise ValueError("no prepared sequences given")
    seqs = [s if isinstance(s, PreparedSequence) else PreparedSequence(s) for s in sequences]
    names = _unique_names([seq.name or str(seq.folder) for seq in seqs])
    rows: list[dict[str, Any]] = []
    for seq, name in zip(seqs, names, strict=True):
        pairs = _pairs_of(seq, cfg)
        ids = sorted({i for pair in pairs for i in pair})
        feats = _features(seq, ids, models, cfg)
        for id0, id1 in pairs:
            sg = seq.matches(id0, id1)
            f, status = fit_fundamental(sg, cfg)
            for m in cfg.methods:
                fa, fb = feats[m][id0], feats[m][id1]
                idx = _match(m, fa, fb)
                counts = score_matches(fa.xy[idx[:, 0]], fb.xy[idx[:, 1]], sg, f, cfg)
                rows.append({
                    "sequence": name, "method": m, "id0": id0, "id1": id1,
                    "keypoints0": len(fa.xy), "keypoints1": len(fb.xy),
                    "sg_matches": int(len(sg.pairs())), "f_status": status, **counts,
                    "epipolar_share": _share(counts["epipolar_consistent"], counts["matches"])
                    if f is not None else float("nan"),
                    "agreement_share": _share(counts["agreeing"], counts["matches"]),
                })  # fmt: skip
    table = pd.DataFrame(rows)
    per_seq = [
        {"sequence": s, "method": m, **_pooled(g)}
        for (s, m), g in table.groupby(["sequence", "method"], sort=False)
    ]
    pooled = [{"method": m, **_pooled(table[table["method"] == m])} for m in cfg.methods]
    return MatchesResult(table, pd.DataFrame(per_seq), pd.DataFrame(pooled), cfg)
