"""Energy reports: per-layer operation counts, their energy, exports, and ANN-vs-SNN comparison.

Energy of one row (one module, operator, category and input kind), under the default
``operator`` recipe::

    E_compute = e_mac·macs + e_ac·(synops + shift_adds + bias_adds + adds) + e_mul·muls
                + e_special·specials + e_neuron·neuron_updates     (if its category is included)
    E_memory  = e_sram·((weight_values + act_values)·bits + spike_bits) / 64  (if "memory" is)

The literature's recipes bill the linear operators differently (see :data:`RECIPES`):

- ``rate`` (Kim et al. 2020; Spikformer, SpikeYOLO): ``E = E_MAC·FLOPs_1 + E_AC·Σ_l fr_l·FLOPs_l``
  with ``fr_l`` the mean spike count of layer l's input: a linear row costs ``e_mac·macs +
  e_ac·rate_acs`` (``rate_acs = Σ|n|·FLOPs/numel`` over its spike operand; a dense operand,
  the encoding layer's included, is billed as MACs).
- ``all-ac``: every linear operator after the encoding (first) layer is one accumulation per
  MAC, whatever its inputs: ``e_mac·encoding_macs + e_ac·(macs + spike_macs −
  encoding_macs)``. In a model without spike sources (an ANN) it is ``e_mac·macs``, the dense
  reference these papers compare against.

Both bill only the ``linear`` category by default (their formulas have no other term) and no
bias additions.

Every energy figure in a report sits next to the counts that produced it, so that a figure
such as "7.50 mJ" can be audited (REFERENCE §6: 7.50 mJ is 1.63 GMAC × 4.6 pJ).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .atomic import atomic_write_bytes
from .costs import Costs, get_costs
from .ledger import COUNT_COLUMNS, RECIPE_FLOAT_COLUMNS
from .readings import READINGS, RECIPE_INCLUDE, RECIPE_TEXT, RECIPES, recipe_ops, resolve_recipe
from .rules import CATEGORIES, COMPUTE_CATEGORIES

CONVENTIONS = ("bitplane", "count")

__all__ = [
    "EnergyReport",
    "READINGS",
    "RECIPES",
    "accumulations",
    "resolve_include",
    "resolve_recipe",
    "markdown_table",
    "with_others",
    "write_atomic",
]

AC_COLUMNS = ("synops", "shift_adds", "bias_adds", "adds")


def accumulations(counts: Any) -> Any:
    """``acs``: every accumulation billed at ``E_AC``, ``synops + shift_adds + bias_adds + adds``,
    of a mapping of counts (a totals dict, a DataFrame or a dict of numpy columns)."""
    return sum(counts[c] for c in AC_COLUMNS)


FIRING_COLUMNS = ("mean_count", "mean_abs_count", "mean_count_per_level", "fired_fraction")
FORMAT_VERSION = 2
_KEY_COLUMNS = ("name", "op", "category", "input_kind")


def count_columns() -> tuple[str, ...]:
    """Every count column of a report's layers (integer ones, then ``rate_acs``)."""
    return (*COUNT_COLUMNS, *RECIPE_FLOAT_COLUMNS)


