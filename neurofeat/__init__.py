"""neurofeat: event input, the E-S2Feat network, training, evaluation and the command line.

Built on the sibling packages ``neurons`` (spiking neurons) and ``energy`` (operation counting and
energy estimates). Dependencies point one way: ``neurofeat -> energy -> neurons``.

The folders are the stages of the pipeline: :mod:`neurofeat.input` (event validation, MCTS,
recordings, crops), :mod:`neurofeat.data` (dataset readers, the simulator, labels),
:mod:`neurofeat.models` (the networks, checkpoints and the one resolver ``load_model(name,
weights="shipped" | "random" | PATH)``), :mod:`neurofeat.features` (keypoints, descriptors,
matching), :mod:`neurofeat.training`, :mod:`neurofeat.evaluation` and :mod:`neurofeat.app` (the
command line). :mod:`neurofeat.workflows` gathers the commands' library functions for notebooks.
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
