"""The neurons' inference passes as torch custom operators, so that ``torch.compile`` keeps the
fused kernels of :mod:`neurons.kernels`.

Traced by ``torch.compile``, a neuron's forward would otherwise take the torch path (the kernels
read raw memory, which a graph cannot), and inductor would compile the cell-table lookup's gathers
into a slower loop. Under compilation a calibrated single-step neuron calls one operator instead:

* ``neurons::table_spike(x, key)``: the spiking GELU / SiLU output, ``key`` naming the neuron
  (:func:`op_key`); at run time it calls the neuron's own lookup, the fused kernel where it serves
  and the torch path otherwise, so its output is bit for bit the eager one.
* ``neurons::msf_spike(x, step, levels, signed)``: the MSF output ``step * clamp(floor(x / step +
  1/2), 0, levels)``, minus the same of ``-x`` when ``signed`` (the signed MSF node).

Both have a fake (meta) implementation, ``empty_like(x)``, and their real implementations
return exactly that layout. They are inference operators: no autograd formula is registered, and
the neurons use them only when no gradient is needed.
"""

from __future__ import annotations

import itertools
import weakref

import torch

from .functional import msf_reconstruct
from .kernels import _msf_served, serves_step

__all__ = [
    "op_key",
    "table_spike",
    "msf_spike_op",
    "compiling",
    "compiling_inference",
    "compiled_path_enabled",
]

_NODES: weakref.WeakValueDictionary[int, torch.nn.Module] = weakref.WeakValueDictionary()
_KEYS = itertools.count(1)


def op_key(node: torch.nn.Module, fresh: bool = False) -> int:
    """The integer that names ``node`` to ``neurons::table_spike``, kept as ``node._op_key``
    (assigned on first use, or anew with ``fresh``, as a copy needs; the registry holds the
    node weakly)."""
    key = node.__dict__.get("_op_key")
    if fresh or key is None or _NODES.get(key) is not node:
        key = next(_KEYS)
        node.__dict__["_op_key"] = key
        _NODES[key] = node
    return key


def compiling() -> bool:
    """Whether ``torch.compile`` is tracing the caller, and not ``torch.export`` (which also
    reports compiling, and whose graphs must hold standard operators): where custom operators
    take the place of the eager code."""
    return torch.compiler.is_compiling() and not torch.compiler.is_exporting()


def compiling_inference(x: torch.Tensor) -> bool:
    """:func:`compiling`, and ``x`` needs no gradient: where an inference operator (a custom
    operator without an autograd formula) may stand in for the torch ops it fuses."""
    return compiling() and not (torch.is_grad_enabled() and x.requires_grad)


def compiled_path_enabled(node: torch.nn.Module, x: torch.Tensor) -> bool:
    """Whether ``node`` should call its custom operator: :func:`compiling_inference` of a
    calibrated single-step neuron."""
    return (
        compiling_inference(x)
        and not node.calibrating
        and node.step_mode == "s"
        and node.bound is not None
    )


def _like(x: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """``out`` in the layout of ``empty_like(x)``, the layout the fake implementation promises
    (the strides come from a meta tensor: nothing is allocated when they already match)."""
    if torch.empty_like(x, device="meta").stride() == out.stride():
        return out
    return torch.empty_like(x).copy_(out)


@torch.library.custom_op("neurons::table_spike", mutates_args=())
def table_spike(x: torch.Tensor, key: int) -> torch.Tensor:
    """The output of the spiking GELU / SiLU that ``key`` names (see :func:`op_key`)."""
    node = _NODES.get(key)
    if node is None:
        raise RuntimeError(
            f"neurons::table_spike: no live neuron has key {key}; the compiled model outlived the "
            "neurons it was compiled from: compile the model again"
        )
    return _like(x, node._lookup(x))


@table_spike.register_fake
def _table_spike_fake(x: torch.Tensor, key: int) -> torch.Tensor:
    return torch.empty_like(x)


def _msf(x: torch.Tensor, step: float, levels: int) -> torch.Tensor:
    if serves_step(x, step):
        return _msf_served(x, step, levels)
    return msf_reconstruct(x, step, levels)


@torch.library.custom_op("neurons::msf_spike", mutates_args=())
def msf_spike_op(x: torch.Tensor, step: float, levels: int, signed: bool) -> torch.Tensor:
    """MSF output of ``x`` (minus that of ``-x`` when ``signed``), as the MSF nodes compute it."""
    out = _msf(x, step, levels)
    if signed:
        out = out - _msf(-x, step, levels)
    return _like(x, out)


@msf_spike_op.register_fake
def _msf_spike_fake(x: torch.Tensor, step: float, levels: int, signed: bool) -> torch.Tensor:
    return torch.empty_like(x)
