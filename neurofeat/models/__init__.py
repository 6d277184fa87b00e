"""The feature networks: SuperEvent (baseline), E-S2Feat ANN and its spiking conversion.

``load_model(name, weights="shipped" | "random" | PATH)`` (:mod:`.loading`) is the one resolver
every command uses; ``build_model(name, seed=...)`` (:mod:`.registry`) builds an architecture with
seeded random weights; :mod:`.checkpoint` saves and loads weights. The building blocks live in
``maxvit`` (backbone), ``fpn`` (PAFPN neck), ``heads`` (detector / descriptor) and ``semantic``.
"""

from .checkpoint import (
    CheckpointError,
    CheckpointMismatchError,
    LoadedCheckpoint,
    load_checkpoint,
    save_checkpoint,
)
from .es2feat import ES2Feat, convert_to_snn
from .fpn import PAFPN, BaseConv, Bottleneck, CSPLayer
from .heads import ConvBN, DescriptorHead, DetectorHead, dense_descriptors, keypoint_probability
from .inference import keep_freed_memory, optimize
from .introspection import spiking_sites
from .loading import (
    DEFAULT_WEIGHTS,
    RANDOM_WEIGHTS,
    SHIPPED_ANN,
    SHIPPED_ANN_RECIPE,
    SHIPPED_WEIGHTS,
    LoadedModel,
    load_model,
    prepare_model,
    shipped_weights_path,
)
from .maxvit import MaxViTBackbone, MaxViTConfig, PartitionAttentionBlock, PartitionSelfAttention
from .registry import MODEL_NAMES, build_model, count_parameters, parameter_breakdown
from .semantic import DescriptorSemanticFusion, SemanticAttention, SemanticHead
from .superevent import FeatureOutputs, SuperEvent, check_input, nearest_valid_sizes

__all__ = [
    "DEFAULT_WEIGHTS",
    "RANDOM_WEIGHTS",
    "SHIPPED_ANN",
    "SHIPPED_ANN_RECIPE",
    "SHIPPED_WEIGHTS",
    "CheckpointError",
    "CheckpointMismatchError",
    "LoadedCheckpoint",
    "LoadedModel",
    "load_checkpoint",
    "load_model",
    "prepare_model",
    "save_checkpoint",
    "shipped_weights_path",
    "spiking_sites",
    "MODEL_NAMES",
    "BaseConv",
    "Bottleneck",
    "CSPLayer",
    "ConvBN",
    "DescriptorHead",
    "DescriptorSemanticFusion",
    "DetectorHead",
    "ES2Feat",
    "FeatureOutputs",
    "MaxViTBackbone",
    "MaxViTConfig",
    "PAFPN",
    "PartitionAttentionBlock",
    "PartitionSelfAttention",
    "SemanticAttention",
    "SemanticHead",
    "SuperEvent",
    "build_model",
    "check_input",
    "convert_to_snn",
    "count_parameters",
    "dense_descriptors",
    "keypoint_probability",
    "nearest_valid_sizes",
    "keep_freed_memory",
    "optimize",
    "parameter_breakdown",
]
