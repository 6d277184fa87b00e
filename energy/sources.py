"""Spike sources: the module types whose outputs the counter treats as spike tensors.

A module whose type is registered here is a *spike source*: the counter skips the operators
inside it (they are its membrane update, billed as one neuron update per output element) and
marks the spike tensor it emits, **if** that tensor's values are all integer multiples of the
source's step (:func:`energy.spikes.grid_histogram`); a source that emits analog values (an
``IFNode`` with a non-spiking surrogate, a ``LIAFNode``) emits a dense tensor. The registry is
data with an extension point, as SpikingJelly's ``op_counter`` keeps its rules:

- SpikingJelly's ``BaseNode`` (every ``neurons`` neuron included) is always registered.
- snnTorch's ``SpikingNeuron`` (``Leaky``, ``Synaptic``, ``Lapicque``, ``Alpha``, ``RLeaky``,
  ``RSynaptic``, ``SLSTM``, ``SConv2dLSTM`` ...: the spike is the output or its first element,
  step ``graded_spikes_factor``), sinabs' ``LIF`` and ``ALIF`` families (``IAF``, ``LIF``,
  ``IAFSqueeze``, ``LIFSqueeze``, ``ExpLeak`` ...: integer spike counts) and norse's ``SNN``,
  ``SNNCell``, ``SNNRecurrent`` and ``SNNRecurrentCell`` modules (``LIF``, ``LIFCell``,
  ``LIFBoxCell``, ``IAFCell``, ``LIFAdExCell`` ...: ``(spikes, state)``) are registered when the
  counter is created, for each package that has been imported (none is a dependency).
- Operators inside a spike source are its membrane update and are not billed elsewhere; a
  source with synapses of its own (snnTorch's ``RLeaky`` / ``RSynaptic`` recurrent linear) has
  those inside it, and they are not counted.
- :func:`register_spike_source` adds any other type, e.g. a custom neuron that returns
  ``(spikes, state)``.
"""

from __future__ import annotations

import numbers
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from spikingjelly.activation_based.neuron import BaseNode
from torch import nn

__all__ = [
    "SpikeSource",
    "find_spike_source",
    "register_spike_source",
    "registered_spike_sources",
    "unregister_spike_source",
]

Picker = Callable[[Any], Any]


@dataclass(frozen=True)
class SpikeSource:
    """How to read the spikes of one registered module type.

    Attributes:
        module_type: the registered class (its subclasses match too).
        output: picks the spike tensor from the module's output: ``None`` for the output
            itself, an ``int`` for that element of a tuple/list output, or a callable.
        step: the value of one spike count: a number, the name of a numeric attribute of the
            module, or a callable ``step(module)``; ``output = step · counts``.
        count_range: ``(count_min, count_max)`` the module can emit, a callable
            ``count_range(module)`` returning that or ``None``; ``None`` means the range seen in
            this call, widened to include ``[0, 1]``.
        label: where the entry comes from (shown by :func:`registered_spike_sources`).
    """

    module_type: type
    output: int | Picker | None = None
    step: float | str | Callable[[nn.Module], Any] = 1.0
    count_range: tuple[int, int] | Callable[[nn.Module], Any] | None = None
    label: str = "user"

    def spikes(self, output: Any) -> torch.Tensor | None:
        """The spike tensor in ``output`` (None where there is none)."""
        if self.output is None:
            picked = output
        elif isinstance(self.output, int):
            if not isinstance(output, (tuple, list)) or len(output) <= self.output:
                picked = output if self.output == 0 else None  # e.g. snnTorch init_hidden
            else:
                picked = output[self.output]
        else:
            picked = self.output(output)
        return picked if isinstance(picked, torch.Tensor) else None

    def step_of(self, module: nn.Module) -> float | None:
        """The module's step as a positive float, or None where it has no single one."""
        step = self.step
        if isinstance(step, str):
            step = getattr(module, step, 1.0)
        elif callable(step):
            step = step(module)
        if isinstance(step, torch.Tensor):
            if step.numel() != 1:
                return None
            step = step.item()
        if not isinstance(step, numbers.Real) or not step > 0:
            return None
        return float(step)

    def range_of(self, module: nn.Module) -> tuple[int, int] | None:
        """The declared count range, or None (the observed one is used)."""
        rng = self.count_range(module) if callable(self.count_range) else self.count_range
        if rng is None:
            return None
        lo, hi = rng
        return int(lo), int(hi)


_REGISTRY: dict[type, SpikeSource] = {}
_FOREIGN_DONE: set[str] = set()


