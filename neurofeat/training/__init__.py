"""Training: labelled pair datasets, augmentation, the losses, the trainer and DDP helpers.

The loss in :mod:``neurofeat.training.losses`` (:class:``ES2FeatLoss`` / :func:``pair_loss``) is the
one the trainer minimises and the one the tests test.
"""

from .augment import (
    EventNoiseConfig,
    HomographyConfig,
    apply_event_noise,
    contrast_fluctuation,
    defective_pixels,
    quantize_timestamps,
    sample_homography,
    warp_image,
    warp_points,
)
from .dataset import (
    DatasetConfig,
    PairDataset,
    SequenceSource,
    collate_pairs,
    label_source,
)
from .distributed import (
    DistributedContext,
    all_reduce_mean,
    broadcast_buffers,
    cleanup_distributed,
    init_distributed,
    unwrap_model,
    wrap_model,
)
from .losses import (
    ES2FeatLoss,
    LossComponents,
    LossConfig,
    PairTargets,
    correspondence_from_homography,
    correspondence_from_matches,
    descriptor_loss,
    detector_loss,
    detector_loss_from_labels,
    keypoint_map_to_cell_labels,
    pair_loss,
    semantic_loss,
    total_loss,
)
from .prepared import PreparedPairDataset
from .trainer import (
    CHECKPOINT_NAME,
    TrainConfig,
    TrainResult,
    build_training_model,
    compute_loss,
    train,
)

__all__ = [
    "CHECKPOINT_NAME",
    "DatasetConfig",
    "DistributedContext",
    "ES2FeatLoss",
    "EventNoiseConfig",
    "HomographyConfig",
    "LossComponents",
    "LossConfig",
    "PairDataset",
    "PairTargets",
    "PreparedPairDataset",
    "SequenceSource",
    "TrainConfig",
    "TrainResult",
    "all_reduce_mean",
    "apply_event_noise",
    "broadcast_buffers",
    "build_training_model",
    "cleanup_distributed",
    "collate_pairs",
    "compute_loss",
    "contrast_fluctuation",
    "correspondence_from_homography",
    "correspondence_from_matches",
    "defective_pixels",
    "descriptor_loss",
    "detector_loss",
    "detector_loss_from_labels",
    "init_distributed",
    "keypoint_map_to_cell_labels",
    "label_source",
    "pair_loss",
    "quantize_timestamps",
    "sample_homography",
    "semantic_loss",
    "total_loss",
    "train",
    "unwrap_model",
    "warp_image",
    "warp_points",
    "wrap_model",
]
