"""Event input: validation, the MCTS surface (the only place one is computed), recordings,
crops and the sample.

Everything at this boundary uses one size convention, (height, width), named ``sensor_hw`` for a
sensor and ``resolution`` / ``crop`` for a network input. ``mcts`` itself stays in its module:
re-exporting it would hide the module ``neurofeat.input.mcts``.
"""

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
from .recording import (
    Recording,
    load_recording,
    parse_resolution,
)
from .sample import (
    load_sample,
    make_sample,
    sample_config,
    sample_path,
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
