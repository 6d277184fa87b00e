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
