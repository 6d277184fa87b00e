"""The ledger: the counter's rows, firing statistics and findings, resolved at the end.

One row per (module, operator, category, input kind) holds integer counts
(:data:`COUNT_COLUMNS`); counts that are tensors (synaptic operations from a pass over a spike
tensor) are kept as parts and resolved in one device sync by :meth:`Ledger.rows`. The firing
statistics of every spike source are its histogram of spike levels, added over calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import torch

from .semantics import align_histogram

__all__ = ["COUNT_COLUMNS", "RECIPE_FLOAT_COLUMNS", "Ledger", "ROOT"]

COUNT_COLUMNS = (
    "calls",
    "macs",
    "synops",
    "shift_adds",
    "bias_adds",
    "adds",
    "muls",
    "specials",
    "neuron_updates",
    "weight_values",
    "act_values",
    "spike_bits",
    "spike_macs",
    "encoding_macs",
    "nb_macs",
    "nb_acs",
    "sj_macs",
    "sj_acs",
)
#: Float columns: ``rate_acs`` (``Σ|n|·MACs/numel`` of spike operands, the readings' ``fr·FLOPs``).
RECIPE_FLOAT_COLUMNS = ("rate_acs",)
ROOT = "(root)"
#: The row's tensor-valued columns, resolved together.
_PART_COLUMNS = ("synops", "shift_adds", "macs", "spike_macs", "rate_acs", "nb_macs", "nb_acs",
                 "sj_macs", "sj_acs")  # fmt: skip


@dataclass
class Row:
    values: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNT_COLUMNS, 0))
    parts: dict[str, list[Any]] = field(default_factory=dict)

    def add(self, column: str, value: Any) -> None:
        """Add ``value`` (a Python number, or a 0-dim tensor resolved at the end)."""
        if isinstance(value, torch.Tensor) or column == "rate_acs":
            self.parts.setdefault(column, []).append(value)
        else:
            self.values[column] += value


@dataclass
class _Firing:
    neuron_type: str
    count_min: int
    count_max: int
    histogram: torch.Tensor
    outside: torch.Tensor  # elements outside [count_min, count_max]: a broken neuron contract


class Ledger:
    """Rows, firing statistics, unknown operators, analog sources and value-detected spikes."""

    def __init__(self) -> None:
        self._rows: dict[tuple[str, str, str, str], Row] = {}
        self._firing: dict[str, _Firing] = {}
        self.unknown: dict[tuple[str, str], int] = {}  # (module, aten op) -> calls, no rule
        self.analog: dict[str, tuple[str, int, int]] = {}  # sources with off-grid values
        self.suspects: dict[tuple[str, str], dict[str, Any]] = {}  # safety net findings
        self.encoding: Row | None = None  # the readings' encoding layer (first linear op)

    def row(self, name: str, op: str, category: str, kind: str) -> Row:
        key = (name, op, category, kind)
        row = self._rows.get(key)
        if row is None:
            row = self._rows[key] = Row()
        row.values["calls"] += 1
        return row

    def fired(self, name: str, module_type: str, lo: int, hi: int, hist: torch.Tensor,
              outside: torch.Tensor) -> None:  # fmt: skip
        """Add one call's histogram of spike levels to the source's statistics."""
        prev = self._firing.get(name)
        if prev is None:
            self._firing[name] = _Firing(module_type, lo, hi, hist, outside)
        elif (prev.count_min, prev.count_max) == (lo, hi):
            prev.histogram = prev.histogram + hist
            prev.outside = prev.outside + outside
        else:  # an observed range that moved between calls: align both histograms
            new_lo, new_hi = min(lo, prev.count_min), max(hi, prev.count_max)
            prev.histogram = align_histogram(prev.histogram, prev.count_min, new_lo, new_hi) + \
                align_histogram(hist, lo, new_lo, new_hi)  # fmt: skip
            prev.count_min, prev.count_max = new_lo, new_hi
            prev.outside = prev.outside + outside

    def off_grid(self, name: str, module_type: str, off: int, elements: int) -> None:
        prev = self.analog.get(name)
        seen = (prev[1], prev[2]) if prev else (0, 0)
        self.analog[name] = (module_type, seen[0] + off, seen[1] + elements)

    # ------------------------------------------------------------------ results
    def unknown_ops(self) -> list[dict[str, Any]]:
        """aten operators without a rule: ``op``, ``module``, ``calls``."""
        return [
            {"op": op, "module": module, "calls": calls}
            for (module, op), calls in sorted(self.unknown.items(), key=lambda kv: kv[0][::-1])
        ]

    def analog_sources(self) -> list[dict[str, Any]]:
        """Spike sources whose output was off their grid (billed as dense)."""
        return [
            {"name": name, "module_type": kind, "off_grid": off, "elements": n}
            for name, (kind, off, n) in self.analog.items()
        ]

    def value_spikes(self) -> list[dict[str, Any]]:
        """Results of operators without a spike rule that held spike-grid values when a linear
        operator read them (``op``, ``module``, ``reader``, ``levels``, ``billed``)."""
        return list(self.suspects.values())

    def rows(self) -> list[dict[str, Any]]:
        """One dict per (module, op, category, input kind); tensor counts resolved in one sync."""
        tensors: list[torch.Tensor] = []
        where: list[tuple[int, str]] = []
        plain: list[dict[str, list[float]]] = []
        for r, row in enumerate(self._rows.values()):
            numbers: dict[str, list[float]] = {}
            for column, parts in row.parts.items():
                for p in parts:
                    if isinstance(p, torch.Tensor):
                        tensors.append(p.reshape(()).double())
                        where.append((r, column))
                    else:
                        numbers.setdefault(column, []).append(p)
            plain.append(numbers)
        if tensors:
            device = tensors[0].device
            values = torch.stack([t.to(device) for t in tensors]).tolist()
            for (r, column), value in zip(where, values, strict=True):
                plain[r].setdefault(column, []).append(value)
        result = []
        for (name, op, category, kind), row, sums in zip(
            self._rows, self._rows.values(), plain, strict=True
        ):
            counts: dict[str, Any] = dict(row.values)
            counts["rate_acs"] = 0.0
            for column, values in sums.items():
                total = math.fsum(values)
                if column == "rate_acs":
                    counts[column] = total
                else:
                    counts[column] += int(round(total))
            result.append(
                {"name": name, "op": op, "category": category, "input_kind": kind, **counts}
            )
        return result

    def firing(self) -> list[dict[str, Any]]:
        """Firing statistics of each neuron module, from its histogram of spike levels.

        Raises:
            ValueError: a neuron emitted counts outside its declared ``count_min..count_max``.
        """
        result = []
        for name, f in self._firing.items():
            outside = int(f.outside)
            if outside:
                raise ValueError(
                    f"neuron {name!r} ({f.neuron_type}) emitted {outside} counts outside its "
                    f"range count_min..count_max = {f.count_min}..{f.count_max}; its count "
                    "range does not match its output"
                )
            hist = [int(h) for h in f.histogram.tolist()]
            levels = range(f.count_min, f.count_min + len(hist))
            total = sum(hist)
            sum_count = sum(c * h for c, h in zip(levels, hist, strict=True))
            sum_abs = sum(abs(c) * h for c, h in zip(levels, hist, strict=True))
            zero_index = -f.count_min
            fired = total - (hist[zero_index] if 0 <= zero_index < len(hist) else 0)
            level_max = max(-f.count_min, f.count_max, 1)
            result.append(
                {
                    "name": name,
                    "neuron_type": f.neuron_type,
                    "count_min": f.count_min,
                    "count_max": f.count_max,
                    "elements": total,
                    "mean_count": sum_count / total if total else 0.0,
                    "mean_abs_count": sum_abs / total if total else 0.0,
                    "mean_count_per_level": sum_abs / total / level_max if total else 0.0,
                    "fired_fraction": fired / total if total else 0.0,
                    "histogram": hist,
                }
            )
        return result
