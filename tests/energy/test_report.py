"""Costs, energy billing, categories, exports, comparison and plots of energy reports."""

from __future__ import annotations

import json
import math

import pandas as pd
import pytest
import torch
from spikingjelly.activation_based import neuron
from torch import nn

import energy


class Net(nn.Module):
    def __init__(self, spiking: bool):
        super().__init__()
        self.conv = nn.Conv2d(2, 4, 3, padding=1)
        self.bn = nn.BatchNorm2d(4)
        self.act = neuron.IFNode() if spiking else nn.ReLU()
        self.fc = nn.Linear(4 * 6 * 6, 3)

    def forward(self, x):
        return self.fc(self.act(self.bn(self.conv(x))).flatten(1)).softmax(-1)


@pytest.fixture
def x():
    return torch.randn(2, 2, 6, 6) * 2


def test_presets_follow_horowitz_2014():
    assert (energy.FP32_45NM.e_mac_pj, energy.FP32_45NM.e_ac_pj) == (4.6, 0.9)
    assert (energy.INT32_45NM.e_mac_pj, energy.INT32_45NM.e_ac_pj) == (3.2, 0.1)
    assert (energy.FP16_45NM.e_mac_pj, energy.FP16_45NM.e_ac_pj) == (1.5, 0.4)
    assert (energy.INT8_45NM.e_mac_pj, energy.INT8_45NM.e_ac_pj) == (0.23, 0.03)
    assert energy.get_costs("int8") is energy.INT8_45NM
    assert "ISSCC 2014" in energy.FP32_45NM.source
    assert energy.with_sram(energy.FP32_45NM, "1MB").e_sram_pj == 100.0
    assert energy.with_sram(energy.FP32_45NM, "8KB").e_sram_pj == 10.0


@pytest.mark.parametrize(
    "kwargs, error",
    [
        ({"e_mac_pj": -1.0}, ValueError),
        ({"e_ac_pj": float("nan")}, ValueError),
        ({"e_mac_pj": "4.6"}, TypeError),
        ({"bits": 0}, ValueError),
    ],
)
def test_costs_validation_names_the_field(kwargs, error):
    args = {"name": "mine", "e_mac_pj": 1.0, "e_ac_pj": 0.1, **kwargs}
    with pytest.raises(error, match=next(iter(kwargs))):
        energy.Costs(**args)


def test_bad_arguments_raise_clear_errors(x):
    model = Net(False)
    with pytest.raises(ValueError, match="convention='rate'"):
        energy.profile(model, x, convention="rate")
    with pytest.raises(ValueError, match="unknown category"):
        energy.profile(model, x, include=["linear", "dram"])
    with pytest.raises(ValueError, match="memory=True"):
        energy.profile(model, x, include=["memory"])
    with pytest.raises(TypeError, match="torch.nn.Module"):
        energy.profile(lambda t: t, x)
    with pytest.raises(ValueError, match="not a preset"):
        energy.profile(model, x, costs="fp64")


def test_energy_is_costs_times_counts_per_category(x):
    r = energy.profile(Net(True), x, costs="fp32", convention="count")
    c = energy.FP32_45NM
    t = r.totals
    expected = (
        c.e_mac_pj * t["macs"]
        + c.e_ac_pj * t["acs"]
        + c.e_mul_pj * t["muls"]
        + c.e_special_pj * t["specials"]
        + c.e_neuron_pj * t["neuron_updates"]
    )
    assert r.energy_pj == pytest.approx(expected)
    assert r.layers["share"].sum() == pytest.approx(1.0)
    linear_only = r.recost(include="linear")
    lin = r.layers[r.layers["category"] == "linear"]
    acs = lin[["synops", "shift_adds", "bias_adds", "adds"]].to_numpy().sum()
    assert linear_only.energy_pj == pytest.approx(4.6 * lin["macs"].sum() + 0.9 * acs)
    assert linear_only.include == ("linear",)
    assert r.recost(costs="int8").energy_pj < r.energy_pj


def test_excluded_categories_are_still_counted(x):
    r = energy.profile(Net(True), x, include=("linear",))
    neuron_rows = r.layers[r.layers["category"] == "neuron"]
    assert neuron_rows["neuron_updates"].sum() == 2 * 4 * 6 * 6
    assert neuron_rows["energy_pj"].sum() == 0.0


def test_memory_traffic_counts_weights_activations_and_spike_bits(x):
    costs = energy.with_sram(energy.FP32_45NM, "32KB")
    r = energy.profile(Net(True), x, memory=True, costs=costs)
    fc = r.layers[(r.layers["name"] == "fc")].iloc[0]
    assert fc["weight_values"] == 4 * 6 * 6 * 3 + 3
    assert fc["spike_bits"] == 2 * 4 * 6 * 6  # binary spikes: one bit each
    assert fc["act_values"] == 2 * 3
    assert fc["memory_pj"] == pytest.approx(20.0 * ((fc["weight_values"] + 6) * 32 + 288) / 64)
    assert "memory" in r.include
    assert r.totals["energy_pj_by_category"]["memory"] > 0


