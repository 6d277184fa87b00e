"""The model registry and the one entry point (issue 27): ``register_model`` adds an
architecture that ``build_model``, checkpoints and ``load_model`` know by name; ``load_model``
with ``recording=`` is the network the commands profile."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from neurofeat.models import (
    build_model,
    load_model,
    model_names,
    register_model,
    save_checkpoint,
    unregister_model,
)


class TinyNet(nn.Module):
    def __init__(self, width: int = 4) -> None:
        super().__init__()
        self.conv = nn.Conv2d(10, width, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.conv(x))


@pytest.fixture
def tiny():
    register_model("tiny")(TinyNet)
    yield "tiny"
    unregister_model("tiny")


def test_a_registered_architecture_is_built_saved_and_loaded_by_name(tiny, tmp_path):
    assert model_names() == ("superevent", "ann", "snn", "tiny")
    a, b = build_model(tiny, seed=3), build_model(tiny, seed=3)
    assert isinstance(a, TinyNet) and not a.training
    assert torch.equal(a.conv.weight, b.conv.weight)  # seeded
    assert build_model(tiny, seed=3, width=6).conv.out_channels == 6  # the builder's options
    random = load_model(tiny, "random", seed=3)
    assert torch.equal(random.model.conv.weight, a.conv.weight)
    assert random.origin["weights"] == {"source": "random", "seed": 3}
    shipped = load_model(tiny)  # nothing ships for it: seeded random, and said so
    assert "no trained 'tiny' weights ship" in shipped.weights
    path = save_checkpoint(tmp_path / "tiny.pt", random.model, model_name=tiny)
    loaded = load_model(tiny, path)
    assert torch.equal(loaded.model.conv.weight, a.conv.weight)
    assert loaded.origin["weights"]["source"] == "checkpoint"


def test_the_registry_refuses_snn_duplicates_and_built_ins(tiny):
    with pytest.raises(ValueError, match="'snn' is the converted 'ann'"):
        register_model("snn")
    with pytest.raises(ValueError, match="already registered"):
        register_model(tiny)(TinyNet)
    with pytest.raises(ValueError, match="built in"):
        unregister_model("ann")
    with pytest.raises(ValueError, match="unknown model name 'nope'"):
        build_model("nope")


def test_load_model_with_a_recording_is_the_commands_network():
    from neurofeat.input import load_sample
    from neurofeat.models import prepare_model

    rec = load_sample()
    snn = load_model("snn", recording=rec, resolution=(80, 120), calibration_samples=2)
    assert snn.origin["calibration"] == {
        "source": "calibrated", "method": "max", "batches": 2, "D": 32, "gamma": 0.1,
        "sites": "paper",
    }  # fmt: skip
    assert "max over 2 MCTS surfaces of the shipped sample recording at 80x120" in snn.calibration
    with pytest.warns(DeprecationWarning, match="prepare_model is load_model now"):
        old = prepare_model("snn", recording=rec, resolution=(80, 120), calibration_samples=2)
    x = torch.from_numpy(rec.surface(rec.t_range_us[1], (80, 120)))[None]
    with torch.no_grad():
        assert torch.equal(snn.model(x)["prob"], old.model(x)["prob"])
