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

Choices where the paper is silent (each one affects the parameter count and the MACs):

1. **Where the semantic head taps the network**: the fused FPN output (128 ch, 1/8), like the
   detector and descriptor heads ("the fused features are fed into the detection, description and
   semantic prediction heads", Sec. III-A).
2. **Semantic head shape, width and resolution**: ``Conv3x3(128->48)+BN+ReLU``,
   ``Conv1x1(48->s²)+BN``, pixel shuffle ``s`` -> one full-resolution logit per pixel; the
   hidden layer runs at ``1/s`` after a nearest-neighbour ×``8/s`` upsampling of the 1/8
   feature. Output: the logit that a pixel is *geometrically unreliable* (the BCE target of
   Eq. (11)); ``semantic_prob`` is its sigmoid. Two variants (``ES2Feat(semantic=...)``):

   - ``"paper"`` (the default), ``s = 2``: the one that matches **both** of the paper's
     figures, 2,394,867 parameters (+0.20 % of 2.39 M) and 2.634 GMAC in the linear operators
     at 160x240 (+0.82 % of 12.02 mJ / 4.6 pJ = 2.613 GMAC).
   - ``"compact"``, ``s = 8`` (the detector head's layout, this project's first version):
     2,397,927 parameters (+0.33 %) but 2.137 GMAC (-18.2 %).

   Derivation. Everything but the semantic head is fixed by the paper or by SuperEvent (1.630
   GMAC for the SuperEvent part at 160x240, the REFERENCE count) or by choices 3-10 below, and a
   convolution's MACs are its weights times its output positions, so where the head runs
   decides its cost without changing its parameters. With a hidden width ``h`` at stride
   ``s`` the head has ``1152 h`` conv weights, ``128·9·h·(38400/s²)`` MACs at 160x240. The
   paper's 2.613 GMAC leave ``0.476 GMAC`` more than the compact head's. Built and counted:
   ``s = 8`` needs ``h = 737`` (3,237,818 parameters, +35 %), ``s = 4`` ``h = 184``
   (2,554,735, +6.9 %), ``s = 1`` ``h = 12`` (2,353,098, -1.5 %); ``s = 2`` meets the MACs
   (±3 %) for ``h = 40..53`` and the parameters (±0.5 %) for ``h = 34..54``, and ``h = 48`` is
   the width the paper gives the semantic encoding branch. Moving another layer instead misses
   too: the fusion conv (0.42 GMAC at 1/8) at 1/4 would add 1.26 GMAC.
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
two semantic encoding layers, SE); with ``sites="all"`` also the 52 spike sites of
:mod:`neurofeat.models.sites` (45 in SuperEvent's part, 7 in E-S2Feat's heads).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import torch
from torch import nn

from .heads import dense_descriptors, keypoint_probability
from .maxvit import MaxViTConfig
from .semantic import DescriptorSemanticFusion, SemanticAttention, SemanticHead
from .sites import SITE_MODES, SpikeSite
from .superevent import FeatureOutputs, SuperEvent

__all__ = ["ES2Feat", "SEMANTIC_HEAD_STRIDES", "convert_to_snn"]

#: Where the semantic head's hidden layer runs (1/stride of the input), by variant name.
SEMANTIC_HEAD_STRIDES: dict[str, int] = {"paper": 2, "compact": 8}


