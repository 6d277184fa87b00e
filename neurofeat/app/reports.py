"""The documents the ``neurofeat`` commands print or write, built from library results.

* :func:`energy_document` — the ``neurofeat energy`` JSON (counts, firing statistics, pJ/mJ),
  with :func:`compare_document` for ``--compare``;
* :func:`firing_rate_table` — the ``neurofeat firing-rates`` report;
* :func:`model_info` — parameters per part and the spiking sites (``neurofeat info``).

Markdown tables are :func:`energy.markdown_table`, the one table writer of every report.
"""

from __future__ import annotations

from typing import Any

import pandas as pd

import energy
from neurofeat.models import LoadedModel, parameter_breakdown, spiking_sites

__all__ = [
    "DEFAULT_RESOLUTION",
    "SCHEMA",
    "document_header",
    "compare_document",
    "energy_document",
    "firing_rate_table",
    "model_info",
]

DEFAULT_RESOLUTION: tuple[int, int] = (480, 640)
"""``neurofeat energy``'s default input size (EDS / DSEC sensors), height x width."""


SCHEMA = "neurofeat.report/1"
"""The ``schema`` field of every JSON document the commands write; the number changes when a
documented key changes meaning or goes away (keys are documented in the README)."""


def document_header(
    command: str,
    prepared: LoadedModel | None,
    resolution: tuple[int, int] | None,
    source: str | None,
) -> dict[str, Any]:
    """The keys every command's JSON starts with: ``schema``, ``neurofeat_version``,
    ``command``, ``resolution`` ([height, width]), ``input`` (what was profiled, in words) and
    the model's :meth:`~neurofeat.models.LoadedModel.header` (``model``, ``params``, structured
    ``weights`` and ``calibration``)."""
    from neurofeat import __version__

    head: dict[str, Any] = {
        "schema": SCHEMA,
        "neurofeat_version": __version__,
        "command": command,
        "resolution": None if resolution is None else [int(resolution[0]), int(resolution[1])],
        "input": source,
    }
    if prepared is not None:
        head.update(prepared.header())
    return head


def model_info(
    prepared: LoadedModel, resolution: tuple[int, int] | None = None, source: str | None = None
) -> dict[str, Any]:
    """Parameters per part and the spiking sites with their levels, step and bound."""
    sites = spiking_sites(prepared.model)
    return {
        **document_header("info", prepared, resolution, source),
        "spiking": getattr(prepared.model, "spiking_sites", None),
        "params": parameter_breakdown(prepared.model),
        "spiking_sites": sites.astype(object).where(sites.notna(), None).to_dict("records"),
        "spiking_sites_by_type": sites["type"].value_counts().to_dict() if len(sites) else {},
    }


def energy_document(
    prepared: LoadedModel,
    report: energy.EnergyReport,
    resolution: tuple[int, int],
    cost_preset: str,
    source: str,
) -> dict[str, Any]:
    """The ``neurofeat energy`` JSON: model metadata, totals, per-layer counts and energy.

    ``layers`` has one row per module (qualified name) with its summed counts and energy;
    ``ops`` keeps the finer rows (module, operator, category, input kind) of the report.
    """
    doc = report.to_dict()
    by_layer = report.by_layer()
    layers = by_layer.astype(object).where(by_layer.notna(), None).to_dict("records")
    return {
        **document_header("energy", prepared, resolution, source),
        "cost_preset": cost_preset,
        "recipe": report.recipe,
        "convention": report.convention,
        "include": doc["include"],
        "costs": doc["costs"],
        "totals": doc["totals"],
        "layers": layers,
        "ops": doc["layers"],
        "firing": doc["firing"],
        "unknown_ops": doc["unknown_ops"],
        "analog_sources": doc["analog_sources"],
    }


def firing_rate_table(report: energy.EnergyReport) -> pd.DataFrame:
    """Per neuron layer: count range, mean count, mean count per level, fraction fired."""
    cols = [
        "name",
        "neuron_type",
        "count_min",
        "count_max",
        "elements",
        "mean_count",
        "mean_abs_count",
        "mean_count_per_level",
        "fired_fraction",
    ]
    return report.firing[[c for c in cols if c in report.firing.columns]].copy()


def compare_document(
    report: energy.EnergyReport,
    other: LoadedModel,
    other_report: energy.EnergyReport,
) -> dict[str, Any]:
    """The ``compare`` entry of :func:`energy_document`: the other model, its weights and totals,
    and the energy ratio ``report / other_report`` (None when the other's energy is 0)."""
    ratio = (report.energy_pj / other_report.energy_pj) if other_report.energy_pj else None
    return {
        **other.header(),
        "totals": other_report.totals,
        "energy_ratio": ratio,
    }
