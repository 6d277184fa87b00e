"""The feature networks: SuperEvent (baseline), E-S2Feat ANN and its spiking conversion.

``load_model(name, weights="shipped" | "random" | PATH)`` (:mod:`.loading`) is the one entry
point: every command and notebook asks it, its default is the shipped weights, and
``recording=`` calibrates an SNN as the commands do. :mod:`.registry` holds the architectures by
name (``build_model``, ``register_model``); :mod:`.checkpoint` saves and loads weights. The
building blocks live in ``maxvit`` (backbone), ``fpn`` (PAFPN neck), ``heads`` (detector /
descriptor) and ``semantic``. Names load on first use, so that the torch-free :mod:`.names`
(read by the command line) does not import the networks.
"""

from __future__ import annotations

from neurofeat._lazy import lazy_exports

#: Public names and their modules, imported on first use so that the torch-free
#: :mod:`.names` (read by the command line for ``--help``) does not load the networks.
_EXPORTS = {
    "CheckpointError": ".checkpoint",
    "CheckpointMismatchError": ".checkpoint",
    "LoadedCheckpoint": ".checkpoint",
    "load_checkpoint": ".checkpoint",
    "save_checkpoint": ".checkpoint",
    "ES2Feat": ".es2feat",
    "convert_to_snn": ".es2feat",
    "PAFPN": ".fpn",
    "BaseConv": ".fpn",
    "Bottleneck": ".fpn",
    "CSPLayer": ".fpn",
    "ConvBN": ".heads",
    "DescriptorHead": ".heads",
    "DetectorHead": ".heads",
    "dense_descriptors": ".heads",
    "keypoint_probability": ".heads",
    "keep_freed_memory": ".inference",
    "optimize": ".inference",
    "spiking_sites": ".introspection",
    "DEFAULT_WEIGHTS": ".names",
    "RANDOM_WEIGHTS": ".names",
    "SHIPPED_ANN": ".loading",
    "SHIPPED_ANN_RECIPE": ".loading",
    "SHIPPED_GATED_SNN": ".loading",
    "SHIPPED_GATED_WEIGHTS": ".names",
    "SHIPPED_WEIGHTS": ".names",
    "LoadedModel": ".loading",
    "load_model": ".loading",
    "prepare_model": ".loading",
    "shipped_gated_snn_path": ".loading",
    "shipped_weights_path": ".loading",
    "MaxViTBackbone": ".maxvit",
    "MaxViTConfig": ".maxvit",
    "PartitionAttentionBlock": ".maxvit",
    "PartitionSelfAttention": ".maxvit",
    "MODEL_NAMES": ".names",
    "build_model": ".registry",
    "model_names": ".registry",
    "register_model": ".registry",
    "unregister_model": ".registry",
    "count_parameters": ".registry",
    "parameter_breakdown": ".registry",
    "DescriptorSemanticFusion": ".semantic",
    "SemanticAttention": ".semantic",
    "SemanticHead": ".semantic",
    "FeatureOutputs": ".superevent",
    "SuperEvent": ".superevent",
    "check_input": ".superevent",
    "nearest_valid_sizes": ".superevent",
}

__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)

__all__ = [
    "DEFAULT_WEIGHTS",
    "RANDOM_WEIGHTS",
    "SHIPPED_ANN",
    "SHIPPED_ANN_RECIPE",
    "SHIPPED_GATED_SNN",
    "SHIPPED_GATED_WEIGHTS",
    "SHIPPED_WEIGHTS",
    "CheckpointError",
    "CheckpointMismatchError",
    "LoadedCheckpoint",
    "LoadedModel",
    "load_checkpoint",
    "load_model",
    "prepare_model",
    "save_checkpoint",
    "shipped_gated_snn_path",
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
    "model_names",
    "register_model",
    "unregister_model",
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
