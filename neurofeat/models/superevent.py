"""SuperEvent, the ANN baseline (Burkhardt et al., ICCV 2025), rebuilt from REFERENCE §2.

``MCTS [B, 10, H, W] -> MaxViT (3 stages) -> PAFPN (128 ch, 1/8) -> detector + descriptor heads``.

Parameters: 1,535,683 = backbone 617,856 + FPN 243,328 + detector 312,515 + descriptor 361,984.
Activation sites: 6 GELU (backbone MLPs), 32 SiLU (FPN), 2 ReLU (heads).

H and W must be multiples of 40 = 8 (total stride) × 5 (attention partition at 1/8).

After ``neurons.convert`` the same class runs as an SNN; every forward then starts by resetting the
neurons' membrane state (:meth:`SuperEvent.reset_spiking_state`), because each input is one
independent time step.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, fields

import torch
from spikingjelly.activation_based.base import MemoryModule
from torch import nn

from .fpn import PAFPN
from .heads import DescriptorHead, DetectorHead, dense_descriptors, keypoint_probability
from .maxvit import MaxViTBackbone, MaxViTConfig

__all__ = [
    "FeatureOutputs",
    "SuperEvent",
    "check_input",
    "nearest_valid_sizes",
    "INPUT_CHANNELS",
    "SIZE_MULTIPLE",
]

INPUT_CHANNELS = 10
SIZE_MULTIPLE = 40


@dataclass
class FeatureOutputs:
    """Outputs of the feature networks (also readable as a mapping: ``out["prob"]``).

    Attributes:
        logits: ``[B, 65, H/8, W/8]`` detector logits (last channel = dustbin).
        prob: ``[B, H, W]`` keypoint probability (softmax, dustbin dropped, pixel shuffle 8).
        desc_raw: ``[B, 256, H/8, W/8]`` raw descriptors (E-S2Feat: after semantic fusion).
        desc: ``[B, 256, H, W]`` bilinear ×8, L2-normalised descriptors.
        semantic_logits: ``[B, H, W]`` logit that a pixel is geometrically unreliable
            (E-S2Feat only, else None).
        semantic_prob: ``[B, H, W]`` its sigmoid (E-S2Feat only, else None).
    """

    logits: torch.Tensor
    prob: torch.Tensor
    desc_raw: torch.Tensor
    desc: torch.Tensor
    semantic_logits: torch.Tensor | None = None
    semantic_prob: torch.Tensor | None = None

    def keys(self) -> list[str]:
        """Names of the outputs that are present (not None)."""
        return [f.name for f in fields(self) if getattr(self, f.name) is not None]

    def __getitem__(self, key: str) -> torch.Tensor:
        if key not in {f.name for f in fields(self)}:
            raise KeyError(f"no output named {key!r}; outputs: {self.keys()}")
        value = getattr(self, key)
        if value is None:
            raise KeyError(f"output {key!r} is not produced by this model; outputs: {self.keys()}")
        return value

    def __iter__(self) -> Iterator[str]:
        return iter(self.keys())

    def to_dict(self) -> dict[str, torch.Tensor]:
        """The present outputs as a plain dict."""
        return {k: getattr(self, k) for k in self.keys()}


def nearest_valid_sizes(n: int, multiple: int = SIZE_MULTIPLE) -> tuple[int, ...]:
    """The positive multiples of ``multiple`` just below and above ``n``; ``(n,)`` if n is one."""
    if n > 0 and n % multiple == 0:
        return (n,)
    lower = (n // multiple) * multiple
    return tuple(s for s in (lower, lower + multiple) if s > 0)


def check_input(
    x: object, in_channels: int = INPUT_CHANNELS, multiple: int = SIZE_MULTIPLE
) -> torch.Tensor:
    """Validate a network input ``[B, in_channels, H, W]`` (floating, H and W multiples of 40).

    Raises:
        TypeError: ``x`` is not a floating-point tensor.
        ValueError: wrong rank, channel count, or a size that is not a positive multiple of
            ``multiple`` (the message names the nearest valid sizes).
    """
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"input must be a torch.Tensor [B, {in_channels}, H, W], got {type(x)}")
    if not x.is_floating_point():
        raise TypeError(f"input must be a floating-point tensor (MCTS in [0, 1]), got {x.dtype}")
    if x.ndim != 4 or x.shape[1] != in_channels:
        raise ValueError(
            f"input must have shape [B, {in_channels}, H, W] (MCTS), got {tuple(x.shape)}"
        )
    for name, n in (("height", x.shape[2]), ("width", x.shape[3])):
        if n % multiple != 0 or n == 0:
            nearest = " or ".join(str(s) for s in nearest_valid_sizes(n, multiple))
            raise ValueError(
                f"input {name} {n} is not a positive multiple of {multiple} (stride 8 × "
                f"attention partition 5); nearest valid {name}s: {nearest}. Centre-crop the "
                "input to a valid size."
            )
    return x


class SuperEvent(nn.Module):
    """SuperEvent feature network: MaxViT + PAFPN + detector + descriptor heads.

    ``forward(x)``: x ``[B, 10, H, W]`` MCTS (H, W multiples of 40) -> :class:`FeatureOutputs`
    with ``logits``, ``prob``, ``desc_raw``, ``desc`` (semantic fields None).
    """

    model_name = "superevent"

    #: Whether the detector's hidden feature is modulated (E-S2Feat's semantic gain).
    _detector_modulated = False

    def __init__(
        self,
        backbone: MaxViTConfig | None = None,
        descriptor_dim: int = 256,
        cell: int = 8,
    ) -> None:
        super().__init__()
        self.backbone = MaxViTBackbone(backbone)
        if len(self.backbone.out_channels) != 3:
            raise ValueError("SuperEvent's PAFPN needs a backbone with exactly three stages")
        self.fpn = PAFPN(tuple(self.backbone.out_channels))
        c = self.fpn.out_channels
        self.cell = cell
        self.detector = DetectorHead(c, cell=cell, modulated=self._detector_modulated)
        self.descriptor = DescriptorHead(c, descriptor_dim=descriptor_dim)

    @property
    def size_multiple(self) -> int:
        """H and W of the input must be multiples of this (40)."""
        cfg = self.backbone.config
        return cfg.stride * cfg.partition_size

    def reset_spiking_state(self) -> None:
        """Reset every stateful (SpikingJelly memory) module, e.g. after ``neurons.convert``.

        Called at the start of each forward: one forward is one independent single-time-step
        (T = 1) inference (paper Sec. III-B), so no membrane potential may carry over from the
        previous input. The neurons' ``last_counts`` of the current forward stay readable.
        """
        for module in self.modules():
            if isinstance(module, MemoryModule):
                module.reset()

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Validated input ``[B, 10, H, W]`` -> fused FPN feature ``[B, 128, H/8, W/8]``."""
        check_input(x, self.backbone.config.in_channels, self.size_multiple)
        self.reset_spiking_state()
        return self.fpn(self.backbone(x))

    def forward(self, x: torch.Tensor) -> FeatureOutputs:
        f = self.features(x)
        logits = self.detector(f)
        desc_raw = self.descriptor(f)
        return FeatureOutputs(
            logits=logits,
            prob=keypoint_probability(logits, self.cell),
            desc_raw=desc_raw,
            desc=dense_descriptors(desc_raw, self.cell),
        )

    def extra_repr(self) -> str:
        return f"model_name={self.model_name!r}, size_multiple={self.size_multiple}"
