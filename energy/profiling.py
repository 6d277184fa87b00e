"""``energy.profile``: one forward pass under the counter, returned as an :class:`EnergyReport`."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch
from spikingjelly.activation_based.base import MemoryModule
from torch import nn
from torch.utils._pytree import tree_flatten

from .costs import FP32_45NM, Costs, get_costs
from .counting import CONVENTIONS, OpCounter
from .report import EnergyReport, resolve_include

__all__ = ["profile"]


def profile(
    model: nn.Module,
    *inputs: Any,
    convention: str = "bitplane",
    costs: Costs | str = FP32_45NM,
    include: str | Iterable[str] | None = None,
    memory: bool = False,
    kwargs: dict[str, Any] | None = None,
    eval_mode: bool = True,
    reset: bool = True,
) -> EnergyReport:
    """Count every operation of one forward pass of ``model`` and bill its energy.

    The pass runs under ``torch.no_grad()`` and :class:`energy.counting.OpCounter`; every aten
    operator is attributed to the qualified name of the innermost module that ran it.

    Args:
        model: the network (ANN, SNN or mixed).
        *inputs: positional inputs of ``model``, e.g. an MCTS batch ``[B, 10, H, W]``.
        convention: how a multi-level spike of count k is billed: ``"bitplane"`` (default:
            popcount(|k|) accumulations per fan-out plus ``P_+ + P_- - 1`` plane-combining
            additions per output, the bit-plane evaluation the paper names for its single-step
            SNN and ``neurons.bitplane`` implements; at most 6 ACs per element for D = 32 where
            ``count`` bills up to 32) or ``"count"`` (|k| accumulations, SpikeYOLO). Binary
            spikes cost the same under both.
        costs: a :class:`energy.Costs` or a preset name (``"fp32-45nm"`` ...).
        include: categories billed in the energy, any of ``linear, neuron, norm, softmax,
            elementwise, memory``; ``None`` = all compute categories (+ memory if counted).
            All counts are reported whatever is included.
        memory: also count memory traffic (weights, activations, spikes).
        kwargs: keyword inputs of ``model``.
        eval_mode: run in ``eval()`` mode (inference BatchNorm) and restore the previous
            train/eval flags afterwards.
        reset: reset every SpikingJelly memory module (neuron state) before the pass.

    Returns:
        The :class:`EnergyReport`.

    Raises:
        TypeError: ``model`` is not an ``nn.Module`` or ``kwargs`` is not a dict.
        ValueError: unknown ``convention`` or ``include`` category.
    """
    if not isinstance(model, nn.Module):
        raise TypeError(f"profile(model=...) expects a torch.nn.Module, got {type(model).__name__}")
    if convention not in CONVENTIONS:
        raise ValueError(f"profile(convention={convention!r}): expected one of {CONVENTIONS}")
    if kwargs is not None and not isinstance(kwargs, dict):
        raise TypeError(f"profile(kwargs=...) expects a dict, got {type(kwargs).__name__}")
    cost_table = get_costs(costs)
    chosen = resolve_include(include, memory)

    modes = {m: m.training for m in model.modules()}
    if eval_mode:
        model.eval()
    if reset:
        for m in model.modules():
            if isinstance(m, MemoryModule):
                m.reset()
    counter = OpCounter(model, convention=convention, memory=memory)
    try:
        with torch.no_grad(), counter:
            model(*inputs, **(kwargs or {}))
    finally:
        if eval_mode:
            for m, training in modes.items():
                m.training = training
    flat, _ = tree_flatten((inputs, kwargs or {}))
    shapes = [list(t.shape) for t in flat if isinstance(t, torch.Tensor)]
    return EnergyReport.from_counts(
        counter.rows(),
        counter.firing(),
        convention=convention,
        costs=cost_table,
        include=chosen,
        memory=memory,
        model=type(model).__name__,
        input_shapes=shapes,
    )
