"""Operation counts of energy.profile against hand-computed values and independent methods."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st
from spikingjelly.activation_based import neuron, surrogate
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

import energy


def integer_source(d: int) -> neuron.ILIFNode:
    """SpikingJelly's integer neuron: on a fresh state, input k in 0..d emits exactly k."""
    return neuron.ILIFNode(v_threshold=1.0, surrogate_function=surrogate.MultiLevelSpikeCount(d))


class SignedCountNode(neuron.BaseNode):
    """A signed multi-level BaseNode following the ``neurons`` contract (output = step·counts)."""

    def __init__(self, count_min: int, count_max: int, step: float = 0.1):
        super().__init__(v_threshold=1.0, v_reset=None)
        self._range = (count_min, count_max)
        self.step = step
        self.last_counts: torch.Tensor | None = None

    @property
    def count_min(self) -> int:
        return self._range[0]

    @property
    def count_max(self) -> int:
        return self._range[1]

    def single_step_forward(self, x: torch.Tensor) -> torch.Tensor:
        self.last_counts = torch.clamp(torch.round(x), *self._range)
        return self.step * self.last_counts


class Then(nn.Module):
    """``body(source(x))``: a spike source followed by arbitrary code."""

    def __init__(self, source: nn.Module, body, **modules: nn.Module):
        super().__init__()
        self.source = source
        self.body = body
        for name, m in modules.items():
            self.add_module(name, m)

    def forward(self, x, *rest):
        return self.body(self, self.source(x), *rest)


def linear_rows(report: energy.EnergyReport):
    return report.layers[report.layers["category"] == "linear"]


def ones_conv_synops(conv: nn.Conv2d, counts: torch.Tensor) -> int:
    """Independent exact synops: the same conv on |counts| with all-ones weights, summed."""
    w = torch.ones_like(conv.weight, dtype=torch.float64)
    y = F.conv2d(
        counts.abs().double(), w, None, conv.stride, conv.padding, conv.dilation, conv.groups
    )
    return int(y.sum().item())


# --------------------------------------------------------------------- dense MACs
def test_dense_conv_macs_hand_computed_with_stride_padding_groups_dilation():
    conv = nn.Conv2d(4, 6, 3, stride=2, padding=2, dilation=2, groups=2)
    r = energy.profile(conv, torch.randn(1, 4, 8, 8))
    row = r.layers.iloc[0]
    # output 4x4: N·C_out·H_out·W_out·(C_in/G)·K·K = 1·6·16·2·9
    assert (row["op"], row["input_kind"]) == ("conv2d", "dense")
    assert row["macs"] == 1728
    assert row["bias_adds"] == 6 * 16
    assert row["synops"] == 0


def test_linear_on_tokens_counts_bias_per_token():
    lin = nn.Linear(8, 4)
    r = energy.profile(lin, torch.randn(2, 5, 8))
    row = linear_rows(r).iloc[0]
    assert row["macs"] == 2 * 5 * 8 * 4
    assert row["bias_adds"] == 2 * 5 * 4


def test_matmul_and_bmm_macs():
    class MatMuls(nn.Module):
        def forward(self, a, b, c, d):
            return a @ b, torch.bmm(c, d)

    r = energy.profile(
        MatMuls(),
        torch.randn(2, 3, 5, 8),
        torch.randn(2, 3, 8, 4),
        torch.randn(4, 2, 6),
        torch.randn(4, 6, 3),
    )
    row = linear_rows(r).iloc[0]  # both run as aten.bmm in the same module: one row, two calls
    assert (row["op"], row["calls"]) == ("bmm", 2)
    assert row["macs"] == 2 * 3 * 5 * 8 * 4 + 4 * 2 * 6 * 3
    assert row["bias_adds"] == 0


