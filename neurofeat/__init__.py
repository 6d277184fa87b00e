"""neurofeat: event input, the E-S2Feat network, training, evaluation and the command line.

Built on the sibling packages ``neurons`` (spiking neurons) and ``energy`` (operation counting and
energy estimates). Dependencies point one way: ``neurofeat -> energy -> neurons``.

The networks live in :mod:`neurofeat.models` (``build_model("superevent" | "ann" | "snn")``),
dataset readers and the event simulator in :mod:`neurofeat.data`, the command line's library
functions in :mod:`neurofeat.workflows`.
"""

from neurofeat.features.keypoints import (
    Keypoints,
    detect_keypoints,
    detect_keypoints_batch,
    sample_descriptors,
    sample_descriptors_bilinear,
)
from neurofeat.features.matching import mutual_nearest_neighbours
from neurofeat.input.crop import (
    center_crop,
    check_size,
    crop_offset,
    keypoints_to_crop,
    keypoints_to_full,
    valid_crop_size,
)

# ``mcts`` itself stays in its module: re-exporting it would hide ``neurofeat.input.mcts``.
from neurofeat.input.mcts import DEFAULT_WINDOWS_MS, MCTSAccumulator, mcts_batch
from neurofeat.input.validation import validate_events

__version__ = "0.1.0"
__all__ = [
    "DEFAULT_WINDOWS_MS",
    "Keypoints",
    "MCTSAccumulator",
    "__version__",
    "center_crop",
    "check_size",
    "crop_offset",
    "detect_keypoints",
    "detect_keypoints_batch",
    "keypoints_to_crop",
    "keypoints_to_full",
    "mcts_batch",
    "mutual_nearest_neighbours",
    "sample_descriptors",
    "sample_descriptors_bilinear",
    "valid_crop_size",
    "validate_events",
]
