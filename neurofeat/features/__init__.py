"""Features of a network output: keypoints (NMS, top-k), descriptors read at them, matching, and
pictures of them.
"""

from .drawing import (
    draw_matches,
    event_frame,
)
from .keypoints import (
    DEFAULT_THRESHOLD,
    Keypoints,
    default_top_k,
    detect_keypoints,
    detect_keypoints_batch,
    event_support,
    nms_mask,
    sample_descriptors,
    sample_descriptors_bilinear,
)
from .matching import (
    DETECT_BORDER,
    Matches,
    detect_and_match,
    mutual_nearest_neighbours,
    pairwise_l2,
)

__all__ = [
    "DEFAULT_THRESHOLD",
    "DETECT_BORDER",
    "Keypoints",
    "Matches",
    "default_top_k",
    "detect_and_match",
    "detect_keypoints",
    "detect_keypoints_batch",
    "draw_matches",
    "event_frame",
    "event_support",
    "mutual_nearest_neighbours",
    "nms_mask",
    "pairwise_l2",
    "sample_descriptors",
    "sample_descriptors_bilinear",
]