@pytest.mark.parametrize("dv", [8, 4], ids=["fused", "decomposed"])
def test_sdpa_counts_qk_and_av_matmuls_and_softmax(dv):
    # Equal head dims run the fused CPU kernel; unequal ones the decomposed math path.
    class Attn(nn.Module):
        def forward(self, q, k, v):
            return F.scaled_dot_product_attention(q, k, v)

    b, h, sq, sk, d = 2, 3, 5, 6, 8
    r = energy.profile(
        Attn(), torch.randn(b, h, sq, d), torch.randn(b, h, sk, d), torch.randn(b, h, sk, dv)
    )
    rows = linear_rows(r)
    expected_ops = ["sdpa.qk", "sdpa.av"] if dv == d else ["bmm"]
    assert sorted(rows["op"]) == sorted(expected_ops)  # both aten forms are exercised
    assert rows["macs"].sum() == b * h * sq * sk * (d + dv)
    soft = r.layers[r.layers["category"] == "softmax"]
    assert soft["specials"].sum() == b * h * sq * sk  # one exp per score


class SmallCNN(nn.Module):
    def __init__(self):
        super().__init__()
        self.c1 = nn.Conv2d(3, 8, 3, stride=2, padding=1)
        self.bn = nn.BatchNorm2d(8)
        self.act = nn.ReLU()
        self.c2 = nn.Conv2d(8, 8, 3, padding=2, dilation=2, groups=4)
        self.up = nn.ConvTranspose2d(8, 4, 2, stride=2)
        self.fc = nn.Linear(4, 10)

    def forward(self, x):
        y = self.up(self.c2(self.act(self.bn(self.c1(x)))))
        return self.fc(y.mean((2, 3)))


class SmallTransformer(nn.Module):
    def __init__(self, dim=16, heads=2):
        super().__init__()
        self.heads = heads
        self.norm = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.mlp = nn.Sequential(nn.Linear(dim, 4 * dim), nn.GELU(), nn.Linear(4 * dim, dim))

    def forward(self, x):
        b, n, c = x.shape
        q, k, v = self.qkv(self.norm(x)).reshape(b, n, 3, self.heads, -1).permute(2, 0, 3, 1, 4)
        att = torch.einsum("bhqd,bhkd->bhqk", q, k).mul(q.shape[-1] ** -0.5).softmax(-1)
        y = (att @ v).transpose(1, 2).reshape(b, n, c)
        x = x + self.proj(y)
        return x + self.mlp(x)


@pytest.mark.parametrize(
    "model_cls, shape", [(SmallCNN, (2, 3, 16, 16)), (SmallTransformer, (2, 7, 16))]
)
def test_dense_mac_total_equals_flop_counter_mode_over_two(model_cls, shape):
    model = model_cls().eval()
    x = torch.randn(shape)
    with torch.no_grad(), FlopCounterMode(display=False) as fc:
        model(x)
    r = energy.profile(model, x)
    assert linear_rows(r)["macs"].sum() * 2 == fc.get_total_flops()
    assert r.layers["synops"].sum() == 0


def test_ops_are_attributed_to_the_innermost_qualified_module():
    model = nn.Sequential(SmallTransformer())
    r = energy.profile(model, torch.randn(1, 4, 16))
    ops = {(n, o) for n, o in zip(r.layers["name"], r.layers["op"], strict=True)}
    assert ("0.qkv", "addmm") in ops
    assert ("0", "bmm") in ops  # the functional einsum / @ inside the block's forward
    assert ("0.mlp.1", "gelu") in ops
    assert ("0.norm", "layer_norm") in ops


# --------------------------------------------------------------------- spikes
def test_integer_counts_into_linear_give_sum_of_counts_times_fanout_and_no_macs():
    d = 32
    model = Then(integer_source(d), lambda m, s: m.fc(s), fc=nn.Linear(6, 5))
    counts = torch.randint(0, d + 1, (3, 4, 6)).float()
    r = energy.profile(model, counts, convention="count")
    row = linear_rows(r).iloc[0]
    assert row["input_kind"] == "spike[0..32] x dense"
    assert row["macs"] == 0
    assert row["synops"] == int(counts.sum()) * 5
    assert row["shift_adds"] == 0
    assert row["bias_adds"] == 3 * 4 * 5


