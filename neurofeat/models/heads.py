r"""SuperPoint-style detector and descriptor heads at 1/8 resolution (SuperEvent's heads).

Detector: ``Conv3x3(128->256) + BN + ReLU``, ``Conv1x1(256->65) + BN`` -> logits
``[B, 65, H/8, W/8]`` (64 sub-pixel positions of each 8×8 cell plus a "no keypoint" dustbin).
The keypoint probability is

.. math::

    P = \mathrm{PixelShuffle}_8\big(\mathrm{softmax}_{65}(\mathrm{logits})_{[0:64]}\big)
    \in [0, 1]^{H \times W}.

Descriptor: ``Conv3x3(128->256) + BN + ReLU``, ``Conv1x1(256->256) + BN`` -> raw descriptors
``[B, 256, H/8, W/8]``; dense descriptors are bilinear ×8 and normalised,
:math:`d / (\lVert d \rVert_2 + 10^{-6})`.

The convolutions have a bias (as in the public SuperEvent weights). Each head holds exactly one
``nn.ReLU`` module, the one it applies, so ``neurons.convert`` turns it into one MSF site.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from neurons.ops import compiling_inference

from .descriptor_kernel import dense_descriptors_fused, serves_dense_descriptors
from .sites import SpikeSite

__all__ = [
    "ConvBN",
    "DetectorHead",
    "DescriptorHead",
    "keypoint_probability",
    "dense_descriptors",
]


def keypoint_probability(logits: torch.Tensor, cell: int = 8) -> torch.Tensor:
    """Full-resolution keypoint probability from cell logits.

    Args:
        logits: ``[B, cell²+1, Hc, Wc]``, the last channel is the dustbin.
        cell: cell side in pixels (8).

    Returns:
        ``[B, Hc·cell, Wc·cell]``: softmax over the ``cell²+1`` classes, dustbin dropped,
        depth-to-space (pixel shuffle) into the image grid.
    """
    if logits.ndim != 4 or logits.shape[1] != cell * cell + 1:
        raise ValueError(
            f"logits must have shape [B, {cell * cell + 1}, Hc, Wc], got {tuple(logits.shape)}"
        )
    prob = logits.softmax(dim=1)[:, :-1]
    return F.pixel_shuffle(prob, cell).squeeze(1)


def dense_descriptors(desc_raw: torch.Tensor, cell: int = 8, eps: float = 1e-6) -> torch.Tensor:
    r"""Full-resolution unit descriptors from cell descriptors.

    Args:
        desc_raw: ``[B, D, Hc, Wc]``.
        cell: upsampling factor (8).
        eps: added to the norm, :math:`d / (\lVert d \rVert + \epsilon)`.

    Returns:
        ``[B, D, Hc·cell, Wc·cell]``, bilinear (``align_corners=False``) then L2-normalised, in
        channels-last memory.
    """
    if compiling_inference(desc_raw):
        # Inference only (the operator has no autograd formula): one fused pass, opaque to
        # inductor, whose own fused loop for this was 8-12x slower than the torch ops
        # (benchmarks/README.md, "Optimised inference").
        return torch.ops.neurofeat.dense_descriptors(desc_raw, cell, eps)
    return _dense_descriptors(desc_raw, cell, eps)


def _upsampled(desc_raw: torch.Tensor, cell: int) -> torch.Tensor:
    # Channels-last: each output pixel is a blend of whole D-vectors and its norm a sum over
    # contiguous memory, which vectorises (1.6x faster than NCHW here).
    desc_raw = desc_raw.contiguous(memory_format=torch.channels_last)
    return F.interpolate(desc_raw, scale_factor=float(cell), mode="bilinear", align_corners=False)


def _dense_descriptors(desc_raw: torch.Tensor, cell: int, eps: float) -> torch.Tensor:
    desc = _upsampled(desc_raw, cell)
    return desc / (desc.square().sum(dim=1, keepdim=True).sqrt() + eps)


@torch.library.custom_op("neurofeat::dense_descriptors", mutates_args=())
def _dense_descriptors_op(desc_raw: torch.Tensor, cell: int, eps: float) -> torch.Tensor:
    """:func:`dense_descriptors` for compiled inference: one fused pass
    (:mod:`~neurofeat.models.descriptor_kernel`) where it serves, else the norm by
    ``vector_norm`` (one read, not a squared copy) and the division in place (1.8x faster than
    the eager ops, equal within 5e-8). No autograd formula: traced with gradients,
    :func:`dense_descriptors` keeps the torch ops."""
    if serves_dense_descriptors(desc_raw):
        return dense_descriptors_fused(desc_raw, cell, eps)
    desc = _upsampled(desc_raw, cell)
    return desc.div_(torch.linalg.vector_norm(desc, dim=1, keepdim=True).add_(eps))


@_dense_descriptors_op.register_fake
def _dense_descriptors_fake(desc_raw: torch.Tensor, cell: int, eps: float) -> torch.Tensor:
    b, d, h, w = desc_raw.shape
    return desc_raw.new_empty((b, d, h * cell, w * cell)).contiguous(
        memory_format=torch.channels_last
    )


class ConvBN(nn.Module):
    """``Conv2d(k, padding=k//2, bias) -> BatchNorm2d [-> ReLU]``, stride 1.

    Input ``[B, C_in, H, W]``, output ``[B, C_out, H, W]``. The ReLU module exists only when
    ``relu=True``: an unused activation module would become a never-calibrated spiking site.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int,
        relu: bool = True,
        bias: bool = True,
    ) -> None:
        super().__init__()
        self.conv = nn.Conv2d(
            in_channels, out_channels, kernel_size, padding=kernel_size // 2, bias=bias
        )
        self.bn = nn.BatchNorm2d(out_channels)
        self.act = nn.ReLU() if relu else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))


