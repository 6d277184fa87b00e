"""YOLOX PAFPN neck over the three MaxViT stages (SuperEvent's feature pyramid).

Wiring (REFERENCE §2, checked against the public SuperEvent code), for stage features
``C1`` (32 ch, 1/2), ``C2`` (64 ch, 1/4), ``C3`` (128 ch, 1/8):

Top-down::

    P3r = BaseConv1x1(C3)              128 -> 64   (1/8)
    T2  = CSP(Concat[Up2(P3r), C2])    128 -> 64   (1/4)
    P2r = BaseConv1x1(T2)               64 -> 32   (1/4)
    T1  = CSP(Concat[Up2(P2r), C1])     64 -> 32   (1/2)

Bottom-up::

    B2  = CSP(Concat[BaseConv3x3s2(T1), P2r])   64 -> 64    (1/4)
    out = CSP(Concat[BaseConv3x3s2(B2), P3r])  128 -> 128   (1/8)

``BaseConv = Conv(no bias) + BatchNorm + SiLU``; ``Up2`` is nearest-neighbour ×2. Each CSP layer
has two bottlenecks (depth 0.67: ``round(3·0.67) = 2``) without shortcut, expansion 0.5. The neck
has 32 SiLU sites (4 BaseConvs + 4 CSP layers × 7), each its own ``nn.SiLU`` module so that
``neurons.convert`` can replace every site by a spiking SiLU. 243,328 parameters.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .sites import SpikeSite

__all__ = ["BaseConv", "Bottleneck", "CSPLayer", "PAFPN"]


class BaseConv(nn.Module):
    """``Conv2d(k, stride, padding=(k-1)//2, bias=False) -> BatchNorm2d -> SiLU``.

    Input ``[B, C_in, H, W]``, output ``[B, C_out, H/stride, W/stride]``.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int = 1):
        super().__init__()
        self.conv = nn.Conv2d(
            in_channels,
            out_channels,
            kernel_size,
            stride=stride,
            padding=(kernel_size - 1) // 2,
            bias=False,
        )
        self.bn = nn.BatchNorm2d(out_channels)
        self.act = nn.SiLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))


class Bottleneck(nn.Module):
    """``BaseConv1x1 -> BaseConv3x3`` at constant width, optionally with an identity shortcut."""

    def __init__(self, channels: int, shortcut: bool = False) -> None:
        super().__init__()
        self.conv1 = BaseConv(channels, channels, 1)
        self.conv2 = BaseConv(channels, channels, 3)
        self.shortcut = shortcut

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv2(self.conv1(x))
        return x + y if self.shortcut else y

    def extra_repr(self) -> str:
        return f"shortcut={self.shortcut}"


class CSPLayer(nn.Module):
    r"""Cross-stage-partial layer (YOLOv5 C3).

    .. math::

        y = \mathrm{conv}_3(\mathrm{Concat}[m(\mathrm{conv}_1(x)),\ \mathrm{conv}_2(x)])

    with hidden width ``int(out_channels · expansion)`` and ``m`` = ``num_bottlenecks`` bottlenecks.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        num_bottlenecks: int = 2,
        shortcut: bool = False,
        expansion: float = 0.5,
    ) -> None:
        super().__init__()
        hidden = int(out_channels * expansion)
        self.conv1 = BaseConv(in_channels, hidden, 1)
        self.conv2 = BaseConv(in_channels, hidden, 1)
        self.conv3 = BaseConv(2 * hidden, out_channels, 1)
        self.m = nn.Sequential(*[Bottleneck(hidden, shortcut) for _ in range(num_bottlenecks)])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv3(torch.cat([self.m(self.conv1(x)), self.conv2(x)], dim=1))


class PAFPN(nn.Module):
    """Path-aggregation FPN over three feature maps; output at the coarsest scale.

    Args:
        in_channels: channels of the three inputs, finest first (32, 64, 128).
        num_bottlenecks: bottlenecks per CSP layer (2 = YOLOX depth 0.67).

    Input: list ``[C1, C2, C3]`` with ``C_s`` of shape ``[B, in_channels[s], H/2^s, W/2^s]``.
    Output ``[B, in_channels[2], H/8, W/8]``.
    """

    def __init__(
        self, in_channels: tuple[int, int, int] = (32, 64, 128), num_bottlenecks: int = 2
    ) -> None:
        super().__init__()
        if len(in_channels) != 3:
            raise ValueError(f"PAFPN takes exactly three input levels, got {in_channels}")
        c1, c2, c3 = in_channels
        self.in_channels = tuple(in_channels)
        # The backbone's outputs are residual sums (dense, signed): spike sites of sites="all".
        self.input_sites = nn.ModuleList(SpikeSite(signed=True) for _ in range(3))
        self.reduce3 = BaseConv(c3, c2, 1)
        self.td2 = CSPLayer(2 * c2, c2, num_bottlenecks)
        self.reduce2 = BaseConv(c2, c1, 1)
        self.td1 = CSPLayer(2 * c1, c1, num_bottlenecks)
        self.down1 = BaseConv(c1, c1, 3, stride=2)
        self.bu2 = CSPLayer(2 * c1, c2, num_bottlenecks)
        self.down2 = BaseConv(c2, c2, 3, stride=2)
        self.bu3 = CSPLayer(2 * c2, c3, num_bottlenecks)

    @property
    def out_channels(self) -> int:
        return self.in_channels[2]

    def forward(self, features: list[torch.Tensor]) -> torch.Tensor:
        f1, f2, f3 = (site(f) for site, f in zip(self.input_sites, features, strict=True))
        p3 = self.reduce3(f3)
        t2 = self.td2(torch.cat([F.interpolate(p3, scale_factor=2.0, mode="nearest"), f2], 1))
        p2 = self.reduce2(t2)
        t1 = self.td1(torch.cat([F.interpolate(p2, scale_factor=2.0, mode="nearest"), f1], 1))
        b2 = self.bu2(torch.cat([self.down1(t1), p2], 1))
        return self.bu3(torch.cat([self.down2(b2), p3], 1))

    def extra_repr(self) -> str:
        return f"in_channels={self.in_channels}"
