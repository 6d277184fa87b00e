"""Event input: validation, the MCTS surface (the only place one is computed), recordings,
crops and the sample.

Everything at this boundary uses one size convention, (height, width), named ``sensor_hw`` for a
sensor and ``resolution`` / ``crop`` for a network input. ``mcts`` itself stays in its module:
re-exporting it would hide the module ``neurofeat.input.mcts``.
"""

import importlib
from typing import Any

from .crop import (
    SIZE_MULTIPLE,
    center_crop,
    check_size,
    crop_offset,
    keypoints_to_crop,
    keypoints_to_full,
    valid_crop_size,
)
from .mcts import (
    DEFAULT_WINDOWS_MS,
    MCTSAccumulator,
    mcts_batch,
    mcts_num_channels,
)
from .validation import (
    TIME_UNITS,
    PolarityConvention,
    TimeUnit,
    ValidatedEvents,
    detect_polarity_convention,
    validate_events,
)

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

# Recordings and the sample read dataset files (h5py, OpenCV) and write through energy's writer;
# they load on first use, so that ``import neurofeat`` stays as light as the MCTS it needs.
_LAZY = {
    "Recording": "recording",
    "load_recording": "recording",
    "parse_resolution": "recording",
    "load_sample": "sample",
    "make_sample": "sample",
    "sample_config": "sample",
    "sample_path": "sample",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
