"""Neurons of snnTorch, sinabs and norse are spike sources (the real packages, dev extras)."""

from __future__ import annotations

import copy
import warnings

import pytest
import torch
from torch import nn

import energy


class Net(nn.Module):
    """``fc2(spikes(fc1(x)))`` around a neuron that returns spikes or ``(spikes, state...)``."""

    def __init__(self, neuron: nn.Module, width: int = 8):
        super().__init__()
        self.fc1 = nn.Linear(6, width)
        self.neuron = neuron
        self.fc2 = nn.Linear(width, 3)

    def spikes(self, x: torch.Tensor) -> torch.Tensor:
        out = self.neuron(self.fc1(x))
        return out[0] if isinstance(out, tuple) else out

    def forward(self, x):
        return self.fc2(self.spikes(x))


def profile_and_reference(net: Net, x: torch.Tensor, step: float = 1.0):
    """The profile, and the synops fc2 must get: Σ counts × out_features, counts from a copy."""
    reference = copy.deepcopy(net).eval()
    with torch.no_grad():
        counts = reference.spikes(x) / step
    with warnings.catch_warnings():
        warnings.simplefilter("error", energy.EnergyWarning)
        report = energy.profile(net, x, convention="count")
    fc2 = report.layers.set_index("name").loc["fc2"]
    return report, fc2, int(counts.abs().sum()) * 3, counts


@pytest.mark.parametrize(
    "make, step",
    [
        (lambda snn: snn.Leaky(beta=0.9), 1.0),
        (lambda snn: snn.Leaky(beta=0.9, init_hidden=True), 1.0),
        (lambda snn: snn.Leaky(beta=0.9, graded_spikes_factor=0.5), 0.5),
        (lambda snn: snn.Synaptic(alpha=0.8, beta=0.9), 1.0),
        (lambda snn: snn.Lapicque(beta=0.9), 1.0),
    ],
    ids=["Leaky", "Leaky-init_hidden", "Leaky-graded", "Synaptic", "Lapicque"],
)
def test_snntorch_neurons_are_spike_sources(make, step):
    snn = pytest.importorskip("snntorch")
    torch.manual_seed(0)
    report, fc2, expected, counts = profile_and_reference(
        Net(make(snn)), torch.rand(4, 6) * 30, step
    )
    assert counts.sum() > 0
    assert (fc2["macs"], fc2["synops"]) == (0, expected)
    assert fc2["input_kind"] == "spike[0..1] x dense"
    assert report.firing.iloc[0]["fired_fraction"] == pytest.approx(
        float((counts > 0).float().mean())
    )


@pytest.mark.parametrize("kind", ["IAF", "IAF-MaxSpike", "LIF"])
def test_sinabs_layers_bill_their_integer_spike_counts(kind):
    layers = pytest.importorskip("sinabs.layers")
    from sinabs.activation import MaxSpike

    neuron = {
        "IAF": lambda: layers.IAF(),
        "IAF-MaxSpike": lambda: layers.IAF(spike_fn=MaxSpike(2)),
        "LIF": lambda: layers.LIF(tau_mem=10.0, norm_input=False),
    }[kind]()
    torch.manual_seed(0)
    report, fc2, expected, counts = profile_and_reference(Net(neuron), torch.rand(2, 5, 6) * 6)
    assert counts.max() > 1  # multi-level counts
    assert (fc2["macs"], fc2["synops"]) == (0, expected)
    f = report.firing.iloc[0]
    assert f["count_max"] == (2 if kind == "IAF-MaxSpike" else f["count_max"])


def test_sinabs_squeeze_layer_into_a_conv():
    layers = pytest.importorskip("sinabs.layers")
    torch.manual_seed(0)
    conv = nn.Conv2d(4, 3, 1, bias=False)
    model = nn.Sequential(nn.Conv2d(2, 4, 3, padding=1), layers.IAFSqueeze(batch_size=2), conv)
    x = torch.rand(6, 2, 5, 5) * 4
    reference = copy.deepcopy(model).eval()
    with torch.no_grad():
        counts = reference[1](reference[0](x))
    r = energy.profile(model, x, convention="count").layers.set_index("name").loc["2"]
    assert (r["macs"], r["synops"]) == (0, int(counts.sum()) * 3)


def test_sinabs_exp_leak_emits_its_membrane_so_it_is_dense():
    layers = pytest.importorskip("sinabs.layers")
    with pytest.warns(energy.EnergyWarning, match="not integer multiples"):
        r = energy.profile(Net(layers.ExpLeak(tau_mem=10.0)), torch.rand(2, 5, 6))
    fc2 = r.layers.set_index("name").loc["fc2"]
    assert (fc2["macs"], fc2["synops"]) == (2 * 5 * 8 * 3, 0)


@pytest.mark.parametrize("cell", ["LIFCell", "LIFBoxCell", "IAFCell"])
def test_norse_cells_are_spike_sources(cell):
    norse = pytest.importorskip("norse.torch")
    torch.manual_seed(0)
    net = Net(getattr(norse, cell)())
    _, fc2, expected, counts = profile_and_reference(net, torch.rand(4, 6) * 300)
    assert counts.sum() > 0
    assert (fc2["macs"], fc2["synops"]) == (0, expected)


def test_norse_sequence_module_over_time_steps():
    norse = pytest.importorskip("norse.torch")
    torch.manual_seed(0)
    net = Net(norse.IAF())
    x = torch.rand(5, 2, 6) * 300  # [T, B, features]
    report, fc2, expected, _ = profile_and_reference(net, x)
    assert (fc2["macs"], fc2["synops"]) == (0, expected)
    assert report.layers.set_index("name").loc["neuron", "neuron_updates"] == 5 * 2 * 8


def test_norse_leaky_integrator_is_dense():
    norse = pytest.importorskip("norse.torch")
    with pytest.warns(energy.EnergyWarning, match="not integer multiples"):
        r = energy.profile(Net(norse.LICell()), torch.rand(4, 6))
    fc2 = r.layers.set_index("name").loc["fc2"]
    assert (fc2["macs"], fc2["synops"]) == (4 * 8 * 3, 0)
