"""Activity gating (issue 29): inactive positions send nothing, active ones compute as before."""

from __future__ import annotations

import warnings

import pytest
import torch

import energy
import neurons
from neurofeat.input import load_sample
from neurofeat.models import load_model
from neurofeat.models.gating import ActivityGate, activity_mask

RES = (80, 120)


@pytest.fixture(scope="module")
def sample_x():
    rec = load_sample()
    return rec, torch.from_numpy(rec.surface(rec.t_range_us[1], RES))[None]


def _corner_only(x: torch.Tensor) -> torch.Tensor:
    """The sample's surface with its events kept in the top-left 40x40 only."""
    y = torch.zeros_like(x)
    y[..., :40, :40] = x[..., :40, :40]
    return y


def test_an_all_active_mask_changes_nothing(sample_x):
    import copy

    rec, x = sample_x
    for name in ("ann", "snn"):
        plain = load_model(name, recording=rec, resolution=RES, calibration_samples=2).model
        gated = copy.deepcopy(plain).set_gated(True)  # the same weights and bounds
        ones = torch.ones(1, 1, *RES)
        with torch.no_grad():
            a, b = plain(x).to_dict(), gated(x, mask=ones).to_dict()
        assert all(torch.equal(a[k], b[k]) for k in a), name


def test_inactive_positions_send_no_spike_and_cost_less(sample_x):
    rec, x = sample_x
    corner = _corner_only(x)
    snn = load_model("snn", recording=rec, resolution=RES, calibration_samples=2, gated=True,
                     sites="all", D=16).model  # fmt: skip
    plain = load_model("snn", recording=rec, resolution=RES, calibration_samples=2, sites="all",
                       D=16).model  # fmt: skip
    gate = ActivityGate(activity_mask(corner))
    with torch.no_grad():
        snn(corner)
    sizes = {(RES[0] // s, RES[1] // s) for s in (2, 4, 8)}
    checked = 0
    for name, node in neurons.multilevel_nodes(snn):
        counts = node.last_counts
        if counts is None or counts.ndim != 4 or counts.shape[0] != 1:
            continue
        if tuple(counts.shape[-2:]) in sizes:  # [B, C, h, w]
            per_position = counts[0].abs().sum(0)
        elif tuple(counts.shape[1:3]) in sizes:  # channels-last [B, h, w, C]
            per_position = counts[0].abs().sum(-1)
        else:
            continue
        inactive = gate.at(*per_position.shape)[0, 0] == 0
        if inactive.any():
            assert (per_position[inactive] == 0).all(), name
            checked += 1
    assert checked >= 20
    with warnings.catch_warnings():
        warnings.simplefilter("error", energy.EnergyWarning)  # no undeclared spike op
        gated_report = energy.profile(snn, corner)
    plain_report = energy.profile(plain, corner)
    assert gated_report.totals["synops"] < 0.5 * plain_report.totals["synops"]
    assert not gated_report.unknown_ops


def test_gating_refuses_what_it_cannot_gate(sample_x):
    rec, x = sample_x
    ann = load_model("ann").model
    with pytest.raises(ValueError, match=r"a mask \(1, 1, 80, 120\) was given to a network that "
                       r"is not gated \(input \(1, 10, 80, 120\)\)"):  # fmt: skip
        ann(x, mask=torch.ones(1, 1, *RES))
    gated = load_model("ann", gated=True).model
    with pytest.raises(ValueError, match=r"mask of shape \(1, 1, 40, 40\) does not fit the input "
                       r"\(1, 10, 80, 120\): expected \(1, 1, 80, 120\)"):  # fmt: skip
        gated(x, mask=torch.ones(1, 1, 40, 40))
    with pytest.raises(ValueError, match="E-S2Feat option"):
        load_model("superevent", gated=True)
    with pytest.raises(ValueError, match="cannot be combined with compile"):
        load_model("ann", gated=True, compile=True)


def test_gated_queries_attend_to_nothing_and_idle_cells_are_no_keypoint(sample_x):
    from neurofeat.models.maxvit import window_partition

    rec, x = sample_x
    corner = _corner_only(x)
    snn = load_model("snn", recording=rec, resolution=RES, calibration_samples=2, gated=True,
                     sites="all", D=16).model  # fmt: skip
    with torch.no_grad():
        out = snn(corner)
    site = snn.backbone.stages[0].window_attn.attn.attn_site  # the attention weights' neuron
    gate = ActivityGate(activity_mask(corner))
    h, w = RES[0] // 2, RES[1] // 2
    rows = window_partition(gate.channels_last(h, w), snn.backbone.config.partition_size)
    counts = site.last_counts  # [groups, heads, L, L]
    idle = rows[..., 0] == 0  # [groups, L]
    assert idle.any() and (counts.abs().sum(dim=(1, 3))[idle] == 0).all()
    prob = out["prob"][0]  # an idle cell is "no keypoint", not a flat 1/65
    cells = gate.at(RES[0] // 8, RES[1] // 8)[0, 0] == 0
    idle_px = cells.repeat_interleave(8, 0).repeat_interleave(8, 1)
    assert idle_px.any() and prob[idle_px].max() < 1e-6 < prob[~idle_px].max()


def test_many_report_layers_take_every_layer_any_input_ran():
    import pandas as pd

    from energy.many import ManyReport

    def rec(names, fired):
        return {"layers": {c: dict.fromkeys(names, 1) for c in ("energy_pj", "synops", "macs")},
                "firing": fired}  # fmt: skip

    report = ManyReport(pd.DataFrame(), None, [rec(["a", "n"], {"n": 0.1}),
                                               rec(["a", "b"], {"m": 0.3})])  # fmt: skip
    layers = report.layers().set_index("name")
    assert list(layers.index) == ["a", "n", "b"]
    assert layers.loc["n", "fired_mean"] == pytest.approx(0.1)
    assert layers.loc["b", "energy_pj_mean"] == pytest.approx(0.5)  # 0 where it did not run


def test_the_gate_threshold_is_the_networks_own_and_travels_with_its_checkpoint(tmp_path):
    from neurofeat.models import build_model
    from neurofeat.models.checkpoint import load_checkpoint, save_checkpoint
    from neurofeat.models.gating import MIN_FRACTION, check_threshold, current_gate
    from neurofeat.training.recipe import DEFAULTS

    assert DEFAULTS.gate_threshold == MIN_FRACTION  # the recipe's default is the gate's
    seen: list[float] = []

    def thresholds_seen(model) -> list[float]:
        seen.clear()
        handle = model.detector.register_forward_hook(
            lambda *a: seen.append(current_gate().min_fraction)
        )
        with torch.no_grad():
            model(torch.zeros(1, 10, *RES))
        handle.remove()
        return list(seen)

    net = build_model("ann", seed=0).set_gated(True)
    assert thresholds_seen(net) == [MIN_FRACTION]
    net.set_gated(True, threshold=0.3)
    assert thresholds_seen(net) == [0.3]
    assert thresholds_seen(net.set_gated(False).set_gated(True)) == [0.3]  # kept, not reset
    path = save_checkpoint(
        tmp_path / "g.pt", net, model_name="ann", recipe={"gated": True, "gate_threshold": 0.3}
    )
    assert thresholds_seen(load_checkpoint(path).model) == [0.3]
    assert load_model("ann", path, gated=True).origin["gate_threshold"] == 0.3
    assert thresholds_seen(load_model("ann", "random", gated=True, gate_threshold=0.25).model) == [
        0.25
    ]
    with pytest.raises(ValueError, match="needs gated=True"):
        load_model("ann", "random", gate_threshold=0.3)
    for bad in (1.0, -0.1, "0.3", True):
        with pytest.raises(ValueError, match=r"gate threshold must be"):
            check_threshold(bad)
