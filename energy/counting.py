"""Operator-level counting of MACs, synaptic operations and the other categories.

:class:`OpCounter` is a :class:`~torch.utils._python_dispatch.TorchDispatchMode`: every aten
operator of the forward pass goes through it, so ``torch.matmul``, ``@``, ``F.linear``,
``F.conv2d``, ``einsum`` and ``F.scaled_dot_product_attention`` are all seen, not only modules.
Each operator's rule comes from the rule table (:mod:`energy.rules`: its cost formula and its
spike semantics, declared once); the counter is the pieces that apply it:

- :mod:`energy.tracker`: which module runs the operator, and the spike sources;
- :mod:`energy.marks`: which tensors are spikes (their :class:`~energy.spikes.SpikeInfo`);
- :mod:`energy.coster`: what a spike operand costs, exactly;
- :meth:`OpCounter.bill_linear`: the one linear-billing function (conv, mm, linear,
  attention, RNN, bilinear), and one memory step after every rule from the operands it declares;
- :mod:`energy.ledger`: the rows and findings.

Linear operators
----------------
Dense input: MACs as in ``FlopCounterMode`` (its FLOPs / 2), padding positions included. Spike
input: synaptic operations, exactly ``Σ_i c(n_i)·fanout_i`` where ``fanout_i`` is the number of
outputs input element ``i`` reaches and ``c`` the convention's per-element cost (``count``:
``|n|``, SpikeYOLO; ``bitplane``: ``popcount(|n|)``, plus ``P_+ + P_- - 1`` plane-combining
additions per output element, the evaluation of ``neurons.bitplane.bitplane_linear``). The
fan-out of a conv input element is ``(C_out/G)·Π_d f_d(i_d)``, so padding, stride and dilation
are exact. Matmul: a spike left operand ``Σ c(a)·N``, a spike right one ``Σ c(b)·M``; when both
are spikes the cheaper side is billed. Biases cost one addition per output element.

Other categories
----------------
``neuron``: one update per neuron element per call (operators inside a neuron are not counted
elsewhere). ``norm``, ``softmax``, ``elementwise``: per element as their rules say. ``memory``
(only with ``memory=True``): the weights read (values), the dense activations read and written
(values) and spike activations (``storage_bits`` per element).

The safety net
--------------
An operator without a rule is listed in ``unknown_ops`` (with a warning), and a result that a
rule could not keep on one grid although all its inputs were spikes is *pending*: when a linear
operator reads such a tensor, it is checked by value. On a grid of at most ``2**16`` levels it
is listed in ``value_spikes`` (with a warning) and billed as dense under
``spike_detection="provenance"`` (the default) or as spikes under ``"value"``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import nn
from torch.utils._python_dispatch import TorchDispatchMode, _disable_current_modes

from .coster import SpikeCoster, fanout_map, mixed_conv_macs
from .ledger import COUNT_COLUMNS, RECIPE_FLOAT_COLUMNS, ROOT, Ledger, Row
from .marks import Marks, observed_range
from .movement import concatenated
from .rules import (
    BUFFERS,
    CATEGORIES,
    COMPUTE_CATEGORIES,
    SPIKINGJELLY_COUNTED,
    Counts,
    LinearCall,
    Operand,
    rule_for,
)
from .semantics import MAX_LEVELS
from .sources import SpikeSource, _register_foreign
from .spikes import SpikeInfo, grid_histogram
from .tracker import ModuleTracker

__all__ = [
    "CATEGORIES",
    "COMPUTE_CATEGORIES",
    "CONVENTIONS",
    "COUNT_COLUMNS",
    "OpCounter",
    "RECIPE_FLOAT_COLUMNS",
    "ROOT",
    "SPIKE_DETECTION",
    "SPIKE_INPUT_RULES",
]

CONVENTIONS = ("bitplane", "count")
#: Rules for the model inputs: which of them are spike tensors (see ``energy.profile``).
SPIKE_INPUT_RULES = ("binary", "integer")
#: How a pending tensor that holds spike-grid values is billed (see the module docstring).
SPIKE_DETECTION = ("provenance", "value")
#: Module types whose inputs NeuroBench's ``SynapticOperations`` counts (its connection layers).
_NEUROBENCH_LAYERS = (nn.Linear, nn.Conv1d, nn.Conv2d, nn.Conv3d)


class OpCounter(TorchDispatchMode):
    """Dispatch mode that counts every aten operator of a forward pass, per module.

    Use :func:`energy.profile` rather than this class directly. Entering the counter installs
    forward hooks on ``model``'s modules; leaving removes them.

    Args:
        model: the network whose modules are tracked.
        convention: ``"bitplane"`` or ``"count"`` (see the module docstring).
        memory: also count memory traffic.
        modules: ``list(model.modules())`` where the caller has it already.
        spike_detection: ``"provenance"`` or ``"value"`` (the safety net).
        readings: also collect what the ``neurobench`` and ``spikingjelly`` readings need
            (a pass over every linear operand's values).
    """

    def __init__(self, model: nn.Module, convention: str = "bitplane", memory: bool = False,
                 modules: list[nn.Module] | None = None, spike_detection: str = "provenance",
                 readings: bool = False):  # fmt: skip
        super().__init__()
        if convention not in CONVENTIONS:
            raise ValueError(f"convention={convention!r}: expected one of {CONVENTIONS}")
        if spike_detection not in SPIKE_DETECTION:
            raise ValueError(
                f"spike_detection={spike_detection!r}: expected one of {SPIKE_DETECTION}"
            )
        _register_foreign()
        self.model = model
        self.convention = convention
        self.memory = bool(memory)
        self.readings = bool(readings)
        self.spike_detection = spike_detection
        self.ledger = Ledger()
        self.marks = Marks()
        self.coster = SpikeCoster(convention)
        self.tracker = ModuleTracker(model, self, self._record_neuron)
        self._handlers: dict[int, Callable[..., None] | None] = {}
        self._weight_storages: set[int] | None = None
        self._weights_held: list[torch.Tensor] = []
        # Linear biases: aten splits a Linear on a non-contiguous input into mm + add(bias);
        # that add is the layer's bias, billed as bias_adds on the matmul's row.
        self._linear_biases = {
            id(m.bias)
            for m in (model.modules() if modules is None else modules)
            if isinstance(m, nn.Linear) and m.bias is not None
        }
        self._last_linear: tuple[str, Row] | None = None
        self.activations = [0, 0]  # (zeros, elements) of ReLU / Sigmoid outputs (readings)

    # ------------------------------------------------------------------ results
    def rows(self) -> list[dict[str, Any]]:
        return self.ledger.rows()

    def firing(self) -> list[dict[str, Any]]:
        return self.ledger.firing()

    def unknown_ops(self) -> list[dict[str, Any]]:
        return self.ledger.unknown_ops()

    def analog_sources(self) -> list[dict[str, Any]]:
        return self.ledger.analog_sources()

    def value_spikes(self) -> list[dict[str, Any]]:
        return self.ledger.value_spikes()

    def opaque_sources(self) -> list[str]:
        """Spike sources with weighted submodules (e.g. a recurrent linear) that ran inside
        them: like every operator inside a neuron, theirs are not counted."""
        return list(self.tracker.opaque)

    def mark_inputs(self, tensors: Sequence[Any], rule: str) -> list[int]:
        """Mark the model inputs that satisfy ``rule`` as spike tensors (before the pass).

        ``"binary"``: every value is 0 or 1; ``"integer"``: every value is an integer (the
        range seen). Returns the positions of the floating-point inputs that did not qualify.
        """
        if rule not in SPIKE_INPUT_RULES:
            raise ValueError(f"spike_inputs={rule!r}: expected None or one of {SPIKE_INPUT_RULES}")
        refused = []
        for position, t in enumerate(tensors):
            if not isinstance(t, torch.Tensor) or t.is_complex():
                continue
            v = t.detach()
            if v.numel() == 0:
                continue
            lo_t, hi_t = torch.aminmax(v if v.is_floating_point() else v.double())
            lo, hi = float(lo_t), float(hi_t)
            fits = lo >= 0 and hi <= 1 if rule == "binary" else hi - lo <= MAX_LEVELS
            if not (math.isfinite(lo) and math.isfinite(hi) and fits):  # no input has these
                refused.append(position)
                continue
            lo_i, hi_i = (
                (0, 1) if rule == "binary" else (min(0, math.floor(lo)), max(1, math.ceil(hi)))
            )
            hist, _, off_grid = grid_histogram(v, 1.0, lo_i, hi_i)  # off the grid: not integers
            if int(off_grid):
                refused.append(position)
                continue
            self.marks.mark(t, SpikeInfo(None, lo_i, hi_i, f"input {position}", hist))
        return refused

    # ------------------------------------------------------------------ modules
    def __enter__(self) -> OpCounter:
        self.tracker.enter()
        if self.readings:
            self.tracker.activation = self._activation
        return super().__enter__()

    def __exit__(self, *exc: Any) -> None:
        self.tracker.exit()
        super().__exit__(*exc)

    def _activation(self, output: Any) -> None:
        """NeuroBench's activation layers (ReLU, Sigmoid): their zeros, for the reading."""
        if isinstance(output, torch.Tensor):
            with _disable_current_modes():
                self.activations[0] += int(output.numel() - torch.count_nonzero(output))
                self.activations[1] += output.numel()

    def _is_weight(self, t: torch.Tensor) -> bool:
        """Whether ``t`` is (a view of) one of the model's parameters or buffers."""
        if self._weight_storages is None:
            # The tensors are held: a buffer the model replaces during the pass (a neuron's
            # state) must not free an address that a later activation then reuses.
            self._weights_held = [*self.model.parameters(), *self.model.buffers()]
            self._weight_storages = {p.untyped_storage().data_ptr() for p in self._weights_held}
        return t.untyped_storage().data_ptr() in self._weight_storages

    def _kind(self, info: SpikeInfo | None) -> str:
        if info is None:
            return "dense"
        mixed = info.dense is not None or (info.parts is not None and info.dense_parts > 0)
        return f"{info.label}+dense" if mixed else info.label

    def _act_memory(self, row: Row, t: torch.Tensor, info: SpikeInfo | None) -> None:
        if info is None:
            row.values["act_values"] += t.numel()
        else:
            row.values["spike_bits"] += t.numel() * info.storage_bits

    def _record_neuron(self, name: str, module: nn.Module, output: torch.Tensor,
                       source: SpikeSource, inp: Any) -> None:  # fmt: skip
        """Bill the neuron update of a spike source and mark its output, if it is on its grid.

        One pass over the output (:func:`energy.spikes.grid_histogram`) gives the histogram of
        its counts ``round(output / step)`` (the firing statistics, and the costs of every
        consumer that sees the whole tensor) and the number of values off the grid: an output
        with any is analog, hence dense, whatever the module's class.
        """
        step = source.step_of(module)
        declared = source.range_of(module)
        if declared is not None:
            lo, hi = declared
        elif output.numel() and step is not None:
            lo, hi = observed_range(output, step)
        else:
            lo, hi = 0, 1
        in_info = self.marks.lookup(inp)
        row = self.ledger.row(name, type(module).__name__, "neuron", self._kind(in_info))
        row.values["neuron_updates"] += output.numel()
        if self.memory and isinstance(inp, torch.Tensor):
            self._act_memory(row, inp, in_info)
        if step is None or hi - lo > MAX_LEVELS:
            off_grid = output.numel()  # no grid, or counts beyond any neuron's: analog values
        else:
            hist, outside, off = grid_histogram(output, step, lo, hi)
            off_grid = int(off)
        if self.memory:  # the output: spikes of (hi - lo) levels, or dense values
            if off_grid:
                row.values["act_values"] += output.numel()
            else:
                row.values["spike_bits"] += output.numel() * max(1, (hi - lo).bit_length())
        if off_grid:  # analog values: a dense output (one sync per source call)
            self.ledger.off_grid(name, type(module).__name__, off_grid, output.numel())
            return
        self.marks.mark(output, SpikeInfo(None, lo, hi, name, hist, step))
        self.ledger.fired(name, type(module).__name__, lo, hi, hist, outside)

    # ------------------------------------------------------------------ dispatch
    def __torch_dispatch__(self, func: Any, types: Any, args: tuple = (), kwargs: Any = None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        if self.tracker.neuron_depth:
            return out
        # Keyed by id: OpOverload.__hash__ is slow, and overloads are process-lifetime singletons.
        key = id(func)
        try:
            handler = self._handlers[key]
        except KeyError:
            handler = self._handlers[key] = self._handler(func)
        if handler is not None:
            handler(func, args, kwargs, out)
        return out

    def _handler(self, func: Any) -> Callable[..., None] | None:
        """What to do after ``func`` ran: its rule's cost, its spike semantics, the effect of
        an in-place write; an operator without a rule is listed and its outputs pending."""
        rule = rule_for(func._overloadpacket)
        name = func._overloadpacket.__name__
        written = [
            (i, arg.name)
            for i, arg in enumerate(func._schema.arguments)
            if arg.alias_info is not None and arg.alias_info.is_write
        ]
        if rule is None:

            def unknown(func: Any, args: tuple, kwargs: dict, out: Any) -> None:
                key = (self.tracker.current, name)
                self.ledger.unknown[key] = self.ledger.unknown.get(key, 0) + 1
                self._pend(name, args, kwargs, out)
                if written:
                    self.marks.mutated(func, args, kwargs, written, "revalidate")

            return unknown
        cost = rule.cost
        in_place = bool(written) and any(n != "out" for _, n in written)
        spikes = rule.spikes if (not in_place or rule.inplace == "spikes") else None
        raw = spikes is concatenated  # a concatenation keeps its parts
        buffer = func._overloadpacket in BUFFERS
        if cost is None and spikes is None and not written and not buffer:
            return None

        def handle(func: Any, args: tuple, kwargs: dict, out: Any) -> None:
            if cost is not None:
                self._bill(cost(func, args, kwargs, out))
            if spikes is not None and self.marks.any:
                if not rule.needs_spike_input or self._any_marked(args):
                    lookup = self.marks.raw if raw else self.marks.lookup
                    marks = spikes(func, args, kwargs, out, lookup)
                    for tensor, info in marks:
                        self.marks.mark(tensor, info)
                    if not marks and rule.needs_spike_input:
                        self._pend(name, args, kwargs, out, declined=True)
            if written:
                self.marks.mutated(func, args, kwargs, written, rule.inplace)
            if buffer and self.marks.any and isinstance(out, torch.Tensor):
                self.marks.mark(out, SpikeInfo(None, 0, 0, "buffer", None, None, pending="buffer"))

        return handle

    def _any_marked(self, args: tuple) -> bool:
        for a in args:
            if isinstance(a, (list, tuple)):
                if any(t in self.marks for t in a):
                    return True
            elif a in self.marks:
                return True
        return False

    def _pend(self, op: str, args: tuple, kwargs: dict, out: Any, declined: bool = False) -> None:
        """The safety net: outputs of ``op`` whose float inputs were spikes (all of them where
        a rule ``declined``) are pending, on their common step, until a linear operator reads
        them."""
        if not self.marks.any:
            return
        flat = [a for a in (*args, *kwargs.values()) if isinstance(a, torch.Tensor)]
        flat += [t for a in args if isinstance(a, (list, tuple)) for t in a
                 if isinstance(t, torch.Tensor)]  # fmt: skip
        floats = [a for a in flat if a.is_floating_point()]
        infos = [self.marks.raw(a) for a in floats]
        spikes = [i for i in infos if i is not None]
        if not spikes or (declined and len(spikes) < len(floats)):
            return
        steps = {i.step for i in spikes}
        step = steps.pop() if len(steps) == 1 else None
        if step is None:
            return
        outs = out if isinstance(out, (tuple, list)) else (out,)
        for o in outs:
            if isinstance(o, torch.Tensor) and o.is_floating_point() and o not in self.marks:
                self.marks.mark(o, SpikeInfo(None, 0, 0, self.tracker.current, None, step,
                                             pending=op))  # fmt: skip

    def _bill(self, result: Any) -> None:
        if result is None:
            return
        if isinstance(result, list):
            for item in result:
                self._bill(item)
        elif isinstance(result, LinearCall):
            self.bill_linear(result)
        else:
            self._bill_counts(result)

    def _bill_counts(self, c: Counts) -> None:
        if c.bias_of_linear and self._bias_add(c):
            return
        info = self.marks.lookup(c.kind_of)
        row = self.ledger.row(self.tracker.current, c.op, c.category, self._kind(info))
        v = row.values
        v["macs"] += c.macs
        v["adds"] += c.adds
        v["muls"] += c.muls
        v["specials"] += c.specials
        if self.memory:
            for t in c.reads:
                self._act_memory(row, t, self.marks.lookup(t))
            v["weight_values"] += sum(w.numel() for w in c.weights if w is not None)
            v["act_values"] += c.writes

    def _bias_add(self, c: Counts) -> bool:
        """An ``add(mm_out, linear.bias)``: the bias of the matmul just run in this module."""
        bias = c.reads[1] if len(c.reads) > 1 else None
        if id(bias) not in self._linear_biases or self._last_linear is None:
            return False
        name, row = self._last_linear
        if name != self.tracker.current:
            return False
        row.values["bias_adds"] += c.writes
        if self.memory:
            row.values["weight_values"] += bias.numel()  # type: ignore[union-attr]
        return True

    # ------------------------------------------------------------------ linear operators
    def _operand_info(self, operand: Operand) -> SpikeInfo | None:
        """The spike info of a linear operand: its mark (a concatenation along a spatial dim
        made explicit), the outer product of a bilinear's inputs, or a pending tensor checked
        by value (the safety net)."""
        t, geometry = operand.tensor, operand.geometry
        if geometry is not None and geometry[0] == "outer":
            return self._outer(geometry[1], geometry[2])
        info = self.marks.raw(t)
        if info is None:
            pending = self.marks.pending(t)
            return None if pending is None else self._checked(t, pending)  # type: ignore[arg-type]
        if info.parts is not None and (geometry is None or info.part_dim != 1):
            info = info.materialized(t)  # type: ignore[arg-type]
        return info

    def _outer(self, a: torch.Tensor, b: torch.Tensor) -> SpikeInfo | None:
        """``x1 ⊗ x2`` of a bilinear's ``[B, in1]``, ``[B, in2]`` spike inputs (counts multiply)."""
        ia, ib = self.marks.lookup(a), self.marks.lookup(b)
        if ia is None or ib is None or ia.dense is not None or ib.dense is not None:
            return None
        if a.dim() != 2 or b.dim() != 2 or ia.step is None or ib.step is None:
            return None
        counts = torch.einsum("bi,bj->bij", ia.counts_of(a), ib.counts_of(b))
        ends = [p * q for p in (ia.count_min, ia.count_max) for q in (ib.count_min, ib.count_max)]
        return SpikeInfo(counts, min(ends), max(ends), ia.source, None, ia.step * ib.step)

    def _checked(self, t: torch.Tensor, pending: SpikeInfo) -> SpikeInfo | None:
        info = self.marks.validate(t, pending)
        if info is None:
            self.marks.drop(t)
            return None
        if pending.pending == "buffer":  # spike tensors copied into a buffer: spikes
            self.marks.mark(t, info)
            return info
        key = (pending.source, pending.pending)
        billed = "spikes" if self.spike_detection == "value" else "dense"
        self.ledger.suspects[key] = {
            "op": pending.pending, "module": pending.source, "reader": self.tracker.current,
            "levels": f"{info.count_min}..{info.count_max}", "billed": billed,
        }  # fmt: skip
        if self.spike_detection == "value":
            self.marks.mark(t, info)
            return info
        self.marks.drop(t)
        return None

    def bill_linear(self, call: LinearCall) -> None:
        """Bill one linear operator call: MACs of a dense one, exact synaptic operations of a
        spike operand (the cheapest where several are), bias additions, and its memory."""
        name = call.name or self.tracker.current
        infos = [self._operand_info(o) for o in call.operands]
        label = " x ".join(self._kind(i) for i in infos[: call.labelled])
        row = self.ledger.row(name, call.op, "linear", label)
        self._last_linear = (name, row)
        v = row.values
        spikes = [(o, i) for o, i in zip(call.operands, infos, strict=True) if i is not None]
        if not spikes:
            v["macs"] += call.macs + call.recurrent_macs
            self._encoding(row, call.macs + call.recurrent_macs)
        else:
            self._encoding(row, call.recurrent_macs)
            v["macs"] += call.recurrent_macs
            options = [(*self._synops(o, i, call), o, i) for o, i in spikes]
            if len(options) > 1:  # several spike operands: the cheaper one is streamed
                options = [min(options, key=lambda opt: opt[0] + opt[1])]
            synops, shifts, operand, info = options[0]
            row.add("synops", synops)
            row.add("shift_adds", shifts)
            dense_macs = self._dense_part(operand, info, call)
            row.add("macs", dense_macs)
            row.add("spike_macs", call.macs - dense_macs)
            t = operand.tensor if operand.tensor is not None else info.counts
            if t is not None and t.numel():
                total = self.coster.abs_total(t, info)
                scale = call.macs / t.numel()
                row.add("rate_acs", total * scale if isinstance(total, int) else
                        total.double() * scale)  # fmt: skip
        v["bias_adds"] += call.bias_adds
        if self.readings:
            self._readings(row, call, infos)
        if self.memory:
            for o, info in zip(call.operands, infos, strict=True):
                if o.tensor is None:
                    continue
                if self._is_weight(o.tensor):
                    v["weight_values"] += o.tensor.numel()
                else:
                    self._act_memory(row, o.tensor, info)
            v["weight_values"] += sum(w.numel() for w in call.weights) + call.bias_values
            writes = call.outputs if call.writes is None else call.writes
            v["act_values"] += writes + call.hidden_values

    def _synops(self, o: Operand, info: SpikeInfo, call: LinearCall) -> tuple[Any, Any]:
        """(synaptic operations, shift-adds) of spike operand ``o``."""
        t = o.tensor if o.tensor is not None else info.counts
        if o.geometry is not None and o.geometry[0] != "outer":
            fan = fanout_map(*o.geometry, t.device)  # type: ignore[union-attr]
            if info.parts is not None:  # a concatenation along channels, part by part
                synops = sum(self.coster.conv_synops(p, i.materialized(p), fan)
                             for p, i in info.parts if i is not None)  # fmt: skip
            else:
                synops = self.coster.conv_synops(t, info, fan)  # type: ignore[arg-type]
            synops = synops * o.fan
        else:
            synops = self.coster.total(t, info) * o.fan  # type: ignore[arg-type]
        return synops, self.coster.shift_adds(t, info, call.outputs)  # type: ignore[arg-type]

    def _dense_part(self, o: Operand, info: SpikeInfo, call: LinearCall) -> Any:
        """MACs of the dense elements of a mixed or concatenated spike operand."""
        t = o.tensor
        if info.parts is not None:
            if o.geometry is not None:  # whole dense channels: padding taps included
                channels = sum(p.shape[1] for p, i in info.parts if i is None)
                return call.macs // t.shape[1] * channels  # type: ignore[union-attr]
            return info.dense_parts * o.fan
        if info.dense is None:
            return 0
        if o.geometry is not None and o.geometry[0] != "outer":
            fan = fanout_map(*o.geometry, t.device)  # type: ignore[union-attr]
            return mixed_conv_macs(t, info.dense, fan, call.macs, o.fan)  # type: ignore[arg-type]
        return info.dense.sum(dtype=torch.float64).round().to(torch.int64) * o.fan

    def _encoding(self, row: Row, dense_macs: int) -> None:
        """The first linear operator of the pass is the readings' encoding layer: every call
        of that module's operator (each time step of a multi-step pass) bills its dense MACs."""
        if self.ledger.encoding is None:
            self.ledger.encoding = row
        if row is self.ledger.encoding:
            row.values["encoding_macs"] += dense_macs

    # ------------------------------------------------------------------ readings
    def _readings(self, row: Row, call: LinearCall, infos: list[SpikeInfo | None]) -> None:
        """What NeuroBench's ``SynapticOperations`` and SpikingJelly's ``MACCounter`` /
        ``SynOpCounter`` would count for this call, by value (README, "Readings")."""
        with _disable_current_modes():
            data = [o for o in call.operands if o.tensor is not None
                    and not self._is_weight(o.tensor)]  # fmt: skip
            module = self.tracker.module_type(self.tracker.current)
            if module is not None and issubclass(module, _NEUROBENCH_LAYERS) and data:
                x = data[0]
                ops = self._nonzero_fanout(x)
                t = x.tensor
                ternary = bool(((t == 0) | (t == 1) | (t == -1)).all())  # type: ignore[operator]
                row.add("nb_acs" if ternary else "nb_macs", ops)
            if call.op in SPIKINGJELLY_COUNTED:
                binary = [o for o in call.operands if o.tensor is not None and _binary(o.tensor)]
                weight_binary = any(_binary(w) for w in call.weights)
                if binary and not weight_binary:
                    row.add("sj_acs", min(self._nonzero_fanout(o) for o in binary))
                elif not binary and not weight_binary:
                    row.add("sj_macs", call.macs)

    def _nonzero_fanout(self, o: Operand) -> Any:
        """``Σ_{i: x_i ≠ 0} fanout_i`` of an operand (all weights nonzero)."""
        t = o.tensor
        nonzero = (t != 0).to(torch.float64)  # type: ignore[union-attr]
        if o.geometry is not None:
            fan = fanout_map(*o.geometry, t.device)  # type: ignore[union-attr]
            return ((nonzero.sum(dim=(0, 1)) * fan.map).sum() * o.fan).round().to(torch.int64)
        return nonzero.sum().round().to(torch.int64) * o.fan


def _binary(t: torch.Tensor) -> bool:
    """SpikingJelly's spike test: a bool tensor, or all values 0 or 1."""
    return t.dtype == torch.bool or bool((t.eq(0) | t.eq(1)).all())