def test_bitplane_convention_bills_popcount_and_plane_shift_adds():
    d = 32
    model = Then(integer_source(d), lambda m, s: m.fc(s), fc=nn.Linear(3, 2, bias=False))
    counts = torch.tensor([[0.0, 7.0, 32.0], [31.0, 1.0, 2.0]])
    r = energy.profile(model, counts, convention="bitplane")
    row = linear_rows(r).iloc[0]
    popcounts = 0 + 3 + 1 + 5 + 1 + 1
    assert row["synops"] == popcounts * 2
    planes = 6  # bit_length(32)
    assert row["shift_adds"] == (planes - 1) * 2 * 2
    assert row["macs"] == 0


def test_signed_counts_cost_by_magnitude():
    model = Then(SignedCountNode(-2, 5), lambda m, s: m.fc(s), fc=nn.Linear(4, 3, bias=False))
    x = torch.tensor([[-2.0, -1.0, 0.0, 5.0], [3.0, -2.0, 1.0, 0.0]])
    count = energy.profile(model, x, convention="count")
    row = linear_rows(count).iloc[0]
    assert row["input_kind"] == "spike[-2..5] x dense"
    assert row["synops"] == (2 + 1 + 0 + 5 + 3 + 2 + 1 + 0) * 3
    bit = linear_rows(energy.profile(model, x, convention="bitplane")).iloc[0]
    assert bit["synops"] == (1 + 1 + 0 + 2 + 2 + 1 + 1 + 0) * 3  # popcount(|k|)
    # positive part up to 5: 3 planes, negative part up to 2: 2 planes -> 4 additions per output
    assert bit["shift_adds"] == (3 + 2 - 1) * 2 * 3


def test_conv1d_spike_fanout_hand_computed_with_padding_and_stride():
    # length 5, kernel 3, padding 1, stride 2 -> outputs read inputs {-1,0,1}, {1,2,3}, {3,4,5}
    conv = nn.Conv1d(1, 1, 3, stride=2, padding=1, bias=False)
    model = Then(integer_source(1), lambda m, s: m.conv(s), conv=conv)
    r = energy.profile(model, torch.ones(1, 1, 5))
    assert linear_rows(r).iloc[0]["synops"] == 1 + 2 + 1 + 2 + 1


@settings(max_examples=25, deadline=None)
@given(
    stride=st.integers(1, 3),
    padding=st.integers(0, 2),
    dilation=st.integers(1, 2),
    groups=st.sampled_from([1, 2]),
    kernel=st.integers(1, 3),
    size=st.integers(5, 9),
    seed=st.integers(0, 1000),
)
def test_conv_spike_synops_equal_all_ones_conv_on_counts(
    stride, padding, dilation, groups, kernel, size, seed
):
    torch.manual_seed(seed)
    conv = nn.Conv2d(4, 6, kernel, stride=stride, padding=padding, dilation=dilation, groups=groups)
    model = Then(integer_source(4), lambda m, s: m.conv(s), conv=conv)
    counts = torch.randint(0, 5, (2, 4, size, size + 1)).float()
    r = energy.profile(model, counts, convention="count")
    row = linear_rows(r).iloc[0]
    assert row["macs"] == 0
    assert row["synops"] == ones_conv_synops(conv, counts)


def test_conv_transpose_spike_synops_equal_fanout_brute_force():
    conv = nn.ConvTranspose2d(2, 3, 3, stride=2, padding=1, bias=False)
    model = Then(integer_source(3), lambda m, s: m.conv(s), conv=conv)
    counts = torch.randint(0, 4, (1, 2, 4, 5)).float()
    r = energy.profile(model, counts, convention="count")
    # brute force: one input element at a time, count the outputs it changes with ones weights
    expected = 0
    w = torch.ones_like(conv.weight)
    for idx in torch.nonzero(counts):
        e = torch.zeros_like(counts)
        e[tuple(idx)] = 1.0
        reached = F.conv_transpose2d(e, w, None, 2, 1)
        expected += int(counts[tuple(idx)]) * int(reached.sum())
    assert linear_rows(r).iloc[0]["synops"] == expected


