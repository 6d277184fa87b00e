"""Calibration of the per-site bounds (``x_max`` / ``y_max``) of the multi-level neurons."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import torch
from spikingjelly.activation_based import functional as sj_functional
from torch import nn

from .base import CalibrationRecord, MultiLevelNode

__all__ = ["calibrate", "multilevel_nodes"]

_METHODS = ("max", "percentile", "mse")
#: Inputs per site and batch that ``method="mse"`` keeps, and the fractions of the max it tries.
_MSE_SAMPLES = 1 << 15
_MSE_FRACTIONS = tuple(round(1.0 - 0.025 * k, 3) for k in range(29))  # 1.0 .. 0.3


def multilevel_nodes(model: nn.Module) -> list[tuple[str, MultiLevelNode]]:
    """``[(qualified name, node)]`` of every ``MultiLevelNode`` in ``model``."""
    return [(n, m) for n, m in model.named_modules() if isinstance(m, MultiLevelNode)]


def calibrate(
    model: nn.Module,
    batches: Iterable[object],
    method: str = "max",
    percentile: float = 99.99,
    forward: Callable[[nn.Module, object], object] | None = None,
) -> dict[str, float]:
    """Set every neuron's bound from data and return ``{qualified name: bound}``.

    Each batch runs through ``model`` (in eval mode and ``torch.no_grad``, training flags
    restored afterwards) with every ``MultiLevelNode`` in calibration mode, where it computes its
    ANN activation (ReLU / GELU(erf) / SiLU) and records the statistic of that output; the bound
    is then: MSF ``x_max``, spiking-SiLU ``x_max`` (Eq. 13) and spiking-GELU ``y_max`` (Eq. 7),
    all the positive output bound.

    Methods:
        ``"max"`` (default): the largest output over all batches. It is the paper's "calibrated
        upper bound": no calibration value saturates, so Eq. (3)'s error bound holds for all of
        them; with D = 32 levels the step it costs for an outlier is moderate.
        ``"percentile"``: the mean over batches of each batch's ``percentile``-th percentile of
        all output values (zeros included), the robust normalisation of Rueckauer et al. 2017;
        use it for heavy-tailed sites.
        ``"mse"``: of the bounds ``f * max`` for ``f`` in 1.0, 0.975, ..., 0.3, the one whose
        spiking output is closest to the ANN activation in mean squared error, over up to
        32768 evenly strided inputs per batch. Where the step is tied to the bound (MSF:
        ``step = x_max / D``) a lower bound trades clipping of rare outliers for a finer step
        for all other values; where it is not (spiking GELU / SiLU: step ``gamma``), clipping
        only adds error and the max wins. Ties go to the larger bound.

    Args:
        model: a converted model (see ``neurons.convert``).
        batches: an iterable of inputs (at least one).
        method: ``"max"`` or ``"percentile"``.
        percentile: in (0, 100], used by ``"percentile"``.
        forward: ``forward(model, batch)`` for dict / tuple batches; default ``model(batch)``.

    Raises:
        ValueError: no neuron in ``model``, no batch, bad ``method`` / ``percentile``,
            non-finite activations at a site (named), or a site whose outputs were never > 0.
    """
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    if isinstance(percentile, bool) or not isinstance(percentile, (int, float)):
        raise TypeError(f"percentile must be a number, got {type(percentile).__name__}")
    if not (0.0 < percentile <= 100.0) or not math.isfinite(percentile):
        raise ValueError(f"percentile must be in (0, 100], got {percentile}")
    nodes = multilevel_nodes(model)
    if not nodes:
        raise ValueError(
            "model has no MultiLevelNode to calibrate; convert it first (neurons.convert)"
        )
    run = forward if forward is not None else (lambda m, b: m(b))
    training = {m: m.training for m in model.modules()}
    records: dict[str, CalibrationRecord] = {}
    for name, node in nodes:
        records[name] = CalibrationRecord(
            site=name or "<root>",
            percentile=percentile if method == "percentile" else None,
            keep_inputs=_MSE_SAMPLES if method == "mse" and node.bound_sets_step else 0,
        )
        node.calibration_record = records[name]
        node.calibrating = True
    num_batches = 0
    try:
        model.eval()
        with torch.no_grad():
            for batch in batches:
                run(model, batch)
                sj_functional.reset_net(model)
                num_batches += 1
    finally:
        for _, node in nodes:
            node.calibrating = False
            node.calibration_record = None
        for m, flag in training.items():
            m.train(flag)
    if num_batches == 0:
        raise ValueError("batches is empty: calibration needs at least one batch")
    bounds: dict[str, float] = {}
    for name, node in nodes:
        rec = records[name]
        if not rec.maxima:
            raise ValueError(
                f"site {rec.site!r} ({node._get_name()}) was never run by the calibration "
                "batches; check forward / the model's control flow"
            )
        if method == "percentile":
            value = sum(rec.percentiles) / len(rec.percentiles)
        else:
            value = max(rec.maxima)
        if method == "mse" and value > 0 and node.bound_sets_step:
            value = _least_squares_bound(node, torch.cat(rec.inputs), value)
        if not value > 0:
            raise ValueError(
                f"site {rec.site!r} ({node._get_name()}): calibration {method} of its outputs is "
                f"{value} (never positive), so {node.bound_name} cannot be set; use more or "
                f"different calibration data, method='max', or set {node.bound_name} explicitly"
            )
        node.set_bound(value)
        bounds[name] = value
    return bounds


def _least_squares_bound(node: MultiLevelNode, x: torch.Tensor, largest: float) -> float:
    """The bound ``f * largest`` (``f`` in ``_MSE_FRACTIONS``) whose single-step spiking output
    on ``x`` is closest to the node's ANN activation in mean squared error."""
    target = node.ann_activation(x).double()
    best, best_error = largest, math.inf
    with torch.no_grad():
        for fraction in _MSE_FRACTIONS:
            bound = largest * fraction
            node.set_bound(bound)
            error = float((node(x).double() - target).square().mean())
            node.reset()
            if error < best_error:
                best, best_error = bound, error
    return best
