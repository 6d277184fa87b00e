"""Reports side by side: two networks layer by layer (:func:`compare`), and the same pass billed
by every recipe and reading (:func:`reconcile`)."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from .readings import READINGS, RECIPES, recipe_ops
from .report import (
    AC_COLUMNS,
    FORMAT_VERSION,
    EnergyReport,
    accumulations,
    count_columns,
    markdown_table,
    write_atomic,
)

__all__ = ["Comparison", "compare", "linear_ops", "reconcile"]


def linear_ops(report: Any) -> tuple[float, float]:
    """(operations billed at E_MAC, operations billed at E_AC) of a report's linear rows."""
    lin = report.layers[report.layers["category"] == "linear"]
    col = {c: lin[c].to_numpy() for c in count_columns()}
    ops = recipe_ops(col, report.recipe, report.spiking)
    if ops is None:  # operator: MACs, and the accumulations of synapses and biases
        return float(col["macs"].sum()), float(sum(col[c].sum() for c in AC_COLUMNS if c != "adds"))
    return float(ops[0].sum()), float(ops[1].sum())


def reconcile(
    report: Any,
    other: Any | None = None,
    labels: tuple[str, str] = ("model", "compare"),
    include: str | Iterable[str] | None = None,
) -> pd.DataFrame:
    """The same pass billed by every recipe, one row each (and ``other`` beside it); the
    readings too where both reports counted them (``profile(..., readings=True)``).

    Columns: ``recipe``, ``include``, ``linear_mac_ops`` and ``linear_ac_ops`` (the linear
    operations billed at E_MAC and at E_AC), ``energy_mj``; with ``other``, its
    ``energy_mj_<label>`` and ``ratio`` = report / other (e.g. SNN / ANN) and ``saving`` =
    other / report. ``include`` applies to every recipe; ``None`` gives each its default.
    """
    la, lb = labels
    rows = []
    readings = report.readings and (other is None or other.readings)
    for recipe in RECIPES + (READINGS if readings else ()):
        r = report.recost(recipe=recipe, include=include)
        mac_ops, ac_ops = linear_ops(r)
        row: dict[str, Any] = {
            "recipe": recipe,
            "include": ",".join(r.include),
            "linear_mac_ops": mac_ops,
            "linear_ac_ops": ac_ops,
            f"energy_mj_{la}": r.energy_mj,
        }
        if other is not None:
            o = other.recost(recipe=recipe, include=include)
            row[f"energy_mj_{lb}"] = o.energy_mj
            row["ratio"] = r.energy_pj / o.energy_pj if o.energy_pj else float("nan")
            row["saving"] = o.energy_pj / r.energy_pj if r.energy_pj else float("nan")
        rows.append(row)
    return pd.DataFrame(rows)


@dataclass
class Comparison:
    """Layer-by-layer comparison of two reports of the same network (e.g. ANN vs SNN).

    Attributes:
        table: one row per module name: ``macs``, ``synops``, ``acs`` (all accumulations) and
            ``energy_pj`` of each report (suffixes ``_<label>``), and ``energy_ratio`` =
            energy of the second / energy of the first (NaN where the first is 0).
        labels: the two labels.
        totals: the same columns summed over the network.
    """

    table: pd.DataFrame
    labels: tuple[str, str]
    totals: dict[str, float]
    a: EnergyReport
    b: EnergyReport

    @property
    def energy_ratio(self) -> float:
        """Total energy of the second report / the first."""
        return self.totals["energy_ratio"]

    def to_markdown(self, path: str | os.PathLike[str] | None = None) -> str:
        """The comparison as Markdown (written atomically when ``path`` is given)."""
        la, lb = self.labels
        t = self.totals
        head = (
            f"# Energy comparison: {la} vs {lb}\n\n"
            f"- {la}: {self.a.summary()}\n- {lb}: {self.b.summary()}\n\n"
            f"Total energy {lb}/{la}: {t['energy_ratio']:.4f} "
            f"({t[f'energy_pj_{lb}']:.6g} pJ / {t[f'energy_pj_{la}']:.6g} pJ)\n\n"
        )
        table = self.table.copy()
        for c in table.columns:
            if c.startswith("energy"):
                table[c] = table[c].map(lambda e: f"{e:.6g}")
        text = head + markdown_table(table) + "\n"
        if path is not None:
            write_atomic(path, text)
        return text

    def to_csv(self, path: str | os.PathLike[str]) -> Path:
        """Write the per-layer comparison as CSV, atomically."""
        return write_atomic(path, self.table.to_csv(index=False))

    def to_json(self, path: str | os.PathLike[str]) -> Path:
        """Write labels, totals, the table and both reports as JSON, atomically."""
        data = {
            "format": "neurofeat.energy.comparison",
            "version": FORMAT_VERSION,
            "labels": list(self.labels),
            "totals": self.totals,
            "table": self.table.astype(object).where(self.table.notna(), None).to_dict("records"),
            "reports": [self.a.to_dict(), self.b.to_dict()],
        }
        return write_atomic(path, json.dumps(data, indent=2) + "\n")


def compare(
    report_a: EnergyReport, report_b: EnergyReport, labels: tuple[str, str] = ("ANN", "SNN")
) -> Comparison:
    """Compare two reports module by module (outer join on the qualified module name).

    Args:
        report_a: the reference (e.g. the ANN).
        report_b: the other (e.g. its spiking conversion).
        labels: column suffixes for the two.
    """
    for arg, r in (("report_a", report_a), ("report_b", report_b)):
        if not isinstance(r, EnergyReport):
            raise TypeError(f"compare({arg}=...) expects an EnergyReport, got {type(r).__name__}")
    if len(labels) != 2 or labels[0] == labels[1]:
        raise ValueError(f"compare(labels={labels!r}): expected two different labels")
    la, lb = labels
    cols = ["macs", "synops", "acs", "energy_pj"]

    def per_layer(r: EnergyReport) -> pd.DataFrame:
        df = r.layers.copy()
        df["acs"] = accumulations(df)
        return df.groupby("name", sort=False)[cols].sum()

    pa, pb = per_layer(report_a), per_layer(report_b)
    order = list(pa.index) + [n for n in pb.index if n not in pa.index]
    table = pa.add_suffix(f"_{la}").join(pb.add_suffix(f"_{lb}"), how="outer").reindex(order)
    for c in cols:
        table[f"{c}_{la}"] = table[f"{c}_{la}"].fillna(0)
        table[f"{c}_{lb}"] = table[f"{c}_{lb}"].fillna(0)
    for c in ("macs", "synops", "acs"):
        for lab in labels:
            table[f"{c}_{lab}"] = table[f"{c}_{lab}"].astype("int64")
    ea, eb = table[f"energy_pj_{la}"], table[f"energy_pj_{lb}"]
    table["energy_ratio"] = (eb / ea).where(ea > 0)
    table = table.reset_index().rename(columns={"index": "name"})
    totals: dict[str, float] = {}
    for c in cols:
        for lab in labels:
            totals[f"{c}_{lab}"] = float(table[f"{c}_{lab}"].sum())
    ta, tb = totals[f"energy_pj_{la}"], totals[f"energy_pj_{lb}"]
    totals["energy_ratio"] = tb / ta if ta > 0 else float("nan")
    return Comparison(table=table, labels=(la, lb), totals=totals, a=report_a, b=report_b)