def test_spikes_stay_spikes_through_reshape_cat_upsample_pixel_shuffle_permute():
    def body(m, s):
        y = torch.cat([s, s.flip(1)], dim=1)  # [1, 4, 3, 3]
        y = F.interpolate(y, scale_factor=2, mode="nearest")  # [1, 4, 6, 6]
        y = F.pixel_shuffle(y, 2)  # [1, 1, 12, 12]
        y = y.reshape(1, 12, 12, 1).permute(0, 3, 1, 2)  # [1, 1, 12, 12]
        y = F.pad(y, (1, 0, 0, 1))
        return m.conv(y)

    conv = nn.Conv2d(1, 2, 3, padding=1)
    model = Then(integer_source(7), body, conv=conv)
    counts = torch.randint(0, 8, (1, 2, 3, 3)).float()
    r = energy.profile(model, counts, convention="count")
    row = linear_rows(r).iloc[0]
    assert row["input_kind"] == "spike[0..7]"
    assert row["macs"] == 0
    with torch.no_grad():
        moved = body(type("M", (), {"conv": lambda self, y: y})(), counts)
    assert row["synops"] == ones_conv_synops(conv, moved)


def test_multi_level_counts_follow_view_ops_not_the_values():
    # output = 0.1·counts: the counter must bill the counts, also after a transpose + reshape
    model = Then(
        SignedCountNode(0, 9, step=0.1),
        lambda m, s: m.fc(s.transpose(0, 1).reshape(2, 3)),
        fc=nn.Linear(3, 4, bias=False),
    )
    x = torch.tensor([[1.0, 2.0], [3.0, 4.0], [0.0, 9.0]])
    r = energy.profile(model, x, convention="count")
    assert linear_rows(r).iloc[0]["synops"] == 19 * 4


def test_dense_tensor_of_zeros_and_ones_is_not_a_spike():
    lin = nn.Linear(6, 5)
    x = (torch.rand(3, 6) > 0.5).float()
    r = energy.profile(lin, x)
    row = linear_rows(r).iloc[0]
    assert row["input_kind"] == "dense x dense"
    assert row["macs"] == 3 * 6 * 5
    assert row["synops"] == 0


def test_in_place_update_of_a_spike_tensor_makes_it_dense():
    def body(m, s):
        s = s.clone()
        s.add_(0.5)
        return m.fc(s)

    model = Then(integer_source(3), body, fc=nn.Linear(4, 2))
    r = energy.profile(model, torch.tensor([[1.0, 2.0, 0.0, 3.0]]))
    assert linear_rows(r).iloc[0]["input_kind"] == "dense x dense"


def test_if_node_network_synops_equal_nonzeros_times_fanout():
    model = nn.Sequential(
        nn.Linear(10, 12), neuron.IFNode(), nn.Linear(12, 7), neuron.IFNode(), nn.Linear(7, 3)
    )
    x = torch.randn(4, 10) * 2
    r = energy.profile(model, x)
    with torch.no_grad():
        for m in model:
            if isinstance(m, neuron.BaseNode):
                m.reset()
        s1 = model[1](model[0](x))
        s2 = model[3](model[2](s1))
    rows = linear_rows(r).set_index("name")
    assert rows.loc["0", "macs"] == 4 * 10 * 12
    assert rows.loc["2", "synops"] == int((s1 != 0).sum()) * 7
    assert rows.loc["4", "synops"] == int((s2 != 0).sum()) * 3
    assert rows.loc["2", "macs"] == rows.loc["4", "macs"] == 0
    assert rows.loc["2", "shift_adds"] == 0  # binary spikes: one plane


