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

from __future__ import annotations

from neurofeat._lazy import lazy_exports

#: Public names and the module each lives in. They load on first use (PEP 562), so that
#: ``import neurofeat`` and the command line's ``--help`` do not import torch.
_EXPORTS = {
    "Keypoints": "neurofeat.features.keypoints",
    "detect_keypoints": "neurofeat.features.keypoints",
    "detect_keypoints_batch": "neurofeat.features.keypoints",
    "sample_descriptors": "neurofeat.features.keypoints",
    "sample_descriptors_bilinear": "neurofeat.features.keypoints",
    "mutual_nearest_neighbours": "neurofeat.features.matching",
    "center_crop": "neurofeat.input.crop",
    "check_size": "neurofeat.input.crop",
    "crop_offset": "neurofeat.input.crop",
    "keypoints_to_crop": "neurofeat.input.crop",
    "keypoints_to_full": "neurofeat.input.crop",
    "valid_crop_size": "neurofeat.input.crop",
    # ``mcts`` itself stays in its module: re-exporting it would hide ``neurofeat.input.mcts``.
    "DEFAULT_WINDOWS_MS": "neurofeat.input.mcts",
    "MCTSAccumulator": "neurofeat.input.mcts",
    "mcts_batch": "neurofeat.input.mcts",
    "validate_events": "neurofeat.input.validation",
}

__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)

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