class DetectorHead(nn.Module):
    r"""Keypoint logits at 1/8.

    ``forward(x, modulation=None)``: x ``[B, C_in, Hc, Wc]`` -> logits ``[B, cell²+1, Hc, Wc]``.
    ``modulation`` (broadcastable to the hidden ``[B, hidden, Hc, Wc]`` feature, e.g.
    ``[B, 1, Hc, Wc]``) multiplies the hidden detection feature :math:`F_{det}` before the
    1×1 classifier; E-S2Feat passes :math:`1 + \alpha W_s` here (paper Eq. (9)). A head built
    with ``modulated=True`` has a :class:`~neurofeat.models.sites.SpikeSite` on that product (the
    classifier's input; dense, since the gain is analogue), which ``sites="all"`` makes a neuron.
    """

    def __init__(
        self, in_channels: int = 128, hidden: int = 256, cell: int = 8, modulated: bool = False
    ) -> None:
        super().__init__()
        self.cell = cell
        self.hidden = ConvBN(in_channels, hidden, 3)
        self.classifier = ConvBN(hidden, cell * cell + 1, 1, relu=False)
        self.modulated_site = SpikeSite(signed=True) if modulated else None

    def forward(self, x: torch.Tensor, modulation: torch.Tensor | None = None) -> torch.Tensor:
        f_det = self.hidden(x)
        if modulation is not None:
            f_det = f_det * modulation
            if self.modulated_site is not None:
                f_det = self.modulated_site(f_det)
        return self.classifier(f_det)

    def extra_repr(self) -> str:
        return f"cell={self.cell}"


class DescriptorHead(nn.Module):
    """Raw descriptors at 1/8: x ``[B, C_in, Hc, Wc]`` -> ``[B, descriptor_dim, Hc, Wc]``."""

    def __init__(
        self, in_channels: int = 128, hidden: int = 256, descriptor_dim: int = 256
    ) -> None:
        super().__init__()
        self.descriptor_dim = descriptor_dim
        self.hidden = ConvBN(in_channels, hidden, 3)
        self.out = ConvBN(hidden, descriptor_dim, 1, relu=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.hidden(x))

    def extra_repr(self) -> str:
        return f"descriptor_dim={self.descriptor_dim}"
