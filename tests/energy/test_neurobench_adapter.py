"""``energy.neurobench_model``: the E-S2Feat SNN under the real ``neurobench.Benchmark``
(issue 27), with its multi-level neurons registered, agrees with our ``neurobench`` reading."""

from __future__ import annotations

import pytest
import torch
from torch.utils.data import DataLoader, TensorDataset

import energy

neurobench = pytest.importorskip("neurobench", reason="neurobench is a dev extra (.[dev])")

RES = (80, 120)


@pytest.fixture(scope="module")
def snn_and_data():
    from neurofeat.input import load_sample
    from neurofeat.models import load_model

    rec = load_sample()
    snn = load_model("snn", recording=rec, resolution=RES, calibration_samples=2).model
    xs = torch.stack([torch.from_numpy(rec.surface(t, RES)) for t in rec.reference_times(2)])
    return snn, xs


def _run(model, xs: torch.Tensor, metrics) -> dict:
    from neurobench.benchmarks import Benchmark

    loader = DataLoader(TensorDataset(xs[:, None], torch.zeros(len(xs))), batch_size=len(xs))
    return Benchmark(model, loader, [], [], metrics).run(quiet=True)


def test_the_snn_runs_under_neurobench_and_agrees_with_our_reading(snn_and_data):
    from neurobench.metrics.static import ParameterCount
    from neurobench.metrics.workload import ActivationSparsity, SynapticOperations

    snn, xs = snn_and_data
    model = energy.neurobench_model(snn, output="prob")
    sites = {type(layer["layer"]) for layer in model.activation_layers()}
    assert sites >= {energy.NEURON_TYPES[0], energy.NEURON_TYPES[2], energy.NEURON_TYPES[3]}
    result = _run(model, xs, [[ParameterCount], [SynapticOperations, ActivationSparsity]])
    ours = energy.profile(snn, xs, recipe="neurobench").neurobench()
    assert result["ParameterCount"] == sum(p.numel() for p in snn.parameters())
    ops = result["SynapticOperations"]
    # NeuroBench reports per sample and sums its per-layer counts in float32: 16 of 1.1e9 MACs
    # apart here, within float32's resolution of the largest layers' counts.
    assert ops["Effective_MACs"] * len(xs) == pytest.approx(ours["Effective_MACs"], rel=1e-7)
    assert ops["Effective_ACs"] * len(xs) == ours["Effective_ACs"]
    assert result["ActivationSparsity"] == pytest.approx(ours["ActivationSparsity"], abs=1e-12)
    assert 0 < result["ActivationSparsity"] < 1


def test_without_the_adapter_neurobench_sees_no_neuron_of_ours(snn_and_data):
    from neurobench.models import TorchModel

    snn, _ = snn_and_data
    plain = {type(layer["layer"]) for layer in TorchModel(snn).activation_layers()}
    assert not plain & set(energy.NEURON_TYPES)  # why the adapter exists


def test_the_adapter_refuses_more_than_one_step_and_a_missing_output(snn_and_data):
    snn, xs = snn_and_data
    with pytest.raises(ValueError, match=r"one time step\), got \(2, 2, 10, 80, 120\)"):
        energy.neurobench_model(snn)(torch.stack([xs, xs], 1))
    with pytest.raises(ValueError, match="has no 'nope'"):
        energy.neurobench_model(snn, output="nope")(xs[:, None])
