"""Recall curves of the pose protocol as a figure (:func:`plot_recall_curves`)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from neurofeat.atomic import atomic_save_figure
from neurofeat.evaluation.pose import DEFAULT_AUC_THRESHOLDS_DEG, pose_auc, recall_curve

__all__ = ["plot_recall_curves"]


def plot_recall_curves(
    errors_by_method: Mapping[str, Sequence[float] | np.ndarray],
    path: str | os.PathLike[str],
    max_error_deg: float = 20.0,
    auc_thresholds_deg: Sequence[float] = DEFAULT_AUC_THRESHOLDS_DEG,
) -> Path:
    """Plot the recall curves of several methods (one line each) and write the figure atomically.

    Args:
        errors_by_method: ``{"ann": errors, "snn": ..., "orb": ...}``, rotation errors in degrees.
        path: output file; the format follows the suffix (``.png``, ``.pdf``, ``.svg``).
        max_error_deg: right end of the x axis.
        auc_thresholds_deg: AUCs shown in the legend.

    Returns:
        The written path. The figure is drawn on a ``matplotlib.figure.Figure`` (no pyplot state)
        into a temporary file in the same folder, then moved into place with ``os.replace``.
    """
    from matplotlib.figure import Figure

    if not errors_by_method:
        raise ValueError("errors_by_method is empty: give at least one method's errors")
    out = Path(path)
    if out.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise ValueError(f"path must end in .png, .pdf or .svg, got {str(out)!r}")
    if not out.parent.is_dir():
        raise FileNotFoundError(f"folder of path does not exist: {str(out.parent)!r}")
    fig = Figure(figsize=(5.0, 3.5), dpi=120)
    ax = fig.add_subplot()
    for name, errs in errors_by_method.items():
        x, y = recall_curve(errs)
        auc = pose_auc(errs, auc_thresholds_deg)
        label = f"{name} (" + ", ".join(f"@{t:g}: {100 * v:.1f}" for t, v in auc.items()) + ")"
        ax.step(np.append(x, max_error_deg), np.append(y, y[-1]), where="post", label=label)
    for t in auc_thresholds_deg:
        ax.axvline(float(t), color="0.8", linewidth=0.8, zorder=0)
    ax.set_xlim(0.0, max_error_deg)
    ax.set_ylim(0.0, 1.0)
    ax.set_xlabel("rotation error threshold [deg]")
    ax.set_ylabel("recall (fraction of pairs)")
    ax.legend(fontsize="small", title="AUC [%]")
    fig.tight_layout()
    return atomic_save_figure(fig, out)
