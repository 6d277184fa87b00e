"""The text report of ``neurofeat energy`` and ``neurofeat firing-rates``: totals first, then the
costliest layers with an ``others`` row, units in every header.

* :func:`energy_text` — the ``energy`` table (``--format table``);
* :func:`provenance_lines` — the short weights line, or with ``--verbose`` the full provenance;
* :func:`since_start` (from :mod:`.options`) — a time of a recording as seconds from its start.
"""

from __future__ import annotations

from typing import Any

import pandas as pd

from energy.report import with_others
from neurofeat.app.options import since_start

__all__ = ["ROOT_NOTE", "energy_text", "provenance_lines", "since_start", "top_layers"]  # noqa: F822

ROOT_NOTE = (
    "(root): operations of the network's own forward, outside every submodule: the descriptors' "
    "bilinear upsampling and L2 normalisation, the detector's softmax, the semantic sigmoid"
)

#: Column -> header, each with its unit (counts are operations; share and firing in percent).
HEADERS = {
    "name": "layer",
    "macs": "MACs [ops]",
    "synops": "synops [ops]",
    "acs": "ACs [ops]",
    "neuron_updates": "neuron updates [ops]",
    "energy_pj": "energy [pJ]",
    "share": "share [%]",
    "fired": "fired [%]",
}


def provenance_lines(prepared: Any, source: str, verbose: bool) -> list[str]:
    """``# model ...`` lines: one short line (where the weights came from, how the SNN was
    calibrated), or with ``verbose`` the full provenance the JSON carries."""
    if verbose:
        lines = [f"# model {prepared.name}: {prepared.params:,} parameters, {prepared.weights}"]
        if prepared.calibration:
            lines.append(f"# neuron bounds: {prepared.calibration}")
        return [*lines, f"# input: {source}"]
    origin = prepared.origin.get("weights", {})
    kind = origin.get("source", "weights")
    weights = {
        "shipped": f"shipped weights ({origin.get('file')})",
        "random": f"seeded random weights (seed {origin.get('seed')})",
        "checkpoint": f"checkpoint {origin.get('path')}",
    }.get(kind, prepared.weights)
    calibration = prepared.origin.get("calibration") or {}
    if calibration.get("source") == "calibrated":
        weights += (
            f", converted (D={calibration['D']}, sites {calibration['sites']}) and calibrated "
            f"({calibration['method']} over {calibration['batches']} surfaces)"
        )
    elif calibration.get("source") == "checkpoint":
        weights += ", neuron bounds from the checkpoint"
    lines = [
        f"# {prepared.name}, {prepared.params:,} parameters, {weights} (--verbose: provenance)",
        f"# input: {source}",
    ]
    if "coincide" in (prepared.calibration or ""):  # a caveat is said even without --verbose
        lines.append(f"# neuron bounds: {prepared.calibration}")
    return lines


def top_layers(layers: pd.DataFrame, firing: pd.DataFrame, top: int | None) -> pd.DataFrame:
    """The ``top`` costliest layers (all if None), in the network's order, plus an
    ``others (K layers)`` row with the sum of the rest; ``share`` and ``fired`` in percent
    (``fired``: the share of a neuron layer's outputs that spiked, blank for other layers)."""
    table = layers[["name", "macs", "synops", "acs", "neuron_updates", "energy_pj", "share"]]
    table = table.copy()
    table["share"] = 100 * table["share"]
    fired = dict(zip(firing["name"], firing["fired_fraction"], strict=True)) if len(firing) else {}
    table["fired"] = [100 * fired[n] if n in fired else float("nan") for n in table["name"]]
    if top is None or top >= len(table):
        return table
    counts = ["macs", "synops", "acs", "neuron_updates"]
    table = with_others(table, top, "energy_pj", [*counts, "energy_pj", "share"])
    table[counts] = table[counts].round().astype("int64")
    return table


def _format(table: pd.DataFrame) -> str:
    def number(v: Any) -> str:
        if isinstance(v, str):
            return v
        if pd.isna(v):
            return ""
        return f"{v:.4g}" if isinstance(v, float) else f"{int(v):,}"

    shown = table.rename(columns=HEADERS)
    return shown.to_string(index=False, na_rep="", formatters={c: number for c in shown.columns})


def energy_text(
    report: Any,
    prepared: Any,
    source: str,
    resolution: tuple[int, int],
    *,
    preset: str,
    top: int | None,
    verbose: bool,
    compare: tuple[Any, Any] | None = None,
) -> str:
    """The ``energy`` table: provenance, totals (with the linear operators' GMAC and G synops,
    what the paper counts), the comparison, the cost breakdown, then the layers."""
    t = report.totals
    linear = report.layers[report.layers["category"] == "linear"]
    name = prepared.name
    lines = provenance_lines(prepared, source, verbose)
    lines.append(
        f"TOTAL {name} @ {resolution[0]}x{resolution[1]}: {t['energy_mj']:.4f} mJ; linear "
        f"operators {linear['macs'].sum() / 1e9:.3f} GMAC + {linear['synops'].sum() / 1e9:.3f} "
        f"G synops; all operators {t['macs']:,} MACs, {t['synops']:,} synops ({preset}, "
        f"{report.convention} convention)"
    )
    firing = report.firing
    if len(firing):
        spiked = float((firing["fired_fraction"] * firing["elements"]).sum())
        lines.append(
            f"FIRING {len(firing)} neuron layers, {100 * spiked / firing['elements'].sum():.2f} % "
            "of their outputs spiked (fired [%] per layer below; firing-rates: the full report)"
        )
    if compare is not None:
        other, other_report = compare
        ot = other_report.totals
        ratio = t["energy_pj"] / ot["energy_pj"] if ot["energy_pj"] else float("nan")
        lines.append(
            f"COMPARE {other.name}: {ot['energy_mj']:.4f} mJ ({ot['macs']:,} MACs, "
            f"{ot['synops']:,} synops); {name}/{other.name} energy ratio {ratio:.4f}; "
            f"{other.name}: " + provenance_lines(other, source, False)[0].split(", ", 2)[-1]
        )
    lines += ["", report.summary(), ""]
    layers = report.by_layer()
    shown = top_layers(layers, report.firing, top)
    count = f"the {top} costliest of {len(layers)} layers" if top is not None and top < len(
        layers) else f"all {len(layers)} layers"  # fmt: skip
    lines.append(f"layers: {count}, in network order (--top N; --format csv: every layer)")
    lines.append(_format(shown))
    if (layers["name"] == "(root)").any():
        lines.append(ROOT_NOTE)
    return "\n".join(lines) + "\n"
