"""``energy.profile``: one forward pass under the counter, returned as an :class:`EnergyReport`."""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from typing import Any

import torch
from spikingjelly.activation_based.base import MemoryModule
from torch import nn
from torch.utils._pytree import tree_flatten

from .costs import FP32_45NM, Costs, get_costs
from .counting import CONVENTIONS, SPIKE_DETECTION, SPIKE_INPUT_RULES, OpCounter
from .readings import READINGS, resolve_recipe
from .report import EnergyReport, resolve_include

__all__ = ["EnergyWarning", "profile"]


class EnergyWarning(UserWarning):
    """Something in a profiled pass was not counted as asked: an operator without a rule, a
    spike source with analog output, an input refused by ``spike_inputs``, nothing to count."""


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
    recipe: str = "operator",
    spike_inputs: str | None = None,
    spike_detection: str = "provenance",
    readings: bool | None = None,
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
            elementwise, memory``; ``None`` = the recipe's default (``operator``: all compute
            categories, + memory if counted; ``rate`` / ``all-ac``: ``linear``). All counts
            are reported whatever is included.
        memory: also count memory traffic (weights, activations, spikes).
        kwargs: keyword inputs of ``model``.
        eval_mode: run in ``eval()`` mode (inference BatchNorm) and restore the previous
            train/eval flags afterwards.
        reset: reset every SpikingJelly memory module (neuron state) before the pass.
        recipe: how linear operators are billed: ``"operator"`` (default: this library's exact
            rules), ``"rate"`` (``E_MAC·FLOPs`` of dense operands + ``E_AC·fr·FLOPs`` of spike
            operands, Kim et al. 2020 / Spikformer / SpikeYOLO), ``"all-ac"`` (one AC per MAC
            after the encoding layer), or a reading of another tool: ``"neurobench"``
            (NeuroBench 2.3's effective MACs and ACs) or ``"spikingjelly"`` (SpikingJelly 2.0's
            MAC and SynOp counters); see :mod:`energy.readings`. Every recipe's counts are in
            the report either way (:func:`energy.reconcile`).
        spike_detection: how a result that no spike rule kept a spike tensor, but whose inputs
            were all spikes, is billed when a linear operator reads it and its values are on a
            spike grid: ``"provenance"`` (default: dense, listed in ``value_spikes`` with a
            warning; a spike is what a spike rule says) or ``"value"`` (as spikes: never
            misses one, but may bill dense values that happen to be integers as spikes).
        readings: collect the counts of the ``neurobench`` / ``spikingjelly`` readings (one
            pass over each linear operand's values); default: when ``recipe`` is one.
        spike_inputs: ``None`` (default: the inputs are dense), ``"binary"`` (a floating or
            bool input whose values are all 0 or 1 is a spike tensor, e.g. an event frame) or
            ``"integer"`` (all integers: event counts). Inputs that do not qualify stay dense,
            with an :class:`EnergyWarning`.

    Returns:
        The :class:`EnergyReport`. Operators without a counting rule are listed in its
        ``unknown_ops`` and named in one :class:`EnergyWarning`; spike sources with analog
        output in ``analog_sources``.

    Raises:
        TypeError: ``model`` is not an ``nn.Module`` or ``kwargs`` is not a dict.
        ValueError: unknown ``convention``, ``recipe``, ``include`` category or
            ``spike_inputs`` rule.
    """
    if not isinstance(model, nn.Module):
        raise TypeError(f"profile(model=...) expects a torch.nn.Module, got {type(model).__name__}")
    if convention not in CONVENTIONS:
        raise ValueError(f"profile(convention={convention!r}): expected one of {CONVENTIONS}")
    if kwargs is not None and not isinstance(kwargs, dict):
        raise TypeError(f"profile(kwargs=...) expects a dict, got {type(kwargs).__name__}")
    recipe = resolve_recipe(recipe)
    if spike_inputs is not None and spike_inputs not in SPIKE_INPUT_RULES:
        raise ValueError(
            f"profile(spike_inputs={spike_inputs!r}): unknown spike rule; expected None or one "
            f"of {SPIKE_INPUT_RULES}"
        )
    if spike_detection not in SPIKE_DETECTION:
        raise ValueError(
            f"profile(spike_detection={spike_detection!r}): expected one of {SPIKE_DETECTION}"
        )
    readings = recipe in READINGS if readings is None else bool(readings)
    if recipe in READINGS and not readings:
        raise ValueError(f"profile(recipe={recipe!r}, readings=False): the reading needs them")
    cost_table = get_costs(costs)
    chosen = resolve_include(include, memory, recipe)

    modules = list(model.modules())
    training = [m for m in modules if m.training] if eval_mode else []
    for m in training:  # eval(): only the flags that change (a module's __setattr__ is slow)
        m.training = False
    if reset:
        for m in modules:
            if isinstance(m, MemoryModule):
                m.reset()
    counter = OpCounter(model, convention=convention, memory=memory, modules=modules,
                        spike_detection=spike_detection, readings=readings)  # fmt: skip
    flat, _ = tree_flatten((inputs, kwargs or {}))
    refused: list[int] = []
    if spike_inputs is not None:
        refused = counter.mark_inputs(flat, spike_inputs)
    try:
        with torch.no_grad(), counter:
            model(*inputs, **(kwargs or {}))
    finally:
        for m in training:
            m.training = True
    shapes = [list(t.shape) for t in flat if isinstance(t, torch.Tensor)]
    report = EnergyReport.from_counts(
        counter.rows(),
        counter.firing(),
        convention=convention,
        costs=cost_table,
        include=chosen,
        memory=memory,
        model=type(model).__name__,
        input_shapes=shapes,
        recipe=recipe,
        unknown_ops=counter.unknown_ops(),
        analog_sources=counter.analog_sources(),
        value_spikes=counter.value_spikes(),
        readings=readings,
        activations=tuple(counter.activations),
    )
    _warn(report, refused, spike_inputs, counter.opaque_sources())
    return report


def _warn(report: EnergyReport, refused: list[int], rule: str | None, opaque: list[str]) -> None:
    """One warning per kind of thing that was not counted as asked."""
    name = report.model or "model"
    if opaque:
        warnings.warn(
            f"energy.profile({name}): spike source(s) {opaque} hold weighted submodules (e.g. "
            "a recurrent linear); operators inside a spike source are its neuron update, so "
            "those synapses are not counted",
            EnergyWarning,
            stacklevel=3,
        )
    if report.unknown_ops:
        ops: dict[str, int] = {}
        for u in report.unknown_ops:
            ops[u["op"]] = ops.get(u["op"], 0) + u["calls"]
        listed = ", ".join(f"{op} ({calls} calls)" for op, calls in ops.items())
        warnings.warn(
            f"energy.profile({name}): {len(ops)} aten operator(s) have no counting rule and "
            f"are in no count: {listed}; see report.unknown_ops for the modules that ran them",
            EnergyWarning,
            stacklevel=3,
        )
    if report.value_spikes:
        found = ", ".join(
            f"{v['op']} in {v['module']} (levels {v['levels']}, read by {v['reader']})"
            for v in report.value_spikes
        )
        how = report.value_spikes[0]["billed"]
        warnings.warn(
            f"energy.profile({name}): result(s) of operator(s) without a spike rule held values "
            f"on a spike grid when a linear operator read them, billed as {how}: {found}; "
            "declare a rule (energy.register_rule) or profile with spike_detection='value'"
            if how == "dense" else
            f"energy.profile({name}): result(s) of operator(s) without a spike rule were "
            f"detected as spikes by value (spike_detection='value'): {found}",
            EnergyWarning,
            stacklevel=3,
        )  # fmt: skip
    if report.analog_sources:
        listed = ", ".join(
            f"{a['name']} ({a['module_type']}, {a['off_grid']} of {a['elements']} values)"
            for a in report.analog_sources
        )
        warnings.warn(
            f"energy.profile({name}): spike source(s) emitted values that are not integer "
            f"multiples of their step, so their outputs are billed as dense: {listed}",
            EnergyWarning,
            stacklevel=3,
        )
    if refused:
        warnings.warn(
            f"energy.profile({name}, spike_inputs={rule!r}): input(s) {refused} do not satisfy "
            "the rule and are billed as dense",
            EnergyWarning,
            stacklevel=3,
        )
    if not len(report.layers) and not report.unknown_ops:
        warnings.warn(
            f"energy.profile({name}): the forward pass ran no operator that costs anything "
            "(no arithmetic: only views, copies or indexing, or no operator at all), so every "
            "count and the energy are 0",
            EnergyWarning,
            stacklevel=3,
        )