class ES2Feat(SuperEvent):
    """E-S2Feat ANN: SuperEvent + semantic head, keypoint modulation and descriptor fusion.

    ``forward(x)``: x ``[B, 10, H, W]`` MCTS (H, W multiples of 40) -> :class:`FeatureOutputs`
    with all six fields (``semantic_logits`` and ``semantic_prob`` are ``[B, H, W]``).
    """

    model_name = "ann"
    _detector_modulated = True

    def __init__(
        self,
        backbone: MaxViTConfig | None = None,
        descriptor_dim: int = 256,
        cell: int = 8,
        semantic_hidden: int = 48,
        semantic_dim: int = 48,
        semantic: str = "paper",
        alpha_init: float = 0.5,
        beta: float = 0.5,
        se_reduction: int = 8,
    ) -> None:
        if semantic not in SEMANTIC_HEAD_STRIDES:
            raise ValueError(
                f"unknown semantic head variant {semantic!r}; expected one of "
                f"{', '.join(SEMANTIC_HEAD_STRIDES)}"
            )
        super().__init__(backbone, descriptor_dim=descriptor_dim, cell=cell)
        self.semantic = semantic
        c = self.fpn.out_channels
        cells = cell * cell
        self.semantic_head = SemanticHead(
            c, hidden=semantic_hidden, cell=cell, stride=SEMANTIC_HEAD_STRIDES[semantic]
        )
        self.semantic_attention = SemanticAttention(cells, hidden=cells, alpha_init=alpha_init)
        # The pixel-unshuffled semantic probability (in [0, 1]) read by the attention's first
        # mapping conv and the fusion's semantic encoding.
        self.semantic_site = SpikeSite(signed=False)
        self.semantic_fusion = DescriptorSemanticFusion(
            descriptor_dim,
            semantic_in=cells,
            semantic_dim=semantic_dim,
            reduction=se_reduction,
            beta=beta,
        )

    gated = False
    """Whether the forward pass gates inactive positions (:meth:`set_gated`)."""
    gate_threshold: float | None = None
    """The gate's cell threshold (None: :data:`neurofeat.models.gating.MIN_FRACTION`)."""

    def set_gated(self, on: bool = True, threshold: float | None = None) -> ES2Feat:
        """Gate (or stop gating) the network by the event activity of its input
        (:mod:`neurofeat.models.gating`); ``threshold`` sets the share of a cell's pixels that
        must be active (None keeps the network's, by default ``MIN_FRACTION``); returns the
        network. No weight changes."""
        from .gating import check_threshold, gate_output

        if threshold is not None:
            self.gate_threshold = check_threshold(threshold)

        for hook in getattr(self, "_gate_hooks", []):
            hook.remove()
        self._gate_hooks = []
        if on:
            parts = (self.fpn, self.detector, self.descriptor, self.semantic_head,
                     self.semantic_attention, self.semantic_fusion)  # fmt: skip
            self._gate_hooks = [
                m.register_forward_hook(gate_output)
                for part in parts
                for m in part.modules()
                if isinstance(m, (nn.Conv2d, nn.BatchNorm2d))
            ]
        self.gated = bool(on)
        return self

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> FeatureOutputs:
        """The outputs for ``x``; a gated network (:meth:`set_gated`) computes its activity
        mask from ``x``, or takes ``mask`` ``[B, 1, H, W]`` (1: active)."""
        if not self.gated:
            if mask is not None:
                raise ValueError(
                    f"a mask {tuple(mask.shape)} was given to a network that is not gated (input "
                    f"{tuple(x.shape)}); build it with gated=True or call set_gated()"
                )
            return self._forward(x)
        from .gating import activity_mask, check_mask, gating

        mask = activity_mask(x) if mask is None else check_mask(mask, x)
        with gating(mask, self.gate_threshold) as gate:
            return self._forward(x, gate)

    def _forward(self, x: torch.Tensor, gate: Any = None) -> FeatureOutputs:
        f = self.features(x)
        sem_logits = self.semantic_head(f)  # [B, 1, H, W]
        sem_prob = torch.sigmoid(sem_logits)
        if gate is not None:
            sem_prob = gate.gate(sem_prob)  # sigmoid(0) = 0.5 where nothing happens
        sem_cells = self.semantic_site(cells_channels_last(sem_prob, self.cell))  # [B, 64, Hc, Wc]
        logits = self.detector(f, modulation=self.semantic_attention(sem_cells))
        if gate is not None:  # an inactive cell is "no keypoint" (its dustbin), not a flat 1/65
            idle = 1.0 - gate.at(*logits.shape[-2:])
            logits = torch.cat([logits[:, :-1], logits[:, -1:] + idle * 1e4], dim=1)
        desc_raw = self.semantic_fusion(self.descriptor(f), sem_cells)
        return FeatureOutputs(
            logits=logits,
            prob=keypoint_probability(logits, self.cell),
            desc_raw=desc_raw,
            desc=dense_descriptors(desc_raw, self.cell),
            semantic_logits=sem_logits.squeeze(1),
            semantic_prob=sem_prob.squeeze(1),
        )


