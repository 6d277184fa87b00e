"""The trained E-S2Feat ANN weights that ship with neurofeat, and load_model's defaults."""

import os

import pytest
import torch

from neurofeat.models import build_model
from neurofeat.models.checkpoint import load_checkpoint
from neurofeat.workflows import RANDOM_WEIGHTS, load_model, trained_ann_path


def _same_weights(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_the_shipped_weights_are_a_small_safe_ann_checkpoint():
    path = trained_ann_path()
    assert path.is_file() and os.path.getsize(path) <= 10_000_000
    loaded = load_checkpoint(path)  # weights_only=True inside
    assert loaded.model_name == "ann"
    assert not _same_weights(loaded.model, build_model("ann", seed=0))


def test_ann_defaults_to_the_shipped_weights_and_random_is_explicit():
    shipped = load_model("ann")
    assert _same_weights(shipped.model, load_checkpoint(trained_ann_path()).model)
    assert "trained weights shipped with neurofeat" in shipped.weights
    random = load_model("ann", weights=RANDOM_WEIGHTS, seed=3)
    assert _same_weights(random.model, build_model("ann", seed=3))
    assert random.weights == "seeded random weights (seed 3)"
    superevent = load_model("superevent")
    assert _same_weights(superevent.model, build_model("superevent", seed=0))
    assert "no trained SuperEvent weights ship" in superevent.weights


def test_snn_default_is_the_shipped_ann_converted_and_calibrated():
    from neurofeat.input.sample import load_sample

    snn = load_model("snn", recording=load_sample(), resolution=(80, 120))
    ann = load_checkpoint(trained_ann_path()).model
    assert "trained weights shipped" in snn.weights and snn.calibration is not None
    ann_state = ann.state_dict()
    shared = {k: v for k, v in snn.model.state_dict().items() if k in ann_state}
    assert len(shared) == len(ann_state)
    assert all(torch.equal(v, ann_state[k]) for k, v in shared.items())
    with pytest.raises(ValueError, match="recording"):
        load_model("snn")


def test_the_shipped_gated_snn_runs_gated_and_costs_what_the_events_ask():
    """``weights="shipped-gated"`` (issue 29): the all-sites D=4 SNN fine-tuned gated, with the
    gate threshold it was trained with; on the sample at 160x240 it needs at most 0.21 of the
    ANN's energy under strict counting (the paper's 4.8x), and events in a corner only cost a
    fraction of the whole surface's."""
    import energy
    from neurofeat.input import load_sample
    from neurofeat.models import SHIPPED_GATED_WEIGHTS, shipped_gated_snn_path

    path = shipped_gated_snn_path()
    assert path.is_file() and os.path.getsize(path) <= 10_000_000
    loaded = load_model("snn", SHIPPED_GATED_WEIGHTS)
    net = loaded.model
    assert net.gated and net.gate_threshold == 0.25
    assert loaded.origin["weights"]["source"] == "shipped-gated"
    assert net.spiking_sites == "all"
    rec = load_sample()
    x = torch.from_numpy(rec.surface(rec.t_range_us[1], (160, 240)))[None]
    snn_pj = energy.profile(net, x).totals["energy_pj"]
    ann_pj = energy.profile(load_model("ann").model, x).totals["energy_pj"]
    assert snn_pj / ann_pj <= 0.21
    corner = torch.zeros_like(x)
    corner[..., :40, :60] = x[..., :40, :60]
    full_synops = energy.profile(net, x).totals["synops"]
    assert energy.profile(net, corner).totals["synops"] < 0.25 * full_synops
    assert energy.profile(net, torch.zeros_like(x)).totals["synops"] == 0  # nothing happened
    with pytest.raises(ValueError, match="use them with 'snn', not 'ann'"):
        load_model("ann", SHIPPED_GATED_WEIGHTS)
