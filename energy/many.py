"""Energy over many inputs: a recording's time course or a data set, not one surface.

A spiking network's cost depends on its input, so one profiled surface is a sample of one.
:func:`profile_many` profiles every input of an iterable (or a ``DataLoader``) with
:func:`energy.profile`, one pass each, and returns a :class:`ManyReport`: one row per input
(its totals and any per-input values given, e.g. the time and the active-pixel fraction), and
the mean, standard deviation and 95 % interval of the mean (Student's t) of every total and of
every layer's energy, synaptic operations, MACs and firing rate.

**Past one machine.** Inside a ``torch.distributed`` process group (``torchrun``), each rank
profiles the inputs ``i`` with ``i % world_size == rank`` and the per-input rows are gathered
once at the end; every rank then computes the statistics from the same rows in input order, so
the totals are the same, bit for bit, for any number of ranks. A rank that fails sends its
error instead of its rows, and every rank then raises it, naming the rank.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch import nn

from .profiling import profile
from .report import EnergyReport

__all__ = ["TOTAL_COLUMNS", "ManyReport", "profile_many"]

#: The totals of each input that :class:`ManyReport` keeps and summarises.
TOTAL_COLUMNS = ("macs", "synops", "acs", "shift_adds", "neuron_updates", "energy_pj")
#: The per-layer values summarised over inputs.
LAYER_COLUMNS = ("energy_pj", "synops", "macs")


def _interval(values: np.ndarray) -> tuple[float, float, float, float]:
    """``(mean, std, lo, hi)``: the sample standard deviation and the 95 % Student-t interval
    of the mean (lo = hi = mean for a single value)."""
    n = len(values)
    mean = float(np.mean(values)) if n else float("nan")
    if n < 2:
        return mean, 0.0 if n else float("nan"), mean, mean
    from scipy.stats import t

    std = float(np.std(values, ddof=1))
    half = float(t.ppf(0.975, n - 1)) * std / math.sqrt(n)
    return mean, std, mean - half, mean + half


def _trim() -> None:
    """Give glibc's freed heap memory back to the system (``malloc_trim(0)``; nothing elsewhere).

    A profile allocates and frees many blocks of many sizes; without this the heap keeps the
    holes, and over a recording the process grew by ~10 MB per window (1.71 GB after 198
    windows at 240x320, against 0.86 GB for one): flat with it, for ~9 ms a window
    (``benchmarks/energy_windows.py``)."""
    try:
        ctypes.CDLL(None).malloc_trim(0)
    except (OSError, AttributeError):
        pass


def _record(report: EnergyReport) -> dict[str, Any]:
    """What one input contributes: its totals, its layers' values, its neurons' firing."""
    t = report.totals
    layers = report.by_layer()
    return {
        "totals": {c: t[c] for c in TOTAL_COLUMNS},
        "layers": {
            c: dict(zip(layers["name"], layers[c].tolist(), strict=True)) for c in LAYER_COLUMNS
        },  # fmt: skip
        "firing": dict(zip(report.firing["name"], report.firing["fired_fraction"], strict=True)),
    }


@dataclass
class ManyReport:
    """The energy of many inputs (:func:`profile_many`).

    Attributes:
        rows: one row per input, in input order: ``index``, the per-input values given
            (``meta``), then the totals of :data:`TOTAL_COLUMNS` and ``energy_mj``.
        first: the report of the first input (metadata, costs, the layers' structure).
        records: the per-input records the statistics are computed from.
    """

    rows: pd.DataFrame
    first: EnergyReport
    records: list[dict[str, Any]] = field(repr=False)

    @property
    def count(self) -> int:
        return len(self.rows)

    def totals(self) -> pd.DataFrame:
        """One row per total: ``mean``, ``std``, ``ci_lo``, ``ci_hi`` (95 % of the mean),
        ``min``, ``max``, and ``sum`` (exact integers for counts)."""
        out = []
        for c in (*TOTAL_COLUMNS, "energy_mj"):
            v = self.rows[c].to_numpy()
            mean, std, lo, hi = _interval(v.astype(np.float64))
            total = int(v.sum()) if v.dtype.kind in "iu" else float(v.sum())
            out.append({"total": c, "mean": mean, "std": std, "ci_lo": lo, "ci_hi": hi,
                        "min": v.min().item(), "max": v.max().item(), "sum": total})  # fmt: skip
        return pd.DataFrame(out)

    def layers(self) -> pd.DataFrame:
        """One row per layer (the first input's order): for each of energy_pj, synops, macs its
        ``_mean``, ``_std``, ``_ci_lo``, ``_ci_hi``, and ``fired_mean`` / ``fired_std`` /
        ``fired_ci_lo`` / ``fired_ci_hi`` for neuron layers (NaN elsewhere); sorted as the
        network runs."""
        names = list(dict.fromkeys(n for r in self.records for n in r["layers"]["energy_pj"]))
        data: dict[str, Any] = {"name": names}  # every layer any input ran, first-seen order
        for c in LAYER_COLUMNS:
            stats = [_interval(np.array([r["layers"][c].get(n, 0) for r in self.records],
                                        dtype=np.float64)) for n in names]  # fmt: skip
            for k, key in enumerate(("mean", "std", "ci_lo", "ci_hi")):
                data[f"{c}_{key}"] = [s[k] for s in stats]
        fired = []
        for n in names:  # over the inputs where the neuron ran
            seen = np.array([r["firing"][n] for r in self.records if n in r["firing"]])
            fired.append(_interval(seen) if len(seen) else (float("nan"),) * 4)
        for k, key in enumerate(("mean", "std", "ci_lo", "ci_hi")):
            data[f"fired_{key}"] = [s[k] for s in fired]
        return pd.DataFrame(data)

    def correlation(self, a: str, b: str = "energy_pj") -> float:
        """Pearson's correlation of two columns of :attr:`rows` (NaN when one is constant)."""
        x, y = self.rows[a].to_numpy(float), self.rows[b].to_numpy(float)
        if len(x) < 2 or x.std() == 0 or y.std() == 0:
            return float("nan")
        return float(np.corrcoef(x, y)[0, 1])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``count``, ``rows``, ``totals`` and ``layers`` (NaN as None)."""

        def clean(df: pd.DataFrame) -> list[dict[str, Any]]:
            return df.astype(object).where(df.notna(), None).to_dict("records")

        return {
            "count": self.count,
            "recipe": self.first.recipe,
            "convention": self.first.convention,
            "costs": self.first.costs.name,
            "rows": clean(self.rows),
            "totals": clean(self.totals()),
            "layers": clean(self.layers()),
        }


def _inputs(item: Any) -> tuple[tuple[Any, ...], dict[str, Any]]:
    """The model inputs of one item and its per-input values: a tensor, a ``(tensor, mapping)``
    pair (the mapping: its values), or a DataLoader tuple (its first element)."""
    if isinstance(item, torch.Tensor):
        return (item,), {}
    if isinstance(item, (tuple, list)) and item and isinstance(item[0], torch.Tensor):
        if len(item) == 2 and isinstance(item[1], Mapping):
            return (item[0],), dict(item[1])
        return (item[0],), {}
    raise TypeError(
        f"profile_many: each input must be a tensor or a (tensor, ...) tuple, got {type(item)}"
    )


def profile_many(
    model: nn.Module,
    inputs: Iterable[Any],
    *,
    meta: Iterable[Mapping[str, Any]] | None = None,
    progress: Any = None,
    **profile_kwargs: Any,
) -> ManyReport:
    """Profile ``model`` on every input of ``inputs`` and summarise the energies.

    Args:
        model: the network; an SNN is calibrated once, before (its bounds serve every input).
        inputs: tensors (one :func:`energy.profile` pass each, e.g. ``[1, 10, H, W]``),
            ``(tensor, {name: value})`` pairs (the values go into :attr:`ManyReport.rows`), or a
            ``DataLoader`` whose items are tensors or ``(tensor, ...)`` tuples. Inputs of a batch
            are profiled as one pass (their counts summed): give batches of one for per-input
            statistics. In a process group every rank iterates every input and profiles its
            share: do not shard the inputs again (no ``DistributedSampler``).
        meta: per-input values kept in :attr:`ManyReport.rows` (e.g. ``{"time_s": ...,
            "active_fraction": ...}``), aligned with ``inputs``.
        progress: a callable wrapping the iterable (e.g. ``tqdm``), or None.
        profile_kwargs: :func:`energy.profile`'s options (``costs``, ``recipe``, ...).

    Raises:
        ValueError: no input; RuntimeError: a rank failed (in a process group), naming it.
    """
    import torch.distributed as dist

    rank, world = 0, 1
    if dist.is_available() and dist.is_initialized():
        rank, world = dist.get_rank(), dist.get_world_size()
    metas = iter(meta) if meta is not None else None
    mine: list[tuple[int, dict[str, Any], dict[str, Any]]] = []
    first: EnergyReport | None = None
    error = None
    items = progress(inputs) if progress is not None else inputs
    try:
        for i, item in enumerate(items):
            args, extra = _inputs(item)
            if metas is not None:
                try:
                    extra.update(next(metas))
                except StopIteration:
                    raise ValueError(
                        f"profile_many: meta ends at input {i}, before the inputs"
                    ) from None
            if i % world != rank:
                continue
            report = profile(model, *args, **profile_kwargs)
            first = first or report
            mine.append((i, extra, _record(report)))
            del report
            _trim()
    except Exception as err:  # sent to every rank, so that none waits for a dead one
        if world == 1:
            raise
        error = f"rank {rank}: {type(err).__name__}: {' '.join(str(err).split())}"
    if world > 1 and error is None and not mine:
        error = f"rank {rank} got no input: fewer inputs than the {world} ranks"
    if world > 1:
        gathered: list[Any] = [None] * world
        dist.all_gather_object(gathered, {"rows": mine, "error": error})
        errors = [g["error"] for g in gathered if g["error"]]
        if errors:
            raise RuntimeError(errors[0])
        mine = sorted((r for g in gathered for r in g["rows"]), key=lambda r: r[0])
    if not mine or first is None:
        raise ValueError("profile_many: no inputs to profile")
    rows = pd.DataFrame([{"index": i, **extra, **rec["totals"]} for i, extra, rec in mine])
    rows["energy_mj"] = rows["energy_pj"] * 1e-9
    return ManyReport(rows, first, [rec for _, _, rec in mine])
