"""The feature networks: SuperEvent (baseline), E-S2Feat ANN and its spiking conversion.

``build_model("superevent" | "ann" | "snn")`` is the entry point; the building blocks live in
``maxvit`` (backbone), ``fpn`` (PAFPN neck), ``heads`` (detector / descriptor) and ``semantic``.
"""

from .es2feat import ES2Feat, convert_to_snn
from .fpn import PAFPN, BaseConv, Bottleneck, CSPLayer
from .heads import ConvBN, DescriptorHead, DetectorHead, dense_descriptors, keypoint_probability
from .maxvit import MaxViTBackbone, MaxViTConfig, PartitionAttentionBlock, PartitionSelfAttention
from .registry import MODEL_NAMES, build_model, count_parameters, parameter_breakdown
from .semantic import DescriptorSemanticFusion, SemanticAttention, SemanticHead
from .superevent import FeatureOutputs, SuperEvent, check_input, nearest_valid_sizes

__all__ = [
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
    "parameter_breakdown",
]
