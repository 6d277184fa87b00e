"""The library functions behind the command line, in one place for notebooks.

Each ``neurofeat`` command is a thin layer over one of these (they live in their stage folders):

* :func:`load_model` — the one entry point to a network by name, with the shipped (default),
  random or checkpoint weights (:mod:`neurofeat.models.loading`); ``recording=`` calibrates an
  SNN on MCTS surfaces of a recording as the commands do (``prepare_model`` is its 0.1 name);
* :func:`energy_document`, :func:`firing_rate_table`, :func:`model_info` — the reports of
  ``neurofeat energy``, ``firing-rates`` and ``info`` (:mod:`neurofeat.app.reports`);
* :func:`detect_and_match` / :func:`draw_matches` — ``neurofeat detect``
  (:mod:`neurofeat.features`).
"""

from neurofeat.app.reports import (
    DEFAULT_RESOLUTION,
    compare_document,
    energy_document,
    firing_rate_table,
    model_info,
)
from neurofeat.features.drawing import draw_matches, event_frame
from neurofeat.features.matching import Matches, detect_and_match
from neurofeat.models import (
    RANDOM_WEIGHTS,
    SHIPPED_ANN,
    SHIPPED_WEIGHTS,
    LoadedModel,
    load_model,
    prepare_model,
    shipped_weights_path,
    spiking_sites,
)

PreparedModel = LoadedModel
"""The 0.1 name of :class:`LoadedModel`."""
TRAINED_ANN = SHIPPED_ANN
trained_ann_path = shipped_weights_path

__all__ = [
    "DEFAULT_RESOLUTION",
    "RANDOM_WEIGHTS",
    "SHIPPED_WEIGHTS",
    "TRAINED_ANN",
    "LoadedModel",
    "Matches",
    "PreparedModel",
    "compare_document",
    "detect_and_match",
    "draw_matches",
    "energy_document",
    "event_frame",
    "firing_rate_table",
    "load_model",
    "model_info",
    "prepare_model",
    "spiking_sites",
    "trained_ann_path",
]