def register_spike_source(
    module_type: type,
    *,
    output: int | Picker | None = None,
    step: float | str | Callable[[nn.Module], Any] = 1.0,
    count_range: tuple[int, int] | Callable[[nn.Module], Any] | None = None,
    label: str = "user",
) -> SpikeSource:
    """Register ``module_type`` (and its subclasses) as a spike source for ``energy.profile``.

    Args:
        module_type: an ``nn.Module`` subclass.
        output: where the spikes are in the module's output (see :class:`SpikeSource`).
        step: the value of one count (number, attribute name or callable).
        count_range: the counts it can emit, or None for the range seen.
        label: a note shown by :func:`registered_spike_sources`.

    Returns:
        The entry. A later registration of the same type replaces it.

    Raises:
        TypeError: ``module_type`` is not an ``nn.Module`` subclass, or ``output`` has the
            wrong type.
        ValueError: a numeric ``step`` that is not > 0, or a malformed ``count_range``.
    """
    if not (isinstance(module_type, type) and issubclass(module_type, nn.Module)):
        raise TypeError(
            f"register_spike_source(module_type={module_type!r}): expected an nn.Module subclass"
        )
    if output is not None and not isinstance(output, int) and not callable(output):
        raise TypeError(
            f"register_spike_source(output={output!r}): expected None, a tuple index or a callable"
        )
    if isinstance(step, numbers.Real) and not step > 0:
        raise ValueError(f"register_spike_source(step={step!r}): the step must be > 0")
    if isinstance(count_range, tuple) and (
        len(count_range) != 2 or not all(isinstance(v, int) for v in count_range)
        or count_range[0] > count_range[1]
    ):  # fmt: skip
        raise ValueError(
            f"register_spike_source(count_range={count_range!r}): expected (count_min, "
            "count_max) integers with count_min <= count_max"
        )
    entry = SpikeSource(module_type, output, step, count_range, label)
    _REGISTRY[module_type] = entry
    return entry


def unregister_spike_source(module_type: type) -> None:
    """Remove a registration made by :func:`register_spike_source` (KeyError if none)."""
    if module_type is BaseNode:
        raise ValueError("SpikingJelly's BaseNode stays a spike source")
    try:
        del _REGISTRY[module_type]
    except KeyError:
        raise KeyError(f"{module_type.__name__} is not a registered spike source") from None


def registered_spike_sources() -> list[SpikeSource]:
    """The current entries (built-in, foreign libraries already imported, the user's)."""
    _register_foreign()
    return list(_REGISTRY.values())


def find_spike_source(module: nn.Module) -> SpikeSource | None:
    """The entry that applies to ``module`` (its class or the nearest registered base)."""
    for cls in type(module).__mro__:
        entry = _REGISTRY.get(cls)
        if entry is not None:
            return entry
    return None


# ---------------------------------------------------------------------- built-in entries
def _spikingjelly_step(module: nn.Module) -> Any:
    # ``neurons``' multi-level nodes: output = step · counts; SpikingJelly's own: counts.
    step = getattr(module, "step", 1.0)
    return step if isinstance(step, (numbers.Real, torch.Tensor)) else 1.0


def _spikingjelly_range(module: nn.Module) -> tuple[int, int] | None:
    lo = getattr(module, "count_min", None)
    hi = getattr(module, "count_max", None)
    if isinstance(lo, int) and isinstance(hi, int):
        return lo, hi
    max_count = getattr(getattr(module, "surrogate_function", None), "max_spike_count", None)
    if isinstance(max_count, int):  # ILIFNode + MultiLevelSpikeCount
        return 0, max_count
    return None


register_spike_source(
    BaseNode, step=_spikingjelly_step, count_range=_spikingjelly_range, label="spikingjelly"
)


def _snntorch_step(module: nn.Module) -> Any:
    return getattr(module, "graded_spikes_factor", 1.0)


def _sinabs_range(module: nn.Module) -> tuple[int, int] | None:
    # MultiSpike emits any count; MaxSpike(n) at most n; SingleSpike 0/1. The range is read
    # from the spike function where it states it, else observed.
    fn = getattr(module, "spike_fn", None)
    name = getattr(fn, "__name__", type(fn).__name__)
    if name == "SingleSpike":
        return 0, 1
    top = getattr(fn, "max_num_spikes_per_bin", None)
    if isinstance(top, int):
        return 0, top
    return None


def _register_foreign() -> None:
    """Entries for snnTorch, sinabs and norse, for each one that has been imported."""
    if "snntorch" in sys.modules and "snntorch" not in _FOREIGN_DONE:
        _FOREIGN_DONE.add("snntorch")
        # Every snnTorch neuron: spk = heaviside(mem - threshold) * graded_spikes_factor, the
        # spike first in a (spk, state...) tuple, or alone with init_hidden=True.
        spiking_neuron = getattr(sys.modules["snntorch"], "SpikingNeuron", None)
        if isinstance(spiking_neuron, type):
            register_spike_source(
                spiking_neuron, output=0, step=_snntorch_step, count_range=(0, 1),
                label="snntorch",
            )  # fmt: skip
    if "sinabs" in sys.modules and "sinabs" not in _FOREIGN_DONE:
        _FOREIGN_DONE.add("sinabs")
        # IAF, LIF, ExpLeak and their Squeeze forms derive from LIF; ALIF stands beside it.
        # Their spike functions emit integer counts (MultiSpike by default); ExpLeak emits its
        # membrane, which the grid check finds analog.
        layers = sys.modules.get("sinabs.layers")
        for cls_name in ("LIF", "ALIF"):
            cls = getattr(layers, cls_name, None)
            if isinstance(cls, type):
                register_spike_source(cls, count_range=_sinabs_range, label="sinabs")
    if "norse" in sys.modules and "norse" not in _FOREIGN_DONE:
        _FOREIGN_DONE.add("norse")
        # norse's modules return (spikes, state); its LI integrators return a voltage, which
        # the grid check finds analog.
        snn = sys.modules.get("norse.torch.module.snn")
        for cls_name in ("SNN", "SNNCell", "SNNRecurrent", "SNNRecurrentCell"):
            cls = getattr(snn, cls_name, None)
            if isinstance(cls, type):
                register_spike_source(cls, output=0, label="norse")