def write_atomic(path: str | os.PathLike[str], data: str | bytes) -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` atomically (:mod:`energy.atomic`)."""
    return atomic_write_bytes(path, data.encode("utf-8") if isinstance(data, str) else data)


def resolve_include(
    include: str | Iterable[str] | None, memory: bool, recipe: str = "operator"
) -> tuple[str, ...]:
    """Validate the categories billed in energy.

    ``None`` means the recipe's default: for ``operator`` all compute categories (``linear,
    neuron, norm, softmax, elementwise``) plus ``memory`` when memory traffic was counted; for
    ``rate`` and ``all-ac`` ``linear`` alone. ``"linear"`` with the ``operator`` recipe is the
    usual SNN-paper recipe ``E = E_MAC·MACs + E_AC·SOPs`` on exact synaptic operations.
    """
    if include is None:
        include = RECIPE_INCLUDE[resolve_recipe(recipe)]
    if include is None:
        chosen = COMPUTE_CATEGORIES + (("memory",) if memory else ())
    else:
        chosen = (include,) if isinstance(include, str) else tuple(include)
        bad = [c for c in chosen if c not in CATEGORIES]
        if bad:
            raise ValueError(
                f"include={list(chosen)!r}: unknown category {bad}; expected any of {CATEGORIES}"
            )
        if "memory" in chosen and not memory:
            raise ValueError(
                "include contains 'memory' but memory traffic was not counted: "
                "profile with memory=True"
            )
    return tuple(c for c in CATEGORIES if c in chosen)


def _energy_columns(
    layers: pd.DataFrame,
    costs: Costs,
    include: Sequence[str],
    recipe: str = "operator",
    spiking: bool = True,
) -> pd.DataFrame:
    # numpy on whole columns: pandas' per-column arithmetic costs ~ms per report on SNNs with
    # hundreds of rows, a visible share of a profile; same formulas, same operation order.
    col = {c: layers[c].to_numpy() for c in count_columns()}
    acs = accumulations(col)
    compute = (
        costs.e_mac_pj * col["macs"]
        + costs.e_ac_pj * acs
        + costs.e_mul_pj * col["muls"]
        + costs.e_special_pj * col["specials"]
        + costs.e_neuron_pj * col["neuron_updates"]
    )
    category = layers["category"].to_numpy()
    ops = recipe_ops(col, recipe, spiking)
    if ops is not None:
        linear = costs.e_mac_pj * ops[0] + costs.e_ac_pj * ops[1]
        compute = np.where(category == "linear", linear, compute)
    mem_bits = (col["weight_values"] + col["act_values"]) * costs.bits + col["spike_bits"]
    memory = costs.e_sram_pj * mem_bits / 64.0
    billed = layers["category"].isin([c for c in include if c != "memory"]).to_numpy()
    compute_pj = np.where(billed, compute, 0.0).astype(float)
    memory_pj = (memory if "memory" in include else memory * 0.0).astype(float)
    energy_pj = compute_pj + memory_pj
    total = float(energy_pj.sum())
    share = energy_pj / total if total > 0 else np.zeros_like(energy_pj)
    return layers.assign(
        compute_pj=compute_pj, memory_pj=memory_pj, energy_pj=energy_pj, share=share
    )


@dataclass
class EnergyReport:
    """Operation counts and energy of one profiled forward pass.

    Attributes:
        layers: one row per (module ``name``, ``op``, ``category``, ``input_kind``) with the
            counts (:data:`energy.counting.COUNT_COLUMNS`, and ``rate_acs``), firing
            statistics for neuron rows, ``compute_pj``, ``memory_pj``, ``energy_pj`` and
            ``share`` of the total energy.
        firing: one row per spike source: count range, elements, ``mean_count``,
            ``mean_abs_count``, ``mean_count_per_level`` (mean |count| / max(|count_min|,
            count_max)), ``fired_fraction`` (count != 0) and ``histogram`` (elements per level
            from ``count_min`` to ``count_max``).
        convention: ``"bitplane"`` or ``"count"``.
        costs: the cost table used.
        include: categories billed in the energy (None: the recipe's default).
        memory: whether memory traffic was counted.
        model: class name of the profiled model.
        input_shapes: shapes of the tensor inputs.
        recipe: how linear operators are billed, one of :data:`RECIPES`.
        unknown_ops: aten operators the counter has no rule for (``op``, ``module``,
            ``calls``): they are in no count, and a warning named them.
        analog_sources: spike sources whose output was not on their grid (``name``,
            ``module_type``, ``off_grid``, ``elements``), billed as dense.
        value_spikes: results of operators without a spike rule that held spike-grid values
            when a linear operator read them (``op``, ``module``, ``reader``, ``levels``,
            ``billed``: ``dense`` under ``spike_detection="provenance"``, ``spikes`` under
            ``"value"``).
        readings: whether the counts of the ``neurobench`` / ``spikingjelly`` readings were
            collected (``profile(..., readings=True)``).
        activations: ``(zeros, elements)`` of the ``nn.ReLU`` / ``nn.Sigmoid`` outputs, for
            NeuroBench's activation sparsity (with ``readings``).
    """

    layers: pd.DataFrame
    firing: pd.DataFrame
    convention: str
    costs: Costs
    include: tuple[str, ...] | None
    memory: bool = False
    model: str = ""
    input_shapes: list[list[int]] = field(default_factory=list)
    recipe: str = "operator"
    unknown_ops: list[dict[str, Any]] = field(default_factory=list)
    analog_sources: list[dict[str, Any]] = field(default_factory=list)
    value_spikes: list[dict[str, Any]] = field(default_factory=list)
    readings: bool = False
    activations: tuple[int, int] = (0, 0)

    def __post_init__(self) -> None:
        if self.convention not in CONVENTIONS:
            raise ValueError(f"convention={self.convention!r}: expected one of {CONVENTIONS}")
        self.recipe = resolve_recipe(self.recipe)
        if self.recipe in READINGS and not self.readings:
            raise ValueError(
                f"recipe={self.recipe!r} reads counts that this report did not collect; "
                "profile with readings=True (or recipe=...)"
            )
        self.include = resolve_include(self.include, self.memory, self.recipe)
        for c in (*COUNT_COLUMNS, *RECIPE_FLOAT_COLUMNS):  # reports written before a column
            if c not in self.layers.columns:
                self.layers[c] = 0.0 if c in RECIPE_FLOAT_COLUMNS else 0
        self.layers = _energy_columns(
            self.layers, self.costs, self.include, self.recipe, self.spiking
        )

    @property
    def spiking(self) -> bool:
        """Whether the pass had a spike source that emitted spikes (the model is an SNN)."""
        return len(self.firing) > 0

    def neurobench(self) -> dict[str, float]:
        """NeuroBench's metrics of this pass as its 2.3 release computes them (README,
        "Readings"): ``Effective_MACs``, ``Effective_ACs`` and ``ActivationSparsity`` (zero
        outputs / outputs of the spike sources, ReLUs and sigmoids); per pass, not per sample
        (NeuroBench divides by the batch size)."""
        if not self.readings:
            raise ValueError("neurobench(): profile with readings=True to collect its counts")
        zeros, elements = self.activations
        for hist, lo in zip(self.firing["histogram"], self.firing["count_min"], strict=True):
            elements += sum(hist)
            zeros += hist[-lo] if lo <= 0 < lo + len(hist) else 0
        lin = self.layers[self.layers["category"] == "linear"]
        return {
            "Effective_MACs": float(lin["nb_macs"].sum()),
            "Effective_ACs": float(lin["nb_acs"].sum()),
            "ActivationSparsity": zeros / elements if elements else 0.0,
        }

    # ----------------------------------------------------------------- construction
    @classmethod
    def from_counts(
        cls,
        rows: list[dict[str, Any]],
        firing: list[dict[str, Any]],
        **meta: Any,
    ) -> EnergyReport:
        """Build a report from :meth:`energy.counting.OpCounter.rows` and ``.firing``."""
        data: dict[str, Any] = {k: [r[k] for r in rows] for k in _KEY_COLUMNS}
        for c in COUNT_COLUMNS:
            data[c] = np.array([r[c] for r in rows], dtype=np.int64)
        for c in RECIPE_FLOAT_COLUMNS:
            data[c] = np.array([r.get(c, 0.0) for r in rows], dtype=np.float64)
        stats = {f["name"]: f for f in firing}
        for c in FIRING_COLUMNS:
            data[c] = np.array(
                [
                    float(stats[r["name"]][c])
                    if r["category"] == "neuron" and r["name"] in stats
                    else float("nan")
                    for r in rows
                ],
                dtype=np.float64,
            )
        layers = pd.DataFrame(data)
        fire = pd.DataFrame(
            firing,
            columns=["name", "neuron_type", "count_min", "count_max", "elements",
                     *FIRING_COLUMNS, "histogram"],
        )  # fmt: skip
        return cls(layers=layers, firing=fire, **meta)

    def recost(
        self,
        costs: Costs | str | None = None,
        include: str | Iterable[str] | None = None,
        recipe: str | None = None,
    ) -> EnergyReport:
        """The same counts billed with other ``costs``, ``include`` categories or ``recipe``.

        A new ``recipe`` without ``include`` bills that recipe's default categories; otherwise
        an omitted argument keeps this report's.
        """
        if recipe is not None and include is None:
            chosen: Any = None
        else:
            chosen = self.include if include is None else include
        return EnergyReport(
            layers=self.layers[[*_KEY_COLUMNS, *COUNT_COLUMNS, *RECIPE_FLOAT_COLUMNS,
                                *FIRING_COLUMNS]],
            firing=self.firing.copy(),
            convention=self.convention,
            costs=self.costs if costs is None else get_costs(costs),
            include=chosen,
            memory=self.memory,
            model=self.model,
            input_shapes=list(self.input_shapes),
            recipe=self.recipe if recipe is None else recipe,
            unknown_ops=list(self.unknown_ops),
            analog_sources=list(self.analog_sources),
            value_spikes=list(self.value_spikes),
            readings=self.readings,
            activations=self.activations,
        )  # fmt: skip

    # ----------------------------------------------------------------- totals
    @property
    def energy_pj(self) -> float:
        """Total billed energy in pJ."""
        return float(self.layers["energy_pj"].sum())

    @property
    def energy_mj(self) -> float:
        """Total billed energy in mJ."""
        return self.energy_pj * 1e-9

    @property
    def totals(self) -> dict[str, Any]:
        """Summed counts, energy per category and the total (pJ and mJ)."""
        t: dict[str, Any] = {c: int(self.layers[c].sum()) for c in COUNT_COLUMNS if c != "calls"}
        t["rate_acs"] = float(self.layers["rate_acs"].sum())
        t["acs"] = int(accumulations(t))
        by_cat = self.layers.groupby("category")["compute_pj"].sum()
        t["energy_pj_by_category"] = {
            c: float(by_cat.get(c, 0.0)) for c in COMPUTE_CATEGORIES if c in self.include
        }
        if "memory" in self.include:
            t["energy_pj_by_category"]["memory"] = float(self.layers["memory_pj"].sum())
        t["energy_pj"] = self.energy_pj
        t["energy_mj"] = self.energy_mj
        return t

    def by_layer(self) -> pd.DataFrame:
        """Counts and energy summed per module name (in order of first appearance), with ``acs``
        (:func:`accumulations`) after the counts."""
        cols = [*COUNT_COLUMNS, *RECIPE_FLOAT_COLUMNS, "compute_pj", "memory_pj", "energy_pj",
                "share"]  # fmt: skip
        grouped = self.layers.groupby("name", sort=False)[cols].sum().reset_index()
        grouped.insert(1 + len(COUNT_COLUMNS), "acs", accumulations(grouped))
        return grouped

    def summary(self) -> str:
        """One paragraph: total energy next to the counts and unit costs that produced it."""
        t = self.totals
        c = self.costs
        lines = [
            f"{self.model or 'model'} {self.input_shapes}: {t['energy_mj']:.4f} mJ "
            f"({t['energy_pj']:.6g} pJ), recipe={self.recipe}, convention={self.convention}, "
            f"costs={c.name}, include={','.join(self.include)}",
            f"  MACs {t['macs']:,} x {c.e_mac_pj} pJ; ACs {t['acs']:,} x {c.e_ac_pj} pJ "
            f"(synops {t['synops']:,}, shift-adds {t['shift_adds']:,}, bias adds "
            f"{t['bias_adds']:,}, other adds {t['adds']:,}); muls {t['muls']:,} x {c.e_mul_pj} pJ; "
            f"specials {t['specials']:,} x {c.e_special_pj} pJ; neuron updates "
            f"{t['neuron_updates']:,} x {c.e_neuron_pj} pJ",
        ]
        if self.memory:
            lines.append(
                f"  memory: weights {t['weight_values']:,} + activations {t['act_values']:,} "
                f"values x {c.bits} bit, spikes {t['spike_bits']:,} bit; {c.e_sram_pj} pJ / 64 bit"
            )
        if self.recipe != "operator":
            text = RECIPE_TEXT[self.recipe]
            lines.append(f"  linear operators billed by the {self.recipe!r} recipe: {text}")
        lines.append(
            "  by category (pJ): "
            + ", ".join(f"{k} {v:.6g}" for k, v in t["energy_pj_by_category"].items())
        )
        if self.unknown_ops:
            ops = sorted({u["op"] for u in self.unknown_ops})
            lines.append(f"  NOT COUNTED: {len(ops)} operator(s) without a rule: {', '.join(ops)}")
        if self.value_spikes:
            found = ", ".join(f"{v['op']} in {v['module']}" for v in self.value_spikes)
            lines.append(f"  results without a spike rule that held spikes by value: {found}")
        if self.analog_sources:
            names = ", ".join(a["name"] for a in self.analog_sources)
            lines.append(f"  spike sources with analog (off-grid) output, billed as dense: {names}")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()

    # ----------------------------------------------------------------- exports
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready content: metadata, costs, totals, layers and firing statistics."""
        layers = self.layers.astype(object).where(self.layers.notna(), None)
        return {
            "format": "neurofeat.energy.report",
            "version": FORMAT_VERSION,
            "model": self.model,
            "input_shapes": self.input_shapes,
            "recipe": self.recipe,
            "convention": self.convention,
            "include": list(self.include),
            "memory": self.memory,
            "costs": self.costs.to_dict(),
            "totals": self.totals,
            "layers": layers.to_dict(orient="records"),
            "firing": self.firing.to_dict(orient="records"),
            "unknown_ops": list(self.unknown_ops),
            "analog_sources": list(self.analog_sources),
            "value_spikes": list(self.value_spikes),
            "readings": self.readings,
            "activations": list(self.activations),
        }

    def to_json(self, path: str | os.PathLike[str]) -> Path:
        """Write :meth:`to_dict` as JSON, atomically."""
        return write_atomic(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def from_json(cls, path: str | os.PathLike[str]) -> EnergyReport:
        """Read a report written by :meth:`to_json`."""
        p = Path(path)
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise FileNotFoundError(f"energy report {str(p)!r} does not exist") from None
        except json.JSONDecodeError as e:
            raise ValueError(f"energy report {str(p)!r} is not valid JSON: {e}") from None
        if not isinstance(data, dict) or data.get("format") != "neurofeat.energy.report":
            raise ValueError(f"{str(p)!r} is not a neurofeat energy report (field 'format')")
        if data.get("version") not in (1, FORMAT_VERSION):
            raise ValueError(
                f"{str(p)!r}: report version {data.get('version')!r}, expected 1 or "
                f"{FORMAT_VERSION}"
            )
        layers = pd.DataFrame(data["layers"])
        for c in (*COUNT_COLUMNS, *RECIPE_FLOAT_COLUMNS):  # version 1 had no recipe columns
            if c not in layers.columns:
                layers[c] = 0.0 if c in RECIPE_FLOAT_COLUMNS else 0
        keep = [*_KEY_COLUMNS, *COUNT_COLUMNS, *RECIPE_FLOAT_COLUMNS, *FIRING_COLUMNS]
        layers = layers[keep] if len(layers) else pd.DataFrame(columns=keep)
        for c in COUNT_COLUMNS:
            layers[c] = layers[c].astype("int64")
        for c in RECIPE_FLOAT_COLUMNS:
            layers[c] = layers[c].astype(float)
        for c in FIRING_COLUMNS:
            layers[c] = layers[c].astype(float)
        return cls(
            layers=layers,
            firing=pd.DataFrame(data["firing"]),
            convention=data["convention"],
            costs=Costs.from_dict(data["costs"]),
            include=tuple(data["include"]),
            memory=bool(data["memory"]),
            model=data.get("model", ""),
            input_shapes=data.get("input_shapes", []),
            recipe=data.get("recipe", "operator"),
            unknown_ops=data.get("unknown_ops", []),
            analog_sources=data.get("analog_sources", []),
            value_spikes=data.get("value_spikes", []),
            readings=bool(data.get("readings", False)),
            activations=tuple(data.get("activations", (0, 0))),
        )

    def to_csv(self, path: str | os.PathLike[str]) -> Path:
        """Write the per-layer table as CSV, atomically."""
        return write_atomic(path, self.layers.to_csv(index=False))

    def to_markdown(self, path: str | os.PathLike[str] | None = None) -> str:
        """Summary plus the per-layer table (counts next to energy) as Markdown.

        Written atomically to ``path`` when given; the text is returned either way.
        """
        cols = ["name", "op", "category", "input_kind", "macs", "synops", "shift_adds",
                "bias_adds", "adds", "muls", "specials", "neuron_updates", "fired_fraction",
                "mean_count_per_level", "energy_pj", "share"]  # fmt: skip
        table = self.layers[cols].copy()
        table["share"] = (100 * table["share"]).map(lambda s: f"{s:.2f}%")
        table["energy_pj"] = table["energy_pj"].map(lambda e: f"{e:.6g}")
        for c in ("fired_fraction", "mean_count_per_level"):
            table[c] = table[c].map(lambda f: "" if pd.isna(f) else f"{f:.4f}")
        text = "\n".join(
            [
                f"# Energy report: {self.model or 'model'}",
                "",
                "```",
                self.summary(),
                "```",
                "",
                markdown_table(table),
                "",
            ]
        )
        if path is not None:
            write_atomic(path, text)
        return text


