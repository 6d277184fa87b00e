"""neurofeat: event input, the E-S2Feat network, training, evaluation and the command line.

Built on the sibling packages ``neurons`` (spiking neurons) and ``energy`` (operation counting and
energy estimates). Dependencies point one way: ``neurofeat -> energy -> neurons``.

The networks live in :mod:`neurofeat.models` (``build_model("superevent" | "ann" | "snn")``),
dataset readers and the event simulator in :mod:`neurofeat.data`, the command line's library
functions in :mod:`neurofeat.workflows`.
"""

from neurofeat.crop import (
    center_crop,
    check_size,
    crop_offset,
    keypoints_to_crop,
    keypoints_to_full,
    valid_crop_size,
)
from neurofeat.events import validate_events
from neurofeat.keypoints import (
    Keypoints,
    detect_keypoints,
    detect_keypoints_batch,
    sample_descriptors,
    sample_descriptors_bilinear,
)
from neurofeat.matching import mutual_nearest_neighbours

# ``mcts`` itself stays in its module: re-exporting it would hide the module ``neurofeat.mcts``.
from neurofeat.mcts import DEFAULT_WINDOWS_MS, MCTSAccumulator, mcts_batch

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