def test_json_round_trip_keeps_counts_and_energy(tmp_path, x):
    r = energy.profile(Net(True), x)
    path = r.to_json(tmp_path / "report.json")
    data = json.loads(path.read_text())
    assert data["convention"] == "bitplane" and data["costs"]["name"] == "fp32-45nm"
    back = energy.EnergyReport.from_json(path)
    assert back.layers["macs"].tolist() == r.layers["macs"].tolist()
    assert back.layers["synops"].tolist() == r.layers["synops"].tolist()
    assert back.energy_pj == pytest.approx(r.energy_pj)
    assert back.firing["histogram"].tolist() == r.firing["histogram"].tolist()
    assert not list(tmp_path.glob(".*tmp"))  # atomic write left no temporary file


def test_from_json_rejects_other_files(tmp_path):
    bad = tmp_path / "x.json"
    bad.write_text('{"format": "something"}')
    with pytest.raises(ValueError, match="not a neurofeat energy report"):
        energy.EnergyReport.from_json(bad)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        energy.EnergyReport.from_json(tmp_path / "missing.json")


def test_csv_and_markdown_exports(tmp_path, x):
    r = energy.profile(Net(True), x)
    df = pd.read_csv(r.to_csv(tmp_path / "layers.csv"))
    assert df["macs"].tolist() == r.layers["macs"].tolist()
    text = r.to_markdown(tmp_path / "report.md")
    assert (tmp_path / "report.md").read_text() == text
    assert "| name | op | category | input_kind | macs | synops |" in text
    assert f"MACs {r.totals['macs']:,} x 4.6 pJ" in text  # energy shown next to its counts


def test_by_layer_carries_the_accumulations_of_each_layer(x):
    layers = energy.profile(Net(True), x).by_layer()
    expected = layers["synops"] + layers["shift_adds"] + layers["bias_adds"] + layers["adds"]
    assert layers["acs"].tolist() == expected.tolist()
    assert layers["acs"].sum() > 0


def test_compare_ann_and_snn_layer_by_layer(tmp_path, x):
    ann = energy.profile(Net(False), x)
    snn_model = Net(True)
    snn_model.load_state_dict(Net(False).state_dict(), strict=False)
    snn = energy.profile(snn_model, x)
    comp = energy.compare(ann, snn)
    table = comp.table.set_index("name")
    assert table.loc["fc", "macs_ANN"] == 2 * 144 * 3
    assert table.loc["fc", "macs_SNN"] == 0
    assert table.loc["fc", "synops_SNN"] > 0
    assert table.loc["conv", "energy_ratio"] == pytest.approx(1.0)
    assert comp.energy_ratio == pytest.approx(snn.energy_pj / ann.energy_pj)
    assert "energy_ratio" in comp.to_markdown(tmp_path / "cmp.md")
    assert json.loads(comp.to_json(tmp_path / "cmp.json").read_text())["labels"] == ["ANN", "SNN"]
    with pytest.raises(TypeError, match="report_b"):
        energy.compare(ann, "snn")


def test_plots_write_png_files(tmp_path, x):
    ann = energy.profile(Net(False), x)
    snn = energy.profile(Net(True), x)
    fig = energy.plot_energy(ann, snn, path=tmp_path / "energy.png")
    assert len(fig.axes[0].patches) == 2 * len(energy.compare(ann, snn).table)
    layers = ann.by_layer()
    shown = layers[layers["energy_pj"] > 0]
    fig = energy.plot_energy(ann, top=2)  # the rest in one bar: every layer accounted for
    bars = fig.axes[0].patches
    labels = [t.get_text() for t in fig.axes[0].get_yticklabels()]
    assert len(bars) == 3 and labels[0].startswith(f"others ({len(shown) - 2} layers)")
    assert sum(b.get_width() for b in bars) == pytest.approx(shown["energy_pj"].sum() * 1e-6)
    energy.plot_firing_rates(snn, path=tmp_path / "firing.png")
    for name in ("energy.png", "firing.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="no neuron layers"):
        energy.plot_firing_rates(ann)


def test_profile_restores_training_mode_and_leaves_weights_alone(x):
    model = Net(False).train()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    energy.profile(model, x)
    assert model.training and model.bn.training
    after = model.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)  # eval BN: no stats update


def test_summary_states_convention_and_costs(x):
    r = energy.profile(Net(True), x, convention="count", costs="int8")
    s = r.summary()
    assert "convention=count" in s and "int8-45nm" in s
    assert math.isclose(r.energy_mj, r.energy_pj * 1e-9)
