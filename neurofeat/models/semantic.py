r"""E-S2Feat's semantic branch (paper Sec. III-C): mask head, keypoint modulation, fusion.

The paper fixes the equations and a few widths; the remaining choices are made here and listed in
:mod:`neurofeat.models.es2feat`. All tensors are channels-first; ``Hc, Wc = H/8, W/8``.

- :class:`SemanticHead`: fused feature ``[B, 128, Hc, Wc]`` -> logits of "geometrically unreliable"
  ``[B, 1, H, W]`` (a ``Conv3x3 + BN + ReLU``, ``Conv1x1 + BN`` pair at ``1/stride`` after a
  nearest ×``8/stride`` upsampling, then pixel shuffle ``stride``; ``stride = 8`` mirrors the
  detector head).
- :class:`SemanticAttention` (keypoint response modulation, Eq. (9)):

  .. math::

      W_s = \sigma\big(\mathrm{BN}(\mathrm{Conv}(\mathrm{ReLU}(\mathrm{BN}(\mathrm{Conv}(
      \mathrm{PixelUnshuffle}_8(P_{sem}))))))\big) \in [0, 1]^{H/8 \times W/8}, \qquad
      F'_{det} = F_{det} \odot (1 + \alpha W_s)

  with α learnable, initialised to 0.5.
- :class:`DescriptorSemanticFusion` (Eq. (10)):

  .. math::

      D_m = D \odot W_{ch} \odot W_{sp},\quad
      D_f = \mathrm{Conv}_{3\times3}(\mathrm{Concat}[D_m, F_{sem}]),\quad
      D' = D + \beta D_f

  with :math:`F_{sem}` the 48-d encoding of the semantic map by two 3×3 convolutions,
  :math:`W_{ch}` squeeze-and-excitation on D (reduction 8) and :math:`W_{sp}` a 1×1 convolution of
  :math:`F_{sem}` followed by a sigmoid; β = 0.5 (fixed).

Every ReLU is its own ``nn.ReLU`` module (MSF sites after conversion); the sigmoids stay analogue.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .heads import ConvBN
from .sites import SpikeSite

__all__ = ["SemanticHead", "SemanticAttention", "DescriptorSemanticFusion"]


class SemanticHead(nn.Module):
    """Full-resolution logits of the binary "geometrically unreliable" mask.

    x ``[B, C_in, Hc, Wc]`` -> ``[B, 1, Hc·cell, Wc·cell]``. With ``stride < cell`` the head runs
    at ``1/stride``: the input is upsampled ``cell/stride`` times (nearest neighbour, so a spike
    tensor stays one), the hidden layer runs there, and the ``stride²`` logits per position are
    pixel-shuffled to full resolution. ``stride == cell`` is the detector head's layout at 1/8.
    """

    def __init__(
        self, in_channels: int = 128, hidden: int = 48, cell: int = 8, stride: int | None = None
    ) -> None:
        super().__init__()
        stride = cell if stride is None else stride
        if stride < 1 or cell % stride != 0:
            raise ValueError(f"stride must divide cell={cell}, got {stride!r}")
        self.cell = cell
        self.stride = stride
        self.hidden = ConvBN(in_channels, hidden, 3)
        self.out = ConvBN(hidden, stride * stride, 1, relu=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.stride != self.cell:
            x = F.interpolate(x, scale_factor=self.cell // self.stride, mode="nearest")
        return F.pixel_shuffle(self.out(self.hidden(x)), self.stride)

    def extra_repr(self) -> str:
        return f"cell={self.cell}, stride={self.stride}"


class SemanticAttention(nn.Module):
    r"""Keypoint response modulation factor :math:`1 + \alpha W_s` (paper Eq. (9)).

    ``forward(sem_cells)``: the pixel-unshuffled semantic probability ``[B, cell², Hc, Wc]`` ->
    ``[B, 1, Hc, Wc]``, to multiply the detection feature with.

    The second mapping layer ends in BN, not BN + ReLU: a sigmoid after a ReLU never goes below
    0.5, but the paper requires :math:`W_s \in [0, 1]` approaching 0 in unreliable regions.
    """

    def __init__(self, in_channels: int = 64, hidden: int = 64, alpha_init: float = 0.5) -> None:
        super().__init__()
        self.map1 = ConvBN(in_channels, hidden, 3, bias=False)
        self.map2 = ConvBN(hidden, 1, 3, relu=False, bias=False)
        self.gate = nn.Sigmoid()
        self.alpha = nn.Parameter(torch.tensor(float(alpha_init)))

    def weights(self, sem_cells: torch.Tensor) -> torch.Tensor:
        """:math:`W_s` ``[B, 1, Hc, Wc]`` in [0, 1]."""
        return self.gate(self.map2(self.map1(sem_cells)))

    def forward(self, sem_cells: torch.Tensor) -> torch.Tensor:
        return 1.0 + self.alpha * self.weights(sem_cells)

    def extra_repr(self) -> str:
        return f"alpha={self.alpha.item():.4g}"


class DescriptorSemanticFusion(nn.Module):
    r"""Descriptor-semantic fusion :math:`D' = D + \beta\,\mathrm{Conv}_{3\times3}(\ldots)`.

    ``forward(desc, sem_cells)``: raw descriptors ``[B, D, Hc, Wc]`` and the pixel-unshuffled
    semantic probability ``[B, cell², Hc, Wc]`` -> fused raw descriptors ``[B, D, Hc, Wc]``.
    """

    def __init__(
        self,
        descriptor_dim: int = 256,
        semantic_in: int = 64,
        semantic_dim: int = 48,
        reduction: int = 8,
        beta: float = 0.5,
    ) -> None:
        super().__init__()
        if descriptor_dim % reduction != 0:
            raise ValueError(
                f"descriptor_dim={descriptor_dim} must be divisible by reduction={reduction}"
            )
        self.beta = float(beta)
        # Semantic encoding branch: two 3x3 conv-BN-ReLU layers -> F_sem (48-d).
        self.encode1 = ConvBN(semantic_in, semantic_dim, 3, bias=False)
        self.encode2 = ConvBN(semantic_dim, semantic_dim, 3, bias=False)
        # Channel attention branch (SE): GAP -> FC (D -> D/r) -> ReLU -> FC (D/r -> D) -> sigmoid.
        self.se_reduce = nn.Linear(descriptor_dim, descriptor_dim // reduction)
        self.se_act = nn.ReLU()
        self.se_expand = nn.Linear(descriptor_dim // reduction, descriptor_dim)
        self.se_gate = nn.Sigmoid()
        # Semantic guidance branch: 1x1 conv of F_sem -> sigmoid -> W_sp [B, 1, Hc, Wc].
        self.spatial = nn.Conv2d(semantic_dim, 1, 1)
        self.spatial_gate = nn.Sigmoid()
        self.fuse = nn.Conv2d(descriptor_dim + semantic_dim, descriptor_dim, 3, padding=1)
        # Spike sites of sites="all": the pooled descriptor (se_reduce's input) and the gated
        # descriptor D_m (the fusion conv's dense part); both signed.
        self.pooled_site = SpikeSite(signed=True)
        self.gated_site = SpikeSite(signed=True)

    def forward(self, desc: torch.Tensor, sem_cells: torch.Tensor) -> torch.Tensor:
        f_sem = self.encode2(self.encode1(sem_cells))
        pooled = self.pooled_site(desc.mean(dim=(2, 3)))
        w_ch = self.se_gate(self.se_expand(self.se_act(self.se_reduce(pooled))))
        w_sp = self.spatial_gate(self.spatial(f_sem))
        d_m = self.gated_site(desc * w_ch[:, :, None, None] * w_sp)
        d_f = self.fuse(torch.cat([d_m, f_sem], dim=1))
        return desc + self.beta * d_f

    def extra_repr(self) -> str:
        return f"beta={self.beta}"
