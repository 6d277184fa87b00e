"""E-S2Feat SNN: module-specific conversion, calibration, agreement with the ANN, checkpoints."""

import pytest
import torch
import torch.nn.functional as F
from torch import nn

import neurons
from neurofeat.models import build_model, convert_to_snn, count_parameters
from neurofeat.models.checkpoint import load_checkpoint, save_checkpoint

from .inputs import mcts_like


@pytest.fixture(scope="module")
def pair():
    ann = build_model("ann", seed=0)
    snn = convert_to_snn(ann, [mcts_like(seed=s) for s in (10, 11, 12)])
    return ann, snn


def _sites(model: nn.Module, kind: type) -> list[str]:
    return sorted(n for n, m in model.named_modules() if isinstance(m, kind))


def test_conversion_puts_the_module_specific_neuron_at_every_site(pair):
    ann, snn = pair
    assert _sites(snn, neurons.SpikingGELU) == _sites(ann, nn.GELU)
    assert _sites(snn, neurons.SpikingSiLU) == _sites(ann, nn.SiLU)
    assert _sites(snn, neurons.MSFNode) == _sites(ann, nn.ReLU)
    assert (len(_sites(ann, nn.GELU)), len(_sites(ann, nn.SiLU)), len(_sites(ann, nn.ReLU))) == (
        6,
        32,
        7,
    )
    for kind in (nn.GELU, nn.SiLU, nn.ReLU):
        assert _sites(snn, kind) == []
    assert {m.D for m in snn.modules() if isinstance(m, neurons.MSFNode)} == {32}
    for kind in (neurons.SpikingGELU, neurons.SpikingSiLU):
        assert {m.step for m in snn.modules() if isinstance(m, kind)} == {0.1}
    # the ANN is left untouched
    assert len(_sites(ann, neurons.MultiLevelNode)) == 0


def test_snn_has_the_ann_parameters_and_a_calibrated_bound_per_neuron(pair):
    ann, snn = pair
    assert count_parameters(snn) == count_parameters(ann) == 2_394_867
    assert snn.model_name == "snn" and not snn.training
    nodes = [m for m in snn.modules() if isinstance(m, neurons.MultiLevelNode)]
    assert len(nodes) == 45 and all(m.bound is not None and m.bound > 0 for m in nodes)


def test_snn_outputs_are_integer_spike_counts_times_step(pair):
    _, snn = pair
    with torch.no_grad():
        snn(mcts_like(seed=3))
    for m in snn.modules():
        if isinstance(m, neurons.MultiLevelNode):
            c = m.last_counts
            assert c is not None and torch.equal(c, c.round())
            assert c.min() >= m.count_min and c.max() <= m.count_max


def test_snn_agrees_with_ann_on_the_same_weights(pair):
    ann, snn = pair
    x = mcts_like(seed=4)  # not a calibration batch
    with torch.no_grad():
        a, s = ann(x), snn(x)
    prob_err = (a.prob - s.prob).abs().max().item()
    cos = F.cosine_similarity(a.desc, s.desc, dim=1).mean().item()
    sem_err = (a.semantic_prob - s.semantic_prob).abs().max().item()
    # Measured (seeds 0/1, three inputs each): prob err 2.1e-4..2.7e-4 (1.2-1.6 % of the max
    # probability 0.0167), mean cosine 0.9984..0.9987, semantic err 2.7e-3..3.6e-3.
    assert 0 < prob_err < 1e-3 and prob_err / a.prob.max().item() < 0.05
    assert cos > 0.995
    assert sem_err < 1e-2


def test_each_forward_is_an_independent_time_step(pair):
    _, snn = pair
    x = mcts_like(seed=6)
    with torch.no_grad():
        first = snn(x)
        snn(mcts_like(seed=7))  # would leave membrane potential behind without the reset
        again = snn(x)
    for key in first.keys():
        assert torch.equal(first[key], again[key]), key


def test_uncalibrated_snn_refuses_to_run():
    snn = build_model("snn")
    with pytest.raises(neurons.NotCalibratedError):
        snn(mcts_like())


def test_convert_to_snn_rejects_empty_calibration_and_bad_levels(pair):
    ann, _ = pair
    with pytest.raises(ValueError, match="calibration_batches is empty"):
        convert_to_snn(ann, [])
    with pytest.raises(ValueError, match="D"):
        convert_to_snn(ann, None, D=0)


def test_snn_checkpoint_restores_weights_and_neuron_bounds(pair, tmp_path):
    _, snn = pair
    path = tmp_path / "snn.pt"
    save_checkpoint(path, snn, model_name="snn")
    loaded = load_checkpoint(path)
    bounds = {n: m.bound for n, m in snn.named_modules() if isinstance(m, neurons.MultiLevelNode)}
    assert loaded.neuron_bounds == bounds
    x = mcts_like(seed=5)
    with torch.no_grad():
        assert torch.equal(snn(x).desc, loaded.model(x).desc)
