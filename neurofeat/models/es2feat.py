"""E-S2Feat: SuperEvent plus the semantic branch (paper Sec. III-C), and its spiking conversion.

``ES2Feat`` is the ANN ("ann"); :func:`convert_to_snn` turns it into the SNN ("snn") with the
module-specific strategy of paper Sec. III-B: GELU (attention MLPs) -> spiking GELU, SiLU (FPN) ->
spiking SiLU (TCW), ReLU (detector, descriptor and semantic branch) -> MSF with D = 32, γ = 0.1,
then calibrates every neuron's bound on event batches.

Data flow (``Hc, Wc = H/8, W/8``)::

    x [B,10,H,W] -> MaxViT -> PAFPN -> f [B,128,Hc,Wc]
    f -> SemanticHead -> semantic_logits [B,1,H,W] -> sigmoid -> P_sem
    P_sem -> PixelUnshuffle_8 -> S [B,64,Hc,Wc]
    S -> SemanticAttention -> 1 + α·W_s [B,1,Hc,Wc]
    f -> detector hidden (Conv3x3+BN+ReLU) = F_det [B,256,Hc,Wc]
         F'_det = F_det ⊙ (1 + α·W_s) -> Conv1x1+BN -> logits [B,65,Hc,Wc]
    f -> descriptor head -> D [B,256,Hc,Wc];  D' = Fusion(D, S)  -> desc_raw, desc

Choices where the paper is silent (each one affects the parameter count, tested to be
2,397,927 = 0.33 % above the paper's 2.39 M):

1. **Where the semantic head taps the network**: the fused FPN output (128 ch, 1/8), like the
   detector and descriptor heads ("the fused features are fed into the detection, description and
   semantic prediction heads", Sec. III-A).
2. **Semantic head shape and width**: ``Conv3x3(128->48)+BN+ReLU``, ``Conv1x1(48->64)+BN``,
   pixel shuffle 8 -> one full-resolution logit per pixel, i.e. the detector head's layout with a
   48-channel hidden layer (the width that lands the total next to 2.39 M). Output: the logit that
   a pixel is *geometrically unreliable* (the BCE target of Eq. (11)); ``semantic_prob`` is its
   sigmoid.
3. **Semantic map fed to both modules**: the semantic *probability* map, pixel-unshuffled
   ("spatial rearrangement-based downsampling") to ``[B, 64, Hc, Wc]``. Gradients flow through it
   into the semantic head (end-to-end training).
4. **What F_det is**: the detector head's hidden feature (output of its Conv3x3+BN+ReLU, 256 ch),
   modulated before the 1×1 classifier. Modulating the 65 logits instead would rescale the
   dustbin too and act as a softmax temperature rather than a keypoint-response gain. W_s is one
   channel broadcast over the 256 channels.
5. **Mapping layers of W_s**: ``Conv3x3(64->64)+BN+ReLU``, ``Conv3x3(64->1)+BN``, sigmoid; the last
   ReLU the paper lists is dropped, because sigmoid(ReLU(·)) >= 0.5 would contradict
   "W_s in [0, 1] ... approaches zero in unreliable regions". Convs before BN have no bias.
6. **Semantic encoding**: two ``Conv3x3+BN+ReLU`` layers 64->48->48 (no bias before BN).
7. **SE branch**: global average pool of D, ``Linear(256->32)``, ReLU, ``Linear(32->256)``, sigmoid.
8. **Spatial attention**: ``Conv1x1(48->1)`` with bias, sigmoid.
9. **Fusion conv**: ``Conv3x3(304->256)`` with bias; β = 0.5 is a fixed constant (the paper says
   "set to 0.5"; α is the learnable one).
10. **Which descriptors are fused**: the raw 1/8 descriptors D; ``desc_raw`` is D' and ``desc``
    its bilinear ×8, L2-normalised version, so the descriptor loss supervises the fused output.

Spiking sites: 6 GELU, 32 SiLU and 7 ReLU (detector, descriptor, semantic head, W_s mapping,
two semantic encoding layers, SE).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from .heads import dense_descriptors, keypoint_probability
from .maxvit import MaxViTConfig
from .semantic import DescriptorSemanticFusion, SemanticAttention, SemanticHead
from .superevent import FeatureOutputs, SuperEvent

__all__ = ["ES2Feat", "convert_to_snn"]


class ES2Feat(SuperEvent):
    """E-S2Feat ANN: SuperEvent + semantic head, keypoint modulation and descriptor fusion.

    ``forward(x)``: x ``[B, 10, H, W]`` MCTS (H, W multiples of 40) -> :class:`FeatureOutputs`
    with all six fields (``semantic_logits`` and ``semantic_prob`` are ``[B, H, W]``).
    """

    model_name = "ann"

    def __init__(
        self,
        backbone: MaxViTConfig | None = None,
        descriptor_dim: int = 256,
        cell: int = 8,
        semantic_hidden: int = 48,
        semantic_dim: int = 48,
        alpha_init: float = 0.5,
        beta: float = 0.5,
        se_reduction: int = 8,
    ) -> None:
        super().__init__(backbone, descriptor_dim=descriptor_dim, cell=cell)
        c = self.fpn.out_channels
        cells = cell * cell
        self.semantic_head = SemanticHead(c, hidden=semantic_hidden, cell=cell)
        self.semantic_attention = SemanticAttention(cells, hidden=cells, alpha_init=alpha_init)
        self.semantic_fusion = DescriptorSemanticFusion(
            descriptor_dim,
            semantic_in=cells,
            semantic_dim=semantic_dim,
            reduction=se_reduction,
            beta=beta,
        )

    def forward(self, x: torch.Tensor) -> FeatureOutputs:
        f = self.features(x)
        sem_logits = self.semantic_head(f)  # [B, 1, H, W]
        sem_prob = torch.sigmoid(sem_logits)
        sem_cells = F.pixel_unshuffle(sem_prob, self.cell)  # [B, 64, Hc, Wc]
        logits = self.detector(f, modulation=self.semantic_attention(sem_cells))
        desc_raw = self.semantic_fusion(self.descriptor(f), sem_cells)
        return FeatureOutputs(
            logits=logits,
            prob=keypoint_probability(logits, self.cell),
            desc_raw=desc_raw,
            desc=dense_descriptors(desc_raw, self.cell),
            semantic_logits=sem_logits.squeeze(1),
            semantic_prob=sem_prob.squeeze(1),
        )


def _run_model(model: nn.Module, batch: Any) -> Any:
    return model(batch)


def convert_to_snn(
    ann: nn.Module,
    calibration_batches: Iterable[torch.Tensor] | None,
    *,
    D: int = 32,
    gamma: float = 0.1,
    method: str = "max",
    percentile: float = 99.99,
    forward: Callable[[nn.Module, Any], Any] | None = None,
) -> nn.Module:
    """Module-specific ANN -> SNN conversion, then calibration (paper Sec. III-B).

    Returns a deep copy of ``ann`` (left untouched) in eval mode, where every ``nn.ReLU`` is an
    ``neurons.MSFNode(D)``, every ``nn.GELU`` a ``neurons.SpikingGELU(gamma)`` and every
    ``nn.SiLU`` a ``neurons.SpikingSiLU(gamma)``; its ``model_name`` is ``"snn"``.

    Args:
        ann: the ANN (normally :class:`ES2Feat`; any module with activation modules works).
        calibration_batches: MCTS batches ``[B, 10, H, W]`` run through the ANN-equivalent network
            to set each neuron's bound (``x_max`` / ``y_max``). ``None`` skips calibration: the
            neurons then refuse to run until bounds are set (e.g. by loading a checkpoint).
        D: MSF branches (levels) per ReLU site.
        gamma: quantisation step of the spiking GELU / SiLU.
        method, percentile: calibration statistic, see ``neurons.calibrate``.
        forward: ``forward(model, batch)`` for batches that are not plain tensors.

    Raises:
        ValueError: an empty ``calibration_batches`` or bad D / gamma.
    """
    import neurons  # deferred: neurofeat.models imports without the neurons package built

    if not isinstance(ann, nn.Module):
        raise TypeError(f"ann must be a torch.nn.Module, got {type(ann)}")
    if isinstance(D, bool) or not isinstance(D, int) or D < 1:
        raise ValueError(f"D (MSF levels) must be a positive int, got {D!r}")
    if not (gamma > 0):
        raise ValueError(f"gamma (spiking GELU/SiLU step) must be > 0, got {gamma!r}")
    snn = neurons.convert(ann, D=D, gamma=gamma)
    snn.eval()
    snn.model_name = "snn"
    if calibration_batches is not None:
        batches = list(calibration_batches)
        if not batches:
            raise ValueError("calibration_batches is empty: give at least one MCTS batch")
        neurons.calibrate(
            snn, batches, method=method, percentile=percentile, forward=forward or _run_model
        )
    return snn
