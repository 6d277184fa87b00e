"""ONNX export of the feature networks (``neurofeat export``), run by onnxruntime.

:func:`export_onnx` traces a network with ``torch.export`` at one input size and writes an ONNX
file (opset 26) whose outputs are the network's :class:`FeatureOutputs` fields by name. The
spiking neurons export exactly, as their torch path (no numba kernel in a graph):

* MSF and signed MSF: ``clamp(floor(x / step + 1/2), 0, D) * step`` (Eq. 1-2), the same float
  operations in the same order, so onnxruntime gives the same outputs bit for bit.
* spiking GELU / SiLU: the cell-table lookup of :mod:`neurons.signed` in one pass (``Cast`` to a
  16-bit float, ``BitCast`` of the float bits, two ``Gather``), exact at every float32 input,
  which is why the opset is 26, the first with ``BitCast``.

onnxruntime is an optional extra (``pip install neurofeat[onnx]``), as is the exporter's
``onnxscript``.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import torch
from torch import nn

__all__ = [
    "DRIFT_TOLERANCE",
    "ONNX_OPSET",
    "drift",
    "export_onnx",
    "missing_packages",
    "onnx_session",
    "run_onnx",
]

#: The first opset with ``BitCast``, which the exact spiking GELU / SiLU lookup needs.
ONNX_OPSET = 26


class _Outputs(nn.Module):
    """The network with its outputs as a tuple (what a traced graph can return), followed by
    the outputs of the neurons in ``probes`` (module names) when given."""

    def __init__(self, model: nn.Module, names: list[str], probes: list[str]) -> None:
        super().__init__()
        self.model = model
        self.names = names
        self.probes = probes

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        seen: dict[str, torch.Tensor] = {}
        modules = dict(self.model.named_modules())
        hooks = [
            modules[name].register_forward_hook(
                lambda _m, _i, out, name=name: seen.__setitem__(name, out)
            )
            for name in self.probes
        ]
        try:
            out = self.model(x)
        finally:
            for hook in hooks:
                hook.remove()
        return tuple(out[name] for name in self.names) + tuple(seen[n] for n in self.probes)


def _bitcast(x, dtype):
    """``aten.view.dtype`` (a reinterpretation of the bits) as ONNX ``BitCast``, which torch's
    exporter does not translate (its function library stops at opset 23)."""
    import onnxscript

    return onnxscript.values.Opset("", ONNX_OPSET).BitCast(x, to=int(dtype))


def missing_packages(*modules: str) -> list[str]:
    """Those of the onnx extra's ``modules`` (default: all of them) that are not installed."""
    import importlib.util

    wanted = modules or ("onnxscript", "onnxruntime")
    return [m for m in wanted if importlib.util.find_spec(m) is None]


def _need(module: str, what: str) -> None:
    if missing_packages(module):
        raise RuntimeError(f"{what} needs the package {module!r}: pip install 'neurofeat[onnx]'")


