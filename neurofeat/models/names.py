"""The names a network and its weights are asked for by (no torch: the command line reads them
for ``--help``)."""

from __future__ import annotations

__all__ = [
    "DEFAULT_WEIGHTS",
    "MODEL_NAMES",
    "RANDOM_WEIGHTS",
    "SHIPPED_GATED_WEIGHTS",
    "SHIPPED_WEIGHTS",
]

MODEL_NAMES: tuple[str, ...] = ("superevent", "ann", "snn")
"""The built-in networks (:func:`neurofeat.models.register_model` adds more)."""

SHIPPED_WEIGHTS = "shipped"
"""``weights=`` value (and ``--weights shipped``) for the weights that ship with neurofeat."""

SHIPPED_GATED_WEIGHTS = "shipped-gated"
"""``weights=`` value (and ``--weights shipped-gated``) for the activity-gated spike-driven SNN
that ships with neurofeat (``snn`` only: ``all`` sites, D=4, fine-tuned gated; issue 29)."""

RANDOM_WEIGHTS = "random"
"""``weights=`` value (and ``--weights random``) for seeded random weights."""

DEFAULT_WEIGHTS = SHIPPED_WEIGHTS
"""What every command and workflow loads when it is not told otherwise."""
