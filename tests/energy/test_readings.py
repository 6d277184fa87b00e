"""The ``neurobench`` and ``spikingjelly`` readings (issue 23) against the tools themselves:
NeuroBench 2.3's ``SynapticOperations`` / ``ActivationSparsity`` on an snnTorch network run as
its examples run one, and SpikingJelly 2.0's ``MACCounter`` / ``SynOpCounter``."""

from __future__ import annotations

import pytest
import torch
from spikingjelly.activation_based import functional, layer, neuron
from spikingjelly.activation_based.op_counter import DispatchCounterMode, MACCounter, SynOpCounter
from torch import nn

import energy

from .test_counting import integer_source, linear_rows

snn = pytest.importorskip("snntorch", reason="snntorch is a dev extra")
neurobench = pytest.importorskip("neurobench", reason="neurobench is a dev extra (.[dev])")


def snntorch_net() -> nn.Module:
    """A convolutional snnTorch net of the kind NeuroBench's examples wrap (init_hidden
    neurons, the last one returning spikes and membrane)."""
    torch.manual_seed(0)
    return nn.Sequential(
        nn.Conv2d(2, 4, 3, padding=1), snn.Leaky(beta=0.9, init_hidden=True),
        nn.MaxPool2d(2), nn.Flatten(), nn.Linear(4 * 4 * 4, 10),
        snn.Leaky(beta=0.9, init_hidden=True), nn.Linear(10, 3),
        snn.Leaky(beta=0.9, init_hidden=True, output=True),
    )  # fmt: skip


class TimeSteps(nn.Module):
    """What NeuroBench's ``SNNTorchModel`` does with data ``[batch, time, ...]``: reset, then
    one call of the net per step."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, data):
        snn.utils.reset(self.net)
        return torch.stack([self.net(data[:, t])[0] for t in range(data.shape[1])], 1)


def neurobench_metrics(net: nn.Module, data: torch.Tensor) -> dict[str, float]:
    from neurobench.benchmarks import Benchmark
    from neurobench.metrics.workload import ActivationSparsity, SynapticOperations
    from neurobench.models import SNNTorchModel
    from torch.utils.data import DataLoader, TensorDataset

    loader = DataLoader(TensorDataset(data, torch.zeros(len(data))), batch_size=len(data))
    bench = Benchmark(SNNTorchModel(net), loader, [], [],
                      [[], [SynapticOperations, ActivationSparsity]])  # fmt: skip
    result = bench.run(quiet=True)
    return {**result["SynapticOperations"], "ActivationSparsity": result["ActivationSparsity"]}


@pytest.mark.parametrize("events", ["counts", "binary"])
def test_the_neurobench_reading_is_what_neurobench_reports(events):
    g = torch.Generator().manual_seed(1)
    data = torch.poisson(torch.full((4, 3, 2, 8, 8), 0.4), generator=g)  # [batch, time, ...]
    if events == "binary":
        data = data.clamp(max=1)
    net = snntorch_net()
    theirs = neurobench_metrics(net, data)
    r = energy.profile(TimeSteps(net), data, recipe="neurobench")
    ours = r.neurobench()
    batch = data.shape[0]  # NeuroBench reports per sample
    assert ours["Effective_MACs"] / batch == theirs["Effective_MACs"]
    assert ours["Effective_ACs"] / batch == theirs["Effective_ACs"] > 0
    assert ours["ActivationSparsity"] == pytest.approx(theirs["ActivationSparsity"], abs=1e-12)
    if events == "counts":  # event counts up to 3 are not in {-1, 0, 1}: the first layer is MACs
        assert theirs["Effective_MACs"] > 0
    else:
        assert theirs["Effective_MACs"] == 0
    # the reading bills NeuroBench's counts, E_MAC and E_AC of the preset
    c = energy.get_costs("fp32-45nm")
    expected = c.e_mac_pj * ours["Effective_MACs"] + c.e_ac_pj * ours["Effective_ACs"]
    assert r.energy_pj == pytest.approx(expected, rel=1e-12)


def spikingjelly_counts(model: nn.Module, x: torch.Tensor) -> tuple[int, int]:
    mac, synop = MACCounter(), SynOpCounter()
    functional.reset_net(model)
    with torch.no_grad(), DispatchCounterMode([mac, synop]):
        model(x)
    functional.reset_net(model)
    return mac.get_total(), synop.get_total()


def sj_net(node) -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(
        layer.Conv2d(2, 4, 3, padding=1), node(), layer.Flatten(), layer.Linear(4 * 8 * 8, 10),
        node(), layer.Linear(10, 3),
    )  # fmt: skip


@pytest.mark.parametrize("node", ["binary", "multi-level"])
def test_the_spikingjelly_reading_is_what_its_counters_report(node):
    make = neuron.IFNode if node == "binary" else (lambda: integer_source(4))
    model = sj_net(make).eval()
    x = torch.rand(2, 2, 8, 8) * 6
    mac, synop = spikingjelly_counts(model, x)
    r = energy.profile(model, x, recipe="spikingjelly")
    lin = linear_rows(r)
    assert (int(lin["sj_macs"].sum()), int(lin["sj_acs"].sum())) == (mac, synop)
    if node == "binary":
        assert synop > 0
    else:  # counts up to 4 are not {0, 1}: SpikingJelly bills the Linear they reach as MACs
        fc = lin[lin["name"] == "3"].iloc[0]
        assert fc["input_kind"].startswith("spike[0..4]") and fc["synops"] > 0
        assert (fc["sj_acs"], fc["sj_macs"]) == (0, fc["spike_macs"])
        assert r.recost(recipe="operator").energy_pj < r.energy_pj


def test_recipe_all_lists_the_readings_beside_the_recipes():
    model = sj_net(neuron.IFNode).eval()
    r = energy.profile(model, torch.rand(2, 2, 8, 8) * 3, readings=True)
    table = energy.reconcile(r)
    assert list(table["recipe"]) == [*energy.RECIPES, *energy.READINGS]
    without = energy.reconcile(energy.profile(model, torch.rand(2, 2, 8, 8) * 3))
    assert list(without["recipe"]) == list(energy.RECIPES)
    with pytest.raises(ValueError, match="readings"):
        energy.profile(model, torch.rand(2, 2, 8, 8), recipe="neurobench", readings=False)
