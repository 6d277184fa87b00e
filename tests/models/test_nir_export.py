"""NIR export (issue 27): what NIR can represent exports exactly, the multi-level MSF neuron as
its D thresholds, and what it cannot is named; checked by reading the file back and running it
through nirtorch's own interpreter."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

import neurons
from neurofeat.models.nir_export import export_nir, nir_support

nir = pytest.importorskip("nir", reason="nir is installed with the dev extra's SNN libraries")
nirtorch = pytest.importorskip("nirtorch")


class Heaviside(nn.Module):
    def __init__(self, threshold: np.ndarray) -> None:
        super().__init__()
        self.threshold = torch.from_numpy(threshold)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x > self.threshold).float()


class Scale(nn.Module):  # NIR sums a node's inputs; nirtorch passes them one by one
    def __init__(self, scale: np.ndarray) -> None:
        super().__init__()
        self.scale = torch.from_numpy(scale)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return sum(inputs) * self.scale


def _affine(node) -> nn.Linear:  # nirtorch 2.0.2's default map leaves the bias random
    out = nn.Linear(node.weight.shape[1], node.weight.shape[0])
    out.weight.data, out.bias.data = torch.from_numpy(node.weight), torch.from_numpy(node.bias)
    return out


READ_BACK = {
    nir.Threshold: lambda n: Heaviside(n.threshold),
    nir.Scale: lambda n: Scale(n.scale),
    nir.Affine: _affine,
    nir.AvgPool2d: lambda n: nn.AvgPool2d(tuple(map(int, n.kernel_size)),
                                          tuple(map(int, n.stride)), tuple(map(int, n.padding))),
    nir.Flatten: lambda n: nn.Flatten(n.start_dim + 1, n.end_dim),
}  # fmt: skip


def _calibrated(*layers: nn.Module) -> tuple[nn.Module, torch.Tensor]:
    torch.manual_seed(0)
    net = nn.Sequential(*layers).eval()
    x = torch.rand(16, 2, 8, 8)
    neurons.calibrate(net, [x])
    return net, x


def test_a_conv_msf_net_exports_and_runs_back_in_nirtorch_exactly(tmp_path):
    net, x = _calibrated(
        nn.Conv2d(2, 4, 3, padding=1), neurons.MSFNode(D=4), nn.AvgPool2d(2), nn.Flatten(),
        nn.Linear(64, 3),
    )  # fmt: skip
    graph = export_nir(net, x[:1])
    kinds = [type(n).__name__ for n in graph.nodes.values()]
    assert kinds.count("Threshold") == 4 and kinds.count("Scale") == 1  # the neuron's D levels
    nir.write(tmp_path / "net.nir", graph)
    back = nirtorch.nir_to_torch(nir.read(tmp_path / "net.nir"), READ_BACK)
    out = back(x)
    out = out[0] if isinstance(out, tuple) else out
    with torch.no_grad():
        assert torch.equal(out, net(x))  # counts, steps and weights: bit for bit


def _run_nir(graph, x: torch.Tensor) -> torch.Tensor:
    """NIR's semantics, node by node in topological order, a node's inputs summed (nirtorch
    2.0.2's interpreter raises a RecursionError on two fan-in nodes in a row)."""
    modules = {
        n: READ_BACK.get(type(node), lambda n: None)(node) for n, node in graph.nodes.items()
    }
    for n, node in graph.nodes.items():
        if isinstance(node, nir.Conv2d):
            conv = nn.Conv2d(node.weight.shape[1], node.weight.shape[0], node.weight.shape[2:],
                             node.stride, node.padding, node.dilation, node.groups)  # fmt: skip
            conv.weight.data, conv.bias.data = map(torch.from_numpy, (node.weight, node.bias))
            modules[n] = conv
    values: dict[str, torch.Tensor] = {}
    pending = list(graph.nodes)
    while pending:
        for n in list(pending):
            sources = [a for a, b in graph.edges if b == n]
            if all(a in values for a in sources):
                if isinstance(graph.nodes[n], nir.Input):
                    values[n] = x
                else:
                    total = sum(values[a] for a in sources)
                    values[n] = total if modules[n] is None else modules[n](total)
                pending.remove(n)
    return values["output"]


def test_two_msf_neurons_export_as_their_thresholds_exactly(tmp_path):
    net, x = _calibrated(
        nn.Conv2d(2, 4, 3, padding=1), neurons.MSFNode(D=4), nn.Conv2d(4, 4, 3, padding=1),
        neurons.MSFNode(D=8), nn.AvgPool2d(2), nn.Flatten(), nn.Linear(64, 3),
    )  # fmt: skip
    graph = export_nir(net, x[:1])
    kinds = [type(n).__name__ for n in graph.nodes.values()]
    assert kinds.count("Threshold") == 4 + 8 and kinds.count("Scale") == 2
    nir.write(tmp_path / "net.nir", graph)
    with torch.no_grad():
        assert torch.equal(_run_nir(nir.read(tmp_path / "net.nir"), x), net(x))


def test_what_nir_cannot_represent_is_named_not_exported():
    net = nn.Sequential(nn.Conv2d(2, 4, 1), neurons.SpikingGELU(), nn.LayerNorm([4, 4, 4]))
    support = nir_support(net)
    assert list(support["nir"].isna()) == [False, True, True]
    with pytest.raises(ValueError, match=r"NIR cannot represent 2 of 3 modules: 1 \(spiking GELU"):
        export_nir(net, torch.rand(1, 2, 4, 4))
    msf = neurons.MSFNode(D=4)
    with pytest.raises(ValueError, match="uncalibrated MSF neuron"):
        export_nir(nn.Sequential(nn.Conv2d(2, 4, 1), msf), torch.rand(1, 2, 4, 4))


def test_the_es2feat_snn_support_table_counts_every_leaf():
    from neurofeat.input import load_sample
    from neurofeat.models import load_model

    snn = load_model("snn", recording=load_sample(), resolution=(80, 120), calibration_samples=1)
    support = nir_support(snn.model)
    exported = support[support["nir"].notna()]
    assert len(exported) > 0 and len(exported) < len(support)
    refused = set(support.loc[support["nir"].isna(), "type"])
    assert {"LayerNorm", "SpikingGELU", "SpikingSiLU"} <= refused
    with pytest.raises(ValueError, match="NIR cannot represent"):
        export_nir(snn.model, torch.zeros(1, 10, 80, 120))
