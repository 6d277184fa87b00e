"""Event input: validation, the MCTS surface (the only place one is computed), recordings,
crops and the sample.

Everything at this boundary uses one size convention, (height, width), named ``sensor_hw`` for a
sensor and ``resolution`` / ``crop`` for a network input. ``mcts`` itself stays in its module:
re-exporting it would hide the module ``neurofeat.input.mcts``.
"""

from __future__ import annotations

from neurofeat._lazy import lazy_exports

#: Public names and their modules. They load on first use, so that the torch-free size checks
#: (:mod:`.sizes`, read by the command line) and ``import neurofeat`` stay light; recordings
#: and the sample read dataset files (h5py, OpenCV).
_EXPORTS = {
    "DEFAULT_WINDOWS_MS": ".mcts",
    "MCTSAccumulator": ".mcts",
    "PolarityConvention": ".validation",
    "Recording": ".recording",
    "SIZE_MULTIPLE": ".sizes",
    "TIME_UNITS": ".validation",
    "TimeUnit": ".validation",
    "ValidatedEvents": ".validation",
    "center_crop": ".crop",
    "check_size": ".sizes",
    "crop_offset": ".crop",
    "detect_polarity_convention": ".validation",
    "keypoints_to_crop": ".crop",
    "keypoints_to_full": ".crop",
    "load_recording": ".recording",
    "load_sample": ".sample",
    "make_sample": ".sample",
    "mcts_batch": ".mcts",
    "mcts_num_channels": ".mcts",
    "parse_resolution": ".sizes",
    "sample_config": ".sample",
    "sample_path": ".sample",
    "valid_crop_size": ".sizes",
    "validate_events": ".validation",
}

__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)

__all__ = [
    "DEFAULT_WINDOWS_MS",
    "MCTSAccumulator",
    "PolarityConvention",
    "Recording",
    "SIZE_MULTIPLE",
    "TIME_UNITS",
    "TimeUnit",
    "ValidatedEvents",
    "center_crop",
    "check_size",
    "crop_offset",
    "detect_polarity_convention",
    "keypoints_to_crop",
    "keypoints_to_full",
    "load_recording",
    "load_sample",
    "make_sample",
    "mcts_batch",
    "mcts_num_channels",
    "parse_resolution",
    "sample_config",
    "sample_path",
    "valid_crop_size",
    "validate_events",
]
