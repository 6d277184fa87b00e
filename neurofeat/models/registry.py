"""Build the three networks by name: ``"superevent"``, ``"ann"`` (E-S2Feat) and ``"snn"``.

Weights are seeded random (``seed``); :func:`neurofeat.models.load_model` adds trained weights.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import nn

from .es2feat import ES2Feat, convert_to_snn
from .inference import optimize
from .superevent import SuperEvent

__all__ = ["MODEL_NAMES", "build_model", "count_parameters", "parameter_breakdown"]

from .names import MODEL_NAMES

# Top-level children in the order a report lists them.
_PARTS: tuple[str, ...] = (
    "backbone",
    "fpn",
    "detector",
    "descriptor",
    "semantic_head",
    "semantic_attention",
    "semantic_fusion",
)


def build_model(
    name: str,
    *,
    seed: int = 0,
    calibration_batches: Iterable[torch.Tensor] | None = None,
    D: int = 32,
    gamma: float = 0.1,
    calibration_method: str = "max",
    semantic: str = "paper",
    sites: str = "paper",
    compile: bool = False,
) -> nn.Module:
    """Build a network by name, with weights drawn from ``torch.manual_seed(seed)``.

    The global RNG state is restored afterwards. The model is returned in eval mode.

    Args:
        name: ``"superevent"`` (SuperEvent ANN baseline), ``"ann"`` (E-S2Feat ANN) or ``"snn"``
            (E-S2Feat ANN with the same seed, converted by :func:`convert_to_snn`).
        seed: weight-initialisation seed.
        calibration_batches: for ``"snn"``, MCTS batches ``[B, 10, H, W]`` to calibrate the
            neuron bounds on. ``None`` leaves the SNN uncalibrated (its neurons raise
            ``neurons.NotCalibratedError`` until bounds are loaded, e.g. from a checkpoint).
        D, gamma, calibration_method: conversion options for ``"snn"``.
        semantic: E-S2Feat's semantic head variant (``"paper"``, the default, or ``"compact"``;
            see :mod:`neurofeat.models.es2feat`); ignored for ``"superevent"``.
        sites: for ``"snn"``, ``"paper"`` (the activation sites) or ``"all"`` (the spike-driven
            conversion, :func:`convert_to_snn`).
        compile: return the network compiled for inference (:func:`neurofeat.models.optimize`;
            compiled on its first forward).

    Raises:
        ValueError: unknown name, or calibration batches given for an ANN.
    """
    if name not in MODEL_NAMES:
        raise ValueError(f"unknown model name {name!r}; expected one of {', '.join(MODEL_NAMES)}")
    if name != "snn" and calibration_batches is not None:
        raise ValueError(f"calibration_batches only apply to 'snn', not to {name!r}")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        ann: nn.Module = SuperEvent() if name == "superevent" else ES2Feat(semantic=semantic)
    ann.eval()
    if name == "snn":
        ann = convert_to_snn(
            ann, calibration_batches, D=D, gamma=gamma, method=calibration_method, sites=sites
        )
    return optimize(ann) if compile else ann


def count_parameters(model: nn.Module) -> int:
    """Number of parameter elements of ``model`` (trainable or not)."""
    return sum(p.numel() for p in model.parameters())


def parameter_breakdown(model: nn.Module) -> dict[str, int]:
    """Parameters per top-level part (``backbone``, ``fpn``, ``detector``, ...) plus ``total``.

    Parts a model lacks are left out; parameters of other children go under ``other``.
    """
    parts: dict[str, int] = {}
    seen = 0
    children = dict(model.named_children())
    for part in _PARTS:
        if part in children:
            parts[part] = count_parameters(children[part])
            seen += parts[part]
    total = count_parameters(model)
    if total != seen:
        parts["other"] = total - seen
    parts["total"] = total
    return parts
