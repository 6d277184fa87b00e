"""What a built network holds: its spiking sites, with their count ranges, steps and bounds."""

from __future__ import annotations

import pandas as pd
from torch import nn

from neurons import MultiLevelNode

__all__ = ["spiking_sites"]

SITE_COLUMNS = (
    "name",
    "type",
    "conversion",
    "count_min",
    "count_max",
    "step",
    "bound",
    "bound_value",
)


def spiking_sites(model: nn.Module) -> pd.DataFrame:
    """One row per multi-level neuron: name, type, count range, step and bound.

    ``conversion`` is ``"paper"`` for a neuron that replaced an activation and ``"all"`` for one
    the spike-driven conversion put at a :class:`~neurofeat.models.sites.SpikeSite`.
    """
    rows = []
    for name, m in model.named_modules():
        if isinstance(m, MultiLevelNode):
            bound_attr = "y_max" if hasattr(m, "y_max") else "x_max"
            bound = getattr(m, bound_attr, None)
            rows.append(
                {
                    "name": name,
                    "type": type(m).__name__,
                    "conversion": "all" if getattr(m, "at_spike_site", False) else "paper",
                    "count_min": m.count_min if bound is not None else None,
                    "count_max": m.count_max if bound is not None else None,
                    "step": m.step if bound is not None else None,
                    "bound": bound_attr,
                    "bound_value": None if bound is None else float(bound),
                }
            )
    return pd.DataFrame(rows, columns=list(SITE_COLUMNS))