def export_onnx(
    model: nn.Module,
    example: torch.Tensor,
    path: str | os.PathLike[str],
    *,
    neuron_outputs: bool = False,
) -> list[str]:
    """Write ``model`` at the input size of ``example`` (``[B, 10, H, W]``) to the ONNX file
    ``path`` (atomically) and return the output names in order.

    ``neuron_outputs``: also output every spiking neuron's output, named ``spikes:<module
    name>`` (``step * counts``), to compare spike counts with PyTorch's.

    Raises:
        RuntimeError: onnxscript (the exporter) is not installed.
        torch.onnx.errors.OnnxExporterError: the model does not trace (from torch).
    """
    _need("onnxscript", "ONNX export")
    import neurons
    from neurofeat.atomic import atomic_write_bytes

    model.eval()
    for node in model.modules():
        if hasattr(node, "prepare_tables"):
            node.prepare_tables(example.dtype, example.device)
    with torch.no_grad(), warnings.catch_warnings():
        # SpikingJelly keeps the membrane state as a plain attribute, which torch.export warns
        # about; the neurons are reset after the trace.
        warnings.filterwarnings("ignore", message="The tensor attributes .* during export")
        names = list(model(example).keys())
        probes = [
            name
            for name, m in model.named_modules()
            if neuron_outputs and isinstance(m, neurons.MultiLevelNode)
        ]
        wrapped = _Outputs(model, list(names), probes).eval()
        names += [f"spikes:{p}" for p in probes]
        program = torch.onnx.export(
            wrapped,
            (example,),
            dynamo=True,
            opset_version=18,  # raised to ONNX_OPSET below
            input_names=["mcts"],
            output_names=names,
            custom_translation_table={torch.ops.aten.view.dtype: _bitcast},
            verbose=False,
        )
    # The exporter writes opset 18 (its version converter has no adapter for BitCast); every
    # operator it emits keeps its meaning at 26, which onnxruntime checks when it loads the
    # file, and the parity tests check the outputs.
    program.model.opset_imports[""] = ONNX_OPSET
    for node in model.modules():  # the trace left the neurons' kept outputs as fake tensors
        if isinstance(node, neurons.MultiLevelNode):
            node.reset()
    atomic_write_bytes(Path(path), program.model_proto.SerializeToString())
    return names


def onnx_session(path: str | os.PathLike[str], threads: int | None = None):
    """An onnxruntime CPU session of the ONNX file ``path`` (``threads``: intra-op threads)."""
    _need("onnxruntime", "ONNX inference")
    import onnxruntime as ort

    options = ort.SessionOptions()
    if threads is not None:
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def run_onnx(session, x: torch.Tensor) -> dict[str, torch.Tensor]:
    """The outputs of ``session`` on ``x``, by name, as tensors."""
    names = [o.name for o in session.get_outputs()]
    values = session.run(names, {session.get_inputs()[0].name: x.detach().cpu().numpy()})
    return {n: torch.from_numpy(v) for n, v in zip(names, values, strict=True)}


#: What ``neurofeat export`` accepts between onnxruntime and PyTorch, per output. A network
#: without spiking neurons runs the same float operations, so it agrees to float rounding:
#: ``max_abs`` (largest elementwise difference) at most 1e-4 (measured: 2.4e-5 on the shipped
#: ANN at 160x240). A spiking network does not: onnxruntime's convolutions sum in another
#: order, the last bits of a neuron's input differ, and where that input lies on a count
#: boundary the count flips by one, which every later layer carries on (on the shipped SNN
#: 0.8-1.3 % of the counts under 1e-6 weight noise). Its elementwise difference is then as
#: large as one step of a neuron (0.2-0.6 on ``desc_raw``), so its tolerance is on the whole
#: output: ``rel_l1 = sum|onnx - torch| / sum|torch|`` at most 0.05 (measured 0.002-0.014 on the
#: shipped SNN at 160x240 and 480x640, ``benchmarks/README.md``).
DRIFT_TOLERANCE = {"dense": ("max_abs", 1e-4), "spiking": ("rel_l1", 0.05)}


def drift(
    want: dict[str, torch.Tensor], got: dict[str, torch.Tensor], spiking: bool
) -> dict[str, dict[str, float]]:
    """Per output: ``max_abs``, ``rel_l1``, the measure :data:`DRIFT_TOLERANCE` judges by, its
    ``limit`` and whether it is ``within`` it."""
    measure, limit = DRIFT_TOLERANCE["spiking" if spiking else "dense"]
    result = {}
    for name, ref in want.items():
        d = (ref.double() - got[name].double()).abs()
        scale = ref.double().abs().sum().item()
        row = {
            "max_abs": d.max().item() if d.numel() else 0.0,
            "rel_l1": d.sum().item() / scale if scale else float(d.sum().item() > 0),
        }
        result[name] = {**row, "measure": measure, "limit": limit, "within": row[measure] <= limit}
    return result
