"""The module tracker: which module runs each operator, and the spike sources among them.

One pair of global module hooks (not one pair per module: installing and removing hundreds of
handles cost more than a small network's pass) keeps a stack of qualified names, as
``torch.utils.flop_counter.FlopCounterMode`` does; each operator is attributed to the innermost
module running it (``"(root)"`` outside any child). While a spike source runs, the counting
mode is taken off the dispatch stack (its operators are its membrane update, billed as one
neuron update per output element): skipping them in C++ rather than in ``__torch_dispatch__``
is most of the counter's speed on SNNs.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import nn
from torch.nn.modules.module import (
    register_module_forward_hook,
    register_module_forward_pre_hook,
)
from torch.utils._python_dispatch import _get_current_dispatch_mode, _pop_mode, _push_mode

from .ledger import ROOT
from .sources import SpikeSource, find_spike_source

__all__ = ["ModuleTracker"]

#: ``record(name, module, spikes, source, neuron_input)``: a spike source's output.
Recorder = Callable[[str, nn.Module, torch.Tensor, SpikeSource, Any], None]


class ModuleTracker:
    """Hooks, the module stack and neuron suspension for one counting ``mode`` on ``model``."""

    def __init__(self, model: nn.Module, mode: Any, record: Recorder) -> None:
        self.model = model
        self._mode = mode
        self._record = record
        self.stack: list[str] = []
        self.neuron_depth = 0
        self._suspended = False
        self._handles: list[Any] = []
        self._neuron_input: Any = None
        self._fastpath: bool | None = None
        self.opaque: list[str] = []  # spike sources with weighted submodules of their own
        self._modules: dict[int, tuple[str, SpikeSource | None, nn.Module]] = {}
        self._types: dict[str, type] = {}
        #: Called with the output of every ReLU / Sigmoid outside a neuron (NeuroBench's
        #: activation layers), when set.
        self.activation: Callable[[Any], None] | None = None

    @property
    def current(self) -> str:
        """The qualified name of the innermost module running now."""
        return self.stack[-1] if self.stack else ROOT

    def module_type(self, name: str) -> type | None:
        """The class of the module with qualified name ``name``."""
        return self._types.get(name)

    def enter(self) -> None:
        self._modules = {}
        for name, module in self.model.named_modules():
            qualified = name or ROOT
            source = find_spike_source(module)
            if source is not None and any(
                True for child in module.children() for _ in child.parameters()
            ):
                self.opaque.append(qualified)  # weights inside a neuron: not counted
            self._modules[id(module)] = (qualified, source, module)
            self._types[qualified] = type(module)
        self._handles.append(register_module_forward_pre_hook(self._pre_hook))
        self._handles.append(register_module_forward_hook(self._post_hook, always_call=True))
        # nn.MultiheadAttention / TransformerEncoderLayer take a fused fast path under no_grad
        # (aten._native_multi_head_attention, _transformer_encoder_layer_fwd) that hides their
        # linears and matmuls; the regular path computes the same values op by op.
        self._fastpath = torch.backends.mha.get_fastpath_enabled()
        torch.backends.mha.set_fastpath_enabled(False)

    def exit(self) -> None:
        for handle in self._handles:
            handle.remove()
        self._handles.clear()
        if self._fastpath is not None:
            torch.backends.mha.set_fastpath_enabled(self._fastpath)
            self._fastpath = None
        self._resume()  # a neuron whose post-hook never ran must not leave the mode off

    def _suspend(self) -> None:
        """Take the mode off the dispatch stack while a neuron runs, when it is the innermost
        mode (another mode entered inside it keeps seeing every operator; the neuron's
        operators are then skipped by depth)."""
        if _get_current_dispatch_mode() is self._mode:
            _pop_mode()
            self._suspended = True

    def _resume(self) -> None:
        if self._suspended:
            self._suspended = False
            _push_mode(self._mode)

    def _pre_hook(self, module: nn.Module, inputs: Any) -> None:
        entry = self._modules.get(id(module))
        if entry is None:
            return
        self.stack.append(entry[0])
        if entry[1] is not None:
            if self.neuron_depth == 0:
                self._neuron_input = inputs[0] if inputs else None
                self._suspend()
            self.neuron_depth += 1

    def _post_hook(self, module: nn.Module, inputs: Any, output: Any) -> None:
        entry = self._modules.get(id(module))
        if entry is None:
            return
        name, source, _ = entry
        if self.stack and self.stack[-1] == name:
            self.stack.pop()
        if source is None:
            if (
                self.activation is not None
                and not self.neuron_depth
                and isinstance(module, (nn.ReLU, nn.Sigmoid))
            ):
                self.activation(output)
            return
        # Record while still "inside" the neuron, so the bookkeeping ops are not billed.
        # A neurons node in calibration mode is its ANN activation: its output is dense.
        calibrating = bool(getattr(module, "calibrating", False))
        try:
            if self.neuron_depth == 1 and not calibrating:
                spikes = source.spikes(output)
                if spikes is not None:
                    self._record(name, module, spikes, source, self._neuron_input)
        finally:
            self.neuron_depth -= 1
            if self.neuron_depth == 0:
                self._resume()
