"""The literature's energy recipes, computed by hand on a small SNN and its ANN."""

from __future__ import annotations

import pytest
import torch
from spikingjelly.activation_based import neuron
from torch import nn

import energy

E_MAC, E_AC = 4.6, 0.9


def snn_and_input():
    torch.manual_seed(0)
    model = nn.Sequential(
        nn.Conv2d(2, 4, 3, padding=1),  # the encoding layer: reads the dense input
        neuron.IFNode(),
        nn.Conv2d(4, 3, 3, padding=1),  # reads binary spikes
        neuron.IFNode(),
        nn.Flatten(),
        nn.Linear(3 * 5 * 5, 6),  # reads binary spikes
    ).eval()
    return model, torch.rand(2, 2, 5, 5) * 3


def spikes_of(model, x):
    with torch.no_grad():
        for m in model:
            if isinstance(m, neuron.BaseNode):
                m.reset()
        s1 = model[1](model[0](x))
        s2 = model[3](model[2](s1))
    return s1, s2


def hand_counts(model, x):
    s1, s2 = spikes_of(model, x)
    macs1 = 2 * 4 * 25 * 2 * 9
    flops2 = 2 * 3 * 25 * 4 * 9  # dense-equivalent MACs of the second conv
    flops3 = 2 * 75 * 6
    fr2, fr3 = (
        float(s1.double().mean()),
        float(s2.double().mean()),
    )  # mean spike count of each layer's input
    return macs1, flops2, flops3, fr2, fr3


def test_rate_recipe_is_e_mac_flops_first_plus_e_ac_rate_times_flops():
    model, x = snn_and_input()
    macs1, flops2, flops3, fr2, fr3 = hand_counts(model, x)
    r = energy.profile(model, x, recipe="rate")
    assert r.recipe == "rate" and r.include == ("linear",)
    expected_pj = E_MAC * macs1 + E_AC * (fr2 * flops2 + fr3 * flops3)
    assert r.energy_pj == pytest.approx(expected_pj, rel=1e-12)


def test_all_ac_recipe_bills_every_later_mac_as_one_accumulation():
    model, x = snn_and_input()
    macs1, flops2, flops3, _, _ = hand_counts(model, x)
    r = energy.profile(model, x, recipe="all-ac")
    assert r.energy_pj == pytest.approx(E_MAC * macs1 + E_AC * (flops2 + flops3), rel=1e-12)
    lin = r.layers[r.layers["category"] == "linear"]
    assert lin["encoding_macs"].sum() == macs1
    assert lin["spike_macs"].sum() == flops2 + flops3


def test_operator_recipe_with_linear_only_is_exact_synops_plus_biases():
    model, x = snn_and_input()
    r = energy.profile(model, x, include="linear")
    t = r.totals
    assert t["macs"] == hand_counts(model, x)[0]
    expected = E_MAC * t["macs"] + E_AC * (t["synops"] + t["shift_adds"] + t["bias_adds"])
    assert r.energy_pj == pytest.approx(expected, rel=1e-12)


def test_an_ann_costs_its_dense_macs_under_both_literature_recipes():
    model = nn.Sequential(nn.Conv2d(2, 4, 3, padding=1), nn.ReLU(), nn.Conv2d(4, 3, 1)).eval()
    x = torch.rand(1, 2, 6, 6)
    macs = 1 * 4 * 36 * 2 * 9 + 1 * 3 * 36 * 4
    for recipe in ("rate", "all-ac"):
        assert energy.profile(model, x, recipe=recipe).energy_pj == pytest.approx(E_MAC * macs)


def test_reconcile_gives_one_row_per_recipe_and_the_ratio():
    model, x = snn_and_input()
    ann = nn.Sequential(model[0], nn.ReLU(), model[2], nn.ReLU(), model[4], model[5]).eval()
    snn_report, ann_report = energy.profile(model, x), energy.profile(ann, x)
    table = energy.reconcile(snn_report, ann_report, labels=("snn", "ann"))
    assert list(table["recipe"]) == list(energy.RECIPES)
    rows = table.set_index("recipe")
    for recipe in energy.RECIPES:
        a = energy.profile(model, x, recipe=recipe).energy_mj
        b = energy.profile(ann, x, recipe=recipe).energy_mj
        assert rows.loc[recipe, "energy_mj_snn"] == pytest.approx(a)
        assert rows.loc[recipe, "energy_mj_ann"] == pytest.approx(b)
        assert rows.loc[recipe, "ratio"] == pytest.approx(a / b)
    macs1, flops2, flops3, _, _ = hand_counts(model, x)
    assert rows.loc["all-ac", "linear_mac_ops"] == macs1
    assert rows.loc["all-ac", "linear_ac_ops"] == flops2 + flops3


def test_recipe_survives_json_and_recost(tmp_path):
    model, x = snn_and_input()
    r = energy.profile(model, x, recipe="all-ac")
    back = energy.EnergyReport.from_json(r.to_json(tmp_path / "r.json"))
    assert back.recipe == "all-ac" and back.energy_pj == pytest.approx(r.energy_pj)
    assert r.to_dict()["recipe"] == "all-ac"
    operator = r.recost(recipe="operator")
    assert operator.include == energy.COMPUTE_CATEGORIES
    assert operator.energy_pj == pytest.approx(energy.profile(model, x).energy_pj)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"recipe": "spikformer"}, r"recipe='spikformer': unknown recipe; expected one of"),
        ({"include": "flops"}, r"unknown category \['flops'\]"),
    ],
)
def test_unknown_recipe_or_category_names_the_value_and_the_choices(kwargs, message):
    with pytest.raises(ValueError, match=message):
        energy.profile(nn.Linear(2, 2), torch.randn(1, 2), **kwargs)