def test_spike_attention_bills_synops_on_the_spike_side():
    class SpikeAttn(nn.Module):
        def __init__(self):
            super().__init__()
            self.sv = integer_source(3)

        def forward(self, q, k, v):
            return F.scaled_dot_product_attention(q, k, self.sv(v))

    b, h, s, d = 1, 2, 4, 8
    v = torch.randint(0, 4, (b, h, s, d)).float()
    r = energy.profile(SpikeAttn(), torch.randn(b, h, s, d), torch.randn(b, h, s, d), v,
                       convention="count")  # fmt: skip
    rows = linear_rows(r).set_index("op")
    assert rows.loc["sdpa.qk", "macs"] == b * h * s * s * d
    assert rows.loc["sdpa.av", "macs"] == 0
    assert rows.loc["sdpa.av", "synops"] == int(v.sum()) * s  # each V element reaches S_q outputs


def test_spike_matmul_right_operand_reaches_rows_of_left():
    model = Then(integer_source(5), lambda m, s, a: a @ s)
    b = torch.randint(0, 6, (2, 4, 3)).float()
    r = energy.profile(model, b, torch.randn(2, 7, 4), convention="count")
    row = linear_rows(r).iloc[0]
    assert row["input_kind"] == "dense x spike[0..5]"
    assert row["synops"] == int(b.sum()) * 7


def test_neuron_updates_and_firing_histogram():
    model = Then(integer_source(3), lambda m, s: s)
    counts = torch.tensor([[0.0, 1.0, 3.0, 3.0], [0.0, 0.0, 2.0, 1.0]])
    r = energy.profile(model, counts)
    f = r.firing.iloc[0]
    assert f["histogram"] == [3, 2, 1, 2]
    assert f["fired_fraction"] == pytest.approx(5 / 8)
    assert f["mean_count"] == pytest.approx(10 / 8)
    assert f["mean_count_per_level"] == pytest.approx(10 / 8 / 3)
    neuron_row = r.layers[r.layers["category"] == "neuron"].iloc[0]
    assert neuron_row["neuron_updates"] == 8
    assert neuron_row["fired_fraction"] == pytest.approx(5 / 8)


def test_multi_step_neuron_updates_count_every_time_step():
    node = neuron.IFNode(step_mode="m")
    r = energy.profile(node, torch.rand(4, 2, 5) * 2)
    assert r.layers.iloc[0]["neuron_updates"] == 4 * 2 * 5
    assert r.firing.iloc[0]["elements"] == 40


def test_bitplane_equals_count_for_binary_spikes():
    model = nn.Sequential(nn.Conv2d(2, 4, 3), neuron.IFNode(), nn.Conv2d(4, 3, 3, padding=1))
    x = torch.randn(1, 2, 8, 8) * 3
    a = energy.profile(model, x, convention="count")
    b = energy.profile(model, x, convention="bitplane")
    assert a.layers["synops"].tolist() == b.layers["synops"].tolist()
    assert b.layers["shift_adds"].sum() == 0
    assert math.isclose(a.energy_pj, b.energy_pj)


def test_linear_bias_on_a_non_contiguous_input_is_billed_as_bias_adds():
    # aten runs a Linear on a non-contiguous [B, N, C] input as mm + add(bias); the add is the
    # layer's bias (one addition per output element), not an elementwise op of its own.
    layer = torch.nn.Sequential(torch.nn.Linear(16, 10))
    x = torch.randn(2, 16, 7).transpose(1, 2)
    report = energy.profile(layer, x)
    contiguous = energy.profile(layer, x.contiguous())
    assert set(report.layers["category"]) == {"linear"}
    assert report.totals["bias_adds"] == 2 * 7 * 10 == contiguous.totals["bias_adds"]
    assert report.totals["macs"] == contiguous.totals["macs"] == 2 * 7 * 16 * 10
    assert report.energy_pj == contiguous.energy_pj