def with_others(
    df: pd.DataFrame, top: int | None, by: str, sums: list[str], name: str = "name"
) -> pd.DataFrame:
    """The ``top`` rows of ``df`` with the largest ``by`` (all when None), in ``df``'s order,
    then one ``others (K layers)`` row holding the sums of the rest in the columns ``sums``
    (other columns NaN there), so that a table or plot of the top rows accounts for all."""
    if top is None or len(df) <= top:
        return df
    keep = df.index.isin(df[by].nlargest(top).index)
    rest = df[~keep]
    row = {name: f"others ({len(rest)} layers)", **{c: rest[c].sum() for c in sums}}
    return pd.concat([df[keep], pd.DataFrame([row])], ignore_index=True)


def markdown_table(df: pd.DataFrame) -> str:
    """A GitHub Markdown table (pandas' own needs the optional ``tabulate`` package): the one
    Markdown table of the reports and the ``neurofeat`` command line. Whole numbers get thousands
    separators, other values print in full, ``|`` is escaped."""

    def cell(v: Any) -> str:
        if isinstance(v, float) and v.is_integer():
            return f"{int(v):,}"
        if isinstance(v, int):
            return f"{v:,}"
        return str(v).replace("|", "\\|")

    header = "| " + " | ".join(map(str, df.columns)) + " |"
    rule = "|" + "|".join("---" for _ in df.columns) + "|"
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join([header, rule, *body])
