"""Multi-level spiking neurons of E-S2Feat: MSF, spiking GELU, spiking SiLU, and their maths.

Public API: the neuron classes, :func:`calibrate`, :func:`convert`, the bit-plane helpers and the
pure functions in :mod:`neurons.functional`. Offline fitting of the wavelet constants lives in
:mod:`neurons.fitting` (needs scipy; not imported here).
"""

from . import functional
from .base import MultiLevelNode, NotCalibratedError
from .bitplane import bitplane_linear, merge_planes, num_planes, popcount, split_planes
from .calibrate import calibrate, multilevel_nodes
from .convert import convert, default_mapping
from .functional import msf_counts, symmetric_round, z_tcw, z_wide
from .gelu import SpikingGELU
from .msf import MSFNode
from .signed_msf import SignedMSFNode
from .silu import SpikingSiLU
from .surrogate import msf_surrogate_grad
from .wavelet_params import (
    GeluWaveletParams,
    SiluWaveletParams,
    load_gelu_params,
    load_silu_params,
)

__all__ = [
    "MultiLevelNode",
    "NotCalibratedError",
    "MSFNode",
    "SignedMSFNode",
    "SpikingGELU",
    "SpikingSiLU",
    "calibrate",
    "multilevel_nodes",
    "convert",
    "default_mapping",
    "bitplane_linear",
    "split_planes",
    "merge_planes",
    "num_planes",
    "popcount",
    "functional",
    "msf_counts",
    "symmetric_round",
    "z_wide",
    "z_tcw",
    "msf_surrogate_grad",
    "GeluWaveletParams",
    "SiluWaveletParams",
    "load_gelu_params",
    "load_silu_params",
]
