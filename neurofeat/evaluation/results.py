"""What :func:`neurofeat.evaluation.evaluate_sequences` returns: per-pair rows, summaries per
sequence and pooled, as a table, JSON and recall curves.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from neurofeat.atomic import atomic_write_text
from neurofeat.evaluation.bootstrap import bootstrap_auc, format_bootstrap
from neurofeat.evaluation.config import EvalConfig
from neurofeat.evaluation.plots import plot_recall_curves
from neurofeat.evaluation.pose import (
    mean_pose_auc,
)

__all__ = ["EvalResult", "json_default"]


@dataclass
class EvalResult:
    """Per-pair rows and summaries of :func:`evaluate_sequences`.

    Attributes:
        pairs: one row per (sequence, method, pair): the columns of
            :func:`neurofeat.evaluation.pose.evaluate_pairs` plus ``sequence`` and ``method``.
        per_sequence: one row per (sequence, method) with ``auc@5/10/20``,
            ``mean_inlier_ratio``, ``failure_ratio``, ``num_pairs``.
        summary: one row per method, pooled over all pairs of all sequences.
        config: the settings used.
        bootstrap: paired-bootstrap intervals (:meth:`with_bootstrap`), or None.
    """

    pairs: pd.DataFrame
    per_sequence: pd.DataFrame
    summary: pd.DataFrame
    config: EvalConfig
    bootstrap: pd.DataFrame | None = None

    def with_bootstrap(self, n: int, seed: int = 0, reference: str | None = None) -> EvalResult:
        """Add 95 % intervals of every AUC and of its paired difference to ``reference``
        (default: ``ann`` when it was scored) by a bootstrap over pairs
        (:func:`neurofeat.evaluation.bootstrap.bootstrap_auc`)."""
        methods = list(self.summary["method"])
        if reference is None and "ann" in methods:
            reference = "ann"
        self.bootstrap = bootstrap_auc(self.pairs, n, seed=seed, reference=reference)
        return self

    def errors(self) -> dict[str, np.ndarray]:
        """Rotation errors (degrees) of every pair, per method."""
        return {
            m: self.pairs.loc[self.pairs["method"] == m, "rotation_error_deg"].to_numpy()
            for m in self.summary["method"]
        }

    def format_table(self) -> str:
        """The pooled summary as a fixed-width text table (AUC in %)."""
        lines = [
            f"{'method':<11}{'AUC@5':>8}{'AUC@10':>8}{'AUC@20':>8}{'inliers':>9}{'fail':>7}{'pairs':>7}"
        ]
        for _, r in self.summary.iterrows():
            lines.append(
                f"{r['method']:<11}{100 * r['auc@5']:>8.2f}{100 * r['auc@10']:>8.2f}"
                f"{100 * r['auc@20']:>8.2f}{r['mean_inlier_ratio']:>9.3f}"
                f"{r['failure_ratio']:>7.2f}{int(r['num_pairs']):>7d}"
            )
        if self.bootstrap is not None:
            lines += ["", format_bootstrap(self.bootstrap)]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready document: config, pooled summary, per-sequence summary, per-pair rows."""
        cfg = asdict(self.config)
        return {
            "protocol": "SuperEvent/E-S2Feat relative pose (neurofeat.evaluation.sequences)",
            "config": cfg,
            "summary": self.summary.to_dict(orient="records"),
            "per_sequence": self.per_sequence.to_dict(orient="records"),
            "pairs": self.pairs.to_dict(orient="records"),
            **({} if self.bootstrap is None else {"bootstrap": {
                **self.bootstrap.attrs, "rows": self.bootstrap.to_dict(orient="records")}}),
        }  # fmt: skip

    def write_json(self, path: str | os.PathLike[str]) -> Path:
        """Write :meth:`to_dict` atomically."""
        out = Path(path)
        if not out.parent.is_dir():
            raise FileNotFoundError(f"folder of the JSON output does not exist: {out.parent}")
        text = json.dumps(self.to_dict(), indent=1, default=json_default) + "\n"
        return atomic_write_text(out, text)

    def plot(self, path: str | os.PathLike[str]) -> Path:
        """Recall curves of all methods (:func:`neurofeat.evaluation.plots.plot_recall_curves`)."""
        return plot_recall_curves(self.errors(), path)


def json_default(value: Any) -> Any:
    """``json.dumps(default=...)`` for the NumPy scalars of the result tables."""
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, np.bool_):
        return bool(value)
    raise TypeError(f"cannot write {type(value).__name__} to JSON")


def _summary_row(table: pd.DataFrame) -> dict[str, float]:
    auc = mean_pose_auc(table)
    return {
        "auc@5": auc[5.0],
        "auc@10": auc[10.0],
        "auc@20": auc[20.0],
        "mean_inlier_ratio": float(table["inlier_ratio"].mean()),
        "failure_ratio": float((~table["success"].astype(bool)).mean()),
        "num_pairs": int((table["ransac_draw"] == 0).sum()),  # one draw 0 per pair
    }
