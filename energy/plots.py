"""Matplotlib figures of energy reports (Agg canvas, no pyplot state, no display needed)."""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .reconcile import Comparison
from .report import EnergyReport, with_others, write_atomic

__all__ = ["plot_energy", "plot_firing_rates", "save_figure"]


def save_figure(fig: Figure, path: str | os.PathLike[str], dpi: int = 150) -> Path:
    """Save ``fig`` atomically (format from the suffix; see :func:`energy.report.write_atomic`)."""
    target = Path(path)
    buffer = io.BytesIO()
    fig.savefig(buffer, format=target.suffix.lstrip(".").lower() or "png", dpi=dpi,
                bbox_inches="tight")  # fmt: skip
    return write_atomic(target, buffer.getvalue())


def _new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    return fig


def plot_energy(
    report: EnergyReport | Comparison,
    other: EnergyReport | None = None,
    labels: tuple[str, str] = ("ANN", "SNN"),
    top: int | None = 30,
    path: str | os.PathLike[str] | None = None,
) -> Figure:
    """Per-layer energy as horizontal bars, two reports side by side when given.

    Args:
        report: a report, or a :class:`Comparison` (then ``other`` must be None).
        other: a second report of the same network (e.g. the SNN of the ANN ``report``).
        labels: names of the two reports.
        top: show the ``top`` layers by the larger of the two energies (None: all).
        path: also save the figure there (atomically).

    Returns:
        The figure; bar labels carry the energy next to MACs / ACs of each layer.
    """
    if isinstance(report, Comparison):
        if other is not None:
            raise ValueError("plot_energy(report=Comparison, other=...): pass one or the other")
        comp = report
    elif isinstance(report, EnergyReport):
        if other is None:
            comp = None
        elif isinstance(other, EnergyReport):
            from .reconcile import compare

            comp = compare(report, other, labels)
        else:
            raise TypeError(f"plot_energy(other=...) expects an EnergyReport, got {type(other)}")
    else:
        raise TypeError(f"plot_energy(report=...) expects an EnergyReport, got {type(report)}")
    if top is not None and (not isinstance(top, int) or top < 1):
        raise ValueError(f"plot_energy(top={top!r}): expected a positive int or None")

    if comp is None:
        df = report.by_layer()  # type: ignore[union-attr]
        df = df[df["energy_pj"] > 0].sort_values("energy_pj", ascending=False)
        df = with_others(df, top, "energy_pj", ["energy_pj", "macs", "acs"])
        df = df.iloc[::-1]
        fig = _new_figure(9, 0.3 * len(df) + 1.5)
        ax = fig.add_subplot()
        y = np.arange(len(df))
        ax.barh(y, df["energy_pj"] * 1e-6, color="tab:blue")
        names = [
            f"{n}  ({int(m):,} MAC, {int(a):,} AC)"
            for n, m, a in zip(df["name"], df["macs"], df["acs"], strict=True)
        ]
        ax.set_yticks(y, names, fontsize=7)
        r = report  # an EnergyReport here
        ax.set_title(f"{r.model}: {r.energy_mj:.4f} mJ ({r.costs.name})")  # type: ignore[union-attr]
    else:
        la, lb = comp.labels
        df = comp.table.copy()
        df["peak"] = df[[f"energy_pj_{la}", f"energy_pj_{lb}"]].max(axis=1)
        df = df[df["peak"] > 0].sort_values("peak", ascending=False)
        df = with_others(df, top, "peak", [f"energy_pj_{la}", f"energy_pj_{lb}"])
        df = df.iloc[::-1]
        fig = _new_figure(9, 0.4 * len(df) + 1.5)
        ax = fig.add_subplot()
        y = np.arange(len(df))
        ax.barh(y + 0.2, df[f"energy_pj_{la}"] * 1e-6, height=0.4, label=la, color="tab:gray")
        ax.barh(y - 0.2, df[f"energy_pj_{lb}"] * 1e-6, height=0.4, label=lb, color="tab:orange")
        ax.set_yticks(y, df["name"], fontsize=7)
        ax.legend()
        ax.set_title(
            f"{la} {comp.totals[f'energy_pj_{la}'] * 1e-9:.4f} mJ vs "
            f"{lb} {comp.totals[f'energy_pj_{lb}'] * 1e-9:.4f} mJ (ratio {comp.energy_ratio:.3f})"
        )
    ax.set_xlabel("energy per layer (µJ)")
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
    return fig


def plot_firing_rates(report: EnergyReport, path: str | os.PathLike[str] | None = None) -> Figure:
    """Fraction of elements that fired and mean |count| per level, per neuron layer.

    Raises:
        ValueError: the report has no neuron layers.
    """
    if not isinstance(report, EnergyReport):
        raise TypeError(
            f"plot_firing_rates(report=...) expects an EnergyReport, got {type(report).__name__}"
        )
    fire = report.firing
    if len(fire) == 0:
        raise ValueError("plot_firing_rates: the report has no neuron layers (an ANN?)")
    fig = _new_figure(9, 0.3 * len(fire) + 1.5)
    ax = fig.add_subplot()
    y = np.arange(len(fire))[::-1]
    ax.barh(y + 0.2, fire["fired_fraction"], height=0.4, label="fraction fired (count != 0)")
    ax.barh(y - 0.2, fire["mean_count_per_level"], height=0.4, label="mean |count| / max level")
    ax.set_yticks(y, [f"{n} [{lo}..{hi}]" for n, lo, hi in
                      zip(fire["name"], fire["count_min"], fire["count_max"], strict=True)],
                  fontsize=7)  # fmt: skip
    ax.set_xlim(0, 1)
    ax.set_xlabel("rate")
    ax.legend(fontsize=7)
    ax.set_title(f"{report.model}: firing per neuron layer")
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
    return fig
