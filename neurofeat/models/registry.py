"""The architectures by name, in the manner of timm's ``register_model``.

``"superevent"`` (SuperEvent, the baseline) and ``"ann"`` (E-S2Feat) are registered here;
``"snn"`` is the ``"ann"`` architecture converted (:func:`convert_to_snn`). A user architecture
joins with :func:`register_model` and is then built, saved and loaded by name like these
(:func:`build_model`, :mod:`.checkpoint`, :func:`neurofeat.models.load_model`). Weights are seeded
random here; :func:`neurofeat.models.load_model` (the one entry point) adds trained weights.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import torch
from torch import nn

from .es2feat import ES2Feat, convert_to_snn
from .inference import optimize
from .names import MODEL_NAMES
from .superevent import SuperEvent

__all__ = [
    "MODEL_NAMES",
    "build_model",
    "count_parameters",
    "model_names",
    "parameter_breakdown",
    "register_model",
    "unregister_model",
]

Builder = Callable[..., nn.Module]
_BUILDERS: dict[str, Builder] = {}


def register_model(name: str, *, replace: bool = False) -> Callable[[Builder], Builder]:
    """Decorator: register ``builder(**arch) -> nn.Module`` (an ANN, random weights from the
    global RNG) under ``name``, so that :func:`build_model`, checkpoints and
    :func:`~neurofeat.models.load_model` (``weights="random"`` or a checkpoint) know it.

    Raises:
        ValueError: ``name`` is ``"snn"`` (the conversion of ``"ann"``), not a non-empty str, or
            taken (unless ``replace``).
    """
    if not isinstance(name, str) or not name or name == "snn":
        raise ValueError(f"cannot register a model as {name!r}: 'snn' is the converted 'ann'")

    def add(builder: Builder) -> Builder:
        if name in _BUILDERS and not replace:
            raise ValueError(f"model {name!r} is already registered (replace=True to override)")
        _BUILDERS[name] = builder
        return builder

    return add


def unregister_model(name: str) -> None:
    """Remove a model added by :func:`register_model` (the built-in ones stay)."""
    if name in MODEL_NAMES:
        raise ValueError(f"{name!r} is built in and cannot be unregistered")
    if _BUILDERS.pop(name, None) is None:
        raise ValueError(f"no model {name!r} is registered")


def model_names() -> tuple[str, ...]:
    """The built-in names (:data:`MODEL_NAMES`) and every registered one."""
    return (*MODEL_NAMES, *(n for n in _BUILDERS if n not in MODEL_NAMES))


register_model("superevent")(lambda: SuperEvent())
register_model("ann")(lambda semantic="paper": ES2Feat(semantic=semantic))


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
    **options: Any,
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
        options: the builder's arguments of a model added by :func:`register_model`.

    Raises:
        ValueError: unknown name, or calibration batches given for an ANN.
    """
    if name not in model_names():
        raise ValueError(f"unknown model name {name!r}; expected one of {', '.join(model_names())}")
    if name != "snn" and calibration_batches is not None:
        raise ValueError(f"calibration_batches only apply to 'snn', not to {name!r}")
    arch = {"semantic": semantic} if name in ("ann", "snn") else dict(options)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        ann: nn.Module = _BUILDERS["ann" if name == "snn" else name](**arch)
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
