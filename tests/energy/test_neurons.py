"""energy.profile on the real ``neurons`` neurons: MSF, spiking GELU / SiLU, convert + calibrate."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from torch import nn

import energy
import neurons
from neurons import bitplane


def linear_row(report: energy.EnergyReport, name: str):
    rows = report.layers[(report.layers["category"] == "linear") & (report.layers["name"] == name)]
    assert len(rows) == 1, rows
    return rows.iloc[0]


def plane_additions(counts: torch.Tensor) -> int:
    """P_+ + P_- - 1 from neurons.bitplane's own split of the positive and negative parts."""
    planes = 0
    for part in (counts.clamp(min=0), (-counts).clamp(min=0)):
        if bool((part > 0).any()):
            planes += bitplane.split_planes(part)[1].shape[0]
    return max(planes - 1, 0)


class MSFConv(nn.Module):
    def __init__(self):
        super().__init__()
        self.act = neurons.MSFNode(D=32, x_max=2.0)
        self.conv = nn.Conv2d(3, 5, 3, stride=2, padding=1, groups=1)

    def forward(self, x):
        return self.conv(self.act(x))


@pytest.mark.parametrize("convention", ["count", "bitplane"])
def test_msf_counts_into_conv_are_billed_from_last_counts(convention):
    model = MSFConv()
    x = torch.rand(2, 3, 7, 9) * 2.5
    r = energy.profile(model, x, convention=convention)
    counts = model.act.last_counts
    assert counts is not None and int(counts.max()) <= 32
    row = linear_row(r, "conv")
    assert row["input_kind"] == "spike[0..32]"
    assert row["macs"] == 0
    per = counts.abs() if convention == "count" else bitplane.popcount(counts).double()
    ones = torch.ones_like(model.conv.weight, dtype=torch.float64)
    expected = F.conv2d(per.double(), ones, None, 2, 1).sum()
    assert row["synops"] == int(expected)
    if convention == "bitplane":
        outputs = 2 * 5 * 4 * 5
        assert row["shift_adds"] == plane_additions(counts) * outputs
    f = r.firing.set_index("name").loc["act"]
    assert (f["count_min"], f["count_max"]) == (0, 32)
    assert f["fired_fraction"] == pytest.approx(float((counts != 0).float().mean()))


def test_signed_spiking_gelu_counts_into_linear():
    model = nn.Sequential(neurons.SpikingGELU(gamma=0.1, y_max=1.5), nn.Linear(6, 4))
    x = torch.randn(3, 5, 6) * 2
    r = energy.profile(model, x, convention="bitplane")
    counts = model[0].last_counts
    assert bool((counts < 0).any())  # signed spikes are exercised
    row = linear_row(r, "1")
    assert row["input_kind"] == f"spike[-2..{model[0].count_max}] x dense"
    assert row["synops"] == int(bitplane.popcount(counts).sum()) * 4
    assert row["shift_adds"] == plane_additions(counts) * 3 * 5 * 4
    assert row["bias_adds"] == 3 * 5 * 4
    count = linear_row(energy.profile(model, x, convention="count"), "1")
    assert count["synops"] == int(counts.abs().sum()) * 4


class Block(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(2, 4, 3, padding=1)
        self.relu = nn.ReLU()
        self.silu = nn.SiLU()
        self.fc1 = nn.Linear(4, 8)
        self.gelu = nn.GELU()
        self.fc2 = nn.Linear(8, 3)

    def forward(self, x):
        y = self.silu(self.relu(self.conv(x)))
        return self.fc2(self.gelu(self.fc1(y.flatten(2).transpose(1, 2))))


def test_converted_network_bills_spikes_after_every_neuron_and_keeps_the_ann_dense():
    torch.manual_seed(0)
    ann = Block().eval()
    batches = [torch.randn(2, 2, 6, 6) for _ in range(2)]
    snn = neurons.convert(ann)
    neurons.calibrate(snn, batches)
    x = torch.randn(2, 2, 6, 6)
    r_ann, r_snn = energy.profile(ann, x), energy.profile(snn, x)
    assert r_ann.layers["synops"].sum() == 0
    kinds = r_snn.layers[r_snn.layers["category"] == "linear"].set_index("name")["input_kind"]
    assert kinds["conv"] == "dense"
    assert kinds["fc1"].startswith("spike[")  # after SiLU (whose input is MSF spikes)
    assert kinds["fc2"].startswith("spike[-2..")  # after spiking GELU
    assert set(r_snn.firing["name"]) == {"relu", "silu", "gelu"}
    comp = energy.compare(r_ann, r_snn)
    fc2 = comp.table.set_index("name").loc["fc2"]
    assert fc2["macs_ANN"] == 2 * 36 * 8 * 3 and fc2["macs_SNN"] == 0