def cells_channels_last(x: torch.Tensor, cell: int) -> torch.Tensor:
    """``F.pixel_unshuffle(x, cell)`` laid out channels-last, as every other convolution input
    of the networks: compiled and eager sums then agree (``neurofeat.models.inference``). Built
    by views and one copy, so that a traced graph keeps the layout (a traced
    ``.contiguous(memory_format=...)`` after ``pixel_unshuffle`` did not)."""
    b, c, h, w = x.shape
    hc, wc = h // cell, w // cell
    blocks = x.reshape(b, c, hc, cell, wc, cell).permute(0, 2, 4, 1, 3, 5)
    return blocks.reshape(b, hc, wc, c * cell * cell).permute(0, 3, 1, 2)


def _site_neuron(D: int) -> Callable[[nn.Module], nn.Module]:
    import neurons

    def make(site: nn.Module) -> nn.Module:
        node = neurons.SignedMSFNode(D=D) if site.signed else neurons.MSFNode(D=D)
        node.at_spike_site = True  # listed as such by neurofeat info
        return node

    return make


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
    sites: str = "paper",
) -> nn.Module:
    """Module-specific ANN -> SNN conversion, then calibration (paper Sec. III-B).

    Returns a deep copy of ``ann`` (left untouched) in eval mode, where every ``nn.ReLU`` is an
    ``neurons.MSFNode(D)``, every ``nn.GELU`` a ``neurons.SpikingGELU(gamma)`` and every
    ``nn.SiLU`` a ``neurons.SpikingSiLU(gamma)``; its ``model_name`` is ``"snn"``.
    ``sites="all"`` (the spike-driven conversion) also makes every
    :class:`~neurofeat.models.sites.SpikeSite` a neuron with D levels: ``neurons.SignedMSFNode``
    where the values are signed, ``neurons.MSFNode`` where they are not, so that every linear
    operator reads spikes; ``sites="paper"`` leaves them identities.

    Args:
        ann: the ANN (normally :class:`ES2Feat`; any module with activation modules works).
        calibration_batches: MCTS batches ``[B, 10, H, W]`` run through the ANN-equivalent network
            to set each neuron's bound (``x_max`` / ``y_max``). ``None`` skips calibration: the
            neurons then refuse to run until bounds are set (e.g. by loading a checkpoint).
        D: MSF branches (levels) per ReLU site.
        gamma: quantisation step of the spiking GELU / SiLU.
        method, percentile: calibration statistic, see ``neurons.calibrate``.
        forward: ``forward(model, batch)`` for batches that are not plain tensors.
        sites: ``"paper"`` or ``"all"``, as above.

    Raises:
        ValueError: an empty ``calibration_batches``, bad D / gamma or an unknown ``sites``.
    """
    import neurons  # deferred: neurofeat.models imports without the neurons package built

    if not isinstance(ann, nn.Module):
        raise TypeError(f"ann must be a torch.nn.Module, got {type(ann)}")
    if isinstance(D, bool) or not isinstance(D, int) or D < 1:
        raise ValueError(f"D (MSF levels) must be a positive int, got {D!r}")
    if not (gamma > 0):
        raise ValueError(f"gamma (spiking GELU/SiLU step) must be > 0, got {gamma!r}")
    if sites not in SITE_MODES:
        raise ValueError(f"sites must be one of {', '.join(SITE_MODES)}, got {sites!r}")
    mapping = {SpikeSite: _site_neuron(D)} if sites == "all" else None
    snn = neurons.convert(ann, mapping, D=D, gamma=gamma)
    snn.eval()
    snn.model_name = "snn"
    snn.spiking_sites = sites
    if calibration_batches is not None:
        batches = list(calibration_batches)
        if not batches:
            raise ValueError("calibration_batches is empty: give at least one MCTS batch")
        from neurofeat._progress import bar

        shown = batches if method != "max" else bar(batches, desc="SNN calibration", unit="batch")
        neurons.calibrate(
            snn, shown, method=method, percentile=percentile, forward=forward or _run_model
        )
    return snn
