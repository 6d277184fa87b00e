"""Export to NIR, the exchange format between SNN libraries and neuromorphic hardware.

NIR (``nir`` 1.0) has nodes for convolutions, affine maps, pooling, flattening, scaling,
Heaviside thresholds and the usual spiking neurons (IF, LIF, CubaLIF), and no node for a
multi-level neuron, a LayerNorm, a softmax, a GELU / SiLU or a product of two activations.

* **What exports**, exactly: ``nn.Conv2d`` (``nir.Conv2d``), ``nn.Linear`` (``nir.Affine`` /
  ``nir.Linear``), ``nn.Flatten``, ``nn.AvgPool2d``, and :class:`neurons.MSFNode` at one time
  step, as the sum of ``D`` Heaviside thresholds it is: its count ``clip(floor(x / step + 1/2),
  0, D)`` equals ``sum_k H(x - (k - 1/2) step)`` for ``k = 1..D``, so the neuron becomes a
  set of ``D`` ``nir.Threshold`` nodes on its input, summed into a ``nir.Scale(step)``
  (its output ``step * count``). NIR's Heaviside is 1 where ``x > theta``, the MSF fires where
  ``x >= theta``: they differ only on inputs exactly at a threshold.
* **What is refused**, with the module and the reason (:func:`nir_support`): the signed MSF
  (its negative bank needs a negation NIR can only write as a scale, left out), the spiking
  GELU / SiLU (a table lookup), LayerNorm and BatchNorm (per-channel statistics, no node),
  attention and every other module NIR has no node for. :func:`export_nir` exports a network
  only when every leaf module is representable, and otherwise names what is not.

On the E-S2Feat SNN, :func:`nir_support` counts what would export and what not
(``benchmarks/README.md``, "NIR"); the whole network cannot be exported, because its backbone
is LayerNorm and attention throughout. ``nir`` and ``nirtorch`` are optional (the dev extra
pulls them through SNN libraries; ``pip install nir nirtorch``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch import nn

from neurons import MSFNode, SignedMSFNode, SpikingGELU, SpikingSiLU

__all__ = ["export_nir", "nir_support"]

REFUSED_REASONS: dict[type, str] = {
    SignedMSFNode: "signed multi-level neuron: NIR has no multi-level or signed spiking node",
    SpikingGELU: "spiking GELU: a table lookup of GELU, no NIR node",
    SpikingSiLU: "spiking SiLU: a table lookup of SiLU, no NIR node",
    nn.LayerNorm: "LayerNorm: per-token statistics, no NIR node",
    nn.BatchNorm2d: "BatchNorm: per-channel affine on feature maps, no NIR node",
    nn.GELU: "GELU: no NIR node",
    nn.SiLU: "SiLU: no NIR node",
    nn.ReLU: "ReLU: no NIR node (a spiking conversion replaces it)",
    nn.Sigmoid: "sigmoid: no NIR node",
}
EXPORTED: dict[type, str] = {
    nn.Conv2d: "Conv2d",
    nn.Linear: "Affine / Linear",
    nn.Flatten: "Flatten",
    nn.AvgPool2d: "AvgPool2d",
    nn.Identity: "(bypassed)",
    MSFNode: "Threshold x D + Scale",
}


NEURONS = (MSFNode, SignedMSFNode, SpikingGELU, SpikingSiLU)


def _leaves(model: nn.Module) -> list[tuple[str, nn.Module]]:
    """Modules without children, and the neurons (whose children are their internals)."""
    out: list[tuple[str, nn.Module]] = []
    inside: list[str] = []
    for name, module in model.named_modules():
        if any(name.startswith(f"{n}.") for n in inside):
            continue
        if isinstance(module, NEURONS):
            out.append((name, module))
            inside.append(name)
        elif not list(module.children()):
            out.append((name, module))
    return out


def nir_support(model: nn.Module) -> pd.DataFrame:
    """One row per leaf module: ``name``, ``type``, ``nir`` (the node it exports to, None when
    refused) and ``reason`` (why it is refused)."""
    rows = []
    for name, module in _leaves(model):
        kind = type(module)
        node = next((v for k, v in EXPORTED.items() if kind is k), None)
        if isinstance(module, nn.Identity):  # e.g. the "all" conversion's site markers
            node = EXPORTED[nn.Identity]
        if isinstance(module, MSFNode) and getattr(module, "step_mode", "s") != "s":
            node = None
        reason = None
        if node is None:
            reason = REFUSED_REASONS.get(kind)
            if reason is None and isinstance(module, MSFNode):
                reason = "multi-step MSF: its membrane dynamics have no NIR equivalent here"
            reason = reason or f"{kind.__name__}: no NIR node"
        rows.append(
            {"name": name or "(root)", "type": kind.__name__, "nir": node, "reason": reason}
        )
    return pd.DataFrame(rows, columns=["name", "type", "nir", "reason"])


def _expand_msf(graph: Any, placeholders: dict[str, tuple[int, float, tuple[int, ...]]]) -> None:
    """Replace each MSF placeholder (a ``nir.Scale(step)``) by ``D`` thresholds feeding it: the
    placeholder's inputs go to every threshold, the thresholds sum into the scale. (NIR 1.0
    cannot infer the types of nested graphs, so the neuron is spliced in, not nested.)"""
    import nir

    for name, (D, step, shape) in placeholders.items():
        sources = [a for a, b in graph.edges if b == name]
        graph.edges = [(a, b) for a, b in graph.edges if b != name]
        for k in range(1, D + 1):
            node = f"{name}_threshold_{k}"
            graph.nodes[node] = nir.Threshold(
                threshold=np.full(shape, (k - 0.5) * step, dtype=np.float32)
            )
            graph.edges += [(a, node) for a in sources] + [(node, name)]


def _module_map(
    shapes: dict[int, tuple[int, ...]], made: dict[int, tuple[int, float, tuple[int, ...]]]
) -> dict[type, Callable[[nn.Module], Any]]:
    import nir

    def conv(m: nn.Conv2d) -> Any:
        if m.padding_mode != "zeros":
            raise ValueError(f"Conv2d with padding_mode={m.padding_mode!r}: NIR pads with zeros")
        bias = m.bias.detach().numpy() if m.bias is not None else np.zeros(m.out_channels)
        return nir.Conv2d(
            input_shape=tuple(shapes[id(m)][-2:]), weight=m.weight.detach().numpy(),
            stride=m.stride, padding=m.padding, dilation=m.dilation, groups=m.groups, bias=bias,
        )  # fmt: skip

    def linear(m: nn.Linear) -> Any:
        if m.bias is None:
            return nir.Linear(weight=m.weight.detach().numpy())
        return nir.Affine(weight=m.weight.detach().numpy(), bias=m.bias.detach().numpy())

    def flatten(m: nn.Flatten) -> Any:
        shape = shapes[id(m)]
        if m.start_dim == 0 or m.end_dim == 0:
            raise ValueError("Flatten over the batch dimension: NIR shapes leave the batch out")

        def drop_batch(d: int) -> int:  # NIR's dims count without the batch
            return d if d < 0 else d - 1

        return nir.Flatten(
            input_type={"input": np.array(shape[1:])},
            start_dim=drop_batch(m.start_dim),
            end_dim=drop_batch(m.end_dim),
        )

    def avgpool(m: nn.AvgPool2d) -> Any:
        def pair(v: Any) -> np.ndarray:
            return np.array(v if isinstance(v, (tuple, list)) else (v, v))

        if m.ceil_mode or not m.count_include_pad or m.divisor_override is not None:
            raise ValueError(
                "AvgPool2d with ceil_mode, count_include_pad=False or divisor_override: not NIR's"
            )
        return nir.AvgPool2d(kernel_size=pair(m.kernel_size), stride=pair(m.stride or
                             m.kernel_size), padding=pair(m.padding))  # fmt: skip

    def msf(m: MSFNode) -> Any:  # a placeholder, expanded by _expand_msf
        shape = tuple(shapes[id(m)][1:])
        node = nir.Scale(scale=np.full(shape, float(m.step), dtype=np.float32))
        made[id(node)] = (int(m.D), float(m.step), shape)
        return node

    return {nn.Conv2d: conv, nn.Linear: linear, nn.Flatten: flatten, nn.AvgPool2d: avgpool,
            MSFNode: msf}  # fmt: skip


def export_nir(model: nn.Module, x: torch.Tensor) -> Any:
    """``model`` as a ``nir.NIRGraph`` (through ``nirtorch.torch_to_nir``), its shapes taken from
    one forward on the example input ``x`` (batch first; NIR shapes leave the batch out).

    Raises:
        ValueError: a leaf module NIR cannot represent (the message names them, as
            :func:`nir_support` does), or an uncalibrated MSF neuron.
        ImportError: ``nir`` / ``nirtorch`` are not installed.
    """
    support = nir_support(model)
    refused = support[support["nir"].isna()]
    if len(refused):
        listed = "; ".join(f"{r.name} ({r.reason})" for r in refused.head(4).itertuples())
        more = f" and {len(refused) - 4} more" if len(refused) > 4 else ""
        raise ValueError(
            f"NIR cannot represent {len(refused)} of {len(support)} modules: {listed}{more} "
            "(neurofeat.models.nir_export.nir_support lists them all)"
        )
    try:
        import nirtorch
    except ImportError as err:
        raise ImportError("export_nir needs nir and nirtorch: pip install nir nirtorch") from err
    for name, module in _leaves(model):
        if isinstance(module, MSFNode) and module.x_max is None:
            raise ValueError(f"{name}: an uncalibrated MSF neuron has no thresholds to export")
    shapes: dict[int, tuple[int, ...]] = {}

    def record(module: nn.Module, args: tuple) -> None:
        shapes[id(module)] = tuple(args[0].shape)

    hooks = [m.register_forward_pre_hook(record) for _, m in _leaves(model)]
    try:
        with torch.no_grad():
            model(x)
    finally:
        for h in hooks:
            h.remove()
    made: dict[int, tuple[int, float, tuple[int, ...]]] = {}
    graph = nirtorch.torch_to_nir(model, _module_map(shapes, made), default_dict=None)
    _expand_msf(graph, {n: made[id(node)] for n, node in graph.nodes.items() if id(node) in made})
    return graph
